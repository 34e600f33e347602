"""Starts one walk's node graph (separate processes, or all nodes in this process) and walks it.

  atrias_sim/simulator_node  --/clock /joint_states /camera/image_raw /camera/joint_states /atrias/impact
                                /atrias/ground_truth-->
  atrias_perception/step_length_estimator  --/atrias/step_length_estimate-->
  atrias_control/controller_node  --/atrias/joint_torque_command--> simulator
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import os
import subprocess
import tempfile
import time
from pathlib import Path

import rclpy

from atrias_bringup.monitor import Monitor
from atrias_bringup.progress import progress
from atrias_control.policy import DEFAULT_HOLD_TICKS
from atrias_interfaces import graph
from atrias_interfaces.executors import make_executor


def _executable(package, name):
    from atrias_bringup.cli import _find_executable

    return _find_executable(package, name)


@dataclasses.dataclass
class WalkConfig:
    """One walk through the graph (what `run_graph` needs; the CLI builds it from its arguments)."""
    seed: int = 0
    steps: int = 100
    low: float = 0.45
    high: float = 0.85
    estimate_timeout: float = 2.0
    record: bool = False
    in_process: bool = False
    timeout: float = 1800.0
    progress: bool = True
    tf_period_s: float = 0.01  # the simulator's /tf period (0: at the impacts only; bench/bench_tf.py)
    bag_sim_time: bool = True  # bag timestamps from /clock (the walk's time), else the wall clock
    video: bool = False  # video_<mode>.mp4 (+ _strip.png) in the run folder (the simulator writes it)
    lockstep: bool = True  # False: the simulator runs free at real_time_factor, as a robot would
    real_time_factor: float = 1.0  # free-running only
    texture_pool: str = "walk"  # the simulator's texture_pool (atrias_sim.textures.POOLS)
    looks: bool = False  # the simulator's look_randomization: a random photometric look per picture
    policy_ticks: int = DEFAULT_HOLD_TICKS  # lockstep: the law every N ticks, a held policy between (policy.py)
    fusion: str = ""  # the estimator's `fusion` (estimator.make_fusion: looks, map, none); "": its default
    near_camera: str = ""  # the estimator's `near_camera` (estimator.NEAR_CAMERA_MODES); "": its default
    weights: str = ""  # the estimator's torso network (`weights`: a path or a file of weights/); "": its default

    def estimator_params(self) -> dict:
        return {**({"fusion": self.fusion} if self.fusion else {}),
                **({"near_camera": self.near_camera} if self.near_camera else {}),
                **({"weights": self.weights} if self.weights else {})}


ESTIMATOR_NICENESS = 10  # free-running only


_DOMAINS_HELD: dict[str, int] = {}  # domain -> how deep this process holds its lock


class DomainBusy(RuntimeError):
    """Another walk holds this machine's ROS domain."""


@contextlib.contextmanager
def domain_lock():
    """Holds this machine's lock on the walk's ROS domain for the walk's length. Two walks on one
    domain read each other's pictures, estimates and torques (the topic names are the same), so the
    second is refused with what to do instead. An flock: the kernel lets go when the holder dies."""
    domain = os.environ.get("ROS_DOMAIN_ID", "") or "0"
    if _DOMAINS_HELD.get(domain):  # this process holds it already (a walk command's several walks)
        _DOMAINS_HELD[domain] += 1
        try:
            yield
        finally:
            _DOMAINS_HELD[domain] -= 1
        return
    path = Path(tempfile.gettempdir()) / f"atrias_walk_domain_{domain}.lock"
    with open(path, "a") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise DomainBusy(f"another walk is running on ROS_DOMAIN_ID {domain} on this machine ({path}): two walks "
                             f"on one domain read each other's topics. Wait for it, or start this one with another "
                             f"domain, e.g. ROS_DOMAIN_ID={int(domain) + 1 if domain.isdigit() else 1}") from None
        _DOMAINS_HELD[domain] = 1
        try:
            yield
        finally:
            _DOMAINS_HELD[domain] = 0
            fcntl.flock(handle, fcntl.LOCK_UN)


def _drain(executor, monitor, bag, estimator_alive, settle_s: float = 0.5, timeout_s: float = 20.0):
    """Spin until the walk's last messages are in, that is until nothing new came for `settle_s`:
    the last impact may come after the final status, a loaded recorder works through a backlog, and
    an estimate reader can be matched to the estimator only after the walk (DDS discovery lags under
    load; its transient-local history then arrives). A dead estimator is not waited for."""
    def progress():
        unmatched = monitor.estimate_readers_unmatched() if estimator_alive() else 0
        return (monitor.message_count, bag.message_count if bag else 0, unmatched), unmatched

    deadline = time.monotonic() + timeout_s
    last, _ = progress()
    settled = time.monotonic() + settle_s
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
        now, unmatched = progress()
        if now != last or unmatched:
            last, settled = now, time.monotonic() + settle_s
        elif time.monotonic() > settled:
            break


def run_graph(args: WalkConfig, mode: str, out_dir: Path) -> dict:
    with domain_lock():
        return _run_graph(args, mode, out_dir)


