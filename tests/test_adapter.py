"""The hardware adapter's own logic, against a fake device (deterministic, no timing).

The fake is what cannot exist here (a driver); everything else is the product: the
adapter (hardware.adapter.BallScrewRig through a ModelInstance), the plant model, the
master. With the real rig process see tests/test_hil.py.
"""
from __future__ import annotations

import dataclasses
from collections import deque

import numpy as np
import pytest

from fmus.models import BallScrewPlant, PlantParams
from fmus.models.sensors import Encoder, EncoderParams
from hardware.adapter import ABORT, HOLD, RigComponent
from hardware.backends import RigBackend, RigFault, RigTimeout, Sample
from hardware.device import RigStatus
from orchestrator.cosim.errors import UsageError

H = 1e-3


class FakeRig(RigBackend):
    """A device that answers every command with the next sample of a simulated plant."""

    url = "fake://rig"
    owns_clock = True

    def __init__(self, late_from=None, lost_at=(), status_at=None, backlog_at=None, register_offset=0,
                 frozen_from=None, arrival_delay=lambda k: 0, backlog=6):
        self.period = H
        self.plant = BallScrewPlant(PlantParams.from_flat(dac_bits=0, counts_per_rev=0), step=H)
        self.encoder = Encoder(EncoderParams())
        self.lsb = PlantParams().actuator.lsb_torque
        self.k = 0
        self.code = 0
        self.applied = 0
        self.queue: deque = deque()
        self.writes: list[tuple[int, bool, int]] = []
        self.calls: list[str] = []
        self.late_from, self.lost_at, self.status_at = late_from, set(lost_at), status_at or {}
        self.backlog_at, self.register_offset = backlog_at, register_offset
        self.silent = False
        self.lost = 0
        self.frozen_from, self.frozen = frozen_from, None  # the encoder's register stops changing there
        self.arrival_delay, self.backlog = arrival_delay, backlog  # ns after the sampling instant; queued at once

    def _sample(self) -> Sample:
        reg = (self.encoder.count(self.plant.q) + self.register_offset) % 2**32
        if self.frozen_from is not None and self.k >= self.frozen_from:
            self.frozen = reg if self.frozen is None else self.frozen
            reg = self.frozen
        return Sample(self.k, reg, self.status_at.get(self.k, 0), self.k * 1_000_000, self.applied,
                      self.k * 1_000_000 + round(self.arrival_delay(self.k)))

    def open(self, period, timeout):
        self.calls.append("open")

    def start(self, timeout):
        self.calls.append("start")
        return self._sample()

    def read(self, timeout):
        if not self.queue:
            raise RigTimeout("fake rig: no sample")
        return self.queue.popleft()

    def pending(self):
        return len(self.queue)

    def write(self, dac_code, enable, for_sample):
        self.writes.append((dac_code, enable, for_sample))
        self.code = dac_code if enable else 0
        late = self.late_from is not None and self.k >= self.late_from
        self.applied = self.applied if late else for_sample
        n = self.backlog if self.backlog_at == self.k else 1
        while n > 0:  # the rig's clock goes on: a lost sample is followed by the next one
            self.plant.update(self.k * H, [self.code * self.lsb], H)
            self.k += 1
            if self.silent:
                return
            if self.k not in self.lost_at:
                self.queue.append(self._sample())
                n -= 1

    def safe(self):
        self.calls.append("safe")

    def close(self):
        self.calls.append("close")


def make(fake: FakeRig, **params) -> RigComponent:
    """The component initialized and its clock started (the master's first steps)."""
    rig = RigComponent("plant", fake, H)
    rig.set_start_values(params)
    rig.initialize(0.0, None)
    rig.t = rig.start_clock(0.0)
    return rig


def drive(rig: RigComponent, n: int, u=lambda k: 0.3 * np.sin(0.01 * k)) -> np.ndarray:
    """n cycles in the master's order on a device's clock: outputs, input, write, step, read."""
    out, inp = rig.refs(rig.outputs()), rig.refs(["u"])
    rows = []
    for k in range(n):
        rows.append(rig.get(out))
        rig.set(inp, [u(k)])
        rig.write()
        rig.do_step(rig.t, H)
        rig.t = rig.read()
    return np.array(rows)


