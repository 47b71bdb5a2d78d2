"""The daemon's recordings: the always-on archive of ``avis run --record`` and an ad-hoc
recording beside it (``avis ctl recording start``), each started, stopped and replaced with a
log line that says why.

``recording start`` never stops the archive: the loop feeds both (avis.runtime.recorders), so a
week-long archive has no gap where a measurement was taken. Recordings have owners:
``recording stop`` stops the ad-hoc recording (with ``prefix``: only if it is the one that
client started, so a late or repeated stop never ends someone else's), and the archive stops
only on an explicit ``target=archive``. A writer that died is replaced by a new
session of the same kind (directory, format, rotation) whose first sidecar names the lost ticks.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any, Callable

from avis.runtime.recorder import Recorder
from avis.runtime.recorders import RecorderTee
from avis.runtime.session import repair_dead_archives

log = logging.getLogger("avis.daemon")


def describe(rec: Recorder) -> str:
    """``DIR/PREFIX_NNN.h5 (h5, rotating at 64 MB or every 3600 s)`` for log lines."""
    rotate = f"{rec.rotate_bytes / 1e6:g} MB" + ("" if rec.rotate_s is None else f" or every {rec.rotate_s:g} s")
    return f"{rec.directory}/{rec.prefix}_NNN.{rec.fmt} ({rec.fmt}, rotating at {rotate})"


def summary(rec: Recorder) -> str:
    """What a stopped recorder wrote, for log lines."""
    dropped = f", {rec.dropped_rows} rows dropped (ring full)" if rec.dropped_rows else ""
    error = f", writer error: {rec.error}" if rec.error else ""
    return f"{rec.rows_written} rows in {len(rec.files)} files{dropped}{error}"


class Recordings:
    """Which recorders run, and what the loop's recorder slot holds.

    Parameters
    ----------
    make : callable
        ``(directory, fmt, rotate_s) -> Recorder`` (the daemon's, with its settings).
    attach : callable
        ``(slot, note) -> old slot``: puts a recorder, a tee or None in the loop at a tick boundary.
    """

    def __init__(self, make: Callable[[str, str, float | None], Recorder],
                 attach: Callable[[Any, str | None], Any]) -> None:
        self._make, self._attach = make, attach
        self.archive: Recorder | None = None
        self.adhoc: Recorder | None = None

    def slot(self, fresh: tuple[Recorder, ...] = ()) -> Recorder | RecorderTee | None:
        """What the loop records into: the ad-hoc recorder first, then the archive."""
        if self.archive is None:
            return self.adhoc
        members = [r for r in (self.adhoc, self.archive) if r is not None]
        roles = ["recording", "archive"] if self.adhoc is not None else ["archive"]
        return RecorderTee(members, fresh, roles)

    def start_archive(self, directory: str, fmt: str, rotate_s: float | None) -> Recorder:
        """The archive of ``--record`` (before the loop exists: the loop takes :meth:`slot`)."""
        self.archive = self._make(directory, fmt, rotate_s)
        for path, n in repair_dead_archives(directory):
            log.warning("recording: %s was left open by a writer that died; rewritten as a closed file with its "
                        "%d samples up to the last flush", path, n)
        log.info("recording: archive started, %s, from the first tick", describe(self.archive))
        return self.archive

    def start(self, directory: str, fmt: str = "csv") -> Recorder:
        """An ad-hoc recording beside the archive (replacing an ad-hoc one that runs)."""
        rec = self._make(directory, fmt, None)
        old, self.adhoc = self.adhoc, rec
        try:
            self._attach(self.slot(fresh=(rec,)), None)
        except BaseException:  # the loop did not take it: nothing changed
            self.adhoc = old
            rec.close(timeout_s=1.0)
            raise
        beside = "" if self.archive is None else f" beside the archive {self.archive.directory}/{self.archive.prefix} " \
                                                 "(which continues)"
        log.info("recording: started %s%s, requested over the control socket", describe(rec), beside)
        if old is not None:
            old.close()
            log.info("recording: stopped %s/%s: replaced by the recording in %s; %s", old.directory, old.prefix,
                     rec.directory, summary(old))
        return rec

    def stop(self, why: str = "requested over the control socket", prefix: str | None = None,
             target: str = "recording") -> Recorder | None:
        """Stop one recording; the stopped one (closed), or None when nothing of that was running.

        Parameters
        ----------
        why : str
            For the log line.
        prefix : str, optional
            Stop the ad-hoc recording only if it is this one (the prefix its start replied).
        target : str
            ``recording`` (the ad-hoc one) or ``archive`` (the ``--record`` archive: only ever
            stopped when asked for by name).
        """
        if target == "archive":
            return self._stop_archive(why)
        if self.adhoc is not None and (prefix is None or self.adhoc.prefix == prefix):
            old, self.adhoc = self.adhoc, None
            self._attach(self.slot(), None)
            old.close()
            rest = "" if self.archive is None else f"; the archive {self.archive.directory}/{self.archive.prefix} continues"
            log.info("recording: stopped %s/%s: %s; %s%s", old.directory, old.prefix, why, summary(old), rest)
            return old
        return None

    def _stop_archive(self, why: str) -> Recorder | None:
        if self.archive is None:
            return None
        old, self.archive = self.archive, None
        self._attach(self.slot(), None)
        old.close()
        log.warning("recording: archive %s/%s stopped: %s; %s", old.directory, old.prefix, why, summary(old))
        return old

    def replace(self, old: Recorder, note: str) -> Recorder | None:
        """A new session in place of ``old``, whose writer died; None if it cannot start (logged)."""
        is_archive = old is self.archive
        try:
            new = self._make(str(old.directory), old.fmt, old.rotate_s)
        except OSError as exc:
            log.error("recording: cannot restart the writer of %s/%s: %s; that recording stopped", old.directory,
                      old.prefix, exc)
            if is_archive:
                self.archive = None
            else:
                self.adhoc = None
            self._attach(self.slot(), None)
            return None
        if is_archive:
            self.archive = new
        else:
            self.adhoc = new
        self._attach(self.slot(fresh=(new,)), note)
        log.warning("recording: %s continues in a new session %s", "archive" if is_archive else "recording",
                    describe(new))
        return new

    def unique_prefix(self, directory: str) -> str:
        """``avis_<now>``, made unique in ``directory``: an ad-hoc recording started within the
        second of another in the same folder (the archive's, by default) must not write into
        its files."""
        taken = {r.prefix for r in self.members() if Path(r.directory) == Path(directory)}
        prefix, n = time.strftime("avis_%Y%m%dT%H%M%S"), 0
        while prefix in taken or any(Path(directory).glob(f"{prefix}_*")):
            n += 1
            prefix = time.strftime("avis_%Y%m%dT%H%M%S") + f"-{n}"
        return prefix

    def members(self) -> tuple[Recorder, ...]:
        return tuple(r for r in (self.adhoc, self.archive) if r is not None)

    def close(self, why: str = "the daemon is stopping") -> None:
        """Close every recorder (after the loop stopped), each with its log line."""
        for role, rec in (("recording", self.adhoc), ("archive", self.archive)):
            if rec is not None:
                rec.close()
                log.info("recording: %s %s/%s stopped: %s; %s", role, rec.directory, rec.prefix, why, summary(rec))
        self.adhoc = self.archive = None
