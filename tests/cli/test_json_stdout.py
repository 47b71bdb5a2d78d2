"""``--json -`` wherever a command writes JSON: the document alone on stdout (it parses as one
JSON value), messages on stderr; ``--json FILE`` writes the file and keeps the text on stdout.
(identify and diagnose have their own tests in test_identify.py / test_diagnose.py.)"""
from __future__ import annotations

import json

import pytest

from avis.cli.main import build_parser, main


def _only_json(out: str) -> dict:
    doc = json.loads(out)  # raises if anything but one JSON value is on stdout
    assert isinstance(doc, dict)
    return doc


@pytest.mark.parametrize("flag", [["--json", "-"], ["--json"]], ids=["dash", "bare"])
def test_model_json_to_stdout(flag, tmp_path, capsys):
    assert main(["model", *flag, "--out", str(tmp_path)]) == 0
    doc = _only_json(capsys.readouterr().out)
    assert len(doc["modes"]) == 3


def test_model_json_to_a_file_keeps_the_text(tmp_path, capsys):
    out = tmp_path / "sub" / "model.json"
    (tmp_path / "sub").mkdir()  # issue 29: a missing folder is refused, never made (test_conventions)
    assert main(["model", "--json", str(out), "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "modes:" in text and f"wrote {out}" in text
    assert len(json.loads(out.read_text())["modes"]) == 3
    # A directory is refused by name, nothing written.
    assert main(["model", "--json", str(tmp_path), "--out", str(tmp_path)]) == 2
    assert f"--json {tmp_path}: is a directory" in capsys.readouterr().err


def test_design_json_dash_to_stdout_and_to_a_file(tmp_path, capsys):
    assert main(["design", "--json", "-", "--out", str(tmp_path)]) == 0
    doc = _only_json(capsys.readouterr().out)
    assert doc["ok"] and "loop_shaping" in doc["designs"]
    out = tmp_path / "design.json"
    assert main(["design", "--json", str(out), "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert f"wrote {out}" in text and "loop_shaping" in text
    assert json.loads(out.read_text())["designs"].keys() == doc["designs"].keys()


def test_bench_json_dash_puts_the_table_on_stderr(capsys):
    assert main(["bench", "--quick", "--case", "controller", "--json", "-"]) == 0
    out, err = capsys.readouterr()
    doc = _only_json(out)
    assert doc["quick"] is True and doc["rows"] and "| case |" in err


def test_ctl_json_takes_dash_after_the_request_and_refuses_a_file(capsys):
    parser, subs = build_parser()
    from avis.cli import ctl

    ctl.add_arguments(subs["ctl"])
    for argv in (["ctl", "status", "--json", "-"], ["ctl", "status", "--json"], ["ctl", "--json", "status"]):
        assert parser.parse_args(argv).json
    assert not parser.parse_args(["ctl", "status"]).json
    with pytest.raises(SystemExit):
        parser.parse_args(["ctl", "status", "--json", "out.json"])
    assert "takes '-' or nothing" in capsys.readouterr().err