def test_the_adapter_measures_like_the_plant_model():
    # the same Actuator, Encoder resolution, CounterUnwrapper and VelocityObserver as the
    # plant model: fed the counts of the same motion, it reads what the plant model reads
    fake = FakeRig()
    rig = make(fake)
    model = BallScrewPlant(PlantParams(), step=H)
    names = rig.outputs()
    rows = drive(rig, 2000)
    u = lambda k: 0.3 * np.sin(0.01 * k)  # noqa: E731
    expected = []
    for k in range(2000):
        m = model.measured
        expected.append((m.q, m.q_dot, model.u_applied))
        model.update(k * H, [u(k)], H)
    expected = np.array(expected)
    for j, name in enumerate(("q", "q_dot", "u_applied")):
        np.testing.assert_allclose(rows[:, names.index(name)], expected[:, j], rtol=0, atol=1e-12, err_msg=name)
    assert np.max(np.abs(rows[:, names.index("q")])) > 0.02  # it moved (0.046 rad)
    assert fake.writes[0] == (fake.writes[0][0], True, 0) and all(w[2] == i for i, w in enumerate(fake.writes))
    rig.close()
    assert fake.calls == ["open", "start", "safe", "close"]


def test_the_counter_wrap_is_undone():
    fake = FakeRig(register_offset=2**32 - 100)
    rig = make(fake)
    q = drive(rig, 1500, u=lambda k: 0.5)[:, 0]
    assert q[0] == 0.0 and q.max() > 100 * 2 * np.pi / 40000  # crossed the wrap
    assert np.max(np.abs(np.diff(q))) < 1e-2


def test_late_commands_are_counted_and_abort_stops_at_the_first():
    rows = drive(make(FakeRig(late_from=100)), 150)
    misses = rows[:, make(FakeRig()).outputs().index("misses")]
    assert misses[100] == 0 and misses[-1] > 40
    with pytest.raises(RigFault, match=r"deadline missed: at sample 10[12] .*policy abort"):
        drive(make(FakeRig(late_from=100), overrun=ABORT), 150)
    with pytest.raises(RigFault, match=r"max_misses"):
        drive(make(FakeRig(late_from=100), max_misses=5), 150)


def test_hold_resynchronises_on_the_newest_sample():
    fake = FakeRig(backlog_at=50)  # five samples queue up at once
    rig = make(fake, overrun=HOLD)
    drive(rig, 60)
    assert rig.timing_report()["skipped"] == 5
    assert fake.writes[-1][2] == fake.k - 1  # answering the newest


def test_lost_samples_counted_and_a_burst_stops_the_run():
    rig = make(FakeRig(lost_at={30, 31, 60}))
    rows = drive(rig, 100)
    assert rows[-1, rig.outputs().index("lost")] == 3 and rig.timing_report()["lost"] == 3
    # the time follows the rig's sample number: 100 samples received span 103 periods
    assert rig.t == pytest.approx(103 * H, abs=1e-12) and rows[-1, rig.outputs().index("sample")] == 102
    with pytest.raises(RigFault, match="lost 4 samples in a row"):
        drive(make(FakeRig(lost_at=set(range(40, 44))), max_lost=3), 100)


@pytest.mark.parametrize("bit, message", [(RigStatus.FAULT, "a fault"), (RigStatus.LIMIT, "limit switch"),
                                          (RigStatus.WATCHDOG_TRIPPED, "watchdog")])
def test_the_rigs_status_stops_the_run(bit, message):
    with pytest.raises(RigFault, match=message):
        drive(make(FakeRig(status_at={20: int(bit)})), 40)


def test_soft_limits():
    with pytest.raises(RigFault, match="position limit"):
        drive(make(FakeRig(), q_limit=0.01), 3000, u=lambda k: 0.5)
    with pytest.raises(RigFault, match="velocity limit"):
        drive(make(FakeRig(), q_dot_limit=0.05), 3000, u=lambda k: 0.5)


def test_a_frozen_encoder_under_a_large_command_stops_the_run():
    # the register freezes at sample 200 while the axis accelerates under 0.8 N m: the count
    # last changed at sample 200, so the guard (0.5 N m, 0.1 s) stops the run at sample 300
    with pytest.raises(RigFault, match=r"encoder stalled: the count has not changed for 0\.1 s .* at sample 300\)") as e:
        drive(make(FakeRig(frozen_from=200)), 1000, u=lambda k: 0.8)
    assert str(e.value).endswith("stopped in the safe state; check the encoder's cable and supply (an axis held "
                                 "against a load: raise plant.stall_torque above its holding torque; "
                                 "plant.stall_time = 0 turns the guard off)")
    rows = drive(make(FakeRig()), 1000, u=lambda k: 0.8)  # the same command on a free axis: no stop
    assert rows[-1, 0] > 1.0  # it moved 1.4 rad
    # below stall_torque, or with the guard off, a frozen count is not a stall
    drive(make(FakeRig(frozen_from=200)), 1000, u=lambda k: 0.45)
    drive(make(FakeRig(frozen_from=200), stall_time=0.0), 1000, u=lambda k: 0.8)
    with pytest.raises(RigFault, match=r"for 0\.3 s .* at sample 500\)"):
        drive(make(FakeRig(frozen_from=200), stall_time=0.3), 1000, u=lambda k: 0.8)


