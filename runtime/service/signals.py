"""The table's physical signals from the tap's rows: what EPICS and ``/metrics`` publish.

Computed in the process that reads the tap (the EPICS process, the web process), never on the
loop's thread:

- plate acceleration rms by band, per sensor y1..y4 [m/s^2]: the Welch PSD of the last
  seconds integrated over the band (Parseval: rms^2 = sum of the density times the line
  spacing), segment means removed, so an accelerometer's offset is not counted;
- the forces u1..u4 [N]: the newest tick's and their rms over the same seconds;
- the isolation figures of the live page's online transmissibility
  (:class:`~avis.runtime.service.web_analysis.OnlineTransmissibility`, 4 z_c / sum d_i, seed
  section 6.2.2): per side (passive, active) the mean of |T| in dB over
  :data:`ISOLATION_BAND_HZ` on a log-frequency scale (each octave weighs the same, as on the
  page's plot; a power average would be the resonance's tail at the band's lower edge), its
  peak (the mount resonance) [dB] and where [Hz], the mean coherence over the band and the
  number of averages. They are read from that estimate's running sums, not estimated again.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
import scipy.signal

from avis.runtime.service.web_analysis import OnlineTransmissibility, geometry_points
from avis.runtime.service.web_tap import _IU, _IY, NCOLS

#: Bands of the plate rms [Hz]: below and above the mounts' isolation corner.
BANDS_HZ: tuple[tuple[float, float], ...] = ((1.0, 10.0), (10.0, 100.0))
#: Band of the isolation figure [Hz]: where the passive mounts isolate (above ~sqrt(2) x resonance).
ISOLATION_BAND_HZ = (10.0, 100.0)
#: Seconds of ticks behind the rms figures.
WINDOW_S = 8.0
SIDES = ("passive", "active")
NAN = float("nan")


def band_label(band: tuple[float, float]) -> str:
    """``"1-10"`` for (1.0, 10.0): the band as written in metric labels and PV names."""
    return "-".join(f"{x:g}" for x in band)


@dataclass(frozen=True)
class Isolation:
    """One side's isolation figures (NaN until its estimate has an average).

    Attributes
    ----------
    band_db : float
        Mean |T| over :data:`ISOLATION_BAND_HZ`, log-frequency weighted [dB] (below 0: isolating).
    peak_db, peak_hz : float
        Largest |T| between 1 and 200 Hz [dB] and its frequency [Hz].
    coherence : float
        Mean coherence over :data:`ISOLATION_BAND_HZ` [1].
    segments : int
        Averages behind the estimate.
    label : str
        The estimate's regime (``"passive (default)"``).
    """

    band_db: float = NAN
    peak_db: float = NAN
    peak_hz: float = NAN
    coherence: float = NAN
    segments: int = 0
    label: str = ""


@dataclass(frozen=True)
class Signals:
    """The physical signals of one moment.

    Attributes
    ----------
    plate_rms_m_per_s2 : dict
        Band (lo, hi) [Hz] -> rms of y1..y4 [m/s^2] (NaN: too few ticks yet).
    forces_N : tuple of float
        u1..u4 of the newest tick [N].
    force_rms_N : tuple of float
        rms of u1..u4 over the window [N].
    isolation : dict
        Side (``passive``, ``active``) -> :class:`Isolation`.
    seconds : float
        Ticks behind the rms figures [s].
    """

    plate_rms_m_per_s2: dict[tuple[float, float], tuple[float, ...]]
    forces_N: tuple[float, ...] = (NAN,) * 4
    force_rms_N: tuple[float, ...] = (NAN,) * 4
    isolation: dict[str, Isolation] = field(default_factory=dict)
    seconds: float = 0.0


def band_rms(x: np.ndarray, rate_hz: float, bands: tuple[tuple[float, float], ...] = BANDS_HZ) -> dict:
    """rms of each column of ``x`` in each band, from its Welch PSD.

    Parameters
    ----------
    x : ndarray, shape (n, k)
        Samples at ``rate_hz``.
    rate_hz : float
    bands : tuple of (lo, hi)
        Lines with ``lo <= f < hi`` count [Hz].

    Returns
    -------
    dict
        Band -> tuple of k rms values (NaN when fewer than 2 s of samples: the lowest band
        needs lines of 0.5 Hz or finer).
    """
    n = x.shape[0]
    if n < 2 * rate_hz or n < 256:
        return {b: (NAN,) * x.shape[1] for b in bands}
    nper = min(1 << int(np.log2(n // 2)), 8192)  # at least 2 segments, 50 % overlap
    f, p = scipy.signal.welch(x, fs=rate_hz, nperseg=nper, axis=0)
    df = f[1] - f[0]
    out = {}
    for lo, hi in bands:
        sel = (f >= lo) & (f < hi)
        out[(lo, hi)] = tuple(float(v) for v in np.sqrt(p[sel].sum(axis=0) * df))
    return out


def isolation_figures(tf: OnlineTransmissibility | None, band_hz: tuple[float, float] = ISOLATION_BAND_HZ
                      ) -> dict[str, Isolation]:
    """Each side's :class:`Isolation` from the estimate's running H1 sums.

    Parameters
    ----------
    tf : OnlineTransmissibility or None
    band_hz : tuple
        Band of ``band_db`` and ``coherence`` [Hz].
    """
    out = {side: Isolation() for side in SIDES}
    if tf is None:
        return out
    f = tf.freqs_hz
    band = (f >= band_hz[0]) & (f <= band_hz[1])
    span = (f >= tf.band_hz[0]) & (f <= tf.band_hz[1])
    for side, est in list(tf.estimates.items()):  # a copy: the reader's thread may add a side
        if not est.segments:
            continue
        sbb = np.maximum(est.sbb, 1e-300)
        h2 = np.abs(est.szb) ** 2 / sbb ** 2  # |H1|^2
        coh = np.abs(est.szb) ** 2 / (sbb * np.maximum(est.szz, 1e-300))
        k = int(np.flatnonzero(span)[np.argmax(h2[span])])
        db = 10 * np.log10(np.maximum(h2[band], 1e-30))
        w = 1.0 / f[band]  # lines are evenly spaced in f; d(log f) = df / f
        out[side] = Isolation(band_db=float(np.sum(w * db) / np.sum(w)),
                              peak_db=float(10 * np.log10(max(h2[k], 1e-30))), peak_hz=float(f[k]),
                              coherence=float(coh[band].mean()), segments=int(est.segments), label=est.label)
    return out


def physical_signals(rows: np.ndarray, rate_hz: float, tf: OnlineTransmissibility | None) -> Signals:
    """:class:`Signals` of the tap rows ``rows`` (oldest first) and the estimate ``tf``."""
    if rows.shape[0] == 0:
        return Signals({b: (NAN,) * 4 for b in BANDS_HZ}, isolation=isolation_figures(tf))
    u = rows[:, _IU:_IU + 4]
    return Signals(band_rms(rows[:, _IY:_IY + 4], rate_hz),
                   forces_N=tuple(float(v) for v in u[-1]),
                   force_rms_N=tuple(float(v) for v in np.sqrt(np.mean(u ** 2, axis=0))),
                   isolation=isolation_figures(tf), seconds=rows.shape[0] / rate_hz)


class SignalTracker:
    """The tap rows of the last :data:`WINDOW_S` and the online transmissibility, kept from
    the rows and status replies a reader process feeds it (the EPICS process's state).

    Parameters
    ----------
    rate_hz : float
        Loop rate [Hz].
    window_s : float
        Seconds of rows kept.
    has_base : bool
        The driver has floor sensors; without, there is no transmissibility (its figures stay NaN).
    """

    def __init__(self, rate_hz: float, window_s: float = WINDOW_S, has_base: bool = True) -> None:
        self.rate_hz = float(rate_hz)
        self.has_base = has_base
        self._hist = np.zeros((max(256, int(window_s * rate_hz)), NCOLS))  # preallocated ring
        self._n = 0
        self.tf: OnlineTransmissibility | None = None
        self._config: str | None = None
        self.error: str | None = None

    @property
    def capacity_rows(self) -> int:
        """Rows kept at most."""
        return int(self._hist.shape[0])

    def on_status(self, st: Mapping[str, Any]) -> None:
        """A status reply: the payload's geometry (once per payload file) and the regime."""
        pay = st.get("payload") or {}
        config = pay.get("config")
        if config and config != self._config and self.has_base:
            from avis.config import load_payload

            try:
                cfg = load_payload(config)
            except Exception as exc:  # the daemon loaded it; a file changed since is reported, not fatal
                self.error = f"payload {config}: {exc}"
            else:
                self._config, self.error = config, None
                old = self.tf.estimates if self.tf is not None else {}
                self.tf = OnlineTransmissibility(self.rate_hz, geometry_points(cfg))
                self.tf.estimates.update(old)  # the previous payload's figures stay until replaced
        if self.tf is not None:
            self.tf.set_regime(str(st.get("mode")), str(pay.get("payload")))

    def feed(self, rows: np.ndarray) -> None:
        """New tap rows, in order."""
        if rows.shape[0] == 0:
            return
        if self.tf is not None:
            self.tf.feed(rows)
        cap = self._hist.shape[0]
        rows = rows[-cap:]
        idx = (self._n + np.arange(rows.shape[0])) % cap
        self._hist[idx] = rows
        self._n += rows.shape[0]

    def history(self) -> np.ndarray:
        """The kept rows, oldest first."""
        cap = self._hist.shape[0]
        if self._n <= cap:
            return self._hist[:self._n]
        return np.roll(self._hist, -(self._n % cap), axis=0)

    def signals(self) -> Signals:
        """The :class:`Signals` of the kept rows."""
        return physical_signals(self.history(), self.rate_hz, self.tf)

