"""Friction identification (orchestrator.identify): accuracy on the simulated plant, the
files it writes, the FMU path, the safety of the experiment, bad input.

Reference case (issue 14): scenario S2 (plant.friction_scale = 1.4), the benchmark's
encoder (40000 counts/rev) and 12-bit DAC, seed 0. Tolerances: T_c, T_s, sigma_2
within 5 %, q_dot_s within 15 %, sigma_0 and sigma_1 within 25 % (measured: all within
2.5 %), and the true values inside the stated 95 % intervals.
"""
from __future__ import annotations

import argparse
import json
import socket

import numpy as np
import pytest
from fmpy.util import read_csv
from scipy import signal

from fmus.models import BallScrewPlant, PlantParams
from fmus.models.friction import LuGreParams
from orchestrator.cosim.components import Component, ModelComponent
from orchestrator.cosim.errors import UsageError
from orchestrator.cosim.ssp import read_ssv
from orchestrator.identify import (PARAMETERS, ExperimentParams, ExperimentStopped, add_arguments, build_plan,
                                   identify, main_identify)
from orchestrator.identify.driver import DONE, STOPPING, ExperimentDriver
from orchestrator.identify.plan import HOLD
from orchestrator.identify.presliding import simulate_position
from orchestrator.identify.static import HoldPoints, fit_static, static_map
from orchestrator.study.experiment import metrics, run_values
from orchestrator.study.runner import run_closed_loop

S2 = {"plant.friction_scale": 1.4}
#: a shorter experiment (about 50 s instead of 89 s) for the tests whose point is not accuracy
FAST = {"experiment.n_speeds": 8, "experiment.window_time": 0.6,
        "experiment.n_tones": 3, "experiment.tone_time": 1.5}


def true_friction(scenario: str = "S2") -> dict[str, float]:
    """The plant's true friction: the oracle's nominal model of the scenario."""
    values = run_values(scenario, "R1", "oracle")
    return {k: values[f"controller.{k}"] for k in PARAMETERS}


@pytest.fixture(scope="module")
def s2(system, tmp_path_factory):
    out = tmp_path_factory.mktemp("identify_s2")
    return identify(system, parameter_sets=["S2"], backend="inprocess", out=out, seed=0)


# -- accuracy ----------------------------------------------------------------------------

@pytest.mark.parametrize("name, tolerance", [("T_c", 0.05), ("T_s", 0.05), ("sigma_2", 0.05), ("q_dot_s", 0.15),
                                             ("sigma_0", 0.25), ("sigma_1", 0.25)])
def test_s2_friction_is_recovered(s2, name, tolerance):
    true = true_friction()[name]
    assert s2.parameters[name] == pytest.approx(true, rel=tolerance)


def test_s2_intervals_hold_the_true_values(s2):
    true = true_friction()
    for k in PARAMETERS:
        lo, hi = s2.intervals[k]
        assert lo < s2.parameters[k] < hi, k
        assert lo <= true[k] <= hi, (k, lo, true[k], hi)
        assert hi - lo < 0.1 * true[k], k  # and they are informative


def test_the_start_comes_from_the_data(s2):
    true = true_friction()
    guess = {**s2.static.guess, **s2.presliding.guess}
    for k in PARAMETERS:
        assert guess[k] != true[k]
        assert guess[k] == pytest.approx(true[k], rel=0.5), k  # a reasonable start...
    for k in ("sigma_0", "sigma_1"):  # ...which the fit improves on
        assert abs(s2.parameters[k] - true[k]) < abs(guess[k] - true[k])
    assert not s2.warnings


# -- what it writes ----------------------------------------------------------------------

def test_parameters_json_has_exactly_the_six_names(s2):
    data = json.loads((s2.out / "parameters.json").read_text())
    assert set(data) == {"T_c", "T_s", "q_dot_s", "sigma_0", "sigma_1", "sigma_2"}
    assert data == pytest.approx(s2.parameters, rel=1e-15)


