"""
Fixtures shared by the tests: rclpy contexts, a peer node, in-process nodes under test.

The source tree is on the import path through ``pythonpath`` in ``pytest.ini``; rclpy is
imported only by the tests that use these fixtures (``rclpy_fixtures`` also picks the test
process's own DDS domain when first imported).
"""

from typing import Any, Iterator

import pytest


@pytest.fixture
def context() -> Iterator[Any]:
    """Yield an initialised rclpy context of the test's own; shut it down afterwards."""
    from rclpy_fixtures import rclpy_context
    with rclpy_context() as ctx:
        yield ctx


@pytest.fixture
def peer_class() -> type:
    """Return the peer node class of ``peer`` and ``ros`` (a module may override this)."""
    from rclpy_fixtures import Peer
    return Peer


@pytest.fixture
def peer(context, peer_class) -> Iterator[Any]:
    """Yield a peer node in ``context``: publishes the node's inputs, records its outputs."""
    helper = peer_class(context)
    try:
        yield helper
    finally:
        helper.destroy()


@pytest.fixture
def ros(context, peer, tmp_path, monkeypatch) -> Iterator[Any]:
    """Yield a ``NodeHarness``: ``ros.start(**params)`` nodes under test; ROS_HOME in tmp_path."""
    from rclpy_fixtures import NodeHarness
    monkeypatch.setenv('ROS_HOME', str(tmp_path / 'ros_home'))
    harness = NodeHarness(context, peer)
    try:
        yield harness
    finally:
        harness.close()
