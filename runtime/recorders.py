"""Several recorders fed by the loop at once: the always-on archive and an ad-hoc recording.

A lab keeps a table's ``avis run --record`` archive running for weeks and records a
measurement beside it (``avis ctl recording start --dir nb``) without a gap in the archive.
:class:`RecorderTee` stands in the loop's one recorder slot and hands every row and every new
segment to each member; each member is an :class:`~avis.runtime.recorder.Recorder` with its own
ring, writer process, directory, format and rotation.

Attaching a tee (``ControlLoop.attach_recorder``) starts a segment with the loop's sidecar: only
the members that have not recorded yet (``fresh``) take that one, so the running archive does
not split its file each time an ad-hoc recording starts or stops; every later segment change
(mode, payload, excitation, fault) goes to all members.
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from avis.runtime.recorder import Recorder


class RecorderTee:
    """The loop's recorder slot filled by several recorders.

    Parameters
    ----------
    members : sequence of Recorder
        Each gets every pushed row. The first is the one :meth:`status` reports at the top
        level (the ad-hoc recording when there is one; the daemon puts it first).
    fresh : sequence of Recorder
        Members that take the segment the attachment starts (those just created).
    roles : sequence of str, optional
        A name per member for :meth:`status` (``recording``, ``archive``).
    """

    def __init__(self, members: Sequence[Recorder], fresh: Sequence[Recorder] = (),
                 roles: Sequence[str] | None = None) -> None:
        if not members:
            raise ValueError("a recorder tee needs at least one recorder")
        self.members = tuple(members)
        self.roles = tuple(roles) if roles is not None else tuple(f"recorder{i}" for i in range(len(members)))
        if len(self.roles) != len(self.members):
            raise ValueError("one role per recorder")
        self._fresh: tuple[Recorder, ...] | None = tuple(fresh)

    # loop side -------------------------------------------------------------------------
    def push(self, tick: int, u: np.ndarray, y: np.ndarray, b: np.ndarray | None, e: np.ndarray,
             fault: float, seq: int = -1) -> None:
        for m in self.members:
            m.push(tick, u, y, b, e, fault, seq)

    def new_segment(self, meta: Mapping[str, Any]) -> None:
        """A new segment in every member; the first call (the attachment's) only in the fresh ones."""
        targets, self._fresh = (self.members if self._fresh is None else self._fresh), None
        for m in targets:
            m.new_segment(meta)

    @property
    def lossless(self) -> bool:
        return all(m.lossless for m in self.members)

    @lossless.setter
    def lossless(self, value: bool) -> None:
        for m in self.members:
            m.lossless = value

    # any thread ------------------------------------------------------------------------
    def status(self) -> dict:
        """The first member's status, with every member's under ``recorders`` (by role)."""
        out = dict(self.members[0].status())
        out["role"] = self.roles[0]
        out["recorders"] = [dict(m.status(), role=r) for m, r in zip(self.members, self.roles)]
        return out

    def close(self, timeout_s: float = 10.0) -> None:
        for m in self.members:
            m.close(timeout_s)
