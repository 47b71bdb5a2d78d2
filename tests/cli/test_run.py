"""``avis run`` options that are refused before anything starts."""
from __future__ import annotations

import pytest

from avis.cli.main import main


def test_a_bad_rotation_or_format_is_refused_before_the_daemon_starts(capsys, tmp_path):
    assert main(["run", "--no-socket", "--record", str(tmp_path), "--rotate-s", "0"]) == 2
    assert "--rotate-s must be > 0 s, got 0.0" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # nothing was recorded
    with pytest.raises(SystemExit) as exc:
        main(["run", "--no-socket", "--format", "mat"])
    assert exc.value.code == 2
    assert "invalid choice: 'mat'" in capsys.readouterr().err


def _refused_before_the_design(argv, caplog, capsys):
    import avis.runtime.service.daemon as daemon_mod

    designed = []
    real = daemon_mod.prepare_bundle

    def spy(*a, **kw):  # the design takes seconds: a start-up error must come before it
        designed.append(1)
        return real(*a, **kw)

    daemon_mod.prepare_bundle = spy
    try:
        rc = main(["run", *argv, "--log-level", "ERROR"])
    finally:
        daemon_mod.prepare_bundle = real
    assert rc == 2 and designed == []
    return capsys.readouterr().err


def test_a_web_port_in_use_is_refused_before_the_design_naming_the_option(tmp_path, caplog, capsys):
    import socket

    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen(1)
    port = taken.getsockname()[1]
    try:
        err = _refused_before_the_design(["--socket", str(tmp_path / "s.sock"), "--web", f"127.0.0.1:{port}"],
                                         caplog, capsys)
    finally:
        taken.close()
    assert f"--web 127.0.0.1:{port}: the address is in use" in err and "choose another with --web" in err
    assert "(" not in err.split("in use")[0]  # the address as typed, not a Python tuple
    assert not (tmp_path / "s.sock").exists()  # nothing left behind


def test_a_can_bus_that_is_not_there_is_refused_before_the_design(tmp_path, caplog, capsys):
    err = _refused_before_the_design(["--socket", str(tmp_path / "s.sock"), "--driver", "can", "--rate", "500",
                                      "--driver-opt", "interface=socketcan", "--driver-opt", "channel=avisnone0"],
                                     caplog, capsys)
    assert "can: cannot open socketcan 'avisnone0'" in err and "--driver-opt interface=" in err


def test_a_can_layout_the_bus_cannot_carry_is_refused_before_the_design(tmp_path, caplog, capsys):
    err = _refused_before_the_design(["--socket", str(tmp_path / "s.sock"), "--driver", "can", "--rate", "2000",
                                      "--driver-opt", "interface=socketcan", "--driver-opt", "channel=can0"],
                                     caplog, capsys)
    assert "163 %" in err and "layout=fd" in err


def test_a_bus_with_no_node_on_it_is_a_start_up_error_not_a_daemon_faulted_from_tick_2(tmp_path, capsys):
    rc = main(["run", "--socket", str(tmp_path / "s.sock"), "--driver", "can", "--rate", "500", "--no-realtime",
               "--driver-opt", "interface=virtual", "--driver-opt", "channel=nobody-listens-here",
               "--log-level", "ERROR"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "virtual 'nobody-listens-here': no answer in the first ticks" in err and "avis emulate can" in err
    assert not (tmp_path / "s.sock").exists()
