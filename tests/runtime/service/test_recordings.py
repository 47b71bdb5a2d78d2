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
    assert recs.stop() is archive and recs.attached[-1][0] is None
    assert recs.stop() is None
    text = caplog.text
    assert f"recording: archive started, {tmp_path}/arch/" in text and "(h5, rotating at 64 MB or every 3600 s)" in text
    assert f"recording: started {tmp_path}/nb/" in text and "beside the archive" in text and "(which continues)" in text
    assert "replaced by the recording in " + str(tmp_path / "nb2") in text
    assert "requested over the control socket" in text and "the archive " + str(tmp_path / "arch") in text
    assert "archive " + str(tmp_path / "arch") in text and "(no ad-hoc recording was running)" in text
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
