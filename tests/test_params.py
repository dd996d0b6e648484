"""Bad parameters raise a ParameterError that names the parameter and the allowed range."""
import math

import pytest

from fmus.models import ParameterError, PlantParams
from fmus.models.friction import LuGreParams
from fmus.models.sensors import ActuatorParams, EncoderParams


@pytest.mark.parametrize(
    "changes, names",
    [
        ({"J": 0.0}, ["J", "(0"]),
        ({"J": -1.0}, ["J"]),
        ({"sigma_0": -86.4}, ["sigma_0", "(0"]),
        ({"sigma_1": -1.0}, ["sigma_1", "[0"]),
        ({"T_s": 0.05}, ["T_s", "T_c"]),
        ({"T_c": math.nan}, ["T_c", "not finite"]),
        ({"k_t": math.inf}, ["k_t", "not finite"]),
        ({"dac_bits": 12.5}, ["dac_bits", "integer"]),
        ({"counts_per_rev": -1}, ["counts_per_rev"]),
        ({"counter_bits": 8}, ["counter_bits", "40000"]),
        ({"T_s_scale": 0.5}, ["T_s", "T_c"]),
        ({"z0": 0.01}, ["z0", "bound"]),
        ({"max_substep": 0.0}, ["max_substep"]),
    ],
)
def test_bad_plant_parameters_are_named(changes, names):
    with pytest.raises(ParameterError) as err:
        PlantParams.from_flat(changes)
    for name in names:
        assert name in str(err.value)


def test_unknown_parameter_in_replace_is_named():
    with pytest.raises(ParameterError, match="no parameter sigma_9"):
        PlantParams().replace(sigma_9=1.0)


def test_non_numbers_are_refused():
    with pytest.raises(ParameterError, match="is not a number"):
        LuGreParams(T_c="0.1")
    with pytest.raises(ParameterError, match="v_max"):
        ActuatorParams(v_max=0.0)
    with pytest.raises(ParameterError, match="counts_per_rev"):
        EncoderParams(counts_per_rev=1.5)


def test_defaults_are_the_paper_values():
    p = PlantParams()
    f, a, e = p.friction, p.actuator, p.encoder
    assert (p.J, f.T_c, f.T_s, f.q_dot_s, f.sigma_0, f.sigma_1) == (0.246, 0.088, 0.11, 0.056, 86.4, 4.7)
    assert (a.k_t, a.k_amp, a.dac_bits, e.counts_per_rev, f.sigma_2) == (0.3, 2.72, 12, 40000, 0.01)


def test_flat_names_round_trip_through_the_nested_records():
    from fmus.models import ControllerParams, EstimatorParams

    for cls in (PlantParams, ControllerParams, EstimatorParams):
        flat = cls().flat()
        assert list(flat) == list(cls.flat_params())
        assert cls.from_flat(flat) == cls()
    p = PlantParams.from_flat(T_c=0.09, dac_bits=10, velocity_bandwidth=80.0, friction_scale=1.2, J=0.3)
    assert (p.friction.T_c, p.actuator.dac_bits, p.velocity.omega, p.variation.friction_scale, p.J) == (
        0.09, 10, 80.0, 1.2, 0.3)
    assert p.replace(T_s=0.2).friction.T_s == 0.2 and p.replace(T_s=0.2).friction.T_c == 0.09
    e = EstimatorParams.from_flat(dob_omega=30.0, R=0.5, seed=4)
    assert (e.dob.omega, e.network.R, e.network.seed, e.network.n_inputs) == (30.0, 0.5, 4, 2)


def test_every_inertia_default_is_the_one_from_the_paper():
    from fmus.models import ControllerParams, EstimatorParams
    from fmus.models import paper

    for cls in (PlantParams, ControllerParams, EstimatorParams):
        assert cls.flat_params()["J"].default == paper.J


def test_the_estimator_network_takes_two_inputs():
    from fmus.models import EstimatorParams

    from fmus.models.rnn_learner import RnnParams

    assert EstimatorParams.flat_params()["n_inputs"].spec.range_text() == "an integer in [2, 2]"
    with pytest.raises(ParameterError, match=r"EstimatorParams.n_inputs = 3 is out of range; allowed: an integer in \[2, 2\]"):
        EstimatorParams.from_flat(n_inputs=3)
    with pytest.raises(ParameterError, match="exactly 2 inputs"):
        EstimatorParams(network=RnnParams(n_inputs=3))


def test_nested_parameters_are_named_as_the_caller_named_them():
    from fmus.models import EstimatorParams

    with pytest.raises(ParameterError, match=r"EstimatorParams.dob_order = 2 is out of range"):
        EstimatorParams.from_flat(dob_order=2)
    with pytest.raises(ParameterError, match=r"PlantParams.velocity_bandwidth = -1 rad/s is out of range"):
        PlantParams.from_flat(velocity_bandwidth=-1.0)


def test_the_controller_and_the_estimator_share_one_nominal_record():
    """One NominalParams is what both are told: set once, read by both (flat names unchanged)."""
    from fmus.models import BacksteppingController, ControllerParams, DekfRnnEstimator, EstimatorParams
    from fmus.models.nominal import NominalParams

    nominal = NominalParams(J=0.3, friction=LuGreParams(T_c=0.09))
    ctrl = BacksteppingController(ControllerParams(nominal=nominal))
    est = DekfRnnEstimator(EstimatorParams(nominal=nominal))
    assert ctrl.params.nominal.J == est.dob.J == 0.3 and ctrl.h(0.056) == pytest.approx(0.056 / (0.09 + 0.02 / math.e))
    assert ControllerParams.from_flat(J=0.3, T_c=0.09).nominal == nominal
    assert EstimatorParams.from_flat(J=0.3).nominal.J == 0.3
    # the estimator takes J only: the nominal friction is no parameter of it
    assert "J" in EstimatorParams.flat_params() and "T_c" not in EstimatorParams.flat_params()
    ctrl_names = list(ControllerParams.flat_params())
    assert ctrl_names[ctrl_names.index("J"):ctrl_names.index("J") + 7] == [
        "J", "T_c", "T_s", "q_dot_s", "sigma_0", "sigma_1", "sigma_2"]


def test_a_group_exposes_only_the_fields_it_names():
    import dataclasses

    from fmus.models.params import Params, group

    with pytest.raises(TypeError, match="no field 'T_x'"):
        group(LuGreParams, only=("T_x",))

    @dataclasses.dataclass(frozen=True)
    class Outer(Params):
        f: LuGreParams = group(LuGreParams, prefix="f_", only=("T_c", "sigma_2"))

    assert list(Outer.flat_params()) == ["f_T_c", "f_sigma_2"]
    assert Outer.from_flat(f_T_c=0.05).f == LuGreParams(T_c=0.05)
    with pytest.raises(ParameterError, match="no parameter f_T_s"):
        Outer.from_flat(f_T_s=0.2)