def test_samples_that_keep_getting_older_stop_the_run():
    # from sample 100 every sample leaves the rig 3 ms later than the one before (the
    # virtual rig's lag fault): older than 5 ms from sample 101 (6 ms, arriving at 107 ms),
    # for the 50 ms of sample_timeout by the host's clock at sample 114 (arrivals 4 ms apart:
    # at 159 ms, 45 ms old)
    lag = FakeRig(arrival_delay=lambda k: max(0, k - 99) * 3e6)
    with pytest.raises(RigFault, match=r"stale samples: the rig's newest sample has been older than 5 ms for 52 ms "
                                       r"\(sample 114 arrived 45 ms after"):
        drive(make(lag), 300)
    drive(make(FakeRig(arrival_delay=lambda k: max(0, k - 99) * 3e6), max_sample_age=0.0), 300)  # 0: off
    # a constant delay above the bound is stale too; below it, it is not (the deadline check's business)
    with pytest.raises(RigFault, match="stale samples"):
        drive(make(FakeRig(arrival_delay=lambda k: 8e6 if k >= 50 else 0)), 300)
    drive(make(FakeRig(arrival_delay=lambda k: 4e6 if k >= 50 else 0)), 300)


def test_ordinary_lateness_is_not_stale():
    # a stall of the rig: one sample 20 ms late, the next ones catching up 0.9 ms each
    # (they go out back to back), or 0.3 ms each (a rig whose tick costs 0.7 ms: 50 samples
    # older than 5 ms, 35 ms); isolated spikes of 1.9 ms (the loaded machine's max);
    # a rig clock 500 ppm slower than the host's (6 ms over 12 s); a host 20 samples
    # behind (each read 20 ms after its sampling instant, 20 newer ones queued)
    def stall(k):
        return max(0.0, 20e6 - (k - 200) * 0.9e6) if k >= 200 else 0.0

    drive(make(FakeRig(arrival_delay=stall)), 400)
    drive(make(FakeRig(arrival_delay=lambda k: max(0.0, 20e6 - (k - 200) * 0.3e6) if k >= 200 else 0.0)), 400)
    drive(make(FakeRig(arrival_delay=lambda k: 1.9e6 if k % 97 == 0 else 0)), 2000)
    rig = make(FakeRig(arrival_delay=lambda k: k * 1e6 * 5e-4))
    drive(rig, 12000, u=lambda k: 0.0)
    assert rig.timing_report()["lateness_ms"]["max"] < 0.01
    behind = make(FakeRig(backlog_at=0, backlog=21, arrival_delay=lambda k: 20e6 if k else 0.0))
    drive(behind, 500)
    assert behind.timing_report()["max_newest_age_ms"] < 0.5
    # a clock drifting faster than any crystal (2000 ppm) does read as samples getting older
    with pytest.raises(RigFault, match="stale samples"):
        drive(make(FakeRig(arrival_delay=lambda k: k * 1e6 * 2e-3)), 8000, u=lambda k: 0.0)


def test_a_silent_rig_times_out_and_the_close_is_safe():
    fake = FakeRig()
    rig = make(fake)
    drive(rig, 10)
    fake.silent = True
    with pytest.raises(RigTimeout):
        drive(rig, 10)
    rig.close()
    rig.close()
    assert fake.calls[-4:] == ["safe", "close", "safe", "close"]


def test_a_step_other_than_the_rigs_period_is_refused():
    rig = make(FakeRig())
    rig.get(rig.refs(["q"]))
    with pytest.raises(UsageError, match="--step 0.001"):
        rig.do_step(0.0, 2e-3)


def test_outputs_read_do_no_io_and_change_nothing():
    # the model contract: _output changes no state; the sample comes with read() only
    fake = FakeRig()
    rig = make(fake)
    out = rig.refs(rig.outputs())
    first = rig.get(out)
    calls, writes = list(fake.calls), list(fake.writes)
    for _ in range(3):
        rig.instance.invalidate()
        assert rig.get(out) == first
    assert fake.calls == calls and fake.writes == writes and len(fake.queue) == 0


