"""The rig diagnosis's final model (tools/diagnosis/rig_model.py) and its statistics (rig_stats.py):
the JSON model simulates, by an integrator written here, to the error the tool reports; several
effects at once are each named with their parameter; a second recording scores the fit."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.signal
from hypothesis import given, settings, strategies as st

from avis.cli.main import main
from avis.config import load_rig
from avis.tools.diagnosis.diagnose import DiagnosisError, diagnose_rig
from avis.tools.diagnosis.rig_model import MODEL_FORMAT, read_model, with_unit
from avis.tools.diagnosis.rig_stats import held_out_test, nested_f_test, residual_floor
from avis.tools.identification import excitation as ex
from avis.tools.identification.rig_fit import RigModel, simulate
from tests.tools.rig_data import D, FS, GAIN, K, MASS, write_rig_file, write_rig_recording

BAND = (0.5, 60.0)
U_OFFSET, Y_OFFSET = 0.004, 5e-4  # the acquisition's offsets on the input and the output channel


def _record(tmp: Path, name: str, seconds: float = 32, seed: int = 3, noise: float = 0.01, **effects) -> Path:
    """A rig recording with the acquisition's offsets: the rig sees u, the file holds u + U_OFFSET."""
    u = 0.01 * ex.band_limited_noise(seconds, FS, BAND, seed=seed).signal
    x = simulate(RigModel(MASS, K, D, GAIN, **effects), u, FS, oversample=16)
    rng = np.random.default_rng(seed + 100)
    y = x + Y_OFFSET + noise * np.std(x) * rng.standard_normal(x.size)
    return write_rig_recording(tmp / f"{name}.csv", u + U_OFFSET, y)


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    return load_rig(write_rig_file(tmp_path_factory.mktemp("rig") / "rig.yaml"))


@pytest.fixture(scope="module")
def cubic_friction(tmp_path_factory, rig):
    tmp = tmp_path_factory.mktemp("cf")
    rec = _record(tmp, "cf", cubic_N_per_m3=3e5, coulomb_N=2.0, friction_velocity_m_per_s=1e-3)
    return tmp, rec, diagnose_rig(rec, rig).json


