"""The plate's kinetic energy in a band, measured from recordings of the four plate accelerometers.

The rigid plate's kinetic energy is 1/2 q'^T M q' with q = [z_c, phi_x, phi_y] and M the mass
matrix (seed eq. 21, or the payload's with its centre of mass). The four readings give q''
by the least-squares rigid-body fit (seed-notes item 5); its cross-spectral matrix S(f)
(Welch) gives the velocity's as S / (2 pi f)^2, and the mean kinetic energy in a band is

    E = 1/2 integral_band trace(M S(f)) / (2 pi f)^2 df.

Sensor noise enters the estimate as energy (it is not averaged out the way a cross-spectrum
averages it); :func:`kinetic_energy_J` says how much of it there is at most from the noise
level, so a reduction limited by the noise floor is visible as such.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import scipy.signal

from avis.plant import TableParameters, actuator_points_m
from avis.plant.geometry import sensor_to_generalized
from avis.plant.model import mass_matrix
from avis.recording import Recording


@dataclass(frozen=True)
class KineticEnergy:
    """Mean plate kinetic energy in a band.

    Attributes
    ----------
    energy_J : float
        Mean kinetic energy in ``band_hz`` [J].
    noise_floor_J : float
        What white sensor noise of the given rms alone would read as [J] (0 if not given).
    band_hz : tuple of float
    seconds : float
        Data used [s].
    """

    energy_J: float
    noise_floor_J: float
    band_hz: tuple[float, float]
    seconds: float


def kinetic_energy_J(recordings: Sequence[Recording], table: TableParameters, band_hz: tuple[float, float] = (1.0, 100.0),
                     skip_s: float = 1.0, nperseg: int = 8192, noise_m_per_s2_rms: float = 0.0) -> KineticEnergy:
    """Plate kinetic energy in ``band_hz`` from the y1..y4 columns of ``recordings``.

    Parameters
    ----------
    recordings : sequence of Recording
        Segments to use (each trimmed by ``skip_s``; segments shorter than ``nperseg`` left out).
    table : TableParameters
        The plate (geometry and mass matrix).
    band_hz : (float, float)
    noise_m_per_s2_rms : float
        Sensor noise per sample, for the noise floor figure.

    Raises
    ------
    ValueError
        When there are no plate readings or too little data.
    """
    lo, hi = band_hz
    if not 0 < lo < hi:
        raise ValueError(f"band_hz must be two increasing positive frequencies, got {band_hz}")
    pts = actuator_points_m(table.L1_m, table.L2_m, table.a_m)
    G = sensor_to_generalized(pts)
    M = mass_matrix(table)
    pieces = []
    for r in recordings:
        y = r.signals("y")
        if y is None:
            raise ValueError(f"{r.path}: needs y1..y4 for a kinetic energy")
        keep = r.t >= skip_s
        if "fault" in r.columns:
            keep &= r.column("fault") == 0
        if keep.sum() >= nperseg:
            pieces.append(y[keep] @ G.T)
    if not pieces:
        raise ValueError(f"too little data for segments of {nperseg} samples after skipping {skip_s} s")
    fs = recordings[0].sample_rate_hz
    f = np.zeros(0)
    acc = np.zeros(0, dtype=complex)
    n = 0
    for q in pieces:  # Welch per piece (no spectrum across a seam), weighted by length
        f, Sq = scipy.signal.csd(q[:, None, :], q[:, :, None], fs=fs, nperseg=nperseg, axis=0)
        acc = Sq * len(q) if n == 0 else acc + Sq * len(q)
        n += len(q)
    S = np.real(acc) / n  # (nf, 3, 3): the real part carries the energy
    sel = (f >= lo) & (f <= hi)
    w2 = (2 * np.pi * f[sel]) ** 2
    density = 0.5 * np.einsum("ij,fji->f", M, S[sel]) / w2
    df = f[1] - f[0]
    energy = float(np.sum(density) * df)
    noise = 0.0
    if noise_m_per_s2_rms > 0:
        # White noise per sample on each reading: one-sided density 2 sigma^2 / fs, through the fit.
        Sn = 2 * noise_m_per_s2_rms**2 / fs * (G @ G.T)
        noise = float(0.5 * np.trace(M @ Sn) * np.sum(1.0 / w2) * df)
    return KineticEnergy(energy, noise, (float(lo), float(hi)), n / fs)
