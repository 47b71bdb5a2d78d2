"""The diagnosis and rig reports are one self-contained HTML file (or Markdown on request):
nothing referenced outside the file, the verdict before any table or figure."""
from __future__ import annotations

import re

import pytest

from avis.config import load_payload, load_rig
from avis.tools.diagnosis.concealed import generate
from avis.tools.diagnosis.diagnose import diagnose, diagnose_rig
from avis.tools.identification import excitation as ex
from avis.tools.plots.diagnosis_report import write_report
from avis.tools.plots.rig_report import write_rig_report
from tests.tools.rig_data import FS, simulate_rig, write_rig_file, write_rig_recording


def _external_references(page: str) -> list[str]:
    """Every src/href in the page that is not an inline data: URI or an in-page anchor."""
    refs = re.findall(r"""(?:src|href)\s*=\s*["']([^"']*)["']""", page, flags=re.I)
    refs += re.findall(r"url\(([^)]*)\)", page, flags=re.I)
    return [r for r in refs if not (r.startswith("data:") or r.startswith("#"))]


def _check_html(page: str, verdict: str, n_figures: int) -> None:
    assert _external_references(page) == []
    assert "http://" not in page and "https://" not in page and "<script" not in page.lower()
    # Verdict first: before the first table and the first figure.
    v = page.index('class="verdict')
    assert v < page.index("<table") and v < page.index("<img")
    assert page.count('src="data:image/png;base64,') == n_figures
    import html

    assert html.escape(verdict) in page


@pytest.fixture(scope="module")
def diagnosis(tmp_path_factory):
    cfg = load_payload()
    g = generate("plate_flex", tmp_path_factory.mktemp("rep"), seed=2, cfg=cfg)
    return diagnose(g.path, cfg.table)


def test_diagnosis_report_is_one_self_contained_html_verdict_first(diagnosis, tmp_path):
    index = write_report(diagnosis, tmp_path / "rep")
    assert index.name == "index.html"
    page = index.read_text(encoding="utf-8")
    pngs = sorted(p.name for p in index.parent.glob("*.png"))
    assert "finding_1_plate_flex.png" in pngs and len(pngs) >= 4
    _check_html(page, diagnosis.json["verdict"], len(pngs))
    # The findings table names the effect and its parameters with their uncertainty.
    assert "plate_flex" in page and "\u00b1" in page
    # Readable with the folder gone: the page alone carries the figures.
    moved = tmp_path / "alone.html"
    moved.write_text(page, encoding="utf-8")
    assert _external_references(moved.read_text(encoding="utf-8")) == []


def test_diagnosis_report_in_markdown_on_request(diagnosis, tmp_path):
    index = write_report(diagnosis, tmp_path / "rep", "md")
    assert index.name == "index.md" and not (index.parent / "index.html").exists()
    md = index.read_text(encoding="utf-8")
    assert md.index(diagnosis.json["verdict"]) < md.index("|") < md.index("![")
    for link in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md):
        assert (index.parent / link).stat().st_size > 10_000  # every image it links is beside it
    with pytest.raises(ValueError, match="html or md"):
        write_report(diagnosis, tmp_path / "x", "pdf")


def test_rig_report_html_and_markdown(tmp_path):
    rig = load_rig(write_rig_file(tmp_path / "rig.yaml"))
    u = 0.01 * ex.multisine(1000, 8, FS, (0.5, 60.0), seed=1).signal
    rec = write_rig_recording(tmp_path / "r.csv", u, simulate_rig(u, k3=3e5), noise=1e-4, seed=5)
    diag = diagnose_rig(rec, rig)
    index = write_rig_report(diag, tmp_path / "rep")
    assert index.name == "index.html"
    pngs = sorted(p.name for p in index.parent.glob("*.png"))
    assert pngs == ["bla.png", "time_domain.png"]
    _check_html(index.read_text(encoding="utf-8"), diag.json["verdict"], 2)
    md = write_rig_report(diag, tmp_path / "md", "md").read_text(encoding="utf-8")
    assert md.index(diag.json["verdict"]) < md.index("![") and "(time_domain.png)" in md


def test_a_table_cell_that_is_a_number_renders(tmp_path):
    """A channel number in a findings row crashed the whole HTML report (html.escape of an int)."""
    from avis.tools.plots.document import Report, Table, render_html, write_markdown

    rep = Report("t", "v", True, (), (Table("x", ("a", "b"), [(2, "<b>")]),))
    assert "<td>2</td><td>&lt;b&gt;</td>" in render_html(rep)
    assert "| 2 | <b> |" in write_markdown(tmp_path / "r.md", rep).read_text()
