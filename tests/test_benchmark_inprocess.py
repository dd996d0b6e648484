"""The paper's comparison on the in-process loop (R1, 40000 counts/rev, 12-bit DAC, 40 s).

Metrics over t in [20, 40] s (DESIGN.md section 6). The oracle runs the same law with
the true bristle state, the true friction parameters and the true disturbance.
"""
import pytest

from orchestrator.benchmark import metrics
from orchestrator.runner import run_closed_loop

RUNS = [(s, m) for s in ("S1", "S2", "S3") for m in ("AB", "ABFO", "oracle")]


@pytest.fixture(scope="module")
def rms():
    out = {}
    for scenario, mode in RUNS:
        result, _ = run_closed_loop(scenario, "R1", mode)
        out[scenario, mode] = metrics(result).rms_error
    return out


@pytest.mark.parametrize("scenario", ["S1", "S2", "S3"])
def test_friction_observer_halves_the_error(rms, scenario):
    # measured: ABFO / AB = 0.19 (S1), 0.23 (S2), 0.19 (S3)
    assert rms[scenario, "ABFO"] <= 0.5 * rms[scenario, "AB"]


@pytest.mark.parametrize("scenario", ["S2", "S3"])
def test_oracle_is_the_floor_when_friction_changed(rms, scenario):
    # measured: oracle / ABFO = 0.69 (S2), 0.95 (S3)
    assert rms[scenario, "oracle"] <= rms[scenario, "ABFO"]
    assert rms[scenario, "oracle"] <= rms[scenario, "AB"]


def test_oracle_in_the_nominal_case(rms):
    # In S1 ABFO's model is exact, so ABFO itself sits at the quantization floor, and its
    # observer injection terms (eta_0, eta_1) add loop gain that the oracle's pure
    # feed-forward lacks: measured oracle / ABFO = 1.05. The oracle is at or below every
    # mode within 10 % there, and far below AB.
    assert rms["S1", "oracle"] <= 1.10 * rms["S1", "ABFO"]
    assert rms["S1", "oracle"] <= 0.3 * rms["S1", "AB"]
