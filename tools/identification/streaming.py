"""FRFs and transmissibility straight from a recording on disk, in memory that does not grow
with its length.

A recording of hours (7.2 million rows an hour at 2 kHz) does not fit the in-memory path
comfortably; here the file is read block by block (:func:`avis.recording.iter_chunks`, every
check of the reader kept) and each block goes into the Welch accumulators of
:mod:`avis.tools.identification.spectra`. The estimates are those of the in-memory functions
(:func:`~avis.tools.identification.frf.frf_from_recording`,
:func:`~avis.tools.identification.frf.estimate_transmissibility`): the tests compare them.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator, Sequence

import numpy as np

from avis.recording import CHUNK_ROWS, RecordingError, iter_chunks, read_header
from avis.tools.identification.frf import FrfEstimate, estimate_frf_streaming


@dataclass(frozen=True)
class ColumnStats:
    """What one pass over a recording learns about its columns.

    Attributes
    ----------
    path : str
    columns : tuple of str
    meta : dict
        The checked sidecar.
    sample_rate_hz : float
    n_samples : int
    mean, std : ndarray, shape (len(columns),)
        Per column, in the column's unit.
    """

    path: str
    columns: tuple[str, ...]
    meta: dict
    sample_rate_hz: float
    n_samples: int
    mean: np.ndarray
    std: np.ndarray

    def has(self, name: str) -> bool:
        return name in self.columns

    def has_all(self, names: Sequence[str]) -> bool:
        return all(n in self.columns for n in names)

    def std_of(self, name: str) -> float:
        return float(self.std[self.columns.index(name)])


def column_stats(path: str | Path, chunk_rows: int = CHUNK_ROWS) -> ColumnStats:
    """Validate the whole recording and get its length, means and standard deviations.

    The sums are shifted by the first block's mean so that a large offset (a DC level, a time
    column in the thousands of seconds) does not cancel the variance in floating point.
    """
    columns, meta = read_header(path)
    n, shift, s1, s2 = 0, None, 0.0, 0.0
    for _, block in iter_chunks(path, chunk_rows, si=True):
        if shift is None:
            shift = block.mean(axis=0)
        d = block - shift
        s1 = s1 + d.sum(axis=0)
        s2 = s2 + np.einsum("ij,ij->j", d, d)
        n += block.shape[0]
    assert shift is not None  # iter_chunks refuses a recording without samples
    m = s1 / n
    var = np.maximum(s2 / n - m * m, 0.0)
    return ColumnStats(path=str(path), columns=columns, meta=meta, sample_rate_hz=meta["sample_rate_hz"],
                       n_samples=n, mean=shift + m, std=np.sqrt(var))


def block_source(path: str | Path, columns: Sequence[str], names: Sequence[str],
                 transform: Callable[[np.ndarray], np.ndarray] | None = None,
                 chunk_rows: int = CHUNK_ROWS) -> Callable[[], Iterator[np.ndarray]]:
    """A re-iterable source of blocks holding the columns ``names`` (in that order).

    ``transform`` maps each selected block (m, len(names)) to the block the consumer wants.
    """
    missing = [c for c in names if c not in columns]
    if missing:
        raise RecordingError(f"has no column(s) {', '.join(missing)} (columns: {', '.join(columns)})", str(path), 1)
    idx = np.array([columns.index(c) for c in names])

    def source() -> Iterator[np.ndarray]:
        for _, block in iter_chunks(path, chunk_rows, si=True):
            sel = block[:, idx]
            yield sel if transform is None else transform(sel)

    return source


def frf_from_csv(path: str | Path, stats: ColumnStats | None = None,
                 inputs: Sequence[str] = ("u1", "u2", "u3", "u4"),
                 outputs: Sequence[str] = ("y1", "y2", "y3", "y4"), *, use_excitation: bool | None = None,
                 chunk_rows: int = CHUNK_ROWS, **kwargs) -> FrfEstimate:
    """:func:`~avis.tools.identification.frf.frf_from_recording` streamed from the file.

    Parameters
    ----------
    path : str or Path
        The recording's CSV (its sidecar beside it).
    stats : ColumnStats, optional
        From an earlier :func:`column_stats` pass (saves one pass).
    inputs, outputs, use_excitation, **kwargs
        As :func:`~avis.tools.identification.frf.frf_from_recording`.
    """
    stats = column_stats(path, chunk_rows) if stats is None else stats
    e_names = [f"e{c[1:]}" for c in inputs if c.startswith("u")]
    has_e = len(e_names) == len(inputs) and stats.has_all(e_names)
    if use_excitation is None:
        use_excitation = has_e and stats.meta.get("mode") == "closed_loop"
    if use_excitation and not has_e:
        raise KeyError(f"{path}: use_excitation needs columns {', '.join(e_names)}")
    names = (list(e_names) if use_excitation else []) + list(inputs) + list(outputs)
    source = block_source(path, stats.columns, names, chunk_rows=chunk_rows)
    return estimate_frf_streaming(source, stats.n_samples, len(inputs), len(outputs), stats.sample_rate_hz,
                                  with_references=bool(use_excitation), input_names=tuple(inputs),
                                  output_names=tuple(outputs), **kwargs)


def transmissibility_from_csv(path: str | Path, stats: ColumnStats | None = None, *, with_forces: bool = True,
                              chunk_rows: int = CHUNK_ROWS, **kwargs) -> FrfEstimate:
    """:func:`~avis.tools.identification.frf.estimate_transmissibility` streamed from the file.

    Input the mean floor acceleration of b1..b4 (and u1..u4 when ``with_forces``, so their
    share is removed instead of counted as noise: open loop only), output the plate heave z_c as
    the mean of y1..y4 (the seed's actuator points are symmetric about the centroid, eqs. 1-3).
    """
    stats = column_stats(path, chunk_rows) if stats is None else stats
    b, y, u = [f"b{i}" for i in range(1, 5)], [f"y{i}" for i in range(1, 5)], [f"u{i}" for i in range(1, 5)]
    names = b + y + (u if with_forces else [])

    def transform(sel: np.ndarray) -> np.ndarray:
        cols = [sel[:, 0:4].mean(axis=1, keepdims=True)]
        if with_forces:
            cols.append(sel[:, 8:12])
        cols.append(sel[:, 4:8].mean(axis=1, keepdims=True))
        return np.hstack(cols)

    source = block_source(path, stats.columns, names, transform, chunk_rows)
    n_in = 5 if with_forces else 1
    kwargs.setdefault("output_kind", "actuator_accel")
    return estimate_frf_streaming(source, stats.n_samples, n_in, 1, stats.sample_rate_hz,
                                  input_names=("b_mean", *(u if with_forces else ())), output_names=("z_c",),
                                  **kwargs)
