"""The comparison on the faster references R2 (0.2 sin(2 pi 0.25 t)) and R3
(0.5 sin(pi t)), in process, as in test_benchmark_inprocess.py (AB is left out: it is
2-6x above the rest). Measured values in the comments: estimator seed 0."""
import pytest

from benchmark_runs import SCENARIOS, check_estimates_stay_inside_their_ranges, check_oracle_is_the_floor
from benchmark_runs import check_the_composite_mode
from benchmark_runs import table as runs_table

# make test-fast leaves these out; a table's runs are computed in its first test's set-up: at
# load average 15 on 2 cores R2/R3's 24 runs took more than the suite's 600 s per test
pytestmark = [pytest.mark.benchmark, pytest.mark.timeout(1800)]

REFERENCES = ("R2", "R3")


@pytest.fixture(scope="module")
def table():
    return runs_table(REFERENCES, with_ab=False)


@pytest.mark.parametrize("reference", REFERENCES)
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_the_network_does_not_hurt_anywhere(table, reference, scenario):
    # measured ABFORO / ABFO: R2 0.960 0.998 0.984 0.923; R3 0.931 0.887 0.886 0.942
    # (S1..S4). Before the projection of the friction regressors: up to 1.15 (R2), 1.23 (R3)
    assert table[reference, scenario, "ABFORO"] <= 1.01 * table[reference, scenario, "ABFO"]


@pytest.mark.parametrize("reference", REFERENCES)
def test_on_faster_references_S4_is_at_the_floor_above_the_claimed_0_7(table, reference):
    # the raised goal (docs/benchmark.md), ABFORO <= 0.7 x ABFO in S4 on every reference, is not met on
    # R2 and R3, and cannot be by an estimate of T_d: the oracle, which feeds the true
    # T_d forward, reaches only 0.87 (R2) and 0.93 (R3) of ABFO there (seed 1: 0.84,
    # 0.93); what is left is the disturbance-free error of the same law (oracle in S1:
    # 0.85, 0.93 of ABFO in S4). ABFORO is within 7 % of that floor (measured 1.067, 1.009).
    assert table[reference, "S4", "oracle"] > 0.75 * table[reference, "S4", "ABFO"]
    assert table[reference, "S4", "ABFORO"] <= 1.10 * table[reference, "S4", "oracle"]


@pytest.mark.parametrize("reference", REFERENCES)
@pytest.mark.parametrize("scenario", ["S2", "S3"])
def test_the_composite_mode_is_within_5_percent_of_the_oracle(table, reference, scenario):
    # where the friction changes (S2, S3), the cases the composite mode is for; measured
    # composite / oracle: R2 0.984 1.026, R3 1.020 1.026; composite / ABFORO: R2 0.823
    # 0.891, R3 0.950 0.987. In S1 and S4 it is ABFORO to the last digit (its term does
    # not engage: measured in cosim compare, docs/benchmark.md), so those runs are left out
    check_the_composite_mode(table, reference, scenario)


@pytest.mark.parametrize("reference", REFERENCES)
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_oracle_is_the_floor(table, reference, scenario):
    check_oracle_is_the_floor(table, reference, scenario)


def test_estimates_stay_inside_their_ranges(table):
    # the composite mode's runs too (its fit and its term move the same estimates)
    check_estimates_stay_inside_their_ranges([*table, *[(r, s, "composite") for r in REFERENCES for s in ("S2", "S3")]])
