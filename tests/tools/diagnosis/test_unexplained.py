"""Issue 17: an effect outside the library ends in ``unexplained``, not in the closest name.

The recording is a clean simulator recording whose third accelerometer then goes through a
mounting resonance at 150 Hz (a +6 dB second-order peak, unity elsewhere, applied to the sampled
channel: nothing the library can model, which has no per-sensor resonance). The verdict must say
that the model does not explain the data, where (the band around 150 Hz), and call any
finding tentative.
"""
from __future__ import annotations

import numpy as np
import scipy.signal

from avis.config import load_payload
from avis.recording import read_recording, write_recording
from avis.tools.diagnosis.concealed import generate
from avis.tools.diagnosis.diagnose import diagnose


def test_sensor_mounting_resonance_is_unexplained_in_its_band(tmp_path):
    cfg = load_payload()
    g = generate("clean", tmp_path, 3, cfg)
    rec = read_recording(g.path)
    fs = rec.sample_rate_hz
    # A peaking section (s^2 + 2 z1 w0 s + w0^2) / (s^2 + 2 z2 w0 s + w0^2): unity far from
    # 150 Hz, x z1 / z2 = 2 (+6 dB) at it, on y3 only.
    w0, z1, z2 = 2 * np.pi * 150.0, 0.04, 0.02
    w0d = 2 * fs * np.tan(w0 / (2 * fs))  # prewarped, so the peak is at 150 Hz after bilinear
    b, a = scipy.signal.bilinear([1.0, 2 * z1 * w0d, w0d**2], [1.0, 2 * z2 * w0d, w0d**2], fs)
    data = rec.data.copy()
    j = rec.columns.index("y3")
    data[:, j] = scipy.signal.lfilter(b, a, data[:, j])
    meta = {k: v for k, v in rec.meta.items() if k not in ("format", "sample_rate_hz", "columns", "units")}
    write_recording(g.path, rec.columns, data, fs, meta)
    doc = diagnose(g.path, cfg.table).json
    assert doc["explains_data"] is False
    assert doc["unexplained"], doc["verdict"]
    top = doc["unexplained"][0]
    assert top["band_hz"][0] <= 150.0 <= top["band_hz"][1], doc["unexplained"]
    assert top["ratio_to_noise"] > 3.0
    assert all(f["tentative"] for f in doc["findings"])
    assert "DOES NOT EXPLAIN" in doc["verdict"]
