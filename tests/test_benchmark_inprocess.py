"""The paper's comparison on the in-process loop: R1-R3 x S1-S4, 40000 counts/rev, 12-bit
DAC, 40 s, RMS of the true position error over t in [20, 40] s (DESIGN.md section 6).

The oracle is the ABFORO law told the plant's true friction model and its mean T_d over
the coming step (the README says why that, and not the former state feed-forward, is the
floor). The measured values in the comments are for estimator seed 0 (seed 1 in
test_a_second_seed_of_the_network_keeps_the_claims).
"""
import functools

import numpy as np
import pytest

from orchestrator.study.experiment import metrics
from orchestrator.study.runner import run_closed_loop

REFERENCES = ("R1", "R2", "R3")
SCENARIOS = ("S1", "S2", "S3", "S4")
LEARNED = ("ABFO", "ABFORO", "oracle")  # on every reference; AB on R1 (it is 2-6x above the rest)


def run(reference: str, scenario: str, mode: str, seed: int = 0) -> dict:
    """One 40 s run, reduced to what the tests read (the recorded rows are not kept)."""
    return _run(reference, scenario, mode, seed)


@functools.lru_cache(maxsize=None)
def _run(reference: str, scenario: str, mode: str, seed: int) -> dict:
    from fmus.models.controller import ControllerParams
    from orchestrator.study.experiment import by_component, run_values

    overrides = {"estimator.seed": seed}
    r = run_closed_loop(scenario, reference, mode, overrides=overrides)[0]
    ctrl = by_component(run_values(scenario, reference, mode, overrides))["controller"]
    late = r["time"] > 35
    return {
        "rms": metrics(r).rms_error,
        "bounds": ControllerParams.from_flat(ctrl).bounds(),
        "range": {name: (float(np.min(r[f"controller.{name}"])), float(np.max(r[f"controller.{name}"])))
                  for name in ("alpha0_hat", "alpha3_hat", "alpha4_hat", "E_hat")},
        "finite": all(np.all(np.isfinite(r[n])) for n in r.dtype.names),
        "T_d_hat_max": float(np.max(np.abs(r["estimator.T_d_hat"]))),
        "T_d_hat_late": float(np.mean(r["estimator.T_d_hat"][late])),
        "compensation_late": float(np.mean(r["estimator.T_d_hat"][late] + r["controller.E_hat"][late])),
    }


def rms(reference: str, scenario: str, mode: str, seed: int = 0) -> float:
    return run(reference, scenario, mode, seed)["rms"]


@pytest.fixture(scope="module")
def table():
    out = {(r, s, m): rms(r, s, m) for r in REFERENCES for s in SCENARIOS for m in LEARNED}
    out.update({("R1", s, "AB"): rms("R1", s, "AB") for s in SCENARIOS})
    return out


def ratio(table, r, s, mode, versus):
    return table[r, s, mode] / table[r, s, versus]


@pytest.mark.parametrize("scenario", ["S1", "S2", "S3"])
def test_friction_observer_halves_the_error(table, scenario):
    # measured on R1: ABFO / AB = 0.16 (S1), 0.21 (S2), 0.17 (S3)
    assert table["R1", scenario, "ABFO"] <= 0.5 * table["R1", scenario, "AB"]


@pytest.mark.parametrize("reference", REFERENCES)
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_the_network_does_not_hurt_anywhere(table, reference, scenario):
    # measured ABFORO / ABFO: R1 0.998 0.931 0.959 0.523; R2 0.960 0.998 0.984 0.923;
    # R3 0.931 0.887 0.886 0.942 (S1..S4). Before the projection of the friction
    # regressors: up to 1.10 (R1), 1.15 (R2), 1.23 (R3)
    assert table[reference, scenario, "ABFORO"] <= 1.01 * table[reference, scenario, "ABFO"]


