"""The diagnosis report: one self-contained index.html (verdict first, then tables, then plots
inline; :mod:`avis.tools.plots.document`), or index.md on request, with the PNGs beside it.

The plots (PNG, matplotlib Agg) are the proof the contract asks for:

* ``frf_fit.png`` -- measured vs nominal vs parameter-updated vs final model FRFs, magnitude
  and phase, as the seed's Fig. 12 (a driving-point FRF, a cross FRF and the twist response);
* ``residual_bands.png`` -- residual power over the noise floor per band and model stage;
* ``residual_combinations.png`` -- the same per sensor combination (heave, pitch, roll, twist)
  against frequency, after updating and final;
* ``finding_<n>_<effect>.png`` -- for each finding, the residual before and after it in the
  combination where it helps most, and per excitation level.
"""
from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from avis.tools.diagnosis.effects import FIT_MODELS
from avis.tools.diagnosis.localise import COMBINATIONS, localise
from avis.tools.plots.document import Report, Table, write_html, write_markdown

COLOURS = {"measured": "0.15", "nominal": "tab:red", "updated": "tab:orange", "final": "tab:blue"}


def _octave_smooth(f: np.ndarray, v: np.ndarray, fraction: float = 6.0) -> np.ndarray:
    """Average over 1/fraction octave around each line (keeps the plot readable, not the fit)."""
    out = np.empty_like(v)
    lo, hi = f * 2 ** (-0.5 / fraction), f * 2 ** (0.5 / fraction)
    c = np.concatenate([[0.0], np.cumsum(v)])
    i0, i1 = np.searchsorted(f, lo), np.searchsorted(f, hi, side="right")
    out[:] = (c[i1] - c[i0]) / np.maximum(i1 - i0, 1)
    return out


