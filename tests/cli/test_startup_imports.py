"""The command line starts in a blink (issue 28): ``--version``, ``--help`` and every ``avis ctl``
request import none of numpy, scipy, python-control, matplotlib, YAML or the plant.

The commands run through the real entry point (:func:`avis.cli.main.main`, what the ``avis``
console script calls) in one fresh interpreter; after each, ``sys.modules`` is checked, so the
failure names the first command that pulled a heavy module in.
"""
from __future__ import annotations

import json
import subprocess
import sys

#: Top-level packages a light command must not load (numpy too: `import numpy` alone is 0.15 s,
#: most of the 0.2 s budget).
HEAVY = ("numpy", "scipy", "control", "matplotlib", "yaml", "tqdm", "h5py")
#: avis layers that pull those in.
HEAVY_AVIS = ("avis.plant", "avis.config", "avis.controllers", "avis.drivers", "avis.tools", "avis.runtime.bundle",
              "avis.runtime.excitation", "avis.workflows")

COMMANDS = [
    ["--version"],
    ["--help"],
    ["ctl", "--help"],
    ["ctl", "status", "--help"],
    ["ctl", "mode", "--help"],
    ["ctl", "excitation", "--help"],
    ["ctl", "recording", "--help"],
    ["ctl", "--socket", "{missing}", "status"],
    ["ctl", "--socket", "{missing}", "mode", "lqg"],
    ["ctl", "--socket", "{missing}", "excitation", "start", "--kind", "sweep", "--channels", "1,2"],
    ["ctl", "--socket", "{missing}", "--json", "status"],
]

PROBE = r"""
import contextlib, io, json, sys
from avis.cli.main import main
heavy, heavy_avis, commands = json.loads(sys.argv[1])
out = []
for argv in commands:
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code
    loaded = sorted(m for m in sys.modules if m.split(".")[0] in heavy
                    or any(m == h or m.startswith(h + ".") for h in heavy_avis))
    out.append([argv, code, loaded])
print(json.dumps(out))
"""


def test_light_commands_import_no_heavy_module(tmp_path):
    missing = str(tmp_path / "no-daemon.sock")
    commands = [[a.format(missing=missing) for a in argv] for argv in COMMANDS]
    proc = subprocess.run([sys.executable, "-c", PROBE, json.dumps([HEAVY, HEAVY_AVIS, commands])],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    results = json.loads(proc.stdout)
    assert len(results) == len(commands)
    for argv, code, loaded in results:
        assert not loaded, f"avis {' '.join(argv)} imported {loaded}"
        # --help and --version exit 0; a request to a missing daemon exits 2 (cannot reach it)
        assert code == (2 if "--socket" in argv else 0), (argv, code)


def test_version_goes_to_stdout():
    proc = subprocess.run([sys.executable, "-m", "avis", "--version"], capture_output=True, text=True, timeout=60)
    from importlib.metadata import version

    assert proc.returncode == 0 and proc.stdout == f"avis {version('avis')}\n" and proc.stderr == ""


def test_config_help_names_the_embedded_default():
    """--help writes the default payload's file name without importing avis.config: it is that file."""
    from avis.cli.common import add_config_argument
    from avis.config import default_config_path
    import argparse

    p = argparse.ArgumentParser()
    add_config_argument(p)
    assert f"the embedded {default_config_path().name}" in p.format_help()
    assert default_config_path().is_file()


def test_loading_a_payload_does_not_import_python_control():
    """avis identify / diagnose load a payload: the plant imports python-control (and with it
    matplotlib.pyplot, ~1 s) only for TableStateSpace.to_control()."""
    code = ("import sys, avis.config, avis.plant; avis.config.load_payload(); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('control', 'matplotlib')))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"
