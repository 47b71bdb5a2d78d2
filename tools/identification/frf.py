"""MIMO frequency response estimation from time series: H1, coherences, confidence bands.

The estimator is the multiple-input H1 of Bendat & Piersol (ch. 7, 9): with the one-sided
cross-spectral matrices G_yr (outputs x references) and G_ur (inputs x references) averaged
over Welch segments, the FRF matrix at each frequency line is

    H = G_yr G_ur^-1,

which with the references r = u (the actuator forces themselves) is the ordinary MIMO H1,
H = G_yu G_uu^-1. Passing the injected excitation e as references gives the closed-loop
(instrumental-variable) estimate, unbiased by feedback because e is uncorrelated with the
sensor noise.

The spectra come from :func:`scipy.signal.csd`, whose convention is csd(x, y) = E[conj(X) Y];
so ``G[a, b] = E[Z_a conj(Z_b)] = csd(z_b, z_a)``: the second argument carries the row.

Uncertainty (Bendat & Piersol eq. 9.71-9.73, Pintelon & Schoukens ch. 2): with q inputs and
n_d averages, the noise on output i is G_nn,i = G_yy,i (1 - gamma^2_i:u) (multiple coherence),
and the complex error of H_ij is circular Gaussian with variance
sigma^2_ij = G_nn,i [G_uu^-1]_jj / (n_d - q). A confidence disc of probability p has radius
r = sigma sqrt(F_{2, 2(n_d - q)}(p)); the magnitude and phase bands follow from the disc.

Welch helpers (segment length, effective averages, the window's leakage kernel) live in
:mod:`avis.tools.identification.spectra` and are importable from here too.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable, Iterable, Sequence

import numpy as np
import scipy.signal
import scipy.stats

from avis.tools.identification.spectra import cross_spectra, default_nperseg, effective_averages, leakage_kernel

#: A line counts as excited when every input has at least this fraction of its largest auto
#: spectrum in the band there (a multisine's empty lines sit ~1e-20 below).
EXCITED_FRACTION = 1e-8
#: Lines below this fraction are empty: what a periodic excitation leaves between its lines.
EMPTY_FRACTION = 1e-14
#: Model output sets an FRF can be compared with (names of avis.plant.force_response outputs).
OUTPUT_KINDS = ("actuator_accel", "spring_accel", "actuator_disp", "spring_disp")


#: Largest median condition number of the inputs' coherence matrix an H1 estimate accepts.
MAX_INPUT_CONDITION = 1e3

@dataclass(frozen=True)
class FrfEstimate:
    """An estimated FRF matrix with its statistics.

    Attributes
    ----------
    freqs_hz : ndarray, shape (nf,)
        Frequency lines [Hz].
    H : ndarray, complex, shape (nf, ny, nu)
        FRF from input j to output i [output unit / input unit], e.g. [m/s^2 / N].
    coherence : ndarray, shape (nf, ny, nu)
        Ordinary coherence gamma^2_ij = |G_yu,ij|^2 / (G_uu,jj G_yy,ii). With several
        uncorrelated inputs it is the share of output i's power due to input j.
    multiple_coherence : ndarray, shape (nf, ny)
        Multiple coherence gamma^2_i:u = G_yu G_uu^-1 G_uy / G_yy: the share of output i's power
        explained linearly by all inputs together; 1 - it is the noise share.
    n_averages : float
        Effective number of independent averages n_d (Welch segments corrected for overlap).
    H_std : ndarray, shape (nf, ny, nu)
        Standard deviation of the complex error of H [same unit as H], E|H_est - H|^2 = H_std^2.
    input_names, output_names : tuple of str
        Recording column names (``u1``..``u4``, ``y1``..``y4``) or UFF node labels.
    output_kind : str
        Which model output the FRF compares with (one of :data:`OUTPUT_KINDS`);
        ``actuator_accel`` for the runtime's collocated accelerometers.
    sample_rate_hz : float or None
        Sample rate of the time series it came from (None for analyser / UFF data).
    noise_psd : ndarray, shape (nf, ny)
        G_nn,i, the output power not explained by the inputs [output unit^2 / Hz].
    input_psd : ndarray, shape (nf, nu)
        Auto spectra of the inputs [input unit^2 / Hz].
    n_inputs_rank : int
        Number of inputs q the estimator inverted for (degrees of freedom of the band).
    nperseg : int or None
        Welch segment length [samples] (None for analyser / UFF data).
    window : str
        Welch window name.
    line_spectrum : bool
        True when the excitation had power only on some lines (a multisine whose period divides
        the segment): the estimate then uses the rectangular window without overlap, keeps
        only the excited lines, and has no leakage there.
    """

    freqs_hz: np.ndarray
    H: np.ndarray
    coherence: np.ndarray
    multiple_coherence: np.ndarray
    n_averages: float
    H_std: np.ndarray
    input_names: tuple[str, ...] = ("u1", "u2", "u3", "u4")
    output_names: tuple[str, ...] = ("y1", "y2", "y3", "y4")
    output_kind: str = "actuator_accel"
    sample_rate_hz: float | None = None
    noise_psd: np.ndarray | None = field(default=None, repr=False)
    input_psd: np.ndarray | None = field(default=None, repr=False)
    n_inputs_rank: int = 1
    nperseg: int | None = None
    window: str = "hann"
    line_spectrum: bool = False

    @property
    def shape(self) -> tuple[int, int, int]:
        nf, ny, nu = self.H.shape
        return nf, ny, nu

    def band_radius(self, level: float = 0.95) -> np.ndarray:
        """Radius of the confidence disc around each H value at probability ``level``, shape like H.

        |H_true - H| < radius with probability ``level`` (F distribution with 2 and
        2 (n_d - q) degrees of freedom, module docstring).
        """
        dof = max(2.0 * (self.n_averages - self.n_inputs_rank), 2.0)
        return self.H_std * np.sqrt(scipy.stats.f.ppf(level, 2, dof))

    def magnitude_band(self, level: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper magnitude bounds (|H| -/+ radius, lower clipped at 0), shapes like H."""
        r = self.band_radius(level)
        mag = np.abs(self.H)
        return np.maximum(mag - r, 0.0), mag + r

    def phase_band_rad(self, level: float = 0.95) -> np.ndarray:
        """Half width of the phase band [rad]: arcsin(radius / |H|), pi where the disc holds 0."""
        r = self.band_radius(level)
        mag = np.abs(self.H)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(mag > 0, r / mag, np.inf)
        return np.where(ratio < 1.0, np.arcsin(np.minimum(ratio, 1.0)), np.pi)

    def within_band(self, H_model: np.ndarray, level: float = 0.95) -> np.ndarray:
        """Boolean array, True where a model FRF lies inside the confidence disc."""
        return np.abs(np.asarray(H_model) - self.H) <= self.band_radius(level)

    def select(self, band_hz: tuple[float, float] | None = None, outputs: Sequence[int] | None = None,
               inputs: Sequence[int] | None = None) -> "FrfEstimate":
        """A copy restricted to a frequency band and/or some outputs / inputs (by index)."""
        f = self.freqs_hz
        keep = np.ones(f.shape, bool) if band_hz is None else (f >= band_hz[0]) & (f <= band_hz[1])
        oi = np.arange(self.H.shape[1]) if outputs is None else np.asarray(outputs, int)
        ii = np.arange(self.H.shape[2]) if inputs is None else np.asarray(inputs, int)

        def cut3(a: np.ndarray) -> np.ndarray:
            return a[keep][:, oi][:, :, ii]

        return replace(
            self, freqs_hz=f[keep], H=cut3(self.H), coherence=cut3(self.coherence),
            multiple_coherence=self.multiple_coherence[keep][:, oi], H_std=cut3(self.H_std),
            input_names=tuple(self.input_names[i] for i in ii), output_names=tuple(self.output_names[i] for i in oi),
            noise_psd=None if self.noise_psd is None else self.noise_psd[keep][:, oi],
            input_psd=None if self.input_psd is None else self.input_psd[keep][:, ii],
        )


