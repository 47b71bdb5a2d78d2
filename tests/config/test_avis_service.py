"""The systemd unit (config/avis.service): its paths agree with `avis ctl` and the sandbox, and
`systemd-analyze verify` accepts it where systemd is installed."""
from __future__ import annotations

import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from avis.client import SYSTEM_SOCKET

UNIT = Path(__file__).resolve().parents[2] / "config" / "avis.service"


def _service() -> dict[str, list[str]]:
    text = re.sub(r"\\\n\s*", " ", UNIT.read_text())  # line continuations
    section, out = None, {}
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        key, _, value = line.partition("=")
        if section == "Service":
            out.setdefault(key, []).append(value)
    return out


def _exec_args() -> dict[str, str]:
    argv = shlex.split(_service()["ExecStart"][0])
    assert argv[1] == "run"
    return {argv[i]: argv[i + 1] for i in range(2, len(argv) - 1) if argv[i].startswith("--")}


def _expand(value: str, svc: dict) -> Path:
    dirs = {"RUNTIME_DIRECTORY": "/run", "STATE_DIRECTORY": "/var/lib", "CONFIGURATION_DIRECTORY": "/etc"}
    for var, root in dirs.items():
        key = var.title().replace("_", "")  # RuntimeDirectory
        value = value.replace("${" + var + "}", f"{root}/{svc[key][0]}")
    assert "$" not in value, value
    return Path(value)


def test_the_socket_is_where_avis_ctl_looks():
    svc = _service()
    assert _expand(_exec_args()["--socket"], svc) == SYSTEM_SOCKET


def test_recordings_and_payloads_live_where_the_sandbox_allows():
    svc = _service()
    args = _exec_args()
    assert svc["ProtectSystem"] == ["strict"]
    record = _expand(args["--record"], svc)
    config = _expand(args["--config"], svc)
    assert record.is_relative_to("/var/lib/avis")   # StateDirectory= is writable under strict
    assert config.is_relative_to("/etc/avis")       # ConfigurationDirectory=
    assert not record.is_relative_to("/tmp")        # PrivateTmp= would hide it


def test_notify_reload_serial_group_and_no_exec_reload():
    svc = _service()
    assert svc["Type"] == ["notify-reload"]
    assert "ExecReload" not in svc  # systemd sends SIGHUP itself and waits for READY=1
    assert "dialout" in svc["SupplementaryGroups"][0].split()
    assert svc["WatchdogSec"] and svc["NotifyAccess"] == ["main"]


def test_systemd_analyze_verify_accepts_the_unit(tmp_path):
    tool = shutil.which("systemd-analyze")
    if tool is None:
        pytest.skip("systemd-analyze is not installed here")
    unit = tmp_path / "avis.service"
    avis = Path(sys.executable).with_name("avis")
    unit.write_text(UNIT.read_text().replace("/usr/local/bin/avis", str(avis)))
    proc = subprocess.run([tool, "verify", str(unit)], capture_output=True, text=True, timeout=60)
    version = int(re.search(r"systemd (\d+)", subprocess.run([tool, "--version"], capture_output=True,
                                                              text=True).stdout).group(1))
    lines = [ln for ln in (proc.stdout + proc.stderr).splitlines() if str(unit) in ln]
    if version < 253:  # Type=notify-reload arrived in systemd 253 (Debian 12 has 252)
        lines = [ln for ln in lines if "Failed to parse service type, ignoring: notify-reload" not in ln]
    assert proc.returncode == 0 and not lines, proc.stdout + proc.stderr
