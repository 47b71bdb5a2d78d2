"""The simulated plant, sample by sample: the core the sim driver, the hardware emulators and
the recording generator share.

Timing (one sample interval T = 1 / rate_hz, sample n at t_n = n T):

* the force passed to :meth:`SimulatedPlant.step` is held over [t_n, t_n+1) (ZOH, a DAC),
  after amplifier saturation, actuator gain and, with ``time_delay``, shifted by the delay:
  the interval is split where the delayed staircase switches, so any delay, fractions of a
  sample included, is exact (the modified z-transform);
* the floor acceleration is linear between its samples (first-order hold), so floor samples
  and plate response belong to one continuous motion;
* the readings returned at t_n+1 are the mean of each sensor signal over [t_n, t_n+1) (an
  integrating ADC: boxcar anti-aliasing), so a reading never contains the force computed from
  it, and relative to the continuous model G(j w) the sampled response is G(j w) e^(-j w T)
  (one sample of delay) to O((w T)^2) at every frequency, for the plate and floor readings
  alike (their ratio, the transmissibility, has no sampling delay).

The linear plant advances with one fused matrix-vector product per sample (state, two force
slots, two floor samples -> next state and all eight readings), exact for these inputs.
Nonlinear effects (cubic springs, dry friction) integrate in sub-steps
(:mod:`avis.drivers.sim.nonlinear`); the exact FRF and the truth report are in
:mod:`avis.drivers.sim.truth`.
"""
from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from avis import kernels

from avis.drivers.sim.floor import FloorGenerator
from avis.drivers.sim.lowfreq import LowFrequencyErrors
from avis.drivers.sim.model import AugmentedModel, build_model, sim_terms
from avis.drivers.sim.nonlinear import NonlinearPath
from avis.drivers.sim.settings import SimSettings
from avis.drivers.sim.skew import ReadingSkew
from avis.drivers.sim.step_map import StepMap, delay_segments
from avis.drivers.sim.truth import plant_frf, truth_report

BLOCK = 4096  # samples of floor and noise generated at once


class _Views(NamedTuple):
    """Named views into one step buffer v = [x, a0, f_old, f_new, a1] (avis.drivers.sim.step_map)."""

    buf: np.ndarray
    old: np.ndarray
    new: np.ndarray
    a0: np.ndarray
    a1: np.ndarray
    out: np.ndarray  # what the fused step writes: [x', a0' = a1, readings]
    readings: np.ndarray


def _located(cfg: Any, exc: ValueError) -> ValueError:
    """The error with the payload file's line when an effect or truth from the file caused it."""
    lines = getattr(cfg, "lines", {})
    for key in sorted(lines, key=len, reverse=True):
        name = key.rpartition(".")[2]
        if key.startswith("simulation.") and name in str(exc) and hasattr(cfg, "error"):
            return cfg.error(key, str(exc))
    return exc


