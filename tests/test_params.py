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
        PlantParams(**changes)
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
    assert (p.J, p.T_c, p.T_s, p.q_dot_s, p.sigma_0, p.sigma_1) == (0.246, 0.088, 0.11, 0.056, 86.4, 4.7)
    assert (p.k_t, p.k_amp, p.dac_bits, p.counts_per_rev, p.sigma_2) == (0.3, 2.72, 12, 40000, 0.01)