def test_controller_ssv_parses_and_holds_the_nominal_model(s2):
    ps = read_ssv(s2.out / "controller.ssv")
    assert set(ps.values) == set(PARAMETERS)
    assert ps.values == pytest.approx(s2.parameters, rel=1e-15)
    plant = read_ssv(s2.out / "plant.ssv").values
    assert {k: plant[k] for k in PARAMETERS} == pytest.approx(s2.parameters, rel=1e-15)
    assert plant["friction_scale"] == 1.0 and plant["T_s_scale"] == 1.0  # the values are the friction itself
    # both sets are valid parameter records of the models they are for, and the plant's set
    # makes its true friction (no scale factor, no drift, at any time) the identified one
    assert PlantParams.from_flat(plant).true_friction(100.0) == LuGreParams(**ps.values)


def test_fit_json_and_report(s2):
    fit = json.loads((s2.out / "fit.json").read_text())
    assert set(fit["ci95"]) == set(PARAMETERS) and set(fit["methods"]) == set(PARAMETERS)
    assert "bootstrap" in fit["methods"]["T_c"] and "Jacobian" in fit["methods"]["sigma_0"]
    assert fit["seed"] == 0 and fit["J_assumed"] == pytest.approx(0.246)
    report = (s2.out / "report.md").read_text()
    for name in ("stribeck", "presliding", "residuals"):
        assert f"({name}.png)" in report
        assert (s2.out / f"{name}.png").stat().st_size > 10_000
    for k in PARAMETERS:
        assert f"| {k} |" in report
    header = (s2.out / "experiment.csv").open().readline()
    assert header.startswith('"time"') and '"plant.u_applied"' in header


# -- the nominal model in the controller (issue 14) ----------------------------------------

@pytest.mark.slow
def test_abfo_with_the_identified_model(s2):
    def rms(nominal):
        result, _ = run_closed_loop("S2", "R1", "ABFO",
                                    overrides={f"controller.{k}": v for k, v in (nominal or {}).items()})
        return metrics(result).rms_error

    paper, identified, true = rms(None), rms(s2.parameters), rms(true_friction())
    assert identified <= 0.8 * paper       # measured 0.74
    assert identified <= 1.2 * true        # measured 1.00


# -- the FMU path, and any component in the plant's place --------------------------------------

@pytest.mark.slow
def test_through_the_fmus(system, s2):
    fmu = identify(system, parameter_sets=["S2"], backend="fmu", seed=0)
    true = true_friction()
    for k, tolerance in (("T_c", 0.05), ("T_s", 0.05), ("sigma_2", 0.05), ("q_dot_s", 0.15), ("sigma_0", 0.25),
                         ("sigma_1", 0.25)):
        assert fmu.parameters[k] == pytest.approx(true[k], rel=tolerance), k
        # the same code as in process (equal to the last digit when the FMUs are built from this tree; a
        # count flipped by rounding in an older build moves the estimates by far less than this)
        assert fmu.parameters[k] == pytest.approx(s2.parameters[k], rel=0.02), k


class InterfaceOnly(Component):
    """A plant that shows only the plant's interface (as the hardware adapter will)."""

    def __init__(self, inner: Component):
        self.inner, self.name = inner, inner.name
        self.variables = {n: inner.variables[n] for n in ("u", "q", "q_dot", "u_applied")}

    def set_start_values(self, values):
        self.inner.set_start_values(values)

    def initialize(self, start_time, stop_time):
        self.inner.initialize(start_time, stop_time)

    def refs(self, names):
        self.check_names(names)
        return self.inner.refs(names)

    def get(self, refs):
        return self.inner.get(refs)

    def set(self, refs, values):
        self.inner.set(refs, values)

    def do_step(self, t, dt):
        self.inner.do_step(t, dt)


@pytest.mark.slow
def test_any_component_with_the_plant_interface_can_be_the_plant():
    plant = InterfaceOnly(ModelComponent("plant", BallScrewPlant))
    result = identify(None, plant=plant, overrides={**S2, **FAST})
    true = true_friction()
    for k in PARAMETERS:
        assert result.parameters[k] == pytest.approx(true[k], rel=0.1), k
    with pytest.raises(UsageError, match="needs a plant with input u and outputs q, q_dot, u_applied"):
        identify(None, plant=ModelComponent("plant", "Trajectory"))


