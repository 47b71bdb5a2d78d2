"""The live view's tap: what the loop writes is what the web process reads, in order, and a
reader that falls behind skips ahead and counts what it lost (never a torn or repeated row)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avis import kernels
from avis.runtime.service.web_tap import COLUMNS, NCOLS, StreamTap, TapReader


@pytest.fixture(params=["compiled", "numpy"])
def tap(request):
    if request.param == "compiled" and kernels.compiled is None:
        pytest.skip("avis._kernels not built")
    ctx = kernels.disabled() if request.param == "numpy" else None
    if ctx:
        with ctx:
            t = StreamTap(2000.0, has_base=True, buffer_s=0.2)
    else:
        t = StreamTap(2000.0, has_base=True, buffer_s=0.2)
    yield t
    t.close()


def _push(tap: StreamTap, k: int, base: bool = True) -> None:
    v = np.full(4, float(k))
    tap.push(k, v, v + 0.25, v + 0.5 if base else None, v + 0.75, float(k % 2), k)


def test_rows_arrive_in_order_with_every_column(tap):
    reader = TapReader(tap.spec)
    for k in range(10):
        _push(tap, k)
    rows = reader.read()
    assert rows.shape == (10, NCOLS) and COLUMNS[0] == "tick" and COLUMNS[-2:] == ("fault", "seq")
    np.testing.assert_array_equal(rows[:, 0], np.arange(10))
    np.testing.assert_array_equal(rows[:, 1], np.arange(10))          # u1
    np.testing.assert_array_equal(rows[:, 5], np.arange(10) + 0.25)   # y1
    np.testing.assert_array_equal(rows[:, 9], np.arange(10) + 0.5)    # b1
    np.testing.assert_array_equal(rows[:, 13], np.arange(10) + 0.75)  # e1
    np.testing.assert_array_equal(rows[:, 17], np.arange(10) % 2)     # fault
    assert reader.read().shape == (0, NCOLS)  # nothing new


def test_no_floor_sensors_reads_zeros(tap):
    reader = TapReader(tap.spec)
    _push(tap, 3, base=False)
    assert np.all(reader.read()[0, 9:13] == 0.0)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.integers(0, 900), min_size=1, max_size=12))
def test_a_slow_reader_skips_ahead_and_counts_exactly_what_it_lost(bursts):
    tap = StreamTap(2000.0, True, buffer_s=0.2)  # capacity 400 rows
    try:
        reader = TapReader(tap.spec)
        k = 0
        seen = []
        for n in bursts:
            for _ in range(n):
                _push(tap, k)
                k += 1
            seen.extend(reader.read()[:, 0].astype(int).tolist())
        assert seen == sorted(seen) and len(set(seen)) == len(seen)      # ordered, no repeats
        assert len(seen) + reader.lost_rows == k                         # every row read or counted
        for n_read in (seen[-1:] if seen else []):
            assert n_read == k - 1                                      # ends at the newest row
    finally:
        tap.close()


def test_the_loop_feeds_the_tap_every_tick():
    from avis.config import load_payload
    from avis.drivers.sim.driver import SimDriver
    from avis.runtime.bundle import prepare_bundle
    from avis.runtime.clock import SimClock
    from avis.runtime.loop import ControlLoop
    from avis.runtime.settings import runtime_settings

    cfg = load_payload()
    drv = SimDriver(cfg, 2000.0, seed=1)
    drv.activate()
    loop = ControlLoop(drv, prepare_bundle(cfg, 2000.0), runtime_settings(cfg, 2000.0), SimClock())
    loop.tap = StreamTap(2000.0, drv.has_base_sensors)
    reader = TapReader(loop.tap.spec)
    try:
        loop.run(500)
        rows = reader.read()
        np.testing.assert_array_equal(rows[:, 0], np.arange(500))
        assert np.all(rows[:, 18] >= 0) and np.std(rows[:, 5]) > 0  # frames arrived, plate moves
        if drv.has_base_sensors:
            assert np.std(rows[:, 9]) > 0  # floor excitation reaches b
    finally:
        loop.tap.close()
        drv.close()
