"""Layer 0 of the diagnosis: what the acquisition does, fitted before any physics is named.

The measurement chain (avis.plant.measurement) between the plant and the recording -- the
sampling convention (``point`` or ``integrating``), a signed timing offset between commands and
readings (fractions and whole samples, both signs) and a sensor-side anti-aliasing low-pass
(Butterworth, corner and order 2..8) -- is fitted jointly with the parameter update (k, ka, Da):

1. for each convention, the offset on a fine grid, profiled by its phase
   (:mod:`avis.tools.identification.chain`, shared with ``avis identify``; a phase linear in
   frequency wraps, so a local fit from 0 would not find +5 samples), then a least-squares fit of k, ka, Da and the
   offset; the convention with the smaller chi^2 wins (same number of parameters);
2. a low-pass: a grid over order x corner x offset (the same module) (a filter's group delay and an offset
   trade off at low frequency; the roll-off near the corner separates them), the best orders
   fitted locally, kept only if the held-out gain passes the acceptance threshold and the
   corner is below Nyquist;
3. what the sidecar states (``adc``, ``timing_offset_samples``, ``antialias_hz``,
   ``antialias_order``) is checked against that. A stated offset is held when the data agree
   with it or show *more* delay than stated: by time invariance a timing offset and a
   transport delay (``time_delay``) are the same transfer on u -> y, so the excess is left to the
   physics layer. Without a statement the whole delay is the chain's, and a positive fitted
   offset lists ``time_delay`` as indistinguishable.

:func:`fit_measurement(problem, threshold) -> MeasurementFit` leaves ``problem.chain`` set to
the chosen chain and returns the layer-0 fit the rest of the diagnosis starts from.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from avis.plant.measurement import LOWPASS_ORDERS, MeasurementChain

from avis.tools.diagnosis.candidates import Candidate, Fit, param_prefix
from avis.tools.diagnosis.effects import EffectInstance
from avis.tools.identification.chain import LOCAL_OFFSETS, best_offset, offset_grid, search_lowpass

BASE_SET = ("k", "ka", "Da")
OFFSET = ("sampling_offset", None)
LOWPASS = ("sensor_lowpass", None)
#: Corners of the low-pass search, as fractions of the sample rate. An anti-aliasing filter
#: sits below Nyquist; a "filter" above it shows in the band as a delay plus a roll-off of a
#: few per mille that the data cannot tell from a timing offset, so none is accepted there.
CORNER_MIN, CORNER_MAX = 0.08, 0.5
#: A stated offset agrees with the data within max(3 std, this) [samples].
OFFSET_TOLERANCE = 0.05
#: A stated corner agrees within max(3 std, this fraction).
CORNER_TOLERANCE = 0.05


@dataclass
class MeasurementFit:
    """Outcome of :func:`fit_measurement`.

    Attributes
    ----------
    fit : Fit
        k, ka, Da plus the chain's free parameters, fitted on all data and held out.
    start : Fit
        The nominal model read through the stated (or assumed) chain, unfitted.
    chain : MeasurementChain
        The chosen chain (also left in ``problem.chain``); its offset is the held part.
    json : dict
        The contract's ``measurement`` entry.
    notes : list of str
        What the check against the sidecar found, in words.
    """

    fit: Fit
    start: Fit
    chain: MeasurementChain
    json: dict[str, Any]
    notes: list[str] = field(default_factory=list)


def _values(fit: Fit, name: str) -> dict[str, float]:
    for e in fit.effects:
        if e.name == name:
            return dict(e.values)
    return {}


def _std(fit: Fit, name: str, key: str) -> float:
    return float(fit.std.get(param_prefix(name, None) + key, float("nan")))


def _grid(prob) -> np.ndarray:
    """The offsets profiled, around the readings' realignment (data.reading_lag): a converter's
    latency of 20-40 samples is searched where it is."""
    return offset_grid(prob.data.aligned_samples)


def fit_measurement(prob, threshold: float) -> MeasurementFit:
    """Fit the measurement chain jointly with k, ka, Da (module docstring)."""
    nominal = prob.nominal
    stated = dict(prob.data.stated)
    fs = prob.data.sample_rate_hz
    notes: list[str] = []
    s_off = stated.get("timing_offset_samples")

    # 1. Convention and offset.
    per_adc: dict[str, Fit] = {}
    for adc in ("integrating", "point"):
        prob.chain = MeasurementChain(adc=adc)
        # The offset profiled by its phase on a fine grid from one model evaluation
        # (avis.tools.identification.chain): a phase that wraps is found where a local fit
        # from 0 would not find it.
        R, qy, _ = prob.compressed((0, 1), True)
        H = prob.model(nominal, [])
        g = np.einsum("gfab,gfb->gfa", R, H.reshape(H.shape[0], H.shape[1], 16))
        o0, _ = best_offset(qy, g, prob.data.freqs_hz, fs, _grid(prob), line_axis=1)
        cand = Candidate(BASE_SET, (OFFSET,))
        per_adc[adc] = prob.fit_candidate(cand, np.array([0.0, 0.0, 0.0, o0]), nominal, heldout=False)
    chi_adc = {a: f.chi2 for a, f in per_adc.items()}
    # For an accelerance the two conventions differ only in the dynamic part (the mass line
    # reads the same either way): without a statement, avis's own convention unless the
    # other fits better by more than the acceptance threshold.
    adc = "point" if chi_adc["point"] < chi_adc["integrating"] - threshold else "integrating"
    if "adc" not in stated and abs(chi_adc["point"] - chi_adc["integrating"]) <= threshold:
        notes.append(f"point and integrating sampling differ by {abs(chi_adc['point'] - chi_adc['integrating']):.3g} "
                     f"chi^2 (threshold {threshold:.3g}): the data cannot tell them apart; assumed integrating "
                     "(state adc in the sidecar)")
    agrees = True
    if "adc" in stated:
        # Held here; checked against the data once the physics is in the model
        # (recheck_adc): before it, a missing resonance can favour the wrong convention.
        adc = stated["adc"]
    prob.chain = MeasurementChain(adc=adc)
    current = per_adc[adc]

    # 2. Anti-aliasing low-pass.
    lowpass_order = None
    orders = (stated["antialias_order"],) if stated.get("antialias_order") else LOWPASS_ORDERS
    per_order = _grid_lowpass(prob, orders, stated.get("antialias_hz"), threshold)
    if per_order:
        # Fit the grid's best orders locally (order and corner trade off, so the grid's best
        # order is not always the fit's), from the nominal parameters: the offset-only fit's
        # k, ka, Da have absorbed the filter's phase where there is one. Keep the best by chi^2.
        cand = Candidate(BASE_SET, (OFFSET, LOWPASS))
        tried = []
        for c2, order, fc, o in per_order[:3]:
            prob.chain = MeasurementChain(adc=adc, lowpass_order=order)
            v0 = np.array([0.0, 0.0, 0.0, o, 1.0 / (2 * np.pi * fc)])
            tried.append((prob.fit_candidate(cand, v0, nominal, heldout=False), order))
        lp_fit, lp_order = min(tried, key=lambda t: t[0].chi2)
        prob.chain = MeasurementChain(adc=adc, lowpass_order=lp_order)
        with_lp = prob.fit_candidate(cand, lp_fit.x, nominal, heldout=True, full=False)
        prob.chain = MeasurementChain(adc=adc)
        without = prob.fit_candidate(current.candidate, current.x, nominal, heldout=True, full=False)
        gain = without.score(prob.penalty) - with_lp.score(prob.penalty)
        lag_fit = _values(lp_fit, "sensor_lowpass").get("lag_s", 0.0)
        # A "filter" far above Nyquist is only a delay in the band (the offset's job), not an
        # anti-aliasing filter.
        in_reach = lag_fit > 0 and 1.0 / (2 * np.pi * lag_fit) <= CORNER_MAX * fs
        if stated.get("antialias_hz") or (gain > threshold and in_reach):
            lp_fit.heldout_chi2, lp_fit.fold_x = with_lp.heldout_chi2, with_lp.fold_x
            current, lowpass_order = lp_fit, lp_order
        else:
            current.heldout_chi2, current.fold_x = without.heldout_chi2, without.fold_x
    if stated.get("antialias_hz") and lowpass_order is None:
        notes.append("the sidecar states an anti-aliasing filter that the data do not show")
        agrees = False
    if "antialias_hz" in stated and stated["antialias_hz"] is None and lowpass_order is not None:
        notes.append(f"the sidecar states no anti-aliasing filter, but the data show an order-{lowpass_order} low-pass")
        agrees = False
    chain = MeasurementChain(adc=adc, lowpass_order=lowpass_order)

    prob.chain = chain
    o_fit = _values(current, "sampling_offset")["offset_samples"]
    o_std = _std(current, "sampling_offset", "offset_samples")
    held = False
    if not np.isfinite(current.heldout_chi2):
        hf = prob.fit_candidate(current.candidate, current.x, nominal, heldout=True, full=False)
        current.heldout_chi2, current.fold_x = hf.heldout_chi2, hf.fold_x

    # The start: the nominal model read through what the sidecar states (or avis's convention).
    start_effs = [EffectInstance("sampling_offset", None, {"offset_samples": float(s_off)})] \
        if s_off is not None else []
    start = Fit(Candidate(()), np.zeros(0), dict(nominal), start_effs)
    start.chi2 = prob.chi2(prob.model(nominal, start_effs))
    offset_value = float(s_off) if held and s_off is not None else o_fit
    offset_std = 0.0 if held else o_std
    lp = _values(current, "sensor_lowpass")
    lp_hz = 1.0 / (2 * np.pi * lp["lag_s"]) if lp.get("lag_s", 0) > 0 else None
    doc = {"adc": adc,
           "timing_offset_samples": {"value": offset_value, "std": offset_std, "held_at_sidecar": held},
           "antialias_hz": lp_hz, "antialias_order": lowpass_order if lp_hz else None,
           "stated_in_sidecar": stated, "agrees_with_sidecar": (agrees if stated else None),
           "chi2_by_adc": chi_adc, "notes": notes,
           # Whole samples the readings were advanced by before the FRFs (data.reading_lag);
           # the offsets above are absolute, this only keeps the Welch segments coherent.
           "readings_aligned_samples": int(prob.data.aligned_samples)}
    return MeasurementFit(current, start, chain, doc, notes)


def _grid_lowpass(prob, orders, stated_hz: float | None, threshold: float) -> list[tuple[float, int, float, float]]:
    """Coarse search over (order, corner, offset): ``[(chi2, order, corner_hz, offset), ...]``,
    the best per order, best first (:func:`avis.tools.identification.chain.search_lowpass` on
    the compressed residual, nominal k, ka, Da: a filter's group delay and an offset trade off
    at low frequency, the roll-off near the corner separates them). Empty when no filter on
    the grid beats none (by half the acceptance ``threshold``, chi^2 /2 of the compressed
    residual) at the same parameters: a screen, the decision is the held-out fit's."""
    d = prob.data
    R, qy, c = prob.compressed((0, 1), True)
    corners = [float(stated_hz)] if stated_hz else list(np.geomspace(CORNER_MIN, CORNER_MAX, 10) * d.sample_rate_hz)
    adc = prob.chain.adc

    def weighted(order: int, fc: float, offset: float) -> np.ndarray:
        prob.chain = MeasurementChain(adc=adc, lowpass_order=order, offset_samples=offset)
        H = prob.model(prob.nominal, [EffectInstance("sensor_lowpass", None, {"lag_s": 1.0 / (2 * np.pi * fc)})])
        return np.einsum("gfab,gfb->gfa", R, H.reshape(H.shape[0], H.shape[1], 16))

    try:
        found = search_lowpass(weighted, qy, d.freqs_hz, d.sample_rate_hz, orders, corners, _grid(prob),
                               line_axis=1)
        # The same two-pass profile without a filter: where no filter does better at the
        # nominal parameters, there is nothing for the local fits to find.
        prob.chain = MeasurementChain(adc=adc)
        H = prob.model(prob.nominal, [])
        o1, _ = best_offset(qy, np.einsum("gfab,gfb->gfa", R, H.reshape(H.shape[0], H.shape[1], 16)),
                            d.freqs_hz, d.sample_rate_hz, _grid(prob), line_axis=1)
        prob.chain = MeasurementChain(adc=adc, offset_samples=o1)
        H = prob.model(prob.nominal, [])
        _, none = best_offset(qy, np.einsum("gfab,gfb->gfa", R, H.reshape(H.shape[0], H.shape[1], 16)),
                              d.freqs_hz, d.sample_rate_hz, LOCAL_OFFSETS, line_axis=1)
    finally:
        prob.chain = MeasurementChain(adc=adc)
    if not stated_hz and (not found or found[0][0] >= none - threshold / 2.0):
        return []
    # chi^2 of the compressed residual: 2 (c + |Q^H y - R h|^2).
    return [(2.0 * (c + chi), order, fc, off) for chi, order, fc, off in found]