def cross_spectral_matrix(x: np.ndarray, z: np.ndarray, fs: float, nperseg: int, noverlap: int,
                          window: str = "hann", detrend: str | bool = "constant") -> tuple[np.ndarray, np.ndarray]:
    """G[a, b] = E[Z_a conj(X_b)] for all pairs, one-sided [unit_z unit_x / Hz], shape (nf, nz, nx).

    Parameters
    ----------
    x : ndarray, shape (n, nx)
        Reference signals (columns).
    z : ndarray, shape (n, nz)
        Signals to correlate with the references.

    Notes
    -----
    scipy's csd(x, y) is E[conj(X) Y]; broadcasting x over rows (axis 1 of the pair grid) and z
    over columns gives csd(x_b, z_a) = E[conj(X_b) Z_a] at index [a, b].
    """
    x = np.asarray(x, float)
    z = np.asarray(z, float)
    nx = x.shape[1]
    sp = cross_spectra([np.hstack([x, z])], nx + z.shape[1], fs, nperseg, noverlap, window, detrend)
    return sp.freqs_hz, sp.S[:, nx:, :nx]


def estimate_frf(u: np.ndarray, y: np.ndarray, sample_rate_hz: float, *, references: np.ndarray | None = None,
                 nperseg: int | None = None, overlap: float = 0.5, window: str = "hann",
                 detrend: str | bool = "constant", band_hz: tuple[float, float] | None = None,
                 input_names: Sequence[str] | None = None, output_names: Sequence[str] | None = None,
                 output_kind: str = "actuator_accel") -> FrfEstimate:
    """Estimate the MIMO FRF matrix H (y per u) with the H1 estimator.

    Parameters
    ----------
    u : ndarray, shape (n,) or (n, nu)
        Inputs, e.g. the actuator force commands u1..u4 [N].
    y : ndarray, shape (n,) or (n, ny)
        Outputs, e.g. the collocated accelerations y1..y4 [m/s^2].
    sample_rate_hz : float
    references : ndarray, shape (n, nu), optional
        Signals uncorrelated with the output noise (the injected excitation e1..e4 in closed
        loop). H = G_yr G_ur^-1; default r = u (open-loop H1).
    nperseg : int, optional
        Welch segment length (default :func:`default_nperseg`, ~0.125 Hz lines).
    overlap : float
        Segment overlap fraction (0.5 for the Hann window).
    band_hz : (float, float), optional
        Keep only lines inside this band.
    input_names, output_names : sequence of str, optional
    output_kind : str
        What the outputs are, for model comparison (default ``actuator_accel``).

    Returns
    -------
    FrfEstimate

    Raises
    ------
    ValueError
        Mismatched lengths, too few samples, or inputs that are linearly dependent (e.g. the
        same signal on two actuators, which makes G_uu singular and the MIMO H1 undefined).
    """
    u = np.atleast_2d(np.asarray(u, float).T).T
    y = np.atleast_2d(np.asarray(y, float).T).T
    r = u if references is None else np.atleast_2d(np.asarray(references, float).T).T
    n = u.shape[0]
    if y.shape[0] != n or r.shape[0] != n:
        raise ValueError(f"inputs, outputs and references need the same number of samples, "
                         f"got {n}, {y.shape[0]}, {r.shape[0]}")
    if r.shape[1] != u.shape[1]:
        raise ValueError(f"need as many references as inputs, got {r.shape[1]} and {u.shape[1]}")
    nu, ny = u.shape[1], y.shape[1]
    stacked = np.hstack([u, y] if references is None else [r, u, y])
    return estimate_frf_streaming(lambda: [stacked], n, nu, ny, sample_rate_hz, with_references=references is not None,
                                  nperseg=nperseg, overlap=overlap, window=window, detrend=detrend, band_hz=band_hz,
                                  input_names=input_names, output_names=output_names, output_kind=output_kind)