def plot_frf_fit(diag, path: Path) -> Path:
    """Seed Fig. 12 style: magnitude and phase of y1/u1, y3/u1 and the twist response to u1."""
    prob = diag.problem
    d = prob.data
    f = d.freqs_hz
    lev = d.n_levels - 1  # the highest level: best signal to noise
    models = {"nominal": diag.nominal_H, "updated": prob.model(diag.updated.base, diag.updated.effects),
              "final": prob.model(diag.final.base, diag.final.effects)}
    w = prob.geometry.w  # the twist row of diag_localise.combination_matrix

    def pick(H: np.ndarray, k: int) -> np.ndarray:
        Hl = H[min(lev, H.shape[0] - 1)] if H.ndim == 4 else H
        return [Hl[:, 0, 0], Hl[:, 2, 0], np.einsum("i,fi->f", w, Hl[:, :, 0])][k]

    titles = ["y1 / u1 (driving point)", "y3 / u1 (across the plate)", "twist (y1-y2+y3-y4)/2 / u1"]
    fig, axes = plt.subplots(2, 3, figsize=(14, 7), dpi=100, sharex=True)
    for k in range(3):
        meas = pick(d.H_level, k)
        ax_m, ax_p = axes[0, k], axes[1, k]
        ax_m.loglog(f, np.abs(meas), color=COLOURS["measured"], lw=2.2, label="measured (H1, top level)")
        ax_p.semilogx(f, np.degrees(np.angle(meas)), color=COLOURS["measured"], lw=2.2)
        for name, H in models.items():
            h = pick(H, k).copy()
            # A rigid model has no twist: round-off there is not a curve worth drawing.
            h[np.abs(h) < 1e-9 * np.abs(meas).max()] = np.nan
            ls = {"nominal": ":", "updated": "--", "final": "-"}[name]
            ax_m.loglog(f, np.abs(h), color=COLOURS[name], lw=1.3, ls=ls, label=f"{name} model")
            ax_p.semilogx(f, np.degrees(np.angle(h)), color=COLOURS[name], lw=1.3, ls=ls)
        ax_m.set_title(titles[k])
        ax_m.grid(True, which="both", alpha=0.3)
        ax_p.grid(True, which="both", alpha=0.3)
        ax_p.set_xlabel("frequency [Hz]")
        ax_p.set_ylim(-190, 190)
    axes[0, 0].set_ylabel("|H| [m/s^2 / N]")
    axes[1, 0].set_ylabel("phase [deg]")
    axes[0, 0].legend(fontsize=8, loc="lower right")
    fig.suptitle("Measured and model FRFs (seed Fig. 12 style)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_residual_bands(diag, path: Path) -> Path:
    """Residual power / noise per band, for the nominal, updated and final models."""
    locs = {"nominal": diag.loc_nominal, "updated": diag.loc_updated, "final": diag.loc_final}
    bands = diag.loc_final.bands_hz
    x = np.arange(len(bands))
    fig, ax = plt.subplots(figsize=(10, 4.5), dpi=100)
    for i, (name, loc) in enumerate(locs.items()):
        ax.bar(x + (i - 1) * 0.27, loc.combination_band.mean(axis=0), width=0.27, color=COLOURS[name], label=name)
    ax.axhline(1.0, color="k", lw=1.2, ls="--", label="noise floor")
    ax.set_yscale("log")
    ax.set_xticks(x)
    f = diag.loc_final.freqs_hz
    ax.set_xticklabels([f"{max(lo, f[0]):g}-{min(hi, f[-1]):g}" for lo, hi in bands])
    ax.set_xlabel("band [Hz]")
    ax.set_ylabel("residual power / noise power")
    ax.set_title("Residual against the noise floor by band (mean over heave, pitch, roll, twist)")
    ax.grid(True, axis="y", which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_residual_combinations(diag, path: Path) -> Path:
    """Residual power / noise against frequency per sensor combination, updated vs final."""
    f = diag.loc_final.freqs_hz
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), dpi=100, sharex=True)
    for c, ax in enumerate(axes.ravel()):
        for name, loc in (("updated", diag.loc_updated), ("final", diag.loc_final)):
            ax.loglog(f, _octave_smooth(f, loc.combination_lines[c]), color=COLOURS[name], lw=1.5,
                      label=f"after {'parameter updating' if name == 'updated' else 'named physics'}")
        ax.axhline(1.0, color="k", lw=1.0, ls="--", label="noise floor")
        ax.set_title(COMBINATIONS[c])
        ax.grid(True, which="both", alpha=0.3)
        ax.set_ylabel("residual / noise (power)")
    for ax in axes[1]:
        ax.set_xlabel("frequency [Hz]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Residual by sensor combination (1/6-octave averages)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_finding(diag, k: int, path: Path) -> Path:
    """Before/after one finding: residual in its strongest combination, and per level."""
    prob = diag.problem
    before = diag.updated if k == 0 else diag.steps[k - 1]
    after = diag.steps[k]
    lb = localise(prob, prob.model(before.base, before.effects))
    la = localise(prob, prob.model(after.base, after.effects))
    gain = lb.combination_band - la.combination_band
    c = int(np.unravel_index(np.argmax(gain), gain.shape)[0])
    f = lb.freqs_hz
    name, ch = after.candidate.effects[-1]
    label = name if ch is None else f"{name} on channel {ch}"
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5), dpi=100, gridspec_kw={"width_ratios": [2.2, 1]})
    ax1.loglog(f, _octave_smooth(f, lb.combination_lines[c]), color=COLOURS["updated"], lw=1.5, label="before")
    ax1.loglog(f, _octave_smooth(f, la.combination_lines[c]), color=COLOURS["final"], lw=1.5, label="after")
    ax1.axhline(1.0, color="k", lw=1.0, ls="--", label="noise floor")
    ax1.set_xlabel("frequency [Hz]")
    ax1.set_ylabel("residual / noise (power)")
    ax1.set_title(f"{COMBINATIONS[c]} combination, before/after {label}")
    ax1.grid(True, which="both", alpha=0.3)
    ax1.legend()
    x = np.arange(lb.level_ratio.size)
    ax2.bar(x - 0.2, lb.level_ratio, 0.4, color=COLOURS["updated"], label="before")
    ax2.bar(x + 0.2, la.level_ratio, 0.4, color=COLOURS["final"], label="after")
    ax2.axhline(1.0, color="k", lw=1.0, ls="--")
    ax2.set_xticks(x)
    ax2.set_xticklabels([f"level {i + 1}\n{s.force_rms_N:.2g} N rms" for i, s in enumerate(prob.data.segments)])
    ax2.set_yscale("log")
    ax2.set_title("by excitation level")
    ax2.grid(True, axis="y", which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _fmt(v: float) -> str:
    return "-" if v is None or not np.isfinite(v) else f"{v:.5g}"


def report_document(doc: dict, figures: list[tuple[Path, str]]) -> Report:
    """The avis-diagnosis/1 document as a :class:`~avis.tools.plots.document.Report`: verdict,
    context, residual, findings, parameters, mismatch, then the figures ``(png, caption)``."""
    r = doc["residual"]
    nf = r["noise_floor"]
    frf = doc.get("frf", {})
    paragraphs = [f"Recording {doc['recording']}" + (f"; payload {doc['payload']}" if doc.get("payload") else "")
                  + (f" ({doc['config']})" if doc.get("config") else "") + "."]
    if frf:
        paragraphs.append(f"FRFs: {frf['lines']} lines of {frf['resolution_hz']:g} Hz over {frf['band_hz'][0]:g}-"
                          f"{frf['band_hz'][1]:g} Hz, {frf['averages_per_half']:.1f} effective averages per time half; "
                          f"{len(doc.get('levels', []))} excitation level(s).")
    paragraphs += [f"Unexplained: {u['where']}, {u['band_hz'][0]:g}-{u['band_hz'][1]:g} Hz, "
                   f"{u['ratio_to_noise']:.2f} x the noise floor. {u['evidence']}" for u in doc.get("unexplained", [])]
    residual = Table("Residual", ("nominal", "parameters updated", "final", "noise floor"),
                     [(f"{_fmt(r['nominal'])} ({r['nominal'] / nf:.2f} x)",
                       f"{_fmt(r['parameters_updated'])} ({r['parameters_updated'] / nf:.2f} x)",
                       f"{_fmt(r['final'])} ({r['final'] / nf:.2f} x)", _fmt(nf))], note=r["metric"])
    finds = []
    for i, fnd in enumerate(doc["findings"], 1):
        pars = ", ".join(f"{k} = {_fmt(p['value'])} \u00b1 {_fmt(p['std'])}" for k, p in fnd["parameters"].items())
        alike = ", ".join(a["effect"] for a in fnd["indistinguishable_from"]) or "none"
        finds.append((str(i), fnd["effect"], fnd["channel"] or "-", pars,
                      f"{fnd['residual_before'] / nf:.2f} \u2192 {fnd['residual_after'] / nf:.2f}", alike, fnd["evidence"]))
    findings = (Table("Findings (named physics)", ("#", "effect", "channel", "parameters",
                                                   "residual / noise before \u2192 after", "indistinguishable from",
                                                   "evidence"), finds) if finds
                else Table("Findings (named physics)", ("result",), [("No effect found: nothing left out.",)]))
    params = Table("Parameters (layer 1: updating)", ("parameter", "nominal", "updated", "std", "fitted"),
                   [(k, _fmt(v["nominal"]), _fmt(v["updated"]), _fmt(v["std"]), "yes" if v.get("fitted") else "no")
                    for k, v in doc["parameters"].items()])
    mism = [(m["where"], f"{m['band_hz'][0]:g}-{m['band_hz'][1]:g}", f"{m['share']:.2f}", f"{m['ratio_to_noise']:.2f}")
            for m in doc["mismatch"]]
    mismatch = (Table("Where the mismatch was after parameter updating",
                      ("where", "band [Hz]", "share of excess", "residual/noise (power)"), mism) if mism
                else Table("Where the mismatch was after parameter updating", ("result",),
                           [("After parameter updating no combination or band exceeds the noise floor by 30 %.",)]))
    return Report(title=f"Diagnosis of {Path(doc['recording']).name}", verdict=doc["verdict"],
                  ok=bool(doc.get("explains_data", True)), paragraphs=tuple(paragraphs),
                  tables=(residual, findings, params, mismatch), figures=tuple(figures))


def write_report(diag, out_dir: str | Path, fmt: str = "html") -> Path:
    """Write the report directory (replacing it); returns the path of its index.

    ``fmt``: ``html``, one self-contained ``index.html`` (images inline, the PNGs also beside
    it), or ``md``, ``index.md`` referencing the PNGs (:mod:`avis.tools.plots.document`).
    Written into a temporary sibling first and moved into place, so a failure leaves no
    half-written report.
    """
    if fmt not in ("html", "md"):
        raise ValueError(f"report format must be html or md, got {fmt!r}")
    out = Path(out_dir)
    parent = out.resolve().parent
    parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}-", dir=parent))
    try:
        figures = [("frf_fit.png", "Measured vs nominal, parameter-updated and final model FRFs (magnitude, phase)"),
                   ("residual_bands.png", "Residual power over the noise floor by band and model stage"),
                   ("residual_combinations.png", "Residual by sensor combination after updating and after named physics")]
        plot_frf_fit(diag, tmp / figures[0][0])
        plot_residual_bands(diag, tmp / figures[1][0])
        plot_residual_combinations(diag, tmp / figures[2][0])
        for k, fnd in enumerate(diag.json["findings"]):
            step = diag.finding_steps[k] if k < len(diag.finding_steps) else k
            if step is None:  # a measurement-chain finding: no physics step to plot before/after
                continue
            name = f"finding_{k + 1}_{fnd['effect']}.png"
            plot_finding(diag, step, tmp / name)
            ch = f" on channel {fnd['channel']}" if fnd["channel"] else ""
            figures.append((name, f"Finding {k + 1}: {fnd['effect']}{ch}, residual before and after "
                                  f"({FIT_MODELS[fnd.get('catalogue', fnd['effect'])].signature})"))
        report = report_document(diag.json, [(tmp / name, caption) for name, caption in figures])
        index = (write_html(tmp / "index.html", report) if fmt == "html"
                 else write_markdown(tmp / "index.md", report)).name
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out / index
