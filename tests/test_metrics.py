"""The Table II metrics; the paper's own table is the oracle for the mean improvement."""

import numpy as np
import pytest

from station.metrics import iterations_to_level, mdr, mean_improvement
from station.tasks import load_task, task_names


def _paper(method: str) -> dict:
    rows = {}
    for name in task_names():
        row = load_task(name).paper_table2[method]
        rows[name] = {"position": row.position, "force": row.force}
    return rows


def test_paper_table_gives_its_headline():
    ilc = _paper("ilc_mbk")
    assert mean_improvement(ilc, _paper("admittance")) == pytest.approx(0.9821, abs=5e-5)
    assert mean_improvement(ilc, _paper("cfdl_mfac")) == pytest.approx(0.9152, abs=5e-5)


def test_mdr_is_the_largest_single_drop():
    assert mdr([5.0, 4.0, 1.0, 1.5, 0.5]) == pytest.approx(3.0)
    assert mdr([1.0, 2.0, 3.0]) == 0.0
    assert mdr([1.0]) == 0.0


def test_iterations_to_paper_level():
    base = {"t": {"position": 1.0, "force": 1.0}}
    curves = {"t": {"position": [1.0, 0.5, 0.01, 0.001], "force": [1.0, 0.5, 0.01, 0.001]}}
    # 0.01 is 99 % vs the admittance and vs a CFDL-MFAC at 0.1 it is 90 %: not yet
    assert iterations_to_level(curves, base, {"t": {"position": 0.1, "force": 0.1}}) == 4
    assert iterations_to_level(curves, base, base) == 3
    never = {"t": {"position": list(np.ones(3)), "force": list(np.ones(3))}}
    assert iterations_to_level(never, base, base) is None
