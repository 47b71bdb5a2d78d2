"""The binary archive beside the CSV interchange format: HDF5, chunked and compressed.

CSV costs about 220 bytes a row (1.6 GB an hour at 2 kHz); a table that runs for weeks keeps
an archive instead. One ``NAME.h5`` holds what ``NAME.csv`` + ``NAME.yaml`` hold:

- ``/signals/<column>``: one 1-D float64 dataset per column (``t`` first), chunked along time
  and compressed (shuffle + deflate: HDF5's built-in filters, which h5py, MATLAB's ``h5read``,
  HDFView and every HDF5 build read);
- root attributes: ``format`` = ``avis-archive/1``, ``columns`` (the order), ``sample_rate_hz``,
  and the sidecar's keys (``mode``, ``payload``, ...; nested values as JSON text under
  ``meta_json``).

Values are stored bit for bit, so CSV -> archive -> CSV gives the same text (``avis export``).
The reader checks what the CSV reader checks (uniform time, finite values) and names the file
and the dataset of a problem. With pandas::

    with h5py.File("rec.h5") as f:
        df = pd.DataFrame({c: f["signals"][c][:] for c in f.attrs["columns"]})
"""
from __future__ import annotations

import json
import math
import warnings
import os
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from avis.errors import LocatedError
from avis.recording import MAX_COLUMNS, RecordingError, check_time, open_regular

FORMAT = "avis-archive/1"
SUFFIXES = (".h5", ".hdf5")
#: Samples per chunk: 4096 rows are ~2 s at 2 kHz, small enough that a crash loses little.
CHUNK_SAMPLES = 4096


class ArchiveError(RecordingError):
    """An archive is not in the avis-archive/1 format; the message names the file and dataset.

    A :class:`~avis.recording.RecordingError`, so every tool that reads recordings refuses a bad
    archive the way it refuses a bad CSV.
    """

    def __init__(self, message: str, file: str, dataset: str | None = None):
        self.column = dataset
        LocatedError.__init__(self, message, file, None, item_label="dataset", item=dataset)


def is_archive(path: str | Path) -> bool:
    return Path(path).suffix.lower() in SUFFIXES


