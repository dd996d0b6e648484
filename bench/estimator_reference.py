"""Record what the estimator computes, to check a faster implementation against it.

    python bench/estimator_reference.py [--out tests/data/estimator_reference.json]

Writes, with full float precision (repr round-trips), what the code checked out now
computes:

- ``closed loop``: the 40 s ABFORO runs of the benchmark on R1 (S1-S4, in process):
  the RMS and max position error, the RMS command, the RMS of T_d_hat and of the
  innovation over the metrics window;
- ``estimator alone``: the estimator stepped on fixed, seeded inputs (every input,
  the friction regressors included, nonzero; learning on every sample), its outputs
  every 50 samples and its whole state at the end (weights, covariances, hidden states,
  sensitivities, filters, the projection's fit).

tests/test_estimator_reference.py compares the code under test with this file to 1e-12.
Regenerate it only when the estimator's behaviour is meant to change, and say so in
the commit; a speed-up must leave the file as it is.
"""
from __future__ import annotations

import argparse
import json
import math
import pathlib
import subprocess
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SCENARIOS = ("S1", "S2", "S3", "S4")
STEPS = 4000  # estimator alone
EVERY = 50


def alone_inputs(n: int = STEPS) -> np.ndarray:
    """(n, 7) inputs q, q_dot, u, T_f_hat and the three regressors: smooth, seeded, all nonzero."""
    t = np.arange(n) * 1e-3
    rng = np.random.default_rng(7)
    q = 0.05 * np.sin(2 * np.pi * 0.5 * t) + 1e-4 * rng.standard_normal(n)
    q_dot = 0.05 * np.pi * np.cos(2 * np.pi * 0.5 * t) + 1e-3 * rng.standard_normal(n)
    T_f_z0 = 0.02 * np.tanh(q_dot / 0.01)
    T_f_z1 = -0.003 * np.sin(3 * t)
    T_f_v = 0.01 * q_dot
    T_f_hat = T_f_z0 + T_f_z1 + T_f_v
    u = T_f_hat + 0.01 * np.sin(2 * np.pi * 3 * t) + 0.002 * rng.standard_normal(n)
    return np.column_stack([q, q_dot, u, T_f_hat, T_f_z0, T_f_z1, T_f_v])


def run_alone(estimator_cls, params_cls) -> dict:
    """The estimator on :func:`alone_inputs`; outputs every EVERY samples and its final state."""
    est = estimator_cls(params_cls.from_flat(dead_zone=0.0, learning_delay=0.0))
    outputs = []
    for k, u in enumerate(alone_inputs().tolist()):
        t = k * 1e-3
        y = est.output(t, u)
        if k % EVERY == 0:
            outputs.append([t, *map(float, y)])
        est.update(t, u, 1e-3)
    return {"outputs": outputs, "state": est.state()}


def run_closed(scenario: str) -> dict:
    from orchestrator.study.experiment import metrics, window_for
    from orchestrator.study.runner import run_closed_loop

    r = run_closed_loop(scenario, "R1", "ABFORO")[0]
    m = metrics(r)
    lo, hi = window_for(40.0)
    w = (r["time"] >= lo) & (r["time"] <= hi)
    return {**m.as_dict(),
            "rms_T_d_hat": math.sqrt(float(np.mean(r["estimator.T_d_hat"][w] ** 2))),
            "rms_innovation": math.sqrt(float(np.mean(r["estimator.innovation"][w] ** 2)))}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "tests" / "data" / "estimator_reference.json"))
    args = ap.parse_args(argv)
    from fmus.models.estimator import DekfRnnEstimator, EstimatorParams

    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    out = {"made by": "bench/estimator_reference.py", "commit": commit,
           "estimator alone": run_alone(DekfRnnEstimator, EstimatorParams),
           "closed loop": {f"R1 {s} ABFORO": run_closed(s) for s in SCENARIOS}}
    path = pathlib.Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=0) + "\n")
    print(f"wrote {path} (commit {commit[:10]})")
    for k, v in out["closed loop"].items():
        print(f"  {k}: rms_error {v['rms_error']!r}")
    sys.stdout.flush()
    import os
    os._exit(0)


if __name__ == "__main__":
    main()
