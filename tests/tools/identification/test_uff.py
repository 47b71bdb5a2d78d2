"""Tests of avis.tools.identification.uff: dataset 58 written and read with pyuff, node convention, updating."""
from __future__ import annotations

import numpy as np
import pyuff
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.plant import SEED_PRE_UPDATE, SEED_UPDATED, force_response
from avis.tools.identification.frf import FrfEstimate, estimate_frf
from avis.tools.identification.uff import ACTUATOR_NODES, SPRING_NODES, UffError, read_uff, write_uff
from avis.tools.identification.updating import update_parameters

from tests.identify_data import simulate_table

FS = 2000.0


@pytest.fixture(scope="module")
def measured():
    sim = simulate_table(SEED_PRE_UPDATE, 30.0, FS, seed=31, sensor_noise_rms=1e-3, floor_rms_m_per_s2=0.01)
    return estimate_frf(sim["u"], sim["y"], FS, band_hz=(1.0, 100.0))


def _pyuff_sets(path):
    sets = pyuff.UFF(str(path)).read_sets()
    return [sets] if isinstance(sets, dict) else sets


def test_written_file_reads_back_identical_with_pyuff(tmp_path, measured):
    """Issue 6: values read back by pyuff are identical to what was written -- to the 12
    significant digits of ASCII dataset 58, and bit for bit in binary."""
    a = write_uff(tmp_path / "a.uff", measured)
    sets = _pyuff_sets(a)
    frf_sets = [s for s in sets if s["func_type"] == 4]
    assert len(frf_sets) == 16 and len(sets) == 16 + 16 + 4
    for s in frf_sets:
        i, j = ACTUATOR_NODES.index(s["rsp_node"]), ACTUATOR_NODES.index(s["ref_node"])
        np.testing.assert_allclose(s["data"], measured.H[:, i, j], rtol=1e-11)
        assert s["rsp_dir"] == 3 and s["ref_dir"] == 3
        assert s["ordinate_spec_data_type"] == 12 and s["orddenom_spec_data_type"] == 13
        assert s["abscissa_spec_data_type"] == 18
    # ASCII: re-writing what was read and reading again changes nothing at all.
    back = read_uff(a)
    b = write_uff(tmp_path / "b.uff", back)
    again = read_uff(b)
    np.testing.assert_array_equal(again.H, back.H)
    np.testing.assert_array_equal(again.coherence, back.coherence)
    np.testing.assert_array_equal(again.freqs_hz, back.freqs_hz)
    # The exact line spacing survives through the avis tag (dataset 58 prints 6 digits).
    np.testing.assert_array_equal(back.freqs_hz, measured.freqs_hz)
    assert back.n_averages == pytest.approx(measured.n_averages)
    # Binary: exact doubles.
    c = read_uff(write_uff(tmp_path / "c.uff", measured, binary=True))
    np.testing.assert_array_equal(c.H, measured.H)
    np.testing.assert_array_equal(c.multiple_coherence, measured.multiple_coherence)
    assert c.output_kind == "actuator_accel"


def test_uff_written_by_pyuff_from_known_frfs_updates_to_the_right_parameters(tmp_path):
    """Issue 6: an analyser-style file written by pyuff directly (spring-point displacement
    per actuator force, as the seed's section 5, no coherence) updates to the truth."""
    f = np.arange(2.0, 60.0, 0.25)
    H = force_response(SEED_PRE_UPDATE, f, "spring_disp")
    path = tmp_path / "hammer.uff"
    sets = []
    for i in range(4):
        for j in range(4):
            sets.append(pyuff.prepare_58(
                func_type=4, rsp_node=SPRING_NODES[i], rsp_dir=3, ref_node=ACTUATOR_NODES[j], ref_dir=3,
                data=H[:, i, j], x=f, abscissa_spacing=1, abscissa_spec_data_type=18,
                ordinate_spec_data_type=8, orddenom_spec_data_type=13, id1="impact test"))
    pyuff.UFF(str(path)).write_sets(sets, mode="add")
    frf = read_uff(path)
    assert frf.output_kind == "spring_disp" and frf.sample_rate_hz is None
    res = update_parameters(frf, SEED_UPDATED, band_hz=None)
    assert res.values["k"] == pytest.approx(7282.0, rel=1e-4)
    assert res.values["ka"] == pytest.approx(10200.0, rel=1e-4)
    assert res.values["Da"] == pytest.approx(20.7, rel=1e-4)


def test_measured_frfs_through_uff_update_like_the_original(tmp_path, measured):
    """An avis file keeps the recording's sample rate, so the updating picks the same
    sampled-data model and lands on the same values."""
    direct = update_parameters(measured, SEED_UPDATED)
    back = read_uff(write_uff(tmp_path / "m.uff", measured))
    assert back.sample_rate_hz == FS
    via = update_parameters(back, SEED_UPDATED)
    for n, v in {"k": 7282.0, "ka": 10200.0, "Da": 20.7}.items():
        assert direct.values[n] == pytest.approx(v, rel=0.02)
        assert via.values[n] == pytest.approx(direct.values[n], rel=0.01)


