"""Objectives and constraints of a controller on the sampled loop, nominal and over an uncertainty set.

What :mod:`avis.controllers.tuning` searches against and ``avis design`` reports, for any
discrete controller s+ = A s + B y, v = C s + D y (accelerations [m/s^2] -> forces [N]) on the
loop of :mod:`avis.controllers.sampled` (zero-order hold, one sample of computation delay):

* **transmissibility** 4 z_c / sum(d_i) (section 6.2.2) on the nominal table: the peak over
  0.3-400 Hz, the reduction below passive at the passive resonance, and the excess over passive
  at 30 and 100 Hz (negative: better than the passive table);
* **disk margins** (balanced, skew 0; Blight, Dailey & Gangsaas 1994, Seiler et al. 2020) at the
  plant input. One loop at a time (loop i broken, the other three closed): alpha_i =
  1 / max_w |S_i - 1/2| with S_i = 1 / (1 + L_i); the loop tolerates any gain in
  [(1 - alpha/2)/(1 + alpha/2), (1 + alpha/2)/(1 - alpha/2)] together with any phase up to
  +-2 atan(alpha/2). All loops at once: alpha = 1 / max_w mu(S - I/2) for independent complex
  perturbations on the four channels; mu is bounded above by the singular value of the
  diagonally scaled matrix (D at identity and at the Perron scaling of |S - I/2|, the smaller
  taken), a guaranteed (conservative) margin; with slycot installed (the ``robust`` extra)
  python-control's MIMO ``disk_margins`` gives the exact value, which is used, and both are
  reported (:mod:`avis.controllers.disk_margins`). The SISO formula is disk_margins' own
  (checked against it in the tests);
* **robust stability** over an :class:`UncertaintySet` (mass, spring and actuator stiffness,
  extra transport delay, actuator lag, one sensor's gain): the spectral radius of the sampled
  loop with each member's plant;
* **force budgets**: the rms force per actuator that white sensor noise causes (discrete
  Lyapunov equation, :func:`avis.controllers.sampled.sensor_noise_force_rms`), and the rms force a
  stated floor (band-limited white floor acceleration, the simulator's default shape at a
  design level) asks of each actuator, three times which must stay under the force limit;
  and the rms force the accelerometers' white, 1/f and random-walk noise causes over a low band
  (0.01-1 Hz) and overall (0.01 Hz to Nyquist; :mod:`avis.controllers.noise_force`), the low
  band's within :attr:`Targets.lowfreq_noise_force_fraction` of the limit.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import control
import numpy as np
from scipy import linalg, optimize

from avis.plant import TableParameters, base_response, db, force_response, transmissibility

from avis.controllers.noise_force import SensorNoise, force_per_sensor_noise, noise_force_rms
from avis.controllers.disk_margins import (BOUND_NO_SLYCOT, all_loops_disk_margin, disk_margin_siso,
                                           margins_from_alpha, mu_upper_bound)  # noqa: F401 (re-exported)
from avis.controllers.sampled import (DiscretePlant, _freq_response, _input_loop, _loop_at_a_time,
                                      closed_loop_matrix, discrete_plant, sensor_noise_force_rms)


@dataclass(frozen=True)
class UncertaintySet:
    """The plants a design must stay stable on (issue 16's set), each varied alone.

    Attributes
    ----------
    mass_factors : tuple of float
        Payload mass and both inertias scaled together [-].
    stiffness_factors : tuple of float
        Spring stiffness k and actuator stiffness ka each scaled (separately) [-].
    extra_delay_s : float
        Transport delay added to the force path on top of the loop's own sample [s].
    actuator_lag_hz : float
        Corner of a first-order lag in every actuator [Hz].
    sensor_gain : float
        Gain of one accelerometer (each in turn) [-].
    """

    mass_factors: tuple[float, ...] = (0.3, 3.0)
    stiffness_factors: tuple[float, ...] = (0.8, 1.2)
    extra_delay_s: float = 1.5e-3
    actuator_lag_hz: float = 120.0
    sensor_gain: float = 0.8

    def members(self, p: TableParameters, rate_hz: float) -> list[tuple[str, DiscretePlant]]:
        """(name, sampled plant) of every member; the nominal plant is not among them.

        Each member is one :class:`~avis.controllers.robust_pairs.Perturbation` applied alone
        (the same construction as the pairs of avis.controllers.robust_pairs; plants cached).
        """
        from avis.controllers.robust_pairs import perturbations, perturbed_plant

        return [(x.name, perturbed_plant(p, rate_hz, (x,))) for x in perturbations(self)]

    def summary(self) -> dict:
        return {"mass_factors": list(self.mass_factors), "stiffness_factors": list(self.stiffness_factors),
                "extra_delay_s": self.extra_delay_s, "actuator_lag_hz": self.actuator_lag_hz,
                "sensor_gain": self.sensor_gain}


def delayed_zoh_plant(sys: control.StateSpace, rate_hz: float, delay_s: float) -> DiscretePlant:
    """Exact ZOH discretization of a continuous 4 x 4 force -> acceleration model with an input delay.

    With delay tau = n T + e (0 <= e < T) the held force reaches the plant as u(t - tau), so
    x[k+1] = Phi x[k] + e^{A (T - e)} Gamma(e) u[k-n-1] + Gamma(T - e) u[k-n] with
    Gamma(t) = int_0^t e^{A s} ds B, and the feedthrough sees u[k-n-1] (u[k-n] when e = 0).
    The past forces are a shift register in the state.
    """
    A, B, C, D = (np.asarray(x, dtype=float) for x in (sys.A, sys.B, sys.C, sys.D))
    T = 1.0 / rate_hz
    nx, nu = A.shape[0], B.shape[1]
    n = int(np.floor(delay_s / T + 1e-9))
    e = max(delay_s - n * T, 0.0)
    if e < 1e-12 * T:
        e = 0.0

    def gamma(t: float) -> tuple[np.ndarray, np.ndarray]:
        E = linalg.expm(np.block([[A, B], [np.zeros((nu, nx + nu))]]) * t)
        return E[:nx, :nx], E[:nx, nx:]

    Phi, _ = gamma(T)
    Phi_late, G_late = gamma(T - e)
    G_early = Phi_late @ gamma(e)[1] if e > 0 else np.zeros((nx, nu))
    m = n + (1 if e > 0 else 0)                      # register length: u[k-1] .. u[k-m]
    N = nx + m * nu
    Ad, Bd = np.zeros((N, N)), np.zeros((N, nu))
    Cd, Dd = np.zeros((C.shape[0], N)), np.zeros((C.shape[0], nu))
    Ad[:nx, :nx] = Phi

    def feed(lag: int, gain: np.ndarray, rows: slice, Mx: np.ndarray, Mu: np.ndarray) -> None:
        """Add gain * u[k-lag] to the rows of (Mx | Mu)."""
        if lag == 0:
            Mu[rows] += gain
        else:
            Mx[rows, nx + (lag - 1) * nu: nx + lag * nu] += gain

    feed(n, G_late, slice(0, nx), Ad, Bd)
    if e > 0:
        feed(n + 1, G_early, slice(0, nx), Ad, Bd)
    if m:
        Bd[nx:nx + nu] = np.eye(nu)                  # u[k] -> register slot 1
        for j in range(1, m):
            Ad[nx + j * nu: nx + (j + 1) * nu, nx + (j - 1) * nu: nx + j * nu] = np.eye(nu)
    Cd[:, :nx] = C
    feed(n + 1 if e > 0 else n, D, slice(0, C.shape[0]), Cd, Dd)
    return DiscretePlant(Ad, Bd, Cd, Dd, rate_hz)


@dataclass(frozen=True)
class Targets:
    """Issue 16's targets for the default payload (feedback only); the tuner's constraints.

    Attributes
    ----------
    peak_db : float
        Largest closed-loop transmissibility over ``band_hz`` [dB].
    resonance_reduction_db : float
        At least this far below passive at the passive resonance [dB].
    excess_30hz_db, excess_100hz_db : float
        Closed loop minus passive at 30 / 100 Hz at most [dB] (-3: 3 dB better than passive).
    disk_gain_margin_db, disk_phase_margin_deg : float
        Balanced disk margins per loop and all loops at once, at least (+-dB, +-deg).
    noise_force_fraction : float
        Sensor-noise force rms per actuator at most this fraction of the force limit.
    floor_level_m_per_s2_rms : float
        Design floor: band-limited white acceleration over ``floor_band_hz`` at this rms
        (10x the simulator's default floor); 3 sigma of the force it needs must fit the limit.
    band_hz : tuple of float
        Band of the peak [Hz].
    lowfreq_band_hz : tuple of float
        Low band of the sensor-noise force [Hz] (1/f and random walk dominate there).
    lowfreq_noise_force_fraction : float
        Its rms per actuator at most this fraction of the force limit. 0.1: that force is slow
        (a wandering bias on each actuator, seconds to minutes), so it adds to whatever the floor
        asks at the same time; at 3 sigma it takes 30 % of the range, leaving 70 % for the floor
        and the drift of the offsets (the design floor's 3 sigma force is 5-21 % of the limit
        for the designs of the payloads in config/; the tuned loop's response to the
        simulator's 1e-4 m/s^2/s drift, ~6.7 N after 300 s, is 34 %).
    """

    peak_db: float = 0.1
    resonance_reduction_db: float = 30.0
    excess_30hz_db: float = -3.0
    excess_100hz_db: float = 0.0
    disk_gain_margin_db: float = 12.0
    disk_phase_margin_deg: float = 60.0
    noise_force_fraction: float = 0.01
    floor_level_m_per_s2_rms: float = 0.1
    floor_band_hz: tuple[float, float] = (1.0, 200.0)
    band_hz: tuple[float, float] = (0.3, 400.0)
    lowfreq_band_hz: tuple[float, float] = (0.01, 1.0)
    lowfreq_noise_force_fraction: float = 0.1


@dataclass(frozen=True)
class Objectives:
    """What a controller achieves on the sampled loop (see the module docstring). dB, Hz, deg, N.

    ``robust_spectral_radius`` maps each uncertainty member to the loop's spectral radius
    (< 1: stable); ``disk_*_loop`` are the smallest over the four loops. ``peak_db`` is over the
    target band; ``peak_below_band_db`` the largest value from 0.01 Hz up to the band's lower
    edge (a slow leak moves the low-frequency bump below 0.3 Hz, where it is still there).
    ``noise_force_lowfreq_N_rms`` / ``noise_force_total_N_rms``: the largest per actuator of the
    rms force from white + 1/f + random-walk sensor noise over the low band and from 0.01 Hz to
    Nyquist (:mod:`avis.controllers.noise_force`). ``disk_*_all_*`` are the exact all-loops margin
    where slycot is installed, else the bound; ``disk_*_all_bound_*`` always the bound, and
    ``disk_margin_all_method`` says which the first is (avis.controllers.disk_margins).
    """

    stable: bool
    peak_db: float
    peak_hz: float
    resonance_hz: float
    resonance_reduction_db: float
    excess_30hz_db: float
    excess_100hz_db: float
    disk_gain_margin_loop_db: float
    disk_phase_margin_loop_deg: float
    disk_gain_margin_all_db: float
    disk_phase_margin_all_deg: float
    noise_force_N_rms: float
    floor_force_N_rms: float
    force_limit_N: float
    robust_spectral_radius: dict[str, float] = field(default_factory=dict)
    peak_below_band_db: float = float("-inf")
    noise_force_lowfreq_N_rms: float = 0.0
    noise_force_total_N_rms: float = 0.0
    disk_gain_margin_all_bound_db: float = float("nan")
    disk_phase_margin_all_bound_deg: float = float("nan")
    disk_margin_all_method: str = BOUND_NO_SLYCOT

    @property
    def robust_stable(self) -> bool:
        return self.stable and all(r < 1.0 for r in self.robust_spectral_radius.values())

    def checks(self, t: Targets) -> dict[str, bool]:
        """Target name -> met."""
        return {
            "stable": self.stable,
            "peak": self.peak_db <= t.peak_db,
            "resonance": self.resonance_reduction_db >= t.resonance_reduction_db,
            "30 Hz": self.excess_30hz_db <= t.excess_30hz_db,
            "100 Hz": self.excess_100hz_db <= t.excess_100hz_db,
            "disk margin per loop": (self.disk_gain_margin_loop_db >= t.disk_gain_margin_db
                                     and self.disk_phase_margin_loop_deg >= t.disk_phase_margin_deg),
            "disk margin all loops": (self.disk_gain_margin_all_db >= t.disk_gain_margin_db
                                      and self.disk_phase_margin_all_deg >= t.disk_phase_margin_deg),
            "robust stability": self.robust_stable,
            "noise force": self.noise_force_N_rms <= t.noise_force_fraction * self.force_limit_N,
            "floor force": 3 * self.floor_force_N_rms <= self.force_limit_N,
            "low-frequency noise force": self.noise_force_lowfreq_N_rms <= t.lowfreq_noise_force_fraction
            * self.force_limit_N,
        }

    def summary(self, t: Targets | None = None) -> dict:
        out = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "robust_spectral_radius"}
        out["robust_spectral_radius"] = dict(self.robust_spectral_radius)
        out["robust_stable"] = self.robust_stable
        if t is not None:
            out["targets"] = {k: v for k, v in t.__dict__.items()}
            out["met"] = self.checks(t)
        return out


def passive_resonance_hz(p: TableParameters) -> float:
    """Frequency of the passive transmissibility's peak [Hz] (grid, then bounded refinement)."""
    f = np.logspace(-1, 2.5, 800)
    k = int(np.argmax(np.abs(transmissibility(p, f))))
    r = optimize.minimize_scalar(lambda lf: -abs(transmissibility(p, np.array([10.0**lf]))[0]),
                                 bounds=(np.log10(f[max(k - 1, 0)]), np.log10(f[min(k + 1, len(f) - 1)])),
                                 method="bounded", options={"xatol": 1e-7})
    return float(10.0**r.x)


class LoopEvaluator:
    """Objectives of controllers on one payload at one rate (plant responses computed once).

    Parameters
    ----------
    p : TableParameters
    rate_hz : float
    force_limit_N : float
        The actuators' force limit [N].
    sensor_noise_m_per_s2_rms : float
        Accelerometer noise per sample [m/s^2].
    uncertainty : UncertaintySet, optional
    targets : Targets, optional
    n_freqs : int
        Points of the log grid from 0.01 Hz to just below Nyquist.
    sensor_noise : SensorNoise, optional
        The accelerometers' 1/f and random-walk terms for the low-frequency noise force (default:
        :class:`SensorNoise`'s); its white term is ``sensor_noise_m_per_s2_rms`` whatever it says.
    exact_disk_margins : bool
        Exact all-loops disk margins where slycot is installed (default); False: the bound only.
    """

    def __init__(self, p: TableParameters, rate_hz: float, force_limit_N: float, sensor_noise_m_per_s2_rms: float,
                 uncertainty: UncertaintySet | None = None, targets: Targets | None = None, n_freqs: int = 700,
                 sensor_noise: SensorNoise | None = None, exact_disk_margins: bool = True):
        self.p, self.rate_hz, self.force_limit_N = p, float(rate_hz), float(force_limit_N)
        self.noise = float(sensor_noise_m_per_s2_rms)
        sn = sensor_noise or SensorNoise()
        self.sensor_noise = SensorNoise(self.noise, sn.flicker_m_per_s2_per_sqrt_hz, sn.random_walk_m_per_s2_per_sqrt_s)
        #: All-loops disk margin exact (slycot) or the bound only (the module docstring).
        self.exact_disk_margins = bool(exact_disk_margins)
        self.uncertainty = uncertainty or UncertaintySet()
        self.targets = targets or Targets()
        T = 1.0 / rate_hz
        self.resonance_hz = passive_resonance_hz(p)
        # The figures' frequencies are grid points, so none is interpolated.
        f = np.union1d(np.logspace(-2, np.log10(0.499 * rate_hz), n_freqs), [self.resonance_hz, 30.0, 100.0])
        self.freqs_hz = f
        w = 2 * np.pi * f
        self.zf = np.exp(1j * w * T)
        self.plant = discrete_plant(p, rate_hz)
        self.Pw = _freq_response(self.plant.Ad, self.plant.Bd, self.plant.C, self.plant.D, self.zf)
        self.G_yd = base_response(p, f, "actuator_accel") @ np.ones(4)
        self.G_zd = transmissibility(p, f)
        self.G_zu = force_response(p, f, "generalized_disp")[:, 0, :]
        self.H0 = (1 - np.exp(-1j * w * T)) / (1j * w * T)
        self.passive_db = db(self.G_zd)
        self.members = self.uncertainty.members(p, rate_hz)
        lo, hi = self.targets.band_hz
        self.band = (f >= lo) & (f <= min(hi, 0.499 * rate_hz))
        flo, fhi = self.targets.floor_band_hz
        self.floor_sel = (f >= flo) & (f <= min(fhi, 0.499 * rate_hz))
        self.noise_psd = self.sensor_noise.psd(f, rate_hz)

    def responses(self, Kz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(transmissibility, force per floor acceleration (nf, 4), input loop M (nf, 4, 4)) from the
        controller's frequency response K(e^{jwT}) (nf, 4, 4) on :attr:`freqs_hz`."""
        KPd = Kz / self.zf[:, None, None]                  # controller, then the one-sample delay
        S = np.eye(4) - self.Pw @ KPd
        Y = np.linalg.solve(S, self.G_yd[:, :, None])[:, :, 0]
        W = (KPd @ Y[:, :, None])[:, :, 0]                 # force per floor displacement
        Tcl = self.G_zd + np.einsum("fi,fi->f", self.G_zu, W) * self.H0
        w = 2 * np.pi * self.freqs_hz
        M = KPd @ self.Pw                                  # loop broken at the plant input
        return Tcl, W / (-(w**2))[:, None], M

    def evaluate(self, A, B, C, D, robust: bool = True, Kz: np.ndarray | None = None) -> Objectives:
        """All objectives of the controller (A, B, C, D).

        ``robust=False`` skips the member loops; ``Kz`` is the controller's frequency response on
        :attr:`freqs_hz` when the caller has it in a cheaper form (the tuner's zpk), else it is
        computed from the matrices.
        """
        A, B, C, D = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (A, B, C, D))
        rho = float(np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(self.plant, A, B, C, D)))))
        stable = rho < 1.0
        if Kz is None:
            Kz = _freq_response(A, B, C, D, self.zf)
        Tcl, Wa, M = self.responses(Kz)
        f = self.freqs_hz
        tdb = db(Tcl)
        k = int(np.argmax(np.where(self.band, tdb, -np.inf)))
        below = f < self.targets.band_hz[0]
        peak_below = float(tdb[below].max()) if below.any() else float("-inf")

        def at(x: np.ndarray, fx: float) -> float:
            return float(np.interp(np.log(fx), np.log(f), x))

        # Disk margins: one loop at a time and all at once (module docstring).
        a_loop = min(disk_margin_siso(1.0 / (1.0 + _loop_at_a_time(M, i))) for i in range(4))
        Sm = np.linalg.inv(np.eye(4) - M)                  # (I + L)^-1 with L = -M
        loop = None
        if self.exact_disk_margins:
            loop = -control.ss(*_input_loop(self.plant, A, B, C, D), 1.0 / self.rate_hz)  # L = -M
        dm = all_loops_disk_margin(Sm - 0.5 * np.eye(4), loop, 2 * np.pi * f, exact=self.exact_disk_margins)
        gl, pl = margins_from_alpha(a_loop)
        ga, pa = margins_from_alpha(dm.alpha)
        gb, pb = margins_from_alpha(dm.alpha_bound)
        if stable:
            noise = float(np.max(sensor_noise_force_rms(self.plant, A, B, C, D, self.noise)))
            # Floor force: flat acceleration PSD over the floor band with the design rms.
            sel = self.floor_sel
            psd = self.targets.floor_level_m_per_s2_rms**2 / (f[sel][-1] - f[sel][0])
            floor = float(np.max(np.sqrt(np.trapezoid(np.abs(Wa[sel]) ** 2 * psd, f[sel], axis=0))))
            V = force_per_sensor_noise(Kz, M)
            low = float(np.max(noise_force_rms(V, f, self.noise_psd, self.targets.lowfreq_band_hz)))
            total = float(np.max(noise_force_rms(V, f, self.noise_psd, (f[0], f[-1]))))
        else:
            noise = floor = low = total = float("inf")
            gl = pl = ga = pa = gb = pb = 0.0
        radii = {}
        if robust:
            for name, plant in self.members:
                radii[name] = float(np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(plant, A, B, C, D)))))
        return Objectives(stable, float(tdb[k]), float(f[k]), self.resonance_hz,
                          at(self.passive_db, self.resonance_hz) - at(tdb, self.resonance_hz),
                          at(tdb, 30.0) - at(self.passive_db, 30.0), at(tdb, 100.0) - at(self.passive_db, 100.0),
                          gl, pl, ga, pa, noise, floor, self.force_limit_N, radii, peak_below, low, total,
                          gb, pb, dm.method)


def design_objectives(designs, p: TableParameters, force_limit_N: float, uncertainty: UncertaintySet | None = None,
                      targets: Targets | None = None, sensor_noise: SensorNoise | None = None) -> dict[str, Objectives]:
    """Objectives of every design of a :class:`avis.controllers.design.Designs` that was realised.

    The runtime checks of a design (its acceptance checks) stay in ``design.py``; these are the
    figures the tuner works against, for ``avis design`` to print beside them.
    """
    noise = 1.0e-4
    out: dict[str, Objectives] = {}
    ev = None
    for name in designs.names:
        d = designs[name]
        if d.analysis is None:
            continue
        noise = d.analysis.sensor_noise_m_per_s2_rms
        if ev is None:
            ev = LoopEvaluator(p, designs.rate_hz, force_limit_N, noise, uncertainty, targets,
                               sensor_noise=sensor_noise)
        out[name] = ev.evaluate(d.A, d.B, d.C, d.D)
    return out
