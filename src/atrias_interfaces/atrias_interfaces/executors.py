"""The executor every node of the graph spins in, chosen in one place.

rclpy's EventsExecutor (C++, `rclpy.experimental`) serves a ready callback in a few
microseconds; the default SingleThreadedExecutor rebuilds its wait set in Python on every
`spin_once`, which was most of each 1 ms lockstep tick (bench/bench_graph.py). ATRIAS_EXECUTOR
= events (default) | single picks one, e.g. to compare them or to step around an executor bug.
"""

from __future__ import annotations

import os

import rclpy.executors

CHOICES = ("events", "single")


def executor_kind() -> str:
    kind = os.environ.get("ATRIAS_EXECUTOR", "events").strip().lower() or "events"
    if kind not in CHOICES:
        raise ValueError(f"ATRIAS_EXECUTOR={kind!r}: expected one of {', '.join(CHOICES)}")
    return kind


def make_executor(context=None) -> rclpy.executors.Executor:
    if executor_kind() == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    return rclpy.executors.SingleThreadedExecutor(context=context)
