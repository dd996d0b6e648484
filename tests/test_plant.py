"""The ball-screw plant against a tight-tolerance scipy integration and closed forms."""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fmus.models import BallScrewPlant, InputError, PlantParams

DT = 1e-3


def advance(plant: BallScrewPlant, u: float, dt: float = DT):
    """Apply torque u for dt; the measurement at the end of the step."""
    plant.update(plant.t, [u], dt)
    return plant.measured


def reference(params: PlantParams, profile, n: int) -> np.ndarray:
    """[q, q_dot, z] after each step: Radau (rtol 1e-10) on the same zero-order-hold torque,
    with the LuGre law written out here (independently of fmus.models.friction)."""
    f = params.true_friction()
    d = params.disturbance
    J = params.J + params.J_load

    def rhs(t, y, u):
        q, v, z = y
        g = f.T_c + (f.T_s - f.T_c) * math.exp(-((v / f.q_dot_s) ** 2))
        z_dot = v - f.sigma_0 * abs(v) / g * z
        T_f = f.sigma_0 * z + f.sigma_1 * z_dot + f.sigma_2 * v
        T_d = d.ripple_amplitude * math.sin(d.ripple_wavenumber * q + d.ripple_phase)
        return [v, (u - T_f - T_d) / J, z_dot]

    y = np.array([params.q0, params.q_dot0, params.z0])
    out = np.empty((n, 3))
    for k in range(n):
        sol = solve_ivp(rhs, (k * DT, (k + 1) * DT), y, method="Radau", rtol=1e-10, atol=1e-13,
                        args=(profile(k * DT),))
        y = sol.y[:, -1]
        out[k] = y
    return out


def simulate(params: PlantParams, profile, n: int) -> np.ndarray:
    plant = BallScrewPlant(params, step=DT)
    out = np.empty((n, 3))
    for k in range(n):
        advance(plant, profile(k * DT))
        out[k] = plant.q, plant.q_dot, plant.z
    return out


IDEAL = PlantParams.from_flat(dac_bits=0, counts_per_rev=0)
PROFILES = {
    # sliding both ways up to ~0.45 rad/s with many reversals
    "sine+harmonic": lambda t: 0.3 * math.sin(2 * math.pi * 0.5 * t) + 0.05 * math.sin(2 * math.pi * 3 * t),
    # hovers around break-away: stick, pre-sliding and slow slip
    "near-breakaway": lambda t: 0.115 * math.sin(2 * math.pi * 1.0 * t) + 0.01,
    # torque steps (zero-order hold edges inside the profile)
    "steps": lambda t: 0.4 if (t % 0.8) < 0.4 else -0.35,
}


@pytest.fixture(scope="module")
def references():
    return {name: reference(IDEAL, prof, 2000) for name, prof in PROFILES.items()}


@pytest.mark.parametrize("name", PROFILES)
def test_open_loop_matches_radau(name, references):
    # default sub-stepping (0.1 ms) over 2 s; required: position error below 1e-7 rad.
    # Measured: q 1.3e-8 / 3.1e-9 / 1.5e-8 rad, q_dot <= 6e-8 rad/s, z <= 2e-9 rad.
    out = simulate(IDEAL, PROFILES[name], 2000)
    ref = references[name]
    assert np.max(np.abs(out[:, 0] - ref[:, 0])) < 1e-7
    assert np.max(np.abs(out[:, 1] - ref[:, 1])) < 5e-7
    assert np.max(np.abs(out[:, 2] - ref[:, 2])) < 2e-8


def test_error_converges_at_second_order(references):
    # halving the sub-step divides the position error by ~4 (the scheme is second order);
    # accept an observed order above 1.8 between 1 ms and 0.125 ms sub-steps
    ref = references["sine+harmonic"]
    steps = [1e-3, 5e-4, 2.5e-4, 1.25e-4]
    errors = [np.max(np.abs(simulate(IDEAL.replace(max_substep=h), PROFILES["sine+harmonic"], 2000)[:, 0]
                            - ref[:, 0])) for h in steps]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(orders > 1.8), (errors, orders)


