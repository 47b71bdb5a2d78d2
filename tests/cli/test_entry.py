"""The ``avis`` entry point itself: help, version, a missing or unknown command, the one place
where unusable input becomes exit status 2."""
from __future__ import annotations

import subprocess
import sys

import pytest

from avis.cli.main import main


def test_help_exits_zero(capsys):
    assert main(["--help"]) == 0
    assert "COMMAND" in capsys.readouterr().out


def test_version_names_the_package(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.startswith("avis ")


def test_no_command_is_a_usage_error(capsys):
    assert main([]) == 2
    assert "a command is required" in capsys.readouterr().err


def test_unknown_command_is_a_usage_error(capsys):
    assert main(["nosuch"]) == 2
    assert "invalid choice" in capsys.readouterr().err


def test_input_error_becomes_exit_2_with_the_file_named(tmp_path, capsys):
    bad = tmp_path / "p.yaml"
    bad.write_text("plant:\n  mass_kg: -3\n")
    assert main(["model", "--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("avis: error: ") and str(bad) in err


@pytest.mark.parametrize("flag", ["--help", "--version"])
def test_console_script_exit_status(flag):
    """Through the real interpreter, as a shell calls it."""
    proc = subprocess.run([sys.executable, "-m", "avis", flag], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("shell", ["bash", "zsh"])
def test_completion_script_knows_every_command_and_their_options(shell, capsys):
    assert main(["completion", shell]) == 0
    script = capsys.readouterr().out
    for word in ("identify", "diagnose", "--config", "--write-config", "--nperseg", "--driver"):
        assert word in script, word


def test_bash_completion_script_is_valid_bash(tmp_path):
    import shutil

    bash = shutil.which("bash")
    if bash is None:
        pytest.skip("no bash on this machine")
    proc = subprocess.run([sys.executable, "-m", "avis", "completion", "bash"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    script = tmp_path / "avis.bash"
    script.write_text(proc.stdout)
    check = subprocess.run([bash, "-n", str(script)], capture_output=True, text=True)
    assert check.returncode == 0, check.stderr
