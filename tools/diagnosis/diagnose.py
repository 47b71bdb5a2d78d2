"""``avis diagnose``: the recording and the model disagree -- where, why, what does the model need?

Orchestrates the three layers of the diagnosis contract (shared/docs/diagnosis-contract.md):

1. parameter updating (seed section 5): k, ka, Da, and m, Jxx, Jyy when the held-out data
   demand them (a wrong payload mass is a parameter error, not missing physics);
2. localisation of what remains (:mod:`avis.tools.diagnosis.localise`);
3. named physics: effects of :mod:`avis.tools.diagnosis.effects`, ranked by a score test, fitted
   with the parameters, accepted greedily while the held-out improvement is significant
   (:mod:`avis.tools.diagnosis.select`).

:func:`diagnose` returns a :class:`Diagnosis` whose ``json`` is the contract's avis-diagnosis/1
document; :mod:`avis.tools.plots.diagnosis_report` writes the human report from it.
"""
from __future__ import annotations

import ctypes
import glob
import math
import os
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from avis.plant import TableParameters

from avis.tools.diagnosis.data import DiagnosisInputError, prepare
from avis.plant.effects import EFFECTS as CATALOGUE, contract_names
from avis.tools.diagnosis.effects import BASE_KEYS, FIT_MODELS, report_parameters
from avis.tools.diagnosis.localise import (
    COMBINATIONS, UNEXPLAINED_ABOVE, Localisation, localise, mismatch_table, strongest_pairs, unexplained,
)
from avis.tools.diagnosis.measurement import (apply_offset_statement, fit_measurement, recheck_adc, recheck_lowpass,
                                             repolish_offset)
from avis.tools.diagnosis.report_text import measurement_findings, verdict
from avis.tools.diagnosis.select import BASE_SET, MASS_SET, Candidate, Fit, Problem, all_single_effects, param_prefix
from avis.recording import Recording
from avis.errors import InputError

FORMAT = "avis-diagnosis/1"
#: Effects accepted at most (greedy forward selection).
MAX_EFFECTS = 3
#: Candidates fitted in full per selection round (the best by score test).
FIT_TOP = 3
#: An accepted improvement must exceed this many BIC penalties and this fraction of the
#: number of observations (held-out chi^2 units). Tuned on clean drift-only recordings
#: (docs/diagnosis.md: false-positive rate over 20 seeds).
MIN_PENALTIES = 4.0
MIN_FRACTION = 0.003
#: A candidate is fitted only when its score test (first-order chi^2 reduction) exceeds this
#: fraction of the acceptance threshold: cheap screening, the decision is the held-out fit's.
SCREEN = 0.3

METRIC = ("SNR-weighted relative rms error of the complex FRF matrix, sqrt(sum |A dH B|^2 / sum |A H B|^2) with "
          "A, B the whitening by the H1 error covariance (output noise and input spectra), over all lines 1-800 Hz, "
          "levels and both time halves; noise_floor is its value for an exactly right model")


class DiagnosisError(InputError):
    """The diagnosis cannot run on this input (exit status 2); the message says why and where."""


@dataclass
class Diagnosis:
    """Outcome of :func:`diagnose`: the JSON document plus what the report plots need."""

    json: dict[str, Any]
    problem: Problem = field(repr=False)
    nominal_H: np.ndarray = field(repr=False)
    updated: Fit = field(repr=False)
    final: Fit = field(repr=False)
    steps: list[Fit] = field(default_factory=list, repr=False)
    loc_nominal: Localisation | None = field(default=None, repr=False)
    loc_updated: Localisation | None = field(default=None, repr=False)
    loc_final: Localisation | None = field(default=None, repr=False)
    elapsed_s: float = 0.0
    #: Per entry of ``json['findings']``: the index in ``steps`` of the fit that added it, or
    #: None for a measurement-chain finding (fitted in the measurement layer, not a step).
    finding_steps: list[int | None] = field(default_factory=list, repr=False)


def _openblas_handles() -> list[tuple[Any, Any]]:
    """(set, get) thread-count functions of the OpenBLAS copies numpy and scipy ship."""
    import scipy

    out = []
    for pkg, suffixes in ((np, ("64_", "")), (scipy, ("", "64_"))):
        for lib in glob.glob(os.path.join(os.path.dirname(str(pkg.__file__)) + ".libs", "libscipy_openblas*.so")):
            try:
                handle = ctypes.CDLL(lib)
            except OSError:
                continue
            for sfx in suffixes:
                fset = getattr(handle, f"scipy_openblas_set_num_threads{sfx}", None)
                fget = getattr(handle, f"scipy_openblas_get_num_threads{sfx}", None)
                if fset is not None and fget is not None:
                    out.append((fset, fget))
                    break
    return out


