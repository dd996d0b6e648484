"""The blocks' declared output dependencies are exact: measured by perturbing each input."""
import numpy as np
import pytest

from fmus.models.blocks import BLOCKS

CONFIGS = {
    "Trajectory": [{}],
    "BallScrewPlant": [{}],
    "BacksteppingController": [{"mode": m} for m in range(4)],
    "DekfRnnEstimator": [{"learning_delay": 0.0, "dead_zone": 0.0}],
}


def measured_dependencies(identifier: str, config: dict, seed: int = 2) -> dict[str, set[str]]:
    block = BLOCKS[identifier]()
    for k, v in config.items():
        block.set(k, v)
    block.initialize(0.0)
    rng = np.random.default_rng(seed)
    inputs = [v.name for v in block.signals if v.causality == "input"]
    outputs = [v.name for v in block.signals if v.causality == "output"]
    for k in range(50):  # a generic state: moving, observers and network away from zero
        for name in inputs:
            block.set(name, float(rng.normal(0.0, 0.002)) + (0.05 if name in ("q_dot", "q_d_dot") else 0.0))
        block.do_step(k * 1e-3, 1e-3)
    base = {o: block.get(o) for o in outputs}
    found = {o: set() for o in outputs}
    for name in inputs:
        old = block.values[name]
        block.set(name, old + 1e-4)
        for o in outputs:
            if block.get(o) != base[o]:
                found[o].add(name)
        block.set(name, old)
        for o in outputs:  # restoring the input restores every output
            assert block.get(o) == base[o]
    return found


@pytest.mark.parametrize("identifier", list(BLOCKS))
def test_declared_dependencies_are_exact(identifier):
    declared = {v.name: set(v.depends_on) for v in BLOCKS[identifier].signals if v.causality == "output"}
    union = {o: set() for o in declared}
    for config in CONFIGS[identifier]:
        found = measured_dependencies(identifier, config)
        for o, deps in found.items():
            assert deps <= declared[o], f"{identifier}.{o} depends on {deps - declared[o]} (config {config})"
            union[o] |= deps
    # every declared dependency shows up in some mode
    assert union == declared
