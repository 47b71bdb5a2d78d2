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
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

from avis.runtime.recorder import Recorder
from avis.runtime.recorders import RecorderTee
from avis.runtime.session import repair_dead_archives

log = logging.getLogger("avis.daemon")

#: Trees a recording is never written to: pseudo file systems and the system's own folders (a
#: daemon running as root would otherwise create any folder a client names, /etc/... included).
FORBIDDEN_ROOTS = ("/proc", "/sys", "/dev", "/run", "/boot", "/etc", "/usr", "/bin", "/sbin", "/lib", "/lib32",
                   "/lib64", "/libx32", "/snap")
#: Folders a start may create below the nearest existing one (commissioning's WORK/excite is 1-2).
MAX_NEW_LEVELS = 3
#: Free space a recording needs to start, and below which a dead writer is not restarted [bytes]:
#: a full disk stops the recording with one clear line instead of a writer respawning forever.
MIN_FREE_BYTES = 64 << 20
#: Restarts of one recording's writer within RESTART_WINDOW_S before it is given up.
MAX_RESTARTS = 3
RESTART_WINDOW_S = 60.0


def check_target(directory: str | Path) -> Path:
    """The folder a recording may be written to, created; refuses, before anything is
    started, what cannot work or must not be written.

    Parameters
    ----------
    directory : str or Path
        The folder a client asked for (absolute, or relative to the daemon's working folder).

    Returns
    -------
    Path
        The resolved folder (it exists afterwards).

    Raises
    ------
    OSError
        Naming the folder and the reason: a system or pseudo file system tree, more than
        :data:`MAX_NEW_LEVELS` new folders, not a directory, not writable (a probe file is
        written and removed), less than :data:`MIN_FREE_BYTES` free.
    """
    path = Path(directory).expanduser().resolve()
    for root in FORBIDDEN_ROOTS:
        if path == Path(root) or Path(root) in path.parents:
            raise OSError(f"{path}: recordings are not written under {root} (a system folder)")
    existing, new = path, 0
    while not existing.exists():
        existing, new = existing.parent, new + 1
    if new > MAX_NEW_LEVELS:
        raise OSError(f"{path}: would create {new} new folders below {existing}; create the folder first")
    if not existing.is_dir():
        raise OSError(f"{existing}: is not a directory")
    free = shutil.disk_usage(existing).free
    if free < MIN_FREE_BYTES:
        raise OSError(f"{path}: only {free / 2**20:.0f} MiB free (a recording needs {MIN_FREE_BYTES >> 20} MiB to start)")
    path.mkdir(parents=True, exist_ok=True)
    try:  # writable in fact, not only by its mode bits (a read-only mount, /proc-like trees)
        fd, probe = tempfile.mkstemp(prefix=".avis-probe-", dir=path)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OSError(f"{path}: cannot write there: {exc.strerror or exc}") from None
    return path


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
        self._restarts: dict[str, list[float]] = {"archive": [], "recording": []}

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
        role = "archive" if is_archive else "recording"
        now = time.monotonic()
        recent = [t for t in self._restarts[role] if now - t < RESTART_WINDOW_S] + [now]
        self._restarts[role] = recent
        try:
            free = shutil.disk_usage(old.directory).free
        except OSError:
            free = 0
        try:
            if free < MIN_FREE_BYTES:
                raise OSError(f"only {free / 2**20:.0f} MiB free on its disk (a full disk); start it again once there "
                              "is space")
            if len(recent) > MAX_RESTARTS:
                raise OSError(f"its writer died {len(recent)} times within {RESTART_WINDOW_S:g} s ({old.error}); not "
                              "restarting it again")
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
