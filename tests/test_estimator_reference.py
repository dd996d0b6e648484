"""The estimator computes what it computed before it was made faster: its outputs and its
whole state against tests/data/estimator_reference.json, written by
bench/estimator_reference.py from the code as it was (the commit is in the file).

A speed-up reorders floating-point operations, so equality is to 1e-12 (relative, with
an absolute floor of 1e-15 for values that are zero in the reference), not to the bit.
Regenerate the file only when the estimator's behaviour is meant to change. The
closed-loop numbers of the same file are checked by tests/test_benchmark_inprocess.py,
on the runs it makes anyway.
"""
import json
import pathlib
import sys

import numpy as np
import pytest

from fmus.models.estimator import DekfRnnEstimator, EstimatorParams

ROOT = pathlib.Path(__file__).resolve().parents[1]
REFERENCE = json.loads((ROOT / "tests" / "data" / "estimator_reference.json").read_text())
RTOL, ATOL = 1e-12, 1e-15


def leaves(tree, path=""):
    """(path, number) for every number of a nested dict / list."""
    if isinstance(tree, dict):
        for k, v in tree.items():
            yield from leaves(v, f"{path}.{k}")
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            yield from leaves(v, f"{path}[{i}]")
    else:
        yield path, tree


def run_alone(estimator_cls, params_cls) -> dict:
    sys.path.insert(0, str(ROOT / "bench"))
    try:
        import estimator_reference
    finally:
        sys.path.remove(str(ROOT / "bench"))
    return estimator_reference.run_alone(estimator_cls, params_cls)


@pytest.fixture(scope="module")
def alone():
    return run_alone(DekfRnnEstimator, EstimatorParams)


def test_the_outputs_are_the_reference_ones(alone):
    ref = np.array(REFERENCE["estimator alone"]["outputs"])
    got = np.array(alone["outputs"])
    assert got.shape == ref.shape
    np.testing.assert_allclose(got, ref, rtol=RTOL, atol=ATOL)
    assert np.abs(ref[:, 1]).max() > 1e-3  # T_d_hat: the network learned something to compare


def test_the_whole_state_is_the_reference_one(alone):
    ref = dict(leaves(REFERENCE["estimator alone"]["state"]))
    got = dict(leaves(alone["state"]))
    assert got.keys() == ref.keys()
    for path, value in ref.items():
        if isinstance(value, (bool, str)) or value is None:
            assert got[path] == value, path
        else:
            np.testing.assert_allclose(got[path], value, rtol=RTOL, atol=ATOL, err_msg=path)


def test_a_changed_estimator_fails_the_check():
    # the check can fail: the same run with another seed of the initial weights is far off
    class OtherSeed:
        @staticmethod
        def from_flat(**values):
            return EstimatorParams.from_flat(**values, seed=1)

    other = run_alone(DekfRnnEstimator, OtherSeed)
    ref = np.array(REFERENCE["estimator alone"]["outputs"])
    assert not np.allclose(np.array(other["outputs"]), ref, rtol=1e-6, atol=1e-9)
