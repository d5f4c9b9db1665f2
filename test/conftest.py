"""Shared fixtures: a ROS domain id per test, reserved at run time (crank_sim.domains)."""

from collections.abc import Iterator

import pytest

from crank_sim.domains import release_domain_id, reserve_domain_id


@pytest.fixture
def ros_domain() -> Iterator[int]:
    """A ROS domain id in 0..101 that no concurrent run on this host uses."""
    domain = reserve_domain_id()
    yield domain
    release_domain_id(domain)
