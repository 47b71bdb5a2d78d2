"""Channel conventions read from the mass line (tools/identification/conventions.py)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from avis.config import load_payload
from avis.tools.identification.conventions import MISFIT_AS_RECORDED, check_conventions
from avis.tools.identification.updating import table_frf

CONFIG = Path(__file__).resolve().parents[3] / "config" / "default.yaml"
FREQS = np.linspace(40.0, 100.0, 25)


@pytest.fixture(scope="module")
def model():
    return table_frf(load_payload(CONFIG).table, FREQS, "actuator_accel", 2000.0)


def _relabel(H, out_order, out_sign, in_order, in_sign):
    """What a chain with these conventions records, given the model's true FRFs.

    Recorded column y{out_order[i]+1} carries out_sign[i] x model sensor i (likewise inputs)."""
    R = np.empty_like(H)
    for i in range(4):
        for j in range(4):
            R[:, out_order[i], in_order[j]] = out_sign[i] * in_sign[j] * H[:, i, j]
    return R


def test_the_model_itself_needs_no_relabelling(model):
    c = check_conventions(model, model)
    assert not c.relabelled and c.misfit_as_recorded < 1e-6


def test_a_delay_and_a_mass_error_are_not_conventions(model):
    delayed = 1.2 * model * np.exp(-2j * np.pi * FREQS * 3.5 / 2000.0)[:, None, None]
    assert not check_conventions(delayed, model).relabelled


@pytest.mark.parametrize("case,expect", [
    (((0, 1, 2, 3), (1, 1, -1, 1), (0, 1, 2, 3), (1, 1, 1, 1)), "y3"),
    (((1, 0, 2, 3), (1, 1, 1, 1), (0, 1, 2, 3), (1, 1, 1, 1)), "recorded y2 is the model's y1"),
    (((0, 1, 2, 3), (1, 1, 1, 1), (0, 1, 2, 3), (-1, -1, -1, -1)), "every force has the opposite sign"),
    (((0, 1, 2, 3), (1, 1, 1, 1), (0, 1, 2, 3), (1, -1, 1, 1)), "calibration: {u2: -1}"),
])
def test_named_relabellings(model, case, expect):
    c = check_conventions(_relabel(model, *case), model)
    assert c.relabelled
    assert expect in c.describe()
    assert c.misfit_relabelled < 1e-6


@settings(max_examples=60, deadline=None)
@given(oy=st.permutations(range(4)), sy=st.lists(st.sampled_from([1.0, -1.0]), min_size=4, max_size=4),
       ou=st.permutations(range(4)), su=st.lists(st.sampled_from([1.0, -1.0]), min_size=4, max_size=4))
def test_any_relabelling_is_undone_or_harmless(model, oy, sy, ou, su):
    """Whatever the chain did, the reported relabelling maps the recording back onto the model
    (up to the table's own symmetries, which change nothing)."""
    rec = _relabel(model, oy, sy, ou, su)
    c = check_conventions(rec, model)
    back = np.empty_like(rec)
    for i in range(4):
        for j in range(4):
            back[:, i, j] = c.output_sign[i] * c.input_sign[j] * rec[:, c.output_order[i], c.input_order[j]]
    assert np.allclose(back, model, rtol=1e-6, atol=1e-12)
    if np.allclose(rec, model):
        assert not c.relabelled
    elif not c.relabelled:
        # Only a consistent renumbering of sensors and actuators together by a near-symmetry
        # of the (almost square) plate stays below the threshold: 12-26 % misfit, what a
        # Jxx/Jyy error also gives, so it is left to the parameter update.
        assert c.misfit_as_recorded <= MISFIT_AS_RECORDED
        assert list(c.output_order) == list(c.input_order) and c.output_sign == c.input_sign


def test_a_flipped_sensor_in_an_independent_recording_is_named(tmp_path):
    from avis.errors import InputError
    from avis.tools.identification.context import checked_payload
    from tests.independent_plant import generate

    p = generate(tmp_path / "r.csv", T=20.0, seed=3, levels=(1.0,))
    lines = p.read_text().splitlines()
    head, rows = lines[0], [r.split(",") for r in lines[1:]]
    col = head.split(",").index("y3")
    for r in rows:
        r[col] = repr(-float(r[col]))
    p.write_text("\n".join([head] + [",".join(r) for r in rows]) + "\n")
    with pytest.raises(InputError, match=r"y3 read\(s\) with the opposite sign.*calibration: \{y3: -1\}"):
        checked_payload(str(p), str(CONFIG))
    meta = p.with_suffix(".yaml")
    meta.write_text(meta.read_text() + "calibration: {y3: -1}\n")
    assert checked_payload(str(p), str(CONFIG)).table.mass_kg == pytest.approx(19.274)


@pytest.mark.parametrize("flip", [False, True])
def test_a_converter_latency_is_not_read_as_a_sign(tmp_path, flip):
    """20 samples of latency turn the mass line's phase by 1.3-3.1 rad over 40-100 Hz: read as
    it is, that looked like every force with the opposite sign. The whole samples beyond the
    model's own are taken out first; a flipped sensor under the same latency is still named."""
    from avis.errors import InputError
    from avis.tools.identification.context import checked_payload
    from tests.independent_plant import generate

    p = generate(tmp_path / "r.csv", T=20.0, seed=3, levels=(1.0,), delay_fine=160)
    if not flip:
        assert checked_payload(str(p), str(CONFIG)).table.mass_kg == pytest.approx(19.274)
        return
    lines = p.read_text().splitlines()
    head, rows = lines[0], [r.split(",") for r in lines[1:]]
    col = head.split(",").index("y3")
    for r in rows:
        r[col] = repr(-float(r[col]))
    p.write_text("\n".join([head] + [",".join(r) for r in rows]) + "\n")
    with pytest.raises(InputError, match=r"y3 read\(s\) with the opposite sign"):
        checked_payload(str(p), str(CONFIG))
