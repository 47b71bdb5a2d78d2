"""The long-recording benchmark's generator (avis/bench/long_recordings.py): block by block, the
CSV and the archive hold the same samples (to the 9 digits the CSV prints), the levels are where the sidecar says, and a cached
recording is reused rather than made again."""
from __future__ import annotations

import numpy as np
import pytest

from avis.bench import long_recordings as lr
from avis.recording import iter_chunks, read_header, read_recording


def test_generated_recording_is_streamed_cached_and_the_same_in_both_formats(tmp_path, monkeypatch):
    monkeypatch.setattr(lr, "BLOCK", 5000)  # several blocks: the plant's state must run on across them
    csv, h5 = lr.long_recording(0.25, tmp_path)  # 30 000 samples
    rec = read_recording(csv)
    arch = np.concatenate([b for _, b in iter_chunks(h5)])
    np.testing.assert_allclose(rec.data, arch, rtol=1e-8, atol=0)  # the CSV prints 9 significant digits
    assert rec.n_samples == 30_000 and read_header(h5)[0] == rec.columns
    # Three levels of a third each, as the sidecar says.
    segs = rec.meta["level_segments"]
    assert [(s["start_s"], s["end_s"]) for s in segs] == [(0.0, 5.0), (5.0, 10.0), (10.0, 15.0)]
    u = rec.signals("u")
    rms = [float(np.sqrt(np.mean(u[k * 10_000:(k + 1) * 10_000] ** 2))) for k in range(3)]
    assert rms == pytest.approx(list(lr.LEVELS_N), rel=0.03)
    # The response is continuous across block boundaries: the plant was not restarted (a
    # restart from rest would put a jump in the sensor signals at 5000, 10000, ...).
    y = rec.signals("y")
    jumps = np.abs(np.diff(y, axis=0)).max(axis=1)
    assert jumps[4999] < 5 * np.median(jumps)
    # Cached: asked again, the same files come back untouched; no partial file is left.
    stamp = csv.stat().st_mtime_ns, h5.stat().st_mtime_ns
    assert lr.long_recording(0.25, tmp_path) == (csv, h5)
    assert (csv.stat().st_mtime_ns, h5.stat().st_mtime_ns) == stamp
    assert not list(tmp_path.glob(".*partial*"))


def test_cache_folder_follows_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("AVIS_BENCH_CACHE", str(tmp_path / "c"))
    assert lr.cache_dir() == tmp_path / "c"
    monkeypatch.delenv("AVIS_BENCH_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "x"))
    assert lr.cache_dir() == tmp_path / "x" / "avis" / "bench"
