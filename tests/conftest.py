"""Fixtures shared by several test modules."""

from __future__ import annotations

import os

import pytest
import ray

from pipeline.run.ray_cluster import connect_ray

# rich wraps what the CLI prints at the terminal's width (80 columns where there is none):
# the tests read messages whole, whatever width the machine that runs them has.
os.environ["COLUMNS"] = "250"


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray with 2 CPUs on loopback for the tests of one module."""
    if ray.is_initialized():
        ray.shutdown()
    assert connect_ray(None, num_cpus=2)
    yield
    ray.shutdown()