def test_the_interface_is_the_plant_models():
    # the rig offers the plant's interface with its very declarations (input u, outputs
    # q, q_dot, u_applied), as the plant model does
    from fmus.models.plant import PLANT_INTERFACE
    from hardware.adapter import MEASURED, BallScrewRig

    plant = {v.name: v for v in BallScrewPlant.outputs}
    assert BallScrewRig.interface is BallScrewPlant.interface is PLANT_INTERFACE
    assert BallScrewRig.inputs == BallScrewPlant.inputs == PLANT_INTERFACE.inputs
    assert BallScrewRig.outputs[:len(MEASURED)] == tuple(plant[n] for n in MEASURED) == PLANT_INTERFACE.outputs


def test_a_rig_needs_a_real_dac_and_encoder():
    with pytest.raises(UsageError, match="dac_bits = 0"):
        make(FakeRig(), dac_bits=0)
    with pytest.raises(UsageError, match="counts_per_rev = 0"):
        make(FakeRig(), counts_per_rev=0)


class _WrappingFakeRig(FakeRig):
    """FakeRig whose 32-bit sample counter starts ``below`` counts short of the wrap."""

    def __init__(self, below: int, **kw):
        super().__init__(**kw)
        self.below = below

    def _sample(self) -> Sample:
        s = super()._sample()  # applied_for: what the adapter answered, already on the wrapped count
        return dataclasses.replace(s, sample=(s.sample + 2**32 - self.below) & 0xFFFFFFFF)


@pytest.mark.parametrize("below", [None, 40], ids=["counter from 0", "counter wraps at sample 40"])
def test_lost_and_skipped_samples_are_counted_as_the_device_dropped_them(below):
    # the reference is the fake device's own account: lost_at are the samples it never sent
    # (one of them inside the backlog, two across the counter's wrap), and at the backlog it
    # queued six samples at once, of which the hold policy answers the newest and skips five.
    # Per row, the "lost" output is the number of lost_at before the sample just read.
    lost_at = {30, 39, 40, 52, 80, 81}
    kw = dict(lost_at=lost_at, backlog_at=50)
    fake = FakeRig(**kw) if below is None else _WrappingFakeRig(below, **kw)
    rig = make(fake, overrun=HOLD, max_lost=5)
    rows = drive(rig, 100)
    report = rig.timing_report()
    assert report["skipped"] == 5 and report["lost"] == len(lost_at) == rows[-1, rig.outputs().index("lost")]
    k_of_row = [0]  # the device's sample index behind each row (the first sample: 0)
    for k in range(1, 100):
        nxt = k_of_row[-1] + 1
        while nxt in lost_at:
            nxt += 1
        if k_of_row[-1] == 50:  # the backlog after sample 50: six queued, the newest answered
            for _ in range(5):
                nxt += 1
                while nxt in lost_at:
                    nxt += 1
        k_of_row.append(nxt)
    lost_by_row = [sum(1 for x in lost_at if x < k) for k in k_of_row]
    np.testing.assert_array_equal(rows[:, rig.outputs().index("lost")], lost_by_row)


def test_the_master_runs_on_the_rigs_clock_lost_samples_included():
    # the rig owns the clock: each row's time is its sample number times the step (lost
    # samples 30-32 and 60 included), the other components are stepped to that time (the
    # trajectory's q_d is the closed form at the rig's time), and the run ends with the
    # first sample at or after the stop time
    from orchestrator.cosim.components import ModelComponent
    from orchestrator.cosim.master import Connection, Master

    fake = FakeRig(lost_at={30, 31, 32, 60})
    rig = RigComponent("plant", fake, H)
    trajectory = ModelComponent("trajectory", "Trajectory")
    master = Master([trajectory, rig], [Connection.parse("trajectory.q_d -> plant.u")], H)
    master.initialize(0.0, 0.1, {"trajectory": {"amplitude": 0.05, "frequency": 2.0}})
    result, stats = master.run(0.0, 0.1, ["trajectory.q_d", "plant.sample"])
    np.testing.assert_allclose(result["time"], result["plant.sample"] * H, rtol=0, atol=1e-12)
    np.testing.assert_allclose(result["trajectory.q_d"], 0.05 * np.sin(2 * np.pi * 2.0 * result["time"]),
                               rtol=0, atol=1e-12)
    assert list(result["plant.sample"][29:32]) == [29, 33, 34] and len(result) == 101 - 4
    assert stats.time == result["time"][-1] == pytest.approx(0.1) and stats.steps == len(result) - 1
    assert [w[2] for w in fake.writes[:3]] == [0, 1, 2]  # each command answers its sample
