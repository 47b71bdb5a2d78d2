"""The command-line conventions a lab expects (issue 29): no abbreviated options, the
subcommand's own usage on its errors, options after the request, output paths checked before
the work (never a folder made up), files with the umask, human text unless --json."""
from __future__ import annotations

import json
import os
import stat

import pytest

from avis.atomic import current_umask, write_json_atomic
from avis.cli import ctl as cmd_ctl
from avis.cli.main import main


@pytest.mark.parametrize("argv, usage", [
    (["run", "--rat", "2000"], "usage: avis run"),
    (["design", "--jso", "-"], "usage: avis design"),
    (["model", "--no-such-option"], "usage: avis model"),
])
def test_abbreviations_and_unknown_options_are_refused_with_the_commands_usage(argv, usage, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert usage in err and f"unrecognized arguments: {argv[1]}" in err
    assert "usage: avis [-h]" not in err  # not the top level's


def test_ctl_takes_socket_and_timeout_after_the_request(tmp_path, capsys):
    sock = tmp_path / "none.sock"
    assert main(["ctl", "status", "--socket", str(sock), "--timeout", "0.5"]) == 2
    err = capsys.readouterr().err
    assert str(sock) in err and "unrecognized" not in err


def test_ctl_replies_are_text_for_people_unless_json():
    text = cmd_ctl.format_reply("recording", {"ok": True, "recording": True, "directory": "/var/lib/avis",
                                              "prefix": "adhoc_1", "rows": 1200, "drops": [], "t_s": 1.2345678})
    lines = text.splitlines()
    assert lines[0] == "avis ctl recording: done"
    assert any(line.split() == ["directory", "/var/lib/avis"] for line in lines)
    assert any(line.split() == ["t_s", "1.23457"] for line in lines)
    assert "{" not in text and '"' not in text
    nested = cmd_ctl.format_reply("mode", {"ok": True, "mode": "lqg", "previous": {"mode": "passive"}})
    assert "previous.mode" in nested


def test_a_json_path_in_a_missing_folder_is_refused_before_the_work(tmp_path, capsys):
    target = tmp_path / "no" / "such" / "out.json"
    assert main(["model", "--json", str(target)]) == 2
    err = capsys.readouterr().err
    assert "--json" in err and "does not exist" in err and str(tmp_path / "no" / "such") in err
    assert not (tmp_path / "no").exists()  # nothing made up


def test_a_json_path_that_is_a_folder_and_a_report_that_is_a_file_are_refused(tmp_path, capsys):
    assert main(["model", "--json", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err
    f = tmp_path / "f.txt"
    f.write_text("x")
    assert main(["diagnose", str(tmp_path / "rec.csv"), "--report", str(f)]) == 2
    assert "--report" in capsys.readouterr().err


@pytest.mark.parametrize("mask", [0o022, 0o027, 0o077])
def test_files_written_whole_take_the_umask(tmp_path, mask):
    old = os.umask(mask)
    try:
        assert current_umask() == mask
        path = write_json_atomic(tmp_path / "x.json", {"a": 1})
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~mask
    assert json.loads(path.read_text()) == {"a": 1}


def test_simulate_import_and_export_answer_in_json_with_the_text_on_stderr(tmp_path, capsys):
    """Issue 29: JSON with --json everywhere; '-' puts the document alone on stdout."""
    rec = tmp_path / "sim.csv"
    assert main(["simulate", "--out", str(rec), "--duration", "1", "--rate", "1000", "--json", "-"]) == 0
    out = capsys.readouterr()
    doc = json.loads(out.out)
    assert doc["recording"] == str(rec) and doc["rate_hz"] == 1000.0 and doc["duration_s"] == 1.0
    assert "wrote" in out.err
    assert main(["export", str(rec), str(tmp_path / "sim.h5"), "--json", str(tmp_path / "exp.json")]) == 0
    text = capsys.readouterr().out
    exp = json.loads((tmp_path / "exp.json").read_text())
    assert exp["rows"] == 1000 and f"wrote {tmp_path / 'exp.json'}" in text
    src = tmp_path / "other.csv"
    src.write_text("time,V1\n" + "".join(f"{k / 100:.2f},{k % 7}\n" for k in range(200)))
    assert main(["import", str(src), "--out", str(tmp_path / "imp.csv"), "--map", "V1=u1", "--time", "time",
                 "--json", "-"]) == 0
    imp = json.loads(capsys.readouterr().out)
    assert imp["columns"] == ["t", "u1"] and imp["sample_rate_hz"] == pytest.approx(100.0)
