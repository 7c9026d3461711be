"""Fixtures shared by several test modules."""

from __future__ import annotations

import pytest
import ray

from pipeline.sweep import connect_ray


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray with 2 CPUs on loopback for the tests of one module."""
    if ray.is_initialized():
        ray.shutdown()
    assert connect_ray(None, num_cpus=2)
    yield
    ray.shutdown()