def _profiled_offset(prob, base: dict[str, float], effects: list[EffectInstance]) -> float:
    """The offset [samples] that best fits ``effects`` (any sampling_offset left out) under the
    current chain, by the two-pass phase profile of :mod:`avis.tools.identification.chain`."""
    R, qy, _ = prob.compressed((0, 1), True)
    rest = [e for e in effects if e.name != "sampling_offset"]
    chain0 = prob.chain
    o = 0.0
    try:
        for grid in (None, LOCAL_OFFSETS):
            prob.chain = chain0.with_(offset_samples=chain0.offset_samples + o)
            H = prob.model(base, rest)
            if H.shape[0] != 1:
                H = H[:1]
            g = np.einsum("gfab,gfb->gfa", R, H.reshape(1, H.shape[1], 16))
            d, _ = best_offset(qy, g, prob.data.freqs_hz, prob.data.sample_rate_hz,
                               _grid(prob) if grid is None else grid, line_axis=1)
            o = float(np.round(o + d, 9))
    finally:
        prob.chain = chain0
    return o


def repolish_offset(prob, final: Fit) -> Fit:
    """The final model refitted from the neighbouring whole-sample offsets and from its own
    phase profile; the best by chi^2 (never worse than ``final``).

    The fitted offset has a local minimum one whole sample away: the actuator damping Da adds
    a phase nearly linear in frequency over the band (the actuator's force c v leads), so an
    offset one sample off with Da +20-35 % fits within a few per cent of chi^2, and a fit that
    starts there (layer 0 before the physics was in the model) stays. With the physics now in
    the model, the starts are tried again.
    """
    if OFFSET not in final.candidate.effects:
        return final
    names = prob.layout(final.candidate)[0]
    i = names.index(param_prefix(*OFFSET) + "offset_samples")
    o_now = float(final.x[i])
    starts = {round(o_now - 1.0, 6), round(o_now + 1.0, 6), round(_profiled_offset(prob, final.base, final.effects), 6)}
    best = final
    for o in sorted(starts):
        if abs(o - o_now) < 0.25:
            continue
        x0 = np.array(final.x, float)
        x0[i] = o
        alt = prob.fit_candidate(final.candidate, x0, prob.nominal, heldout=False)
        if alt.chi2 < best.chi2:
            best = alt
    if best is not final:
        best.heldout_chi2, best.fold_x = final.heldout_chi2, final.fold_x
    return best


