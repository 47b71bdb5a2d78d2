"""The commissioning report: one HTML file with inline images, the verdict first.

Reads what the steps of ``avis commission`` left in the work folder (state.json and the .npz
arrays), so it can be rewritten alone at any time.
"""
from __future__ import annotations

import base64
import html
import io
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np

from avis.plant import db

MIN_RETURN_DIFFERENCE = 0.5


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _load(work: Path, name: str) -> dict[str, np.ndarray] | None:
    p = work / name
    if not p.exists():
        return None
    with np.load(p) as z:
        return {k: z[k] for k in z.files}


def verdict(state: dict[str, Any]) -> tuple[bool, list[str], list[str]]:
    """(passed, what happened, what to do next) from the steps' results."""
    done, todo = [], []
    ident, design, verify = state.get("identify"), state.get("design"), state.get("verify")
    if state.get("interrupted"):
        done.append(f"Interrupted in step {state['interrupted']}; the table was returned to passive.")
        todo.append(f"Rerun from that step: avis commission --step {state['interrupted']} (earlier results are kept).")
    excite = state.get("excite") or {}
    if excite.get("fault"):
        f = excite["fault"]
        done.append(f"Excitation FAILED: the daemon faulted during it ({f.get('code')}: {f.get('message')}).")
        todo.append("Clear the fault (avis ctl fault-reset), find its cause in the daemon's log (a loaded machine "
                    "loses frames on a hardware link), and rerun: avis commission --step excite,identify,...")
    for step in ("excite", "verify"):
        rec = state.get(step) or {}
        for lost in rec.get("earlier_attempts_lost") or []:
            done.append(f"{step.capitalize()}: a recording was discarded and taken again: {lost}.")
        if rec.get("dropped_rows") and not rec.get("passed"):
            done.append(f"{step.capitalize()} FAILED: its recording lost {rec['dropped_rows']} rows (the recorder's "
                        "ring was full); a record with gaps is never used.")
            todo.append("Commission when the controller PC is less busy, or give the daemon priority (Nice= in its "
                        f"systemd unit) or a longer runtime.record_buffer_s, then rerun from the {step} step.")
        elif rec.get("passed"):
            done.append(f"{step.capitalize()}: every row recorded ({rec.get('dropped_rows') or 0} dropped).")
    if ident is None:
        todo.append("No identification yet: run the excite and identify steps.")
    else:
        bad = [c for c in ident["checks"] if not c["passed"]]
        if bad:
            done.append("Identification FAILED: " + "; ".join(f"{c['name']} = {c['value']:.4g} (needs {c['limit']})"
                                                             for c in bad) + ". No payload file was written.")
            names = " ".join(c["name"] for c in bad)
            if "mass line" in names:
                todo.append("The daemon's payload file is not the payload on the table: load the right one "
                            "(avis ctl payload FILE) and rerun.")
            if "relative std" in names:
                todo.append("Too uncertain: excite longer (--periods-per-block) or harder (--level), on a quieter floor.")
            if "chi^2" in names:
                todo.append("The updated model does not explain the data: run avis diagnose on the excitation "
                            "recording to find the missing physics.")
        else:
            done.append("Identification passed its checks; updated payload written to "
                        f"{ident.get('written_config')}.")
    if design is not None:
        if design["passed"]:
            done.append(f"Controller {design['mode']} passes its checks on the identified model and on the measured FRFs.")
        else:
            done.append(f"Controller {design['mode']} FAILED: " + "; ".join(design["failures"] + [
                f"{c['name']} = {c['value']:.4g} (needs {c['limit']})" for c in design["on_data"]["checks"]
                if not c["passed"]]))
            todo.append("Do not run it: the plant differs from the model where the measured loop fails; run "
                        "avis diagnose on the excitation recording, or retune the controllers: section.")
    if verify is not None and verify.get("comparison") is None and verify.get("dropped_rows"):
        pass  # said above
    elif verify is not None and verify.get("comparison") is None:
        f = verify.get("fault") or {}
        done.append(f"Verification FAILED: the daemon left the active mode during the measurement (fault "
                    f"{f.get('code')}: {f.get('message')}); the table is passive.")
        todo.append("Clear the fault (avis ctl fault-reset), find its cause in the daemon's log, then rerun "
                    "avis commission --step swap,verify,report.")
    elif verify is not None:
        c = verify["comparison"]
        line = (f"Measured active peak {c['measured_peak_db']:+.2f} dB at {c['measured_peak_hz']:.2f} Hz against "
                f"{c['predicted_peak_db']:+.2f} dB at {c['predicted_peak_hz']:.2f} Hz predicted "
                f"({c['peak_difference_db']:+.2f} dB).")
        done.append(line if verify["passed"] else "Prediction FAILED: " + line)
        if not verify["passed"]:
            todo.append("The identified model does not predict the closed loop within 1 dB: measure longer "
                        "(--measure), check the floor sensors, run avis diagnose on both recordings.")
    elif design is not None and design["passed"]:
        todo.append("Not verified yet: run the swap and verify steps.")
    passed = bool(ident and not [c for c in ident["checks"] if not c["passed"]] and design and design["passed"]
                  and verify and verify["passed"] and not state.get("interrupted"))
    return passed, done, todo


