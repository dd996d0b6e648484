"""Robustness of the benchmark's claims: the same claims with other initial weights of
the network (estimator.seed = 1), on four cases of R1-R3 (in process, 40 s)."""
import pytest

from benchmark_runs import rms

# make test-fast leaves these out; a table's runs are computed in its first test's set-up: at
# load average 15 on 2 cores R2/R3's 24 runs took more than the suite's 600 s per test
pytestmark = [pytest.mark.benchmark, pytest.mark.timeout(1800)]


@pytest.mark.parametrize("reference, scenario", [("R1", "S1"), ("R1", "S4"), ("R3", "S1"), ("R2", "S2")])
def test_a_second_seed_of_the_network_keeps_the_claims(reference, scenario):
    # measured ABFORO / ABFO: R1 S1 1.001, R1 S4 0.514, R3 S1 0.948, R2 S2 0.964; the
    # oracle at or below both (ABFO runs without the estimator, so its seed changes
    # nothing: seed 0's run serves)
    abfo = rms(reference, scenario, "ABFO")
    abforo, oracle = (rms(reference, scenario, m, seed=1) for m in ("ABFORO", "oracle"))
    assert abforo <= 1.01 * abfo
    if scenario == "S4":
        assert abforo <= 0.7 * abfo
    assert oracle <= 1.02 * min(abfo, abforo)


@pytest.mark.parametrize("reference, scenario", [("R1", "S4"), ("R2", "S2")])
def test_a_second_seed_keeps_the_composite_mode_s_claims(reference, scenario):
    # the composite mode uses the network too (as ABFORO); with seed 1 it stays within
    # 5 % of the oracle and at or below ABFORO (the ABFORO and oracle runs are the test
    # above's). In S4 its term does not engage: it is ABFORO's run; in S2 on R2 it does
    abforo, oracle, composite = (rms(reference, scenario, m, seed=1) for m in ("ABFORO", "oracle", "composite"))
    assert composite <= 1.05 * oracle
    assert composite <= abforo


@pytest.mark.parametrize("reference, scenario, plant", [("R1", "S3", {"J_load": 0.05}),
                                                       ("R1", "S2", {"counts_per_rev": 10000})])
def test_hidden_variants_keep_the_composite_mode_s_claims(reference, scenario, plant):
    # a plant the controller is not told about: 20 % more inertia (J_load = 0.05 kg m2),
    # or a 10000 counts/rev encoder. Measured composite / oracle 0.988 and 0.880,
    # composite / ABFORO 0.902 and 0.766 (the oracle's nominal model is told the
    # plant's friction, not its J or its encoder)
    abforo, oracle, composite = (rms(reference, scenario, m, **plant) for m in ("ABFORO", "oracle", "composite"))
    assert composite <= 1.05 * oracle
    assert composite <= abforo
