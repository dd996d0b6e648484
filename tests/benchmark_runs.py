"""The 40 s closed-loop runs the benchmark tests read, one cache per test process.

The benchmark is split over three test files (R1; R2 and R3; the second seed) so that
pytest-xdist (one worker per file) spreads its 52 runs over both cores; each file asks
for the runs it checks and this module runs each one once in its process.
"""
import functools
import math

import numpy as np

from orchestrator.study.experiment import metrics, window_for
from orchestrator.study.runner import run_closed_loop

SCENARIOS = ("S1", "S2", "S3", "S4")
LEARNED = ("ABFO", "ABFORO", "oracle")  # on every reference; AB on R1 (it is 2-6x above the rest)


def run(reference: str, scenario: str, mode: str, seed: int = 0, **plant) -> dict:
    """One 40 s run, reduced to what the tests read (the recorded rows are not kept);
    ``plant``: plant parameters the controller is not told (a hidden variant)."""
    return _run(reference, scenario, mode, seed, tuple(sorted(plant.items())))


@functools.lru_cache(maxsize=None)
def _run(reference: str, scenario: str, mode: str, seed: int, plant: tuple = ()) -> dict:
    from fmus.models.controller import ControllerParams
    from orchestrator.study.experiment import by_component, run_values

    overrides = {"estimator.seed": seed, **{f"plant.{k}": v for k, v in plant}}
    r = run_closed_loop(scenario, reference, mode, overrides=overrides)[0]
    ctrl = by_component(run_values(scenario, reference, mode, overrides))["controller"]
    late = r["time"] > 35
    m = metrics(r)
    lo, hi = window_for(float(r["time"][-1]))
    window = (r["time"] >= lo) & (r["time"] <= hi)
    return {
        "rms": m.rms_error,
        # what bench/estimator_reference.py records of a run (tests/data/estimator_reference.json)
        "reference_metrics": {**m.as_dict(),
                              **{f"rms_{name}": math.sqrt(float(np.mean(r[f"estimator.{name}"][window] ** 2)))
                                 for name in ("T_d_hat", "innovation")}},
        "bounds": ControllerParams.from_flat(ctrl).bounds(),
        "range": {name: (float(np.min(r[f"controller.{name}"])), float(np.max(r[f"controller.{name}"])))
                  for name in ("alpha0_hat", "alpha3_hat", "alpha4_hat", "E_hat")},
        "finite": all(np.all(np.isfinite(r[n])) for n in r.dtype.names),
        "T_d_hat_max": float(np.max(np.abs(r["estimator.T_d_hat"]))),
        "T_d_hat_late": float(np.mean(r["estimator.T_d_hat"][late])),
        "compensation_late": float(np.mean(r["estimator.T_d_hat"][late] + r["controller.E_hat"][late])),
    }


def rms(reference: str, scenario: str, mode: str, seed: int = 0, **plant) -> float:
    return run(reference, scenario, mode, seed, **plant)["rms"]


def table(references, with_ab: bool) -> dict:
    """{(reference, scenario, mode): RMS error} for ABFO, ABFORO, the oracle (and AB)."""
    modes = LEARNED + (("AB",) if with_ab else ())
    return {(r, s, m): rms(r, s, m) for r in references for s in SCENARIOS for m in modes}


def check_the_composite_mode(table, reference, scenario):
    # the composite mode (controller mode 4) within 5 % of the oracle and never above ABFORO
    composite = rms(reference, scenario, "composite")
    assert composite <= 1.05 * table[reference, scenario, "oracle"]
    assert composite <= table[reference, scenario, "ABFORO"]


def check_oracle_is_the_floor(table, reference, scenario):
    # at or below every mode within 2 % (measured: lowest everywhere; equal to ABFORO in
    # S1, where the nominal model is already the truth and T_d = 0)
    modes = [m for m in ("AB", "ABFO", "ABFORO") if (reference, scenario, m) in table]
    best = min(table[reference, scenario, m] for m in modes)
    assert table[reference, scenario, "oracle"] <= 1.02 * best


def check_estimates_stay_inside_their_ranges(table):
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
