"""Open-loop recordings of the simulated plant in the interchange format (``avis simulate``).

Random, multisine or sweep force on the actuators, optionally at stepped rising levels (the
diagnosis of nonlinear physics needs level steps: linear physics gives level-independent FRFs),
with the floor moving as the settings say. The sidecar carries ``mode: open_loop``,
``excitation: [u1..u4]``, the level segments, and under ``truth:`` what the plant really was
(effects, true parameters), so tests can check an analysis against it.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from avis.jsonable import to_jsonable
from avis.recording import RecordingWriter, standard_columns

from avis.drivers.sim.plant import SimulatedPlant
from avis.drivers.sim.settings import SimSettings

EXCITATIONS = ("random", "multisine", "sweep", "none")


@dataclass(frozen=True)
class Excitation:
    """The force applied to the actuators of an open-loop recording.

    Attributes
    ----------
    kind : str
        ``random``: independent Gaussian white forces on all four actuators (uncorrelated, flat
        to Nyquist, the MIMO H1 case); ``multisine``: independent random-phase multisines on all
        four (lines ``band_hz``, period ``multisine_period_s``); ``sweep``: one actuator at a
        time, a logarithmic sweep over ``band_hz`` in each quarter of every level segment;
        ``none``: no force (floor only).
    force_rms_N : float
        RMS force per actuator at level 1 [N].
    levels : tuple of float
        Level factors of equal consecutive segments, e.g. (1, 2, 4).
    band_hz : tuple of float
        Band of multisine and sweep [Hz].
    multisine_period_s : float
    """

    kind: str = "random"
    force_rms_N: float = 1.0
    levels: tuple[float, ...] = (1.0,)
    band_hz: tuple[float, float] = (1.0, 400.0)
    multisine_period_s: float = 2.048

    def __post_init__(self) -> None:
        if self.kind not in EXCITATIONS:
            raise ValueError(f"excitation must be one of {', '.join(EXCITATIONS)}, got {self.kind!r}")
        object.__setattr__(self, "levels", tuple(float(v) for v in self.levels))
        if not self.levels or any(not np.isfinite(v) or v <= 0 for v in self.levels):
            raise ValueError(f"levels must be positive numbers, got {self.levels}")
        if not np.isfinite(self.force_rms_N) or self.force_rms_N < 0:
            raise ValueError(f"force_rms_N must be >= 0, got {self.force_rms_N}")
        lo, hi = (float(v) for v in self.band_hz)
        if not 0 < lo < hi:
            raise ValueError(f"band_hz must be two increasing positive frequencies, got {self.band_hz}")
        object.__setattr__(self, "band_hz", (lo, hi))
        if not self.multisine_period_s > 0:
            raise ValueError("multisine_period_s must be > 0")

    def forces(self, n: int, rate_hz: float, rng: np.random.Generator) -> tuple[np.ndarray, list[dict[str, Any]]]:
        """The force samples, shape (n, 4) [N], and the level segments."""
        bounds = np.linspace(0, n, len(self.levels) + 1).astype(int)
        out = np.zeros((n, 4))
        segments = []
        nyq = rate_hz / 2
        hi = min(self.band_hz[1], 0.9 * nyq)
        for k, lev in enumerate(self.levels):
            a, b = bounds[k], bounds[k + 1]
            m = b - a
            rms = self.force_rms_N * lev
            if self.kind == "random":
                seg = rng.standard_normal((m, 4))
            elif self.kind == "multisine":
                seg = self._multisine(m, rate_hz, hi, rng)
            elif self.kind == "sweep":
                seg = self._sweeps(m, rate_hz, hi)
            else:
                seg = np.zeros((m, 4))
            out[a:b] = rms * seg
            segments.append({"start_s": float(a / rate_hz), "end_s": float(b / rate_hz), "level": float(lev),
                             "force_rms_N": float(rms)})
        return out, segments

    def _multisine(self, m: int, rate_hz: float, hi: float, rng: np.random.Generator) -> np.ndarray:
        period = max(16, int(round(self.multisine_period_s * rate_hz)))
        df = rate_hz / period
        lines = np.arange(max(1, int(np.ceil(self.band_hz[0] / df))), int(np.floor(hi / df)) + 1)
        one = np.zeros((period, 4))
        for j in range(4):
            phases = rng.uniform(0, 2 * np.pi, len(lines))
            spec = np.zeros(period // 2 + 1, dtype=complex)
            spec[lines] = np.exp(1j * phases)
            sig = np.fft.irfft(spec, n=period)
            one[:, j] = sig / np.sqrt(np.mean(sig**2))
        reps = int(np.ceil(m / period))
        return np.tile(one, (reps, 1))[:m]

    def _sweeps(self, m: int, rate_hz: float, hi: float) -> np.ndarray:
        import scipy.signal

        out = np.zeros((m, 4))
        q = np.linspace(0, m, 5).astype(int)
        for j in range(4):
            L = q[j + 1] - q[j]
            if L < 2:
                continue
            t = np.arange(L) / rate_hz
            out[q[j]:q[j + 1], j] = np.sqrt(2) * scipy.signal.chirp(t, self.band_hz[0], t[-1], hi, method="logarithmic")
        return out


def simulate_recording(cfg: Any, settings: SimSettings | None, duration_s: float, rate_hz: float | None,
                       excitation: Excitation | str = "random", seed: int = 0, path: str | Path = "sim.csv",
                       *, notes: str = "") -> Path:
    """Write an open-loop recording of the simulated plant; returns the CSV path.

    Columns t, u1..u4, y1..y4, b1..b4, e1..e4 (e = u: all force is injected excitation). Row n
    holds the readings at t_n and the force held from t_n on. Forces beyond the amplifier
    limit are clipped before they are recorded, so u is what acted.

    Parameters
    ----------
    cfg : PayloadConfig
    settings : SimSettings or None
        None: the payload's ``simulation:`` section.
    duration_s, rate_hz : float
        Length [s] and sample rate [Hz] (None: the payload's ``runtime.rate_hz``).
    excitation : Excitation or str
        An :class:`Excitation`, or its kind with the defaults.
    seed : int
        Seeds the plant (floor, noise) and the excitation.
    path : path
        Where the CSV goes (the YAML sidecar beside it).
    """
    exc = Excitation(kind=excitation) if isinstance(excitation, str) else excitation
    plant = SimulatedPlant(cfg, rate_hz, settings, seed)
    rate = plant.rate_hz
    n = int(round(duration_s * rate))
    if n < 2:
        raise ValueError(f"duration {duration_s} s at {rate} Hz gives fewer than 2 samples")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x455843]))  # excitation's own stream
    forces, segments = exc.forces(n, rate, rng)
    clipped = int(np.count_nonzero(np.abs(forces) > plant.saturation_N))
    np.clip(forces, -plant.saturation_N, plant.saturation_N, out=forces)
    y, b = plant.run(forces)
    t = np.arange(n) / rate
    data = np.column_stack([t, forces, y, b, forces])
    columns = standard_columns(("u", "y", "b", "e"))
    truth = plant.truth()
    text = (f"simulated open-loop recording: {exc.kind} force, levels {list(exc.levels)} x {exc.force_rms_N} N rms, "
            f"floor {plant.settings.floor.kind}, effects "
            f"{', '.join(e.name for e in plant.settings.effects) or 'none'}")
    if clipped:
        text += f"; {clipped} force samples clipped at the amplifier limit {plant.saturation_N} N"
    meta = {
        "mode": "open_loop", "controller": None, "excitation": ["u1", "u2", "u3", "u4"], "payload": cfg.name,
        "notes": (notes + "; " if notes else "") + text,
        "source": "avis.drivers.sim",
        "simulation": {"seed": int(seed), "excitation": exc.kind, "force_rms_N": exc.force_rms_N,
                       "levels": list(exc.levels), "duration_s": n / rate, "config": str(cfg.path)},
        "level_segments": segments,
        "truth": to_jsonable(truth),
    }
    path = Path(path)
    with RecordingWriter(path, columns, rate, meta) as w:
        w.write_rows(data)
    return path
