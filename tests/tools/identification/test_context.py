"""Recordings know their context: the payload from the sidecar, a mismatched payload refused by
its mass line, a recording without a payload refused with what to pass, the plan parsed safely."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.cli.main import main
from avis.config import default_config_path, load_payload
from avis.drivers.sim import SimSettings
from avis.drivers.sim.recording import Excitation, simulate_recording
from avis.plant import SEED_PRE_UPDATE
from avis.tools.identification.context import (ContextError, RecordingPayload, mass_line_check,
                                               payload_for_recording)
from avis.tools.identification.frf import estimate_frf
from avis.tools.identification.periodic import block_frf

DEFAULT = Path(default_config_path())
HEAVY = DEFAULT.with_name("heavy_instrument.yaml")


def _sim(path: Path, cfg_path: Path, seed: int = 2, duration_s: float = 30.0) -> Path:
    cfg = load_payload(cfg_path)
    return simulate_recording(cfg, SimSettings.from_config(cfg), duration_s, 2000.0, Excitation(kind="random"), seed,
                              path)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    d = tmp_path_factory.mktemp("ctx")
    return {"default": _sim(d / "default.csv", DEFAULT), "heavy": _sim(d / "heavy.csv", HEAVY, duration_s=60.0)}  # narrower modes: finer lines


def _identify(capsys, *argv):
    rc = main(["identify", *argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_a_recording_of_payload_a_identified_with_payload_b_is_refused(recordings, capsys, tmp_path):
    new = tmp_path / "new.yaml"
    rc, _, err = _identify(capsys, str(recordings["default"]), "--config", str(HEAVY), "--write-config", str(new))
    assert rc == 2 and "does not match payload 'heavy_instrument'" in err and "mass line" in err
    assert "19." in err  # it says what mass the data show (the default table's 19.3 kg)
    assert not new.exists()  # and nothing was written
    rc, _, err = _identify(capsys, str(recordings["heavy"]), "--config", str(DEFAULT))
    assert rc == 2 and "does not match payload 'default'" in err


def test_the_sidecar_names_the_payload_when_no_config_is_given(recordings, capsys, tmp_path):
    out = tmp_path / "h.json"
    rc, _, err = _identify(capsys, str(recordings["heavy"]), "--json", str(out))
    assert rc == 0, err
    doc = json.loads(out.read_text())
    assert doc["payload"] == "heavy_instrument" and "sidecar" in doc["payload_source"]
    # identified against the right payload (the simulated truth): the fit explains the data down
    # to the noise and leaves the parameters where they are
    assert doc["residual"]["chi2_after"] < 1.5
    for p in doc["parameters"].values():
        assert abs(p["updated"] - p["start"]) < 0.01 * p["start"], p


def _strip_payload(src: Path, dst: Path, keep_parameters: dict | None = None) -> Path:
    dst.write_bytes(src.read_bytes())
    meta = yaml.safe_load(src.with_suffix(".yaml").read_text())
    for key in ("payload", "config", "simulation"):
        meta.pop(key, None)
    if keep_parameters is not None:
        meta["payload_parameters"] = keep_parameters
    dst.with_suffix(".yaml").write_text(yaml.safe_dump(meta))
    return dst


def test_a_recording_without_payload_uses_config_or_is_refused_with_what_to_pass(recordings, capsys, tmp_path):
    bare = _strip_payload(recordings["default"], tmp_path / "bare.csv")
    rc, _, err = _identify(capsys, str(bare))
    assert rc == 2 and "pass --config FILE" in err and "bare.csv" in err
    rc, _, err = _identify(capsys, str(bare), "--config", str(DEFAULT), "--json", str(tmp_path / "o.json"))
    assert rc == 0, err


def test_embedded_parameters_identify_without_the_file(recordings, capsys, tmp_path):
    from dataclasses import asdict

    from avis.jsonable import to_jsonable

    params = to_jsonable(asdict(load_payload(DEFAULT).table))
    rec = _strip_payload(recordings["default"], tmp_path / "emb.csv", params)
    out = tmp_path / "e.json"
    rc, _, err = _identify(capsys, str(rec), "--json", str(out))
    assert rc == 0, err
    assert json.loads(out.read_text())["payload_source"] == "the sidecar's payload_parameters"
    rc, _, err = _identify(capsys, str(rec), "--write-config", str(tmp_path / "n.yaml"))
    assert rc == 2 and "no payload file" in err


def test_mass_line_check_measures_the_mass_ratio():
    """The check on exact model FRFs: a 30 % heavier table reads 1.30, k and ka do not move it."""
    p = load_payload(DEFAULT).table
    f = np.arange(1.0, 150.0, 0.25)
    from avis.tools.identification.frf import FrfEstimate
    from avis.tools.identification.updating import table_frf

    def frf_of(table):
        H = table_frf(table, f, "actuator_accel", 2000.0)
        one = np.ones(H.shape)
        return FrfEstimate(f, H, one, np.ones((f.size, 4)), 20.0, 1e-6 * one, sample_rate_hz=2000.0)

    heavy = p.with_(mass_kg=1.3 * p.mass_kg, inertia_xx_kgm2=1.3 * p.inertia_xx_kgm2,
                    inertia_yy_kgm2=1.3 * p.inertia_yy_kgm2)
    c = mass_line_check(frf_of(heavy), RecordingPayload(p, "default", "test"))
    assert c.ratio == pytest.approx(1.3, rel=0.01) and not c.passed
    stiff = p.with_(spring_stiffness_N_per_m=SEED_PRE_UPDATE.mean_spring_stiffness_N_per_m,
                    actuator_stiffness_N_per_m=SEED_PRE_UPDATE.actuator_stiffness_N_per_m)
    c = mass_line_check(frf_of(stiff), RecordingPayload(p, "default", "test"))
    assert c.passed and abs(c.ratio - 1) < 0.01


@settings(max_examples=60, deadline=None)
@given(meta=st.dictionaries(st.sampled_from(["config", "payload", "payload_parameters", "simulation", "x"]),
                            st.one_of(st.none(), st.integers(), st.text(max_size=8),
                                      st.dictionaries(st.text(max_size=12), st.floats(allow_nan=True), max_size=3))))
def test_any_sidecar_gives_a_payload_or_a_context_error(meta):
    try:
        p = payload_for_recording(meta, None, "r.csv")
    except ContextError as exc:
        assert "r.csv" in str(exc) or "--config" in str(exc)
    else:
        assert p.table.mass_kg > 0


@settings(max_examples=60, deadline=None)
@given(plan=st.dictionaries(st.sampled_from(["period_samples", "periods_per_block", "transient_periods",
                                             "block_signs", "channels"]),
                            st.one_of(st.none(), st.integers(-3, 5000), st.lists(st.integers(-1, 4), max_size=5),
                                      st.text(max_size=4))))
def test_any_excitation_plan_gives_an_frf_or_a_value_error(plan):
    rng = np.random.default_rng(0)
    x = rng.standard_normal((4000, 4))
    try:
        block_frf(x, x, x, plan, 2000.0)
    except ValueError as exc:
        assert str(exc)


def test_closed_loop_random_uses_the_excitation_as_instrument():
    """Feedback u = -K y + e with noise on y: the plain H1 (u as reference) is biased, the
    estimate against e is not."""
    rng = np.random.default_rng(5)
    n, fs = 200000, 2000.0
    e = rng.standard_normal((n, 4))
    noise = rng.standard_normal((n, 4))
    # a static plant y = G u + noise with G = 2 I and feedback u = e - 0.4 y: u depends on noise
    u = (e - 0.4 * noise) / (1 + 0.8)
    y = 2.0 * u + noise
    plain = estimate_frf(u, y, fs, nperseg=1024)
    inst = estimate_frf(u, y, fs, references=e, nperseg=1024)
    assert abs(np.median(plain.H[:, 0, 0].real) - 2.0) > 0.3
    assert abs(np.median(inst.H[:, 0, 0].real) - 2.0) < 0.05


def test_periods_with_a_garbled_frame_are_left_out_of_the_block_estimate():
    """A hardware link that delivers one old frame (its seq out of line) puts one wrong reading
    into the record; the periods holding it are dropped, the estimate stays right."""
    from dataclasses import replace

    from avis.runtime.excitation import ExcitationSpec
    from avis.tools.identification.context import frf_for_recording
    from avis.tools.identification.updating import table_frf
    from tests.runtime.test_excitation import _record

    spec = ExcitationSpec(kind="multisine", level_N=1.0, f_lo_hz=2.0, f_hi_hz=150.0, seed=7, period_s=4.0,
                          periods_per_block=4)
    rec = _record(spec)
    P = 8000
    seq = np.arange(rec.n_samples, dtype=float)
    data = rec.data.copy()
    row = 4 * P + 3 * P + 1234  # block 2, its last steady period
    yc = [rec.columns.index(f"y{i}") for i in range(1, 5)]
    data[row, yc] += 2.0  # an old frame's reading, far off
    seq[row] -= 5000
    cols = rec.columns + ("seq",)
    glitched = replace(rec, columns=cols, data=np.column_stack([data, seq]))
    frf = frf_for_recording(glitched)
    sel = (frf.freqs_hz >= 3.0) & (frf.freqs_hz <= 100.0)
    model = table_frf(load_payload().table, frf.freqs_hz[sel], "actuator_accel", 2000.0)
    z = np.abs(frf.H[sel] - model) / frf.H_std[sel]
    assert 0.85 < np.sqrt(np.mean(z**2)) < 1.2
    # the same glitch unmarked (no seq column): broadband, so the noise estimate grows with it
    # and stays honest, but the FRFs are several times less precise
    blind = frf_for_recording(replace(rec, data=data))
    assert np.median(blind.H_std[sel] / frf.H_std[sel]) > 3.0
    # a glitch in the middle steady period leaves no two clean consecutive periods in that block
    seq2 = np.arange(rec.n_samples, dtype=float)
    seq2[4 * P + 2 * P + 10] -= 5000
    with pytest.raises(ContextError, match="fewer than two consecutive clean"):
        frf_for_recording(replace(rec, columns=cols, data=np.column_stack([rec.data, seq2])))
