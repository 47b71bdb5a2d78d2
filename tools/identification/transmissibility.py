"""Measured transmissibility from the runtime's own recordings (the demo and the HIL tests).

Transmissibility is the seed's 4 z_c / (d1 + d2 + d3 + d4) (section 6.2.2), measured with
accelerometers as the same ratio of accelerations (seed-notes item 8): input the mean floor
acceleration b, output the plate heave z_c fitted from y1..y4; the H1 estimator (cross
spectrum over auto spectrum, Welch averaging) of avis.tools.identification.frf. The floor is the only
exogenous input, so H1 stays unbiased in closed loop too (sensor noise enters y only).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from avis.plant import actuator_points_m
from avis.tools.identification.frf import FrfEstimate, estimate_frf
from avis.recording import Recording


@dataclass(frozen=True)
class MeasuredTransmissibility:
    """Transmissibility measured from one or more recording segments.

    Attributes
    ----------
    freqs_hz : ndarray
    T : ndarray, complex
        Plate heave acceleration over floor acceleration [-].
    coherence : ndarray
    seconds : float
        Data used [s].
    label : str
    nperseg : int
        Welch segment length used [samples] (frequency resolution = rate / nperseg).
    """

    freqs_hz: np.ndarray
    T: np.ndarray
    coherence: np.ndarray
    seconds: float
    label: str
    nperseg: int = 4096

    def db_at(self, f_hz: float, width_hz: float = 0.0) -> float:
        """|T| in dB at ``f_hz`` (mean magnitude over +-width_hz when given)."""
        if width_hz > 0:
            sel = np.abs(self.freqs_hz - f_hz) <= width_hz
            if sel.any():
                return float(20 * np.log10(np.mean(np.abs(self.T[sel]))))
        i = int(np.argmin(np.abs(self.freqs_hz - f_hz)))
        return float(20 * np.log10(np.abs(self.T[i])))

    def peak(self, band_hz: tuple[float, float] = (1.0, 40.0)) -> tuple[float, float]:
        """(frequency [Hz], |T| [dB]) of the largest |T| inside ``band_hz``."""
        sel = (self.freqs_hz >= band_hz[0]) & (self.freqs_hz <= band_hz[1])
        i = int(np.argmax(np.abs(self.T[sel])))
        return float(self.freqs_hz[sel][i]), float(20 * np.log10(np.abs(self.T[sel][i])))


def select_segments(recordings: Sequence[Recording], where: Callable[[dict], bool]) -> list[Recording]:
    """Segments whose sidecar satisfies ``where(meta)``."""
    return [r for r in recordings if where(r.meta)]


def measure_transmissibility(recordings: Sequence[Recording], label: str, skip_s: float = 1.0,
                             nperseg: int = 4096, band_hz: tuple[float, float] = (1.0, 200.0),
                             geometry: tuple[float, float, float] | None = None) -> MeasuredTransmissibility:
    """Transmissibility from segments (their first ``skip_s`` dropped: switching transients).

    Segments are concatenated after trimming; each is at least one Welch segment long or it is
    left out, and a seam costs at most one segment's worth of slightly biased averages. With
    little data the segment length is halved (down to 512) to keep four averages.

    Raises
    ------
    ValueError
        When the segments lack b1..b4 or y1..y4, or hold too little data.
    """
    pts = actuator_points_m(*geometry) if geometry is not None else None
    pieces = []
    for r in recordings:
        b, y = r.signals("b"), r.signals("y")
        if b is None or y is None:
            raise ValueError(f"{r.path}: needs b1..b4 and y1..y4 for a transmissibility")
        keep = r.t >= skip_s
        if "fault" in r.columns:
            keep &= r.column("fault") == 0
        pieces.append((b[keep], y[keep]))
    # Shorter data (a loaded machine skips slots, a short run): halve the Welch segment until
    # there are at least four per record, down to 512 samples (~4 Hz lines at 2 kHz).
    total = sum(p[0].shape[0] for p in pieces)
    while nperseg > 512 and total < 4 * nperseg:
        nperseg //= 2
    bs = [p[0] for p in pieces if p[0].shape[0] >= nperseg]
    ys = [p[1] for p in pieces if p[0].shape[0] >= nperseg]
    if not bs:
        raise ValueError(f"{label}: too little data ({total} samples after skipping {skip_s} s of each segment)")
    b = np.concatenate(bs)
    y = np.concatenate(ys)
    fs = recordings[0].sample_rate_hz
    est = estimate_transmissibility(b, y, fs, sensor_points_m=pts, nperseg=nperseg, band_hz=band_hz)
    return MeasuredTransmissibility(est.freqs_hz, est.H[:, 0, 0], est.coherence[:, 0, 0], b.shape[0] / fs, label,
                                    nperseg)


def isolation_at_resonance(passive: MeasuredTransmissibility, active: MeasuredTransmissibility,
                           width_hz: float = 0.5) -> dict:
    """How much the active loop lowers |T| at the passive mount resonance.

    Returns
    -------
    dict
        ``resonance_hz`` (passive peak), ``passive_db`` and ``active_db`` there (mean over
        +-width_hz) and ``reduction_db`` = passive - active.
    """
    f0, _ = passive.peak()
    p_db = passive.db_at(f0, width_hz)
    a_db = active.db_at(f0, width_hz)
    return {"resonance_hz": f0, "passive_db": p_db, "active_db": a_db, "reduction_db": p_db - a_db}


def estimate_transmissibility(base_accel: np.ndarray, accel: np.ndarray, sample_rate_hz: float, *,
                              sensor_points_m: np.ndarray | None = None, forces: np.ndarray | None = None,
                              **kwargs) -> FrfEstimate:
    """Measured transmissibility 4 z_c / (d1 + d2 + d3 + d4) (seed section 6.2.2, notes item 8).

    Parameters
    ----------
    base_accel : ndarray, shape (n, 4)
        Floor accelerations b1..b4 under the springs [m/s^2]; their mean is the floor heave.
    accel : ndarray, shape (n, 4)
        Plate accelerations y1..y4 [m/s^2]; z_c is their rigid-body fit (eqs. 1-3).
    sensor_points_m : ndarray, shape (4, 2), optional
        Where y1..y4 sit (default: the seed's actuator points are symmetric about the
        centroid, so z_c is the mean of the four readings).
    forces : ndarray, shape (n, 4), optional
        Actuator forces recorded at the same time; included as further inputs so that their
        contribution is removed from the estimate instead of counted as noise (they must not
        be a function of the plate motion, i.e. open loop).

    Returns
    -------
    FrfEstimate
        One output (``z_c``) per input (``b_mean`` first, then the forces), acceleration ratio
        [-] in column 0, with coherence and confidence band.
    """
    base_accel = np.asarray(base_accel, float)
    accel = np.asarray(accel, float)
    b = base_accel.mean(axis=1) if base_accel.ndim == 2 else base_accel
    if sensor_points_m is None:
        zc = accel.mean(axis=1)
    else:
        from avis.plant import sensor_to_generalized

        zc = accel @ sensor_to_generalized(sensor_points_m)[0]
    inputs = b[:, None]
    names = ["b_mean"]
    if forces is not None:
        inputs = np.column_stack([inputs, np.asarray(forces, float)])
        names += [f"u{j + 1}" for j in range(np.asarray(forces).shape[1])]
    kwargs.setdefault("output_kind", "actuator_accel")
    return estimate_frf(inputs, zc[:, None], sample_rate_hz, input_names=tuple(names), output_names=("z_c",),
                        **kwargs)
