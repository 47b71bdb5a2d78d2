"""What the live view shows, computed from the tap's rows in the web process (off the hot path).

- :class:`TraceDecimator`: every recorded signal for the scope (plate y1..y4, floor b1..b4,
  forces u1..u4, excitation e1..e4, the fault flag) and the plate's rigid-body coordinates
  (heave z_c and tilts phi_x, phi_y by the least-squares fit of seed eq. 4, and the twist: the
  residual no rigid motion produces), low-pass filtered (Butterworth, state carried across
  blocks) and kept every ``factor``-th sample, so a trace at 200 samples/s shows no aliased
  content from the 2 kHz loop.
- :func:`amplitude_spectra`: Welch amplitude spectral densities of y and u over the last
  seconds, thinned onto a log grid for plotting.
- :class:`OnlineTransmissibility`: the floor-to-plate transmissibility 4 z_c / sum(d_i) (seed
  section 6.2.2, measured as accelerations, seed-notes item 8) estimated online with the H1
  estimator: each new Hann-windowed segment (50 % overlap) adds its cross and auto spectra to
  the running sums of the current regime: mode, payload and what drives the table (the floor
  only, or the actuators' excitation on top). A regime change starts a new estimate after a
  settling time; the last estimate of each side (passive / active, floor only / excited) is
  kept, so a commissioning excitation never replaces the clean floor-driven curve (with the
  actuators driving the plate, plate over floor heave is no transmissibility: it read 25 dB
  below the model above 100 Hz). A floor-only regime also drops any row whose excitation
  column is non-zero (the status that names the regime lags the loop by up to 0.25 s). z_c is the least-squares rigid-body fit of the four sensors (seed eq. 4); the
  floor heave is the mean of b1..b4. Rows with a latched fault are left out.
- :func:`model_curves`: the model's prediction for the same ratio, passive and per active mode,
  from the controller designs' sampled-loop analysis (avis.controllers).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.signal

from avis.plant import actuator_points_m, sensor_to_generalized, twist_residual_vector
from avis.runtime.service.web_tap import _IB, _IE, _IFAULT, _IU, _IY

#: Signal groups of a trace message, four channels each, in the tap's column order.
GROUPS = {"u": _IU, "y": _IY, "b": _IB, "e": _IE}
#: The plate's rigid-body and twist coordinates (``g``), with their units.
GENERALIZED = (("heave", "m/s^2"), ("tilt_x", "rad/s^2"), ("tilt_y", "rad/s^2"), ("twist", "m/s^2"))


def generalized_map(points_m: np.ndarray) -> np.ndarray:
    """(4, 4) map from y1..y4 to [z_c, phi_x, phi_y, twist]: the rigid-body least-squares fit
    (seed eq. 4, :func:`avis.plant.sensor_to_generalized`) and the twist residual.

    Parameters
    ----------
    points_m : ndarray, shape (4, 2)
        Sensor points [m].
    """
    return np.vstack([sensor_to_generalized(points_m), twist_residual_vector(points_m)[None, :]])


class TraceDecimator:
    """Anti-aliased decimation of every recorded signal for display.

    Parameters
    ----------
    rate_hz : float
        Loop rate [Hz].
    display_hz : float
        Wanted output rate [Hz]; the factor is ``round(rate_hz / display_hz)`` (at least 1).
    """

    def __init__(self, rate_hz: float, display_hz: float = 200.0) -> None:
        self.rate_hz = float(rate_hz)
        self.factor = max(1, int(round(rate_hz / display_hz)))
        self.out_rate_hz = rate_hz / self.factor
        # Corner at 0.4 x the output rate: below its Nyquist frequency with a 4th-order margin.
        self._sos = scipy.signal.butter(4, 0.4 * self.out_rate_hz, fs=rate_hz, output="sos") if self.factor > 1 else None
        self._zi: np.ndarray | None = None
        self._phase = 0
        self._cols = np.concatenate([np.arange(i, i + 4) for i in GROUPS.values()])
        #: y -> [z_c, phi_x, phi_y, twist] once the payload's geometry is known (None before).
        self.gmap: np.ndarray | None = None

    def set_geometry(self, points_m: np.ndarray) -> None:
        """The payload's sensor points [m] (4, 2): from now on messages carry ``g``."""
        self.gmap = generalized_map(points_m)

    def feed(self, rows: np.ndarray) -> dict[str, Any]:
        """Decimated ``t`` [s] and, four lists each, ``y``, ``u``, ``b``, ``e`` and (with a
        geometry) ``g``; ``fault`` (1 while latched) at the same samples."""
        keep = np.arange((-self._phase) % self.factor, rows.shape[0], self.factor)
        if rows.shape[0] == 0:
            sel = np.zeros((0, 16))
        else:
            x = rows[:, self._cols]
            if self._sos is not None:
                if self._zi is None:
                    self._zi = scipy.signal.sosfilt_zi(self._sos)[:, :, None] * x[0]
                x, self._zi = scipy.signal.sosfilt(self._sos, x, axis=0, zi=self._zi)
            self._phase = (self._phase + rows.shape[0]) % self.factor
            sel = x[keep]
        out: dict[str, Any] = {"t": (rows[keep, 0] / self.rate_hz).tolist()}
        for k, name in enumerate(GROUPS):
            out[name] = sel[:, 4 * k:4 * k + 4].T.tolist()
        if self.gmap is not None:  # linear in y, so the filtered y give the filtered coordinates
            out["g"] = (sel[:, 4:8] @ self.gmap.T).T.tolist()
        out["fault"] = (rows[keep, _IFAULT] != 0).astype(int).tolist()
        return out


