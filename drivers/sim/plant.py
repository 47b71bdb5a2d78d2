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
Nonlinear effects (cubic springs, dry friction) integrate with ``settings.substeps``
predictor-corrector steps per sample: the linear part exactly; the nonlinear point forces
predicted (held explicitly, or linearly implicit where they feed back strongly, the friction's
stick band) and then averaged along the predicted path with their exact antiderivatives, which
is second order for the cubic spring and gets the friction impulse right when a velocity
changes sign inside a step; stuck channels keep the implicit force, so sticking does not
chatter. Against scipy's LSODA on the same continuous model (tests) the error on the effect
itself is 1.4e-4 (cubic) and 1.6e-3 (friction) at the default 2 sub-steps.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from avis import kernels

from avis.drivers.sim.floor import FloorGenerator
from avis.drivers.sim.model import IN_A, IN_F, IN_G, AugmentedModel, build_model, discretize
from avis.drivers.sim.settings import SimSettings

BLOCK = 4096  # samples of floor and noise generated at once
#: Below this |w'| * |dS/dw| a nonlinear sub-step is taken explicitly (the forces' own feedback
#: within one sub-step is under 2 %); above it, linearly implicit (the stiff friction band).
EXPLICIT_BELOW = 0.02
#: Above this, a friction channel is inside its stiff stick band and keeps the implicit force.
STIFF_ABOVE = 0.5