# -- safety and bad input ------------------------------------------------------------------

def one_line(exc_info) -> str:
    text = str(exc_info.value)
    assert "\n" not in text
    return text


def test_limits_too_tight_are_refused_before_anything_runs(system):
    with pytest.raises(UsageError) as e:
        identify(system, backend="inprocess", overrides={"experiment.q_limit": 0.5})
    assert "experiment.q_limit = 0.5 rad is below the travel the sweep needs" in one_line(e)
    assert "raise experiment.q_limit" in one_line(e)
    with pytest.raises(UsageError) as e:
        identify(system, backend="inprocess", overrides={"experiment.v_limit": 1.0})
    assert "experiment.v_limit = 1 rad/s leaves no margin" in one_line(e)
    with pytest.raises(UsageError) as e:
        identify(system, backend="inprocess", overrides={"experiment.t_budget": 30})
    assert "over its time budget experiment.t_budget = 30 s" in one_line(e)
    with pytest.raises(UsageError) as e:
        identify(system, backend="inprocess", overrides={"experiment.settle_time": 0.3})
    assert "shorter than the velocity loop needs to settle" in one_line(e)
    with pytest.raises(UsageError, match="has no parameter q_lim"):
        identify(system, backend="inprocess", overrides={"experiment.q_lim": 1.0})


def test_a_torque_limit_below_break_away_stops_with_u_0(system, tmp_path):
    with pytest.raises(UsageError) as e:
        identify(system, parameter_sets=["S2"], backend="inprocess", out=tmp_path,
                 overrides={"experiment.u_max": 0.1, "experiment.a_max": 0.2, "experiment.v_max": 0.3})
    text = one_line(e)
    assert text.startswith("no motion: the axis did not move")
    assert "below the break-away torque" in text and "raise experiment.u_max" in text
    rows = read_csv(str(tmp_path / "experiment.csv"))
    assert np.all(rows["experiment.u"][-400:] == 0.0)  # the safe state for stop_duration before the end
    assert np.max(np.abs(rows["experiment.u"])) == pytest.approx(0.1)


@pytest.mark.slow
def test_a_limit_hit_during_the_run_commands_0_and_says_so(system, tmp_path):
    # a load larger than break-away appears during the open-loop torque tests: the axis runs away
    plan = build_plan(ExperimentParams.from_flat({k.split(".")[1]: v for k, v in FAST.items()}))
    load = {"plant.load_torque": 0.3, "plant.load_time": plan.presliding[0] + 0.5}
    with pytest.raises(UsageError) as e:
        identify(system, parameter_sets=["S2"], backend="inprocess", out=tmp_path, overrides={**FAST, **load})
    text = one_line(e)
    assert text.startswith("limit hit: q_dot = ") and "experiment.v_limit = 2 rad/s" in text
    assert "the command was set to 0 (the safe state)" in text and "pre-sliding" in text
    rows = read_csv(str(tmp_path / "experiment.csv"))
    assert np.all(rows["experiment.u"][-400:] == 0.0)


@pytest.mark.parametrize("settings, message", [
    ({"experiment.v_max": 0.1}, "not well above the Stribeck velocity"),
    ({"experiment.v_min": 0.1}, "no Stribeck drop it can resolve"),
    ({"experiment.presliding_fraction": 0.03}, "encoder counts peak to peak, too few to resolve sigma_0"),
])
@pytest.mark.slow
def test_an_experiment_that_cannot_excite_the_friction_is_refused(system, settings, message):
    with pytest.raises(UsageError) as e:
        identify(system, parameter_sets=["S2"], backend="inprocess", overrides={**FAST, **settings})
    assert message in one_line(e)


def driver(**settings) -> ExperimentDriver:
    return ExperimentDriver(ExperimentParams.from_flat(settings))