def _fig_transmissibility(design: dict | None, verify: dict | None) -> str | None:
    if design is None and verify is None:
        return None
    fig, ax = plt.subplots(figsize=(8, 4.5))
    if verify is not None and "T_passive" in verify:
        ax.semilogx(verify["f_passive"], db(verify["T_passive"]), color="0.6", lw=1, label="passive, measured")
    if design is not None:
        ax.semilogx(design["f"], db(design["T_passive"]), "k--", lw=1, label="passive, identified model")
        ax.semilogx(design["f"], db(design["T"]), "C0", lw=2, label="active, predicted on identified model")
    if verify is not None:
        ax.semilogx(verify["f"], db(verify["T"]), "C3", lw=1, label="active, measured (floor motion)")
    ax.set_xlim(1.0, 200.0)
    ax.set_ylim(-60, 30)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("transmissibility 4 z_c / sum d_i [dB]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="lower left")
    ax.set_title("Transmissibility: predicted vs measured")
    return _png(fig)


def _fig_frf(ident: dict | None) -> str | None:
    if ident is None:
        return None
    f, ff = ident["f"], ident["f_fit"]
    sel = (f >= ff[0]) & (f <= ff[-1])
    fig, axes = plt.subplots(2, 2, figsize=(9, 6), sharex=True)
    for i, ax in enumerate(axes.ravel()):
        ax.semilogx(f[sel], db(ident["H"][sel, i, 0]), ".", ms=2, color="0.3", label="measured")
        ax.semilogx(ff, db(ident["H_before"][:, i, 0]), "C1", lw=1, label="before (payload file)")
        ax.semilogx(ff, db(ident["H_after"][:, i, 0]), "C0", lw=1.2, label="after (updated)")
        ax.set_title(f"u1 -> y{i + 1}", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        ax.set_ylabel("|H| [dB re 1 m/s^2/N]", fontsize=8)
    for ax in axes[1]:
        ax.set_xlabel("frequency [Hz]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Collocated accelerance, first actuator (cf. seed Fig. 12)")
    return _png(fig)


def _fig_return_difference(design: dict | None) -> str | None:
    if design is None or "sv_measured" not in design:
        return None
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.semilogx(design["f_data"], design["sv_measured"], ".", ms=2, color="C3", label="on the measured FRFs")
    ax.semilogx(design["f_data"], design["sv_model"], "C0", lw=1.2, label="on the identified model")
    ax.axhline(MIN_RETURN_DIFFERENCE, color="k", ls=":", label=f"limit {MIN_RETURN_DIFFERENCE:g}")
    ax.set_ylim(0, max(1.5, float(np.max(design["sv_model"])) * 1.05))
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("min sigma(I + L)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    ax.set_title("Robustness of the new controller: return difference at the plant input")
    return _png(fig)


def _num(v: Any, fmt: str) -> str:
    """A figure for the tables; JSON keeps inf (no crossing) as null."""
    return "no crossing" if v is None or not np.isfinite(v) else format(v, fmt)


def _table(rows: list[list[str]], head: list[str]) -> str:
    e = html.escape
    out = "<table><tr>" + "".join(f"<th>{e(h)}</th>" for h in head) + "</tr>"
    for r in rows:
        out += "<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>"
    return out + "</table>"


def write_report(state: dict[str, Any], work: str | Path, out_dir: str | Path) -> Path:
    """Write ``out_dir/index.html`` from the work folder; returns its path."""
    work, out = Path(work), Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    e = html.escape
    passed, done, todo = verdict(state)
    parts = [f"<h1>avis commission: {'PASSED' if passed else 'NOT PASSED'}</h1>",
             "<ul>" + "".join(f"<li>{e(d)}</li>" for d in done) + "</ul>"]
    if todo:
        parts.append("<h2>What to do next</h2><ul>" + "".join(f"<li>{e(t)}</li>" for t in todo) + "</ul>")
    ident = state.get("identify")
    if ident:
        rows = []
        for n, p in ident["parameters"].items():
            rows.append([n, f"{p['start']:.6g}", f"{p['updated']:.6g}", f"{p['std']:.2g}",
                         f"{100 * (p['updated'] - p['start']) / p['start']:+.2f} %"])
        parts += ["<h2>Parameters before and after</h2>",
                  _table(rows, ["parameter", "before (payload file)", "after", "std", "change"]),
                  f"<p>chi&sup2;/dof {ident['chi2']['before']:.3g} &rarr; {ident['chi2']['after']:.3g}; "
                  f"{e(ident['mass_line']['message'])}; {ident['frf']['lines']} lines.</p>"]
    design = state.get("design")
    if design and design.get("margins"):
        rows = [[str(i + 1), _num(m["gain_margin_db"], ".1f"), _num(m["phase_margin_deg"], ".0f"),
                 f"{pm:.0f}" if pm is not None and np.isfinite(pm) else "no gain crossing on the measured lines"]
                for i, (m, pm) in enumerate(zip(design["margins"], design["on_data"]["phase_margins_deg"]["measured"]))]
        parts += [f"<h2>Margins of {e(design['mode'])}</h2>",
                  _table(rows, ["loop", "gain margin, model [dB]", "phase margin, model [deg]",
                                "phase margin, measured plant [deg]"])]
    verify = state.get("verify")
    if verify and verify.get("comparison"):
        c = verify["comparison"]
        parts += ["<h2>Transmissibility: predicted vs measured</h2>",
                  f"<p>Peak {c['measured_peak_db']:+.2f} dB measured, {c['predicted_peak_db']:+.2f} dB predicted: "
                  f"{c['peak_difference_db']:+.2f} dB apart. Over the {c['lines']} coherent lines in "
                  f"{c['band_hz'][0]:g}-{c['band_hz'][1]:g} Hz the curves differ by {c['rms_difference_db']:.2f} dB rms, "
                  f"{c['max_difference_db']:.2f} dB at most ({verify['seconds']:.0f} s of floor motion).</p>"]
    figs = [("Transmissibility", _fig_transmissibility(_load(work, "design.npz"), _load(work, "verify.npz"))),
            ("FRFs before and after updating", _fig_frf(_load(work, "identify.npz"))),
            ("Return difference", _fig_return_difference(_load(work, "design.npz")))]
    for cap, b64 in figs:
        if b64:
            parts.append(f'<figure><img alt="{e(cap)}" style="max-width:100%" src="data:image/png;base64,{b64}">'
                         f"<figcaption>{e(cap)}</figcaption></figure>")
    style = ("body{font-family:sans-serif;max-width:60em;margin:2em auto}table{border-collapse:collapse}"
             "td,th{border:1px solid #ccc;padding:0.2em 0.6em;text-align:right}")
    text = (f"<!doctype html><html><head><meta charset='utf-8'><title>avis commission</title><style>{style}</style>"
            f"</head><body>{''.join(parts)}</body></html>\n")
    path = out / "index.html"
    tmp = out / ".index.html.tmp"
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)
    return path
