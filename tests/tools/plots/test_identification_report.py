"""Tests of avis.tools.plots.identification_report: every plot is written and the report links them."""
from __future__ import annotations

import numpy as np
import pytest

from avis.plant import SEED_PRE_UPDATE, SEED_UPDATED, transmissibility
from avis.tools.plots import identification_report as rep
from avis.tools.plots.document import Report, Table, write_html, write_markdown
from avis.tools.identification.frf import FrfEstimate
from avis.tools.identification.updating import table_frf


@pytest.fixture(scope="module")
def frf():
    f = np.geomspace(2.0, 80.0, 120)
    H = table_frf(SEED_PRE_UPDATE, f, sample_rate_hz=2000.0)
    rng = np.random.default_rng(0)
    std = 0.02 * np.abs(H)
    noisy = H + std / np.sqrt(2) * (rng.standard_normal(H.shape) + 1j * rng.standard_normal(H.shape))
    return FrfEstimate(freqs_hz=f, H=noisy, coherence=np.full(H.shape, 0.24), multiple_coherence=np.full((f.size, 4), 0.97),
                       n_averages=12.0, H_std=std, sample_rate_hz=2000.0, n_inputs_rank=4)


def test_all_plots_are_written(tmp_path, frf):
    models = {"nominal": table_frf(SEED_UPDATED, frf.freqs_hz, sample_rate_hz=2000.0),
              "updated": table_frf(SEED_PRE_UPDATE, frf.freqs_hz, sample_rate_hz=2000.0)}
    paths = [
        rep.plot_fig12(frf, models, tmp_path / "fig12.png"),
        rep.plot_frf_grid(frf, models, tmp_path / "mag.png", "magnitude"),
        rep.plot_frf_grid(frf, models, tmp_path / "phase.png", "phase"),
        rep.plot_coherence(frf, tmp_path / "coh.png"),
        rep.plot_misfit(np.full((4, 4), 0.5), np.full((4, 4), 0.05), tmp_path / "misfit.png", frf.input_names,
                        frf.output_names),
    ]
    T = FrfEstimate(freqs_hz=frf.freqs_hz, H=transmissibility(SEED_PRE_UPDATE, frf.freqs_hz)[:, None, None],
                    coherence=np.ones((frf.freqs_hz.size, 1, 1)), multiple_coherence=np.ones((frf.freqs_hz.size, 1)),
                    n_averages=12.0, H_std=np.full((frf.freqs_hz.size, 1, 1), 0.01), input_names=("b_mean",),
                    output_names=("z_c",))
    paths.append(rep.plot_measured_transmissibility(T, {"model": transmissibility(SEED_PRE_UPDATE, frf.freqs_hz)},
                                                    tmp_path / "T.png"))
    for p in paths:
        assert p.stat().st_size > 10_000, p  # a real figure, not an empty canvas
    report = Report("report", "the verdict", paragraphs=("context",), tables=(Table("t", ("a", "b"), [("1", "<2>")]),),
                    figures=[(paths[0], "Fig")])
    page = write_html(tmp_path / "index.html", report).read_text()
    assert page.index("the verdict") < page.index("<table") < page.index("<img")
    assert "data:image/png;base64," in page and "&lt;2&gt;" in page and 'src="' + str(paths[0]) not in page
    md = write_markdown(tmp_path / "index.md", report).read_text()
    assert f"![Fig]({paths[0].name})" in md and "| 1 | <2> |" in md


def test_phase_of_measurement_follows_the_model_branch(frf):
    """Measured phase is drawn as model phase + angle(H / H_model): no 360 deg jumps where
    the measurement agrees with the model."""
    model = table_frf(SEED_PRE_UPDATE, frf.freqs_hz, sample_rate_hz=2000.0)
    ph, mph = rep._phases(frf.H[:, 0, 0], {"updated": model[:, 0, 0]})
    assert np.max(np.abs(ph - mph["updated"])) < 20.0
    assert np.max(np.abs(np.diff(mph["updated"]))) < 90.0
