"""Rig diagnosis (tools/diagnosis/rig.py): under every excitation kind a concealed effect is found
with its parameter, clean rigs stay clean, and physics outside the library ends in `unexplained`."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.signal

from avis.config import load_rig
from avis.tools.diagnosis.diagnose import DiagnosisError, diagnose_rig
from avis.tools.identification import excitation as ex
from tests.tools.rig_data import D, FS, GAIN, K, MASS, simulate_rig, write_rig_file, write_rig_recording

BAND = (0.5, 60.0)
K3 = 3e5
AMPLITUDE = 0.01
EXCITATIONS = {
    "random_multisine": lambda: ex.multisine(1000, 8, FS, BAND, seed=1),
    "schroeder_multisine": lambda: ex.multisine(1000, 8, FS, BAND, phases="schroeder"),
    "odd_multisine": lambda: ex.multisine(1000, 8, FS, BAND, odd=True, skip_fraction=1 / 3, seed=2),
    "swept_sine": lambda: ex.swept_sine(32, FS, (1.0, 60.0)),
    "band_limited_noise": lambda: ex.band_limited_noise(32, FS, BAND, seed=3),
    "rising_noise": lambda: ex.rising_noise(32, FS, BAND, seed=4),
}


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    return load_rig(write_rig_file(tmp_path_factory.mktemp("rig") / "rig.yaml"))


def _recording(tmp: Path, name: str, u: np.ndarray, x: np.ndarray, noise: float = 0.01) -> Path:
    return write_rig_recording(tmp / f"{name}.csv", u, x, noise=noise * np.std(x), seed=5)


@pytest.mark.parametrize("kind", sorted(EXCITATIONS))
def test_cubic_spring_found_under_every_excitation(kind, rig, tmp_path):
    u = AMPLITUDE * EXCITATIONS[kind]().signal
    x = simulate_rig(u, k3=K3)
    doc = diagnose_rig(_recording(tmp_path, kind, u, x), rig).json
    assert [f["effect"] for f in doc["findings"]] == ["cubic_stiffness"]
    k3 = doc["findings"][0]["parameters"]["k3_N_per_m3"]
    assert k3["value"] == pytest.approx(K3, rel=0.03)
    assert abs(k3["value"] - K3) < 4 * k3["std"] + 0.01 * K3
    r = doc["residual"]
    assert r["final"] < 0.2 * r["parameters_updated"]  # the time-domain fit improves clearly
    # The floor is the noise the test added (1 % of the whole record's rms), on the held-out scale,
    # whether or not the input repeats (the old floor of a non-periodic record counted the cubic
    # spring's distortion as noise: 5.1 % for the sweep, whose true noise here is 1.1 %).
    true_floor = 0.01 * np.std(x) / np.std(x[(2 * x.size) // 3:])
    assert r["noise_floor"] == pytest.approx(true_floor, rel=0.3)
    # A sweep's held-out third lies above the resonance, where a model fitted to the sweep's slow
    # part errs 2.8 x the noise (before: 2.96 % against the inflated 5.1 %, now against 1.06 %).
    assert r["final"] < (3.0 if kind == "swept_sine" else 1.6) * r["noise_floor"] and doc["unexplained"] == []
    final = doc["parameters"]["spring_stiffness_N_per_m"]["final"]
    assert final == pytest.approx(K, rel=0.02)
    if kind == "odd_multisine":
        # The skipped odd lines catch the cubic spring's odd-order distortion inside the band.
        bla = doc["excitation"]["bla"]
        assert bla["nonlinear"] and bla["distortion"]["odd_in_band"]["fraction_above_10x"] > 0.3
        assert bla["distortion"]["even_in_band"]["fraction_above_10x"] < 0.1


@pytest.mark.parametrize("kind", ["random_multisine", "band_limited_noise", "swept_sine"])
def test_linear_rig_stays_clean_and_its_parameters_are_updated(kind, rig, tmp_path):
    u = AMPLITUDE * EXCITATIONS[kind]().signal
    doc = diagnose_rig(_recording(tmp_path, kind, u, simulate_rig(u)), rig).json
    assert doc["findings"] == [] and doc["unexplained"] == []
    p = doc["parameters"]
    assert p["spring_stiffness_N_per_m"]["updated"] == pytest.approx(K, rel=0.005)
    assert p["input_gain_N_per_unit"]["updated"] == pytest.approx(GAIN, rel=0.005)
    assert p["actuator_damping_Ns_per_m"]["updated"] == pytest.approx(D, rel=0.05)
    r = doc["residual"]
    if kind != "swept_sine":  # a sweep's held-out last third lies above the resonance, where the start is close
        assert r["nominal"] > 5 * r["parameters_updated"]  # the nominal file is 10-30 % off
    assert r["parameters_updated"] < 1.3 * r["noise_floor"]
    if "multisine" in kind:
        assert not doc["excitation"]["bla"]["nonlinear"]


def test_dry_friction_is_found_with_its_force(rig, tmp_path):
    u = AMPLITUDE * EXCITATIONS["band_limited_noise"]().signal
    doc = diagnose_rig(_recording(tmp_path, "friction", u, simulate_rig(u, fc=2.0, v_s=1e-3)), rig).json
    assert [f["effect"] for f in doc["findings"]] == ["coulomb_friction"]
    assert doc["findings"][0]["parameters"]["force_N"]["value"] == pytest.approx(2.0, rel=0.05)


def test_a_payload_resonance_is_unexplained_in_its_band(rig, tmp_path):
    """A second mass on its own mount (30 Hz) is outside the rig's library: no effect may claim it."""
    u = AMPLITUDE * EXCITATIONS["band_limited_noise"]().signal
    m2, f2, z2 = 0.1, 30.0, 0.03
    k2, c2 = m2 * (2 * np.pi * f2) ** 2, 2 * z2 * np.sqrt(m2 * (2 * np.pi * f2) ** 2 * m2)
    A = np.array([[0, 1, 0, 0], [-(K + k2) / MASS, -(D + c2) / MASS, k2 / MASS, c2 / MASS],
                  [0, 0, 0, 1], [k2 / m2, c2 / m2, -k2 / m2, -c2 / m2]])
    B = np.array([[0.0], [GAIN / MASS], [0.0], [0.0]])
    R = 16
    sysd = scipy.signal.cont2discrete((A, B, np.array([[1.0, 0, 0, 0]]), np.zeros((1, 1))), 1 / (FS * R), method="foh")
    _, y, _ = scipy.signal.dlsim(sysd[:4] + (1 / (FS * R),), scipy.signal.resample_poly(u, R, 1))
    doc = diagnose_rig(_recording(tmp_path, "payload", u, y[::R, 0]), rig).json
    assert doc["findings"] == []
    assert doc["unexplained"], doc["verdict"]
    assert any(b["band_hz"][0] <= 30.0 <= b["band_hz"][1] + 1.0 for b in doc["unexplained"])
    assert doc["unexplained"][0]["ratio_to_noise"] > 3 and "does not explain" in doc["verdict"]


