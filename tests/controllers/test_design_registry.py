"""A new controller design is one module: registered from here, it is validated from the payload
file, designed, checked, listed by ``avis design`` and run as a mode in the lockstep loop, with no
other module edited; unregistered afterwards, it is gone everywhere."""
from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from avis.config import ConfigError, default_config_path, parse_payload
from avis.config.schema import Section
from avis.config.schema_controllers import opt
from avis.controllers import registry
from avis.controllers.checks import Check, margin_checks
from avis.controllers.registry import DesignContext, DesignEntry, Realization

BASE = default_config_path().read_text(encoding="utf-8")
HEAD = BASE.split("# controllers:")[0]
RATE = 2000.0
GAIN_KG = 0.5

# ---------------------------------------------------------------- the toy design (one "file")
TOY_SCHEMA = Section({"gain_kg": opt("float", "force per measured acceleration [N/(m/s^2)]", 0.0, ge=0, le=50)},
                     required=False)


@dataclass(frozen=True)
class ToySpec:
    """Acceleration feedback f = -gain_kg * a on every channel (added apparent mass)."""

    gain_kg: float = 0.0


def toy_design(ctx: DesignContext, spec: ToySpec) -> Realization:
    # One idle state (the fused step object needs one): v = D y with D = -gain I.
    z = np.zeros((1, 4))
    return Realization(np.zeros((1, 1)), z, z.T.copy(), -spec.gain_kg * np.eye(4) * ctx.sensor_mask, z.copy(), spec)


def toy_checks(a) -> list[Check]:
    return [Check("toy gain margin count", len(a.loop_at_a_time), "== 4", len(a.loop_at_a_time) == 4)] \
        + margin_checks(a)


TOY = DesignEntry(name="toy_mass", label="toy added mass", section="toy_mass", schema=TOY_SCHEMA, spec_type=ToySpec,
                  design=toy_design, checks=toy_checks, report=lambda spec: {"design": {"gain_kg": spec.gain_kg}})


@pytest.fixture
def toy():
    registry.register(TOY)
    try:
        yield TOY
    finally:
        registry.unregister(TOY.name)


def toy_payload(block: str = f"  toy_mass:\n    gain_kg: {GAIN_KG}\n") -> str:
    return HEAD + "controllers:\n" + block


# ---------------------------------------------------------------- the tests
def test_toy_section_is_validated_from_the_payload_file(toy):
    from avis.controllers import specs_from_config

    specs = specs_from_config(parse_payload(toy_payload(), "toy.yaml"), RATE)
    assert specs.toy_mass == ToySpec(GAIN_KG)
    assert specs_from_config(parse_payload(HEAD, "bare.yaml"), RATE).toy_mass == ToySpec()  # the default
    with pytest.raises(ConfigError) as exc:
        parse_payload(toy_payload("  toy_mass:\n    gain_kg: -1\n"), "neg.yaml")
    assert exc.value.key == "controllers.toy_mass.gain_kg" and "neg.yaml" in str(exc.value)
    with pytest.raises(ConfigError) as exc:
        parse_payload(toy_payload("  toy_mass:\n    gain: 1\n"), "typo.yaml")
    assert exc.value.key == "controllers.toy_mass.gain"


def test_toy_is_designed_checked_and_reported(toy):
    from avis.controllers import design_controllers

    ds = design_controllers(parse_payload(toy_payload(), "toy.yaml"), rate_hz=RATE)
    assert ds.names[-1] == "toy_mass" and ds.names[:3] == ("loop_shaping", "pole_placement", "lqg")
    d = ds["toy_mass"]
    assert d.ok, d.failures
    assert [c.name for c in d.checks][:2] == ["spectral radius of the sampled loop", "toy gain margin count"]
    rep = ds.report["designs"]["toy_mass"]
    assert rep["design"] == {"gain_kg": GAIN_KG} and rep["stable"]
    ctrl = ds.make("toy_mass")
    y = np.array([0.1, -0.2, 0.3, -0.4])
    np.testing.assert_allclose(ctrl.step(y), -GAIN_KG * y)


def test_toy_is_listed_by_avis_design(toy, tmp_path, capsys):
    from avis.cli.main import main

    cfg = tmp_path / "toy.yaml"
    cfg.write_text(toy_payload())
    assert main(["design", "--config", str(cfg), "--rate", "2000", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "toy_mass: OK" in out and "loop_shaping: OK" in out


def test_toy_runs_as_a_mode_in_the_lockstep_loop(toy):
    from avis.drivers.sim.driver import SimDriver
    from avis.runtime.bundle import ACTIVE_MODES, ALL_MODES, FEEDFORWARD_MODES, prepare_bundle
    from avis.runtime.clock import SimClock
    from avis.runtime.loop import ControlLoop
    from avis.runtime.settings import runtime_settings

    assert ALL_MODES["toy_mass"] == "toy_mass" and "toy_mass" in ACTIVE_MODES
    assert FEEDFORWARD_MODES["toy_mass+ff"] == ("toy_mass", "model")
    cfg = parse_payload(toy_payload(), "toy.yaml")
    bundle = prepare_bundle(cfg, RATE)
    assert "toy_mass" in bundle.available() and "toy_mass+ff" in bundle.available()
    drv = SimDriver(cfg, RATE, seed=3)
    drv.activate()
    try:
        loop = ControlLoop(drv, bundle, runtime_settings(cfg, RATE), SimClock())
        loop.run(10)
        fut = loop.set_mode("toy_mass")
        loop.run_for(0.5)
        assert fut.result(timeout=0)["changed"]
        assert loop.status()["mode"] == "toy_mass" and loop.supervisor.fault is None
        f = np.array(loop.limiter.out)
        assert np.abs(f).max() > 0.0
        # After the bumpless start's hand-over the force is -gain * the reading (within the limits).
        np.testing.assert_allclose(f, -GAIN_KG * loop.last_y, rtol=1e-9, atol=1e-12)
    finally:
        drv.close()


def test_unregistered_toy_is_gone(toy):
    from avis.runtime.bundle import ALL_MODES

    registry.unregister("toy_mass")
    assert "toy_mass" not in registry.names() and "toy_mass" not in ALL_MODES
    with pytest.raises(ConfigError) as exc:
        parse_payload(toy_payload(), "toy.yaml")
    assert exc.value.key == "controllers.toy_mass"


def test_a_payload_read_before_the_designs_are_imported_is_checked_when_they_are():
    """Config cannot import the controllers: their sections are kept and checked on first use."""
    code = (
        "import sys\n"
        "from avis.config import parse_payload, default_config_path\n"
        "head = default_config_path().read_text().split('# controllers:')[0]\n"
        "cfg = parse_payload(head + 'controllers:\\n  loop_shaping:\\n    bandwith_hz: 20\\n', 'typo.yaml')\n"
        "assert not any(m.startswith('avis.controllers') for m in sys.modules)\n"
        "from avis.config import ConfigError\n"
        "from avis.controllers import specs_from_config\n"
        "try:\n"
        "    specs_from_config(cfg, 2000.0)\n"
        "except ConfigError as exc:\n"
        "    print(exc.key, exc.line)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=Path(__file__).parent).stdout.split()
    assert out == ["controllers.loop_shaping.bandwith_hz", str(HEAD.count("\n") + 3)]
