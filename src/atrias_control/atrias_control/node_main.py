"""The ros2/examples `main()` for the graph's spinning nodes: init, spin, shutdown.

The estimator and controller nodes import this (atrias_control is a dependency of both), so the
shutdown rules live in one place: Ctrl-C, or the walk entrypoint terminating its child
processes, is a normal exit, including when the signal shuts the context down while the
executor is between waits (rclpy then raises RCLError "context is not valid").
"""

from __future__ import annotations

import sys

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException

from atrias_interfaces.executors import make_executor


class ParameterError(ValueError):
    """A node parameter the node cannot run with; the message names the parameter."""


def make_or_exit(make_node):
    """The node, or exit 2 with the reason in one line: a bad parameter (ParameterError, or rclpy's
    refusal of a value of the wrong type) is the user's to mend, not a traceback to read. Any other
    error keeps its traceback."""
    try:
        return make_node()
    except (ParameterError, ParameterException) as error:
        print(f"{getattr(make_node, '__name__', 'node')}: cannot start: {error}", file=sys.stderr)
        rclpy.try_shutdown()
        raise SystemExit(2) from None


def spin_node(make_node, args=None):
    rclpy.init(args=args)
    node = make_or_exit(make_node)
    executor = make_executor()
    executor.add_node(node)
    try:
        # spin_once in a loop: Jazzy's EventsExecutor.spin() served no callback of this graph
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:  # rclpy's RCLError derives from it
        if rclpy.ok():
            raise
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
