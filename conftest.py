"""The default suite's representative subset (README: about 15 minutes on a quiet 2-core machine).

The cases below are the expensive members of families whose other members stay in the default
suite and test the same code path; they run with ``-m slow`` (the full sweep). Each entry says
which case keeps its family in the default suite. Measured by ``pytest --durations`` over the
whole suite (docs/architecture.md, "Tests").
"""
from __future__ import annotations

import pytest

#: node id -> the representative that stays in the default suite.
MOVED_TO_SLOW: dict[str, str] = {
    # The unstated-chain family (issue 17): one chain per kind of chain stays.
    "tests/tools/diagnosis/test_measurement.py::test_concealed_effect_still_named_under_an_unstated_chain"
    "[plate_flex-offset+2+aa700]": "[plate_flex-offset-0.5], [coulomb_friction-aa700]",
    "tests/tools/diagnosis/test_measurement.py::test_concealed_effect_still_named_under_an_unstated_chain"
    "[sensor_gain-offset+0.4]": "[plate_flex-offset-0.5]",
    "tests/tools/diagnosis/test_measurement.py::test_clean_data_names_only_the_chain_with_the_right_values[offset+5]":
        "[offset-0.5]",
    "tests/tools/diagnosis/test_measurement.py::test_clean_data_names_only_the_chain_with_the_right_values[point+2]":
        "[offset-0.5], [aa700]",
    # One concealed effect per family of physics stays (gain, lag, flexible mode, nonlinear, delay).
    "tests/tools/diagnosis/test_concealed.py::test_concealed_effect_is_the_top_finding[sensor_gain]": "[actuator_gain]",
    "tests/tools/diagnosis/test_concealed.py::test_concealed_effect_is_the_top_finding[com_offset]":
        "test_independent_plant and the payload_resonance case",
    # Kill -9 of daemon and writer together stays (the harder case).
    "hil_tests/test_daemon_hardening.py::test_an_h5_archive_survives_kill_9_with_at_most_the_last_second_lost[daemon]":
        "[daemon+writer]",
    "hil_tests/test_daemon_hardening.py::test_a_dead_link_reaches_zero_force_within_the_ramp[serial-2kHz]":
        "[can-500Hz]; the serial link's faults in test_serial_hil",
    # The sim-vs-hardware-path isolation: the serial one stays.
    "hil_tests/test_can_hil.py::test_can_isolation_matches_the_sim_driver": "test_serial_hil's isolation test",
    "tests/tools/identification/test_checks.py::test_never_returns_a_misfit_above_the_start":
        "test_a_right_fit_passes_its_checks",
    "tests/tools/identification/test_checks.py::test_the_timing_offset_is_fitted_with_the_parameters[point-5.0]":
        "[point-0.0], [integrating--0.5], [integrating-2.0]",
    "tests/tools/diagnosis/test_independent_plant.py::test_a_new_random_phase_multisine_every_period_diagnoses_clean":
        "test_clean_recording_names_nothing",
    "tests/tools/identification/test_context.py::test_embedded_parameters_identify_without_the_file":
        "test_the_sidecar_names_the_payload_when_no_config_is_given",
    "tests/tools/identification/test_updating.py::test_continuous_model_ignores_sampling_and_is_biased_on_recordings":
        "test_both_sensor_samplings_are_identified",
    "tests/drivers/sim/test_measurement_chain.py::test_time_domain_equals_truth_frf[aa700-0.5-point]": "[aa700-point]",
    "tests/tools/diagnosis/test_skew.py::test_the_simulators_skew_is_found_first_not_explained_by_gains":
        "test_one_channel_read_half_a_sample_late_is_found_and_nothing_else",
    # A benchmark's smoke test; `avis bench --quick` in .ci/run runs the case itself.
    "tests/bench/test_diagnosis_bench.py::test_diagnose_60s_recording": ".ci/run's avis bench --quick",
}


@pytest.hookimpl(tryfirst=True)  # before -m 'not slow' deselects
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.nodeid in MOVED_TO_SLOW:
            item.add_marker(pytest.mark.slow)