def test_driver_latches_u_0_at_a_limit_then_stops_the_run():
    d = driver(stop_duration=0.01)
    dt = 1e-3
    d.update(0.0, [0.0, 0.0, 0.0], dt)
    assert d.output(d.t, [0.0, 0.0, 0.0]).u != 0.0  # the sweep commands torque
    d.update(d.t, [5.5, 0.0, 0.0], dt)              # past q_limit = 5 rad
    out = d.output(d.t, [5.5, 0.0, 0.0])
    assert out.u == 0.0 and out.status == STOPPING
    with pytest.raises(ExperimentStopped, match="limit hit: q - q\\(0\\) = \\+5.5000 rad passed"):
        for _ in range(20):
            d.update(d.t, [5.5, 0.0, 0.0], dt)


def test_driver_follows_the_plan_and_ends_in_the_safe_state():
    d = driver(**{k.split(".")[1]: v for k, v in FAST.items()})
    v = 0.0
    while d.status != DONE:  # a perfect axis: it moves at the reference, 0.1 N m of friction
        out = d.output(d.t, [0.0, v, 0.0])
        v = out.v_ref
        d.update(d.t, [0.0, v, 0.1], 1e-3)
    assert d.t == pytest.approx(d.plan.duration, abs=1e-3)
    assert d.T_ref == pytest.approx(0.1)
    assert d.output(d.t, [0.0, 0.0, 0.0]).u == 0.0


# -- the parts against independent references ------------------------------------------------------

def test_plan_second_window_of_a_pair_retraces_the_first():
    p = ExperimentParams()
    plan = build_plan(p)
    holds = plan.holds
    assert len(holds) == 2 * p.n_speeds and all(s.kind == HOLD for s in holds)
    dt = 1e-3
    t = np.arange(0.0, plan.sweep_end, dt)
    v, k = np.empty_like(t), 0
    for i, ti in enumerate(t):
        while ti >= plan.segments[k].t1:
            k += 1
        v[i] = plan.segments[k].v_ref(ti, p.a_max)
    q = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1])) * dt])  # trapezoidal
    at = lambda time: np.interp(time, t, q)  # noqa: E731
    for first, second in zip(holds[::2], holds[1::2]):
        assert first.v == -second.v
        assert at(first.window[0]) == pytest.approx(at(second.window[1]), abs=2e-3)
        assert at(first.window[1]) == pytest.approx(at(second.window[0]), abs=2e-3)
    assert plan.planned_travel(p.a_max)[0] < p.q_limit / 1.2


def test_presliding_simulation_equals_the_plant_and_the_linear_limit():
    f = dict(T_c=0.1232, T_s=0.154, q_dot_s=0.056, sigma_0=120.96, sigma_1=6.58, sigma_2=0.014)
    t = np.arange(3000) * 1e-3
    u = 0.06 * np.sin(2 * np.pi * 3.0 * t)
    plant = BallScrewPlant(PlantParams.from_flat(friction_scale=1.4, counts_per_rev=0, dac_bits=0))
    q_plant = []
    for uk in u:
        plant.update(plant.t, [uk], 1e-3)
        q_plant.append(plant.q)
    q = simulate_position(u, 1e-3, 0.246, f)
    assert np.max(np.abs(q - q_plant)) < 1e-7  # the same sub-step, coarser
    # tiny torques: the mass-spring-damper J x'' + (sigma_1 + sigma_2) x' + sigma_0 x = u (lsim, ZOH input)
    small = 1e-4 * np.sin(2 * np.pi * 3.0 * t)
    sys = signal.lti([1.0], [0.246, f["sigma_1"] + f["sigma_2"], f["sigma_0"]])
    _, x, _ = signal.lsim(sys, small, t, interp=False)
    q_small = simulate_position(small, 1e-3, 0.246, f)
    assert np.max(np.abs(q_small[:-1] - x[1:])) < 0.01 * np.max(np.abs(x))


