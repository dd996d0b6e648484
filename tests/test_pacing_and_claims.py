"""The real-time pacer on a fake clock, and the comparison's claims on hand-made tables."""
from __future__ import annotations

import pytest

from orchestrator.cosim import realtime
from orchestrator.study.experiment import CLAIMS, REFERENCES, SCENARIOS, evaluate_claims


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


def row(ab, abfo, abforo, oracle, composite=None):
    values = (("AB", ab), ("ABFO", abfo), ("ABFORO", abforo), ("oracle", oracle), ("composite", composite))
    return {m: {"rms_error": v, "max_error": 0.0, "rms_u": 0.0} for m, v in values if v is not None}


def test_claims_pass_and_fail_where_they_should():
    table = {
        "S1": row(1.0, 0.4, 0.404, 0.407, 0.404),  # ABFO 0.4x AB: pass; ABFORO exactly 1.01x ABFO: pass;
                                                   # oracle 1.0175x: pass; composite 0.993x oracle, equal to ABFORO: pass
        "S2": row(1.0, 0.6, 0.61, 0.5, 0.53),      # ABFO 0.6x AB: FAIL; ABFORO 1.017x ABFO: FAIL; composite 1.06x: FAIL
        "S3": row(1.0, 0.5, 0.44, 0.45, 0.4405),   # exactly 0.5x: pass; oracle 1.023x the best: FAIL;
                                                   # composite 0.979x oracle but 1.001x ABFORO: FAIL
        "S4": row(1.0, 0.3, 0.22, 0.2, 0.21),      # ABFORO 0.73x ABFO: FAIL against 0.7, pass against 1.01
    }
    got = {(c["scenario"], c["claim"]): c["passed"] for c in evaluate_claims(table, "R1")}
    assert got[("S1", "ABFO <= 0.5 x AB")] and got[("S1", "ABFORO <= 1.01 x ABFO")]
    assert not got[("S2", "ABFO <= 0.5 x AB")] and not got[("S2", "ABFORO <= 1.01 x ABFO")]
    assert got[("S3", "ABFO <= 0.5 x AB")]
    assert not got[("S4", "ABFORO <= 0.7 x ABFO")] and got[("S4", "ABFORO <= 1.01 x ABFO")]
    oracle = {s: p for (s, claim), p in got.items() if claim.startswith("oracle")}
    assert oracle == {"S1": True, "S2": True, "S3": False, "S4": True}
    assert {s: p for (s, claim), p in got.items() if claim == "composite <= 1.05 x oracle"} == \
        {"S1": True, "S2": False, "S3": True, "S4": True}
    assert {s: p for (s, claim), p in got.items() if claim == "composite <= 1 x ABFORO"} == \
        {"S1": True, "S2": True, "S3": False, "S4": True}
    ratios = {(c["scenario"], c["claim"]): c["ratio"] for c in evaluate_claims(table)}
    assert ratios[("S4", "ABFORO <= 0.7 x ABFO")] == pytest.approx(0.22 / 0.3, rel=1e-12)
    # the oracle against the lowest of the paper's modes, not the composite's
    assert ratios[("S3", "oracle <= 1.02 x min(AB, ABFO, ABFORO)")] == pytest.approx(0.45 / 0.44, rel=1e-12)
    # on R1: 3 x ABFO vs AB + 4 x ABFORO vs ABFO + S4's 0.7 + 4 x oracle + 2 x 4 composite
    assert len(got) == 3 + 4 + 1 + 4 + 8 == 20
    # S4's 0.7 is claimed on R1 only (withdrawn on R2 and R3); every other claim is made there too
    other = {(c["scenario"], c["claim"]) for c in evaluate_claims(table, "R2")}
    assert other == set(got) - {("S4", "ABFORO <= 0.7 x ABFO")}


def test_the_withdrawn_claims_are_not_made():
    # S4 <= 0.7 x ABFO on R2 and R3, S3 <= 0.9 x ABFO on R1: no longer claimed anywhere
    table = {s: row(1.0, 0.3, 0.29, 0.28, 0.28) for s in ("S3", "S4")}
    for reference in ("R1", "R2", "R3"):
        claims = {(c["scenario"], c["claim"]) for c in evaluate_claims(table, reference)}
        assert ("S3", "ABFORO <= 0.9 x ABFO") not in claims
        assert (("S4", "ABFORO <= 0.7 x ABFO") in claims) == (reference == "R1")


def test_claims_name_their_scenarios_and_references():
    # a scenario or reference the claims do not name gets none (adding one to the tables
    # does not silently give it every claim)
    assert evaluate_claims({"S9": row(1.0, 1.0, 1.0, 1.0, 1.0)}) == []
    assert evaluate_claims({"S1": row(1.0, 1.0, 1.0, 1.0, 1.0)}, "R9") == []
    for c in CLAIMS:
        assert c.scenarios and c.references and set(c.scenarios) <= set(SCENARIOS) and set(c.references) <= set(REFERENCES)


def test_claims_only_for_the_scenarios_and_modes_in_the_table():
    got = evaluate_claims({"S4": row(1.0, 0.3, 0.1, 0.1)})
    # <= 1.01, <= 0.7, the oracle; no composite row: no composite claim
    assert {c["scenario"] for c in got} == {"S4"} and len(got) == 3
    # a selection of modes (cosim compare --mode): a claim against several modes uses those present
    got = evaluate_claims({"S1": {m: v for m, v in row(1.0, 0.3, 0.2, 0.21, 0.2).items() if m in ("ABFORO", "oracle")}})
    assert [(c["claim"], round(c["ratio"], 12)) for c in got] == [("oracle <= 1.02 x min(AB, ABFO, ABFORO)", 1.05)]


def test_the_claims_are_the_ones_stated():
    # the factors as docs/benchmark.md states them (issue 24): written out here, not
    # derived from CLAIMS, so that a loosened factor or a dropped case fails
    every_r, every_s = ("R1", "R2", "R3"), ("S1", "S2", "S3", "S4")
    stated = {
        ("ABFO", ("AB",), 0.5, ("S1", "S2", "S3"), every_r),
        ("ABFORO", ("ABFO",), 1.01, every_s, every_r),
        ("ABFORO", ("ABFO",), 0.7, ("S4",), ("R1",)),
        ("oracle", ("AB", "ABFO", "ABFORO"), 1.02, every_s, every_r),
        ("composite", ("oracle",), 1.05, every_s, every_r),
        ("composite", ("ABFORO",), 1.0, every_s, every_r),
    }
    assert {(c.mode, c.versus, c.factor, c.scenarios, c.references) for c in CLAIMS} == stated
    assert len(CLAIMS) == len(stated)
