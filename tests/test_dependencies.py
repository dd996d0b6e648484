"""The models' declared output dependencies are exact: measured by perturbing each input."""
import numpy as np
import pytest

from fmus.models import MODELS, ModelInstance

CONFIGS = {
    "Trajectory": [{}],
    "BallScrewPlant": [{}],
    "BacksteppingController": [{"mode": m} for m in range(4)] + [{"mode": 3, "oracle_form": 1}],
    "DekfRnnEstimator": [{"learning_delay": 0.0, "dead_zone": 0.0}],
}


def measured_dependencies(identifier: str, config: dict, seed: int = 2) -> dict[str, set[str]]:
    model = MODELS[identifier]
    inst = ModelInstance(model)
    for k, v in config.items():
        inst.set(inst.index[k], v)
    inst.initialize(0.0)
    rng = np.random.default_rng(seed)
    inputs = [v.name for v in model.inputs]
    outputs = [v.name for v in model.outputs]
    idx = inst.index
    for k in range(50):  # a generic state: moving, observers and network away from zero
        for name in inputs:
            inst.set(idx[name], float(rng.normal(0.0, 0.002)) + (0.05 if name in ("q_dot", "q_d_dot") else 0.0))
        inst.do_step(k * 1e-3, 1e-3)
    base = {o: inst.get(idx[o]) for o in outputs}
    found = {o: set() for o in outputs}
    for name in inputs:
        old = inst.get(idx[name])
        inst.set(idx[name], old + 1e-4)
        for o in outputs:
            if inst.get(idx[o]) != base[o]:
                found[o].add(name)
        inst.set(idx[name], old)
        for o in outputs:  # restoring the input restores every output
            assert inst.get(idx[o]) == base[o]
    return found


@pytest.mark.parametrize("identifier", list(MODELS))
def test_declared_dependencies_are_exact(identifier):
    declared = {v.name: set(v.depends_on) for v in MODELS[identifier].outputs}
    union = {o: set() for o in declared}
    for config in CONFIGS[identifier]:
        found = measured_dependencies(identifier, config)
        for o, deps in found.items():
            assert deps <= declared[o], f"{identifier}.{o} depends on {deps - declared[o]} (config {config})"
            union[o] |= deps
    # every declared dependency shows up in some mode
    assert union == declared


def test_a_cached_output_is_recomputed_only_when_an_input_it_depends_on_changes():
    """Outputs are computed once: reading them again, or after setting an input they do
    not depend on, calls the model's output function no more."""
    calls = []

    class Counting(MODELS["DekfRnnEstimator"]):
        def _output(self, t, u):
            calls.append(t)
            return super()._output(t, u)

    inst = ModelInstance(Counting)
    inst.initialize(0.0)
    idx = inst.index
    for k in range(5):
        inst.set(idx["q"], 0.01 * k)
        inst.set(idx["q_dot"], 0.02)
        inst.get(idx["T_d_hat"])
        inst.set(idx["u"], 0.1 * k)  # T_d_hat does not depend on u or T_f_hat
        inst.set(idx["T_f_hat"], 0.05)
        inst.get_many([idx["T_d_hat"], idx["T_d_dob"], idx["innovation"]])
        inst.do_step(k * 1e-3, 1e-3)
    assert len(calls) == 5