def _integrate(doc: dict, u: np.ndarray, fs: float, R: int = 8) -> np.ndarray:
    """The document's equation by classical Runge-Kutta, written here (not the tool's simulator): the
    input band-limited to R x the rate (scipy's polyphase interpolation, as the document says), linear
    between those points; from rest; returns y0 + x at the samples."""
    m, K_, D_, g = doc["mass_kg"], doc["stiffness_N_per_m"], doc["damping_Ns_per_m"], doc["input_gain_N_per_unit"]
    k2, k3, k5 = doc["quadratic_N_per_m2"], doc["cubic_N_per_m3"], doc["quintic_N_per_m5"]
    c3, fc, vs = doc["cubic_damping_Ns3_per_m3"], doc["coulomb_N"], doc["friction_velocity_m_per_s"]
    if doc.get("input_delay_s"):  # u(t - tau): a phase shift of the record's DFT lines
        k = np.fft.rfftfreq(u.size)
        u = np.fft.irfft(np.fft.rfft(u) * np.exp(-2j * np.pi * k * doc["input_delay_s"] * fs), u.size)
    w = (g * scipy.signal.resample_poly(u - doc["input_offset"], R, 1)).tolist()
    h = 1.0 / (fs * R)

    def acc(x: float, v: float, f: float) -> float:
        return (f - D_ * v - K_ * x - k2 * x * x - k3 * x**3 - k5 * x**5 - c3 * v**3 - fc * np.tanh(v / vs)) / m

    x = v = 0.0
    out = np.empty(u.size)
    for i in range(u.size * R):
        if i % R == 0:
            out[i // R] = x
        f0, f2 = w[i], w[min(i + 1, len(w) - 1)]
        f1 = 0.5 * (f0 + f2)
        a1 = acc(x, v, f0)
        a2 = acc(x + 0.5 * h * v, v + 0.5 * h * a1, f1)
        a3 = acc(x + 0.5 * h * (v + 0.5 * h * a1), v + 0.5 * h * a2, f1)
        a4 = acc(x + h * (v + 0.5 * h * a2), v + h * a3, f2)
        x, v = x + h * (v + h * (a1 + a2 + a3) / 6), v + h * (a1 + 2 * a2 + 2 * a3 + a4) / 6
    return out + doc["output_offset"]


def test_final_model_simulates_to_the_reported_held_out_error(cubic_friction, rig, capsys):
    tmp, rec, doc = cubic_friction
    model = doc["final_model"]
    assert model["format"] == MODEL_FORMAT and model["sample_rate_hz"] == FS
    assert model["input_offset"] == pytest.approx(U_OFFSET, abs=3e-4)  # the offset the fit removed
    assert model["output"] == {"column": "x1", "unit": "V", "calibration": 1.0}
    held = model["held_out"]
    a, start, stop = held["start_sample"] - held["warmup_samples"], held["start_sample"], held["stop_sample"]
    from avis.recording import read_recording

    r = read_recording(rec)
    y_model = _integrate(model, r["u1"][a:stop], FS)[start - a:]
    err = r["x1"][start:stop] - y_model
    rms = float(np.sqrt(np.mean(err**2)))
    assert rms == pytest.approx(doc["time_domain"]["final"]["rms"], rel=0.01)
    assert rms == pytest.approx(held["rms"], rel=0.01)
    # Without the offsets the same model errs by the input offset through the static gain.
    bare = dict(model, input_offset=0.0, output_offset=0.0)
    bare_err = r["x1"][start:stop] - _integrate(bare, r["u1"][a:stop], FS)[start - a:]
    assert np.sqrt(np.mean(bare_err**2)) > 3 * rms
    # avis simulate --model reproduces it and prints the error in volts' prefix.
    dj = tmp / "diag.json"
    dj.write_text(json.dumps(doc, default=float))
    capsys.readouterr()
    assert main(["simulate", "--config", str(rig.path), "--model", str(dj), "--input", str(rec),
                 "--out", str(tmp / "sim.csv")]) == 0
    printed = capsys.readouterr().out
    assert f"rms {with_unit(held['rms'], 'V')}" in printed and "held-out window" in printed
    sim = read_recording(tmp / "sim.csv")
    # The written response is the model's (from the record's start; within the simulators' 0.1 % of the response).
    assert np.sqrt(np.mean((sim["x1"][start:stop] - y_model) ** 2)) < 1e-3 * np.std(y_model)


def test_cubic_spring_and_friction_are_both_named(cubic_friction):
    _, _, doc = cubic_friction
    found = {f["effect"]: f for f in doc["findings"]}
    assert set(found) == {"cubic_stiffness", "coulomb_friction"}, doc["verdict"]
    assert found["cubic_stiffness"]["parameters"]["k3_N_per_m3"]["value"] == pytest.approx(3e5, rel=0.03)
    assert found["coulomb_friction"]["parameters"]["force_N"]["value"] == pytest.approx(2.0, rel=0.05)
    assert "hardening" in found["cubic_stiffness"]["reading"] and "dry friction" in found["coulomb_friction"]["reading"]
    r = doc["residual"]
    assert r["noise_floor"] <= r["final"] < 1.3 * r["noise_floor"] and doc["unexplained"] == []


def test_asymmetric_spring_is_named_and_nothing_else(rig, tmp_path):
    doc = diagnose_rig(_record(tmp_path, "k2", quadratic_N_per_m2=2e3), rig).json
    assert [f["effect"] for f in doc["findings"]] == ["quadratic_stiffness"], doc["verdict"]
    k2 = doc["findings"][0]["parameters"]["k2_N_per_m2"]["value"]
    assert k2 == pytest.approx(2e3, rel=0.05)
    assert "asymmetric" in doc["findings"][0]["reading"]
    # The even spring shifts the mean deflection: the model's output offset carries it back.
    assert doc["time_domain"]["final"]["mean"] == pytest.approx(0.0, abs=0.2 * doc["time_domain"]["final"]["rms"])


def test_timing_offset_between_the_channels_is_named_with_the_cubic_spring(rig, tmp_path):
    """The measurement layer's timing offset (the output channel 0.4 samples late) next to the physics."""
    doc = diagnose_rig(_record(tmp_path, "late", cubic_N_per_m3=3e5, input_delay_s=0.4 / FS), rig).json
    found = {f["effect"]: f for f in doc["findings"]}
    assert set(found) == {"cubic_stiffness", "timing_offset"}, doc["verdict"]
    assert found["timing_offset"]["parameters"]["delay_s"]["value"] == pytest.approx(0.4 / FS, rel=0.02)
    assert found["cubic_stiffness"]["parameters"]["k3_N_per_m3"]["value"] == pytest.approx(3e5, rel=0.03)
    assert doc["final_model"]["input_delay_s"] == pytest.approx(0.4 / FS, rel=0.02)


def test_validate_scores_the_fit_on_a_second_recording(rig, tmp_path):
    fit_on = _record(tmp_path, "a", seed=3, cubic_N_per_m3=3e5)
    other = _record(tmp_path, "b", seed=8, cubic_N_per_m3=3e5)
    doc = diagnose_rig(fit_on, rig, validate=other).json
    v = doc["validation"]
    assert v["recording"] == str(other) and v["unit"] == "V"
    assert [f["effect"] for f in doc["findings"]] == ["cubic_stiffness"]
    # Same rig, same level: the final model errs on the other file as on its own held-out part,
    # near the noise, and far better than the linear model.
    assert v["final"]["nrmse"] == pytest.approx(doc["time_domain"]["final"]["nrmse"], rel=0.25)
    assert v["final"]["nrmse"] < 1.5 * v["noise_floor"] and v["final"]["nrmse"] < 0.2 * v["updated_linear"]["nrmse"]
    assert "b.csv (not used for any fit)" in doc["verdict"] and (" mV" in doc["verdict"] or " uV" in doc["verdict"])
    wrong = write_rig_recording(tmp_path / "wrong.csv", np.ones(3000), np.ones(3000), output="y1")
    with pytest.raises(DiagnosisError, match="reads column 'x1'"):
        diagnose_rig(fit_on, rig, validate=wrong)


def test_order_tests_refuse_noise_and_keep_a_small_real_term():
    rng = np.random.default_rng(0)
    n = 4000
    noise = scipy.signal.lfilter([1.0], [1.0, -0.9], rng.standard_normal(n))  # correlated, like a rig's error
    other = noise + 0.02 * rng.standard_normal(n)  # a model that only fits different noise
    assert held_out_test(noise, other, 1, 60)[1] > 1e-3 and held_out_test(other, noise, 1, 60)[1] > 1e-3
    real = noise + 0.3 * np.std(noise) * np.sin(np.arange(n) * 0.3)  # an effect the smaller model misses
    assert held_out_test(real, noise, 1, 60)[1] < 1e-4
    assert nested_f_test(110.0, 1000, 100.0, 999) < 1e-3 < nested_f_test(100.2, 1000, 100.0, 999)
    # The residual floor takes out what is a linear response to the input.
    u = rng.standard_normal(n)
    e = scipy.signal.lfilter([0.0, 0.5], [1.0, -0.5], u) + 0.1 * rng.standard_normal(n)
    assert residual_floor(u, e) == pytest.approx(0.1, rel=0.2)


def test_bad_model_documents_are_refused_naming_the_key(tmp_path):
    p = tmp_path / "m.json"
    p.write_text('{"format": "avis-diagnosis/1"}')
    with pytest.raises(ValueError, match="not an avis-rig-model/1 model"):
        read_model(p)
    p.write_text("{")
    with pytest.raises(ValueError, match=r"m.json:1: not JSON"):
        read_model(p)


_GOOD = {"format": MODEL_FORMAT, "output_kind": "disp", "mass_kg": 1.0, "stiffness_N_per_m": 5e3,
         "damping_Ns_per_m": 6.0, "input_gain_N_per_unit": 5e3, "input_offset": 0.0, "output_offset": 0.0,
         "sample_rate_hz": 250.0}


@settings(max_examples=20, deadline=None)
@given(key=st.sampled_from(sorted(k for k in _GOOD if k not in ("format", "output_kind"))),
       bad=st.one_of(st.text(max_size=3), st.none(), st.booleans(), st.just(float("nan")), st.just([1.0])))
def test_any_bad_number_in_a_model_is_named(key, bad):
    model, _ = read_model(dict(_GOOD))
    assert model.stiffness_N_per_m == 5e3
    with pytest.raises(ValueError, match=f"'{key}'"):
        read_model({**_GOOD, key: bad})


def test_validate_on_the_command_line(cubic_friction, rig, capsys):
    tmp, rec, _ = cubic_friction
    other = _record(tmp, "other", seed=9, cubic_N_per_m3=3e5, coulomb_N=2.0, friction_velocity_m_per_s=1e-3)
    dj, ij = tmp / "v.json", tmp / "i.json"
    assert main(["diagnose", str(rec), "--config", str(rig.path), "--validate", str(other), "--json", str(dj)]) == 0
    doc = json.loads(dj.read_text())
    assert doc["validation"]["recording"] == str(other) and doc["validation"]["final"]["nrmse"] < 0.02
    assert "other.csv (not used for any fit)" in capsys.readouterr().out
    assert main(["identify", str(rec), "--config", str(rig.path), "--validate", str(other), "--json", str(ij)]) == 0
    v = json.loads(ij.read_text())["validation"]
    # The linear rig identified from the FRF simulates the other file no better than its nonlinear
    # misfit allows, in volts and as NRMSE.
    assert v["unit"] == "V" and 0.02 < v["nrmse"] < 0.5 and v["rms"] > 0
    assert "not used for the fit" in capsys.readouterr().out


BASE_YAML = """format: avis-rig/1
rig: shaker-rig
kind: single_mount
single_mount:
  mass_kg: 1.0
  spring_stiffness_N_per_m: {k}
  actuator_damping_Ns_per_m: {d}
  input: base_accel
  output: accel
  fit: [k, Da]
"""


@pytest.mark.parametrize("k3", [0.0, 3e5])
def test_base_excited_rig_gets_the_nonlinear_candidates(k3, tmp_path):
    """A shaker under the mount (base acceleration in, the mass's accelerometer out): the relative
    motion z = x - d is force-driven by -m d'', so the time-domain path names the cubic spring."""
    from avis.config import parse_rig
    from avis.recording import write_recording

    rig = parse_rig(BASE_YAML.format(k=1.1 * K, d=1.3 * D), str(tmp_path / "shaker.yaml"))
    a_base = 0.01 * GAIN * ex.band_limited_noise(32, FS, BAND, seed=3).signal  # m/s^2: the force tests' level
    z_acc = simulate(RigModel(MASS, K, D, -MASS, cubic_N_per_m3=k3), a_base, FS, oversample=16, output="accel")
    y = a_base + z_acc
    y = y + 0.01 * np.std(z_acc) * np.random.default_rng(4).standard_normal(y.size)
    rec = write_recording(tmp_path / "shaker.csv", ["t", "b1", "y1"], np.column_stack([np.arange(y.size) / FS, a_base, y]),
                          FS, {"units": {"b1": "m/s^2", "y1": "m/s^2"}})
    doc = diagnose_rig(rec, rig).json
    assert doc["final_model"]["input_kind"] == "base_accel" and doc["final_model"]["input_gain_N_per_unit"] == -MASS
    # The updated linear K of a cubic rig is its best linear approximation (stiffer); the final one is K.
    assert doc["parameters"]["spring_stiffness_N_per_m"]["final" if k3 else "updated"] == pytest.approx(K, rel=0.005)
    if k3 == 0:
        assert doc["findings"] == [] and doc["unexplained"] == []
    else:
        assert [f["effect"] for f in doc["findings"]] == ["cubic_stiffness"], doc["verdict"]
        assert doc["findings"][0]["parameters"]["k3_N_per_m3"]["value"] == pytest.approx(k3, rel=0.05)
        from avis.tools.diagnosis.rig_model import simulate_recording

        sim = simulate_recording(doc, rec)  # the model document adds the base acceleration back
        assert sim["scores"]["held_out"]["rms"] == pytest.approx(doc["time_domain"]["final"]["rms"], rel=1e-6)
        assert np.std(sim["y"] - y) < 0.05 * np.std(z_acc)


SWEEP = {"clean": {}, "cubic_stiffness": {"cubic_N_per_m3": 3e5}, "quadratic_stiffness": {"quadratic_N_per_m2": 2e3},
         "cubic_stiffness+coulomb_friction": {"cubic_N_per_m3": 3e5, "coulomb_N": 2.0},
         "cubic_damping": {"cubic_damping_Ns3_per_m3": 2.0}, "timing_offset": {"input_delay_s": 0.4 / FS}}


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(SWEEP))
@pytest.mark.parametrize("kind", ["band_limited_noise", "random_multisine"])
def test_selection_over_seeds(case, kind, rig, tmp_path):
    """Six noise realisations and excitations each: every effect named, nothing more, clean stays clean."""
    for seed in range(6):
        gen = (ex.band_limited_noise(32, FS, BAND, seed=seed + 20) if kind == "band_limited_noise"
               else ex.multisine(1000, 8, FS, BAND, seed=seed + 20))
        u = 0.01 * gen.signal
        x = simulate(RigModel(MASS, K, D, GAIN, **SWEEP[case]), u, FS, oversample=16)
        doc = diagnose_rig(write_rig_recording(tmp_path / "r.csv", u, x, noise=0.01 * np.std(x), seed=seed + 50),
                           rig).json
        named = sorted(f["effect"] for f in doc["findings"])
        assert named == ([] if case == "clean" else sorted(case.split("+"))), (seed, doc["verdict"])
        assert doc["unexplained"] == [] and doc["residual"]["final"] < 1.2 * doc["residual"]["noise_floor"]


def test_errors_are_stated_in_the_recorded_units_with_a_prefix():
    assert with_unit(4.08e-4, "V") == "0.408 mV" and with_unit(-1.9e-6, "V") == "-1.9 uV"
    assert with_unit(0.068, "m/s^2") == "68 mm/s^2" and with_unit(0.068, "mm/s^2") == "0.068 mm/s^2"
    assert with_unit(0.5, "") == "0.5" and with_unit(0.0, "V") == "0 V"
