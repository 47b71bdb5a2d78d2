"""Hardware in the loop over the serial DAQ protocol: the daemon (``avis run --driver serial``)
as a subprocess, pyserial on a pseudo-terminal, the emulated DAQ board
(``python -m avis.drivers.emulators.serial``) with the simulated plant behind it.

Same claims as the CAN HIL tests (harness shared with hil_tests/test_can_hil.py): the isolation
of the sim driver within 1 dB at the mount resonance, and for each injected fault detection
within a stated number of ticks, zero forces, the fault on the control socket, an intact
recording up to the fault and recovery after ``fault-reset``.
"""
from __future__ import annotations

import pytest

from test_can_hil import check_amplifier_watchdog, check_faults, check_isolation, run_isolation

pytestmark = pytest.mark.hil


@pytest.fixture(scope="module")
def sim_isolation_db(tmp_path_factory) -> float:
    return run_isolation(tmp_path_factory.mktemp("sim"), "sim")


def test_serial_isolation_matches_the_sim_driver(tmp_path, sim_isolation_db):
    check_isolation(tmp_path, "serial", sim_isolation_db)


def test_serial_faults_are_detected_zeroed_reported_and_recovered(tmp_path):
    results = check_faults(tmp_path, "serial", ("corrupt", "garbage", "drop", "stale", "silent", "unplug"))
    codes = {r["kind"]: r["code"] for r in results}
    assert codes["garbage"] == "link"  # bytes that are no frame: CORRUPT, trips at once
    assert codes["unplug"] in ("driver_write", "frame_stale")


def test_serial_amplifiers_drop_to_zero_when_the_controller_dies(tmp_path):
    check_amplifier_watchdog(tmp_path, "serial")