def test_unusable_rig_input_is_refused(rig, tmp_path):
    u = AMPLITUDE * EXCITATIONS["band_limited_noise"]().signal
    x = simulate_rig(u)
    short = _recording(tmp_path, "short", u[:500], x[:500])
    with pytest.raises(DiagnosisError, match="too few"):
        diagnose_rig(short, rig)
    wrong = write_rig_recording(tmp_path / "wrong.csv", u, x, output="y1")
    with pytest.raises(DiagnosisError, match="reads column 'x1'"):
        diagnose_rig(wrong, rig)


def test_sidecar_calibration_is_applied_and_checked(rig, tmp_path):
    """A recording in millivolts with `calibration: {x1: 1.0e-3}` diagnoses like the one in volts."""
    import yaml

    u = AMPLITUDE * EXCITATIONS["band_limited_noise"]().signal
    x = simulate_rig(u, k3=K3)
    volts = diagnose_rig(_recording(tmp_path, "volts", u, x), rig).json
    path = write_rig_recording(tmp_path / "mv.csv", u, 1e3 * x, noise=1e3 * 0.01 * np.std(x), seed=5)
    side = path.with_suffix(".yaml")
    meta = yaml.safe_load(side.read_text())
    meta["calibration"] = {"x1": 1.0e-3}
    side.write_text(yaml.safe_dump(meta))
    mv = diagnose_rig(path, rig).json
    k3v, k3m = (d["findings"][0]["parameters"]["k3_N_per_m3"]["value"] for d in (volts, mv))
    assert k3m == pytest.approx(k3v, rel=1e-6)
    meta["calibration"] = {"x1": 0}
    side.write_text(yaml.safe_dump(meta))
    with pytest.raises(DiagnosisError, match="calibration for 'x1'"):
        diagnose_rig(path, rig)


@pytest.mark.parametrize("kind", ["band_limited_noise", "odd_multisine"])
def test_cubic_spring_found_with_an_accelerometer(kind, tmp_path):
    from avis.config import parse_rig
    from avis.tools.identification.rig_fit import RigModel, simulate
    from tests.tools.rig_data import RIG_YAML

    rig = parse_rig(RIG_YAML.format(k=1.1 * K, d=1.3 * D, g=0.9 * GAIN).replace("output: disp", "output: accel"),
                    str(tmp_path / "acc.yaml"))
    u = AMPLITUDE * EXCITATIONS[kind]().signal
    for k3 in (0.0, K3):
        a = simulate(RigModel(MASS, K, D, GAIN, cubic_N_per_m3=k3), u, FS, oversample=16, output="accel")
        path = write_rig_recording(tmp_path / f"acc_{k3}.csv", u, a, noise=0.01 * np.std(a), seed=5, output="y1")
        doc = diagnose_rig(path, rig).json
        if k3 == 0:
            assert doc["findings"] == [] and doc["unexplained"] == []
            assert doc["parameters"]["spring_stiffness_N_per_m"]["updated"] == pytest.approx(K, rel=0.005)
        else:
            assert [f["effect"] for f in doc["findings"]] == ["cubic_stiffness"]
            assert doc["findings"][0]["parameters"]["k3_N_per_m3"]["value"] == pytest.approx(K3, rel=0.05)
            assert doc["residual"]["final"] < 1.6 * doc["residual"]["noise_floor"]
