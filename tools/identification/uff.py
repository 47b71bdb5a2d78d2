"""FRFs as Universal File Format dataset 58, read and written with pyuff.

Node convention (recording-format.md: "reference (input) node numbers naming actuator points
1..4 and sensor points"), direction +Z (code 3) throughout:

========  ===============================================================================
node      point
========  ===============================================================================
1..4      actuator points z1*..z4* (eqs. 9-12): the inputs u1..u4, and the runtime's
          collocated accelerometers y1..y4
11..14    spring points z1..z4 (eqs. 5-8): the response points of the seed's impact test
          (section 5)
0         "all inputs": reference node of a multiple-coherence record
========  ===============================================================================

One record per input/output pair: function type 4 (FRF) with ordinate acceleration (12) or
displacement (8) over force (13), abscissa frequency (18) in Hz. When the estimate has them,
type 6 (coherence) records follow: one per pair (ordinary coherence) and one per output with
reference node 0 (multiple coherence). ID line 4 carries ``avis n_averages=... f0_hz=...
df_hz=...`` with full precision, because dataset 58 prints the abscissa start and step with
only six digits, and ID line 5 ``avis fs_hz=...``, the sample rate of the recording the FRFs
came from (the updating then uses the sampled-data model); other readers ignore both.

ASCII records hold 12 significant digits (pyuff's format), binary records (``binary=True``)
the exact doubles.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pyuff

from avis.tools.identification.frf import OUTPUT_KINDS, FrfEstimate
from avis.errors import InputError

ACTUATOR_NODES = (1, 2, 3, 4)
SPRING_NODES = (11, 12, 13, 14)
ALL_INPUTS_NODE = 0
DIRECTION_Z = 3
FUNC_FRF, FUNC_COHERENCE = 4, 6
#: UFF "specific data type" codes (dataset 58, records 8-10).
DATA_TYPE = {"frequency": 18, "acceleration": 12, "displacement": 8, "force": 13, "unknown": 0}
_AVIS_TAG = re.compile(r"avis n_averages=(\S+) f0_hz=(\S+) df_hz=(\S+)")
_AVIS_RATE = re.compile(r"avis fs_hz=(\S+)")


class UffError(InputError, ValueError):
    """A UFF file cannot be used; the message names the file and the record."""


def _kind_parts(output_kind: str) -> tuple[tuple[int, ...], str]:
    where, _, what = output_kind.partition("_")
    nodes = ACTUATOR_NODES if where == "actuator" else SPRING_NODES
    return nodes, "acceleration" if what == "accel" else "displacement"


def _even_spacing(f: np.ndarray) -> bool:
    d = np.diff(f)
    return f.size > 1 and bool(np.allclose(d, d[0], rtol=1e-9, atol=0.0))


def write_uff(path: str | Path, frf: FrfEstimate, *, coherence: bool = True, binary: bool = False,
              description: str = "") -> Path:
    """Write the FRF matrix (and coherences) as dataset-58 records.

    Parameters
    ----------
    path : str or Path
        The ``.uff`` file (overwritten).
    frf : FrfEstimate
        Outputs must be four points of one kind (``frf.output_kind``), inputs the four
        actuators (or fewer, numbered from 1).
    coherence : bool
        Also write ordinary and multiple coherence records.
    binary : bool
        Binary dataset 58 (exact doubles) instead of ASCII (12 significant digits).
    description : str
        Text for ID line 1 (max 80 characters).
    """
    if frf.output_kind not in OUTPUT_KINDS:
        raise ValueError(f"output kind {frf.output_kind!r} has no UFF node convention")
    out_nodes, quantity = _kind_parts(frf.output_kind)
    nf, ny, nu = frf.H.shape
    if not (np.all(np.isfinite(frf.H)) and np.all(np.isfinite(frf.coherence))
            and np.all(np.isfinite(frf.multiple_coherence))):
        # pyuff would print 'nan' and read it back as 0: refuse instead of corrupting the data.
        raise ValueError("FRFs or coherences contain non-finite values; UFF 58 cannot carry them")
    if ny > 4 or nu > 4:
        raise ValueError(f"the node convention has four inputs and four outputs, got {ny} x {nu}")
    f = np.asarray(frf.freqs_hz, float)
    even = _even_spacing(f)
    df = float(f[1] - f[0]) if f.size > 1 else 0.0
    tag = f"avis n_averages={float(frf.n_averages):.10g} f0_hz={float(f[0])!r} df_hz={df!r}" if even else "NONE"
    rate = f"avis fs_hz={float(frf.sample_rate_hz)!r}" if frf.sample_rate_hz is not None else "NONE"
    common = dict(binary=int(binary), id1=(description or "avis identify")[:80], id2="avis", id3="NONE",
                  id4=tag[:80], id5=rate[:80], rsp_dir=DIRECTION_Z, ref_dir=DIRECTION_Z, x=f,
                  abscissa_spacing=int(even), abscissa_spec_data_type=DATA_TYPE["frequency"],
                  abscissa_axis_units_lab="Hz")
    unitless = dict(common, ordinate_spec_data_type=DATA_TYPE["unknown"], orddenom_spec_data_type=DATA_TYPE["unknown"])
    sets = []
    for i in range(ny):
        for j in range(nu):
            sets.append(pyuff.prepare_58(
                func_type=FUNC_FRF, rsp_node=out_nodes[i], ref_node=ACTUATOR_NODES[j], data=frf.H[:, i, j].astype(complex),
                ordinate_spec_data_type=DATA_TYPE[quantity], ordinate_len_unit_exp=1,
                ordinate_axis_units_lab="m/s^2" if quantity == "acceleration" else "m",
                orddenom_spec_data_type=DATA_TYPE["force"], orddenom_force_unit_exp=1, orddenom_axis_units_lab="N",
                **common))
    if coherence:
        for i in range(ny):
            for j in range(nu):
                sets.append(pyuff.prepare_58(func_type=FUNC_COHERENCE, rsp_node=out_nodes[i], ref_node=ACTUATOR_NODES[j],
                                             data=np.asarray(frf.coherence[:, i, j], float), **unitless))
            sets.append(pyuff.prepare_58(func_type=FUNC_COHERENCE, rsp_node=out_nodes[i], ref_node=ALL_INPUTS_NODE,
                                         data=np.asarray(frf.multiple_coherence[:, i], float), **unitless))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists():
        path.unlink()
    pyuff.UFF(str(path)).write_sets(sets, mode="add")
    return path


def _read_sets(path: Path) -> list[dict]:
    name = str(path)
    if not path.is_file():
        raise UffError(f"{name}: no such file")
    try:
        uff = pyuff.UFF(name)
        types = list(uff.get_set_types())
        idx = [k for k, t in enumerate(types) if int(t) == 58]
        if not idx:
            raise UffError(f"{name}: no dataset 58 (function at nodal DOF) records; found types "
                           f"{sorted(set(int(t) for t in types))}")
        sets = uff.read_sets(idx)
    except UffError:
        raise
    except Exception as exc:  # pyuff raises bare Exceptions on malformed records
        raise UffError(f"{name}: not a readable UFF file ({exc})") from None
    return [sets] if isinstance(sets, dict) else list(sets)


def read_uff(path: str | Path, n_averages: float | None = None) -> FrfEstimate:
    """Read dataset-58 FRFs (and coherences) into an :class:`FrfEstimate`.

    Parameters
    ----------
    path : str or Path
    n_averages : float, optional
        Number of averages behind the FRFs when the file does not say (avis files do); with
        the coherences it gives each line a standard deviation (Bendat & Piersol eq. 9.73).
        Without both, the standard deviations are zero and the updating weights by relative
        error.

    Raises
    ------
    UffError
        Unreadable file, no FRF records, mixed abscissae, a response node outside the
        convention, or an FRF pair missing from the 4 x 4 (or smaller) grid, naming the file
        and the record.
    """
    path = Path(path)
    name = str(path)
    sets = _read_sets(path)
    frfs = [(k, s) for k, s in enumerate(sets) if int(s.get("func_type", -1)) == FUNC_FRF]
    if not frfs:
        raise UffError(f"{name}: no FRF records (dataset 58 with function type 4)")
    x0 = np.asarray(frfs[0][1]["x"], float)
    rsp_nodes = sorted({int(s["rsp_node"]) for _, s in frfs})
    ref_nodes = sorted({int(s["ref_node"]) for _, s in frfs})
    if set(rsp_nodes) <= set(ACTUATOR_NODES):
        out_nodes, where = ACTUATOR_NODES, "actuator"
    elif set(rsp_nodes) <= set(SPRING_NODES):
        out_nodes, where = SPRING_NODES, "spring"
    else:
        raise UffError(f"{name}: response nodes {rsp_nodes} are neither actuator points 1-4 nor spring points "
                       f"11-14 (docs/identification.md, node convention)")
    bad_ref = [r for r in ref_nodes if r not in ACTUATOR_NODES]
    if bad_ref:
        raise UffError(f"{name}: reference nodes {bad_ref} are not actuator points 1-4")
    ny, nu = max(out_nodes.index(r) for r in rsp_nodes) + 1, max(ref_nodes)
    quantity = {int(s.get("ordinate_spec_data_type", 0)) for _, s in frfs}
    if quantity <= {DATA_TYPE["acceleration"]}:
        what = "accel"
    elif quantity <= {DATA_TYPE["displacement"]}:
        what = "disp"
    else:
        raise UffError(f"{name}: FRF ordinates must all be acceleration (12) or all displacement (8), "
                       f"got data types {sorted(quantity)}")
    H = np.full((x0.size, ny, nu), np.nan + 0j)
    coh = np.full((x0.size, ny, nu), np.nan)
    mult = np.full((x0.size, ny), np.nan)
    tag = rate = None
    for k, s in enumerate(sets):
        ft = int(s.get("func_type", -1))
        if ft not in (FUNC_FRF, FUNC_COHERENCE):
            continue
        x = np.asarray(s["x"], float)
        if x.shape != x0.shape or not np.allclose(x, x0, rtol=1e-6, atol=1e-9):
            raise UffError(f"{name}: record {k + 1} has other frequency lines than record {frfs[0][0] + 1}")
        rsp, ref = int(s["rsp_node"]), int(s["ref_node"])
        if rsp not in out_nodes[:ny]:
            raise UffError(f"{name}: record {k + 1} has response node {rsp}, expected one of {list(out_nodes[:ny])}")
        i = out_nodes.index(rsp)
        data = np.asarray(s["data"])
        if data.shape != x0.shape or not np.all(np.isfinite(data)):
            raise UffError(f"{name}: record {k + 1} (response node {rsp}, reference node {ref}) has "
                           f"{'non-finite values' if data.shape == x0.shape else 'a different number of values'}")
        if ft == FUNC_FRF:
            H[:, i, ref - 1] = data
            tag = tag or _AVIS_TAG.search(str(s.get("id4", "")))
            rate = rate or _AVIS_RATE.search(str(s.get("id5", "")))
        elif ref == ALL_INPUTS_NODE:
            mult[:, i] = np.real(data)
        elif 1 <= ref <= nu:
            coh[:, i, ref - 1] = np.real(data)
    missing = [(out_nodes[i], j + 1) for i in range(ny) for j in range(nu) if np.isnan(H[0, i, j])]
    if missing:
        raise UffError(f"{name}: FRF records missing for (response node, reference node) {missing}")
    freqs = x0
    fs = float(rate.group(1)) if rate is not None else None
    if tag is not None:
        n_file, f0, df = (float(v) for v in tag.groups())
        exact = f0 + df * np.arange(x0.size)
        if np.allclose(exact, x0, rtol=1e-5, atol=1e-6 * max(df, 1e-12)):
            freqs = exact
        n_averages = n_averages if n_averages is not None else n_file
    have_coh = not np.isnan(coh).any()
    have_mult = not np.isnan(mult).any()
    if not have_mult and have_coh:
        mult = np.clip(coh.sum(axis=2), 0.0, 1.0)  # uncorrelated inputs: the shares add up
        have_mult = True
    std = np.zeros(H.shape)
    if have_coh and have_mult and n_averages is not None and n_averages > nu:
        # sigma^2 = |H|^2 (1 - gamma^2_i:u) / (gamma^2_ij (n_d - q)): eq. 9.73 for uncorrelated inputs.
        with np.errstate(divide="ignore", invalid="ignore"):
            var = np.abs(H) ** 2 * (1.0 - mult[:, :, None]) / (coh * (n_averages - nu))
        std = np.sqrt(np.where(np.isfinite(var) & (var > 0), var, 0.0))
    return FrfEstimate(
        freqs_hz=freqs, H=H, coherence=np.nan_to_num(coh, nan=1.0) if have_coh else np.ones(H.shape),
        multiple_coherence=mult if have_mult else np.ones(H.shape[:2]),
        n_averages=float(n_averages) if n_averages is not None else 1.0, H_std=std,
        input_names=tuple(f"u{j + 1}" for j in range(nu)),
        output_names=tuple(("y" if where == "actuator" else "z") + str(i + 1) for i in range(ny)),
        output_kind=f"{where}_{what}", sample_rate_hz=fs, n_inputs_rank=nu,
    )
