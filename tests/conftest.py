"""Shared fixtures. Tests run inside the project environment (`make test` sources scripts/env.sh)."""

import os
import uuid

import pytest


def pytest_configure(config):
    try:
        import atrias_msgs.msg  # noqa: F401
    except ImportError as error:  # pragma: no cover - environment guard
        raise pytest.UsageError(
            f"atrias_msgs is not importable ({error}): run the tests with `make test`, which builds "
            "ros2_ws and sources scripts/env.sh"
        ) from error


@pytest.fixture(scope="session")
def rclpy_context():
    import rclpy

    # Keep this test session's DDS traffic apart from anything else on the machine.
    os.environ.setdefault("ROS_DOMAIN_ID", str(40 + os.getpid() % 50))
    rclpy.init()
    yield rclpy
    rclpy.shutdown()


@pytest.fixture
def unique_topic():
    return f"/test_{uuid.uuid4().hex[:8]}"


@pytest.fixture
def graph(rclpy_context):
    rclpy = rclpy_context
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor()
    nodes = []

    def add(node):
        nodes.append(node)
        executor.add_node(node)
        return node

    helper = add(rclpy.create_node("test_graph_helper"))
    yield executor, add, helper
    executor.shutdown()
    for node in nodes:
        node.destroy_node()
