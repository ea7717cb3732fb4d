"""optimize.search_batch(devices=...): the batch split over devices, one lane pool each.

XLA fixes the host device count at start-up, so the two-device check runs in a
subprocess (tests/devices_check.py, as tests/test_sharding.py does); the rest runs
on this process's one device.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from optimize._objective import Weights
from optimize._solve import RESULTS
from optimize.search import _device_shares, search_batch

from block_problems import block_problem  # beside this file
from host_devices import run_check

WEIGHTS = Weights(crash=1.0)


def stack(problems):
    return jax.tree.map(lambda *x: jnp.stack(x), *problems)


def test_one_device_is_the_default_path_bitwise():
    stacked = stack([block_problem(x) for x in (-0.2, 0.3)])
    plain = search_batch(stacked, jax.random.key(0), restarts=2, weights=WEIGHTS)
    split = search_batch(stacked, jax.random.key(0), restarts=2, weights=WEIGHTS, devices=jax.devices()[:1])
    for a, b in zip(jax.tree.leaves(plain), jax.tree.leaves(split), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_shares_deal_the_uncertified_problems_evenly():
    # Certified (no force command can reach 100 N of normal force on a 1 N budget)
    # at 1 and 3: their lanes take no steps, so each share should get its part of
    # the others.
    hopeless = dict(force_limit=1.0, min_normal_force=100.0)
    problems = [block_problem(0.0), block_problem(0.2, **hopeless), block_problem(0.1), block_problem(0.3, **hopeless),
                block_problem(-0.1), block_problem(-0.2)]
    shares = _device_shares(stack(problems), 2)
    np.testing.assert_array_equal(np.sort(np.concatenate(shares)), np.arange(6))
    uncertified = [np.isin(share, [0, 2, 4, 5]).sum() for share in shares]
    assert uncertified == [2, 2], shares
    assert all(np.all(np.diff(share) > 0) for share in shares)
    # More parts than problems: the extra shares are empty (search_batch drops them).
    assert [share.size for share in _device_shares(stack(problems[:1]), 2)] == [1, 0]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"devices": []}, "devices: expected a non-empty sequence of jax devices"),
        ({"devices": "cpu"}, "devices: expected a non-empty sequence of jax devices"),
        ({"devices": 3}, "devices: expected a sequence of jax devices, got int"),
        ({"devices": "twice"}, "devices: expected distinct devices"),
        ({"devices": "one", "schedule": "chunks"}, "devices: only with schedule='lanes' and no mesh"),
        ({"devices": "one", "mesh": "default"}, "devices: only with schedule='lanes' and no mesh"),
    ],
)
def test_bad_devices_give_one_line_errors(kwargs, message):
    from jaxscore._batch import default_mesh

    device = jax.devices()[0]
    named = {"one": [device], "twice": [device, device]}
    kwargs = {k: named.get(v, v) if isinstance(v, str) else v for k, v in kwargs.items()}
    if kwargs.get("mesh") == "default":
        kwargs["mesh"] = default_mesh()
    stacked = stack([block_problem(0.0)])
    with pytest.raises(ValueError, match=message) as error:
        search_batch(stacked, jax.random.key(0), restarts=1, **kwargs)
    assert "\n" not in str(error.value)


@pytest.fixture(scope="module")
def two_devices() -> dict:
    return run_check("devices_check.py", devices=2, timeout=900)


def test_each_share_runs_on_its_own_device(two_devices):
    assert two_devices["device_count"] == 2
    shares = two_devices["share_devices"]
    assert all(len(devices) == 1 for devices in shares), shares  # each share committed to one device
    assert len({devices[0] for devices in shares}) == 2, shares  # and not the same one
    assert len(two_devices["result_devices"]) == 1  # merged on the first device


def test_split_batch_matches_one_pool(two_devices):
    # Pools of other widths round differently; the solve carries that up to its own
    # tolerance along flat directions (as test_search_batch_sharded_over_a_mesh_...).
    report = two_devices
    assert report["status_split"] == report["status_plain"]
    assert report["status_split"][1] == RESULTS.forces_infeasible  # the certified one, in its place
    np.testing.assert_allclose(report["crash_split"], report["crash_plain"], atol=1e-6)
    finite = np.isfinite(report["objective_plain"])
    np.testing.assert_array_equal(np.isfinite(report["objective_split"]), finite)
    np.testing.assert_allclose(np.asarray(report["objective_split"])[finite], np.asarray(report["objective_plain"])[finite], rtol=1e-6)
    assert all(report["goal_included_split"])
    # Every returned action belongs to its own problem (the batch's order restored).
    np.testing.assert_allclose(report["crash_rescored"], report["crash_split"], atol=1e-12)
