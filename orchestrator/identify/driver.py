"""The experiment driver: a component that runs the plan (:mod:`.plan`) on a plant.

It sits where a controller would: inputs ``q``, ``q_dot`` (measured) and ``u_applied``
from the plant (or from the hardware adapter, which has the same interface), output
``u`` to its torque input. The math is a :class:`fmus.models.contract.Model`
(:class:`ExperimentDriver`), so the master drives it like any in-process model
(:class:`DriverComponent`, a :class:`orchestrator.cosim.components.ModelComponent`),
its settings are parameters (``experiment.q_limit`` ...), and its state can be saved.

Per segment of the plan:

- hold, stop: PI velocity loop on the measured velocity,
      u = clamp(Kp (v_ref - q_dot) + x_i, +-u_max),   x_i' = Ki (v_ref - q_dot)
  with the integrator frozen while the command saturates and pushes further (no wind-up);
- step, sine: open-loop torque A x level, A sin(2 pi f (t - t0)), clamped to +-u_max,
  with A = presliding_fraction x T_ref;
- rest: u = 0.

T_ref is the smallest mean |u_applied| over the holds' averaging windows (measured
online, only to size the torque tests below break-away; the analysis averages the
recorded data itself).

Safety, checked every step with the measured values: |q - q(0)| > q_limit,
|q_dot| > v_limit, the time budget, and a stall (the command saturated for stall_time
while the speed is not followed: a torque limit below break-away, or an axis that does
not move). Any of them latches the safe state u = 0 at once; after stop_duration at
u = 0 the driver raises :class:`.errors.ExperimentStopped` (a CosimError), which ends
the master's run with the rows recorded so far. At the end of the plan u = 0.
"""
from __future__ import annotations

import math

from fmus.models.contract import Model, Output
from fmus.models.plant import PLANT_INTERFACE

from orchestrator.cosim.components import ModelComponent

from .errors import ExperimentStopped
from .plan import HOLD, SINE, STOP, TORQUE_STEP, ExperimentParams, Plan, build_plan

__all__ = ["ExperimentDriver", "DriverComponent", "DRIVER", "RUNNING", "DONE", "STOPPING"]

RUNNING, DONE, STOPPING = 0, 1, 2
DRIVER = "experiment"  # the driver's component name: --set experiment.q_limit=...


