"""The concealed-effect suite over 20 random seeds: confusion matrix and false-positive rate.

Slow (about 11 x 20 simulations and diagnoses); run with ``pytest -m slow tests/tools/diagnosis/test_sweep.py``.
The same sweep as a script: ``python -m avis.tools.diagnosis.concealed --sweep 20 --out DIR``.
"""
from __future__ import annotations

import pytest

from avis.tools.diagnosis.concealed import CONCEALED, markdown, sweep


@pytest.mark.slow
def test_sweep_20_seeds(tmp_path):
    s = sweep(20, tmp_path, progress=False)
    print(markdown(s))
    assert s["false_positive_rate"] <= 0.10
    assert s["correct_rate"] >= 0.90
    for case in CONCEALED:
        assert s["confusion"][case][case] >= 16, (case, s["confusion"][case])
    assert s["mass_reported"] >= 18
