"""Measured FRFs as a MATLAB file (MAT v5): the matrix, its statistics and its labels, in the
layout MATLAB's System Identification Toolbox takes (``idfrd(permute(r.H, [2 3 1]), r.f_hz,
0, 'FrequencyUnit', 'Hz')`` gives the model object)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from avis.matfile import matlab_value, write_mat
from avis.tools.identification.frf import FrfEstimate

__all__ = ["frf_mat_variables", "write_frf_mat"]


def frf_mat_variables(frf: FrfEstimate) -> dict[str, Any]:
    """The MAT variables of one FRF estimate.

    Parameters
    ----------
    frf : FrfEstimate
        The estimate (from a recording or a UFF 58 file).

    Returns
    -------
    dict
        ``f_hz`` (nf x 1) [Hz]; ``H`` (nf x ny x nu, complex) [output unit / input unit];
        ``H_std``, ``coherence`` (same shape); ``multiple_coherence`` (nf x ny); ``n_averages``;
        ``input_names``, ``output_names`` (cells); ``output_kind``; ``fs`` [Hz] (NaN for analyser
        data without a sample rate).
    """
    return {
        "f_hz": np.asarray(frf.freqs_hz, dtype=float),
        "H": np.asarray(frf.H, dtype=complex),
        "H_std": np.asarray(frf.H_std, dtype=float),
        "coherence": np.asarray(frf.coherence, dtype=float),
        "multiple_coherence": np.asarray(frf.multiple_coherence, dtype=float),
        "n_averages": float(frf.n_averages),
        "input_names": matlab_value(list(frf.input_names)),
        "output_names": matlab_value(list(frf.output_names)),
        "output_kind": frf.output_kind,
        "fs": float("nan") if frf.sample_rate_hz is None else float(frf.sample_rate_hz),
    }


def write_frf_mat(path: str | Path, frf: FrfEstimate) -> Path:
    """Write ``frf`` to ``path`` as MAT v5 (atomically).

    Parameters
    ----------
    path : str or Path
        The ``.mat`` file.
    frf : FrfEstimate
        The estimate.

    Returns
    -------
    Path
        The file written.
    """
    return write_mat(path, frf_mat_variables(frf))