class SimulatedPlant:
    """The table as the controller sees it, one sample at a time. Deterministic for a seed.

    Parameters
    ----------
    cfg : avis.config.PayloadConfig
        The payload (physics, sensors, actuator limits). What the plant *is* may differ: see
        ``settings.truth`` and ``settings.effects``.
    rate_hz : float, optional
        Sample rate [Hz]; default the payload's ``runtime.rate_hz``.
    settings : SimSettings, optional
        Default: ``SimSettings.from_config(cfg)``.
    seed : int
        Seeds the floor and the sensor noise (independent streams).
    """

    def __init__(self, cfg: Any, rate_hz: float | None = None, settings: SimSettings | None = None, seed: int = 0):
        self.cfg = cfg
        self.settings = settings if settings is not None else SimSettings.from_config(cfg)
        self.rate_hz = float(rate_hz if rate_hz is not None else cfg.section("runtime")["rate_hz"])
        if not np.isfinite(self.rate_hz) or self.rate_hz <= 0:
            raise ValueError(f"rate_hz must be a positive number, got {rate_hz!r}")
        self.period_s = 1.0 / self.rate_hz
        self.seed = int(seed)
        try:
            #: What the effects ask of the simulator (each effect's ``simulate`` hook).
            self.terms = sim_terms(self.settings)
            self.model: AugmentedModel = build_model(cfg, self.settings, self.terms)
        except ValueError as exc:
            raise _located(cfg, exc) from None
        s = self.settings
        sensors, actuators = cfg.section("sensors"), cfg.section("actuators")
        self.noise_m_per_s2_rms = float(s.noise_m_per_s2_rms if s.noise_m_per_s2_rms is not None
                                        else sensors["noise_m_per_s2_rms"])
        self.range_m_per_s2 = float(sensors["range_m_per_s2"])
        self.adc_step_m_per_s2 = 2.0 * self.range_m_per_s2 / 2.0 ** int(sensors["adc_bits"])
        self.saturation_N = float(s.saturation_N if s.saturation_N is not None else actuators["force_limit_N"])
        # The coil or amplifier clips below the configured limit (``actuator_saturation``).
        self.saturation_N = min(self.saturation_N, self.terms.force_limit_N)

        # Delay tau = K T + frac: forces u[n-K-1] on [0, frac), u[n-K] on [frac, T).
        tau = self.terms.delay_s
        # A timing offset of the readings is, by time invariance, that much more delay on the
        # forces (the floor realisation shifts with it, which changes nothing statistical).
        # A negative one (readings before the model's instant) is recorded one row early:
        # run() labels the reading taken after force n as row n (self.row_advance).
        offset = self.terms.offset_samples
        #: Rows by which run() moves the readings earlier (1 for a negative timing offset).
        self.row_advance = 1 if offset < 0 else 0
        self.offset_samples = offset
        tau += (offset + self.row_advance) * self.period_s
        K = int(np.floor(tau / self.period_s + 1e-9))
        frac = tau / self.period_s - K
        frac = 0.0 if frac < 1e-9 else frac
        self.delay_samples = K
        self.delay_fraction = frac
        #: The total transport delay of the force commands [s].
        self.delay_s = tau
        segments = delay_segments(frac)

        n = self.model.n_states
        self._n_x = n
        self._map = StepMap(self.model, self.period_s)
        # v = [x, a0, f_old, f_new, a1]: state, floor at t_n, the two delayed forces, floor at
        # t_n+1. The linear step writes [x', a0' = a1, readings] into the *other* of two such
        # buffers (readings land in its force slots, which the next step refills), so a tick
        # copies only the force and the new floor sample.
        self._sl = self._map.slots
        nv = n + 16
        self._bufs = (np.zeros(nv), np.zeros(nv))
        self._cur = 0
        self._v = self._bufs[0]
        mdl = self.model
        # Readings: the mean of each sensor signal over the interval just ended (an integrating
        # ADC, a boxcar anti-alias filter): (S x[n+1] - S x[n]) / T with S the signals' time
        # integrals. With the ZOH force this makes the sampled FRF G(j w) e^(-j w T) to
        # O((w T)^2) at every frequency (a point sample of a signal that jumps with the
        # staircase force would not), and the floor and plate readings see the same filter.
        self._S8 = np.vstack([mdl.S_y, mdl.S_b])
        L = self._map.compose(segments)
        Sx = np.hstack([self._S8, np.zeros((8, 16))])
        if s.adc == "point":
            # (The nonlinear path samples its own readings the same way.) The signals just before the next force acts: C x(t_n+1) + D w with the newest held
            # force and the floor at t_n+1.
            from avis.drivers.sim.model import IN_A, IN_F

            R = np.vstack([mdl.C_y, mdl.C_b]) @ L
            D8 = np.vstack([mdl.D_y, mdl.D_b])
            R[:, self._sl["new"]] += D8[:, IN_F]
            R[:, self._sl["a1"]] += D8[:, IN_A]
            self._W = np.vstack([L, R])
        else:
            self._W = np.vstack([L, (self._S8 @ L - Sx) / self.period_s])  # -> [x', readings]
        shift = np.zeros((4, nv))
        shift[:, self._sl["a1"]] = np.eye(4)
        self._W2 = np.vstack([L, shift, self._W[n:]])  # -> [x', a0' = a1, readings]
        self._W2_dot = self._W2.dot

        # Nonlinear set-up.
        self._nl = s.nonlinear
        self._nonlinear = NonlinearPath(self._map, s, segments, self._S8, self.rate_hz) if self._nl else None
        #: What the nonlinear force laws resolved (e.g. friction's regularisation velocity), for the truth report.
        self.nonlinear_truth: dict[str, float] = self._nonlinear.truth() if self._nonlinear is not None else {}
        self._ring = np.zeros((K + 2, 4))  # commanded (saturated) forces, newest at index n % (K+2)
        self._o8_nl = np.zeros(8)  # readings of the nonlinear path (and at reset)
        self._o8 = self._o8_nl
        self._tmp = np.zeros(8)
        self._reading = np.zeros(8)
        #: Latest readings [m/s^2]: plate accelerations y1..y4 and floor accelerations b1..b4.
        self.accel_m_per_s2 = self._reading[:4]
        self.base_accel_m_per_s2 = self._reading[4:]
        #: True where a reading is inside the ADC range.
        self.in_range = np.ones(8, dtype=bool)
        self._quantize = bool(s.quantize)
        self._K2 = K + 2
        # Any delay, also one shorter than a sample, needs the ring: the old-force slot is read.
        self._delayed = K > 0 or frac > 0
        sl = self._sl
        # Per buffer: (buffer, f_old, f_new, a0, a1, output slots [:n+12], readings).
        self._views = tuple(_Views(b, b[sl["old"]], b[sl["new"]], b[sl["a0"]], b[sl["a1"]], b[:n + 12], b[n + 4:n + 12])
                            for b in self._bufs)
        assert sl["a1"].start == sl["new"].stop  # step() fills f_new and a1 with one assignment
        self._new_a1 = tuple(b[sl["new"].start:sl["a1"].stop] for b in self._bufs)
        self._qinv = 1.0 / self.adc_step_m_per_s2
        # The compiled step (avis.kernels) for the linear plant without delay: saturation,
        # the step and the readings in one call instead of ~9 numpy calls (~5 us -> ~1 us).
        self._kern = None
        self._skew = ReadingSkew.of(self, segments) if self.terms.skews else None
        if kernels.compiled is not None and not self._delayed and not self._nl and self._skew is None:
            self._kern = kernels.compiled.plant_new(
                np.ascontiguousarray(self._W2), self._bufs[0], self._bufs[1], self._reading, self.in_range,
                n + 12, sl["new"].start, sl["a1"].start, n + 4, self.saturation_N, self._quantize, self._qinv,
                self.adc_step_m_per_s2, self.range_m_per_s2)
            self._kern_step = kernels.compiled.plant_step
        self.reset()

    # -- running ----------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to rest at t = 0 with the same seed (the same floor and noise again)."""
        seq = np.random.SeedSequence(self.seed)
        # (The children of a SeedSequence depend on their index only: the third stream leaves
        # the floor and the white noise of earlier versions unchanged.)
        floor_seq, noise_seq, lowfreq_seq = seq.spawn(3)
        self._floor = FloorGenerator(self.settings.floor, self.rate_hz, np.random.default_rng(floor_seq))
        self._noise_rng = np.random.default_rng(noise_seq)
        lf = self.settings.sensor_lowfreq
        self._lowfreq = LowFrequencyErrors(lf, self.rate_hz, np.random.default_rng(lowfreq_seq)) if lf.enabled else None
        for b in self._bufs:
            b[:] = 0.0
        self._cur = 0
        self._v = self._bufs[0]
        self._o8 = self._o8_nl
        self._ring[:] = 0.0
        if self._skew is not None:
            self._skew.ring[:] = 0.0
        if self._nonlinear is not None:
            self._nonlinear.reset()
        self.n = 0
        self._refill()
        self._v[self._sl["a0"]] = self._fl[0]
        self._i = 1
        self._o8[:] = 0.0  # readings at t = 0: plant and floor at rest before
        self._measure(0)

    def _refill(self) -> None:
        fl = np.ascontiguousarray(self._floor.block(BLOCK), dtype=float)
        nz = self._noise_rng.standard_normal((BLOCK, 8)) * self.noise_m_per_s2_rms
        if self._lowfreq is not None:
            nz += self._lowfreq.block(BLOCK)  # offset, drift, 1/f: in the reading like the white noise
        if self._kern is not None:  # bound first: a refusal leaves Python and C on the old blocks
            kernels.compiled.plant_blocks(self._kern, fl, nz)  # type: ignore[union-attr]
        self._fl, self._nz = fl, nz

    @property
    def t_s(self) -> float:
        """Time of the latest readings [s] (simulated: n / rate_hz)."""
        return self.n * self.period_s

    @property
    def state(self) -> np.ndarray:
        """The augmented state vector (copy); layout in avis.drivers.sim.model."""
        return self._v[: self._n_x].copy()

    def _measure(self, i: int) -> None:
        """Readings of sample ``i`` of the noise block: noise, ADC rounding, clipping, range flags.

        Common case (every reading finite and inside the range): the four ufuncs of noise and
        rounding, then one range test on plain floats, instead of also clipping and flagging
        with four more ufuncs (each ~0.4 us of overhead on eight values). The readings are
        the same ufunc results, bit for bit; anything else (clipping, NaN, inf) is redone by
        :meth:`_measure_array`.
        """
        r, raw = self.range_m_per_s2, self._reading
        np.add(self._o8, self._nz[i], out=raw)
        if self._quantize:
            # ADC: round to the step 2 range / 2^bits.
            np.multiply(raw, self._qinv, out=raw)
            np.rint(raw, out=raw)
            np.multiply(raw, self.adc_step_m_per_s2, out=raw)
        vals = raw.tolist()
        # max/min of finite values; the sum test catches a NaN that max/min would skip.
        if max(vals) < r and min(vals) > -r and math.isfinite(sum(vals)):
            self.in_range.fill(True)  # always: a driver may have marked a channel invalid in between
        else:
            self._clip_and_flag()  # the readings above are computed already

    def _measure_array(self, i: int) -> None:
        """:meth:`_measure` with ufuncs throughout (the reference of its fast path)."""
        raw = self._reading
        np.add(self._o8, self._nz[i], out=raw)
        if self._quantize:
            # ADC: round to the step 2 range / 2^bits (full scale is clipped below).
            np.multiply(raw, self._qinv, out=raw)
            np.rint(raw, out=raw)
            np.multiply(raw, self.adc_step_m_per_s2, out=raw)
        self._clip_and_flag()

    def _clip_and_flag(self) -> None:
        """The rare path of a reading: clip the noisy, rounded readings to the ADC range and flag
        the channels inside it (NaN stays NaN and is flagged out of range)."""
        reading, tmp, r = self._reading, self._tmp, self.range_m_per_s2
        np.minimum(reading, r, out=tmp)
        np.maximum(tmp, -r, out=reading)
        np.abs(reading, out=tmp)
        np.less(tmp, r, out=self.in_range)

    @property
    def clean_m_per_s2(self) -> np.ndarray:
        """The latest readings without noise, quantization or clipping, shape (8,): y1..y4, b1..b4."""
        return self._o8.copy()

    def step(self, force_N: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hold ``force_N`` (4 commanded forces [N]) for one sample and return the next readings.

        Parameters
        ----------
        force_N : ndarray, shape (4,)
            Commanded forces u1..u4 [N] (anything ``np.asarray`` reads as four floats): clipped
            at ``saturation_N``, held over the interval (ZOH) and, with a delay, acting
            ``delay_s`` later (the module docstring's timing).

        Returns
        -------
        accel_m_per_s2, base_accel_m_per_s2 : ndarray, shape (4,)
            Plate accelerations y1..y4 and floor accelerations b1..b4 at the next sample, with
            noise and quantization. They are the plant's own arrays, overwritten by the next
            step: copy them to keep them.
        """
        i = self._i
        if i == BLOCK:
            self._refill()
            i = 0
        kern = self._kern
        if kern is not None:  # the linear branch below, compiled: saturation, step, readings
            try:
                ok = self._kern_step(kern, self._cur, i, force_N)
            except (TypeError, ValueError):  # not four float64 values: as np.asarray would take them
                ok = self._kern_step(kern, self._cur, i, kernels.as_float4(force_N))
            self._swap()
            if not ok:
                self._clip_and_flag()
        else:
            self._step_python(force_N, i)
        self._i = i + 1
        self.n += 1
        return self.accel_m_per_s2, self.base_accel_m_per_s2

    def _swap(self) -> _Views:
        """The other buffer becomes the current one (the step wrote its result there)."""
        self._cur = nxt = 1 - self._cur
        views = self._views[nxt]
        self._v, self._o8 = views.buf, views.readings
        return views

    def _step_python(self, force_N: np.ndarray, i: int) -> None:
        """:meth:`step` without the kernel: every plant (delays, nonlinear effects) and the
        reference of the compiled linear step."""
        ring, K2, n = self._ring, self._K2, self.n
        buf, old, new, a0, a1, _, _ = self._views[self._cur]
        sat = self.saturation_N
        # Amplifier saturation.
        if not self._delayed:  # u[n] on the whole interval, saturated straight into its slot
            # Plain floats (np.minimum/maximum semantics kept: NaN passes through, as there),
            # and the force and the new floor sample, adjacent in v, in one slice assignment:
            # one numpy call instead of three.
            vals = force_N.tolist() if type(force_N) is np.ndarray else np.asarray(force_N, dtype=float).tolist()
            vals = [sat if v > sat else -sat if v < -sat else v for v in vals]
            vals += self._fl[i].tolist()
            self._new_a1[self._cur][:] = vals
        else:
            slot = ring[n % K2]
            np.minimum(force_N, sat, out=slot)
            np.maximum(slot, -sat, out=slot)
            new[:] = ring[(n - self.delay_samples) % K2]
            old[:] = ring[(n - self.delay_samples - 1) % K2]
            a1[:] = self._fl[i]
        if self._nl:
            self._nonlinear.step(self._v, self._o8)  # type: ignore[union-attr]
            a0[:] = a1
        else:
            self._W2_dot(buf, out=self._swap().out)  # the bound method skips np.dot's dispatch (~0.1 us)
            if self._skew is not None:
                self._skew.read(buf, n, self._o8)
        self._measure(i)

    @property
    def _w(self) -> np.ndarray:
        """The nonlinear point forces held over the last sub-step [N] (tests compare them)."""
        return self._nonlinear.last_w if self._nonlinear is not None else np.zeros(0)

    def run(self, forces_N: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Step through ``forces_N`` (shape (n, 4)): readings before each force, shape (n, 4) twice.

        Row i holds the readings at t_i (taken before force i acts), as a recorder writes them.

        Parameters
        ----------
        forces_N : ndarray, shape (n, 4)
            Commanded forces [N], one row per sample, each passed to :meth:`step`.

        Returns
        -------
        accel_m_per_s2, base_accel_m_per_s2 : ndarray, shape (n, 4)
            Plate accelerations y1..y4 and floor accelerations b1..b4 [m/s^2] of each row (new
            arrays). With a negative timing offset (readings taken early) row i is the
            reading taken just after force i.

        Raises
        ------
        ValueError
            ``forces_N`` is not of shape (n, 4).
        """
        forces_N = np.asarray(forces_N, dtype=float)
        if forces_N.ndim != 2 or forces_N.shape[1] != 4:
            raise ValueError(f"forces must have shape (n, 4), got {forces_N.shape}")
        y = np.empty((len(forces_N), 4))
        b = np.empty((len(forces_N), 4))
        if self.row_advance:  # negative timing offset: the reading after force k is row k's
            for k in range(len(forces_N)):
                self.step(forces_N[k])
                y[k] = self.accel_m_per_s2
                b[k] = self.base_accel_m_per_s2
            return y, b
        for k in range(len(forces_N)):
            y[k] = self.accel_m_per_s2
            b[k] = self.base_accel_m_per_s2
            self.step(forces_N[k])
        return y, b

    def frf(self, freqs_hz: np.ndarray, source: str = "force") -> np.ndarray:
        """Exact frequency response of the sampled linear plant, shape (nf, 8, 4):
        :func:`avis.drivers.sim.truth.plant_frf`.

        The response :meth:`run` produces, row by row, without noise, quantization and
        saturation; nonlinear forces are left out.

        Parameters
        ----------
        freqs_hz : ndarray, shape (nf,)
            Frequencies [Hz].
        source : str
            ``"force"``: from the commanded forces u1..u4; ``"floor"``: from the floor
            acceleration samples under the four springs (given only for the integrating ADC
            without a negative timing offset or a channel skew).

        Returns
        -------
        ndarray, complex, shape (nf, 8, 4)
            Readings [y1..y4, b1..b4] per input: [(m/s^2)/N] from the forces, [-] (m/s^2 per
            m/s^2) from the floor.

        Raises
        ------
        ValueError
            An unknown ``source``, or the floor response where it is not given.
        """
        return plant_frf(self, freqs_hz, source)

    def truth(self) -> dict[str, Any]:
        """What this plant really is, as plain data (:func:`avis.drivers.sim.truth.truth_report`)."""
        return truth_report(self)