class ExperimentDriver(Model):
    """Runs the identification plan on whatever is connected to u, q, q_dot, u_applied."""

    identifier = "IdentificationExperiment"
    description = "Friction identification experiment: velocity sweep and pre-sliding torque tests, with limits"
    Params = ExperimentParams
    inputs = PLANT_INTERFACE.readers()  # q, q_dot, u_applied: what a plant offers
    outputs = (
        Output("u", "N.m", "torque command (0 in the safe state)", depends_on=("q_dot",)),
        Output("v_ref", "rad/s", "speed reference of the velocity loop (0 outside the sweep)"),
        Output("segment", "1", "index of the running segment of the plan"),
        Output("status", "1", "0 running, 1 done, 2 stopped (a limit, a stall, the time budget)"),
        Output("T_ref", "N.m", "smallest mean |torque| of the sweep's windows so far (0 before the first)"),
    )

    # -- state ------------------------------------------------------------------------
    def _reset(self) -> None:
        self.plan: Plan = build_plan(self.params)
        self.Kp, self.Ki = self.params.gains
        self.k = 0                 # running segment
        self.x_i = 0.0             # N.m, the loop's integrator
        self.status = RUNNING
        self.q_start: float | None = None
        self.saturated_for = 0.0   # s
        self.window_sum, self.window_n = 0.0, 0
        self.T_ref = math.inf      # N.m
        self.stopped_at = 0.0      # s
        self.stop_reason, self.stop_message = "", ""

    _STATE = ("k", "x_i", "status", "q_start", "saturated_for", "window_sum", "window_n", "T_ref", "stopped_at",
              "stop_reason", "stop_message")

    def _get_state(self) -> dict:
        return {k: getattr(self, k) for k in self._STATE}

    def _set_state(self, state: dict) -> None:
        for k in self._STATE:
            setattr(self, k, state[k])

    # -- the law ----------------------------------------------------------------------
    def _command(self, t: float, q_dot: float) -> tuple[float, float, float]:
        """(u clamped, u before the clamp, v_ref) at time t."""
        if self.status != RUNNING:
            return 0.0, 0.0, 0.0
        seg = self.plan.segments[self.k]
        if seg.kind in (HOLD, STOP):
            v_ref = seg.v_ref(t, self.params.a_max)
            raw = self.Kp * (v_ref - q_dot) + self.x_i
        else:
            v_ref = 0.0
            amplitude = self.params.presliding_fraction * self.T_ref if math.isfinite(self.T_ref) else 0.0
            if seg.kind == TORQUE_STEP:
                raw = seg.level * amplitude
            elif seg.kind == SINE:
                raw = amplitude * math.sin(2.0 * math.pi * seg.frequency * (t - seg.t0))
            else:
                raw = 0.0
        u_max = self.params.u_max
        return min(max(raw, -u_max), u_max), raw, v_ref

    def _output(self, t, u):
        cmd, _, v_ref = self._command(t, u[1])
        T_ref = self.T_ref if math.isfinite(self.T_ref) else 0.0
        return self.Outputs(cmd, v_ref, float(self.k), float(self.status), T_ref)

    def _update(self, t, u, dt):
        q, q_dot, u_applied = u
        if self.status == STOPPING:
            if t + dt - self.stopped_at >= self.params.stop_duration - 1e-9:
                raise ExperimentStopped(self.stop_reason, self.stop_message)
            return
        if self.status == DONE:
            return
        if self.q_start is None:
            self.q_start = q
        if self._check_limits(t, q, q_dot):
            return
        seg = self.plan.segments[self.k]
        if seg.kind in (HOLD, STOP):
            self._loop_step(t, dt, seg, q_dot, u_applied)
        while self.k < len(self.plan.segments) and t + dt >= self.plan.segments[self.k].t1 - 1e-9:
            self._leave_segment(t + dt)
            self.k += 1
        if self.k == len(self.plan.segments):
            self.k -= 1
            if self.status == RUNNING:
                self.status = DONE

    def _loop_step(self, t: float, dt: float, seg, q_dot: float, u_applied: float) -> None:
        cmd, raw, v_ref = self._command(t, q_dot)
        e = v_ref - q_dot
        if cmd == raw or (raw > cmd) != (e > 0.0):  # integrate unless it winds the saturation up
            self.x_i = min(max(self.x_i + self.Ki * e * dt, -self.params.u_max), self.params.u_max)
        self.saturated_for = self.saturated_for + dt if cmd != raw else 0.0
        if self.saturated_for >= self.params.stall_time:
            self._stall(t, seg, v_ref, q_dot)
        if seg.window is not None and seg.window[0] < t <= seg.window[1]:
            self.window_sum += abs(u_applied)  # the torque over [t - dt, t]
            self.window_n += 1

    def _leave_segment(self, t: float) -> None:
        if self.window_n:
            self.T_ref = min(self.T_ref, self.window_sum / self.window_n)
        self.window_sum, self.window_n = 0.0, 0

    # -- safety -----------------------------------------------------------------------
    def _stop(self, t: float, reason: str, what: str, advice: str) -> bool:
        """Latch the safe state u = 0 (from this step on) and remember why."""
        self.status = STOPPING
        self.stopped_at = t
        self.stop_reason = reason
        self.stop_message = (f"{what} at t = {t:.4g} s during {self.plan.segments[self.k].describe()}; the command "
                             f"was set to 0 (the safe state) and the experiment stopped; {advice}")
        if self.params.stop_duration <= 0.0:
            raise ExperimentStopped(self.stop_reason, self.stop_message)
        return True

    def _check_limits(self, t: float, q: float, q_dot: float) -> bool:
        p = self.params
        travel = q - self.q_start
        if abs(travel) > p.q_limit:
            return self._stop(t, "limit hit", f"q - q(0) = {travel:+.4f} rad passed the soft position limit "
                              f"experiment.q_limit = {p.q_limit:g} rad", "check the axis, or raise the limit")
        if abs(q_dot) > p.v_limit:
            return self._stop(t, "limit hit", f"q_dot = {q_dot:+.4f} rad/s passed the soft velocity limit "
                              f"experiment.v_limit = {p.v_limit:g} rad/s", "check the axis, or raise the limit")
        if t - self.plan.segments[0].t0 > p.t_budget:
            return self._stop(t, "time budget", f"the run passed experiment.t_budget = {p.t_budget:g} s",
                              "raise experiment.t_budget")
        if self.k > 0 and self.plan.segments[self.k].kind in (TORQUE_STEP, SINE) and not math.isfinite(self.T_ref):
            return self._stop(t, "no motion", "the sweep measured no torque to size the pre-sliding tests",
                              "check the sweep's settings")
        return False

    def _stall(self, t: float, seg, v_ref: float, q_dot: float) -> None:
        u_max, t_stall = self.params.u_max, self.params.stall_time
        if abs(q_dot) < 0.2 * abs(v_ref) or abs(v_ref) == 0.0:
            self._stop(t, "no motion", f"the axis did not move (q_dot = {q_dot:+.4f} rad/s for {v_ref:+.4g} rad/s) "
                       f"with the torque at its limit experiment.u_max = {u_max:g} N.m for {t_stall:g} s",
                       "the torque limit is below the break-away torque, or the axis is blocked: raise "
                       "experiment.u_max (or free the axis)")
        else:
            self._stop(t, "torque limit", f"the torque limit experiment.u_max = {u_max:g} N.m cannot hold "
                       f"{v_ref:+.4g} rad/s (q_dot = {q_dot:+.4f} rad/s after {t_stall:g} s saturated)",
                       "raise experiment.u_max or lower experiment.v_max")


class DriverComponent(ModelComponent):
    """The driver as a master component (in process), named ``experiment`` by default."""

    def __init__(self, name: str = DRIVER):
        super().__init__(name, ExperimentDriver)
