"""What a recording says about itself: its payload, its excitation, its loop, and whether they fit.

``avis identify`` and ``avis diagnose`` read a recording with the payload it was made with:

* :func:`payload_for_recording` -- ``--config`` when given, else the sidecar's ``config`` path,
  else the parameters the runtime embedded (``payload_parameters``), else a shipped payload of
  the sidecar's ``payload`` name; with none of them the recording is refused with what to pass.
* :func:`mass_line_check` -- above the rigid-body modes the collocated accelerance falls onto
  the mass line, |H| -> 1 / m_eff (springs and dampers negligible against m w^2), which the
  updated parameters k, ka, Da cannot move. A recording of one payload identified against
  another payload's file shows there as a mass ratio far from 1 and is refused.
* :func:`frf_for_recording` -- the estimator the excitation plan in the sidecar calls for: the
  block estimator (avis.tools.identification.periodic) for the runtime's multisine and sweep,
  the Welch H1 otherwise; in closed loop the injected excitation is the instrument (u and y
  both against e) or, without e, the recording is refused.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from avis.config import ConfigError, PayloadConfig, default_config_path, load_payload
from avis.errors import InputError
from avis.plant import TableParameters, modes
from avis.recording import Recording
from avis.tools.identification.chain import phase_lag
from avis.tools.identification.conventions import check_conventions
from avis.tools.identification.frf import FrfEstimate, frf_from_recording
from avis.tools.identification.periodic import block_frf
from avis.tools.identification.updating import table_frf

#: Largest accepted relative difference of the mass line between recording and payload [-].
#: A 12 kg instrument on the 19.3 kg table is +62 %; a 10 % error in ka moves the line 0.3 %.
MASS_LINE_TOLERANCE = 0.15
#: Below this median multiple coherence over the band the mass line is not judged.
MIN_COHERENCE = 0.5
#: The mass line is read this many times above the highest rigid-body mode, up to 100 Hz.
MASS_LINE_FACTOR = 3.0


class ContextError(InputError):
    """A recording cannot be used as asked; the message says why and what to pass."""


@dataclass(frozen=True)
class RecordingPayload:
    """The payload a recording is identified against.

    Attributes
    ----------
    table : TableParameters
    name : str
    source : str
        Where it came from, for people (``--config FILE``, ``sidecar config FILE``, ...).
    cfg : PayloadConfig or None
        The payload file, when there is one (needed to write an updated file).
    """

    table: TableParameters
    name: str
    source: str
    cfg: PayloadConfig | None = None

    @property
    def path(self) -> str | None:
        return None if self.cfg is None else self.cfg.path


def _table_from(params: Mapping[str, Any]) -> TableParameters:
    names = {f.name for f in fields(TableParameters)}
    kw: dict[str, Any] = {k: (tuple(v) if isinstance(v, list) else v) for k, v in params.items() if k in names}
    return TableParameters(**kw)


def payload_for_recording(meta: Mapping[str, Any], config: str | None, where: str) -> RecordingPayload:
    """The payload to identify a recording against (module docstring for the order).

    Raises
    ------
    ContextError
        When ``config`` does not load, or nothing names the payload.
    """
    def load(path: str, source: str) -> RecordingPayload:
        try:
            cfg = load_payload(path)
        except ConfigError as exc:
            raise ContextError(str(exc)) from None
        return RecordingPayload(cfg.table, cfg.name, source, cfg)

    if config is not None:
        return load(config, f"--config {config}")
    paths = [meta.get("config"), (meta.get("simulation") or {}).get("config")
             if isinstance(meta.get("simulation"), dict) else None]
    for p in paths:
        if isinstance(p, str) and Path(p).is_file():
            return load(p, f"the sidecar's config {p}")
    params = meta.get("payload_parameters")
    if isinstance(params, dict):
        try:
            table = _table_from(params)
        except (TypeError, ValueError) as exc:
            raise ContextError(f"{where}: the sidecar's payload_parameters are not usable ({exc}); pass --config FILE")
        return RecordingPayload(table, str(meta.get("payload") or "recorded"), "the sidecar's payload_parameters")
    name = meta.get("payload")
    if isinstance(name, str) and name:
        shipped = Path(default_config_path()).with_name(f"{name}.yaml")
        if shipped.is_file():
            return load(str(shipped), f"the shipped payload {name!r} the sidecar names")
    raise ContextError(f"{where}: the sidecar does not say which payload was on the table (no 'config', "
                       f"'payload_parameters' or known 'payload' key); pass --config FILE with the payload it was "
                       f"recorded with")


@dataclass(frozen=True)
class MassLineCheck:
    """The recording's high-frequency mass line against the payload's.

    Attributes
    ----------
    ratio : float
        Effective mass the data show over the payload's model, median over the band [-].
    band_hz : (float, float)
    mass_kg : float
        The payload's mass [kg].
    passed : bool
        False only for a mismatch the data resolve.
    message : str
    checked : bool
        False when the band's coherence was too poor to read the mass line (nothing refused).
    """

    ratio: float
    band_hz: tuple[float, float]
    mass_kg: float
    passed: bool
    message: str
    checked: bool = True


def excess_lag(frf: FrfEstimate, p: TableParameters, lo_hz: float) -> int:
    """Whole samples by which the measured collocated FRFs lag the payload's sampled model
    above ``lo_hz`` (up to 0.4 fs), by :func:`~avis.tools.identification.chain.phase_lag` on
    both: the chain's latency beyond the model's own convention."""
    f, fs = frf.freqs_hz, frf.sample_rate_hz
    assert fs is not None, "a measured FRF carries its sample rate"
    band = (f >= lo_hz) & (f <= 0.4 * fs)
    if np.count_nonzero(band) < 3:
        return 0
    diag = np.arange(4)
    model = table_frf(p, f[band], frf.output_kind, fs)
    return phase_lag(frf.H[band][:, diag, diag], f[band], fs) - phase_lag(model[:, diag, diag], f[band], fs)


def mass_line_check(frf: FrfEstimate, payload: RecordingPayload, tolerance: float = MASS_LINE_TOLERANCE,
                    sampling: str = "auto") -> MassLineCheck:
    """Compare the collocated mass line of measured FRFs with the payload's model.

    The sum of all 16 FRFs is the response of the summed accelerations to equal forces on the
    four actuators: heave only for a symmetric payload, and on the mass line 16 / m. The
    ratio model / measured of its magnitude is the measured effective mass over the payload's.
    """
    p = payload.table
    top = max(m.undamped_hz for m in modes(p))
    lo, hi = MASS_LINE_FACTOR * top, 100.0
    f = frf.freqs_hz
    sel = (f >= lo) & (f <= hi)
    if np.count_nonzero(sel) < 3:
        sel = f >= min(lo, float(f.max()) / 2)
        lo, hi = float(f[sel].min()), float(f[sel].max())
    fs = frf.sample_rate_hz if sampling != "continuous" else None
    model = table_frf(p, f[sel], frf.output_kind, fs)
    meas = frf.H[sel]
    if frf.H.shape[1:] == (4, 4) and frf.output_kind == "actuator_accel":
        # Conventions first: a flipped or renumbered channel would read as a wrong mass. A
        # converter's latency turns the mass line's phase (0.3 rad per sample at 100 Hz and
        # 2 kHz) and would read as a sign: the whole samples it adds to the model's are taken
        # out first, from the collocated phase above the suspension modes.
        if fs is not None:
            meas = meas * np.exp(2j * np.pi * f[sel] * (excess_lag(frf, p, lo) / fs))[:, None, None]
        conv = check_conventions(meas, model)
        if conv.relabelled:
            return MassLineCheck(float("nan"), (lo, hi), float(p.mass_kg), False,
                                 f"the recorded channels do not follow the model's conventions: on the mass line "
                                 f"({lo:.0f}-{hi:.0f} Hz) the FRFs misfit the payload's model by "
                                 f"{100 * conv.misfit_as_recorded:.0f} % as labelled and by "
                                 f"{100 * conv.misfit_relabelled:.0f} % relabelled: {conv.describe()}")
    ratio = float(np.median(np.abs(model.sum(axis=(1, 2))) / np.abs(meas.sum(axis=(1, 2)))))
    coh = float(np.median(frf.multiple_coherence[sel]))
    if coh < MIN_COHERENCE:
        return MassLineCheck(ratio, (lo, hi), float(p.mass_kg), True,
                             f"mass line not checked: median multiple coherence {coh:.2f} over {lo:.0f}-{hi:.0f} Hz "
                             f"(the data do not resolve it)", checked=False)
    passed = bool(abs(ratio - 1.0) <= tolerance)
    if passed:
        msg = (f"mass line {lo:.0f}-{hi:.0f} Hz: the data show {ratio * p.mass_kg:.2f} kg, payload "
               f"{payload.name!r} has {p.mass_kg:.2f} kg ({100 * (ratio - 1):+.1f} %)")
    else:
        msg = (f"the recording does not match payload {payload.name!r} ({payload.source}): its mass line "
               f"({lo:.0f}-{hi:.0f} Hz, where |H| -> 1/m) shows a suspended mass of {ratio * p.mass_kg:.2f} kg, "
               f"the payload has {p.mass_kg:.2f} kg ({100 * (ratio - 1):+.0f} %, more than "
               f"{100 * tolerance:.0f} %); updating k, ka, Da cannot explain that. Pass --config with the payload "
               f"the recording was made with")
    return MassLineCheck(ratio, (lo, hi), float(p.mass_kg), passed, msg)


def excitation_plan(rec: Recording) -> dict | None:
    plan = rec.meta.get("excitation_plan")
    return plan if isinstance(plan, dict) else None


def plan_start_row(rec: Recording, plan: Mapping[str, Any]) -> int:
    """Row of the excitation's first sample in ``rec`` (the sidecars' loop ticks)."""
    start = plan.get("start_tick")
    seg = rec.meta.get("start_tick")
    if start is None or seg is None:
        return 0
    return int(start) - int(seg)


def untrusted_rows(rec: Recording) -> np.ndarray:
    """Rows whose reading is not the tick's own: a fault latched, or a driver frame sequence
    (``seq``) that did not advance by one from the row before or to the row after (a lost,
    stale, repeated or garbled frame on a hardware link)."""
    bad = np.zeros(rec.n_samples, bool)
    if rec.has("fault"):
        bad |= rec.column("fault") != 0
    if rec.has("seq") and rec.n_samples > 1:
        step = np.diff(rec.column("seq")) != 1
        bad[1:] |= step
        bad[:-1] |= step
    return bad


def frf_for_recording(rec: Recording, nperseg: int | None = None) -> FrfEstimate:
    """The 4 x 4 FRF u -> y by the estimator the recording's excitation calls for.

    Raises
    ------
    ContextError
        A closed-loop recording without the excitation columns, or an excitation plan the data
        do not match.
    """
    closed = rec.meta.get("mode") == "closed_loop"
    e = rec.signals("e")
    if closed and (e is None or not np.any(e)):
        raise ContextError(f"{rec.path}: closed-loop recording without e1..e4 (the injected excitation): feedback "
                           "makes u depend on the sensor noise and biases the FRFs; identify an open-loop (passive) "
                           "recording or one that recorded e1..e4")
    plan = excitation_plan(rec)
    try:
        if plan is not None and plan.get("kind") in ("multisine", "sweep"):
            u, y = rec.signals("u"), rec.signals("y")
            if u is None or y is None or e is None:
                raise ContextError(f"{rec.path}: needs columns u1..u4, y1..y4 and e1..e4")
            return block_frf(u, y, e, plan, rec.sample_rate_hz, plan_start_row(rec, plan), bad=untrusted_rows(rec))
        return frf_from_recording(rec, nperseg=nperseg, use_excitation=closed)
    except ValueError as exc:
        raise ContextError(f"{rec.path}: {exc}") from None


def join_segments(recs: Sequence[Recording]) -> Recording:
    """One recording from consecutive segments of one excitation (a size rotation splits them).

    Raises
    ------
    ContextError
        When the segments are not consecutive or do not share columns and rate.
    """
    if not recs:
        raise ContextError("no recording segments to join")
    first = recs[0]
    rows = [first.data]
    next_tick = first.meta.get("start_tick", 0) + first.n_samples
    for r in recs[1:]:
        if r.columns != first.columns or r.sample_rate_hz != first.sample_rate_hz:
            raise ContextError(f"{r.path}: columns or rate differ from {first.path}")
        if r.meta.get("start_tick") != next_tick:
            start = r.meta.get("start_tick")
            gap = start - next_tick if isinstance(start, int) else None
            notes = str(r.meta.get("notes") or "")
            cause = ("the recorder dropped them: its ring was full (" + notes[notes.index("recorder ring"):].rstrip(")")
                     + "), the PC was too busy for its writer" if "recorder ring overflowed" in notes
                     else "a gap in the recording")
            raise ContextError(f"{r.path}: starts at tick {start}, expected {next_tick}: "
                               + (f"{gap} rows are missing before it, {cause}" if gap and gap > 0
                                  else "not consecutive with the segment before")
                               + "; a record with gaps cannot be joined into one excitation")
        rows.append(r.data)
        next_tick += r.n_samples
    data = np.vstack(rows)
    data[:, 0] = np.arange(data.shape[0]) / first.sample_rate_hz
    return Recording(path=first.path, sample_rate_hz=first.sample_rate_hz, columns=first.columns, data=data,
                     meta=dict(first.meta))


def checked_payload(path: str, config: str | None) -> RecordingPayload:
    """The payload of the recording at ``path`` (:func:`payload_for_recording`), refused when its
    mass line disagrees (:func:`mass_line_check`). A recording whose FRFs cannot be estimated is
    not checked here: the tool that reads it next says what is wrong with it.

    Raises
    ------
    ContextError, avis.recording.RecordingError
    """
    from avis.recording import read_recording
    from avis.tools.identification.streaming import column_stats, frf_from_csv

    stats = column_stats(path)  # a broken file is reported first, by line and column; SI by the sidecar
    payload = payload_for_recording(stats.meta, config, path)
    plan = stats.meta.get("excitation_plan")
    try:
        if stats.meta.get("mode") == "closed_loop" or (isinstance(plan, dict) and plan.get("kind") in ("multisine",
                                                                                                         "sweep")):
            # The block estimator and the closed-loop checks hold the recording (the runtime's
            # excitation runs last minutes).
            frf = frf_for_recording(read_recording(path, si=True))
        else:
            # Plain open-loop H1, streamed: memory independent of the recording's length.
            frf = frf_from_csv(path, stats)
    except (InputError, ValueError, KeyError):
        return payload
    check = mass_line_check(frf, payload)
    if not check.passed:
        raise ContextError(f"{path}: {check.message}")
    return payload