@contextmanager
def single_thread_blas() -> Iterator[None]:
    """Run OpenBLAS (numpy's and scipy's copies) single-threaded: the fit's small matrix
    products and exponentials lose 10x to thread start-up on a shared 2-core machine.
    A no-op where the libraries are not found."""
    handles = _openblas_handles()
    before = [int(g()) for _, g in handles]
    for s, _ in handles:
        s(1)
    try:
        yield
    finally:
        for (s, _), n in zip(handles, before):
            s(max(n, 1))


class _Progress:
    def __init__(self, enabled: bool, total: int):
        self.bar = None
        if enabled:
            try:
                from tqdm import tqdm

                self.bar = tqdm(total=total, desc="diagnose", unit="step", file=sys.stderr, leave=False)
            except ImportError:  # pragma: no cover
                self.bar = None

    def step(self, what: str, n: int = 1) -> None:
        if self.bar is not None:
            self.bar.set_postfix_str(what)
            self.bar.update(n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def diagnose(recording: str | Path | Recording, table: TableParameters, *, progress: bool = False,
             payload: str | None = None) -> Diagnosis:
    """Diagnose a recording against the payload's table model.

    Parameters
    ----------
    recording : path or Recording
        An avis-recording/1 with u1..u4 (random force on all actuators) and y1..y4.
    table : TableParameters
        The model the recording was made with (the payload configuration).
    progress : bool
        Show a tqdm progress bar on stderr.

    Raises
    ------
    DiagnosisError
        Unusable input: unreadable recording, missing columns, too short, no excitation.
    """
    t0 = time.perf_counter()
    # A path is read block by block (data.prepare): memory independent of the recording's length.
    rec = recording if isinstance(recording, Recording) else str(recording)
    bar = _Progress(progress, 10)
    try:
        with single_thread_blas():
            out = _run(rec, table, bar)
    finally:
        bar.close()
    out.elapsed_s = time.perf_counter() - t0
    out.json["elapsed_s"] = out.elapsed_s
    if payload is not None:
        out.json["payload"] = payload
    return out


def diagnose_rig(recording: str | Path | Recording, rig: Any, validate: str | Path | Recording | None = None):
    """Diagnose a rig recording against a rig configuration (:mod:`avis.tools.diagnosis.rig`), scoring the
    fit on a second recording of the rig when ``validate`` names one."""
    from avis.tools.diagnosis.rig import diagnose_rig as run_rig

    with single_thread_blas():
        return run_rig(recording, rig, error=DiagnosisError, validate=validate)


def _run(rec: Recording | str, table: TableParameters, bar: _Progress) -> Diagnosis:
    try:
        data = prepare(rec, table)
    except DiagnosisInputError as exc:
        raise DiagnosisError(str(exc)) from None
    bar.step("FRFs per level")
    prob = Problem(data, table)
    nominal = prob.nominal
    thresh = prob_threshold(prob)

    # Layer 0: the measurement chain, jointly with k, ka, Da (avis.tools.diagnosis.measurement).
    meas = fit_measurement(prob, thresh)
    bar.step("measurement chain")
    H_nom = prob.model(nominal, meas.start.effects)
    chi_nom = prob.chi2(H_nom)
    fit0 = meas.fit
    never_worse: list[str] = []
    if fit0.chi2 > chi_nom:  # never worse than the start: keep the start and say so
        never_worse.append(f"the parameter update made chi^2 worse ({chi_nom:.6g} -> {fit0.chi2:.6g}); "
                           "kept the starting values")
        fit0 = prob.fit_candidate(fit0.candidate, prob.start_vector(fit0.candidate, None, {}), nominal,
                                  heldout=True, full=False)
        fit0.chi2 = chi_nom

    # Layer 1: the mass properties only when held-out data want them.
    b1 = Candidate(BASE_SET + MASS_SET, fit0.candidate.effects)
    # Score test first: only fit the mass properties when they could matter.
    mass_score = prob.score_parameters(fit0, b1)
    fit1 = None
    if mass_score > SCREEN * thresh:
        fit1 = prob.fit_candidate(b1, prob.start_vector(b1, fit0, {}), nominal)
    bar.step("parameter updating")
    mass_gain = fit0.score(prob.penalty) - fit1.score(prob.penalty) if fit1 is not None else 0.0
    updated = fit1 if (fit1 is not None and mass_gain > thresh and fit1.chi2 <= fit0.chi2) else fit0
    updated = apply_offset_statement(prob, updated, meas)
    # The offset again from the neighbouring whole samples, now that the mass properties are
    # in: the physics layer must not start in the wrong basin (measurement.repolish_offset).
    updated = repolish_offset(prob, updated)
    current = updated
    steps: list[Fit] = []
    findings: list[dict[str, Any]] = []
    pool = all_single_effects()
    rounds: list[dict[str, Any]] = []
    for round_ in range(MAX_EFFECTS):
        have = set(current.candidate.effects)
        scored = []
        for name, ch in pool:
            if (name, ch) in have or any(n == name and (ch is None or c is None) for n, c in have):
                continue
            if sum(n == name for n, _ in have) >= CATALOGUE[name].max_channels:
                # E.g. skew is relative: a shift of all four channels is the chain's common
                # offset, so one channel (the reference) never carries one.
                continue
            red, init = prob.score_test(current, name, ch)
            scored.append((red, name, ch, init))
        scored.sort(key=lambda s: -s[0])
        bar.step(f"score test, round {round_ + 1}")
        fits: list[tuple[Fit, dict]] = []
        # Fit only what could win: above the screening level and within a factor 20 of the best
        # score (a candidate 20x weaker to first order cannot be indistinguishable from it).
        best_score = scored[0][0] if scored else 0.0
        keep = [s for s in scored if s[0] > max(SCREEN * thresh, best_score / 20.0)][:FIT_TOP]
        for red, name, ch, init in keep:
            cand = current.candidate.with_effect(name, ch)
            v0 = prob.start_vector(cand, current, {(name, ch): init})
            f = prob.fit_candidate(cand, v0, nominal, heldout=True, full=False)
            fits.append((f, {"score_test": red}))
        bar.step(f"fits, round {round_ + 1}")
        if not fits:
            break
        fits.sort(key=lambda t: t[0].score(prob.penalty))
        best = fits[0][0]
        gain = current.score(prob.penalty) - best.score(prob.penalty)
        rounds.append({"round": round_ + 1, "candidates": [
            {"effect": f.candidate.effects[-1][0], "channel": f.candidate.effects[-1][1], "score_test": info["score_test"],
             "heldout_gain": current.score(prob.penalty) - f.score(prob.penalty)} for f, info in fits],
            "accepted": gain > thresh})
        if gain <= thresh:
            break
        best_full = prob.fit_candidate(best.candidate, np.mean(best.fold_x, axis=0), nominal, heldout=False)
        best_full.heldout_chi2 = best.heldout_chi2
        best_full.fold_x = best.fold_x
        # Indistinguishable: within the noise of the held-out difference of the two models.
        H_best = prob.model(best_full.base, best_full.effects)
        alike = []
        for other, _ in fits[1:]:
            other_gain = current.score(prob.penalty) - other.score(prob.penalty)
            if other_gain <= thresh or _same_skew_family(best.candidate, other.candidate):
                continue
            of = prob.fit_candidate(other.candidate, np.mean(other.fold_x, axis=0), nominal, heldout=False)
            d2 = prob.distance2(prob.model(of.base, of.effects), H_best)
            diff = other.score(prob.penalty) - best.score(prob.penalty)
            if diff < max(2.0 * prob.penalty, 4.0 * math.sqrt(max(d2, 0.0))):
                name, ch = other.candidate.effects[-1]
                alike.append({"effect": contract_names().get(name, name), "channel": ch, "heldout_gain": other_gain,
                              "parameters": report_parameters(of.effects[-1], _effect_std(of, -1))})
        name, ch = best.candidate.effects[-1]
        findings.append({
            "effect": contract_names().get(name, name), "channel": ch, "catalogue": name,
            "parameters": report_parameters(best_full.effects[-1], _effect_std(best_full, -1)),
            "residual_before": prob.relative(current.chi2), "residual_after": prob.relative(best_full.chi2),
            "heldout_gain": gain,
            "evidence": "",
            "indistinguishable_from": alike,
        })
        steps.append(best_full)
        current = best_full
    if steps:
        current = recheck_lowpass(prob, current, thresh, meas)
    current = repolish_offset(prob, current)
    current = recheck_adc(prob, current, meas, thresh)
    if steps and current is not steps[-1]:
        # The rechecks refitted the whole model (offset basin, convention, low-pass): the
        # findings report its values, not the round's.
        for fnd in findings:
            ident = (fnd["catalogue"], fnd["channel"])
            if ident in current.candidate.effects:
                i = current.candidate.effects.index(ident)
                fnd["parameters"] = report_parameters(current.effects[i], _effect_std(current, i))
    bar.step("localisation")
    H_upd = prob.model(updated.base, updated.effects)
    H_fin = prob.model(current.base, current.effects)
    loc_nom, loc_upd, loc_fin = localise(prob, H_nom), localise(prob, H_upd), localise(prob, H_fin)
    for k, fnd in enumerate(findings):
        before = updated if k == 0 else steps[k - 1]
        fnd["evidence"] = _evidence(prob, fnd, before, steps[k])
    step_of = {id(fnd): k for k, fnd in enumerate(findings)}
    mfind, mdoc = measurement_findings(prob, current, meas)
    mdoc["channel_skew_samples"] = skew_summary(findings, current, mdoc)
    findings = sorted(findings + mfind, key=lambda f: -(f["residual_before"] - f["residual_after"]))
    final_ratio = prob.relative(current.chi2) / prob.noise_floor
    tried = ("tried: " + ", ".join(sorted({c["effect"] for r in rounds for c in r["candidates"]}))
             if rounds else "no library effect passed the screening")
    unexpl = unexplained(loc_fin, tried) if final_ratio > UNEXPLAINED_ABOVE else []
    if final_ratio > UNEXPLAINED_ABOVE and not unexpl:
        # Spread thinly over every cell: name the whole band rather than nothing.
        unexpl = [{"where": "all", "band_hz": [float(data.freqs_hz[0]), float(data.freqs_hz[-1])], "level": "all",
                   "ratio_to_noise": final_ratio, "evidence": f"spread over every combination and band; {tried}"}]
    for fnd in findings:
        fnd["tentative"] = bool(unexpl)
    params = {}
    for key, cname in BASE_KEYS.items():
        params[cname] = {"nominal": nominal[key], "updated": current.base[key],
                         "std": current.std.get(key, 0.0) if key in current.candidate.base else 0.0,
                         "fitted": key in current.candidate.base}
    parameter_errors: list[dict[str, Any]] = []
    for key in current.candidate.base:
        nom, val, sd = nominal[key], current.base[key], current.std.get(key, 0.0)
        rel = (val - nom) / nom
        if abs(val - nom) > 3 * sd and abs(rel) > 0.005:
            parameter_errors.append({"parameter": BASE_KEYS[key], "nominal": nom, "updated": val, "std": sd,
                                     "relative_change": rel})
    parameter_errors.sort(key=lambda e: -abs(e["relative_change"]))
    doc = {
        "format": FORMAT,
        "recording": rec if isinstance(rec, str) else rec.path,
        "residual": {"nominal": prob.relative(chi_nom), "parameters_updated": prob.relative(updated.chi2),
                     "final": prob.relative(current.chi2), "noise_floor": prob.noise_floor, "metric": METRIC},
        "parameters": params,
        "parameter_errors": parameter_errors,
        "mass_properties_updated": fit1 is not None and updated is fit1,
        "mismatch": mismatch_table(loc_upd),
        "mismatch_final": mismatch_table(loc_fin),
        "strongest_pairs_after_updating": strongest_pairs(loc_upd),
        "findings": findings,
        "measurement": mdoc,
        "unexplained": unexpl,
        "explains_data": not unexpl,
        "never_worse": never_worse,
        "verdict": "",
        "levels": [{"start_s": s.start / data.sample_rate_hz, "stop_s": s.stop / data.sample_rate_hz,
                    "force_rms_N": s.force_rms_N,
                    "spring_deflection_rms_m": data.levels.spring_deflection_rms_m[i].tolist(),
                    "actuator_velocity_rms_m_per_s": data.levels.actuator_velocity_rms_m_per_s[i].tolist()}
                   for i, s in enumerate(data.segments)],
        "frf": {"lines": int(data.freqs_hz.size), "resolution_hz": float(data.freqs_hz[1] - data.freqs_hz[0]),
                "band_hz": [float(data.freqs_hz[0]), float(data.freqs_hz[-1])], "averages_per_half": data.n_averages},
        "selection": {"heldout": "two time halves of every level: fit on one, chi^2 on the other, and back",
                      "penalty_per_parameter": prob.penalty, "acceptance_threshold": thresh,
                      "mass_properties_score_test": mass_score, "mass_properties_heldout_gain": mass_gain,
                      "rounds": rounds,
                      "model_evaluations": prob.evaluations},
    }
    doc["verdict"] = verdict(doc)
    bar.step("done", 1)
    return Diagnosis(doc, prob, H_nom, updated, current, steps, loc_nom, loc_upd, loc_fin,
                     finding_steps=[step_of.get(id(fnd)) for fnd in findings])


def _effect_std(fit: Fit, index: int) -> dict[str, float]:
    name, ch = fit.candidate.effects[index]
    prefix = param_prefix(name, ch)
    return {k[len(prefix):]: v for k, v in fit.std.items() if k.startswith(prefix)}


def _evidence(prob: Problem, fnd: dict, before: Fit, after: Fit) -> str:
    """One or two sentences a person can check against the report's plots."""
    lb = localise(prob, prob.model(before.base, before.effects))
    la = localise(prob, prob.model(after.base, after.effects))
    f = lb.freqs_hz
    counts = np.array([np.count_nonzero((f >= lo) & (f < hi)) for lo, hi in lb.bands_hz])
    gain = (lb.combination_band - la.combination_band) * counts[None, :]  # chi^2 explained per cell
    c, b = np.unravel_index(np.argmax(gain), gain.shape)
    lo, hi = max(lb.bands_hz[b][0], f[0]), min(lb.bands_hz[b][1], f[-1])
    spec = FIT_MODELS[fnd.get("catalogue", fnd["effect"])]
    lev = ""
    if spec.nonlinear:
        lev = (" Per level the residual power went from " + ", ".join(f"{x:.2f}" for x in lb.level_ratio)
               + " to " + ", ".join(f"{x:.2f}" for x in la.level_ratio) + " x noise.")
    return (f"Signature: {spec.signature}. Held-out chi^2 improvement {fnd['heldout_gain']:.4g} (acceptance "
            f"threshold {prob_threshold(prob):.4g}). Largest gain in the {COMBINATIONS[c]} combination at {lo:g}-{hi:g} Hz, "
            f"residual power {lb.combination_band[c, b]:.2f} -> {la.combination_band[c, b]:.2f} x noise." + lev)


def _same_skew_family(a: Candidate, b: Candidate) -> bool:
    """Both candidates end in skews of three of the four channels with the common offset free:
    the same model (any channel can be the reference), not two explanations."""
    def skewed(c: Candidate) -> set[int | None]:
        return {ch for n, ch in c.effects if n == "channel_skew"}
    return (a.effects[-1][0] == b.effects[-1][0] == "channel_skew" and len(skewed(a)) == len(skewed(b)) == 3
            and ("sampling_offset", None) in a.effects and ("sampling_offset", None) in b.effects)


def skew_summary(findings: list[dict[str, Any]], final: Fit, mdoc: dict[str, Any]) -> dict[str, Any]:
    """Per-channel timing of the readings from the ``channel_skew`` findings (updated in place).

    Each finding's ``offset_samples`` is its channel's skew against the channels without one
    (the reference, read at the chain's common offset); ``absolute_offset_samples`` adds the
    common offset, the channel's whole timing against the model. Returns ``{channel: {"value",
    "std"}}`` of the skews for the ``measurement`` entry.
    """
    common = float(mdoc["timing_offset_samples"]["value"])
    skews = {e.channel: e.values["offset_samples"] for e in final.effects if e.name == "channel_skew"}
    out: dict[str, Any] = {}
    for fnd in findings:
        if fnd.get("catalogue") != "channel_skew" or fnd["channel"] not in skews:
            continue
        ch = fnd["channel"]
        sd = final.std.get(param_prefix("channel_skew", ch) + "offset_samples", float("nan"))
        fnd["parameters"] = {"offset_samples": {"value": skews[ch], "std": sd},
                             "absolute_offset_samples": {"value": common + skews[ch], "std": sd}}
        out[str(ch)] = {"value": skews[ch], "std": sd}
    return out


def prob_threshold(prob: Problem) -> float:
    """The acceptance threshold of an improvement in held-out chi^2 units."""
    return max(MIN_PENALTIES * prob.penalty, MIN_FRACTION * 2 * prob.AHB.size)