def test_the_plants_step_is_the_pure_substep():
    # BallScrewPlant advances through fmus.models.plant.integrate / substep, pure functions of
    # the state: called from outside with the plant's state and parameters they give the
    # plant's next state bit for bit, twice the same, and leave the plant as it was
    from fmus.models.friction import LuGre
    from fmus.models.plant import integrate, substep

    pp = IDEAL.replace(ripple_amplitude=0.02, load_torque=0.05, load_time=0.0105, J_load=0.01)
    plant = BallScrewPlant(pp, step=DT)
    for k in range(10):
        advance(plant, 0.3)
    f, J, t = LuGre(pp.true_friction(plant.t + 0.5 * DT)), pp.J + pp.J_load, plant.t
    start = (plant.q, plant.q_dot, plant.z)
    expected = integrate(*start, 0.3, DT, f, J, pp.disturbance.torque, t, pp.max_substep)
    assert expected == integrate(*start, 0.3, DT, f, J, pp.disturbance.torque, t, pp.max_substep)
    assert (plant.q, plant.q_dot, plant.z) == start
    advance(plant, 0.3)
    assert (plant.q, plant.q_dot, plant.z) == expected[:3]
    # a constant T_d is the function that returns it; T_d enters the momentum as the midpoint value
    x = (1e-3, 0.05, 1e-4, 0.2, 1e-4, f, J)
    assert substep(*x, 0.01) == substep(*x, lambda t, q: 0.01) and substep(*x, 0.01)[3] == 0.01
    # a constant T_d opposes u_a in the predictor and in the momentum alike: u_a - T_d with no T_d
    moved = substep(1e-3, 0.05, 1e-4, 0.2 - 0.01, 1e-4, f, J, 0.0)
    assert substep(*x, 0.01)[:3] == pytest.approx(moved[:3], rel=1e-13, abs=1e-19)


def test_ripple_disturbance_matches_radau():
    params = IDEAL.replace(ripple_amplitude=0.05, ripple_wavenumber=40.0)
    prof = PROFILES["sine+harmonic"]
    ref = reference(params, prof, 1000)
    out = simulate(params, prof, 1000)
    assert np.max(np.abs(out[:, 0] - ref[:, 0])) < 1e-6


def test_bristle_bound_over_a_long_random_torque_run():
    rng = np.random.default_rng(7)
    plant = BallScrewPlant(PlantParams.from_flat(z0=0.5 * 0.11 / 86.4), step=DT)
    bound = plant.params.friction.T_s / plant.params.friction.sigma_0
    torques = np.repeat(rng.normal(0.0, 0.15, 2000), 10)  # 20 s, a new level every 10 ms
    for u in torques:
        advance(plant, float(u))
        assert abs(plant.z) <= bound


def test_constant_torque_below_breakaway_sticks():
    # below T_s the mass deflects the bristles and comes to rest with sigma_0 z = u
    # (the step's overshoot lets the bristles creep, so q settles a little beyond z)
    plant = BallScrewPlant(IDEAL, step=DT)
    u = 0.05
    for _ in range(20000):
        advance(plant, u)
    sigma_0 = plant.params.friction.sigma_0
    assert plant.q_dot == pytest.approx(0.0, abs=1e-9)
    assert plant.z == pytest.approx(u / sigma_0, rel=1e-6)
    assert plant.T_f == pytest.approx(u, rel=1e-6)
    assert 0.0 < plant.q < 3 * u / sigma_0


def test_dac_quantization_and_saturation():
    plant = BallScrewPlant(PlantParams(), step=DT)
    lsb = plant.actuator.params.lsb_torque
    assert lsb == pytest.approx(3.984375e-3, rel=1e-12)  # 20 V / 4096 * 2.72 A/V * 0.3 N.m/A
    rng = np.random.default_rng(3)
    for u in rng.uniform(-12.0, 12.0, 2000):
        u_a = plant.actuator.apply(float(u))
        assert abs(u_a / lsb - round(u_a / lsb)) < 1e-9  # a whole number of DAC steps
        assert -8.16 - 1e-12 <= u_a <= 8.16 - lsb + 1e-12  # offset binary: -FS .. FS - 1 LSB
        if abs(u) < 8.0:
            assert abs(u_a - u) <= 0.5 * lsb + 1e-12
    assert plant.actuator.apply(100.0) == pytest.approx(8.16 - lsb, rel=1e-12)
    assert plant.actuator.apply(-100.0) == pytest.approx(-8.16, rel=1e-12)
    ideal = BallScrewPlant(IDEAL, step=DT)
    assert ideal.actuator.apply(0.123456789) == pytest.approx(0.123456789, rel=1e-15)
    assert ideal.actuator.apply(9.0) == pytest.approx(8.16, rel=1e-15)


def test_encoder_positions_are_whole_counts():
    plant = BallScrewPlant(PlantParams(), step=DT)
    delta = 2 * math.pi / 40000
    for k in range(3000):
        m = advance(plant, 0.3 * math.sin(2 * math.pi * k * DT))
        c = m.q / delta
        assert abs(c - round(c)) < 1e-6
        assert -0.5 * delta - 1e-12 <= m.q - plant.q <= 0.5 * delta + 1e-12  # centred quantizer