def recheck_adc(prob, final: Fit, meas: MeasurementFit, threshold: float) -> Fit:
    """The other sampling convention, refitted with the final model, its offset started from the
    phase profile (point and integrating readings differ by about half a sample of delay).

    The convention of the sidecar, or else avis's own (integrating), is preferred: the other is
    used only when it fits better by more than ``threshold`` (then a statement disagrees with
    the data). Layer 0 chose before the physics was in the model, so its choice is judged
    again here by the same rule. Returns the fit used.
    """
    mine = prob.chain.adc
    other = "point" if mine == "integrating" else "integrating"
    stated = meas.json["stated_in_sidecar"].get("adc")
    preferred = stated or "integrating"
    prob.chain = prob.chain.with_(adc=other)
    x0 = np.array(final.x, float)
    if OFFSET in final.candidate.effects:
        names = prob.layout(final.candidate)[0]
        x0[names.index(param_prefix(*OFFSET) + "offset_samples")] = _profiled_offset(prob, final.base, final.effects)
    alt = prob.fit_candidate(final.candidate, x0, prob.nominal, heldout=False)
    gain = final.chi2 - alt.chi2
    meas.json["chi2_by_adc"] = {mine: final.chi2, other: alt.chi2}
    switch = gain > threshold if mine == preferred else gain > -threshold
    if switch:
        alt.heldout_chi2, alt.fold_x = final.heldout_chi2, final.fold_x
        meas.json["adc"] = other
        if stated is not None and stated != other:
            meas.json["agrees_with_sidecar"] = False
            note = (f"the sidecar states adc: {stated}, but {other} fits the data better by {gain:.4g} chi^2 "
                    f"(threshold {threshold:.4g})")
            meas.json["notes"].append(note)
        return alt
    prob.chain = prob.chain.with_(adc=mine)
    return final


