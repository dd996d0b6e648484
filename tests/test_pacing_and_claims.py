"""The real-time pacer on a fake clock, and the comparison's claims on hand-made tables."""
from __future__ import annotations

import pytest

from orchestrator.cosim import realtime
from orchestrator.study.experiment import CLAIMS, evaluate_claims


class FakeClock:
    """perf_counter and sleep that only move when slept (or spun)."""

    def __init__(self):
        self.now = 100.0
        self.slept = 0.0

    def perf_counter(self):
        self.now += 1e-7  # each look at the clock costs a little (the spin ends)
        return self.now

    def sleep(self, seconds, slice_s=0.05):
        self.now += seconds
        self.slept += seconds
        return False


@pytest.mark.parametrize("rtf", [0.5, 1.0, 4.0])
def test_the_pacer_holds_each_step_to_step_over_rtf(monkeypatch, rtf):
    clock = FakeClock()
    monkeypatch.setattr(realtime.time, "perf_counter", clock.perf_counter)
    monkeypatch.setattr(realtime.signals, "sleep", clock.sleep)
    pacer = realtime.Pacer(rtf, step=1e-3)
    pacer.start(0.0)
    start = clock.now
    for k in range(200):
        pacer.wait(k * 1e-3)
    # the 200th step starts 199 ms / RTF after the first (a deadline per step, not per run)
    assert clock.now - start == pytest.approx(199e-3 / rtf, rel=1e-3)
    report = pacer.report()
    assert report["steps"] == 200 and report["overruns"] == 0
    assert report["lateness_ms"]["max"] < 0.01


def test_a_late_step_is_an_overrun(monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr(realtime.time, "perf_counter", clock.perf_counter)
    monkeypatch.setattr(realtime.signals, "sleep", clock.sleep)
    pacer = realtime.Pacer(1.0, step=1e-3)
    pacer.start(0.0)
    pacer.wait(0.0)
    clock.now += 5e-3  # the step took 5 ms
    pacer.wait(1e-3)
    report = pacer.report()
    assert report["overruns"] == 1 and report["lateness_ms"]["max"] == pytest.approx(4.0, abs=0.01)


def row(ab, abfo, abforo, oracle):
    return {m: {"rms_error": v, "max_error": 0.0, "rms_u": 0.0}
            for m, v in (("AB", ab), ("ABFO", abfo), ("ABFORO", abforo), ("oracle", oracle))}


def test_claims_pass_and_fail_where_they_should():
    table = {
        "S1": row(1.0, 0.4, 0.404, 0.407),  # ABFO 0.4x AB: pass; ABFORO exactly 1.01x ABFO: pass; oracle 1.0175x: pass
        "S2": row(1.0, 0.6, 0.61, 0.5),     # ABFO 0.6x AB: FAIL; ABFORO 1.017x ABFO: FAIL
        "S3": row(1.0, 0.5, 0.44, 0.45),    # exactly 0.5x: pass; ABFORO 0.88x: pass; oracle 1.023x the best: FAIL
        "S4": row(1.0, 0.3, 0.22, 0.2),     # ABFORO 0.73x ABFO: FAIL against 0.7, pass against 1.01
    }
    got = {(c["scenario"], c["claim"]): c["passed"] for c in evaluate_claims(table, "R1")}
    assert got[("S1", "ABFO <= 0.5 x AB")] and got[("S1", "ABFORO <= 1.01 x ABFO")]
    assert not got[("S2", "ABFO <= 0.5 x AB")] and not got[("S2", "ABFORO <= 1.01 x ABFO")]
    assert got[("S3", "ABFO <= 0.5 x AB")] and got[("S3", "ABFORO <= 0.9 x ABFO")]
    assert not got[("S4", "ABFORO <= 0.7 x ABFO")] and got[("S4", "ABFORO <= 1.01 x ABFO")]
    oracle = {s: p for (s, claim), p in got.items() if claim.startswith("oracle")}
    assert oracle == {"S1": True, "S2": True, "S3": False, "S4": True}
    ratios = {(c["scenario"], c["claim"]): c["ratio"] for c in evaluate_claims(table)}
    assert ratios[("S4", "ABFORO <= 0.7 x ABFO")] == pytest.approx(0.22 / 0.3, rel=1e-12)
    assert ratios[("S3", "oracle lowest (within 2 %)")] == pytest.approx(0.45 / 0.44, rel=1e-12)
    assert len(got) == len(CLAIMS) + 4 == 13
    # S3's 0.9 is claimed on R1 only; every other claim is made on R2 and R3 too
    other = {(c["scenario"], c["claim"]) for c in evaluate_claims(table, "R2")}
    assert other == set(got) - {("S3", "ABFORO <= 0.9 x ABFO")}


def test_claims_only_for_the_scenarios_in_the_table():
    got = evaluate_claims({"S4": row(1.0, 0.3, 0.1, 0.1)})
    assert {c["scenario"] for c in got} == {"S4"} and len(got) == 3  # <= 1.01, <= 0.7, the oracle
