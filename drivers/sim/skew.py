"""Channel skew in the simulated plant: some accelerometers read later than the others.

A multiplexed converter reads the four channels one after another, so channel i's reading at
t_n is its signal around t_n - d_i T (catalogue effect ``channel_skew``, d_i = K_i + f_i samples,
K_i whole, 0 <= f_i < 1). The step's own exact map (avis.drivers.sim.step_map) gives the state at
any fraction alpha of a sample interval as a matrix on the step buffer v, so with
alpha_i = 1 - f_i, per step m:

* integrating ADC: Q_i[m] = S_i x(t_m+1 - f_i T) (the signal's time integral) and the reading
  after step n is (Q_i[n - K_i] - Q_i[n - K_i - 1]) / T, the mean over the shifted interval;
* point ADC: Q_i[m] = C_i x(alpha) + D_i (force held at alpha, floor at alpha), the left limit
  there, and the reading is Q_i[n - K_i].

Exact like the step itself (no interpolation of the readings); only the plate readings y_i are
skewed, the floor readings b_i are not. A skew is a reading *later* than the unskewed channels
(d_i >= 0): an earlier one would need the next step's state (use a common ``sampling_offset``
and skew the others). Not with the sub-stepped nonlinear path.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np

from avis.drivers.sim.model import IN_A, IN_F
from avis.drivers.sim.step_map import Segment

if TYPE_CHECKING:  # pragma: no cover
    from avis.drivers.sim.plant import SimulatedPlant


def clip_segments(segments: Sequence[Segment], alpha: float) -> list[Segment]:
    """The parts of an interval up to fraction ``alpha``, and the force slot held just before it."""
    return [(a0, min(a1, alpha), which) for a0, a1, which in segments if a0 < alpha]


@dataclass
class ReadingSkew:
    """Per skewed channel: the row Q_i on the step buffer, the whole-sample lag K_i, a ring of Q."""

    channels: np.ndarray  # 0-based channel indices, shape (m,)
    rows: np.ndarray  # shape (m, len(v))
    lags: np.ndarray  # K_i, shape (m,)
    ring: np.ndarray  # Q_i of the last len(ring) steps, shape (K_max + 2, m)
    integrating: bool
    period_s: float

    @staticmethod
    def of(plant: "SimulatedPlant", segments: Sequence[Segment]) -> "ReadingSkew":
        """The skew of ``plant.settings`` on the plant's step (``segments`` of its force delay)."""
        s = plant.settings
        if s.nonlinear:
            raise ValueError("simulation.effects: channel skew (sampling_offset with a channel) is not simulated "
                             "with the sub-stepped effects (cubic_stiffness, coulomb_friction, actuator_saturation)")
        mdl, smap, sl = plant.model, plant._map, plant._sl
        chans, rows, lags = [], [], []
        for chan, offset_samples in plant.terms.skews:
            d = float(offset_samples)
            if d < 0:
                raise ValueError(f"simulation.effects: sampling_offset channel {chan}: the simulator reads a "
                                 f"channel later than the others, not earlier (got {d:g}); add a common "
                                 "sampling_offset and skew the other channels instead")
            K = int(np.floor(d + 1e-9))
            frac = d - K
            frac = 0.0 if frac < 1e-9 else frac
            alpha = 1.0 - frac
            L = smap.compose(clip_segments(segments, alpha))  # x at fraction alpha, on v
            i = chan - 1
            if s.adc == "point":
                row = mdl.C_y[i] @ L
                held = clip_segments(segments, alpha)[-1][2]  # the force acting just before alpha
                row[sl[held]] += mdl.D_y[i, IN_F]
                row[sl["a0"]] += (1.0 - alpha) * mdl.D_y[i, IN_A]  # floor linear over the interval
                row[sl["a1"]] += alpha * mdl.D_y[i, IN_A]
            else:
                row = mdl.S_y[i] @ L
            chans.append(i)
            rows.append(row)
            lags.append(K)
        lag = np.array(lags, dtype=int)
        return ReadingSkew(np.array(chans, dtype=int), np.array(rows), lag, np.zeros((int(lag.max()) + 2, len(chans))),
                           s.adc != "point", plant.period_s)

    def read(self, v: np.ndarray, n: int, readings: np.ndarray) -> None:
        """After step ``n`` from buffer ``v``: overwrite the skewed channels of ``readings``."""
        R = self.ring.shape[0]
        self.ring[n % R] = self.rows @ v
        cols = np.arange(self.channels.size)
        q = self.ring[(n - self.lags) % R, cols]
        if self.integrating:
            q = (q - self.ring[(n - self.lags - 1) % R, cols]) / self.period_s
        readings[self.channels] = q