class ArchiveWriter:
    """Append samples to ``NAME.h5``; every :meth:`flush` makes what was written durable.

    Parameters
    ----------
    path : str or Path
    columns : sequence of str
        ``t`` first.
    sample_rate_hz : float
    meta : mapping, optional
        The sidecar keys (mode, controller, excitation, payload, notes, ...).
    compression_level : int
        deflate level 0-9 (4: most of the gain at a fraction of level 9's time).
    chunk_samples : int
        Samples per chunk (CHUNK_SAMPLES by default).
    whole_chunks : bool
        Write only whole chunks to the file and keep the rest until the next call or
        :meth:`close` (a writer that flushes every fraction of a second). A compressed chunk
        written partly and then again is stored anew each time: flushing every 250 rows made a
        file 9 times the size of one written at once (943 against 103 bytes a row, 19 columns of
        noise). Then :meth:`flush` makes durable all but the last partial chunk
        (:attr:`rows_pending`, fewer than ``chunk_samples``).
    """

    def __init__(self, path: str | Path, columns: Sequence[str], sample_rate_hz: float,
                 meta: Mapping[str, Any] | None = None, compression_level: int = 4,
                 chunk_samples: int = CHUNK_SAMPLES, whole_chunks: bool = False):
        import h5py

        columns = tuple(columns)
        if not columns or columns[0] != "t":
            raise ValueError("the first column must be 't'")
        if len(set(columns)) != len(columns) or any(not c or "/" in c for c in columns):
            raise ValueError(f"column names must be unique, non-empty and without '/': {columns}")
        self.path = Path(path)
        self.columns = columns
        self.sample_rate_hz = float(sample_rate_hz)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # libver latest + SWMR: the file stays readable (up to its last flush) if the writer dies.
        self._f = h5py.File(self.path, "w", libver="latest")
        attrs = self._f.attrs
        attrs["format"] = FORMAT
        attrs["columns"] = list(columns)
        attrs["sample_rate_hz"] = self.sample_rate_hz
        sidecar: dict[str, Any] = {"mode": "open_loop", "controller": None, "excitation": [], "payload": None,
                                   "notes": ""}
        sidecar.update({k: v for k, v in dict(meta or {}).items() if k not in ("format", "sample_rate_hz")})
        attrs["meta_json"] = json.dumps(sidecar, default=str)
        # Who writes it: a file left open by a writer that is gone can be repaired (repair()).
        attrs["writer_pid"] = os.getpid()
        grp = self._f.create_group("signals")
        if chunk_samples < 1:
            raise ValueError(f"chunk_samples must be >= 1, got {chunk_samples}")
        self.chunk_samples = int(chunk_samples)
        self._ds = [grp.create_dataset(c, shape=(0,), maxshape=(None,), dtype="f8", chunks=(self.chunk_samples,),
                                       shuffle=True, compression="gzip", compression_opts=compression_level)
                    for c in columns]
        self._f.swmr_mode = True
        self.rows_written = 0  # rows accepted (write_rows)
        self._stored = 0  # rows in the datasets
        self._whole = whole_chunks
        self._pending: list[np.ndarray] = []

    @property
    def rows_pending(self) -> int:
        """Rows accepted but kept back until their chunk is whole (``whole_chunks``)."""
        return self.rows_written - self._stored

    def write_rows(self, rows: np.ndarray) -> None:
        """Append samples, shape (n, len(columns))."""
        rows = np.atleast_2d(np.asarray(rows, dtype=float))
        if rows.shape[1] != len(self.columns):
            raise ValueError(f"rows have {rows.shape[1]} columns, the archive has {len(self.columns)}")
        if rows.shape[0] == 0:
            return
        self.rows_written += rows.shape[0]
        if not self._whole:
            self._store(rows)
            return
        self._pending.append(rows.copy())
        pending = self.rows_pending
        whole = pending - (self.rows_written % self.chunk_samples)
        if whole > 0:
            block = np.concatenate(self._pending)
            self._store(block[:whole])
            self._pending = [block[whole:]] if whole < pending else []

    def _store(self, rows: np.ndarray) -> None:
        end = self._stored + rows.shape[0]
        for j, ds in enumerate(self._ds):
            ds.resize((end,))
            ds[self._stored:end] = rows[:, j]
        self._stored = end

    def flush(self) -> None:
        for ds in self._ds:
            ds.flush()
        self._f.flush()

    def close(self) -> None:
        if self._f.id.valid:
            if self._pending:
                self._store(np.concatenate(self._pending))
                self._pending = []
            self.flush()
            self._f.close()

    def __enter__(self) -> "ArchiveWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def needs_repair(path: str | Path) -> bool:
    """Whether ``path`` is an archive whose writer died before closing it.

    A writer in SWMR mode marks the file open for writing; until it closes the file, a plain
    ``h5py.File(path)`` (and MATLAB's ``h5read``) refuses it ("file is already open for write"),
    while SWMR readers, avis's own included, read it up to the last flush.
    """
    import h5py

    try:
        with h5py.File(path, "r"):
            return False
    except OSError as exc:
        return "already open for write" in str(exc)


def repair(path: str | Path) -> int:
    """Rewrite an archive left open by a dead writer as a closed one (readable by any HDF5 reader).

    The samples up to the writer's last flush are copied into ``NAME.h5.repair`` and that file
    atomically replaces ``path``, so a crash during the repair leaves the original. Only for a
    file whose writer is gone: the caller knows (a live writer's file would lose what it writes
    after the copy).

    Returns
    -------
    int
        Samples kept.
    """
    name = str(path)
    tmp = Path(name + ".repair")
    with _open(path) as f:
        columns, meta, n = _header(f, name)
        meta = {k: v for k, v in meta.items() if k not in ("format", "sample_rate_hz")}
        sig = f["signals"]
        with ArchiveWriter(tmp, columns, float(f.attrs["sample_rate_hz"]), meta) as w:
            for start in range(0, n, 16 * CHUNK_SAMPLES):
                stop = min(n, start + 16 * CHUNK_SAMPLES)
                w.write_rows(np.column_stack([sig[c][start:stop] for c in columns]))
    tmp.replace(path)
    return n


def _open(path: str | Path) -> Any:
    import h5py

    name = str(path)
    # A regular file only (links resolved): HDF5 would block on a FIFO and read a device forever.
    open_regular(path, "recording archive").close()
    try:
        # SWMR read: an archive whose writer is still running (or died) reads up to its last flush.
        return h5py.File(path, "r", libver="latest", swmr=True)
    except (OSError, ValueError) as exc:
        raise ArchiveError(f"cannot read as HDF5: {exc}", name) from None


def read_archive_header(path: str | Path) -> tuple[tuple[str, ...], dict[str, Any], int]:
    """(columns, sidecar-like meta with ``format`` and ``sample_rate_hz``, number of samples)."""
    name = str(path)
    with _open(path) as f:
        return _header(f, name)


