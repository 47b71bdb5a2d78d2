"""The rig diagnosis report: one self-contained ``index.html`` (verdict first, then tables, the
plots inline; :mod:`avis.tools.plots.document`), or ``index.md`` on request, and its PNG plots.

* ``time_domain.png`` -- the fit judged in time: on the held-out part of the record, the
  measured output against the final model's simulation (a zoom), the simulation error of the
  nominal, the updated linear and the final model over the whole held-out part, and the error
  spectra against the noise floor;
* ``bla.png`` -- for a repeating input: the best linear approximation with its noise level and
  the output at the non-excited lines (the nonlinear distortion), beside the linear models.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import scipy.signal  # noqa: E402

from avis.tools.plots.document import Report, Table, write_html, write_markdown  # noqa: E402

COLOURS = {"measured": "0.15", "nominal": "tab:red", "updated_linear": "tab:orange", "final": "tab:blue"}
LABELS = {"nominal": "nominal", "updated_linear": "updated linear", "final": "final"}


def plot_time_domain(diag, path: Path) -> Path:
    """Held-out simulation: zoom on measured vs final, errors of the three models, error spectra."""
    doc, fs = diag.json, diag.sample_rate_hz
    t, meas = diag.t, diag.measured - diag.measured.mean()
    fig, ax = plt.subplots(3, 1, figsize=(10, 10.5))
    # A zoom of 40 resonance periods (or 2 s) in the middle of the held-out part.
    fn = max(diag.models["updated_linear"].natural_frequency_hz, 1e-3)
    span = int(min(t.size // 2, max(20, 40 / fn * fs)))
    mid = t.size // 2
    z = slice(mid, mid + span)
    final_sim = meas - diag.errors["final"].error
    ax[0].plot(t[z], meas[z], color=COLOURS["measured"], lw=1.6, label="measured")
    ax[0].plot(t[z], final_sim[z], color=COLOURS["final"], lw=1.0, ls="--", label="final model, simulated")
    lin_sim = meas - diag.errors["updated_linear"].error
    ax[0].plot(t[z], lin_sim[z], color=COLOURS["updated_linear"], lw=0.8, alpha=0.8, label="updated linear, simulated")
    ax[0].set_title("held-out output (zoom): measured and simulated from the recorded input")
    ax[0].set_xlabel("time [s]")
    ax[0].set_ylabel(f"output [{_unit(doc)}]")
    ax[0].legend(loc="upper right", fontsize=8)
    # Running rms over 0.5 s windows on a log scale: the three errors differ by orders of magnitude.
    w = max(4, int(0.5 * fs))
    nw = t.size // w
    tw = t[: nw * w].reshape(nw, w).mean(axis=1)
    for name in ("nominal", "updated_linear", "final"):
        e = diag.errors[name]
        rms = np.sqrt(np.mean(e.error[: nw * w].reshape(nw, w) ** 2, axis=1))
        ax[1].semilogy(tw, rms, color=COLOURS[name], lw=1.2,
                       label=f"{LABELS[name]}: rms {e.rms:.3g}, NRMSE {100 * e.nrmse:.2f} %")
    floor = doc["residual"]["noise_floor"] * float(np.std(meas))
    ax[1].axhline(floor, color="0.5", ls=":", label=f"noise floor ({100 * doc['residual']['noise_floor']:.2f} %)")
    ax[1].set_title(f"simulation error on the held-out part ({t[0]:.1f}-{t[-1]:.1f} s, not used for any fit), "
                    "rms per 0.5 s")
    ax[1].set_xlabel("time [s]")
    ax[1].set_ylabel(f"rms of measured - simulated [{_unit(doc)}]")
    ax[1].legend(loc="upper right", fontsize=8)
    nper = min(2048, t.size // 4)
    for name in ("nominal", "updated_linear", "final"):
        f, P = scipy.signal.welch(diag.errors[name].error, fs, nperseg=nper)
        ax[2].semilogy(f, np.sqrt(P), color=COLOURS[name], lw=1.0, label=LABELS[name])
    f, Py = scipy.signal.welch(meas, fs, nperseg=nper)
    ax[2].semilogy(f, np.sqrt(Py), color=COLOURS["measured"], lw=0.8, alpha=0.6, label="measured output")
    ax[2].axhline(floor / np.sqrt(fs / 2), color="0.5", ls=":", label="noise floor (white, same rms)")
    ax[2].set_title("spectrum of the simulation error")
    ax[2].set_xlabel("frequency [Hz]")
    ax[2].set_ylabel(f"amplitude spectral density [{_unit(doc)}/sqrt(Hz)]")
    ax[2].legend(loc="upper right", fontsize=8)
    for a in ax:
        a.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_bla(diag, path: Path) -> Path:
    """BLA, noise level and non-excited lines, with the nominal and updated linear FRFs."""
    b = diag.bla
    P = b.part.period_samples
    fig, ax = plt.subplots(figsize=(10, 5.5))
    exc = b.excited
    scale = np.median(np.abs(b.output_level[exc]) / np.abs(b.G))  # |U| per excited line
    ax.semilogy(b.freqs_hz, np.abs(b.G), ".", color="0.1", ms=4, label="BLA |G| at excited lines")
    ax.semilogy(b.freqs_hz, b.G_std, ".", color="0.6", ms=3, label="noise level of G")
    k = np.arange(1, exc.size + 1)
    top = k[exc].max()
    for mask, colour, label in (((~exc) & (k <= top) & (k % 2 == 0), "tab:green", "even non-excited lines"),
                                ((~exc) & (k <= top) & (k % 2 == 1), "tab:purple", "odd non-excited lines"),
                                ((~exc) & (k > top), "tab:red", "lines above the band")):
        if mask.any():
            ax.semilogy(b.line_freqs_hz[mask], b.output_level[mask] / scale, "x", color=colour, ms=3,
                        label=f"output at {label} (per input line amplitude)")
    f = b.line_freqs_hz
    for name in ("nominal", "updated_linear"):
        ax.semilogy(f, np.abs(diag.models[name].frf(f)), color=COLOURS[name], lw=1, label=f"{LABELS[name]} model")
    ax.set_title(f"best linear approximation from {b.n_periods} periods of {P} samples "
                 f"({b.part.start / diag.sample_rate_hz:.1f}-{b.part.stop / diag.sample_rate_hz:.1f} s)")
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("output / input [-]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _unit(doc: dict) -> str:
    return (doc.get("channel", {}).get("units") or {}).get(doc.get("channel", {}).get("output"), "recorded units")


def report_document(doc: dict, figures: list[tuple[Path, str]]) -> Report:
    """The rig diagnosis document as a :class:`~avis.tools.plots.document.Report`: verdict,
    context, parameters, findings, held-out errors, then the figures ``(png, caption)``."""
    title = f"Rig diagnosis: {doc['rig']}"
    if doc.get("rig_kind") == "stage":
        return _stage_report(doc, title, figures)
    if "time_domain" not in doc:  # an FRF-based rig diagnosis (tools/diagnosis/rig_frf.py)
        rows = [(k, f"{v['nominal']:.6g}", f"{v['updated']:.6g}", f"{v['std']:.2g}") for k, v in doc["parameters"].items()]
        return Report(title=title, verdict=doc["verdict"], ok=not doc.get("unexplained"),
                      tables=(Table("Parameters", ("parameter", "nominal", "updated", "std"), rows),),
                      figures=tuple(figures))
    r, td = doc["residual"], doc["time_domain"]
    paragraphs = [f"Recording {doc['recording']}, rig file {doc['config']}.",
                  f"Held out: {td['held_out_s'][0]:.1f}-{td['held_out_s'][1]:.1f} s; noise floor "
                  f"{100 * r['noise_floor']:.2f} % ({r['noise_floor_method']})."]
    paragraphs += [f"Unexplained: {u['band_hz']} Hz, {u['ratio_to_noise']:.1f} x noise. {u['evidence']}"
                   for u in doc["unexplained"]]
    params = Table("Parameters (updated linear, and inside the final model)",
                   ("parameter", "nominal", "updated linear", "std", "final model", "std"),
                   [(k, f"{v['nominal']:.6g}", f"{v['updated']:.6g}", f"{v['std']:.2g}", f"{v['final']:.6g}",
                     f"{v['final_std']:.2g}") for k, v in doc["parameters"].items()])
    finds = [(f["effect"], key, f"{pv['value']:.5g}", f"{pv['std']:.2g}", f"{100 * f['residual_before']:.2f} %",
              f"{100 * f['residual_after']:.2f} %") for f in doc["findings"] for key, pv in f["parameters"].items()]
    findings = (Table("Findings", ("effect", "parameter", "value", "std", "NRMSE before", "after"), finds) if finds
                else Table("Findings", ("result",), [("None.",)]))
    from avis.tools.diagnosis.rig_model import with_unit

    v = doc.get("validation")
    cols = ("model", "held-out rms", "NRMSE") + (("validation rms", "NRMSE") if v else ())
    errors = Table("Simulation error (held-out part" + (f"; validation on {v['recording']})" if v else ")"), cols,
                   [(LABELS[n], with_unit(td[n]["rms"], td.get("unit", "")), f"{100 * td[n]['nrmse']:.2f} %")
                    + ((with_unit(v[n]["rms"], v["unit"]), f"{100 * v[n]['nrmse']:.2f} %") if v else ())
                    for n in ("nominal", "updated_linear", "final")])
    paragraphs += [f"{f['effect']}: {f['reading']}." for f in doc["findings"] if f.get("reading")]
    return Report(title=title, verdict=doc["verdict"], ok=not doc["unexplained"],
                  paragraphs=tuple(paragraphs), tables=(params, findings, errors), figures=tuple(figures))


def _stage_report(doc: dict, title: str, figures: list[tuple[Path, str]]) -> Report:
    """A stage's diagnosis (tools/diagnosis/stage.py): parameters, findings, held-out force and position errors."""
    held, pos = doc["held_out"], doc["held_out"]["position"]
    params = Table("Parameters (updated linear, and inside the final model)",
                   ("parameter", "nominal", "updated linear", "std", "final model", "std"),
                   [(k, f"{v['nominal']:.6g}", f"{v['updated']:.6g}", f"{v['std']:.2g}", f"{v['final']:.6g}",
                     f"{v['final_std']:.2g}") for k, v in doc["parameters"].items()])
    finds = [(f["effect"], key, f"{pv['value']:.5g}", f"{pv['std']:.2g}" if "std" in pv else "")
             for f in doc["findings"] for key, pv in f["parameters"].items()]
    findings = (Table("Findings", ("effect", "parameter", "value", "std"), finds) if finds
                else Table("Findings", ("result",), [("None.",)]))
    cols = ("model", "force error rms", "of the rms force") + (("position error rms", "of the servo error")
                                                               if pos else ())
    unit = held.get("force_unit", "")
    errors = Table(f"Held-out errors ({held['held_out_s'][0]:.1f}-{held['held_out_s'][1]:.1f} s)", cols,
                   [(LABELS[n], f"{held['force'][n]['rms']:.4g} {unit}".strip(), f"{100 * held['force'][n]['nrmse']:.2f} %")
                    + ((f"{1e6 * pos[n]['rms_m']:.4g} um", f"{100 * pos[n]['nrmse']:.1f} %") if pos else ())
                    for n in ("nominal", "updated_linear", "final")])
    paragraphs = (f"Recording {doc['recording']}, rig file {doc['config']}. Fit: {doc['fit_method']}.",
                  doc["residual"]["metric"] + ".") + tuple(f"{f['effect']}: {f['reading']}." for f in doc["findings"])
    return Report(title=title, verdict=doc["verdict"], ok=True, paragraphs=paragraphs,
                  tables=(params, findings, errors), figures=tuple(figures))


def write_rig_report(diag, out_dir: str | Path, fmt: str = "html") -> Path:
    """Write the report into ``out_dir``: ``index.html`` (self-contained, images inline) or, with
    ``fmt="md"``, ``index.md``; the PNGs beside it either way. Returns the index path."""
    if fmt not in ("html", "md"):
        raise ValueError(f"report format must be html or md, got {fmt!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures = []
    if diag.errors:
        figures.append((plot_time_domain(diag, out / "time_domain.png"),
                        "Held-out output: measured against the models' simulations, their errors and error spectra"))
    if diag.bla is not None:
        figures.append((plot_bla(diag, out / "bla.png"),
                        "Best linear approximation with its noise level and the distortion at non-excited lines"))
    report = report_document(diag.json, figures)
    return write_html(out / "index.html", report) if fmt == "html" else write_markdown(out / "index.md", report)
