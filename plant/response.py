"""Frequency responses of the table: G(s) (eq. 34), G_sys(s) (eq. 39), transmissibility (6.2.2).

Evaluated directly from the second-order form, H(s) = (s^2 M + s D + K)^-1, one batched
solve for all frequencies, which is exact and much faster than going through state space.
"""
from __future__ import annotations

import numpy as np

from avis.plant.model import build_matrices
from avis.plant.parameters import TableParameters


def _dynamic_compliance(p: TableParameters, freqs_hz: np.ndarray) -> np.ndarray:
    """(s^2 M + s D + K)^-1 at s = j 2 pi f, shape (nf, 3, 3)."""
    m = build_matrices(p)
    s = 2j * np.pi * np.asarray(freqs_hz, dtype=float)
    Z = s[:, None, None] ** 2 * m.M + s[:, None, None] * m.D + m.K
    return np.linalg.inv(Z)


def force_response(p: TableParameters, freqs_hz: np.ndarray, output: str = "actuator_accel") -> np.ndarray:
    """Response to the actuator forces u, shape (nf, n_out, 4).

    Parameters
    ----------
    p : TableParameters
    freqs_hz : array_like
        Frequencies [Hz].
    output : str
        ``actuator_accel`` (G_sys, eq. 39, [m/s^2 / N]), ``spring_disp`` (G, eq. 34, [m/N]),
        ``spring_accel``, ``actuator_disp``, ``generalized_accel`` or ``generalized_disp``.
    """
    m = build_matrices(p)
    H = _dynamic_compliance(p, freqs_hz)
    q = H @ m.Fu  # generalised displacement per unit force
    return _to_output(q, m, np.asarray(freqs_hz, dtype=float), output)


def _to_output(q: np.ndarray, m, freqs_hz: np.ndarray, output: str) -> np.ndarray:
    where, _, kind = output.partition("_")
    maps = {"actuator": m.T_actuator, "spring": m.T_spring, "generalized": np.eye(3)}
    if where not in maps or kind not in ("accel", "disp"):
        raise ValueError(f"unknown output {output!r}")
    r = maps[where] @ q
    if kind == "accel":
        s = 2j * np.pi * freqs_hz
        r = (s**2)[:, None, None] * r
    return r


def G(p: TableParameters, freqs_hz: np.ndarray) -> np.ndarray:
    """Transfer matrix of eq. (34): displacement at the spring points per actuator force [m/N].

    Parameters
    ----------
    p : TableParameters
        The table model.
    freqs_hz : (nf,) array [Hz]
        Frequencies at which G(s) is evaluated, s = j 2 pi f.

    Returns
    -------
    (nf, 4, 4) complex array [m/N]
        G[k, i, j]: displacement Z_i of spring point i per actuator force U_j at freqs_hz[k].
    """
    return force_response(p, freqs_hz, "spring_disp")


def G_sys(p: TableParameters, freqs_hz: np.ndarray) -> np.ndarray:
    """G_sys(s) = s^2 G*_sys(s) of eq. (39): collocated acceleration per force [m/s^2/N].

    Parameters
    ----------
    p : TableParameters
        The table model.
    freqs_hz : (nf,) array [Hz]
        Frequencies at which G_sys(s) is evaluated, s = j 2 pi f.

    Returns
    -------
    (nf, 4, 4) complex array [m/s^2/N]
        G_sys[k, i, j]: acceleration Y_i at actuator point i per actuator force U_j.
    """
    return force_response(p, freqs_hz, "actuator_accel")


def base_response(p: TableParameters, freqs_hz: np.ndarray, output: str = "generalized_disp") -> np.ndarray:
    """Response to base displacement d at the four springs, shape (nf, n_out, 4) [output / m].

    The base acts through the springs and the actuator suspensions (Fd d + Fdd d', eq. 20,
    with d' = s d).

    Parameters
    ----------
    p : TableParameters
        The table model.
    freqs_hz : (nf,) array [Hz]
        Frequencies at which the response is evaluated, s = j 2 pi f.
    output : str
        Output set, as in :func:`force_response`: ``generalized_disp`` ([m/m] for z_c,
        [rad/m] for the tilts), ``spring_disp``/``actuator_disp`` ([m/m]) or the ``_accel``
        variants ([m/s^2 / m], [rad/s^2 / m]).

    Returns
    -------
    (nf, n_out, 4) complex array [output / m]
        Response per unit base displacement under spring j; n_out is 3 for ``generalized_*``
        and 4 otherwise.
    """
    m = build_matrices(p)
    f = np.asarray(freqs_hz, dtype=float)
    s = 2j * np.pi * f
    H = _dynamic_compliance(p, f)
    q = H @ (m.Fd[None, :, :] + s[:, None, None] * m.Fdd[None, :, :])
    return _to_output(q, m, f, output)


def transmissibility(p: TableParameters, freqs_hz: np.ndarray) -> np.ndarray:
    """Passive transmissibility 4 z_c / (d1 + d2 + d3 + d4) (section 6.2.2), complex, shape (nf,).

    Evaluated for equal base motion under all four springs, where the ratio is well defined;
    measured with accelerometers it is the same ratio of accelerations (seed-notes item 8).
    z_c is the centroid heave (eq. 1).

    Parameters
    ----------
    p : TableParameters
        The table model.
    freqs_hz : (nf,) array [Hz]
        Frequencies at which the transmissibility is evaluated.

    Returns
    -------
    (nf,) complex array [-]
        Heave transmissibility; take :func:`db` of it for the seed's plots.
    """
    q = base_response(p, freqs_hz, "generalized_disp")
    return q[:, 0, :].sum(axis=1)  # z_c for d = (1,1,1,1); 4 z_c / sum(d) = z_c / 1


def db(x: np.ndarray) -> np.ndarray:
    """Magnitude in decibels, 20 log10 |x|.

    Parameters
    ----------
    x : array [any unit]
        Real or complex values, typically a transfer function or a ratio.

    Returns
    -------
    array [dB]
        Decibels relative to 1 in the unit of x, same shape as x.
    """
    return 20.0 * np.log10(np.abs(x))
