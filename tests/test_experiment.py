"""The experiment's own rules (orchestrator/study/experiment.py): the metrics window and the
metrics over it, against rows made by hand and sums written out here."""
from __future__ import annotations

import math

import numpy as np
import pytest

from orchestrator.study.experiment import STOP_TIME, metrics, window_for


def rows(stop_time: float, h: float = 1e-3) -> np.ndarray:
    """A recorded run from 0 to stop_time: error e(t) = t - 1 (rad), command u(t) = 2 for
    t < stop_time / 2 and -3 after (N m)."""
    n = round(stop_time / h)
    t = np.arange(n + 1) * h
    out = np.zeros(n + 1, dtype=[("time", float), ("trajectory.q_d", float), ("plant.q_true", float),
                                 ("controller.u", float)])
    out["time"] = t
    out["trajectory.q_d"] = np.sin(t)
    out["plant.q_true"] = np.sin(t) + t - 1.0
    out["controller.u"] = np.where(t < stop_time / 2 - h / 2, 2.0, -3.0)
    return out


def test_the_window_is_the_papers_for_40_s_and_the_second_half_of_a_shorter_run():
    assert STOP_TIME == 40.0 and window_for(40.0) == (20.0, 40.0)
    assert window_for(10.0) == (5.0, 10.0) and window_for(4.0) == (2.0, 4.0) and window_for(39.0) == (19.5, 39.0)


@pytest.mark.parametrize("stop_time", [10.0, 40.0])
def test_metrics_over_the_window_by_hand(stop_time):
    # samples k = n/2 .. n of e = t_k - 1, both ends included: sums written out
    h, n = 1e-3, round(stop_time / 1e-3)
    ks = range(n // 2, n + 1)
    e = [k * h - 1.0 for k in ks]
    rms = math.sqrt(sum(x * x for x in e) / len(e))
    m = metrics(rows(stop_time))  # the default window: window_for the last recorded time
    assert m.rms_error == pytest.approx(rms, rel=1e-9)
    assert m.max_error == pytest.approx(stop_time - 1.0, rel=1e-12)
    assert m.rms_u == pytest.approx(3.0, rel=1e-12)  # only the second half's -3 N m
    assert metrics(rows(stop_time), window_for(stop_time)) == m
