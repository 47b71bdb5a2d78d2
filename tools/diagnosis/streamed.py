""":func:`avis.tools.diagnosis.data.prepare` read from disk block by block, in bounded memory.

An hour at 2 kHz is 7.2 million rows (1.6 GB of CSV); the in-memory path would hold all of it
several times over. Here the recording (CSV or HDF5 archive) is read twice with
:func:`avis.recording.iter_chunks`, every check of the reader kept, in SI by the sidecar's
``units`` and ``calibration`` (:mod:`avis.units`, as ``read_recording(si=True)`` for the
in-memory path):

1. the force rms per level window (running sums of u^2) -> the level segments of
   :func:`~avis.tools.diagnosis.data.find_levels` (or the sidecar's ``levels_s``), and the
   recording's length;
2. every block goes into the Welch accumulators of :mod:`avis.tools.identification.spectra`
   whose sample range it overlaps: per level the two time halves and the whole level (u, y:
   H1, G_nn, G_uu), and the spring- and actuator-point accelerations of the level statistics.

What is held is one block, the window sums (one float per 0.5 s) and a few accumulators of
(nperseg/2 + 1) x 8 x 8 per level: independent of the length. The results are those of the
in-memory path to rounding (the tests compare both on the same recording).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from avis.plant import TableParameters

from avis.errors import LocatedError
from avis.recording import CHUNK_ROWS, iter_chunks, read_header
from avis.tools.diagnosis.data import (
    LATENCY_WINDOW_S, NEEDED, DiagnosisInputError, FrfData, Segment, assemble, check_recording, check_segment,
    clip_segments, deflection_velocity, frf_settings, half_bounds, level_nperseg, level_points, level_window,
    reading_lag, segments_from_meta, segments_from_rms, whitening,
)
from avis.tools.diagnosis.effects import LevelStats
from avis.tools.identification.frf import FrfEstimate, frf_from_cross_spectra
from avis.tools.identification.spectra import CrossSpectraAccumulator, effective_averages


@dataclass
class _Span:
    """Rows [start, stop) of one view of the samples, fed to ``add``.

    ``view``: ``"uy"`` the columns u1..u4, y1..y4; ``"points"`` the spring- and actuator-point
    accelerations of the level statistics (8 columns); ``"u"`` the forces.
    """

    start: int
    stop: int
    view: str
    add: Callable[[np.ndarray], None]


def prepare_file(path: str | Path, p: TableParameters, *, nperseg: int | None = None,
                 band_hz: tuple[float, float] | None = None, chunk_rows: int = CHUNK_ROWS) -> FrfData:
    """:func:`~avis.tools.diagnosis.data.prepare` of the recording at ``path``, streamed.

    Raises
    ------
    DiagnosisInputError
        As :func:`~avis.tools.diagnosis.data.prepare`, and for a recording the reader refuses
        (the message names file, line and column).
    """
    name = str(path)
    try:
        columns, meta = read_header(path)
        stated = check_recording(name, columns, meta)
        fs = float(meta["sample_rate_hz"])
        col = {c: i for i, c in enumerate(columns)}
        iu = np.array([col[c] for c in NEEDED[:4]])
        iy = np.array([col[c] for c in NEEDED[4:]])
        b_names = [f"b{i}" for i in range(1, 5)]
        ib = np.array([col[c] for c in b_names]) if all(c in col for c in b_names) else None
        head: list[np.ndarray] = []
        segs, n = _segments(path, meta, fs, iu, chunk_rows, head, iy)
        nper, band = frf_settings(fs, nperseg, band_hz)
        first = np.concatenate(head)
        lag = reading_lag(first[:, :4], first[:, 4:], fs, nper, band)
        if lag:
            segs = clip_segments(segs, lag, n)
        for seg in segs:
            check_segment(name, seg, fs, nper)
        return _accumulate(path, p, segs, fs, nper, band, stated, iu, iy, ib, chunk_rows, lag)
    except LocatedError as exc:  # the reader's (file, line, column) and the units' (sidecar, column)
        raise DiagnosisInputError(str(exc)) from None


def _segments(path: str | Path, meta: dict, fs: float, iu: np.ndarray, chunk_rows: int, head: list[np.ndarray],
              iy: np.ndarray) -> tuple[list[Segment], int]:
    """Pass 1: the level segments from the force rms per window (or the sidecar's), and the
    number of rows; the first :data:`LATENCY_WINDOW_S` of u and y appended to ``head`` (for
    :func:`~avis.tools.diagnosis.data.reading_lag`)."""
    want = int(LATENCY_WINDOW_S * fs)
    uy = np.concatenate([iu, iy])
    w = level_window(fs)
    sums: list[np.ndarray] = []  # sum of u^2 over each complete window
    carry = np.empty(0)  # per-row sums of u^2 of a window not yet complete
    n = 0
    for _, block in iter_chunks(path, chunk_rows, si=True):
        if n < want:
            head.append(block[: want - n, uy])
        r = np.concatenate([carry, np.einsum("ij,ij->i", block[:, iu], block[:, iu])])
        k = r.shape[0] // w
        sums.append(r[: k * w].reshape(k, w).sum(axis=1))
        carry = r[k * w:]
        n += block.shape[0]
    win = np.concatenate(sums)
    tail = float(carry.sum())
    name = str(path)
    try:
        from_meta = segments_from_meta(meta, fs, n, None)
    except DiagnosisInputError as exc:
        raise DiagnosisInputError(f"{name}: {exc}") from None
    if from_meta:
        return from_meta, n  # force_rms_N filled in by pass 2
    if win.shape[0] < 2:
        raise DiagnosisInputError(f"{name}: recording of {n / fs:.2f} s is too short to diagnose")
    nwin = win.shape[0]

    def segment_rms(a: int, b: int) -> float:
        # Segments start and (but the last) end on window bounds; the last may take the tail.
        total = float(win[a // w: min(b // w, nwin)].sum()) + (tail if b > nwin * w else 0.0)
        return float(np.sqrt(total / (4 * (b - a))))

    try:
        return segments_from_rms(np.sqrt(win / (4 * w)), w, n, fs, segment_rms), n
    except DiagnosisInputError as exc:
        raise DiagnosisInputError(f"{name}: {exc}") from None


def _realigned(chunks: Iterator[tuple[int, np.ndarray]], cols: np.ndarray, lag: int) -> Iterator[tuple[int, np.ndarray]]:
    """Blocks with the columns ``cols`` (the readings) taken ``lag`` rows later, labelled by
    the force's row: row n holds u[n] and y[n + lag], as
    :func:`~avis.tools.diagnosis.data.shifted_rows` does in memory. Rows without a partner are
    not yielded.

    A positive lag delays the other columns by ``lag`` rows (the reading arrives later), a
    negative one the readings by ``-lag``; either way ``|lag|`` rows are carried between blocks.
    """
    d = abs(lag)
    if d == 0:
        yield from chunks
        return
    delayed: np.ndarray | None = None
    carry: np.ndarray | None = None
    for j0, block in chunks:
        if delayed is None:
            delayed = np.setdiff1d(np.arange(block.shape[1]), cols) if lag > 0 else np.asarray(cols)
            carry = np.empty((0, delayed.size))
        assert carry is not None
        g = np.concatenate([carry, block[:, delayed]])  # rows [j0 - len(carry), j0 + m)
        m = block.shape[0]
        base = j0 - carry.shape[0]
        start = max(j0, d)  # the first input row whose delayed partner exists
        if start < j0 + m:
            out = block[start - j0:].copy()
            out[:, delayed] = g[start - d - base: j0 + m - d - base]
            yield (start - d if lag > 0 else start), out
        carry = g[max(g.shape[0] - d, 0):]


def _accumulate(path: str | Path, p: TableParameters, segs: list[Segment], fs: float, nper: int,
                band: tuple[float, float], stated: dict, iu: np.ndarray, iy: np.ndarray, ib: np.ndarray | None,
                chunk_rows: int, lag: int = 0) -> FrfData:
    """Pass 2: spectra per level and half, level statistics, and the force rms per level
    (the readings realigned by ``lag`` rows, :func:`_realigned`)."""
    name = str(path)
    uy = np.concatenate([iu, iy])
    points = level_points(p)
    # Welch overlap of the H1 estimate (estimate_frf: round(overlap * nperseg)) and of the
    # noise spectra (cross_spectral_matrix: nperseg // 2): one accumulator when they agree.
    ov_frf, ov_noise = int(round(0.5 * nper)), nper // 2
    spans: list[_Span] = []
    halves: list[list[tuple[CrossSpectraAccumulator, CrossSpectraAccumulator]]] = []
    wholes: list[CrossSpectraAccumulator] = []
    stats: list[CrossSpectraAccumulator] = []
    force_sq = np.zeros(len(segs))
    for k, seg in enumerate(segs):
        per = []
        for a, b in half_bounds(seg):
            frf = CrossSpectraAccumulator(8, fs, nper, ov_frf)
            spans.append(_Span(a, b, "uy", frf.add))
            noise = frf
            if ov_noise != ov_frf:
                noise = CrossSpectraAccumulator(8, fs, nper, ov_noise)
                spans.append(_Span(a, b, "uy", noise.add))
            per.append((frf, noise))
        halves.append(per)
        wholes.append(CrossSpectraAccumulator(8, fs, nper, ov_frf))
        spans.append(_Span(seg.start, seg.stop, "uy", wholes[-1].add))
        lp = level_nperseg(seg.stop - seg.start)
        stats.append(CrossSpectraAccumulator(8, fs, lp, lp // 2))  # scipy.signal.welch's defaults
        spans.append(_Span(seg.start, seg.stop, "points", stats[-1].add))
        spans.append(_Span(seg.start, seg.stop, "u", _adder(force_sq, k)))
    readings = iy if ib is None else np.concatenate([iy, ib])
    for c0, block in _realigned(iter_chunks(path, chunk_rows, si=True), readings, lag):
        c1 = c0 + block.shape[0]
        views: dict[str, np.ndarray] = {}
        for sp in spans:
            lo, hi = max(sp.start, c0), min(sp.stop, c1)
            if lo >= hi:
                continue
            if sp.view not in views:
                if sp.view == "points":
                    zs, za = points(block[:, iy], None if ib is None else block[:, ib])
                    views["points"] = np.hstack([zs, za])
                else:
                    views[sp.view] = block[:, uy if sp.view == "uy" else iu]
            sp.add(views[sp.view][lo - c0: hi - c0])
    segs = [Segment(s.start, s.stop, float(np.sqrt(force_sq[k] / (4 * (s.stop - s.start)))))
            for k, s in enumerate(segs)]
    out_halves, out_wholes = [], []
    for seg, per, whole in zip(segs, halves, wholes):
        rows = []
        for (a, b), (frf, noise) in zip(half_bounds(seg), per):
            try:
                rows.append(_half(frf, noise, b - a, fs, band))
            except (ValueError, np.linalg.LinAlgError) as exc:
                raise DiagnosisInputError(f"{name}: cannot estimate FRFs in {a / fs:.1f}-{b / fs:.1f} s: {exc}") from None
        out_halves.append(rows)
        out_wholes.append(_h1(whole, seg.stop - seg.start, fs, band))
    sd, sv = [], []
    for acc in stats:
        spec = acc.result()
        d, v = deflection_velocity(spec.freqs_hz, spec.auto(slice(0, 4)).T, spec.auto(slice(4, 8)).T, (1.5, 200.0))
        sd.append(d)
        sv.append(v)
    levels = LevelStats(np.array(sd), np.array(sv), np.array([s.force_rms_N for s in segs]))
    return assemble(out_halves, out_wholes, segs, levels, fs, nper, stated, lag)


def _adder(total: np.ndarray, k: int) -> Callable[[np.ndarray], None]:
    """Adds the sum of squares of a block to ``total[k]``."""

    def add(block: np.ndarray) -> None:
        total[k] += float(np.einsum("ij,ij->", block, block))

    return add


def _h1(acc: CrossSpectraAccumulator, n: int, fs: float, band: tuple[float, float]) -> FrfEstimate:
    """The H1 estimate :func:`~avis.tools.identification.frf.estimate_frf` gives on the same samples."""
    est = frf_from_cross_spectra(acc.result(), n, 4, 4, fs, band_hz=band)
    if est is None:
        # The in-memory estimator would switch to the rectangular window here (a periodic
        # excitation); the diagnosis's noise model rests on a random one.
        raise ValueError("the forces are a line spectrum (periodic excitation); the diagnosis needs random force "
                         "on all four actuators")
    return est


def _half(frf: CrossSpectraAccumulator, noise: CrossSpectraAccumulator, n: int, fs: float,
          band: tuple[float, float]) -> tuple:
    """``(freqs, H, A, B, G_nn, G_uu, n_d)`` of one time half, as the in-memory path's."""
    est = _h1(frf, n, fs, band)
    sp = noise.result()
    keep = np.isin(sp.freqs_hz, est.freqs_hz)
    S = sp.S[keep]
    Guu, Gyu, Gyy = S[:, :4, :4], S[:, 4:, :4], S[:, 4:, 4:]
    n_d = effective_averages(n, noise.nperseg, noise.noverlap)
    A, Luu, Gnn = whitening(est.H, Guu, Gyu, Gyy, n_d)
    return est.freqs_hz, est.H, A, Luu, Gnn, Guu, n_d
