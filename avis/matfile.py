"""MATLAB files (MAT v5, through ``scipy.io``) of recordings, for the control engineers whose
analysis lives in MATLAB.

One variable per column, as a column vector in the recording's units (``t`` in s), with the
names MATLAB allows (:func:`matlab_names`; the original names are kept in ``columns``), the
sample rate in ``fs`` [Hz] and the sidecar as the struct ``meta``. In MATLAB::

    r = load('run.mat');  plot(r.t, r.a1);  r.meta.payload

MAT v5 holds each variable in one block of at most 2 GiB; a longer recording is refused with the
HDF5 archive named instead (MATLAB reads it with ``h5read``). Values are stored as float64 bit
for bit: ``scipy.io.loadmat`` gives back exactly what the recording holds.
"""
from __future__ import annotations

import keyword
import os
import re
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from avis.errors import InputError

__all__ = ["MAT_VARIABLE_MAX_BYTES", "MatFileError", "matlab_names", "matlab_value", "write_mat",
           "write_recording_mat"]

MAT_VARIABLE_MAX_BYTES = (1 << 31) - 1024  # MAT v5 sizes a variable's block in 32 bits (less its header)
_NAME_MAX = 63  # MATLAB's namelengthmax


class MatFileError(InputError, ValueError):
    """A MAT file that cannot be written as asked (names the file and the reason)."""


def matlab_names(names: Sequence[str]) -> list[str]:
    """Valid, distinct MATLAB variable names for ``names``, as close to them as MATLAB allows.

    Parameters
    ----------
    names : sequence of str
        Column names of a recording (``t``, ``a1`` ... or anything a sidecar allowed).

    Returns
    -------
    list of str
        Same length and order: letters, digits and ``_`` only, starting with a letter, at most 63
        characters, not a keyword, distinct (a clash gets ``_2``, ``_3``...).
    """
    out: list[str] = []
    seen: set[str] = set()
    for name in names:
        base = re.sub(r"\W", "_", name, flags=re.ASCII) or "x"
        if not base[0].isalpha():
            base = "x" + base
        if keyword.iskeyword(base) or base in ("end", "function", "global", "persistent"):
            base = base + "_"
        base = base[:_NAME_MAX]
        cand, n = base, 1
        while cand in seen:
            n += 1
            suffix = f"_{n}"
            cand = base[:_NAME_MAX - len(suffix)] + suffix
        seen.add(cand)
        out.append(cand)
    return out


def matlab_value(value: Any) -> Any:
    """A YAML/JSON value as scipy.io writes it to MATLAB: a mapping becomes a struct (field names
    made valid), a list of numbers a row vector, any other list a cell array, None an empty
    matrix.

    Parameters
    ----------
    value : object
        A value of a recording's sidecar.

    Returns
    -------
    object
        What :func:`scipy.io.savemat` takes for it.
    """
    if isinstance(value, Mapping):
        keys = [str(k) for k in value]
        return {new: matlab_value(value[old]) for old, new in zip(value, matlab_names(keys))}
    if value is None:
        return np.zeros((0, 0))
    if isinstance(value, (list, tuple)):
        if value and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            return np.asarray(value, dtype=float)
        cell = np.empty((len(value),), dtype=object)
        for i, v in enumerate(value):
            cell[i] = matlab_value(v)
        return cell
    return value


def write_mat(path: str | Path, variables: Mapping[str, Any]) -> Path:
    """Write ``variables`` as a MAT v5 file, atomically (a partial file never has the name).

    Parameters
    ----------
    path : str or Path
        The ``.mat`` file.
    variables : mapping
        MATLAB name -> value (:func:`matlab_value` for nested data).

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    MatFileError
        A variable over the MAT v5 block size.
    """
    from scipy.io import savemat

    path = Path(path)
    for name, v in variables.items():
        if isinstance(v, np.ndarray) and v.nbytes > MAT_VARIABLE_MAX_BYTES:
            raise MatFileError(f"{path}: variable {name!r} is {v.nbytes / 2**30:.2f} GiB, over MAT v5's 2 GiB per "
                               "variable: split the recording, or read its HDF5 archive in MATLAB (h5read)")
    tmp = path.with_name(f".{path.name}.partial")
    try:
        savemat(tmp, dict(variables), do_compression=True, oned_as="column", long_field_names=True)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def write_recording_mat(source: str | Path, path: str | Path) -> tuple[Path, int]:
    """A recording (CSV + sidecar, or HDF5 archive) as a MAT file.

    Parameters
    ----------
    source : str or Path
        The recording (avis.recording's checks apply: a bad file is refused with its line).
    path : str or Path
        The ``.mat`` file to write.

    Returns
    -------
    (Path, int)
        The file written and its number of rows.
    """
    from avis.recording import read_recording

    rec = read_recording(source)
    names = matlab_names(rec.columns)
    reserved = {"fs", "columns", "varnames", "meta"}
    names = [f"{n}_" if n in reserved else n for n in names]
    variables: dict[str, Any] = {new: np.ascontiguousarray(rec.data[:, j]) for j, new in enumerate(names)}
    variables["fs"] = float(rec.sample_rate_hz)
    variables["columns"] = matlab_value(list(rec.columns))
    variables["varnames"] = matlab_value(names)
    variables["meta"] = matlab_value(dict(rec.meta))
    return write_mat(path, variables), rec.n_samples