def test_encoder_counter_wrap_is_undone():
    # a 16-bit counter wraps every 65536 counts (1.64 rev); spin 5 revolutions each way
    params = PlantParams.from_flat(counter_bits=17, counts_per_rev=40000, dac_bits=0)
    wrapped = BallScrewPlant(params.replace(counter_bits=17), step=DT)
    wide = BallScrewPlant(params.replace(counter_bits=64), step=DT)
    seen_wrap = False
    for k in range(30000):
        u = 2.0 if k < 15000 else -2.0
        a, b = advance(wrapped, u), advance(wide, u)
        assert a.q == b.q
        seen_wrap |= wrapped.encoder.register(wrapped.q) < wrapped.unwrapper.count
    assert seen_wrap and abs(wide.q) > 2 * math.pi * 5 / 2


def test_ideal_sensing_passes_the_true_signals():
    plant = BallScrewPlant(IDEAL, step=DT)
    for k in range(500):
        m = advance(plant, 0.3)
        assert (m.q, m.q_dot) == (plant.q, plant.q_dot)


def test_variation_parameters():
    base = PlantParams()
    f = base.replace(friction_scale=1.4).true_friction()
    assert (f.T_c, f.T_s, f.sigma_0, f.sigma_1, f.sigma_2) == pytest.approx(
        (0.088 * 1.4, 0.11 * 1.4, 86.4 * 1.4, 4.7 * 1.4, 0.01 * 1.4), rel=1e-15)
    s3 = base.replace(T_c_scale=1.3, T_s_scale=1.3, sigma_2_scale=2.0).true_friction()
    assert (s3.T_c, s3.T_s, s3.sigma_2, s3.sigma_0) == pytest.approx((0.1144, 0.143, 0.02, 86.4), rel=1e-12)
    drift = base.replace(drift_amplitude=0.2, drift_time_constant=50.0)
    assert drift.true_friction(0.0).T_c == pytest.approx(0.088, rel=1e-15)
    assert drift.true_friction(50.0).T_c == pytest.approx(0.088 * (1 + 0.2 * (1 - math.exp(-1))), rel=1e-12)
    d = base.replace(ripple_amplitude=0.02, load_torque=0.05, load_time=0.5).disturbance
    assert d.torque(0.4, 0.3) == pytest.approx(0.02 * math.sin(4 * 0.3), rel=1e-15)
    assert d.torque(0.5, 0.3) == pytest.approx(0.02 * math.sin(4 * 0.3) + 0.05, rel=1e-15)


def test_extra_inertia_slows_acceleration():
    # free acceleration well above the friction level: q'' ~ (u - T_c) / (J + J_load)
    accel = []
    for J_load in (0.0, 0.246):
        plant = BallScrewPlant(IDEAL.replace(J_load=J_load), step=DT)
        for _ in range(200):
            advance(plant, 3.0)
        accel.append(plant.q_dot / 0.2)
    assert accel[0] / accel[1] == pytest.approx(2.0, rel=0.01)


def test_state_round_trip_is_bit_identical():
    plant = BallScrewPlant(PlantParams(), step=DT)
    for k in range(300):
        advance(plant, 0.2 * math.sin(k * 0.01))
    saved = plant.state()
    first = [advance(plant, 0.15) for _ in range(100)]
    plant.load_state(saved)
    again = [advance(plant, 0.15) for _ in range(100)]
    assert first == again


def test_nan_torque_is_refused():
    plant = BallScrewPlant(PlantParams(), step=DT)
    with pytest.raises(InputError, match="u = nan"):
        advance(plant, math.nan)


def test_the_plant_keeps_the_masters_clock():
    # the load step at 1.5 s in a run that starts at 1.0 s: T_d steps at t = 1.5 s of
    # the run's clock (before the model owned no clock, the plant restarted its own at 0
    # and stepped T_d at 2.5 s)
    plant = BallScrewPlant(PlantParams.from_flat(load_torque=0.05, load_time=1.5), start_time=1.0, step=DT)
    assert plant.t == 1.0 and plant.T_d == 0.0
    T_d = []
    for k in range(1000):
        plant.update(1.0 + k * DT, [0.0], DT)
        T_d.append(plant.output(plant.t, [0.0]).T_d)
    steps = np.flatnonzero(np.diff(T_d))
    assert len(steps) == 1 and 1.0 + (steps[0] + 2) * DT == pytest.approx(1.5, abs=1e-12)


