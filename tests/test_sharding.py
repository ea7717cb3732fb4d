"""The sharded path on several (host) devices equals the single-device path.

XLA fixes the device count at start-up, so the check runs in a subprocess with
``--xla_force_host_platform_device_count=4`` (the rest of the suite keeps one
device); tests/sharding_check.py does the work and prints JSON.
"""

from __future__ import annotations

import pytest

from host_devices import run_check  # beside this file


@pytest.fixture(scope="module")
def report() -> dict:
    return run_check("sharding_check.py", devices=4, timeout=300)


def test_four_host_devices(report):
    assert report["device_count"] == 4


def test_sharded_equals_single_device(report):
    # max_difference is |sharded - single| / (1 + |single|), the worst over all leaves.
    cases = report["cases"]
    assert len(cases) == 6
    for case in cases:
        tolerance = 1e-12 if case["dtype"] == "float64" else 1e-5
        assert case["max_difference"] <= tolerance, case
        assert case["finite"], case


def test_uneven_sizes_keep_every_element(report):
    for case in report["cases"]:
        assert case["crash_shape"] == [case["size"]], case


def test_result_is_spread_over_the_mesh(report):
    # Even batches come back sharded over the "batch" axis; uneven ones are sliced
    # after the sharded computation, which XLA may lay out differently.
    for case in report["cases"]:
        if case["size"] == 16 and case["mesh"] == "4":
            assert case["result_devices"] == 4, case
        if case["size"] == 16 and case["mesh"] == "2x2":
            assert case["result_devices"] == 4, case  # 2 shards, each on 2 replicas


def test_gradient_equals_single_device(report):
    assert report["gradient"]["norm"] > 1e-3
    assert report["gradient"]["max_difference"] <= 1e-12


def test_sharded_sweep_equals_single_device(report):
    # jaxscore.sweeps.grid(..., mesh=...) over 2 of the 4 devices, 21 points padded to 24.
    assert report["sweep"]["shape"] == [7, 3]
    assert report["sweep"]["max_difference"] <= 1e-12