def apply_offset_statement(prob, fit: Fit, meas: MeasurementFit) -> Fit:
    """Check a stated timing offset against the fit (after the mass properties: a wrong mass
    can pull the offset in layer 0) and hold it where the data agree or show more delay.

    Held: the offset leaves the candidate, ``problem.chain`` carries the stated value and the
    candidate is refitted, so any excess delay is left to the physics layer (``time_delay``).
    """
    s_off = meas.json["stated_in_sidecar"].get("timing_offset_samples")
    if s_off is None or not any(e == OFFSET for e in fit.candidate.effects):
        return fit
    o_fit = _values(fit, "sampling_offset")["offset_samples"]
    o_std = _std(fit, "sampling_offset", "offset_samples")
    tol = max(3 * (o_std if np.isfinite(o_std) else 0.0), OFFSET_TOLERANCE)
    delta = o_fit - s_off
    if delta < -tol:
        meas.json["agrees_with_sidecar"] = False
        meas.json["notes"].append(f"the sidecar states timing_offset_samples: {s_off:g}, the data show {o_fit:.3f} "
                                  f"+- {o_std:.2g} (readings earlier than stated, which no physics of the library "
                                  "explains)")
        return fit
    if delta > tol:
        meas.json["notes"].append(f"the data show {delta:.3f} samples more delay than the stated timing offset "
                                  f"{s_off:g}: a transport delay (time_delay) or a wrong statement; the physics "
                                  "layer decides")
    prob.chain = prob.chain.with_(offset_samples=float(s_off))
    cand = Candidate(fit.candidate.base, tuple(e for e in fit.candidate.effects if e != OFFSET))
    held = prob.fit_candidate(cand, prob.start_vector(cand, fit, {}), prob.nominal, heldout=True, full=True)
    meas.json["timing_offset_samples"] = {"value": float(s_off), "std": 0.0, "held_at_sidecar": True}
    return held


