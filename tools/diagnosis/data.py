"""What the diagnosis measures from a recording: level segments, FRFs per level and half, noise.

A concealed-effect recording drives all four actuators with uncorrelated random forces at a
few rising levels (linear physics gives the same FRF at every level, nonlinear physics does
not). This module

* finds the level segments from the force rms (or takes ``levels_s`` from the sidecar),
* estimates the MIMO H1 FRF matrix per level and per time half of each level with
  :func:`avis.tools.identification.frf.estimate_frf` (the halves have independent noise: the diagnosis fits on
  one and judges on the other),
* adds what the FRF estimator does not keep but the diagnosis needs (a small adapter): the full
  4 x 4 output-noise cross-spectral matrix G_nn = G_yy - H G_uu H^H and the input matrix G_uu,
  which give the exact covariance of the H1 error, cov(vec dH) = G_uu^-T (x) G_nn / (n_d - q)
  (Bendat & Piersol 9.71). Whitening with it makes e = A dH B unit-variance per entry, so the
  residual can be compared with the noise floor in any sensor combination, including the twist,
  whose noise is much lower than each sensor's (floor motion is rigid-body motion),
* measures, per level, the rms spring deflection and actuator velocity that the equivalent
  linearisation of the nonlinear effects needs (seed eqs. 5-12 map the sensors to the points).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import scipy.signal

from avis.plant import TableParameters, actuator_points_m, interpolation_matrix, point_map, sensor_to_generalized, spring_points_m

from avis.tools.diagnosis.effects import LevelStats
from avis.tools.identification.chain import ALIGN_FROM_SAMPLES, latency_samples
from avis.tools.identification.frf import cross_spectral_matrix, effective_averages, estimate_frf
from avis.recording import Recording
from avis.errors import InputError


class DiagnosisInputError(InputError, ValueError):
    """The recording cannot be diagnosed (missing columns, too short, no excitation)."""


@dataclass(frozen=True)
class Segment:
    """One excitation level: samples [start, stop) and the rms force there."""

    start: int
    stop: int
    force_rms_N: float


@dataclass(frozen=True)
class FrfData:
    """Measured FRFs and their noise, per level l and time half h.

    Attributes
    ----------
    freqs_hz : ndarray, shape (nf,)
    H : ndarray, complex, shape (L, 2, nf, 4, 4)
        H1 estimates y_i / u_j per level and half.
    A, B : ndarray, complex, shape (L, 2, nf, 4, 4)
        Whitening: e = A (H_meas - H_model) B has unit variance per complex entry when the
        model is right (A = sqrt(n_d - q) L_nn^-1, B = L_uu, Cholesky factors).
    noise : ndarray, shape (L, 2, nf, 4, 4)
        Output noise cross-spectral matrices G_nn [(m/s^2)^2 / Hz].
    Suu : ndarray, shape (L, 2, nf, 4, 4)
        Input cross-spectral matrices [N^2 / Hz].
    H_level : ndarray, shape (L, nf, 4, 4)
        H1 per whole level (for plots).
    H_level_std : ndarray, shape (L, nf, 4, 4)
    n_averages : float
        Effective averages per half.
    segments : tuple of Segment
    levels : LevelStats
    sample_rate_hz : float
    nperseg : int
    """

    freqs_hz: np.ndarray
    H: np.ndarray = field(repr=False)
    A: np.ndarray = field(repr=False)
    B: np.ndarray = field(repr=False)
    noise: np.ndarray = field(repr=False)
    Suu: np.ndarray = field(repr=False)
    H_level: np.ndarray = field(repr=False)
    H_level_std: np.ndarray = field(repr=False)
    n_averages: float
    segments: tuple[Segment, ...]
    levels: LevelStats
    sample_rate_hz: float
    nperseg: int
    adc: str = "integrating"
    stated: dict = field(default_factory=dict)
    #: Whole samples by which the readings were advanced against the forces before the FRFs
    #: were estimated (row n holds u[n] and y[n + K]; :func:`reading_lag`). The model FRFs are
    #: multiplied by e^{+j w K T} to match, so every offset the fit reports stays absolute.
    aligned_samples: int = 0

    @property
    def n_levels(self) -> int:
        return len(self.segments)


def find_levels(u: np.ndarray, fs: float, window_s: float = 0.5, jump: float = 1.25,
                min_length_s: float = 4.0) -> list[Segment]:
    """Split a recording into segments of constant excitation level.

    The rms of the forces over ``window_s`` windows is compared window to window; a change by
    more than ``jump`` (ratio) starts a new level. Windows at a boundary are dropped (the level
    step's transient), segments shorter than ``min_length_s`` are dropped.
    """
    n = u.shape[0]
    w = level_window(fs, window_s)
    nwin = n // w
    if nwin < 2:
        raise DiagnosisInputError(f"recording of {n / fs:.2f} s is too short to diagnose")
    rms = np.sqrt(np.mean(u[: nwin * w].reshape(nwin, w, -1) ** 2, axis=(1, 2)))
    return segments_from_rms(rms, w, n, fs, lambda a, b: float(np.sqrt(np.mean(u[a:b] ** 2))), jump, min_length_s)


def level_window(fs: float, window_s: float = 0.5) -> int:
    """Samples per rms window of :func:`find_levels`."""
    return max(int(window_s * fs), 8)


def segments_from_rms(rms: np.ndarray, w: int, n: int, fs: float, segment_rms: Callable[[int, int], float],
                      jump: float = 1.25, min_length_s: float = 4.0) -> list[Segment]:
    """The level segments of :func:`find_levels` from the force rms per window of ``w`` samples.

    ``segment_rms(start, stop)`` gives the rms force over samples [start, stop) (a streamed
    reader computes it from running sums instead of the samples).
    """
    nwin = rms.shape[0]
    if not np.all(rms > 0):
        raise DiagnosisInputError("the actuator forces u1..u4 are zero in part of the recording: nothing excites "
                                  "the table there (diagnosis needs random force on all four actuators)")
    lr = np.log(rms)
    bounds = [0]
    for i in range(1, nwin):
        ref = np.median(lr[bounds[-1]:i])
        if abs(lr[i] - ref) > np.log(jump):
            bounds.append(i)
    bounds.append(nwin)
    segs = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        a2 = a + (1 if a > 0 else 0)  # drop the transition window
        if (b - a2) * w >= min_length_s * fs:
            stop = b * w if b < nwin else n
            segs.append(Segment(a2 * w, stop, segment_rms(a2 * w, stop)))
    if not segs:
        raise DiagnosisInputError(f"too short: no stretch of constant excitation level lasts {min_length_s:g} s "
                                  f"(recording {n / fs:.1f} s)")
    return segs


def segments_from_meta(meta: dict, fs: float, n: int, u: np.ndarray | None) -> list[Segment] | None:
    """Level segments from the sidecar key ``levels_s: [[start, stop], ...]`` (seconds), if present.

    With ``u`` None (a streamed reader, which has not read the samples yet) the segments'
    ``force_rms_N`` is NaN, for the caller to fill in.
    """
    spec = meta.get("levels_s")
    if spec is None and isinstance(meta.get("level_segments"), list):
        # The form `avis simulate` writes: [{start_s, end_s, ...}, ...].
        try:
            spec = [[item["start_s"], item["end_s"]] for item in meta["level_segments"]]
        except (TypeError, KeyError):
            raise DiagnosisInputError("sidecar key level_segments must be a list of {start_s, end_s}") from None
    if spec is None or spec == []:
        return None
    if not isinstance(spec, list):
        raise DiagnosisInputError(f"sidecar key levels_s must be a list of [start_s, stop_s], got {spec!r}")
    segs = []
    for k, item in enumerate(spec):
        try:
            a, b = (int(round(float(v) * fs)) for v in item)
        except (TypeError, ValueError, OverflowError):
            raise DiagnosisInputError(f"sidecar key levels_s[{k}] must be [start_s, stop_s], got {item!r}") from None
        a, b = max(a, 0), min(b, n)
        if b - a < 8:
            raise DiagnosisInputError(f"sidecar key levels_s[{k}] = {item!r} selects no samples")
        segs.append(Segment(a, b, float("nan") if u is None else float(np.sqrt(np.mean(u[a:b] ** 2)))))
    return segs


def _half_spectra(u: np.ndarray, y: np.ndarray, fs: float, nperseg: int,
                  band: tuple[float, float]) -> tuple[Any, ...]:
    est = estimate_frf(u, y, fs, nperseg=nperseg, band_hz=band)
    noverlap = nperseg // 2
    f, Gzu = cross_spectral_matrix(u, np.hstack([u, y]), fs, nperseg, noverlap)
    _, Gyy = cross_spectral_matrix(y, y, fs, nperseg, noverlap)
    keep = np.isin(f, est.freqs_hz)
    Guu, Gyu, Gyy = Gzu[keep, :4, :], Gzu[keep, 4:, :], Gyy[keep]
    n_d = effective_averages(u.shape[0], nperseg, noverlap)
    A, Luu, Gnn = whitening(est.H, Guu, Gyu, Gyy, n_d)
    return est.freqs_hz, est.H, A, Luu, Gnn, Guu, n_d


def whitening(H: np.ndarray, Guu: np.ndarray, Gyu: np.ndarray, Gyy: np.ndarray,
              n_d: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``A``, ``B`` = L_uu and G_nn of :class:`FrfData` for one H1 estimate (module docstring).

    All arrays per line, shape (nf, 4, 4): H the H1 estimate, G_uu, G_yu, G_yy its spectra;
    ``n_d`` the effective averages.
    """
    # Output noise cross-spectral matrix: what the inputs do not explain (the H1 residual).
    Gnn = Gyy - np.einsum("fij,fkj->fik", Gyu, H.conj())
    Gnn = 0.5 * (Gnn + np.conj(np.swapaxes(Gnn, 1, 2)))
    ridge = 1e-9 * np.real(np.einsum("fii->f", Gnn))[:, None, None] * np.eye(4)
    Lnn = np.linalg.cholesky(Gnn + ridge)
    Luu = np.linalg.cholesky(0.5 * (Guu + np.conj(np.swapaxes(Guu, 1, 2))))
    A = np.linalg.inv(Lnn) * np.sqrt(max(n_d - 4.0, 1.0))
    return A, Luu, Gnn


def level_stats(u: np.ndarray, y: np.ndarray, b: np.ndarray | None, fs: float, segments: list[Segment],
                p: TableParameters, band_hz: tuple[float, float] = (1.5, 200.0)) -> LevelStats:
    """rms spring deflection and actuator velocity per level, from the measured accelerations.

    The sensors give the rigid-body accelerations (least squares over the four points, seed
    notes item 5); spring-point and actuator-point accelerations follow from eqs. (5)-(12).
    With floor sensors (b1..b4, under the springs) the floor motion is subtracted (actuator
    base points by eqs. 9-12). Displacement and velocity spectra are the acceleration spectrum
    divided by w^4 and w^2 over ``band_hz`` (the band that carries the deflection; below it the
    integration would only amplify noise).
    """
    points = level_points(p)
    sd, sv = [], []
    for seg in segments:
        zs, za = points(y[seg.start:seg.stop], None if b is None else b[seg.start:seg.stop])
        nper = level_nperseg(zs.shape[0])
        f, Ps = scipy.signal.welch(zs.T, fs=fs, nperseg=nper, axis=-1)
        _, Pa = scipy.signal.welch(za.T, fs=fs, nperseg=nper, axis=-1)
        d, v = deflection_velocity(f, Ps, Pa, band_hz)
        sd.append(d)
        sv.append(v)
    return LevelStats(np.array(sd), np.array(sv), np.array([s.force_rms_N for s in segments]))


def level_nperseg(n_samples: int) -> int:
    """Welch segment of the level statistics: 4096 samples, or the whole level if shorter."""
    return min(4096, n_samples)


def level_points(p: TableParameters) -> Callable[[np.ndarray, np.ndarray | None],
                                                 tuple[np.ndarray, np.ndarray]]:
    """``(y, b) -> (spring-point, actuator-point)`` accelerations relative to the floor, row by row.

    The rigid-body accelerations by least squares over the four sensors (seed notes item 5),
    mapped to the points by eqs. (5)-(12); without floor sensors (b None) the floor is taken
    as still.
    """
    act = actuator_points_m(p.L1_m, p.L2_m, p.a_m)
    S = sensor_to_generalized(act)
    Ts, Ta = point_map(spring_points_m(p.L1_m, p.L2_m)), point_map(act)
    P = interpolation_matrix(p.L1_m, p.a_m)

    def points(y: np.ndarray, b: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        q = y @ S.T
        zs, za = q @ Ts.T, q @ Ta.T
        if b is not None:
            zs, za = zs - b, za - b @ P.T
        return zs, za

    return points


def deflection_velocity(f: np.ndarray, Ps: np.ndarray, Pa: np.ndarray,
                        band_hz: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """rms spring deflection [m] and actuator velocity [m/s] per point from acceleration PSDs.

    ``Ps``, ``Pa``: shape (4, nf) [(m/s^2)^2/Hz] at the spring and actuator points, divided by
    w^4 and w^2 and integrated over ``band_hz``.
    """
    sel = (f >= band_hz[0]) & (f <= band_hz[1])
    w = 2 * np.pi * f[sel]
    df = f[1] - f[0]
    return np.sqrt(np.sum(Ps[:, sel] / w**4, axis=1) * df), np.sqrt(np.sum(Pa[:, sel] / w**2, axis=1) * df)


def prepare(rec: Recording | str | Path, p: TableParameters, *, nperseg: int | None = None,
            band_hz: tuple[float, float] | None = None) -> FrfData:
    """FRFs per level and half, noise, and level statistics of a recording.

    Parameters
    ----------
    rec : Recording, or the path of a recording (CSV or HDF5 archive)
        A path is read block by block (:func:`avis.tools.diagnosis.streamed.prepare_file`), in
        memory that does not grow with the recording's length; the numbers are the same.
    p : TableParameters
    nperseg : int, optional
        FRF segment length (default one second: 1 Hz lines).
    band_hz : (float, float), optional

    Raises
    ------
    DiagnosisInputError
        Missing u1..u4 / y1..y4, a recording too short for the FRF segments, or no excitation.
    """
    if not isinstance(rec, Recording):
        from avis.tools.diagnosis.streamed import prepare_file

        return prepare_file(rec, p, nperseg=nperseg, band_hz=band_hz)
    stated = check_recording(rec.path, rec.columns, rec.meta)
    u, y = rec.signals("u"), rec.signals("y")
    assert u is not None and y is not None  # check_recording
    fs = rec.sample_rate_hz
    try:
        segs = segments_from_meta(rec.meta, fs, rec.n_samples, u) or find_levels(u, fs)
    except DiagnosisInputError as exc:
        raise DiagnosisInputError(f"{rec.path}: {exc}") from None
    nper, band = frf_settings(fs, nperseg, band_hz)
    lag = reading_lag(u, y, fs, nper, band)
    floor = rec.signals("b")
    if lag:
        y, floor = shifted_rows(y, lag), (None if floor is None else shifted_rows(floor, lag))
        segs = clip_segments(segs, lag, u.shape[0])
    halves, wholes = [], []
    for seg in segs:
        check_segment(rec.path, seg, fs, nper)
        per = []
        for a, b in half_bounds(seg):
            try:
                per.append(_half_spectra(u[a:b], y[a:b], fs, nper, band))
            except (ValueError, np.linalg.LinAlgError) as exc:
                raise DiagnosisInputError(f"{rec.path}: cannot estimate FRFs in {a / fs:.1f}-{b / fs:.1f} s: {exc}") from None
        halves.append(per)
        wholes.append(estimate_frf(u[seg.start:seg.stop], y[seg.start:seg.stop], fs, nperseg=nper, band_hz=band))
    levels = level_stats(u, y, floor, fs, segs, p)
    return assemble(halves, wholes, segs, levels, fs, nper, stated, lag)


#: The columns the diagnosis needs.
NEEDED = tuple(f"u{i}" for i in range(1, 5)) + tuple(f"y{i}" for i in range(1, 5))


def check_recording(path: str, columns: tuple[str, ...], meta: dict) -> dict:
    """Refuse what cannot be diagnosed; return the measurement chain the sidecar states.

    Raises
    ------
    DiagnosisInputError
        Missing u1..u4 / y1..y4, a closed-loop recording, a bad measurement-chain key.
    """
    missing = [c for c in NEEDED if c not in columns]
    if missing:
        raise DiagnosisInputError(f"{path}: needs columns u1..u4 and y1..y4; missing {', '.join(missing)}")
    if meta.get("mode") == "closed_loop":
        # Feedback correlates u with the sensor noise: the H1 estimate and its noise model
        # (which the whole judgement rests on) would be biased.
        raise DiagnosisInputError(f"{path}: recorded in closed loop (sidecar mode: closed_loop); the diagnosis "
                                  "needs an open-loop recording (controller off, random force on all four actuators)")
    # How a reading relates to the continuous signal: the simulator's (and an anti-aliased
    # DAQ's) mean over the sample interval unless the sidecar says ``adc: point``.
    return stated_chain(meta, path)


def frf_settings(fs: float, nperseg: int | None, band_hz: tuple[float, float] | None) -> tuple[int, tuple[float, float]]:
    """FRF segment length and band: 1 Hz lines (many averages per half; the fit models the leakage)."""
    nper = nperseg or int(round(fs))
    return nper, band_hz or (0.9 * fs / nper, 0.4 * fs)


def check_segment(path: str, seg: Segment, fs: float, nper: int) -> None:
    """A level must hold 8 FRF segments (4 per half)."""
    if seg.stop - seg.start < 8 * nper:
        raise DiagnosisInputError(f"{path}: level segment {seg.start / fs:.1f}-{seg.stop / fs:.1f} s is "
                                  f"too short for {nper / fs:.2f} s FRF segments (need {8 * nper / fs:.1f} s)")


def half_bounds(seg: Segment) -> tuple[tuple[int, int], tuple[int, int]]:
    """Sample ranges of the two time halves of a level."""
    mid = seg.start + (seg.stop - seg.start) // 2
    return (seg.start, mid), (mid, seg.stop)


def assemble(halves: list, wholes: list, segs: list[Segment], levels: LevelStats, fs: float, nper: int,
             stated: dict, aligned_samples: int = 0) -> FrfData:
    """:class:`FrfData` from the per-half tuples ``(freqs, H, A, B, G_nn, G_uu, n_d)`` and the
    whole-level FRF estimates, per level."""
    n_avg = min(min(h[0][6], h[1][6]) for h in halves)
    # The estimator keeps the lines where the force has power; at the edge of a band-limited
    # excitation that set can differ by a line or two between levels and halves. The fit needs
    # one grid: the lines every estimate kept.
    grids = [x[0] for h in halves for x in h] + [w.freqs_hz for w in wholes]
    freqs = functools.reduce(np.intersect1d, grids)
    if freqs.size < 0.5 * min(g.size for g in grids):
        raise DiagnosisInputError(f"the excited lines differ between levels and time halves (only {freqs.size} of "
                                  f"{max(g.size for g in grids)} in common): the excitation's spectrum changes over "
                                  "the record; the diagnosis needs one stationary spectrum per level")

    def on(f: np.ndarray, a: np.ndarray) -> np.ndarray:
        return a[np.isin(f, freqs)]

    def per_half(k: int) -> np.ndarray:
        return np.array([[on(x[0], x[k]) for x in h] for h in halves])

    return FrfData(freqs_hz=freqs, H=per_half(1), A=per_half(2), B=per_half(3), noise=per_half(4), Suu=per_half(5),
                   H_level=np.array([on(w.freqs_hz, w.H) for w in wholes]),
                   H_level_std=np.array([on(w.freqs_hz, w.H_std) for w in wholes]),
                   n_averages=float(n_avg), segments=tuple(segs), levels=levels, sample_rate_hz=fs, nperseg=nper,
                   adc=stated.get("adc", "integrating"), stated=stated, aligned_samples=int(aligned_samples))


#: Seconds of the recording from which the readings' latency is estimated.
LATENCY_WINDOW_S = 60.0


def reading_lag(u: np.ndarray, y: np.ndarray, fs: float, nper: int, band: tuple[float, float]) -> int:
    """Whole samples K to advance the readings by before the FRFs (0 when |K| is below
    :data:`~avis.tools.identification.chain.ALIGN_FROM_SAMPLES`).

    K is the collocated pairs' lag (:func:`~avis.tools.identification.chain.latency_samples`,
    on the first :data:`LATENCY_WINDOW_S`) less the recording format's own one row. The mass
    line is looked at from 20 Hz, above the suspension modes.
    """
    n = min(u.shape[0], int(LATENCY_WINDOW_S * fs))
    if n < 2 * nper:
        return 0
    f, G = cross_spectral_matrix(u[:n], y[:n], fs, nper, nper // 2)
    S = np.stack([G[:, i, i] for i in range(4)], axis=1)
    k = latency_samples(S, f, fs, (max(band[0], 20.0), band[1])) - 1
    return k if abs(k) >= ALIGN_FROM_SAMPLES else 0


def shifted_rows(a: np.ndarray, lag: int) -> np.ndarray:
    """a[n + lag] in row n; the rows without a partner are NaN (:func:`clip_segments` keeps
    every analysis away from them)."""
    out = np.full_like(np.asarray(a, float), np.nan)
    if abs(lag) >= a.shape[0]:
        return out
    if lag >= 0:
        out[: a.shape[0] - lag] = a[lag:]
    else:
        out[-lag:] = a[: a.shape[0] + lag]
    return out


def clip_segments(segs: list[Segment], lag: int, n: int) -> list[Segment]:
    """The level segments inside the rows that have both a force and its realigned reading."""
    lo, hi = max(0, -lag), n - max(0, lag)
    return [Segment(max(s.start, lo), min(s.stop, hi), s.force_rms_N) for s in segs if min(s.stop, hi) > max(s.start, lo)]


#: Sidecar keys that state the measurement chain (avis.plant.measurement).
CHAIN_KEYS = ("adc", "timing_offset_samples", "antialias_hz", "antialias_order")


def stated_chain(meta: dict, where: str) -> dict:
    """The measurement chain the sidecar states (only the keys present), validated.

    ``adc``: integrating or point; ``timing_offset_samples``: a number in (-1, 64];
    ``antialias_hz``: a positive number or null (no filter); ``antialias_order``: 2..8.
    """
    out: dict = {}
    if "adc" in meta:
        if meta["adc"] not in ("integrating", "point"):
            raise DiagnosisInputError(f"{where}: sidecar key adc must be integrating or point, got {meta['adc']!r}")
        out["adc"] = meta["adc"]
    if "timing_offset_samples" in meta:
        v = meta["timing_offset_samples"]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not -1.0 < float(v) <= 64.0:
            raise DiagnosisInputError(f"{where}: sidecar key timing_offset_samples must be a number in (-1, 64], "
                                      f"got {v!r}")
        out["timing_offset_samples"] = float(v)
    if "antialias_hz" in meta:
        v = meta["antialias_hz"]
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not float(v) > 0):
            raise DiagnosisInputError(f"{where}: sidecar key antialias_hz must be a positive number or null, got {v!r}")
        out["antialias_hz"] = None if v is None else float(v)
    if "antialias_order" in meta:
        v = meta["antialias_order"]
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or not 2 <= v <= 8):
            raise DiagnosisInputError(f"{where}: sidecar key antialias_order must be an integer 2..8 or null, got {v!r}")
        out["antialias_order"] = v
    if (out.get("antialias_hz") is None) != (out.get("antialias_order") is None) and (
            "antialias_hz" in out or "antialias_order" in out):
        raise DiagnosisInputError(f"{where}: sidecar keys antialias_hz and antialias_order go together")
    return out
