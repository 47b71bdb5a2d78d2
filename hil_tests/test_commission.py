"""Commissioning end to end in lockstep: the daemon's own request handling against the simulated
plant whose truth is the seed's pre-update table, starting from config/default.yaml.

Done when (issue 11): parameters within 1 % with the std covering the error, the updated
controllers pass their checks (on the model and on the measured FRFs), the measured active peak
transmissibility within 1 dB of the prediction; Ctrl-C leaves the table passive.
"""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from avis.workflows.commissioning import STEPS, Options, Session
from avis.config import load_payload
from avis.recording import read_recording

from conftest import CONFIG
from lockstep_table import LockstepTable

pytestmark = pytest.mark.hil
TRUTH = {"k": 7282.0, "ka": 10200.0, "Da": 20.7}
#: Accelerometer offsets of a MEMS sensor (1-2 cm/s^2): the swapped-in controller must start in
#: their steady state (avis.runtime.offset, the swap's quiet window), or its 0.02 Hz high-pass
#: and leak see a step and the forces saturate within seconds.
OFFSETS = [0.01, -0.02, 0.015, 0.005, -0.01, 0.02, 0.005, -0.015]
TRUTH_YAML = ("\nsimulation:\n  truth:\n    spring_stiffness_N_per_m: 7282\n    actuator_stiffness_N_per_m: 10200\n"
              "    actuator_damping_Ns_per_m: 20.7\n"
              f"  sensor_lowfreq:\n    offset_m_per_s2: {OFFSETS}\n")


def table_config(tmp: Path) -> Path:
    """config/default.yaml on a table whose truth is the seed's pre-update values."""
    p = tmp / "table.yaml"
    p.write_text((CONFIG / "default.yaml").read_text() + TRUTH_YAML)
    return p


