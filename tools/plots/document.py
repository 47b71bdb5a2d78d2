"""One report format for every tool: a self-contained HTML file, verdict first, images inline.

A report is mailed, attached to a lab log or opened years later from an archive, so it is one
file that needs nothing beside it (each PNG is embedded as a ``data:`` URI) and reads offline in
any browser. The PNG files are written beside it too, for slides. Markdown is available on
request (:func:`write_markdown`), with the PNGs as sibling files.
"""
from __future__ import annotations

import base64
import html
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

_STYLE = """body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;line-height:1.45;color:#1b1b1b}
h1{font-size:1.6em}h2{margin-top:1.6em;border-bottom:1px solid #ddd}
table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:4px 8px;text-align:left}
th{background:#f3f3f3}.verdict{font-size:1.15em;background:#eef4ff;padding:1em;border-left:5px solid #3366cc}
.verdict.bad{background:#fff1ee;border-left-color:#cc4422}figure{margin:1.5em 0}img{max-width:100%}
figcaption{color:#444;font-size:.95em}"""


@dataclass(frozen=True)
class Table:
    """A titled table: header cells and rows of cells (plain text, escaped on output)."""

    title: str
    header: Sequence[str]
    rows: Sequence[Sequence[object]]  # any cell is rendered as str(cell), escaped
    note: str = ""


@dataclass(frozen=True)
class Report:
    """What a report says, in reading order.

    Attributes
    ----------
    title : str
    verdict : str
        One paragraph: what the tool concluded, first thing on the page.
    ok : bool
        False styles the verdict as a warning (a fit that failed its checks).
    paragraphs : sequence of str
        Context after the verdict (data, settings).
    tables : sequence of Table
    figures : sequence of (png_path, caption)
    """

    title: str
    verdict: str
    ok: bool = True
    paragraphs: Sequence[str] = ()
    tables: Sequence[Table] = ()
    figures: Sequence[tuple[str | Path, str]] = field(default_factory=tuple)


def _data_uri(png: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(png.read_bytes()).decode("ascii")


def render_html(report: Report) -> str:
    """The report as one self-contained HTML document."""
    e = html.escape
    parts = [f"<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{e(report.title)}</title>",
             f"<style>{_STYLE}</style></head><body>", f"<h1>{e(report.title)}</h1>",
             f"<p class=\"verdict{'' if report.ok else ' bad'}\">{e(report.verdict)}</p>"]
    parts += [f"<p>{e(p)}</p>" for p in report.paragraphs]
    for t in report.tables:
        head = "".join(f"<th>{e(h)}</th>" for h in t.header)
        body = "".join("<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in row) + "</tr>" for row in t.rows)
        parts.append(f"<h2>{e(t.title)}</h2><table><tr>{head}</tr>{body}</table>")
        if t.note:
            parts.append(f"<p><small>{e(t.note)}</small></p>")
    if report.figures:
        parts.append("<h2>Plots</h2>")
    for png, caption in report.figures:
        parts.append(f"<figure><img src=\"{_data_uri(Path(png))}\" alt=\"{e(caption)}\">"
                     f"<figcaption>{e(caption)}</figcaption></figure>")
    parts.append("</body></html>\n")
    return "\n".join(parts)


def write_html(path: str | Path, report: Report) -> Path:
    """Write :func:`render_html` to ``path``; returns it."""
    path = Path(path)
    path.write_text(render_html(report), encoding="utf-8")
    return path


def write_markdown(path: str | Path, report: Report) -> Path:
    """The same report as Markdown, the PNGs referenced as files beside it."""
    out = [f"# {report.title}", "", f"**{report.verdict}**", ""] + [p + "\n" for p in report.paragraphs]
    for t in report.tables:
        out += [f"## {t.title}", "", "| " + " | ".join(t.header) + " |", "|" + "---|" * len(t.header)]
        out += ["| " + " | ".join(str(c) for c in row) + " |" for row in t.rows]
        out += ["", t.note, ""] if t.note else [""]
    for png, caption in report.figures:
        out += [f"## {caption}", "", f"![{caption}]({Path(png).name})", ""]
    path = Path(path)
    path.write_text("\n".join(out), encoding="utf-8")
    return path
