"""The ros2/examples `main()` for the graph's spinning nodes: init, spin, shutdown.

The estimator and controller nodes import this (atrias_control is a dependency of both), so the
shutdown rules live in one place: Ctrl-C, or the walk entrypoint terminating its child
processes, is a normal exit, including when the signal shuts the context down while the
executor is between waits (rclpy then raises RCLError "context is not valid").
"""

from __future__ import annotations

import rclpy
from rclpy.executors import ExternalShutdownException


def spin_node(make_node, args=None):
    rclpy.init(args=args)
    node = make_node()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:  # rclpy's RCLError derives from it
        if rclpy.ok():
            raise
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