@pytest.fixture(scope="module")
def commissioned(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("commission")
    table = LockstepTable(table_config(tmp), tmp / "rec")
    lines: list[str] = []
    session = Session(table, tmp / "work", Options(), say=lines.append)
    state = session.run(STEPS)
    yield {"state": state, "table": table, "work": tmp / "work", "log": lines, "session": session}
    table.close()


def test_parameters_within_1_percent_with_std_covering_the_error(commissioned):
    ident = commissioned["state"]["identify"]
    assert ident["passed"], commissioned["log"]
    for name, true in TRUTH.items():
        p = ident["parameters"][name]
        err = p["updated"] - true
        assert abs(err) < 0.01 * true, (name, p)
        assert abs(err) < 3.0 * p["std"], (name, p, err / p["std"])
    # the updated file holds them and the daemon's original file is untouched
    cfg = load_payload(ident["written_config"])
    assert cfg.table.actuator_stiffness_N_per_m == pytest.approx(ident["parameters"]["ka"]["updated"], rel=1e-4)
    assert load_payload(CONFIG / "default.yaml").table.actuator_stiffness_N_per_m == 8902.0


def test_the_recording_says_what_was_injected(commissioned):
    files = commissioned["state"]["excite"]["files"]
    plans = [read_recording(f).meta["excitation_plan"] for f in files]
    plan = next(p for p in plans if p)
    assert plan["kind"] == "multisine" and plan["blocks"] == 4 and plan["transient_periods"] == 1
    assert plan["channels"] == [1, 2, 3, 4] and plan["seed"] == 1 and plan["lines"]["spacing_hz"] == 0.25


def test_updated_controllers_pass_their_checks_on_model_and_measured_frfs(commissioned):
    d = commissioned["state"]["design"]
    assert d["model_ok"] and d["on_data"]["passed"], (d["failures"], d["on_data"]["checks"])
    sv = d["on_data"]["min_return_difference"]
    assert abs(sv["measured"] - sv["model"]) < 0.15


def test_measured_active_peak_within_1_db_of_the_prediction(commissioned):
    v = commissioned["state"]["verify"]
    c = v["comparison"]
    assert v["passed"] and abs(c["peak_difference_db"]) <= 1.0, c
    # and the table really isolates: the passive mount resonance (+20 dB) is gone
    assert c["measured_peak_db"] < 3.0
    table = commissioned["table"]
    st = table.request("status")["status"]
    assert st["mode"] == "loop_shaping" and st["payload"]["payload"] == "default" and st["fault"] is None
    assert Path(st["config"]).resolve() == Path(commissioned["state"]["identify"]["written_config"]).resolve()


def test_report_opens_with_the_verdict_and_has_inline_plots(commissioned):
    text = Path(commissioned["state"]["report"]["index"]).read_text()
    assert text.index("PASSED") < text.index("Parameters before and after")
    assert text.count("data:image/png;base64,") == 3
    assert "predicted" in text and "measured" in text


def test_a_step_reruns_alone_from_the_work_folder(commissioned):
    work = commissioned["work"]
    before = json.loads((work / "state.json").read_text())["identify"]["parameters"]
    lines: list[str] = []
    s = Session(None, work, Options(), say=lines.append)  # offline steps need no daemon
    s.run(("identify", "report"))
    after = json.loads((work / "state.json").read_text())["identify"]["parameters"]
    assert after == before
    with pytest.raises(Exception, match="talks to the daemon"):
        Session(None, work, Options(), say=lines.append).run(("verify",))


def test_ctrl_c_during_the_excitation_leaves_the_table_passive(tmp_path):
    table = LockstepTable(table_config(tmp_path), tmp_path / "rec")
    table.request("mode", mode="loop_shaping")
    real_advance = table.advance

    def interrupted(seconds, progress=None):
        real_advance(min(seconds, 5.0))
        raise KeyboardInterrupt

    table.advance = interrupted
    session = Session(table, tmp_path / "work", Options(), say=lambda m: None)
    with pytest.raises(KeyboardInterrupt):
        session.run(STEPS)
    try:
        table.advance = real_advance
        table.advance(0.1)  # the fade-out
        st = table.request("status")["status"]
        assert st["mode"] == "passive" and st["excitation"] is None and st["recording"] is None
        state = json.loads((tmp_path / "work" / "state.json").read_text())
        assert state["interrupted"] == "excite" and "excite" not in state
        assert not list((tmp_path / "work").glob("*.yaml"))  # no half-written payload
        # Every stop names the recording the session started: a late or repeated one never ends
        # the daemon's --record archive (issue 26: Ctrl-C during excite had stopped it).
        stops = [r for r in table.requests if r["cmd"] == "recording" and r["action"] == "stop"]
        started = [r for r in table.requests if r["cmd"] == "recording" and r["action"] == "start"]
        assert stops and started and all(r.get("prefix") for r in stops)
    finally:
        table.close()


def _dropping(table, times: int):
    """The table's replies, with ``times`` recording stops saying the recorder dropped rows."""
    real, left = table.request, [times]

    def request(cmd, **args):
        reply = real(cmd, **args)
        if cmd == "recording" and args.get("action") == "stop" and left[0] > 0:
            left[0] -= 1
            reply = {**reply, "dropped_rows": 1221, "drops": [{"first_tick": 8000, "last_tick": 9220, "rows": 1221}]}
        return reply
    return request


def test_a_recording_with_dropped_rows_is_taken_again_and_the_report_says_so(tmp_path):
    table = LockstepTable(table_config(tmp_path), tmp_path / "rec")
    table.request = _dropping(table, 1)
    lines: list[str] = []
    try:
        session = Session(table, tmp_path / "work", Options(), say=lines.append)
        assert session.step_excite()
        ex = session.state["excite"]
        assert ex["passed"] and ex["dropped_rows"] == 0 and len(ex["earlier_attempts_lost"]) == 1
        assert any("1221 rows dropped by the recorder (ticks 8000..9220)" in ln and "recording again" in ln
                   for ln in lines)
        from avis.tools.plots.commissioning_report import verdict

        _, done, _ = verdict(session.state)
        assert any("discarded and taken again" in d for d in done) and any("every row recorded" in d for d in done)
    finally:
        table.close()


def test_recordings_that_keep_losing_rows_fail_the_step_saying_why(tmp_path):
    table = LockstepTable(table_config(tmp_path), tmp_path / "rec")
    table.request = _dropping(table, 5)
    lines: list[str] = []
    try:
        session = Session(table, tmp_path / "work", Options(), say=lines.append)
        assert not session.step_excite()
        assert not session.state["excite"]["passed"] and session.state["excite"]["dropped_rows"] == 1221
        assert any("FAILED" in ln and "never identified" in ln for ln in lines)
        from avis.tools.plots.commissioning_report import verdict

        passed, done, todo = verdict(session.state)
        assert not passed and any("lost 1221 rows" in d for d in done) and any("less busy" in t for t in todo)
    finally:
        table.close()


def test_the_command_line_reruns_offline_steps_and_refuses_what_it_cannot_do(commissioned, tmp_path, capsys):
    import shutil

    from avis.cli.main import main

    work = tmp_path / "work"
    shutil.copytree(commissioned["work"], work)
    assert main(["commission", "--work", str(work), "--step", "identify,design,report", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "ka:       8902 ->" in out and "+/-" in out and "report:" in out
    assert main(["commission", "--work", str(tmp_path / "empty"), "--step", "design", "--quiet"]) == 2
    assert "have not run" in capsys.readouterr().err
    assert main(["commission", "--work", str(work), "--socket", str(tmp_path / "none.sock"), "--step", "excite",
                 "--quiet"]) == 2
    assert "cannot reach the daemon" in capsys.readouterr().err


def test_a_fit_that_fails_its_checks_writes_no_payload_and_says_what_next(tmp_path):
    """Against the heavy instrument's file the default table's recording is refused by its
    mass line: nothing is written, the later steps do not run, the report says why."""
    table = LockstepTable(table_config(tmp_path), tmp_path / "rec")
    try:
        table.request("payload", path=str(CONFIG / "heavy_instrument.yaml"))
        lines: list[str] = []
        state = Session(table, tmp_path / "work", Options(), say=lines.append).run(STEPS)
    finally:
        table.close()
    assert state["identify"]["passed"] is False and state["identify"]["written_config"] is None
    assert "design" not in state and "swap" not in state
    assert not (tmp_path / "work" / "updated.yaml").exists()
    html = Path(state["report"]["index"]).read_text()
    assert "NOT PASSED" in html and "not the payload on the table" in html


def test_closed_loop_multisine_identifies_the_plant_with_the_excitation_as_instrument(tmp_path):
    """On top of the running controller u = K y + e: the block estimator's U and Y are both the
    parts locked to e, so the updated parameters are the plant's, not the loop's."""
    from avis.tools.identification.commissioning import identify
    from avis.tools.identification.context import join_segments, payload_for_recording

    table = LockstepTable(table_config(tmp_path), tmp_path / "rec")
    try:
        # Passive and quiet first: the controller starts in the sensor offsets' steady state
        # (switched on at t = 0 it would see them as a step and saturate).
        table.advance(Options().quiet_s)
        assert table.request("mode", mode="loop_shaping")["ok"]
        assert table.request("recording", action="start", dir=str(tmp_path / "cl"))["ok"]
        assert table.request("excitation", action="start", kind="multisine", channels=[1, 2, 3, 4], level_N=1.5,
                             f_lo_hz=1.0, f_hi_hz=100.0, seed=3)["ok"]
        table.advance(64.2)
        files = table.request("recording", action="stop")["files"]
    finally:
        table.close()
    segs = [read_recording(f) for f in files]
    ex = join_segments([s for s in segs if s.meta.get("excitation_plan")])
    assert ex.meta["mode"] == "closed_loop" and ex.meta["controller"] == "loop_shaping"
    ident = identify(ex, payload_for_recording(ex.meta, None, ex.path))
    for name, true in TRUTH.items():
        v, s = ident.result.values[name], ident.result.std[name]
        assert abs(v - true) < 0.01 * true and abs(v - true) < 3 * s, (name, v, s)


def test_a_fault_during_the_excitation_stops_commissioning_and_the_report_says_so(tmp_path):
    table = LockstepTable(table_config(tmp_path), tmp_path / "rec")
    try:
        table.daemon.driver.inject_fault("nan", channel=2, at_s=table.loop.tick / 2000.0 + 10.0)
        state = Session(table, tmp_path / "work", Options(), say=lambda m: None).run(STEPS)
        st = table.request("status")["status"]
    finally:
        table.close()
    assert state["excite"]["passed"] is False and state["excite"]["fault"]["code"]
    assert "identify" not in state and st["mode"] == "passive" and st["excitation"] is None
    html = Path(state["report"]["index"]).read_text()
    assert "NOT PASSED" in html and "Excitation FAILED" in html and "fault-reset" in html


def test_avis_identify_reads_the_plan_and_the_payload_from_the_runtime_recording(commissioned, tmp_path, capsys):
    from avis.cli.main import main

    files = commissioned["state"]["excite"]["files"]
    rec = next(f for f in files if read_recording(f).meta.get("excitation_plan"))
    out = tmp_path / "id.json"
    assert main(["identify", rec, "--json", str(out)]) == 0, capsys.readouterr().err
    doc = json.loads(out.read_text())
    assert "sidecar" in doc["payload_source"] and doc["payload"] == "default"
    for name, true in TRUTH.items():
        p = doc["parameters"][name]
        assert abs(p["updated"] - true) < 0.01 * true and abs(p["updated"] - true) < 3 * p["std"], (name, p)
    # the same recording against the heavy instrument's file is refused
    assert main(["identify", rec, "--config", str(CONFIG / "heavy_instrument.yaml")]) == 2
    assert "does not match payload 'heavy_instrument'" in capsys.readouterr().err


def test_a_fault_during_verification_fails_it_and_leaves_the_table_passive(commissioned, tmp_path):
    import shutil

    work = tmp_path / "work"
    shutil.copytree(commissioned["work"], work)
    table = LockstepTable(table_config(tmp_path), tmp_path / "rec")
    try:
        session = Session(table, work, Options(measure_s=10.0), say=lambda m: None)
        session.run(("swap",))
        table.daemon.driver.inject_fault("nan", channel=3, at_s=table.loop.tick / 2000.0 + 4.0)
        state = session.run(("verify", "report"))
        st = table.request("status")["status"]
    finally:
        table.close()
    assert state["verify"]["passed"] is False and state["verify"]["fault"]["code"]
    assert st["mode"] == "passive" and not (work / "verify.npz").exists()
    html = Path(state["report"]["index"]).read_text()
    assert "NOT PASSED" in html and "Verification FAILED" in html


def test_the_swap_starts_the_new_controller_from_the_measured_sensor_offsets(commissioned):
    """The swap's quiet passive window measured the accelerometers' offsets (1-2 cm/s^2 here)
    to well under a mm/s^2, and the active table never saturated with them."""
    loop = commissioned["table"].loop
    est = loop.offsets.estimate
    assert est is not None
    assert est.offset_m_per_s2 == pytest.approx(OFFSETS[:4], abs=5e-4)
    assert loop.limiter.saturated_ticks == 0
