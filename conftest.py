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
    # Second round (the suite was 20.9 min on a quiet machine with the first round): families whose
    # other members stay.
    "tests/tools/identification/test_context.py::"
    "test_a_recording_without_payload_uses_config_or_is_refused_with_what_to_pass":
        "test_the_sidecar_names_the_payload_when_no_config_is_given, "
        "test_a_recording_of_payload_a_identified_with_payload_b_is_refused",
    "tests/cli/test_identify.py::test_a_converter_latency_is_fitted_not_refused":
        "test_checks.py's test_the_timing_offset_is_fitted_with_the_parameters",
    "tests/tools/diagnosis/test_measurement.py::test_clean_data_names_only_the_chain_with_the_right_values[aa700]":
        "[offset-0.5]; the filter chain in test_time_domain_equals_truth_frf[aa700-point]",
    "tests/tools/diagnosis/test_measurement.py::test_offset_and_filter_together_are_told_apart_with_band_limited_force":
        "test_a_wrong_statement_is_reported_and_the_data_win",
    "tests/tools/diagnosis/test_measurement.py::test_concealed_effect_still_named_under_an_unstated_chain"
    "[coulomb_friction-aa700]": "[plate_flex-offset-0.5]",
    "tests/tools/diagnosis/test_concealed.py::test_concealed_effect_is_the_top_finding[plate_flex]":
        "test_measurement's [plate_flex-offset-0.5]",
    "tests/tools/identification/test_checks.py::test_the_timing_offset_is_fitted_with_the_parameters"
    "[integrating-2.0]": "[integrating--0.5], [point-0.0]",
    "tests/tools/identification/test_updating.py::test_both_sensor_samplings_are_identified[average]": "[point]",
    "tests/tools/diagnosis/test_independent_plant.py::"
    "test_one_multisine_on_the_same_lines_of_every_actuator_is_refused":
        "test_volts_without_calibration_are_refused_naming_the_column",
    "tests/bench/test_cases.py::test_every_quick_case_of_the_hot_path_runs_without_an_error_row":
        ".ci/run's avis bench --quick",
    "tests/plant/test_effect_registry.py::test_toy_is_diagnosed_and_reported":
        "the registry's other toy tests (simulated, validated, listed)",
    "hil_tests/test_can_hil.py::test_can_faults_are_detected_zeroed_reported_and_recovered":
        "test_serial_hil's faults test; tests/drivers/can's in-process fault injection",
    "hil_tests/test_sensor_lowfreq.py::test_loop_stays_bounded_with_drift_random_walk_and_flicker[loop_shaping+ff]":
        "[loop_shaping]",
    "hil_tests/test_feedforward.py::test_adaptive_feedforward_converges_from_zero_within_60_s[heavy_instrument]":
        "[default]",
    "hil_tests/test_feedforward.py::test_adaptive_feedforward_converges_from_zero_within_60_s[offcentre_optics]":
        "[default]",
}


@pytest.hookimpl(tryfirst=True)  # before -m 'not slow' deselects
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.nodeid in MOVED_TO_SLOW:
            item.add_marker(pytest.mark.slow)
