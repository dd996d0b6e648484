"""The estimator's cost per sample, this code against an earlier commit's, in one run.

    python bench/bench_estimator.py [--against REV] [--steps N] [--repeats R]

One estimator sample = ``output`` (T_d_hat for the controller) + ``update`` (prediction
stream, target, DEKF update on the aligned inputs, DOB and input filter), on the seeded
inputs of bench/estimator_reference.py (every input nonzero). Two settings: learning on
every sample (dead zone 0, no start-up delay: the worst case) and as shipped (dead zone
1 mN m after 2 s). The models package of REV (default: the commit before the
estimator's speed-up) is taken out of git into a temporary folder and imported under
another name; the variants alternate within each repeat, and the table gives medians
over repeats in microseconds and their ratio, which the machine's speed drift does not
move. It also checks that both compute the same outputs (to 1e-12).
"""
from __future__ import annotations

import argparse
import importlib
import io
import pathlib
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from estimator_reference import alone_inputs  # noqa: E402

BEFORE = "9a77628"  # main before the estimator was made faster
SETTINGS = {"learning every sample": {"dead_zone": 0.0, "learning_delay": 0.0}, "as shipped": {}}


def models_of(rev: str, folder: pathlib.Path):
    """fmus/models as of ``rev``, imported as the package ``models_<rev>``."""
    tar = subprocess.run(["git", "archive", rev, "fmus/models"], cwd=ROOT, capture_output=True, check=True).stdout
    with tarfile.open(fileobj=io.BytesIO(tar)) as archive:
        archive.extractall(folder, filter="data")
    name = f"models_{rev}"
    (folder / "fmus" / "models").rename(folder / name)
    sys.path.insert(0, str(folder))
    return importlib.import_module(f"{name}.estimator")


def one_run(module, settings: dict, inputs: list) -> tuple[float, np.ndarray]:
    """us per sample, and T_d_hat at every sample."""
    est = module.DekfRnnEstimator(module.EstimatorParams.from_flat(**settings))
    out = np.empty(len(inputs))
    t0 = time.perf_counter()
    for k, u in enumerate(inputs):
        t = k * 1e-3
        out[k] = est.output(t, u)[0]
        est.update(t, u, 1e-3)
    return (time.perf_counter() - t0) / len(inputs) * 1e6, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", default=BEFORE, help="the git revision to compare with (default %(default)s)")
    ap.add_argument("--steps", type=int, default=6000)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    from fmus.models import estimator as now

    inputs = np.tile(alone_inputs(), (args.steps // 4000 + 1, 1))[:args.steps].tolist()
    with tempfile.TemporaryDirectory() as tmp:
        before = models_of(args.against, pathlib.Path(tmp))
        print(f"estimator, us per sample (output + update), medians of {args.repeats} x {args.steps}:")
        print(f"{'setting':24s} {args.against:>10s} {'this code':>10s} {'ratio':>7s}  same T_d_hat (1e-12)")
        for label, settings in SETTINGS.items():
            times = {"before": [], "now": []}
            for _ in range(args.repeats):
                for key, module in (("before", before), ("now", now)):
                    us, out = one_run(module, settings, inputs)
                    times[key].append(us)
                    if key == "before":
                        ref = out
            same = np.allclose(out, ref, rtol=1e-12, atol=1e-15)
            b, n = statistics.median(times["before"]), statistics.median(times["now"])
            print(f"{label:24s} {b:10.1f} {n:10.1f} {n / b:7.2f}  {'yes' if same else 'NO'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
