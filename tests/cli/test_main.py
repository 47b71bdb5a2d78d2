"""The runtime's command-line pieces: avis run options, avis ctl requests, the systemd unit."""
from __future__ import annotations

import argparse
import configparser
import shlex
from pathlib import Path

import pytest

from avis.drivers.base import DriverInitializationError
from avis.cli import ctl as cmd_ctl, run as cmd_run
from avis.cli.main import main
from avis.runtime.service.protocol import parse_request

REPO = Path(__file__).resolve().parents[2]


def _ctl_args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    cmd_ctl.add_arguments(p)
    return p.parse_args(argv)


@pytest.mark.parametrize("argv", [
    ("status",), ("mode", "observer"), ("payload", "config/heavy_instrument.yaml"), ("reload",), ("fault-reset",),
    ("shutdown",), ("excitation", "start", "--kind", "sweep", "--channels", "1,3", "--level", "0.5", "--f-lo", "3",
                    "--f-hi", "90", "--duration", "5", "--no-identify"),
    ("excitation", "stop"), ("recording", "start", "--dir", "recs"), ("recording", "stop"),
])
def test_every_ctl_request_is_valid_protocol(argv):
    req = cmd_ctl.build_request(_ctl_args(*argv))
    import json
    parsed = parse_request(json.dumps(req))
    assert parsed.cmd == argv[0]
    if argv[0] == "payload":
        assert Path(parsed.args["path"]).is_absolute()


def test_ctl_without_a_daemon_exits_2(tmp_path, capsys):
    assert main(["ctl", "--socket", str(tmp_path / "none.sock"), "status"]) == 2
    assert "cannot reach the daemon" in capsys.readouterr().err


def test_driver_options_merge_and_reject_garbage():
    assert cmd_run.parse_driver_options(["channel=can0", "bitrate=1000000,interface=socketcan"]) == {
        "channel": "can0", "bitrate": "1000000", "interface": "socketcan"}
    with pytest.raises(DriverInitializationError, match="key=value"):
        cmd_run.parse_driver_options(["nonsense"])


def test_run_rejects_unknown_sim_option_with_exit_2(capsys):
    assert main(["run", "--no-socket", "--driver-opt", "bogus=1"]) == 2
    assert "unknown option" in capsys.readouterr().err


def test_format_status_is_readable():
    st = {"mode": "loop_shaping", "payload": {"payload": "default", "config": "x.yaml"}, "tick": 10, "uptime_s": 1.0,
          "fault": {"code": "saturation", "message": "forces saturated", "tick": 5},
          "timing": {"lateness_p50_us": 1.0, "lateness_p99_us": 20.0, "max_lateness_us": 30.0, "exec_p50_us": 25.0,
                     "overruns": 0, "skipped_slots": 0},
          "realtime": {"scheduler": "SCHED_OTHER", "scheduler_error": "not permitted", "mlock": False,
                       "mlock_error": "RLIMIT"}, "forces_N": [0.0, 0.1, 0.2, 0.3]}
    text = cmd_ctl.format_status(st)
    assert "saturation" in text and "SCHED_OTHER (not permitted)" in text and "+0.300" in text


def test_systemd_unit_is_notify_reload_with_watchdog_and_a_valid_command_line():
    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.read_string((REPO / "config" / "avis.service").read_text().replace("\\\n", " "))
    svc = unit["Service"]
    assert svc["Type"] == "notify-reload" and svc["WatchdogSec"] and svc["KillSignal"] == "SIGTERM"
    assert "ExecReload" not in svc and svc["UMask"] == "0007"  # systemd sends SIGHUP itself
    argv = shlex.split(svc["ExecStart"])
    assert Path(argv[0]).name == "avis" and argv[1] == "run"
    p = argparse.ArgumentParser()
    cmd_run.add_arguments(p)
    args = p.parse_args(argv[2:])
    assert args.socket == "${RUNTIME_DIRECTORY}/avis.sock" and args.driver == "sim"  # tests/config/test_avis_service.py


def test_a_closed_pipe_is_no_traceback(monkeypatch):
    """``avis ... | head -1``: the reader closes the pipe early; exit 141, no BrokenPipeError."""
    import io
    import os

    from avis.cli.main import main

    r, w = os.pipe()
    os.close(r)  # the reader is gone: every write fails with EPIPE
    out = io.TextIOWrapper(os.fdopen(w, "wb", buffering=0), write_through=True)
    monkeypatch.setattr("sys.stdout", out)
    try:
        assert main(["completion", "bash"]) == 141
    finally:
        out.close()
