"""The bus budget: frame bit counts with stuffing, loads of the layouts at their design rates."""
from __future__ import annotations

import pytest

from avis.drivers.can import budget, classic_frame_bits, fd_frame_time_s, load_layout


def test_classic_frame_bits_worst_case_stuffing():
    # 8-byte standard frame: 111 bits unstuffed, 24 stuff bits at most (the textbook 135).
    assert classic_frame_bits(8, worst_case_stuffing=False) == 111
    assert classic_frame_bits(8) == 135
    assert classic_frame_bits(0) == 47 + 8
    assert [classic_frame_bits(n) - classic_frame_bits(n - 1) for n in range(1, 9)] == [10, 10, 10, 10, 10, 10, 10, 10]
    with pytest.raises(ValueError, match="0..8"):
        classic_frame_bits(9)


def test_fd_frame_time_grows_with_payload_and_shrinks_with_data_rate():
    t16 = fd_frame_time_s(16, 1e6, 5e6)
    t32 = fd_frame_time_s(32, 1e6, 5e6)
    assert t32 > t16
    assert fd_frame_time_s(32, 1e6, 2e6) > t32
    # The arbitration phase and the tail (~34 nominal bits) never shrink with the data rate.
    assert fd_frame_time_s(32, 1e6, 1e12) == pytest.approx(34e-6, rel=0.05)
    with pytest.raises(ValueError):
        fd_frame_time_s(10, 1e6, 5e6)


def test_classic_control_layout_is_under_70_percent_at_1khz():
    b = budget(load_layout("classic", floor_sensors=False))
    assert b.frames_per_tick == 4
    assert b.load(1000) < 0.70
    assert b.load(2000) > 1.0  # classic CAN cannot carry 2 kHz
    assert 1200 < b.max_rate_hz(0.70) < 1300


def test_classic_with_floor_sensors_needs_a_lower_rate():
    b = budget(load_layout("classic", floor_sensors=True))
    assert b.frames_per_tick == 6
    assert b.load(1000) > 0.70
    assert b.load(800) < 0.70


def test_fd_layout_is_under_50_percent_at_2khz_with_5_mbit_data_phase():
    b = budget(load_layout("fd", floor_sensors=True), data_bitrate=5e6)
    assert b.frames_per_tick == 2
    assert b.load(2000) < 0.50
    assert budget(load_layout("fd"), data_bitrate=2e6).load(2000) > 0.50


def test_the_documented_table_is_what_the_code_computes():
    from pathlib import Path

    from avis.drivers.can.budget import budget_table

    doc = Path(__file__).resolve().parents[3] / "docs" / "can.md"
    assert budget_table() in doc.read_text()