def _header(f: Any, name: str) -> tuple[tuple[str, ...], dict[str, Any], int]:
    import h5py

    attrs = f.attrs
    fmt = attrs.get("format")
    fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
    if fmt != FORMAT:
        raise ArchiveError(f"attribute 'format' must be {FORMAT}, got {fmt!r}", name)
    rate = float(attrs.get("sample_rate_hz", float("nan")))
    if not (math.isfinite(rate) and rate > 0):
        raise ArchiveError(f"attribute 'sample_rate_hz' must be a positive number, got {rate!r}", name)
    columns = tuple(c.decode() if isinstance(c, bytes) else str(c) for c in attrs.get("columns", ()))
    if not columns or columns[0] != "t":
        raise ArchiveError(f"attribute 'columns' must start with 't', got {list(columns)}", name)
    if "signals" not in f:
        raise ArchiveError("has no group 'signals'", name)
    if len(columns) > MAX_COLUMNS:
        raise ArchiveError(f"has {len(columns)} columns; a recording may have at most {MAX_COLUMNS}", name)
    lengths = set()
    for c in columns:
        if c not in f["signals"]:
            raise ArchiveError("is listed in 'columns' but missing", name, f"signals/{c}")
        link = f["signals"].get(c, getlink=True)
        if not isinstance(link, h5py.HardLink):
            # A soft or external link reads another file or place than the one given (an
            # external one: any file the reader can open). An archive holds its own data.
            raise ArchiveError(f"is a {type(link).__name__}, not a dataset of this file", name, f"signals/{c}")
        try:
            ds = f["signals"][c]
        except (KeyError, OSError, RuntimeError) as exc:
            raise ArchiveError(f"cannot be read: {exc}", name, f"signals/{c}") from None
        if ds.ndim != 1 or ds.dtype.kind != "f":
            raise ArchiveError(f"must be a 1-D float dataset, got shape {ds.shape} of {ds.dtype}", name, f"signals/{c}")
        lengths.add(ds.shape[0])
    if not lengths:
        raise ArchiveError("has no columns", name)
    if len(lengths) != 1:
        # A writer killed between resizing one column and the next (kill -9 of daemon and writer
        # together) leaves the last block in some columns only: a row is all columns of a tick,
        # so the rows every column holds are the recording, the rest is dropped, and said so.
        warnings.warn(f"{name}: the columns end at different samples {sorted(lengths)} (a writer stopped "
                      f"mid-write); reading the {min(lengths)} samples every column holds", stacklevel=3)
        lengths = {min(lengths)}
    try:
        meta = json.loads(attrs.get("meta_json", "{}"))
    except ValueError as exc:
        raise ArchiveError(f"attribute 'meta_json' is not JSON: {exc}", name) from None
    if not isinstance(meta, dict):
        raise ArchiveError("attribute 'meta_json' must hold a mapping", name)
    meta.update({"format": FORMAT, "sample_rate_hz": rate})
    return columns, meta, lengths.pop()


def iter_archive_chunks(path: str | Path, chunk_rows: int) -> Iterator[tuple[int, np.ndarray]]:
    """Blocks ``(start, block)`` of an archive, checked like :func:`avis.recording.iter_chunks`."""
    name = str(path)
    with _open(path) as f:
        columns, meta, n = _header(f, name)
        if n == 0:
            raise ArchiveError("has no samples", name)
        sig = f["signals"]
        last_t = None
        for start in range(0, n, chunk_rows):
            stop = min(n, start + chunk_rows)
            try:
                block = np.column_stack([sig[c][start:stop] for c in columns])
            except (OSError, KeyError, RuntimeError, ValueError) as exc:  # a truncated or corrupted file
                raise ArchiveError(f"cannot read samples {start}..{stop}: {exc} (a truncated or damaged file?)",
                                   name) from None
            finite = np.isfinite(block)
            if not finite.all():
                r, c = map(int, np.argwhere(~finite)[0])
                raise ArchiveError(f"non-finite value at sample {start + r}", name, f"signals/{columns[c]}")
            t = block[:, 0] if last_t is None else np.concatenate(([last_t], block[:, 0]))
            try:
                check_time(t, meta["sample_rate_hz"], name)
            except LocatedError as exc:
                raise ArchiveError(f"{exc.reason} (near sample {start})", name, "signals/t") from None
            last_t = float(block[-1, 0])
            yield start, block