def recheck_lowpass(prob, final: Fit, threshold: float, meas: MeasurementFit) -> Fit:
    """The anti-aliasing low-pass judged again once the physics is in the model. Returns the fit used.

    Layer 0 accepted it against a model without the physics, which a missing effect can pull
    (a resonance's phase looks like delay and roll-off); the physics fits move its corner too.
    It stays only by the rule every finding passes -- held-out gain above ``threshold`` -- and
    with its corner below Nyquist (:data:`CORNER_MAX`); otherwise the model without it, the
    offset refitted, is used and the note says so.
    """
    if LOWPASS not in final.candidate.effects or meas.json["stated_in_sidecar"].get("antialias_hz"):
        return final
    fs = prob.data.sample_rate_hz
    lag = _values(final, "sensor_lowpass").get("lag_s", 0.0)
    corner = 1.0 / (2 * np.pi * lag) if lag > 0 else float("inf")
    chain = prob.chain
    cand = Candidate(final.candidate.base, tuple(e for e in final.candidate.effects if e != LOWPASS))
    idx = [i for i, n in enumerate(prob.layout(final.candidate)[0]) if not n.startswith("sensor_lowpass.")]
    v0 = np.asarray(final.x)[idx]
    prob.chain = chain.with_(lowpass_order=None)
    without = prob.fit_candidate(cand, v0, prob.nominal, heldout=True, full=False)
    prob.chain = chain
    with_lp = final
    if not np.isfinite(with_lp.heldout_chi2):
        with_lp = prob.fit_candidate(final.candidate, final.x, prob.nominal, heldout=True, full=False)
    gain = without.score(prob.penalty) - with_lp.score(prob.penalty)
    if gain > threshold and corner <= CORNER_MAX * fs:
        return final
    prob.chain = chain.with_(lowpass_order=None)
    out = prob.fit_candidate(cand, np.mean(without.fold_x, axis=0), prob.nominal, heldout=False)
    out.heldout_chi2, out.fold_x = without.heldout_chi2, without.fold_x
    why = (f"its corner {corner:.4g} Hz is above Nyquist" if corner > CORNER_MAX * fs
           else f"its held-out gain {gain:.4g} is below the threshold {threshold:.4g}")
    meas.json["notes"].append(f"the low-pass of the measurement layer was dropped once the physics was in the "
                              f"model: {why}")
    return out