def _run_graph(args: WalkConfig, mode: str, out_dir: Path) -> dict:
    # The walk starts when these nodes say they are ready: nobody misses step 0.
    wait_for = [graph.CONTROLLER, graph.MONITOR] + ([graph.ESTIMATOR] if mode == "perception" else [])
    sim_params = {"seed": args.seed, "steps": args.steps, "step_length_min": args.low, "step_length_max": args.high,
                  "wait_for_nodes": ",".join(wait_for), "tf_period_s": args.tf_period_s,
                  "video_path": str((out_dir / f"video_{mode}.mp4").resolve()) if args.video else "",
                  "lockstep": args.lockstep, "real_time_factor": args.real_time_factor,
                  "look_randomization": args.looks, "texture_pool": args.texture_pool,
                  "near_camera": args.near_camera != "off"}  # off: the paper's single camera at both ends
    ctl_params = {"mode": mode, "estimate_timeout_s": args.estimate_timeout, "provisional_start": not args.lockstep,
                  "policy_ticks": args.policy_ticks if args.lockstep else 1}
    processes = []
    bag = None
    rclpy.init()
    monitor = Monitor(image_latency=mode == "perception")  # truth walks leave the pictures unread (unrendered)
    executor = make_executor()
    executor.add_node(monitor)
    started = time.monotonic()
    stack = contextlib.ExitStack()
    try:
        if args.record:
            from atrias_bringup.bag import BagRecorder

            topics = [t for t in graph.TOPIC_TYPES if t != graph.READY]
            bag = BagRecorder(monitor, out_dir / f"bag_{mode}", topics=topics,
                              available=[(t, [graph.TOPIC_TYPES[t]]) for t in topics], qos=graph.TOPIC_QOS,
                              use_sim_time=args.bag_sim_time)
        bar = stack.enter_context(progress(args.steps, f"walk {mode}", enabled=args.progress))
        # a wall-clock timer of the monitor's: it also fires inside the simulator's loop in one process
        monitor.create_timer(0.5, lambda: monitor.impacts and bar.set(max(monitor.impacts) + 1))
        monitor.announce(sorted({graph.IMPACT, graph.GROUND_TRUTH, graph.ESTIMATE} | set(bag.topics if bag else ())))
        if args.in_process:
            from atrias_control.controller_node import ControllerNode
            from atrias_perception.estimator_node import EstimatorNode
            from atrias_sim.simulator_node import SimulatorNode

            sim = SimulatorNode(**sim_params)
            nodes = [ControllerNode(**ctl_params)]
            if mode == "perception":
                nodes.append(EstimatorNode(**args.estimator_params()))
            for node in (sim, *nodes):
                executor.add_node(node)
            result = sim.run(executor)
            _drain(executor, monitor, bag, lambda: mode == "perception")
            sim.close()
            for node in (sim, *nodes):
                # gone with the walk: their transient-local history must not reach the next one
                executor.remove_node(node)
                node.destroy_node()
        else:
            def ros_args(params):
                # values are YAML: an empty string must be written as one ('')
                return ["--ros-args", *[a for k, v in params.items() for a in ("-p", f"{k}:={v if v != '' else repr('')}")]]

            env = dict(os.environ)
            processes.append(subprocess.Popen([_executable("atrias_control", "controller_node"),
                                               *ros_args({**ctl_params, "use_sim_time": True})], env=env))
            estimator = None
            if mode == "perception":
                # Free-running, the control loop keeps real time and perception yields the cores to it,
                # as on a robot whose vision has its own computer (docs/choices.md: tick period p99).
                niceness = ESTIMATOR_NICENESS if not args.lockstep else 0
                estimator = subprocess.Popen([_executable("atrias_perception", "step_length_estimator"),
                                              *ros_args({"use_sim_time": False, **args.estimator_params()})], env=env,
                                             preexec_fn=(lambda: os.nice(niceness)) if niceness else None)
                processes.append(estimator)
            sim_process = subprocess.Popen([_executable("atrias_sim", "simulator_node"), *ros_args(sim_params)], env=env)
            processes.append(sim_process)
            deadline = started + args.timeout
            while monitor.status is None or monitor.status.get("state") == "running":
                executor.spin_once(timeout_sec=0.1)
                if sim_process.poll() is not None:
                    break  # its last messages: the drain below
                if time.monotonic() > deadline:
                    monitor.status = {"state": "aborted", "reason": f"walk exceeded {args.timeout} s"}
                    break
            _drain(executor, monitor, bag, lambda: estimator is not None and estimator.poll() is None)
            result = monitor.status or {"state": "aborted", "reason": "simulator exited without a status"}
        if monitor.impacts:
            bar.set(max(monitor.impacts) + 1)
        wall = time.monotonic() - started
    finally:
        stack.close()
        for process in processes:
            process.terminate()
        for process in processes:
            try:
                process.wait(5)
            except subprocess.TimeoutExpired:
                process.kill()
        if bag is not None:
            bag.close()
        rows = monitor.rows()
        report = dict(monitor.report)
        latencies = monitor.latencies()
        executor.shutdown()
        # Gone with the walk: a monitor left alive keeps its readers (and its word "ready", transient
        # local) in the graph, and the next walk's simulator would take it for the new one.
        monitor.destroy_node()
        rclpy.try_shutdown()
    return {"mode": mode, "result": result, "rows": rows, "controller": report, "wall_time_s": wall,
            "image_to_estimate_latency_s": latencies}
