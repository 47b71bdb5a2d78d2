"""The fault schedule of an emulator run: which fault hits which sample, and a log of each one
injected (the test's ground truth of what broke when).

Faults are scheduled by sample number, not time, so a lockstep HIL run is deterministic and a
test knows exactly which sample a fault hit.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from typing import Any

FAULT_KINDS = ("drop", "corrupt", "stale", "duplicate", "delay", "late", "garbage", "bus_error", "silent", "unplug")


@dataclass(frozen=True)
class Fault:
    """One scheduled fault.

    Attributes
    ----------
    kind : str
        drop (first frame of a sample not sent), corrupt (one bit flipped after the checksum),
        stale (counter / sequence not advanced), duplicate (sample sent twice), delay (sample
        held back and sent after the next one), late (sample held back and sent just before
        the next one: a node or link stalled for longer than the host's read timeout, which
        keeps the order), garbage (random bytes on the line / a frame of
        random bytes), bus_error (CAN error frame), silent (no answers for ``seconds``),
        unplug (port closed for ``seconds``, then a new one at the same path).
    at_sample : int
        First sample affected (0-based, counting samples the emulator produced).
    count : int
        Number of consecutive samples affected (per-sample kinds).
    seconds : float
        Duration of silent / unplug [s] of wall time (no samples are produced meanwhile).
    """

    kind: str
    at_sample: int
    count: int = 1
    seconds: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault kind {self.kind!r}; known: {', '.join(FAULT_KINDS)}")
        if self.at_sample < 0 or self.count < 1 or self.seconds < 0:
            raise ValueError(f"fault {self.kind}: at_sample >= 0, count >= 1, seconds >= 0 required")

    def hits(self, sample: int) -> bool:
        return self.at_sample <= sample < self.at_sample + self.count

    @classmethod
    def parse(cls, text: str) -> "Fault":
        """``kind:at_sample[:count]`` or, for silent/unplug, ``kind:at_sample:seconds``."""
        parts = text.split(":")
        if len(parts) not in (2, 3):
            raise ValueError(f"fault {text!r}: expected kind:at_sample[:count|seconds]")
        kind = parts[0].strip()
        try:
            at = int(parts[1])
            if kind in ("silent", "unplug"):
                return cls(kind, at, 1, float(parts[2]) if len(parts) == 3 else 0.5)
            return cls(kind, at, int(parts[2]) if len(parts) == 3 else 1)
        except ValueError as exc:
            raise ValueError(f"fault {text!r}: {exc}") from None


@dataclass
class FaultPlan:
    """The faults of one emulator run, and a log of when each was injected."""

    faults: tuple[Fault, ...] = ()
    log: list[dict[str, Any]] = field(default_factory=list)
    _reported: set[tuple[int, int]] = field(default_factory=set)

    def active(self, kind: str, sample: int) -> Fault | None:
        for i, f in enumerate(self.faults):
            if f.kind == kind and f.hits(sample):
                if (i, sample) not in self._reported:
                    self._reported.add((i, sample))
                    self.log.append({"kind": kind, "sample": sample, "wall_s": time.time()})
                return f
        return None


def write_events(path: str | None, faults: FaultPlan, done: int) -> int:
    """Append the fault-log entries after the first ``done`` to ``path`` (JSON lines)."""
    if path and len(faults.log) > done:
        with open(path, "a", encoding="utf-8") as fh:
            for ev in faults.log[done:]:
                fh.write(json.dumps(ev) + "\n")
    return len(faults.log)