def _solve(A_flat: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve A x = b for A given row-major flat: Cramer's rule for 3x3 (5x faster than
    numpy.linalg.solve at this size), numpy for larger systems."""
    if A_flat.shape[0] != 9:
        k = int(round(np.sqrt(A_flat.shape[0])))
        return np.linalg.solve(A_flat.reshape(k, k), b)
    a11, a12, a13, a21, a22, a23, a31, a32, a33 = A_flat.tolist()
    b1, b2, b3 = b.tolist()
    c11, c12, c13 = a22 * a33 - a23 * a32, a23 * a31 - a21 * a33, a21 * a32 - a22 * a31
    det = a11 * c11 + a12 * c12 + a13 * c13
    x1 = (b1 * c11 + a12 * (a23 * b3 - b2 * a33) + a13 * (b2 * a32 - a22 * b3)) / det
    x2 = (a11 * (b2 * a33 - a23 * b3) + b1 * c12 + a13 * (a21 * b3 - b2 * a31)) / det
    x3 = (a11 * (a22 * b3 - b2 * a32) + a12 * (b2 * a31 - a21 * b3) + b1 * c13) / det
    return np.array((x1, x2, x3))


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
            self.model: AugmentedModel = build_model(cfg, self.settings)
        except ValueError as exc:
            raise _located(cfg, exc) from None
        s = self.settings
        sensors, actuators = cfg.section("sensors"), cfg.section("actuators")
        self.noise_m_per_s2_rms = float(s.noise_m_per_s2_rms if s.noise_m_per_s2_rms is not None
                                        else sensors["noise_m_per_s2_rms"])
        self.range_m_per_s2 = float(sensors["range_m_per_s2"])
        self.adc_step_m_per_s2 = 2.0 * self.range_m_per_s2 / 2.0 ** int(sensors["adc_bits"])
        self.saturation_N = float(s.saturation_N if s.saturation_N is not None else actuators["force_limit_N"])

        # Delay tau = K T + frac: forces u[n-K-1] on [0, frac), u[n-K] on [frac, T).
        tau = sum(e.delay_s for e in s.effect("time_delay"))
        K = int(np.floor(tau / self.period_s + 1e-9))
        frac = tau / self.period_s - K
        frac = 0.0 if frac < 1e-9 else frac
        self.delay_samples = K
        self.delay_fraction = frac
        segments = [(0.0, frac, "old"), (frac, 1.0, "new")] if frac > 0 else [(0.0, 1.0, "new")]

        n = self.model.n_states
        self._n_x = n
        # v = [x, a0, f_old, f_new, a1]: state, floor at t_n, the two delayed forces, floor at
        # t_n+1. The linear step writes [x', a0' = a1, readings] into the *other* of two such
        # buffers (readings land in its force slots, which the next step refills), so a tick
        # copies only the force and the new floor sample.
        self._sl = {"x": slice(0, n), "a0": slice(n, n + 4), "old": slice(n + 4, n + 8),
                    "new": slice(n + 8, n + 12), "a1": slice(n + 12, n + 16)}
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
        L = self._compose(segments)
        Sx = np.hstack([self._S8, np.zeros((8, 16))])
        self._W = np.vstack([L, (self._S8 @ L - Sx) / self.period_s])  # -> [x', readings]
        shift = np.zeros((4, nv))
        shift[:, self._sl["a1"]] = np.eye(4)
        self._W2 = np.vstack([L, shift, self._W[n:]])  # -> [x', a0' = a1, readings]
        self._W2_dot = self._W2.dot

        # Nonlinear set-up.
        self._nl = s.nonlinear
        #: Friction's regularisation velocity [m/s] (None without friction).
        self.stick_velocity_m_per_s: float | None = None
        if self._nl:
            self._setup_nonlinear(segments)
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
        self._views = tuple((b, b[sl["old"]], b[sl["new"]], b[sl["a0"]], b[sl["a1"]], b[:n + 12], b[n + 4:n + 12])
                            for b in self._bufs)
        assert sl["a1"].start == sl["new"].stop  # step() fills f_new and a1 with one assignment
        self._new_a1 = tuple(b[sl["new"].start:sl["a1"].stop] for b in self._bufs)
        self._qinv = 1.0 / self.adc_step_m_per_s2
        # The compiled step (avis.kernels) for the linear plant without delay: saturation,
        # the step and the readings in one call instead of ~9 numpy calls (~5 us -> ~1 us).
        self._kern = None
        if kernels.compiled is not None and not self._delayed and not self._nl:
            self._kern = kernels.compiled.plant_new(
                np.ascontiguousarray(self._W2), self._bufs[0], self._bufs[1], self._reading, self.in_range,
                n + 12, sl["new"].start, sl["a1"].start, n + 4, self.saturation_N, self._quantize, self._qinv,
                self.adc_step_m_per_s2, self.range_m_per_s2)
            self._kern_step = kernels.compiled.plant_step
        self.reset()

    # -- set-up -----------------------------------------------------------------------------
    def _matrices(self, length: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return discretize(self.model.A, self.model.B, length * self.period_s)

    def _segment_map(self, a0: float, a1: float, which: str, Phi, G0, G1) -> np.ndarray:
        """Matrix of x(end) = Phi x + G0_f f + G0_a a(start) + G1_a (a(end) - a(start)) acting on v."""
        n, sl = self._n_x, self._sl
        S = np.zeros((n, n + 16))
        S[:, sl["x"]] = Phi
        S[:, sl[which]] = G0[:, IN_F]
        # Floor at fraction alpha of the interval: (1 - alpha) a0 + alpha a1 (first-order hold).
        S[:, sl["a0"]] = G0[:, IN_A] * (1 - a0) - G1[:, IN_A] * (a1 - a0)
        S[:, sl["a1"]] = G0[:, IN_A] * a0 + G1[:, IN_A] * (a1 - a0)
        return S

    def _compose(self, segments) -> np.ndarray:
        n = self._n_x
        L = np.eye(n + 16)[:n]
        for a0, a1, which in segments:
            if a1 - a0 <= 0:
                continue
            S = self._segment_map(a0, a1, which, *self._matrices(a1 - a0))
            # x_end = S_x x_start + S_rest v_rest, with x_start = L v.
            L = S[:, :n] @ L + np.hstack([np.zeros((n, n)), S[:, n:]])
        return L

    def _setup_nonlinear(self, segments) -> None:
        s, mdl = self.settings, self.model
        cubic = s.effect("cubic_stiffness")
        fric = s.effect("coulomb_friction")
        chans = (list(range(0, 4)) if cubic else []) + (list(range(4, 8)) if fric else [])
        self._nl_chans = np.array(chans)
        self._k3 = cubic[0].k3_N_per_m3 if cubic else 0.0
        self._n_cubic = 4 if cubic else 0
        self._fc = fric[0].force_N if fric else 0.0
        n, nq = self._n_x, mdl.n_q
        C_act = mdl.C_nl[self._nl_chans]
        # Point forces act on the plate only through the nq generalised forces g = Tt w
        # (eq. 19): B_w = B_g Tt. The implicit solve is then nq x nq instead of m x m.
        # The point maps are in C_nl: deflections Ts q (spring rows), velocities Ta q' (actuator rows).
        pts = np.array([C_act[i, 0:nq] if c < 4 else C_act[i, nq:2 * nq] for i, c in enumerate(chans)])
        Tt = pts.T
        Bw = mdl.B[:, IN_G][:, self._nl_chans]
        B_g = Bw @ np.linalg.pinv(Tt)
        if not np.allclose(B_g @ Tt, Bw, rtol=1e-9, atol=1e-12 * np.abs(Bw).max()):
            raise AssertionError("nonlinear forces do not factor through the generalised forces")
        self._Tt = Tt
        self._subs = []
        h_min = 1.0
        g0_norm = 0.0
        for a0, a1, which in segments:
            for j in range(s.substeps):
                b0 = a0 + (a1 - a0) * j / s.substeps
                b1 = a0 + (a1 - a0) * (j + 1) / s.substeps
                Phi, G0, G1 = self._matrices(b1 - b0)
                Lj = self._segment_map(b0, b1, which, Phi, G0, G1)
                P = G0[:, IN_G][:, self._nl_chans] @ np.linalg.pinv(Tt)  # generalised force held over h
                U = C_act @ P
                LL = np.vstack([Lj, C_act @ Lj])  # -> [x_lin; s_lin]
                PU = np.vstack([P, U])
                # Tt diag(w') U = sum_c w'_c outer(Tt[:, c], U[c]): one dot product per step.
                O = np.einsum("kc,cl->ckl", Tt, U).reshape(len(chans), nq * nq)
                self._subs.append((LL, PU, U, O, PU @ Tt))
                # Row-sum norm of s-response to the point forces over one sub-step: with
                # |w'| times it small, an explicit step is as good as the implicit one.
                g0_norm = max(g0_norm, float(np.abs(U @ Tt).sum(axis=1).max()))
                h_min = min(h_min, (b1 - b0) * self.period_s)
        if fric:
            vs = fric[0].stick_velocity_m_per_s
            # Default stick band: the velocity change one sub-step of full friction gives the
            # lightest actuator point, so an explicit overshoot lands inside the implicit band.
            self.stick_velocity_m_per_s = vs if vs is not None else max(
                1e-9, self._fc * h_min / float(np.min(mdl.point_mass_kg)))
        self._g0_norm = g0_norm
        # Constants of the friction law per sub-step: v_s^2 and the stiffness above which a
        # channel counts as stuck (implicit force).
        self._vs2 = None if self.stick_velocity_m_per_s is None else self.stick_velocity_m_per_s ** 2
        self._stiff_limit = STIFF_ABOVE / g0_norm if g0_norm > 0 else math.inf
        self._sig = np.zeros(len(chans))
        self._r = np.zeros(len(chans))
        self._eye_q = np.eye(nq).ravel()
        self._m_nl = len(chans)
        self._M1 = np.zeros(n + len(chans))
        self._M2 = np.zeros(n + len(chans))
        self._last_w: list[float] = [0.0] * len(chans)
        self._s8 = np.zeros(8)

    def _forces(self, vals: list[float]) -> tuple[list[float], list[float], float]:
        """Nonlinear point forces on the plate at the signals ``vals``, their derivatives w.r.t.
        the signals and the largest |derivative| (plain Python on m <= 8 values beats numpy's
        call overhead)."""
        w: list[float] = []
        dw: list[float] = []
        k3 = self._k3
        for d in vals[: self._n_cubic]:
            w.append(-k3 * d * d * d)  # spring force -(k d + k3 d^3): the k3 part
            dw.append(-3.0 * k3 * d * d)
        if len(vals) > self._n_cubic:
            fc, vs2 = self._fc, self._vs2
            for v in vals[self._n_cubic:]:
                r2 = v * v + vs2
                r = math.sqrt(r2)
                w.append(-fc * v / r)
                dw.append(-fc * vs2 / (r2 * r))
        return w, dw, max(abs(d) for d in dw)

    def _path_average(self, s0: list[float], s1: list[float], w_stiff: list[float]) -> list[float]:
        """Mean of each nonlinear force along the straight path s0 -> s1 over a sub-step.

        Exact for a linear path, from the forces' antiderivatives: cubic -k3 (d0^3 + d0^2 d1 +
        d0 d1^2 + d1^3) / 4; friction -F_c (sqrt(v1^2 + v_s^2) - sqrt(v0^2 + v_s^2)) / (v1 - v0),
        which gets the impulse right when the velocity changes sign inside the step (a held
        force would be wrong by up to 2 F_c h there). Channels that start and end the step inside
        the friction's stiff stick band (stuck) keep the implicit force ``w_stiff``: an explicit
        average there would chatter.
        """
        out: list[float] = []
        k3, nc = self._k3, self._n_cubic
        for c in range(nc):
            d0, d1 = s0[c], s1[c]
            out.append(-k3 * (d0 * d0 * d0 + d0 * d0 * d1 + d0 * d1 * d1 + d1 * d1 * d1) / 4.0)
        if len(s0) > nc:
            fc, vs2, limit = self._fc, self._vs2, self._stiff_limit
            for c in range(nc, len(s0)):
                v0, v1 = s0[c], s1[c]
                r0, r1 = math.sqrt(v0 * v0 + vs2), math.sqrt(v1 * v1 + vs2)
                # |w'(v)| = F_c v_s^2 / r^3: large only inside the stick band.
                if fc * vs2 / (r0 * r0 * r0) > limit and fc * vs2 / (r1 * r1 * r1) > limit:
                    out.append(w_stiff[c])
                elif abs(v1 - v0) > 1e-9 * (r0 + r1):
                    out.append(-fc * (r1 - r0) / (v1 - v0))
                else:
                    out.append(-fc * v0 / r0)
        return out

    # -- running ----------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to rest at t = 0 with the same seed (the same floor and noise again)."""
        seq = np.random.SeedSequence(self.seed)
        floor_seq, noise_seq = seq.spawn(2)
        self._floor = FloorGenerator(self.settings.floor, self.rate_hz, np.random.default_rng(floor_seq))
        self._noise_rng = np.random.default_rng(noise_seq)
        for b in self._bufs:
            b[:] = 0.0
        self._cur = 0
        self._v = self._bufs[0]
        self._o8 = self._o8_nl
        self._ring[:] = 0.0
        if self._nl:
            self._last_w = [0.0] * self._m_nl
            self._sig[:] = 0.0
        self.n = 0
        self._refill()
        self._v[self._sl["a0"]] = self._fl[0]
        self._i = 1
        self._o8[:] = 0.0  # readings at t = 0: plant and floor at rest before
        if self._nl:
            self._s8[:] = 0.0
        self._measure(0)

    def _refill(self) -> None:
        fl = np.ascontiguousarray(self._floor.block(BLOCK), dtype=float)
        nz = self._noise_rng.standard_normal((BLOCK, 8)) * self.noise_m_per_s2_rms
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

    def _swap(self) -> tuple:
        """The other buffer becomes the current one (the step wrote its result there)."""
        self._cur = nxt = 1 - self._cur
        views = self._views[nxt]
        self._v, self._o8 = views[0], views[6]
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
            self._step_nonlinear()
            a0[:] = a1
        else:
            self._W2_dot(buf, out=self._swap()[5])  # the bound method skips np.dot's dispatch (~0.1 us)
        self._measure(i)

    def _step_nonlinear(self) -> None:
        """One sample of the nonlinear plant, ``substeps`` predictor-corrector sub-steps.

        Predictor: the point forces held at their start value (explicit) or, where they feed
        back strongly within a step (the friction's stick band), linearly implicit:
        (I - Tt w' U) g = Tt (w(s) + w'(s) (s_lin - s)) with s_new = s_lin + U g, g = Tt w.
        Corrector: the forces averaged along the predicted path (:meth:`_path_average`),
        held over the sub-step; second order for smooth forces and for sign changes.
        """
        v, n, m = self._v, self._n_x, self._m_nl
        sig, r, M1, M2, Tt, eye = self._sig, self._r, self._M1, self._M2, self._Tt, self._eye_q
        for LL, PU, U, O, PG in self._subs:
            s0 = sig.tolist()
            w0, dw0, dmax = self._forces(s0)
            np.dot(LL, v, out=M1)  # [x_lin; s_lin]: the linear step, nonlinear forces off
            if dmax * self._g0_norm < EXPLICIT_BELOW:
                w_pred = w0
                np.dot(PG, w0, out=M2)
            else:
                wd = np.array(w0 + dw0)
                w, dw = wd[:m], wd[m:]
                np.subtract(M1[n:], sig, out=r)
                r *= dw
                r += w
                g = _solve(eye - np.dot(dw, O), np.dot(Tt, r))
                w_pred = (r + dw * (U @ g)).tolist()
                np.dot(PU, g, out=M2)
            M2 += M1
            w_avg = self._path_average(s0, M2[n:].tolist(), w_pred)
            M1 += np.dot(PG, w_avg)
            v[:n] = M1[:n]
            sig[:] = M1[n:]
        self._last_w = w_avg
        s8 = np.dot(self._S8, v[:n])
        np.subtract(s8, self._s8, out=self._o8)
        self._o8 *= self.rate_hz
        self._s8 = s8

    @property
    def _w(self) -> np.ndarray:
        """The nonlinear point forces held over the last sub-step [N] (cubic spring forces,
        then friction forces, of the effects switched on)."""
        return np.array(self._last_w)

    def run(self, forces_N: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Step through ``forces_N`` (shape (n, 4)): readings before each force, shape (n, 4) twice.

        Row i holds the readings at t_i (taken before force i acts), as a recorder writes them.
        """
        forces_N = np.asarray(forces_N, dtype=float)
        if forces_N.ndim != 2 or forces_N.shape[1] != 4:
            raise ValueError(f"forces must have shape (n, 4), got {forces_N.shape}")
        y = np.empty((len(forces_N), 4))
        b = np.empty((len(forces_N), 4))
        for k in range(len(forces_N)):
            y[k] = self.accel_m_per_s2
            b[k] = self.base_accel_m_per_s2
            self.step(forces_N[k])
        return y, b

    def frf(self, freqs_hz: np.ndarray, source: str = "force") -> np.ndarray:
        """Exact frequency response of the sampled linear plant, the one :meth:`run` produces.

        From the recorded force u[n] (``source="force"``) or the floor acceleration samples
        (``source="floor"``, one column per spring) to the readings [y1..y4, b1..b4] of the same
        row, without noise, quantization and saturation; nonlinear forces left out. With the
        fused map x[n+1] = W_xx x[n] + W_xin v_in, the delayed forces f_new = z^-K u and
        f_old = z^-(K+1) u, the floor a1 = z a0, and readings r = S (1 - z^-1) x / T:

            R / U = S (1 - z^-1) / T (z I - W_xx)^-1 W_xin(z).

        Returns
        -------
        ndarray, complex, shape (nf, 8, 4)
        """
        f = np.asarray(freqs_hz, dtype=float)
        z = np.exp(2j * np.pi * f * self.period_s)
        n, sl = self._n_x, self._sl
        Wx = self._W[:n]
        K = self.delay_samples
        out = np.empty((len(f), 8, 4), dtype=complex)
        eye = np.eye(n)
        for i, zi in enumerate(z):
            if source == "force":
                bx = Wx[:, sl["new"]] * zi ** -K + Wx[:, sl["old"]] * zi ** -(K + 1)
            elif source == "floor":
                bx = Wx[:, sl["a0"]] + Wx[:, sl["a1"]] * zi
            else:
                raise ValueError(f"source must be force or floor, got {source!r}")
            out[i] = self._S8 @ np.linalg.solve(zi * eye - Wx[:, :n], bx) * ((1 - 1 / zi) * self.rate_hz)
        return out

    def truth(self) -> dict[str, Any]:
        """What this plant really is, as plain data (for a recording's ``truth:`` key)."""
        p = self.model.table
        d = self.settings.truth_dict()
        d["table"] = {
            "spring_stiffness_N_per_m": [float(v) for v in p.springs_N_per_m],
            "actuator_stiffness_N_per_m": p.actuator_stiffness_N_per_m,
            "actuator_damping_Ns_per_m": p.actuator_damping_Ns_per_m,
            "mass_kg": p.mass_kg, "inertia_xx_kgm2": p.inertia_xx_kgm2, "inertia_yy_kgm2": p.inertia_yy_kgm2,
            "com_x_m": p.com_x_m, "com_y_m": p.com_y_m,
        }
        d["sensors"] = {"noise_m_per_s2_rms": self.noise_m_per_s2_rms, "adc_step_m_per_s2": self.adc_step_m_per_s2,
                        "range_m_per_s2": self.range_m_per_s2, "quantize": self.settings.quantize}
        d["saturation_N"] = self.saturation_N
        if self.model.flex_modal_mass_kg is not None:
            d["plate_flex_modal_mass_kg"] = self.model.flex_modal_mass_kg
        if self.stick_velocity_m_per_s is not None:
            d["friction_stick_velocity_m_per_s"] = self.stick_velocity_m_per_s
        d["floor"] = {"kind": self.settings.floor.kind, "level_m_per_s2_rms": self.settings.floor.level_m_per_s2_rms,
                      "pattern": self.settings.floor.pattern}
        return d
