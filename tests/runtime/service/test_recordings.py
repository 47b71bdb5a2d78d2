"""The daemon's recordings: the archive keeps running while ad-hoc recordings come and go, and
every start, stop and replacement is a log line that says why."""
from __future__ import annotations

import logging

import pytest

from avis.runtime.recorder import Recorder
from avis.runtime.recorders import RecorderTee
from avis.runtime.service.recordings import Recordings


@pytest.fixture
def recs(tmp_path):
    attached = []

    def make(directory, fmt, rotate_s):
        return Recorder(directory, 2000.0, False, {}, fmt=fmt, rotate_s=rotate_s, start=False,
                        rotate_bytes=64_000_000)

    r = Recordings(make, lambda slot, note: attached.append((slot, note)))
    r.attached = attached
    yield r
    r.close()


def _members(slot):
    return list(slot.members) if isinstance(slot, RecorderTee) else [slot]


def test_ad_hoc_recordings_run_beside_the_archive_and_each_change_is_logged(recs, tmp_path, caplog):
    caplog.set_level(logging.INFO, "avis.daemon")
    archive = recs.start_archive(str(tmp_path / "arch"), "h5", 3600.0)
    assert recs.slot() is not None and _members(recs.slot()) == [archive]
    nb = recs.start(str(tmp_path / "nb"))
    slot, _ = recs.attached[-1]
    assert _members(slot) == [nb, archive] and slot.roles == ("recording", "archive")
    nb2 = recs.start(str(tmp_path / "nb2"))
    assert _members(recs.attached[-1][0]) == [nb2, archive]
    assert recs.stop() is nb2 and _members(recs.attached[-1][0]) == [archive]
    # Recordings have owners (issue 26): a plain stop with no ad-hoc recording running leaves the
    # archive alone, a stop for another prefix too; only a stop for the archive by name ends it.
    assert recs.stop() is None and recs.archive is archive
    assert recs.stop(prefix="someone-else") is None and recs.archive is archive
    assert recs.stop(target="archive") is archive and recs.attached[-1][0] is None
    assert recs.stop(target="archive") is None
    text = caplog.text
    assert f"recording: archive started, {tmp_path}/arch/" in text and "(h5, rotating at 64 MB or every 3600 s)" in text
    assert f"recording: started {tmp_path}/nb/" in text and "beside the archive" in text and "(which continues)" in text
    assert "replaced by the recording in " + str(tmp_path / "nb2") in text
    assert "requested over the control socket" in text and "the archive " + str(tmp_path / "arch") in text
    assert "archive " + str(tmp_path / "arch") in text and "stopped: requested over the control socket" in text
    warned = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warned) == 1 and "archive" in warned[0].getMessage()  # stopping the archive is worth a warning


def test_a_dead_writer_is_replaced_by_the_same_kind_and_the_other_recording_goes_on(recs, tmp_path, caplog):
    caplog.set_level(logging.INFO, "avis.daemon")
    archive = recs.start_archive(str(tmp_path / "arch"), "h5", None)
    nb = recs.start(str(tmp_path / "nb"))
    new = recs.replace(archive, "ticks 5 to {tick} were not recorded")
    assert new is not None and new is not archive and new.fmt == "h5" and new.directory == archive.directory
    slot, note = recs.attached[-1]
    assert _members(slot) == [nb, new] and note == "ticks 5 to {tick} were not recorded"
    assert "recording: archive continues in a new session" in caplog.text
    archive.close()


def test_two_recordings_in_one_folder_never_share_a_prefix(recs, tmp_path):
    archive = recs.start_archive(str(tmp_path), "h5", None)
    (tmp_path / f"{recs.unique_prefix(str(tmp_path))}_000.csv").write_text("t\n")  # a file of that second
    first = recs.unique_prefix(str(tmp_path))
    assert first != archive.prefix and not list(tmp_path.glob(f"{first}_*"))


@pytest.mark.parametrize("where,why", [("/proc/avis", "not written under /proc"), ("/etc/avis-rec", "under /etc"),
                                       ("/sys/x", "under /sys"), ("/dev/shm/r", "under /dev")])
def test_a_system_folder_is_refused_and_never_created(where, why):
    from pathlib import Path

    from avis.runtime.service.recordings import check_target

    with pytest.raises(OSError, match=why):
        check_target(where)
    assert not Path(where).exists() or where == "/proc/avis"


def test_a_target_is_checked_before_any_recording_starts(tmp_path, monkeypatch):
    import shutil
    import tempfile

    from avis.runtime.service import recordings as mod

    assert mod.check_target(tmp_path / "a" / "b").is_dir()  # created, written to
    with pytest.raises(OSError, match="would create 4 new folders"):
        mod.check_target(tmp_path / "1" / "2" / "3" / "4")
    (tmp_path / "file").write_text("x")
    with pytest.raises(OSError, match="is not a directory"):
        mod.check_target(tmp_path / "file" / "sub")
    real = shutil.disk_usage
    monkeypatch.setattr(mod.shutil, "disk_usage", lambda p: real(p)._replace(free=1 << 20))
    with pytest.raises(OSError, match="only 1 MiB free"):
        mod.check_target(tmp_path / "full")
    monkeypatch.setattr(mod.shutil, "disk_usage", real)

    def read_only(*a, **k):
        raise OSError(30, "Read-only file system")
    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    with pytest.raises(OSError, match="cannot write there: Read-only file system"):
        mod.check_target(tmp_path / "ro")


def test_a_full_disk_stops_the_recording_instead_of_respawning_its_writer(recs, tmp_path, monkeypatch, caplog):
    import shutil

    from avis.runtime.service import recordings as mod

    old = recs.start(str(tmp_path / "r"))
    real = shutil.disk_usage
    monkeypatch.setattr(mod.shutil, "disk_usage", lambda p: real(p)._replace(free=10 << 20))
    with caplog.at_level(logging.ERROR, logger="avis.daemon"):
        assert recs.replace(old, "writer died") is None
    assert recs.adhoc is None and "a full disk" in caplog.text
    old.close()


def test_a_writer_that_keeps_dying_is_given_up(recs, tmp_path, caplog):
    rec = recs.start(str(tmp_path / "r"))
    with caplog.at_level(logging.ERROR, logger="avis.daemon"):
        for _ in range(10):
            new = recs.replace(rec, "writer died")
            rec.close()
            if new is None:
                break
            rec = new
    assert new is None and recs.adhoc is None and "died 4 times within 60 s" in caplog.text


def test_runtime_recordings_are_not_world_readable(tmp_path):
    import os
    import stat
    import time

    rec = Recorder(tmp_path, 2000.0, False, {}, prefix="m")
    import numpy as np

    z = np.zeros(4)
    for k in range(10):
        rec.push(k, z, z, None, z, 0.0)
    time.sleep(0.3)
    rec.close()
    for f in list(tmp_path.glob("m_*.csv")) + list(tmp_path.glob("m_*.yaml")):
        assert stat.S_IMODE(os.stat(f).st_mode) == 0o640, f
