"""Time one online step of the DEKF-trained recurrent network (predict + train).

Run from the repository root:  python bench/bench_dekf.py [--steps N] [--repeats R]

Prints the median over repeats of the mean time per (predict + train) step at the
default sizes (target: < 100 us on the 2-core build machine), per-step percentiles
(the real-time budget cares about the tail), a breakdown into the parts of a step,
and, measured in the same run, two baselines: the same code with one global EKF
group, and a naive implementation (allocating reference network, textbook per-group
DEKF with explicit matrices, as a first draft would write it).
"""
from __future__ import annotations

import argparse
import pathlib
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from fmus.models.rnn_learner import RnnDekfLearner, RnnParams  # noqa: E402


def signals(n: int):
    t = np.arange(n) * 1e-3
    v = 0.2 * np.sin(np.pi * t)
    X = np.stack([v / 0.2, np.cos(np.pi * t), np.zeros(n)], axis=1)
    d = 0.02 * np.tanh(v / 0.05) - 0.01 * v + 0.002 * np.random.default_rng(1).standard_normal(n)
    return X, d


class NaiveLearner:
    """The same algorithm written the obvious way: allocating forward/RTRL, one loop over
    groups with explicit matrix products and a 1 x 1 inverse, fresh arrays every step."""

    def __init__(self, params: RnnParams):
        ref = RnnDekfLearner(params)
        self.net, self.p = ref.net, params
        self.w = ref.w.copy()
        self.groups = ref.ekf.groups
        self.K = [np.eye(g.stop - g.start) / params.epsilon for g in self.groups]
        self.h1_pred = np.zeros(params.n_hidden1)
        self.h1 = np.zeros(params.n_hidden1)
        self.P = np.zeros((params.n_hidden1, self.net.n_w1))
        self.r, self.q = params.R_anneal * params.R, params.Q_anneal * params.Q

    def predict(self, x):
        y, self.h1_pred = self.net.output(self.w, x, self.h1_pred)
        return y

    def train(self, x, target):
        y, self.h1, self.P, C = self.net.output_and_gradient(self.w, x, self.h1, self.P)
        Ck = [C[None, g] for g in self.groups]
        Gamma = np.linalg.inv(sum(c @ K @ c.T for c, K in zip(Ck, self.K)) + self.r)
        phi = target - y
        for k, (g, c) in enumerate(zip(self.groups, Ck)):
            G = self.K[k] @ c.T @ Gamma
            self.w[g] += (G * phi).ravel()
            self.K[k] = self.K[k] - G @ c @ self.K[k] + self.q * np.eye(len(self.K[k]))
        self.r = max(self.p.R, self.p.R_decay * self.r)
        self.q = max(self.p.Q, self.p.Q_decay * self.q)
        return phi


def time_block(learner, X, d, start: int, steps: int, what: str = "both") -> np.ndarray:
    """Per-step times (us) of ``steps`` consecutive steps from sample ``start``."""
    times = np.empty(steps)
    n = len(d)
    clock = time.perf_counter_ns
    predict, train = learner.predict, learner.train
    for i in range(steps):
        k = (start + i) % n
        x = X[k]
        t0 = clock()
        if what != "train":
            predict(x)
        if what != "predict":
            train(x, d[k])
        times[i] = clock() - t0
    return times / 1e3


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=4000, help="steps per repeat and variant")
    ap.add_argument("--repeats", type=int, default=9)
    args = ap.parse_args(argv)
    X, d = signals(20000)
    p = RnnParams()
    steps = args.steps

    learner = RnnDekfLearner(p)
    off = RnnDekfLearner(p)
    off.learning = False
    glob = RnnDekfLearner(p.replace(decoupled=0))
    naive = NaiveLearner(p)
    # warm-up past the start of Q annealing (Q_anneal = 10 decays over ~2300 updates)
    for lrn in (learner, glob, naive):
        time_block(lrn, X, d, 0, 2500)

    # The machine's speed drifts (+-30% seen on pure Python loops), so every repeat
    # times all variants back to back and ratios are taken within a repeat.
    variants = {
        "DEKF predict + train": (learner, "both", steps),
        "  predict only": (learner, "predict", steps),
        "  train only (forward + RTRL + DEKF)": (learner, "train", steps),
        "  train, learning off (forward + RTRL)": (off, "train", steps),
        "global EKF predict + train": (glob, "both", steps),
        "naive DEKF predict + train": (naive, "both", max(steps // 5, 200)),
    }
    means = {name: [] for name in variants}
    per_step = []
    start = 2500
    for _ in range(args.repeats):
        for name, (lrn, what, n) in variants.items():
            times = time_block(lrn, X, d, start, n, what)
            means[name].append(times.mean())
            if name == "DEKF predict + train":
                per_step.append(times)
        start += steps
    per_step = np.concatenate(per_step)
    med = {name: statistics.median(v) for name, v in means.items()}
    ratio = {name: statistics.median(a / b for a, b in zip(v, means["DEKF predict + train"]))
             for name, v in means.items()}

    print(f"RnnDekfLearner defaults ({p.n_inputs}/{p.n_hidden1}/{p.n_hidden2}, {learner.net.n_weights} weights, "
          f"{len(learner.ekf.groups)} node-decoupled groups), {args.repeats} repeats x {steps} steps:")
    for name in variants:
        extra = "" if name == "DEKF predict + train" else f"   (x{ratio[name]:.2f})"
        print(f"  {name:40s} median {med[name]:7.1f} us/step{extra}")
    print(f"  per-step percentiles of predict + train: p50 {np.percentile(per_step, 50):.1f}, "
          f"p99 {np.percentile(per_step, 99):.1f}, max {per_step.max():.1f} us")
    print(f"target < 100 us/step for predict + train: {'met' if med['DEKF predict + train'] < 100 else 'NOT met'}")


if __name__ == "__main__":
    main()