@pytest.mark.parametrize("v", [0.01, 0.056, -0.3, 2.0])
def test_plant_bristle_state_at_constant_velocity_is_the_closed_form(v):
    # the plant's own bristle update (its sub-steps, its friction law) with the velocity held
    # by an inertia of 1e12 kg m2 (friction changes it by < 1e-13 rad/s over the run):
    # z(t) = z_ss + (z0 - z_ss) exp(-sigma_0 |v| t / g(v)), z_ss = g(v) sgn(v) / sigma_0,
    # g written out here from Table 1; relative 1e-9 over 30 steps (3 ms, 300 sub-steps)
    g = 0.088 + (0.11 - 0.088) * math.exp(-((v / 0.056) ** 2))
    a, z_ss = 86.4 * abs(v) / g, math.copysign(g, v) / 86.4
    z0 = -0.5 * math.copysign(0.11, v) / 86.4
    plant = BallScrewPlant(IDEAL.replace(J_load=1e12, q_dot0=v, z0=z0), step=DT)
    for k in range(1, 31):
        advance(plant, 0.0)
        t = k * DT
        assert plant.z == pytest.approx(z_ss + (z0 - z_ss) * math.exp(-a * t), rel=1e-9, abs=1e-16), k
        assert plant.q == pytest.approx(v * t, rel=1e-12)
        assert plant.q_dot == pytest.approx(v, rel=1e-12)


def test_encoder_count_rounds_to_the_nearest_count():
    # the centred quantizer count = floor(q / delta + 1/2), delta = 2 pi / 40000 rad: positions
    # 0.49 counts either side of a count read that count, 0.51 counts read the next one
    from fmus.models.sensors import Encoder, EncoderParams

    enc = Encoder(EncoderParams(counts_per_rev=40000))
    delta = 2 * math.pi / 40000
    for k in (-40001, -3, -1, 0, 1, 7, 123456):
        assert enc.count((k + 0.49) * delta) == k and enc.count((k - 0.49) * delta) == k
        assert enc.count((k + 0.51) * delta) == k + 1 and enc.count((k - 0.51) * delta) == k - 1


def test_T_d_ahead_is_the_mean_disturbance_of_the_coming_step():
    # the oracle's feed-forward: with the torque of the last step held, T_d_ahead is the
    # mean of T_d over the coming step exactly (against Radau on the same torque), and it
    # changes no state; with no disturbance it is 0 and costs nothing
    pp = PlantParams.from_flat(ripple_amplitude=0.02, ripple_wavenumber=40.0, load_torque=0.05, load_time=0.1005,
                               counts_per_rev=0, dac_bits=0)
    plant = BallScrewPlant(pp, step=DT)
    d = pp.disturbance
    for k in range(100):
        advance(plant, 0.3 * math.sin(k * 0.05))
    u = plant.u_applied
    before = plant.state()
    ahead = plant.output(plant.t, [u]).T_d_ahead
    assert plant.state() == before
    f = pp.true_friction()

    def rhs(t, y):
        q, v, z, _ = y
        g = f.T_c + (f.T_s - f.T_c) * math.exp(-((v / f.q_dot_s) ** 2))
        z_dot = v - f.sigma_0 * abs(v) / g * z
        T_d = d.torque(t, q)
        return [v, (u - f.sigma_0 * z - f.sigma_1 * z_dot - f.sigma_2 * v - T_d) / pp.J, z_dot, T_d]

    t0 = plant.t
    sol = solve_ivp(rhs, (t0, t0 + DT), [plant.q, plant.q_dot, plant.z, 0.0], method="Radau", rtol=1e-10,
                    atol=1e-14)  # the load steps in the middle of this step
    assert ahead == pytest.approx(sol.y[3, -1] / DT, abs=2e-6)  # N.m; the load step falls inside the step
    assert 0.02 < ahead < 0.045  # about half the step's 0.05 N m, plus the ripple
    assert BallScrewPlant(PlantParams(), step=DT).output(0.0, [0.0]).T_d_ahead == 0.0


def test_the_plant_interface_is_declared_once_and_checked():
    # the plant model offers PLANT_INTERFACE with its very declarations; a model that claims
    # the interface without declaring it as declared fails when its class is made
    from fmus.models import PLANT_INTERFACE, Model, Output

    assert BallScrewPlant.interface is PLANT_INTERFACE and PLANT_INTERFACE.missing_from(BallScrewPlant) == []
    assert BallScrewPlant.inputs == PLANT_INTERFACE.inputs
    assert all(PLANT_INTERFACE.output(n) in BallScrewPlant.outputs for n in PLANT_INTERFACE.output_names)
    assert [(v.name, v.causality, v.unit) for v in PLANT_INTERFACE.readers()] == [
        (v.name, "input", v.unit) for v in PLANT_INTERFACE.outputs]
    with pytest.raises(TypeError, match="offers the plant interface but does not declare q_dot, u_applied"):
        class Half(Model):  # noqa: F841
            interface = PLANT_INTERFACE
            inputs = PLANT_INTERFACE.inputs
            outputs = (PLANT_INTERFACE.output("q"), Output("u_applied", "V", "in the wrong unit"))
