"""Progress bars only on a terminal: a captured log (stderr a pipe or a file) gets no
carriage-return redraws, a terminal does (the same command, the same file)."""
from __future__ import annotations

import fcntl
import os
import pty
import subprocess
import struct
import sys
import termios
import threading

import numpy as np
import pytest

from avis.cli.common import progress_wanted
from avis.recording import RecordingWriter


@pytest.fixture()
def small_recording(tmp_path):
    path = tmp_path / "rec.csv"
    cols = ["t", "a1", "a2", "a3", "a4"]
    with RecordingWriter(path, cols, 1000.0, {"mode": "passive"}) as w:
        t = np.arange(2000) / 1000.0
        w.write_rows(np.column_stack([t] + [np.sin(2 * np.pi * (3 + i) * t) for i in range(4)]))
    return path


def _export(src, dst, stderr):
    return subprocess.run([sys.executable, "-m", "avis", "export", str(src), str(dst)], stderr=stderr,
                          stdout=subprocess.DEVNULL, timeout=120, check=False)


def test_no_bar_when_stderr_is_a_pipe(small_recording, tmp_path):
    done = _export(small_recording, tmp_path / "rec.h5", subprocess.PIPE)
    assert done.returncode == 0, done.stderr
    assert b"\r" not in done.stderr and b"export" not in done.stderr


def test_a_bar_when_stderr_is_a_terminal(small_recording, tmp_path):
    parent, child = pty.openpty()
    # A new pty is 0 x 0 characters; tqdm sizes its bar to the terminal, so give it a real one.
    fcntl.ioctl(child, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    out = bytearray()

    def drain() -> None:  # read while the command runs: a pty's buffer is small and is lost at close
        while True:
            try:
                chunk = os.read(parent, 4096)
            except OSError:  # EIO: every writer closed
                return
            if not chunk:
                return
            out.extend(chunk)

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    try:
        done = _export(small_recording, tmp_path / "rec.h5", child)
    finally:
        os.close(child)
        reader.join(10)
        os.close(parent)
    assert done.returncode == 0
    assert b"\r" in out and b"export rec.csv" in out


def test_quiet_wins_even_on_a_terminal(monkeypatch):
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    assert progress_wanted(False) and not progress_wanted(True)
    monkeypatch.setattr(sys.stderr, "isatty", lambda: False)
    assert not progress_wanted(False)
