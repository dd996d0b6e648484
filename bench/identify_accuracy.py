"""The friction identification on the simulated plant: recovered against true, and what
the identified nominal model does for ABFO (issue 14).

    .venv/bin/python bench/identify_accuracy.py [--scenario S2] [--backend inprocess|fmu]
                                                [--seed 0] [--out results/identify_bench] [--no-abfo]

Prints the estimates with their 95 % intervals against the plant's true friction (the
oracle's nominal model of the scenario), then the RMS tracking error of ABFO on R1 with
the paper's nominal model, the identified one and the true one (40 s, in process).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from orchestrator.identify import PARAMETERS, identify  # noqa: E402
from orchestrator.study.experiment import metrics, run_values  # noqa: E402
from orchestrator.study.runner import run_closed_loop  # noqa: E402


def true_nominal(scenario: str) -> dict[str, float]:
    values = run_values(scenario, "R1", "oracle")
    return {k: values[f"controller.{k}"] for k in PARAMETERS}


def abfo_rms(scenario: str, nominal: dict[str, float] | None) -> float:
    overrides = {f"controller.{k}": v for k, v in (nominal or {}).items()}
    result, _ = run_closed_loop(scenario, "R1", "ABFO", overrides=overrides)
    return metrics(result).rms_error


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="S2")
    ap.add_argument("--backend", choices=["inprocess", "fmu"], default="inprocess")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="results/identify_bench")
    ap.add_argument("--no-abfo", action="store_true")
    args = ap.parse_args()
    t0 = time.perf_counter()
    result = identify(ROOT / "systems" / "ballscrew.ssp", parameter_sets=[args.scenario], backend=args.backend,
                      out=args.out, seed=args.seed)
    wall = time.perf_counter() - t0
    truth = true_nominal(args.scenario)
    print(f"{args.scenario}, seed {args.seed}, {args.backend}: identification {wall:.1f} s wall "
          f"({result.record.plan.duration:.1f} s of experiment)")
    print(f"{'parameter':9s} {'true':>10s} {'identified':>11s} {'error':>8s}   95 % interval")
    for k in PARAMETERS:
        v, lo, hi = result.parameters[k], *result.intervals[k]
        inside = "yes" if lo <= truth[k] <= hi else "NO"
        print(f"{k:9s} {truth[k]:10.5g} {v:11.5g} {100 * (v / truth[k] - 1):+7.2f} %   [{lo:.5g}, {hi:.5g}] "
              f"(true inside: {inside})")
    for w in result.warnings:
        print("warning:", w)
    print(f"report: {result.files['report']}")
    if not args.no_abfo:
        paper, ident, true = abfo_rms(args.scenario, None), abfo_rms(args.scenario, result.parameters), \
            abfo_rms(args.scenario, truth)
        print(f"\nABFO on R1, {args.scenario}, RMS error over [20, 40] s (rad):")
        print(f"  paper's nominal model      {paper:.4e}")
        print(f"  identified nominal model   {ident:.4e}   ({ident / paper:.3f} x paper, need <= 0.8)")
        print(f"  true plant's friction      {true:.4e}   (identified / true = {ident / true:.3f}, need <= 1.2)")
    sys.stdout.flush()
    os._exit(0)  # pythonfmu's exit-path bug (docs/fmus.md) when FMUs were loaded


if __name__ == "__main__":
    main()