def estimate_frf_streaming(source: Callable[[], Iterable[np.ndarray]], n_samples: int, n_inputs: int, n_outputs: int,
                           sample_rate_hz: float, *, with_references: bool = False, nperseg: int | None = None,
                           overlap: float = 0.5, window: str = "hann", detrend: str | bool = "constant",
                           band_hz: tuple[float, float] | None = None, input_names: Sequence[str] | None = None,
                           output_names: Sequence[str] | None = None,
                           output_kind: str = "actuator_accel") -> FrfEstimate:
    """:func:`estimate_frf` over blocks of samples, in memory independent of the record's length.

    Parameters
    ----------
    source : callable
        Returns a fresh iterable of blocks, each of shape (m_i, [n_inputs references +]
        n_inputs + n_outputs): columns r (when ``with_references``), then u, then y. Called once,
        or twice when a line spectrum asks for a second pass with the rectangular window.
    n_samples : int
        Samples the source holds (for the default segment length and the averages).
    n_inputs, n_outputs : int
    with_references : bool
        The first ``n_inputs`` columns are references (instrumental variables, e.g. e1..e4).
    Other parameters as :func:`estimate_frf`.
    """
    n, nu, ny = int(n_samples), int(n_inputs), int(n_outputs)
    if output_kind not in OUTPUT_KINDS:
        raise ValueError(f"unknown output_kind {output_kind!r}; known: {', '.join(OUTPUT_KINDS)}")
    if nperseg is None:
        nperseg = default_nperseg(n, sample_rate_hz)
    if n < 2 * nperseg or nperseg < 8:
        raise ValueError(f"{n} samples are too few for segments of {nperseg} (need at least two)")
    noverlap = int(round(overlap * nperseg))
    off = nu if with_references else 0
    ri, ui, yi = np.arange(nu), np.arange(off, off + nu), np.arange(off + nu, off + nu + ny)
    if not with_references:
        ri = ui
    sp = cross_spectra(source(), off + nu + ny, sample_rate_hz, nperseg, noverlap, window, detrend)
    f = sp.freqs_hz
    G_ur, G_yr = sp.block(ui, ri), sp.block(yi, ri)
    G_yy, P_uu, G_uu = sp.auto(yi), sp.auto(ui), sp.block(ui, ui)
    # Lines to keep, one mask over the full grid: inside the band, not DC (detrending removes
    # it), and excited on every input.
    keep = f > 0
    if band_hz is not None:
        keep &= (f >= band_hz[0]) & (f <= band_hz[1])
        if not np.any(keep):
            raise ValueError(f"no frequency line inside band {band_hz} Hz (resolution {f[1] - f[0]:.4g} Hz)")
    R_rr = np.abs(np.einsum("fii->fi", G_ur))
    peak = R_rr[keep].max(axis=0)
    excited = np.all(R_rr > EXCITED_FRACTION * peak[None, :], axis=1)
    on = np.flatnonzero(keep & excited)
    if on.size == 0:
        raise ValueError("no line in the band carries excitation on every input")
    # A line spectrum leaves lines *between* its own at numerical zero (1e-20 and below of the
    # peak), regularly; a random drive that is merely weak near a band edge (a digital
    # low-pass's zero at Nyquist) does not, and its weak lines are only dropped.
    between = np.zeros_like(keep)
    between[on[0]:on[-1] + 1] = True
    empty = np.any(R_rr < EMPTY_FRACTION * peak[None, :], axis=1) & keep & between
    line_spectrum = bool(np.count_nonzero(empty) > 0.2 * np.count_nonzero(keep & between))
    if line_spectrum and window != "boxcar":
        # Empty lines between excited ones: a periodic excitation (multisine) with a whole
        # number of periods per segment. Any smooth window spreads each of its lines onto the
        # neighbours, where the ratio then reports H of the excited line at the wrong
        # frequency; the rectangular window without overlap has no leakage for such signals.
        return estimate_frf_streaming(source, n, nu, ny, sample_rate_hz, with_references=with_references,
                                      nperseg=nperseg, overlap=0.0, window="boxcar", detrend=detrend,
                                      band_hz=band_hz, input_names=input_names, output_names=output_names,
                                      output_kind=output_kind)
    keep &= excited
    f, G_ur, G_yr, G_yy, G_uu, P_uu = f[keep], G_ur[keep], G_yr[keep], G_yy[keep], G_uu[keep], P_uu[keep]
    # Conditioning of the inputs' coherence matrix (G_ur scaled to unit diagonal), not of G_ur
    # itself: unequal levels per actuator are fine, inputs that move together are not. For
    # independent inputs and n_d averages it stays near 1 + O(q / sqrt(n_d)) (4 for 4 inputs and
    # 12 averages); a periodic signal on the same lines of every actuator makes it rank one
    # (1e5 and more), whatever the noise and leakage add.
    d_r = np.sqrt(np.abs(np.einsum("fii->fi", G_ur))) if G_ur.shape[1] == G_ur.shape[2] else None
    cond = np.linalg.cond(G_ur if d_r is None else G_ur / (d_r[:, :, None] * d_r[:, None, :] + 1e-300))
    if np.any(~np.isfinite(cond)) or np.median(cond) > MAX_INPUT_CONDITION:
        # What identifies a 4 x 4 FRF: inputs independent at every analysed line. Per-actuator
        # line sets (zippered multisines) are not supported: each line would hold one column.
        raise ValueError(f"the input cross-spectral matrix is singular (median condition number of the inputs' "
                         f"coherence matrix {np.median(cond):.3g} over the analysed lines): the inputs are not "
                         "independent at each line, so the 4 x 4 FRF cannot be separated from this record (one "
                         "periodic signal per actuator repeated for the whole record, actuators sharing or splitting "
                         "the lines, or correlated drives do this); drive the actuators with uncorrelated random "
                         "signals or a new random-phase multisine every period, or record Hadamard-signed multisine "
                         "blocks with their plan in the sidecar (avis ctl excitation start --kind multisine)")
    # H G_ur = G_yr  ->  solve G_ur^T H^T = G_yr^T per line.
    H = np.linalg.solve(np.swapaxes(G_ur, 1, 2), np.swapaxes(G_yr, 1, 2)).swapaxes(1, 2)
    G_yu = G_yr if not with_references else sp.block(yi, ui)[keep]
    # Noise: the output power the linear model does not explain, G_nn = E|y - H u|^2 =
    # G_yy - 2 Re(H G_uy) + H G_uu H^H per output (= G_yy - H G_uu H^H for the plain H1),
    # and the multiple coherence gamma^2_i:u = 1 - G_nn / G_yy.
    HGuy = np.real(np.einsum("fij,fij->fi", H, G_yu.conj()))
    HGuuH = np.real(np.einsum("fij,fjk,fik->fi", H, G_uu, H.conj()))
    G_nn = np.maximum(G_yy - 2.0 * HGuy + HGuuH, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        mult = np.clip(np.where(G_yy > 0, 1.0 - G_nn / G_yy, 0.0), 0.0, 1.0)
        coh = np.abs(G_yu) ** 2 / (G_yy[:, :, None] * P_uu[:, None, :])
    coh = np.clip(np.nan_to_num(coh), 0.0, 1.0)
    n_d = effective_averages(n, nperseg, noverlap, window)
    q = nu
    # Covariance of the H1 row i: G_nn,i G_ur^-1 G_rr G_ur^-H / (n_d - q); for r = u that is
    # G_nn,i G_uu^-1 (module docstring). Diagonal of it per input j.
    if not with_references:
        inv_diag = np.real(np.einsum("fjj->fj", np.linalg.inv(G_uu)))
    else:
        G_rr = sp.block(ri, ri)[keep]
        Ainv = np.linalg.inv(G_ur)
        inv_diag = np.real(np.einsum("fjk,fkl,fjl->fj", np.swapaxes(Ainv, 1, 2), G_rr, np.swapaxes(Ainv, 1, 2).conj()))
    H_std = np.sqrt(np.maximum(G_nn[:, :, None] * inv_diag[:, None, :], 0.0) / max(n_d - q, 1.0))
    return FrfEstimate(
        freqs_hz=f, H=H, coherence=coh, multiple_coherence=mult, n_averages=float(n_d), H_std=H_std,
        input_names=tuple(input_names or (f"u{j + 1}" for j in range(nu))),
        output_names=tuple(output_names or (f"y{i + 1}" for i in range(ny))),
        output_kind=output_kind, sample_rate_hz=float(sample_rate_hz), noise_psd=G_nn, input_psd=P_uu,
        n_inputs_rank=q, nperseg=int(nperseg), window=window, line_spectrum=line_spectrum,
    )


def frf_from_recording(rec, inputs: Sequence[str] = ("u1", "u2", "u3", "u4"),
                       outputs: Sequence[str] = ("y1", "y2", "y3", "y4"), *, use_excitation: bool | None = None,
                       **kwargs) -> FrfEstimate:
    """:func:`estimate_frf` on columns of an :class:`avis.recording.Recording`.

    Parameters
    ----------
    rec : Recording
    inputs, outputs : sequence of str
        Column names (default the actuator forces u1..u4 and collocated accelerations y1..y4).
    use_excitation : bool, optional
        Use the injected excitation columns e1..e4 as references (instrumental variables).
        Default: when the recording is ``closed_loop`` and has them, because feedback makes u
        correlated with the sensor noise and biases the plain H1.
    **kwargs
        Passed to :func:`estimate_frf` (nperseg, band_hz, ...).

    Raises
    ------
    KeyError
        A column is missing (the message names the file and the columns it has).
    """
    u = np.column_stack([rec.column(c) for c in inputs])
    y = np.column_stack([rec.column(c) for c in outputs])
    e_names = [f"e{c[1:]}" for c in inputs if c.startswith("u")]
    has_e = len(e_names) == len(inputs) and all(rec.has(n) for n in e_names)
    if use_excitation is None:
        use_excitation = has_e and rec.meta.get("mode") == "closed_loop"
    refs = None
    if use_excitation:
        if not has_e:
            raise KeyError(f"{rec.path}: use_excitation needs columns {', '.join(e_names)}")
        refs = np.column_stack([rec.column(c) for c in e_names])
    return estimate_frf(u, y, rec.sample_rate_hz, references=refs, input_names=tuple(inputs),
                        output_names=tuple(outputs), **kwargs)