def test_static_fit_recovers_a_known_map_from_noisy_points():
    rng = np.random.default_rng(1)
    true = dict(T_c=0.09, T_s=0.12, q_dot_s=0.04, sigma_2=0.02)
    speeds = np.geomspace(0.004, 1.0, 12)
    v_ref = np.ravel(np.column_stack([speeds, -speeds]))
    se = np.full(v_ref.size, 2e-4)
    T = static_map(v_ref, **true) + 0.003 + se * rng.standard_normal(v_ref.size)  # with a load of 3 mN m
    fit = fit_static(HoldPoints(v_ref, v_ref.copy(), T, se), seed=0)
    for k, v in true.items():
        assert fit.values[k] == pytest.approx(v, rel=0.05), k
        lo, hi = fit.ci95[k]
        assert lo <= v <= hi, k
    assert fit.values["T_off"] == pytest.approx(0.003, abs=3e-4)
    assert 0.3 < fit.chi2_reduced < 3.0


def test_the_uncertainty_of_each_parameter_matches_the_bootstrap_spread_of_the_same_fit():
    # the fit's unknowns are (T_c, T_s - T_c, q_dot_s, sigma_2); T_s is derived, so its
    # Jacobian standard deviation carries var(T_c) + var(dT) + 2 cov(T_c, dT). The reference:
    # the spread of 400 refits to redrawn points (seeded). Both estimate the same spread; with
    # 400 draws a standard deviation is known to about 4 %, so 20 % is 5 of those (measured:
    # ratios 1.00-1.15). Leaving out the covariance term makes T_s's 1.5x too large here.
    rng = np.random.default_rng(1)
    true = dict(T_c=0.09, T_s=0.12, q_dot_s=0.04, sigma_2=0.02)
    speeds = np.geomspace(0.004, 1.0, 12)
    v_ref = np.ravel(np.column_stack([speeds, -speeds]))
    se = np.full(v_ref.size, 2e-4)
    T = static_map(v_ref, **true) + se * rng.standard_normal(v_ref.size)
    fit = fit_static(HoldPoints(v_ref, v_ref.copy(), T, se), seed=3, bootstrap=400)
    for i, k in enumerate(("T_c", "T_s", "q_dot_s", "sigma_2")):
        assert fit.std_jacobian[k] == pytest.approx(fit.std_bootstrap[k], rel=0.2), k
        assert fit.cov[i, i] == pytest.approx(fit.std_bootstrap[k] ** 2, rel=1e-9), k
    lo, hi = fit.ci95["T_s"]  # T_s is close to normal here: the 95 % interval is about +-1.96 std
    assert hi - lo == pytest.approx(2 * 1.96 * fit.std_bootstrap["T_s"], rel=0.2)


# -- the command line's side --------------------------------------------------------------------

@pytest.mark.slow
def test_command_line_options_and_entry_point(system, tmp_path, capsys):
    parser = add_arguments(argparse.ArgumentParser())
    args = parser.parse_args([str(system), "--parameter-set", "S2", "--backend", "inprocess", "--out", str(tmp_path),
                              *[f"--set={k}={v}" for k, v in FAST.items()]])
    assert args.rig is None and args.seed == 0 and args.parameter_set == ["S2"]
    assert main_identify(args) == 0
    printed = capsys.readouterr().out
    assert all(k in printed for k in PARAMETERS) and "report.md" in printed
    assert set(json.loads((tmp_path / "parameters.json").read_text())) == set(PARAMETERS)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:  # held, never answers: no rig there
        silent.bind(("127.0.0.1", 0))
        args.rig = f"udp://127.0.0.1:{silent.getsockname()[1]}"  # the adapter says so in one line (exit status 2)
        with pytest.raises(UsageError, match=f"no DCP rig answers at {args.rig}"):
            main_identify(args)


def test_the_inertia_assumed_is_the_controllers_unless_set(system):
    from orchestrator.identify.api import _system_inertia

    assert _system_inertia(system, [], {}) == pytest.approx(0.246)
    assert _system_inertia(system, [], {"controller.J": 0.3}) == pytest.approx(0.3)
    with pytest.raises(UsageError, match="only plant.\\* and experiment.\\* can be set"):
        identify(None, plant=ModelComponent("plant", BallScrewPlant), overrides={"controller.J": 0.3})