def test_missing_pair_is_named(tmp_path):
    f = np.arange(1.0, 10.0, 0.5)
    sets = [pyuff.prepare_58(func_type=4, rsp_node=1, rsp_dir=3, ref_node=j, ref_dir=3, data=np.ones(f.size) * (1 + 0j),
                             x=f, abscissa_spacing=1, ordinate_spec_data_type=12, orddenom_spec_data_type=13)
            for j in (1, 2)]
    sets.append(pyuff.prepare_58(func_type=4, rsp_node=2, rsp_dir=3, ref_node=1, ref_dir=3, data=np.ones(f.size) * (1 + 0j),
                                 x=f, abscissa_spacing=1, ordinate_spec_data_type=12, orddenom_spec_data_type=13))
    path = tmp_path / "gap.uff"
    pyuff.UFF(str(path)).write_sets(sets, mode="add")
    with pytest.raises(UffError, match=r"gap.uff: FRF records missing .*\(2, 2\)"):
        read_uff(path)


def test_unknown_nodes_and_bad_files_are_refused(tmp_path):
    f = np.arange(1.0, 10.0, 0.5)
    path = tmp_path / "nodes.uff"
    pyuff.UFF(str(path)).write_sets([pyuff.prepare_58(
        func_type=4, rsp_node=7, rsp_dir=3, ref_node=1, ref_dir=3, data=np.ones(f.size) * (1 + 0j), x=f,
        abscissa_spacing=1, ordinate_spec_data_type=12, orddenom_spec_data_type=13)], mode="add")
    with pytest.raises(UffError, match="response nodes \\[7\\]"):
        read_uff(path)
    junk = tmp_path / "junk.uff"
    junk.write_text("this is not a universal file\n")
    with pytest.raises(UffError, match="junk.uff"):
        read_uff(junk)
    with pytest.raises(UffError, match="no such file"):
        read_uff(tmp_path / "absent.uff")


@settings(max_examples=15, deadline=None)
@given(n=st.integers(min_value=2, max_value=40), ny=st.integers(1, 4), nu=st.integers(1, 4),
       f0=st.floats(0.1, 50.0), df=st.floats(0.01, 5.0), seed=st.integers(0, 2**31 - 1), binary=st.booleans())
def test_round_trip_property(tmp_path_factory, n, ny, nu, f0, df, seed, binary):
    rng = np.random.default_rng(seed)
    H = (rng.standard_normal((n, ny, nu)) + 1j * rng.standard_normal((n, ny, nu))) * 10 ** rng.uniform(-6, 3)
    coh = rng.uniform(0.0, 1.0, (n, ny, nu))
    frf = FrfEstimate(freqs_hz=f0 + df * np.arange(n), H=H, coherence=coh, multiple_coherence=coh.max(axis=2),
                      n_averages=20.0, H_std=np.zeros(H.shape), n_inputs_rank=nu)
    path = tmp_path_factory.mktemp("uff") / "p.uff"
    back = read_uff(write_uff(path, frf, binary=binary))
    assert back.H.shape == H.shape
    rtol = 0 if binary else 1e-10
    np.testing.assert_allclose(back.H, H, rtol=rtol, atol=1e-10 * np.abs(H).max() if not binary else 0)
    np.testing.assert_allclose(back.coherence, coh, rtol=rtol, atol=0 if binary else 1e-11)
    np.testing.assert_allclose(back.freqs_hz, frf.freqs_hz, rtol=1e-12)


@settings(max_examples=30, deadline=None)
@given(text=st.text(alphabet=st.sampled_from(list("-1 58\n0123456789.e+ABC")), max_size=400))
def test_arbitrary_text_gives_uff_error_only(tmp_path_factory, text):
    """Fuzz: whatever the file holds, the reader answers with an FrfEstimate or a UffError."""
    path = tmp_path_factory.mktemp("fz") / "f.uff"
    path.write_text(text)
    try:
        frf = read_uff(path)
    except UffError as exc:
        assert "f.uff" in str(exc)
    else:
        assert np.all(np.isfinite(frf.H))


def test_non_finite_values_are_not_written(tmp_path, measured):
    """pyuff reads a written 'nan' back as 0, so the writer refuses non-finite values."""
    H = measured.H.copy()
    H[3, 1, 2] = np.nan
    bad = FrfEstimate(**{**measured.__dict__, "H": H})
    with pytest.raises(ValueError, match="non-finite"):
        write_uff(tmp_path / "nan.uff", bad)
    assert not (tmp_path / "nan.uff").exists()
