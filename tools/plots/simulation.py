"""The figures of docs/simulation.md, regenerated with ``python -m avis.tools.plots.simulation DIR``.

1. ``simulation_frf.png``: a 60 s simulated recording (noise, floor, random force on all four
   actuators) analysed with MIMO H1, against the seed model's G_sys (eq. 39) with the one
   sample of delay the readings carry, and against the simulator's exact sampled FRF.
2. ``simulation_effects.png``: the signature of each switchable effect on the FRF.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import scipy.signal

from avis.config import load_payload
from avis.plant import G_sys, TWIST_PATTERN

from avis.drivers.sim.plant import SimulatedPlant
from avis.drivers.sim.settings import (
    ActuatorGain, ActuatorLag, ComOffset, CoulombFriction, CubicStiffness, FloorSettings, PlateFlex, SensorHighpass,
    SimSettings, TimeDelay,
)

RATE = 2000.0


def _h1(u: np.ndarray, y: np.ndarray, nper: int = 2048) -> tuple[np.ndarray, np.ndarray]:
    """MIMO H1 = G_yu G_uu^-1 per line, spectra from scipy.signal.csd (csd(x, y) = E[X* Y])."""
    f, _ = scipy.signal.csd(u[:, 0], u[:, 0], fs=RATE, nperseg=nper)
    nu, ny = u.shape[1], y.shape[1]
    Guu = np.array([[scipy.signal.csd(u[:, j], u[:, i], fs=RATE, nperseg=nper)[1] for j in range(nu)] for i in range(nu)])
    Gyu = np.array([[scipy.signal.csd(u[:, j], y[:, i], fs=RATE, nperseg=nper)[1] for j in range(nu)] for i in range(ny)])
    return f, np.einsum("ijf,fjk->fik", Gyu, np.linalg.inv(Guu.transpose(2, 0, 1)))


def figure_frf(path: Path) -> Path:
    import matplotlib.pyplot as plt

    cfg = load_payload()
    plant = SimulatedPlant(cfg, RATE, SimSettings(), seed=1)
    u = np.random.default_rng(1).standard_normal((int(RATE * 60), 4))
    y, _ = plant.run(u)
    f, H = _h1(u, y)
    sel = (f >= 1) & (f <= 800)
    fm = np.logspace(0, np.log10(800), 600)
    G = G_sys(cfg.table, fm) * np.exp(-2j * np.pi * fm / RATE)[:, None, None]
    Hs = plant.frf(fm)[:, :4]
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    for col, (i, j, name) in enumerate(((0, 0, "y1 / u1 (collocated)"), (2, 0, "y3 / u1 (across)"))):
        ax_m, ax_p = axes[0, col], axes[1, col]
        ax_m.loglog(f[sel], np.abs(H[sel, i, j]), ".", ms=3, color="0.5", label="H1 from 60 s simulated recording")
        ax_m.loglog(fm, np.abs(G[:, i, j]), "-", lw=2, color="C0", label="seed model G_sys (eq. 39) x e^(-jwT)")
        ax_m.loglog(fm, np.abs(Hs[:, i, j]), "--", lw=1.2, color="C3", label="simulator's exact sampled FRF")
        ax_p.semilogx(f[sel], np.degrees(np.angle(H[sel, i, j])), ".", ms=3, color="0.5")
        ax_p.semilogx(fm, np.degrees(np.angle(G[:, i, j])), "-", lw=2, color="C0")
        ax_p.semilogx(fm, np.degrees(np.angle(Hs[:, i, j])), "--", lw=1.2, color="C3")
        ax_m.set_title(name)
        ax_m.set_ylabel("|H| [m/s^2 / N]")
        ax_p.set_ylabel("phase [deg]")
        ax_p.set_xlabel("frequency [Hz]")
        ax_p.set_ylim(-190, 190)
        for ax in (ax_m, ax_p):
            ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].legend(loc="lower right", fontsize=8)
    fig.suptitle("Simulated plant vs the seed model: default payload, 2 kHz, sensor noise 1e-4 m/s^2, floor 0.01 m/s^2")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_effects(path: Path) -> Path:
    import matplotlib.pyplot as plt

    cfg = load_payload()
    quiet = SimSettings(floor=FloorSettings(kind="none"), noise_m_per_s2_rms=0.0, quantize=False)
    f = np.logspace(0, np.log10(600), 500)
    H0 = SimulatedPlant(cfg, RATE, quiet).frf(f)[:, :4]

    def ratio(effect, i=0, j=0):
        return SimulatedPlant(cfg, RATE, quiet.with_effects(effect)).frf(f)[:, i, j] / H0[:, i, j]

    fig, axes = plt.subplots(2, 3, figsize=(14, 7.5))
    ax = axes[0, 0]
    for eff, lab in ((TimeDelay(0.0013), "time_delay 1.3 ms"), (ActuatorLag(80.0), "actuator_lag 80 Hz"),
                     (SensorHighpass(2.0), "sensor_highpass 2 Hz")):
        ax.semilogx(f, np.degrees(np.unwrap(np.angle(ratio(eff)))), label=lab)
    ax.set_title("phase of H_effect / H (y1/u1)")
    ax.set_ylabel("[deg]")
    ax.legend(fontsize=8)
    ax = axes[0, 1]
    for eff, lab in ((TimeDelay(0.0013), "time_delay 1.3 ms"), (ActuatorLag(80.0), "actuator_lag 80 Hz"),
                     (SensorHighpass(2.0), "sensor_highpass 2 Hz")):
        ax.semilogx(f, 20 * np.log10(np.abs(ratio(eff))), label=lab)
    ax.set_title("magnitude of H_effect / H (y1/u1)")
    ax.set_ylabel("[dB]")
    ax.set_ylim(-12, 3)
    ax = axes[0, 2]
    gains = (SimulatedPlant(cfg, RATE, quiet.with_effects(ActuatorGain(2, 0.9))).frf(np.array([10.0]))[0, :4]
             / SimulatedPlant(cfg, RATE, quiet).frf(np.array([10.0]))[0, :4])
    im = ax.imshow(np.abs(gains), vmin=0.85, vmax=1.05, cmap="viridis")
    ax.set_title("actuator_gain ch 2 = 0.9:\n|H_effect / H| scales column 2")
    ax.set_xticks(range(4), [f"u{j}" for j in range(1, 5)])
    ax.set_yticks(range(4), [f"y{i}" for i in range(1, 5)])
    fig.colorbar(im, ax=ax, fraction=0.046)
    # Twist: the combination a rigid plate cannot produce, excited by the twist force pattern.
    ax = axes[1, 0]
    ff = np.linspace(50, 500, 900)
    tw = TWIST_PATTERN / 4
    Hf = SimulatedPlant(cfg, RATE, quiet.with_effects(PlateFlex(309.0, 0.04))).frf(ff)[:, :4]
    ax.semilogy(ff, np.abs(np.einsum("i,fij,j->f", tw, Hf, tw * 4)), label="plate_flex 309 Hz, 4 %")
    ax.set_title("twist (y1-y2+y3-y4)/4 per twist force pattern\n(rigid plate: exactly zero)")
    ax.set_xlabel("frequency [Hz]")
    ax.legend(fontsize=8)
    ax = axes[1, 1]
    Hc = SimulatedPlant(cfg, RATE, quiet.with_effects(ComOffset(0.03, -0.02))).frf(f)[:, :4]
    heave_in = np.ones(4)
    pitch_out = np.array([-1, -1, 1, 1]) / 4
    ax.loglog(f, np.abs(pitch_out @ Hc @ heave_in), label="com_offset (30, -20) mm")
    ax.set_title("pitch response to a heave force pattern\n(nominal, CoM at the centroid: exactly zero)")
    ax.set_xlabel("frequency [Hz]")
    ax.legend(fontsize=8)
    ax = axes[1, 2]
    levels = (0.5, 1, 2, 4, 8)

    def peaks(settings):
        out = []
        for lev in levels:
            p = SimulatedPlant(cfg, RATE, settings, seed=1)
            uu = np.random.default_rng(1).standard_normal((int(RATE * 12), 1)) * lev * np.ones(4)
            yy, _ = p.run(uu)
            fr, H = _h1(uu[:, :1], yy.mean(axis=1, keepdims=True), 4096)
            s = (fr > 5) & (fr < 20)
            out.append((fr[s][np.argmax(np.abs(H[s, 0, 0]))], np.abs(H[s, 0, 0]).max()))
        return np.array(out)

    lin = peaks(quiet)
    cub = peaks(quiet.with_effects(CubicStiffness(1e11)))
    fri = peaks(quiet.with_effects(CoulombFriction(0.1)))
    ax.plot(levels, cub[:, 0], "o-", color="C0", label="cubic_stiffness 1e11 N/m^3: peak frequency")
    ax.set_ylabel("heave resonance [Hz]", color="C0")
    ax2 = ax.twinx()
    ax2.plot(levels, fri[:, 1] / lin[:, 1], "s-", color="C1", label="coulomb_friction 0.1 N: resonant gain / linear")
    ax2.set_ylabel("resonant gain / linear plant", color="C1")
    ax2.set_ylim(0, 1.1)
    ax.set_xscale("log")
    ax.set_xticks(levels, [f"{v:g}" for v in levels])
    ax.minorticks_off()
    ax.set_xlabel("force level [N rms per actuator, all four in phase]")
    ax.set_title("level dependence: springs stiffen, friction damps low levels")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="center left")
    for a in axes.flat:
        a.grid(True, which="both", alpha=0.3)
    for a in axes[0, :2]:
        a.set_xlabel("frequency [Hz]")
    fig.suptitle("Signatures of the simulator's switchable physics (default payload, 2 kHz, exact sampled FRFs)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    out = Path((argv or sys.argv[1:] or ["docs"])[0])
    out.mkdir(parents=True, exist_ok=True)
    for p in (figure_frf(out / "simulation_frf.png"), figure_effects(out / "simulation_effects.png")):
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
