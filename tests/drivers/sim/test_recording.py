"""Open-loop recordings from the simulated plant (``avis simulate`` and simulate_recording)."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from avis.config import load_payload
from avis.drivers.sim import CubicStiffness, FloorSettings, SimSettings, SimulatedPlant, TrueParameters
from avis.drivers.sim.recording import Excitation, simulate_recording
from avis.cli.main import main
from avis.recording import read_recording, standard_columns

CFG = load_payload()


def test_recording_format_meta_and_truth(tmp_path):
    st = SimSettings(truth=TrueParameters(spring_stiffness_N_per_m=7282.0)).with_effects(CubicStiffness(1e9))
    path = simulate_recording(CFG, st, 3.0, 1000.0, Excitation("random", 2.0, (1, 2, 4)), 7, tmp_path / "r.csv")
    rec = read_recording(path)
    assert rec.columns == tuple(standard_columns(("u", "y", "b", "e")))
    assert rec.sample_rate_hz == 1000.0 and rec.n_samples == 3000
    m = rec.meta
    assert m["mode"] == "open_loop" and m["excitation"] == ["u1", "u2", "u3", "u4"] and m["payload"] == "default"
    assert m["truth"]["parameters"] == {"spring_stiffness_N_per_m": 7282.0}
    assert m["truth"]["effects"] == [{"effect": "cubic_stiffness", "channel": None,
                                      "parameters": {"k3_N_per_m3": 1e9}}]
    np.testing.assert_array_equal(rec.signals("u"), rec.signals("e"))
    # Three level segments at 2, 4, 8 N rms.
    u = rec.signals("u")
    rms = [u[a:b].std() for a, b in ((0, 1000), (1000, 2000), (2000, 3000))]
    np.testing.assert_allclose(rms, [2.0, 4.0, 8.0], rtol=0.06)
    assert [s["force_rms_N"] for s in m["level_segments"]] == [2.0, 4.0, 8.0]


def test_recording_reproduces_the_plant_and_seed(tmp_path):
    st = SimSettings(floor=FloorSettings(kind="none"), noise_m_per_s2_rms=0.0, quantize=False)
    a = read_recording(simulate_recording(CFG, st, 1.0, 2000.0, "random", 3, tmp_path / "a.csv"))
    b = read_recording(simulate_recording(CFG, st, 1.0, 2000.0, "random", 3, tmp_path / "b.csv"))
    np.testing.assert_array_equal(a.data, b.data)
    y, _ = SimulatedPlant(CFG, 2000.0, st).run(a.signals("u"))
    # The file keeps 9 significant digits of u and y.
    np.testing.assert_allclose(a.signals("y"), y, rtol=0, atol=1e-7 * np.abs(y).max())


def test_h1_from_a_recording_matches_the_exact_sampled_frf(tmp_path):
    """Independent random forces on all four actuators, noise and floor on: MIMO H1."""
    path = simulate_recording(CFG, SimSettings(), 30.0, 2000.0, Excitation("random", 1.0), 1, tmp_path / "h.csv")
    rec = read_recording(path)
    u, y = rec.signals("u"), rec.signals("y")
    nper = 2048
    f, _ = scipy.signal.csd(u[:, 0], u[:, 0], fs=2000.0, nperseg=nper)
    Guu = np.array([[scipy.signal.csd(u[:, j], u[:, i], fs=2000.0, nperseg=nper)[1] for j in range(4)] for i in range(4)])
    Gyu = np.array([[scipy.signal.csd(u[:, j], y[:, i], fs=2000.0, nperseg=nper)[1] for j in range(4)] for i in range(4)])
    H = np.einsum("ijf,fjk->fik", Gyu, np.linalg.inv(Guu.transpose(2, 0, 1)))
    sel = (f > 20) & (f < 500)
    exact = SimulatedPlant(CFG, 2000.0, SimSettings()).frf(f[sel])[:, :4]
    rel = np.abs(H[sel] - exact) / np.abs(exact).max(axis=(1, 2), keepdims=True)
    assert np.median(rel) < 0.03


@pytest.mark.parametrize("kind", ["multisine", "sweep"])
def test_multisine_and_sweep_excitations(kind):
    rng = np.random.default_rng(0)
    u, seg = Excitation(kind, 1.5, (1, 3)).forces(8000, 2000.0, rng)

    def rms(x):  # over the driven samples (a sweep drives one actuator at a time)
        return np.sqrt(np.mean(x[np.abs(x) > 0] ** 2))

    assert rms(u[:4000]) == pytest.approx(1.5, rel=0.1) and rms(u[4000:]) == pytest.approx(4.5, rel=0.1)
    if kind == "sweep":
        assert (np.count_nonzero(np.abs(u) > 1e-12, axis=1) <= 1).all()
    else:
        c = np.corrcoef(u.T)
        assert np.abs(c[np.triu_indices(4, 1)]).max() < 0.1


def test_forces_beyond_the_limit_are_clipped_and_said(tmp_path):
    path = simulate_recording(CFG, None, 0.5, 1000.0, Excitation("random", 15.0), 0, tmp_path / "c.csv")
    rec = read_recording(path)
    assert np.abs(rec.signals("u")).max() == pytest.approx(20.0)
    assert "clipped" in rec.meta["notes"]


def test_cli_simulate_with_effects_and_truth(tmp_path, capsys):
    out = tmp_path / "cli.csv"
    rc = main(["simulate", "--out", str(out), "--duration", "2", "--rate", "1000", "--levels", "1,2",
               "--effect", "time_delay:delay_s=0.0013", "--effect", "sensor_gain:channel=2,gain=1.05",
               "--true", "k=7282,ka=10200,Da=20.7", "--floor", "sine", "--seed", "4"])
    assert rc == 0
    rec = read_recording(out)
    truth = rec.meta["truth"]
    assert {e["effect"] for e in truth["effects"]} == {"time_delay", "sensor_gain"}
    assert truth["parameters"]["actuator_stiffness_N_per_m"] == 10200.0
    assert truth["floor"]["kind"] == "sine"
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize("args, message", [
    (["--effect", "time_delay:delay=1"], "unknown parameter"),
    (["--true", "kk=5"], "--true"),
    (["--duration", "-1"], "duration"),
])
def test_cli_simulate_bad_input_exits_2(tmp_path, capsys, args, message):
    rc = main(["simulate", "--out", str(tmp_path / "x.csv")] + args)
    assert rc == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()


@pytest.mark.slow
def test_sixty_second_recording_benchmark(tmp_path, benchmark):
    """A 60 s, 2 kHz open-loop recording with three levels."""
    path = tmp_path / "b.csv"
    benchmark.pedantic(simulate_recording, args=(CFG, SimSettings(), 60.0, 2000.0, Excitation("random", 1.0, (1, 2, 4)),
                                                 0, path), rounds=1, iterations=1)
    assert read_recording(path).n_samples == 120000
