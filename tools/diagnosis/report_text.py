"""What the diagnosis says in words and names from layer 0: the verdict and the chain's findings.

* :func:`measurement_findings(problem, final_fit, measurement) -> (findings, measurement_json)`:
  ``sampling_offset`` and ``sensor_lowpass`` as contract findings when significant, with the
  residual with and without them, and the ``measurement`` entry with the final values;
* :func:`verdict(doc) -> str`: the report's first paragraph, which says when the model does
  not explain the data (``unexplained`` non-empty) and then calls every finding tentative.
"""
from __future__ import annotations

import math
from typing import Any

from avis.plant.effects import measurement_names
from avis.tools.diagnosis.effects import FIT_MODELS, EffectInstance, report_parameters
from avis.tools.diagnosis.localise import UNEXPLAINED_ABOVE

#: A timing offset is named when it exceeds max(3 std, this) [samples].
OFFSET_NAMED_ABOVE = 0.02


def _without(effects: list[EffectInstance], name: str) -> list[EffectInstance]:
    return [e for e in effects if e.name != name]


def measurement_findings(prob, final, meas) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The chain's findings and the ``measurement`` JSON from the final fit (module docstring)."""
    out: list[dict[str, Any]] = []
    doc = dict(meas.json)
    effs = list(final.effects)
    chi_final = prob.relative(final.chi2)
    T = 1.0 / prob.data.sample_rate_hz
    held = doc["timing_offset_samples"]["held_at_sidecar"]
    off = next((e for e in effs if e.name == "sampling_offset"), None)
    if off is not None:
        value = off.values["offset_samples"]
        std = final.std.get("sampling_offset.offset_samples", float("nan"))
    else:
        value, std = prob.chain.offset_samples, 0.0
    doc["timing_offset_samples"] = {"value": value, "std": std, "held_at_sidecar": held}
    if abs(value) > max(3 * (std if math.isfinite(std) else 0.0), OFFSET_NAMED_ABOVE):
        chain0 = prob.chain
        prob.chain = chain0.with_(offset_samples=0.0)
        before = prob.relative(prob.chi2(prob.model(final.base, _without(effs, "sampling_offset"))))
        prob.chain = chain0
        alike = []
        if value > 0 and not held:
            alike.append({"effect": "time_delay", "channel": None, "heldout_gain": None,
                          "parameters": {"delay_s": {"value": value * T, "std": std * T}},
                          "note": "a timing offset of the readings and a transport delay of the forces are the "
                                  "same transfer from u to y; state timing_offset_samples in the sidecar to tell "
                                  "them apart"})
        out.append({"effect": "sampling_offset", "channel": None,
                    "parameters": {"offset_samples": {"value": value, "std": std}},
                    "residual_before": before, "residual_after": chi_final,
                    "evidence": (f"Signature: {FIT_MODELS['sampling_offset'].signature}. Readings "
                                 f"{'later' if value > 0 else 'earlier'} than the model assumes by {abs(value):.3f} "
                                 f"samples ({'as the sidecar states' if held else 'fitted, ' + doc['adc'] + ' ADC'})."),
                    "indistinguishable_from": alike})
    lp = next((e for e in effs if e.name == "sensor_lowpass"), None)
    if lp is not None and lp.values["lag_s"] > 0:
        params = report_parameters(lp, {k.split(".", 1)[1]: v for k, v in final.std.items()
                                        if k.startswith("sensor_lowpass.")})
        params["order"] = {"value": float(prob.chain.lowpass_order), "std": 0.0}
        doc["antialias_hz"], doc["antialias_order"] = params["corner_hz"]["value"], prob.chain.lowpass_order
        before = prob.relative(prob.chi2(prob.model(final.base, _without(effs, "sensor_lowpass"))))
        out.append({"effect": "sensor_lowpass", "channel": None, "parameters": params,
                    "residual_before": before, "residual_after": chi_final,
                    "evidence": (f"Signature: {FIT_MODELS['sensor_lowpass'].signature}. Butterworth order "
                                 f"{prob.chain.lowpass_order} at {params['corner_hz']['value']:.4g} Hz, fitted "
                                 "with the timing offset and k, ka, Da."),
                    "indistinguishable_from": []})
    else:
        doc["antialias_hz"], doc["antialias_order"] = None, None
    return out, doc


def verdict(doc: dict) -> str:
    """The report's first paragraph."""
    r = doc["residual"]
    parts = []
    m = doc.get("measurement") or {}
    if m:
        off = m["timing_offset_samples"]
        lp = (f", anti-aliasing low-pass order {m['antialias_order']} at {m['antialias_hz']:.4g} Hz"
              if m.get("antialias_hz") else ", no anti-aliasing low-pass")
        stated = m.get("agrees_with_sidecar")
        check = ("" if stated is None else " (agrees with the sidecar)" if stated
                 else " (DISAGREES with the sidecar: " + "; ".join(m.get("notes", [])) + ")")
        skew = m.get("channel_skew_samples") or {}
        sk = ("; channel skew " + ", ".join(f"y{c} {v['value']:+.3f}" for c, v in sorted(skew.items()))
              + " samples against the other channels") if skew else ""
        parts.append(f"Measurement chain: {m['adc']} ADC, timing offset {off['value']:+.3f} samples{lp}{sk}{check}.")
    perr = doc["parameter_errors"]
    if perr:
        parts.append("Parameter updating changed " + ", ".join(
            f"{e['parameter']} {e['nominal']:.4g} -> {e['updated']:.4g} ({100 * e['relative_change']:+.1f} %)"
            for e in perr[:4]) + ".")
    else:
        parts.append("The nominal parameters agree with the data within their uncertainty.")
    for note in doc.get("never_worse", []):
        parts.append(f"Note: {note}.")
    unexpl = doc.get("unexplained") or []
    physics = [f for f in doc["findings"] if f["effect"] not in measurement_names()]
    if physics:
        names = []
        for fnd in physics:
            ch = f" on channel {fnd['channel']}" if fnd["channel"] else ""
            main = FIT_MODELS[fnd["effect"]].main
            pv = fnd["parameters"].get(main, {})
            val = f" ({main} = {pv.get('value', float('nan')):.4g} +- {pv.get('std', float('nan')):.2g})" if pv else ""
            alike = "; indistinguishable from " + ", ".join(a["effect"] for a in fnd["indistinguishable_from"]) \
                if fnd["indistinguishable_from"] else ""
            names.append(f"{fnd['effect']}{ch}{val}{alike}")
        lead = "Tentative candidates (the model still does not explain the data): " if unexpl else \
            "The model is missing: "
        parts.append(lead + "; ".join(names) + ".")
    elif not unexpl:
        parts.append("No missing physics: no candidate effect improves the fit to held-out data significantly.")
    parts.append(f"Residual (x noise floor): nominal {r['nominal'] / r['noise_floor']:.2f}, after parameter updating "
                 f"{r['parameters_updated'] / r['noise_floor']:.2f}, final {r['final'] / r['noise_floor']:.2f}.")
    if unexpl:
        where = "; ".join(f"{u['where']} {u['band_hz'][0]:g}-{u['band_hz'][1]:g} Hz ({u['level']}, "
                          f"{u['ratio_to_noise']:.1f} x noise)" for u in unexpl[:4])
        parts.append(f"THE MODEL DOES NOT EXPLAIN THE DATA: the final residual stays above {UNEXPLAINED_ABOVE:g} x "
                     f"the noise floor, at {where}. No effect of the library accounts for it.")
    return " ".join(parts)
