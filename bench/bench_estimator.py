"""Time one step of the whole estimator (FMU's work per sample) against the learner alone.

    python bench/bench_estimator.py [--steps N] [--repeats R]

One estimator step = T_d_hat for the controller (output, no state change) + update
(prediction stream, DEKF update on the aligned inputs, DOB and input filter). The
learner alone (predict + train) is measured in the same repeats, so the ratio is
free of the machine's speed drift. Learning is forced on every sample (dead zone 0,
no start-up delay), the worst case. Prints medians over repeats, in microseconds.
"""
from __future__ import annotations

import argparse
import math
import pathlib
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from fmus.models.estimator import DekfRnnEstimator, EstimatorParams  # noqa: E402


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    n = args.steps
    t = np.arange(n) * 1e-3
    q, q_dot = 0.05 * np.sin(2 * np.pi * 0.2 * t), 0.05 * 2 * np.pi * 0.2 * np.cos(2 * np.pi * 0.2 * t)
    u = 0.1 * np.sign(q_dot) + 0.01 * np.random.default_rng(1).standard_normal(n)
    params = EstimatorParams.from_flat(dead_zone=0.0, learning_delay=0.0)
    full, alone = [], []
    for _ in range(args.repeats):
        est = DekfRnnEstimator(params)
        t0 = time.perf_counter()
        for k in range(n):
            x = est.Inputs(q[k], q_dot[k], u[k], 0.0)  # the friction regressors stay 0
            est.output(k * 1e-3, x)
            est.update(k * 1e-3, x, 1e-3)
        full.append((time.perf_counter() - t0) / n * 1e6)
        learner = DekfRnnEstimator(params).learner
        x = np.column_stack([q_dot / 0.1, q / 0.1])
        t0 = time.perf_counter()
        for k in range(n):
            learner.predict(x[k])
            learner.train(x[k], u[k])
        alone.append((time.perf_counter() - t0) / n * 1e6)
    f, a = statistics.median(full), statistics.median(alone)
    print(f"estimator step (output + update), median of {args.repeats} x {n}: {f:.1f} us")
    print(f"learner alone (predict + train), same repeats:              {a:.1f} us")
    print(f"ratio estimator / learner: {f / a:.2f}; budget at 1 kHz: 1000 us (target < 100 us)")


if __name__ == "__main__":
    main()
