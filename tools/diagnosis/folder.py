"""Diagnose every recording of a folder: one pure task per file, a summary table, no file lost.

``avis diagnose DIR/`` hands :class:`FolderDiagnoser` to a batch map (:mod:`avis.tools.batch`):
each task reads one recording, finds its payload (its own, or ``--config``'s) and runs the
single-file diagnosis (:func:`avis.tools.diagnosis.diagnose.diagnose`) on it. A task writes
nothing and catches its file's failure, so a broken file is a row with its error and every other
file is still diagnosed; a worker lost mid-run reruns only its file. The rows come back in the
order of the file names, whatever order the workers finished in. The wall time of each file is
not part of the result (it differs run to run); everything else is what the serial run gives.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

#: The recordings of a folder: the interchange format's CSV (with its .yaml sidecar) and the archive.
SUFFIXES = (".csv", ".h5", ".hdf5")


def recordings_in(folder: str | Path) -> list[Path]:
    """The recordings of ``folder`` (not its subfolders), sorted by name.

    Raises
    ------
    avis.errors.InputError
        ``folder`` is not a directory, or holds no recording.
    """
    from avis.errors import InputError

    d = Path(folder)
    if not d.is_dir():
        raise InputError(f"{d}: not a directory")
    out = sorted(p for p in d.iterdir() if p.is_file() and p.suffix.lower() in SUFFIXES)
    if not out:
        raise InputError(f"{d}: no recording in it (looked for {', '.join('*' + s for s in SUFFIXES)})")
    return out


@dataclass(frozen=True)
class FileDiagnosis:
    """One row of a folder's diagnosis.

    Attributes
    ----------
    file : str
    error : str or None
        Why the file could not be diagnosed (None: it was).
    explains_data : bool or None
        The diagnosis's model explains the data (None on an error).
    findings : tuple of str
        The findings in order, ``effect`` or ``effect(channel)``.
    final_residual : float or None
        The final residual over the noise floor [-] (1: as good as an exact model).
    doc : dict or None
        The whole avis-diagnosis/1 document (without its wall time).
    seconds : float
        Wall time of this file's task [s] (not compared between runs).
    """

    file: str
    error: str | None = None
    explains_data: bool | None = None
    findings: tuple[str, ...] = ()
    final_residual: float | None = None
    doc: dict | None = field(default=None, repr=False)
    seconds: float = field(default=0.0, compare=False)

    @property
    def ok(self) -> bool:
        return self.error is None

    def summary(self) -> dict:
        """JSON-able row: file, ok, error, explains_data, findings, final_residual, diagnosis."""
        return {"file": self.file, "ok": self.ok, "error": self.error, "explains_data": self.explains_data,
                "findings": list(self.findings), "final_residual_over_noise": self.final_residual,
                "seconds": self.seconds, "diagnosis": self.doc}


class FolderDiagnoser:
    """The task of a folder diagnosis: ``diagnoser(path) -> FileDiagnosis``, never raising for a file.

    Parameters
    ----------
    config : str, optional
        A payload file for every recording (default: each recording's own payload, as
        ``avis diagnose REC.csv`` finds it).
    """

    def __init__(self, config: str | None = None):
        self.config = config

    def __call__(self, path: str | Path) -> FileDiagnosis:
        """Diagnose one recording; its failure, whatever it is, becomes the row's error."""
        from avis.errors import AvisError

        t0 = time.perf_counter()
        name = str(path)
        try:
            doc = self._diagnose(name)
        except (AvisError, OSError, ValueError) as exc:
            return FileDiagnosis(name, error=str(exc) or type(exc).__name__, seconds=time.perf_counter() - t0)
        except Exception as exc:  # a bug on one file must not lose the others: reported as such
            return FileDiagnosis(name, error=f"diagnosis crashed: {type(exc).__name__}: {exc}",
                                 seconds=time.perf_counter() - t0)
        res = doc["residual"]
        findings = tuple(f["effect"] + (f"({f['channel']})" if f.get("channel") is not None else "")
                         for f in doc["findings"])
        return FileDiagnosis(name, None, bool(doc["explains_data"]), findings,
                             float(res["final"] / res["noise_floor"]), doc, time.perf_counter() - t0)

    def _diagnose(self, path: str) -> dict:
        from avis.jsonable import to_jsonable
        from avis.tools.diagnosis.diagnose import diagnose
        from avis.tools.identification.context import checked_payload

        payload = checked_payload(path, self.config)
        diag = diagnose(path, payload.table, progress=False, payload=payload.name)
        doc = {k: v for k, v in diag.json.items() if k != "elapsed_s"}
        doc["config"] = payload.path
        doc["payload_source"] = payload.source
        return to_jsonable(doc)


def summary_table(rows: Sequence[FileDiagnosis]) -> str:
    """The folder's table: file, verdict, findings, final residual (x noise floor), one line each."""
    head = ("file", "verdict", "findings", "final residual")
    body = []
    for r in rows:
        if r.ok:
            verdict = "explained" if r.explains_data else "UNEXPLAINED"
            body.append((Path(r.file).name, verdict, ", ".join(r.findings) or "none", f"{r.final_residual:.2f}x noise"))
        else:
            body.append((Path(r.file).name, "ERROR", r.error or "", ""))
    widths = [max(len(h), *(len(b[i]) for b in body)) if i < 3 else len(h) for i, h in enumerate(head)]
    widths[2] = min(widths[2], 60)

    def line(cells: Sequence[str]) -> str:
        return "  ".join(c.ljust(w) for c, w in zip(cells, widths)).rstrip()

    return "\n".join([line(head), line(["-" * w for w in widths])] + [line(b) for b in body])


def folder_summary(rows: Sequence[FileDiagnosis], where: str) -> dict[str, Any]:
    """The JSON document of a folder diagnosis (format avis-diagnosis-folder/1)."""
    return {"format": "avis-diagnosis-folder/1", "ran_on": where, "files": len(rows),
            "diagnosed": sum(r.ok for r in rows), "errors": sum(not r.ok for r in rows),
            "rows": [r.summary() for r in rows]}