def log_thin(freqs: np.ndarray, n: int = 300) -> np.ndarray:
    """Indices of ``freqs`` (> 0) nearest to ``n`` log-spaced frequencies, unique and sorted."""
    pos = np.flatnonzero(freqs > 0)
    if pos.size <= n:
        return pos
    grid = np.geomspace(freqs[pos[0]], freqs[pos[-1]], n)
    idx = np.unique(np.searchsorted(freqs[pos], grid).clip(0, pos.size - 1))
    return pos[idx]


def amplitude_spectra(rows: np.ndarray, rate_hz: float, nperseg: int = 2048) -> dict[str, Any] | None:
    """Welch amplitude spectral densities of y1..y4 [m/s^2/sqrt(Hz)] and u1..u4 [N/sqrt(Hz)]."""
    n = rows.shape[0]
    if n < 256:
        return None
    nper = min(nperseg, 1 << int(np.log2(n // 2)) if n >= 512 else n)
    f, p = scipy.signal.welch(rows[:, 1:9], fs=rate_hz, nperseg=nper, axis=0)
    idx = log_thin(f)
    asd = np.sqrt(p[idx])
    asd[asd < 1e-12] = np.nan  # a channel at rest (forces in passive): a gap, not a 1e-150 axis
    return {"f": f[idx].tolist(), "y": asd[:, 4:8].T.tolist(), "u": asd[:, 0:4].T.tolist(),
            "resolution_hz": rate_hz / nper, "seconds": n / rate_hz}


@dataclass
class _Estimate:
    """Running H1 sums of one regime."""

    label: str
    regime: tuple
    sbb: np.ndarray
    szb: np.ndarray
    szz: np.ndarray
    segments: int = 0

    def to_dict(self, f: np.ndarray, idx: np.ndarray, nperseg: int, rate_hz: float) -> dict[str, Any]:
        sbb = np.maximum(self.sbb[idx], 1e-300)
        h = self.szb[idx] / sbb
        coh = np.abs(self.szb[idx]) ** 2 / (sbb * np.maximum(self.szz[idx], 1e-300))
        return {"label": self.label, "db": (20 * np.log10(np.maximum(np.abs(h), 1e-12))).tolist(),
                "coherence": coh.tolist(), "segments": self.segments,
                "seconds": (self.segments + 1) * nperseg / 2 / rate_hz if self.segments else 0.0}


#: The estimates kept side by side: by mode (passive or any active one) and by drive.
SIDES = ("passive", "active", "passive_excited", "active_excited")


def side_of(regime: tuple) -> str:
    """The side (:data:`SIDES`) a regime ``(mode, payload, excited)`` belongs to."""
    side = "passive" if regime[0] == "passive" else "active"
    return side + "_excited" if regime[2] else side


@dataclass
class OnlineTransmissibility:
    """Streaming H1 estimate of plate heave over floor heave, per regime.

    Parameters
    ----------
    rate_hz : float
    points_m : ndarray, shape (4, 2)
        Sensor (actuator) points of the payload's geometry [m].
    nperseg : int
        Segment length [samples]; resolution ``rate_hz / nperseg``. 8192 at 2 kHz: 0.24 Hz lines,
        fine enough for the mount resonance (half-power width 2 zeta f ~ 0.6 Hz); with 0.49 Hz
        lines the Hann window's leakage read its peak ~2 dB low.
    settle_s : float
        Data left out after every regime change (switching transients).
    min_segments : int
        Averages a new regime's estimate needs before it replaces that side's previous one.
    band_hz : tuple
        Lines reported.
    """

    rate_hz: float
    points_m: np.ndarray
    nperseg: int = 8192
    settle_s: float = 1.0
    band_hz: tuple[float, float] = (1.0, 200.0)
    min_segments: int = 3
    estimates: dict[str, _Estimate] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._fit = sensor_to_generalized(self.points_m)[0]  # z_c row of the rigid-body fit
        self._win = scipy.signal.get_window("hann", self.nperseg)
        self._buf = np.empty((0, 2))
        self._regime: tuple | None = None
        self._skip = 0
        f = np.fft.rfftfreq(self.nperseg, 1.0 / self.rate_hz)
        self.freqs_hz = f
        self._idx = log_thin(f, 400)
        self._idx = self._idx[(f[self._idx] >= self.band_hz[0]) & (f[self._idx] <= self.band_hz[1])]

    def set_regime(self, mode: str, payload: str, excited: bool = False) -> None:
        """The loop's mode and payload now, and whether the actuators' excitation is on; a
        change restarts the estimate of that side.

        Parameters
        ----------
        mode, payload : str
        excited : bool
            An excitation drives the actuators (the status's ``excitation``): the estimate goes
            to the ``*_excited`` side, never to the floor-only one.
        """
        regime = (mode, payload, bool(excited))
        if regime == self._regime:
            return
        self._regime = regime
        self._buf = np.empty((0, 2))
        self._skip = int(self.settle_s * self.rate_hz)
        n = self.freqs_hz.size
        drive = "actuator excitation" if excited else "floor only"
        self._current = _Estimate(f"{mode} ({payload}, {drive})", regime, np.zeros(n), np.zeros(n, complex),
                                  np.zeros(n))

    def feed(self, rows: np.ndarray) -> None:
        """New tap rows (after :meth:`set_regime`); a fault row ends the current segment."""
        if self._regime is None or rows.shape[0] == 0:
            return
        if self._skip:
            drop = min(self._skip, rows.shape[0])
            rows = rows[drop:]
            self._skip -= drop
        faulted = rows[:, _IFAULT] != 0
        if not self._regime[2]:  # floor only: an excited row (status not caught up yet) is no floor data
            faulted |= np.any(rows[:, _IE:_IE + 4] != 0, axis=1)
        if faulted.any():  # keep only what follows the last faulted row, contiguously
            rows = rows[np.flatnonzero(faulted)[-1] + 1:]
            self._buf = np.empty((0, 2))
        zb = np.column_stack([rows[:, _IB:_IB + 4].mean(axis=1), rows[:, _IY:_IY + 4] @ self._fit])
        buf = np.vstack([self._buf, zb])
        hop = self.nperseg // 2
        est = self._current
        start = 0
        while buf.shape[0] - start >= self.nperseg:
            seg = buf[start:start + self.nperseg]
            seg = (seg - seg.mean(axis=0)) * self._win[:, None]
            B, Z = np.fft.rfft(seg[:, 0]), np.fft.rfft(seg[:, 1])
            est.sbb += np.abs(B) ** 2
            est.szz += np.abs(Z) ** 2
            est.szb += Z * np.conj(B)
            est.segments += 1
            start += hop
        self._buf = buf[start:]
        side = side_of(est.regime)
        if est.segments >= self.min_segments or (est.segments and side not in self.estimates):
            # The side's previous estimate (e.g. passive before a fault) stays on show until
            # the new regime has a few averages of its own.
            self.estimates[side] = est

    def to_dict(self) -> dict[str, Any]:
        """Frequencies and, per side (:data:`SIDES`), |T| [dB], coherence, segments, seconds."""
        out: dict[str, Any] = {"f": self.freqs_hz[self._idx].tolist(),
                               "resolution_hz": self.rate_hz / self.nperseg}
        for side, est in self.estimates.items():
            if est.segments:
                out[side] = est.to_dict(self.freqs_hz, self._idx, self.nperseg, self.rate_hz)
        return out


def geometry_points(cfg: Any) -> np.ndarray:
    """Actuator (= sensor) points [m] of a payload config."""
    g = cfg.section("geometry")
    return actuator_points_m(g["L1_m"], g["L2_m"], g["a_m"])


def model_curves(cfg: Any, rate_hz: float, modes: dict[str, str | None]) -> dict[str, Any]:
    """The model's transmissibility [dB]: passive and each active mode's sampled closed loop.

    Parameters
    ----------
    cfg : PayloadConfig
    rate_hz : float
    modes : dict
        Runtime mode -> design name (avis.runtime.bundle.MODES).
    """
    from avis.controllers import design_controllers

    designs = design_controllers(cfg, rate_hz=rate_hz)
    f = np.asarray(designs.freqs_hz)
    idx = log_thin(f, 400)
    idx = idx[(f[idx] >= 1.0) & (f[idx] <= 200.0)]
    out: dict[str, Any] = {"f": f[idx].tolist(), "payload": cfg.name,
                           "passive": (20 * np.log10(np.abs(np.asarray(designs.passive)[idx]))).tolist()}
    for mode, name in modes.items():
        if name is None:
            continue
        d = designs.designs.get(name)
        if d is not None and d.analysis is not None:
            out[mode] = (20 * np.log10(np.abs(d.analysis.transmissibility[idx]))).tolist()
    return out