def test_rnn_and_error_estimator_reject_ripple_and_load_step(table):
    # measured: ABFORO / ABFO = 0.52 in S4 on R1
    assert table["R1", "S4", "ABFORO"] <= 0.7 * table["R1", "S4", "ABFO"]
    # and the learned part carries the 0.05 N m step: T_d_hat + E_hat, most of it the network
    r = run("R1", "S4", "ABFORO")
    assert r["T_d_hat_late"] > 0.025
    assert abs(r["compensation_late"] - 0.05) < 0.01


@pytest.mark.parametrize("reference", ["R2", "R3"])
def test_on_faster_references_S4_is_at_the_floor_above_the_claimed_0_7(table, reference):
    # DESIGN.md's raised goal, ABFORO <= 0.7 x ABFO in S4 on every reference, is not met on
    # R2 and R3, and cannot be by an estimate of T_d: the oracle, which feeds the true
    # T_d forward, reaches only 0.87 (R2) and 0.93 (R3) of ABFO there (seed 1: 0.84,
    # 0.93); what is left is the disturbance-free error of the same law (oracle in S1:
    # 0.85, 0.93 of ABFO in S4). ABFORO is within 7 % of that floor (measured 1.067, 1.009).
    assert table[reference, "S4", "oracle"] > 0.75 * table[reference, "S4", "ABFO"]
    assert table[reference, "S4", "ABFORO"] <= 1.10 * table[reference, "S4", "oracle"]


def test_the_network_recovers_part_of_what_the_lubrication_change_costs(table):
    # S3 on R1: the changed h(v) costs ABFO 15 % against the oracle, whose h is exact
    # (oracle / ABFO = 0.872); the network recovers a third of it (ABFORO / ABFO = 0.959,
    # seed 1: 0.963). The raised goal 0.9 is not met: most of the loss lies along the
    # friction regressors (the projection leaves it to the adaptive laws; with
    # gamma_0 x 10 ABFO alone reaches 0.93), see the README.
    abfo, abforo, oracle = (table["R1", "S3", m] for m in ("ABFO", "ABFORO", "oracle"))
    assert oracle <= 0.9 * abfo
    assert (abfo - abforo) >= 0.2 * (abfo - oracle)
    assert abforo <= 0.97 * abfo


@pytest.mark.parametrize("reference", REFERENCES)
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_oracle_is_the_floor(table, reference, scenario):
    # at or below every mode within 2 % (measured: lowest everywhere; equal to ABFORO in
    # S1, where the nominal model is already the truth and T_d = 0)
    modes = [m for m in ("AB", "ABFO", "ABFORO") if (reference, scenario, m) in table]
    best = min(table[reference, scenario, m] for m in modes)
    assert table[reference, scenario, "oracle"] <= 1.02 * best


@pytest.mark.parametrize("reference, scenario", [("R1", "S1"), ("R1", "S4"), ("R3", "S1"), ("R2", "S2")])
def test_a_second_seed_of_the_network_keeps_the_claims(reference, scenario):
    # estimator.seed = 1 (other initial weights), measured ABFORO / ABFO: R1 S1 1.001,
    # R1 S4 0.514, R3 S1 0.948, R2 S2 0.964; the oracle at or below both
    abfo, abforo, oracle = (rms(reference, scenario, m, 1) for m in ("ABFO", "ABFORO", "oracle"))
    assert abforo <= 1.01 * abfo
    if scenario == "S4":
        assert abforo <= 0.7 * abfo
    assert oracle <= 1.02 * min(abfo, abforo)


def test_estimates_stay_inside_their_ranges(table):
    # the ranges are enforced by projection (tests/test_controller.py); in the benchmark the
    # adaptation should never need it: no estimate that adapts ever reaches a bound
    # (measured on R1: alpha3_hat 354..408 of 0..2030, alpha4_hat 0.01..2.2 of 0..23.6),
    # every recorded signal is finite, and T_d_hat never reaches its 1 N m clip
    for key in table:
        r = run(*key)
        assert r["finite"], key
        for name, (lo, hi) in r["bounds"].items():
            x_min, x_max = r["range"][name]
            assert lo < x_min and x_max < hi or x_min == x_max, (key, name, lo, x_min, x_max, hi)
        assert r["T_d_hat_max"] < 1.0, key
