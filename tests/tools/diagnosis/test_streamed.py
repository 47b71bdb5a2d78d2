"""The streamed diagnosis input (tools/diagnosis/streamed.py) against the in-memory prepare().

Both read the same generated recording: random force at three rising levels into a lightly
damped two-mode system per sensor (so the FRFs, noise and level statistics are not trivial),
with floor sensors; CSV and the HDF5 archive; blocks far smaller than a level, so every
accumulator sees many block boundaries, some inside a Welch segment.
"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from avis.archive import ArchiveWriter
from avis.config import load_payload
from avis.recording import RecordingWriter, read_recording
from avis.tools.diagnosis.data import DiagnosisInputError, prepare
from avis.tools.diagnosis.streamed import prepare_file

FS = 400.0
LEVELS = (0.5, 1.0, 2.0)
SECONDS = 12.0  # per level: the default 1 s FRF segments need 8 s


def _signals(seed: int = 3, levels=LEVELS, seconds=SECONDS) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n_lev = int(seconds * FS)
    u = np.vstack([lv * rng.standard_normal((n_lev, 4)) for lv in levels])
    n = u.shape[0]
    y = np.zeros((n, 4))
    for i in range(4):
        for j in range(4):
            # A resonance per (i, j) pair, different frequencies: a full-rank 4 x 4 FRF matrix.
            f0 = 8.0 + 3.0 * i + 1.7 * j
            b, a = scipy.signal.iirpeak(f0, 15.0, FS)
            y[:, i] += (1.0 if i == j else 0.3) * scipy.signal.lfilter(b, a, u[:, j])
    # Level-dependent physics: a cubic term in the first sensor (the level statistics change).
    y[:, 0] += 0.02 * y[:, 0] ** 3
    y += 1e-3 * rng.standard_normal((n, 4))
    floor = 1e-3 * rng.standard_normal((n, 4))
    t = np.arange(n) / FS
    return np.column_stack([t, u, y, floor])


COLUMNS = ("t", "u1", "u2", "u3", "u4", "y1", "y2", "y3", "y4", "b1", "b2", "b3", "b4")


def _write(tmp_path, data, meta=None, archive=False):
    columns = COLUMNS[: data.shape[1]]
    meta = {"mode": "open_loop", "excitation": ["u1", "u2", "u3", "u4"], **(meta or {})}
    if archive:
        path = tmp_path / "rec.h5"
        with ArchiveWriter(path, columns, FS, meta) as w:
            w.write_rows(data)
    else:
        path = tmp_path / "rec.csv"
        with RecordingWriter(path, columns, FS, meta) as w:
            w.write_rows(data)
    return path


def _assert_same(a, b):
    assert [(s.start, s.stop) for s in a.segments] == [(s.start, s.stop) for s in b.segments]
    np.testing.assert_allclose([s.force_rms_N for s in a.segments], [s.force_rms_N for s in b.segments], rtol=1e-12)
    np.testing.assert_array_equal(a.freqs_hz, b.freqs_hz)
    for name in ("H", "B", "noise", "Suu", "H_level", "H_level_std"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, name
        scale = np.max(np.abs(y))
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12 * scale, err_msg=name)
    # A = sqrt(n_d - q) L_nn^-1 inverts the Cholesky factor of G_nn = G_yy - H G_uy, a
    # difference that cancels where the coherence is high: its rounding is the spectra's times
    # G_yy / G_nn (the cancellation) times G_nn's condition number, line by line.
    explained = np.einsum("...ij,...jk,...lk->...il", b.H, b.Suu, b.H.conj())
    gain = np.linalg.cond(b.noise) * (1.0 + np.linalg.norm(explained, axis=(-2, -1))
                                      / np.linalg.norm(b.noise, axis=(-2, -1)))
    err = np.linalg.norm(a.A - b.A, axis=(-2, -1)) / np.linalg.norm(b.A, axis=(-2, -1))
    assert np.all(err <= 1e-14 * gain), float(np.max(err / gain))
    assert a.n_averages == pytest.approx(b.n_averages, rel=1e-14)
    for name in ("spring_deflection_rms_m", "actuator_velocity_rms_m_per_s", "force_rms_N"):
        np.testing.assert_allclose(getattr(a.levels, name), getattr(b.levels, name), rtol=1e-12, err_msg=name)
    assert (a.sample_rate_hz, a.nperseg, a.adc, a.stated) == (b.sample_rate_hz, b.nperseg, b.adc, b.stated)


@pytest.mark.parametrize("archive", [False, True], ids=["csv", "h5"])
def test_streamed_matches_in_memory_with_levels_found_from_the_force(tmp_path, archive):
    table = load_payload().table
    path = _write(tmp_path, _signals(), {"adc": "point"}, archive)
    memory = prepare(read_recording(path, si=True), table)
    assert memory.n_levels == 3
    # 4097-row blocks: boundaries inside Welch segments, halves and level windows.
    streamed = prepare_file(path, table, chunk_rows=4097)
    _assert_same(streamed, memory)
    # prepare() given a path takes the streamed route.
    _assert_same(prepare(path, table), memory)
    # The level statistics see the level dependence the recording has (not a constant).
    assert streamed.levels.force_rms_N == pytest.approx([0.5, 1.0, 2.0], rel=0.05)


def test_streamed_matches_in_memory_with_levels_from_the_sidecar(tmp_path):
    table = load_payload().table
    # Odd segment lengths: nperseg 301, the H1's overlap round(150.5) = 150 = 301 // 2 (the
    # noise spectra's); 303, round(151.5) = 152 != 151: two accumulators per half. There the
    # noise G_nn comes from other segments than H and need not be positive definite: both
    # paths then refuse alike.
    meta = {"levels_s": [[0.0, 19.5], [20.3, 40.0], [40.2, 60.0]]}
    path = _write(tmp_path, _signals(seed=5, seconds=20.0), meta)
    memory_rec = read_recording(path, si=True)
    for nper in (400, 301, 303):
        try:
            memory = prepare(memory_rec, table, nperseg=nper)
        except DiagnosisInputError as exc:
            with pytest.raises(DiagnosisInputError) as streamed_exc:
                prepare_file(path, table, nperseg=nper, chunk_rows=1000)
            assert str(streamed_exc.value) == str(exc)
            continue
        streamed = prepare_file(path, table, nperseg=nper, chunk_rows=1000)
        assert [(s.start, s.stop) for s in streamed.segments] == [(0, 7800), (8120, 16000), (16080, 24000)]
        _assert_same(streamed, memory)


def test_streamed_reads_in_si_units_as_the_in_memory_path(tmp_path):
    """Forces recorded in mN and accelerations in g (sidecar units): the same FrfData as the
    recording in SI."""
    table = load_payload().table
    si = _signals(seed=7)
    (tmp_path / "si").mkdir()
    ref = prepare_file(_write(tmp_path / "si", si), table)
    scaled = si.copy()
    scaled[:, 1:5] *= 1e3
    scaled[:, 5:13] /= 9.80665
    units = {**{f"u{i}": "mN" for i in range(1, 5)}, **{f"{p}{i}": "g" for p in "yb" for i in range(1, 5)}}
    path = _write(tmp_path, scaled, {"units": units})
    streamed = prepare_file(path, table, chunk_rows=3001)
    _assert_same(streamed, prepare(read_recording(path, si=True), table))
    np.testing.assert_allclose(streamed.H, ref.H, rtol=1e-6, atol=1e-6 * np.abs(ref.H).max())  # the CSV prints 9 digits
    np.testing.assert_allclose(streamed.levels.force_rms_N, ref.levels.force_rms_N, rtol=1e-6)


def test_streamed_refuses_what_the_in_memory_path_refuses(tmp_path):
    table = load_payload().table
    data = _signals()
    path = _write(tmp_path, data[:, :9], None)  # no floor columns: fine
    assert prepare_file(path, table).n_levels == 3
    short = _write(tmp_path, _signals(seconds=5.0))
    for fn in (lambda: prepare(read_recording(short, si=True), table), lambda: prepare_file(short, table)):
        with pytest.raises(DiagnosisInputError, match="too short"):
            fn()
    closed = _write(tmp_path, data, {"mode": "closed_loop"})
    with pytest.raises(DiagnosisInputError, match="closed loop"):
        prepare_file(closed, table)
    (tmp_path / "bad").mkdir()
    bad = _write(tmp_path / "bad", data)
    lines = bad.read_text().splitlines()
    lines[5000] = lines[5000].replace(",", ",x", 1)
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(DiagnosisInputError, match=r"rec\.csv.*5001"):
        prepare_file(bad, table)
    (tmp_path / "volts").mkdir()
    volts = _write(tmp_path / "volts", data, {"units": {"u1": "V"}})  # volts without a calibration factor
    with pytest.raises(DiagnosisInputError, match=r"rec\.yaml.*u1"):
        prepare_file(volts, table)
    with pytest.raises(DiagnosisInputError, match="nosuch"):
        prepare_file(tmp_path / "nosuch.csv", table)
