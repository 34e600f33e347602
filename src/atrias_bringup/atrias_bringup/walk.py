"""The README's main command: walk ATRIAS on random stepping stones with vision in the loop.

Starts the node graph (separate processes by default, `--in-process` for one), walks N steps
on a seeded random terrain, optionally records every topic to an MCAP bag, and writes a run
folder: steps.csv, the paper's two plots (prediction error per step; foot placement error with
perception vs without), summary.json. Exit code 0 only if every walk finished its steps.

  atrias_sim/simulator_node  --/clock /joint_states /camera/image_raw /camera/joint_states /atrias/impact
                                /atrias/ground_truth-->
  atrias_perception/step_length_estimator  --/atrias/step_length_estimate-->
  atrias_control/controller_node  --/atrias/joint_torque_command--> simulator
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import rclpy
import rclpy.executors
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image
from std_msgs.msg import String

from atrias_interfaces import graph
from atrias_msgs.msg import GroundTruthStep, ImpactEvent, NodeReady, StepLengthEstimate


class Monitor(Node):
    """Collects the walk's per-step record from the graph's topics (and records them, if asked)."""

    def __init__(self):
        super().__init__(graph.MONITOR)
        self.impacts: dict[int, ImpactEvent] = {}
        self.truths: dict[int, GroundTruthStep] = {}
        self.estimates: dict[int, StepLengthEstimate] = {}
        self.status = None
        self.report = {}
        self.create_subscription(ImpactEvent, graph.IMPACT, lambda m: self.impacts.__setitem__(m.step_index, m),
                                 graph.EVENTS)
        self.create_subscription(GroundTruthStep, graph.GROUND_TRUTH, lambda m: self.truths.__setitem__(m.step_index, m),
                                 graph.EVENTS)
        self.create_subscription(StepLengthEstimate, graph.ESTIMATE, self._on_estimate, graph.ESTIMATES)
        self.create_subscription(String, graph.SIM_STATUS, self._on_status, graph.LATEST)
        # Wall-clock receipt of each image and of its estimate: the graph's image -> estimate latency.
        # Best effort: the monitor is a viewer, never a reader the walk waits on for its pictures.
        self.image_seen: dict[tuple[int, int], float] = {}
        self.estimate_seen: dict[tuple[int, int], float] = {}
        self.create_subscription(Image, graph.IMAGE, self._on_image, qos_profile_sensor_data)
        self.create_subscription(String, graph.CONTROLLER_REPORT, self._on_report, graph.LATEST)

    def announce(self, subscribed_topics):
        """Say ready (the simulator waits for it by name): every subscription, the recorder's too, exists."""
        self.create_publisher(NodeReady, graph.READY, graph.LATEST).publish(
            NodeReady(node_name=self.get_fully_qualified_name(), role="monitor", subscribed_topics=subscribed_topics))

    def _on_image(self, msg):
        self.image_seen[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = time.monotonic()

    def _on_estimate(self, msg):
        self.estimates[msg.step_index] = msg
        self.estimate_seen[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = time.monotonic()

    def latencies(self):
        return [self.estimate_seen[k] - self.image_seen[k] for k in self.estimate_seen if k in self.image_seen]

    def _on_status(self, msg):
        self.status = json.loads(msg.data)

    def _on_report(self, msg):
        self.report = json.loads(msg.data)

    def rows(self):
        rows = []
        for step in sorted(self.impacts):
            impact = self.impacts[step]
            truth = self.truths.get(step)  # ground truth of the step that ended here
            estimate = self.estimates.get(step)
            true_length = truth.step_length_m if truth else math.nan
            predicted = estimate.step_length_m if estimate and estimate.valid else math.nan
            rows.append({
                "step": step,
                "true_step_length_m": true_length,
                "predicted_step_length_m": predicted,
                "prediction_error_m": predicted - true_length,
                "predicted_sigma_m": estimate.uncertainty_m if estimate and estimate.valid else math.nan,
                "estimate_valid": bool(estimate.valid) if estimate else False,
                "estimate_source": estimate.source if estimate else "",
                "in_view_probability": estimate.in_view_probability if estimate else math.nan,
                "inference_latency_s": estimate.inference_latency_s if estimate else math.nan,
                "actual_step_length_m": impact.step_length_actual_m,
                "foot_placement_error_m": impact.foot_placement_error_m,
                "on_stone": bool(impact.on_stone),
            })
        return rows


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


def run_graph(args: WalkConfig, mode: str, out_dir: Path) -> dict:
    # The walk starts when these nodes say they are ready: nobody misses step 0.
    wait_for = [graph.CONTROLLER, graph.MONITOR] + ([graph.ESTIMATOR] if mode == "perception" else [])
    sim_params = {"seed": args.seed, "steps": args.steps, "step_length_min": args.low, "step_length_max": args.high,
                  "wait_for_nodes": ",".join(wait_for)}
    ctl_params = {"mode": mode, "estimate_timeout_s": args.estimate_timeout}
    processes = []
    bag = None
    rclpy.init()
    monitor = Monitor()
    executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(monitor)
    started = time.monotonic()
    try:
        if args.record:
            from atrias_bringup.bag import BagRecorder

            topics = [t for t in graph.TOPIC_TYPES if t != graph.READY]
            bag = BagRecorder(monitor, out_dir / f"bag_{mode}", topics=topics,
                              available=[(t, [graph.TOPIC_TYPES[t]]) for t in topics], qos=graph.TOPIC_QOS)
        monitor.announce(sorted({graph.IMPACT, graph.GROUND_TRUTH, graph.ESTIMATE} | set(bag.topics if bag else ())))
        if args.in_process:
            from atrias_control.controller_node import ControllerNode
            from atrias_perception.estimator_node import EstimatorNode
            from atrias_sim.simulator_node import SimulatorNode

            sim = SimulatorNode(**sim_params)
            nodes = [ControllerNode(**ctl_params)]
            if mode == "perception":
                nodes.append(EstimatorNode())
            for node in (sim, *nodes):
                executor.add_node(node)
            result = sim.run(executor)
            for _ in range(20):
                executor.spin_once(timeout_sec=0.01)
            sim.camera.close()
            for node in (sim, *nodes):
                # gone with the walk: their transient-local history must not reach the next one
                executor.remove_node(node)
                node.destroy_node()
        else:
            def ros_args(params):
                return ["--ros-args", *[a for k, v in params.items() for a in ("-p", f"{k}:={v}")]]

            env = dict(os.environ)
            processes.append(subprocess.Popen([_executable("atrias_control", "controller_node"),
                                               *ros_args({**ctl_params, "use_sim_time": True})], env=env))
            if mode == "perception":
                processes.append(subprocess.Popen([_executable("atrias_perception", "step_length_estimator"),
                                                   *ros_args({"use_sim_time": False})], env=env))
            sim_process = subprocess.Popen([_executable("atrias_sim", "simulator_node"), *ros_args(sim_params)], env=env)
            processes.append(sim_process)
            deadline = started + args.timeout
            shown = 0
            while monitor.status is None or monitor.status.get("state") == "running":
                executor.spin_once(timeout_sec=0.1)
                if sim_process.poll() is not None:
                    for _ in range(20):
                        executor.spin_once(timeout_sec=0.05)
                    break
                if time.monotonic() > deadline:
                    monitor.status = {"state": "aborted", "reason": f"walk exceeded {args.timeout} s"}
                    break
                if args.progress and monitor.impacts and max(monitor.impacts) + 1 != shown:
                    shown = max(monitor.impacts) + 1
                    sys.stderr.write(f"\r[{mode}] step {shown}/{args.steps}")
            drain = time.monotonic() + 0.5  # the last impact may arrive after the final status
            while time.monotonic() < drain:
                executor.spin_once(timeout_sec=0.05)
            result = monitor.status or {"state": "aborted", "reason": "simulator exited without a status"}
        wall = time.monotonic() - started
    finally:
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
        rclpy.try_shutdown()
    if args.progress:
        sys.stderr.write("\n")
    return {"mode": mode, "result": result, "rows": rows, "controller": report, "wall_time_s": wall,
            "image_to_estimate_latency_s": latencies}


def _stats(values):
    """mean / std / max of |values|; None (JSON null) where there is nothing to measure."""
    values = [v for v in values if math.isfinite(v)]
    if not values:
        return {"mean": None, "std": None, "max": None}
    import numpy as np

    a = np.abs(np.array(values))
    return {"mean": float(a.mean()), "std": float(a.std()), "max": float(a.max())}


def write_outputs(out_dir: Path, runs: dict, args: WalkConfig) -> dict:
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = {"seed": args.seed, "steps_requested": args.steps, "range_m": [args.low, args.high]}
    for mode, run in runs.items():
        rows = run["rows"]
        with open(out_dir / f"steps_{mode}.csv", "w", newline="", encoding="utf-8") as stream:
            writer = csv.DictWriter(stream, fieldnames=list(rows[0]) if rows else ["step"])
            writer.writeheader()
            writer.writerows(rows)
        state = run["result"].get("state")
        summary[mode] = {
            # finished: all steps; fell; stopped: ended before a step it had no step length for;
            # aborted: the graph did not start or went silent
            "steps": len(rows), "fell": state == "fell", "completed": state == "finished", "state": state,
            "reason": run["result"].get("reason", ""), "retakes": run["result"].get("retakes", 0),
            "prediction_error_m": _stats([r["prediction_error_m"] for r in rows]),
            "foot_placement_error_m": _stats([r["foot_placement_error_m"] for r in rows]),
            "invalid_estimates": sum(1 for r in rows if not r["estimate_valid"]) if mode == "perception" else 0,
            "controller": run["controller"], "wall_time_s": run["wall_time_s"],
            "image_to_estimate_latency_ms": _stats([1e3 * v for v in run["image_to_estimate_latency_s"]]),
            "real_time_factor": run["result"].get("real_time_factor", math.nan),  # stepping loop only
        }
    try:
        _plots(out_dir, runs)
    except Exception as error:  # plots are a convenience; the CSV and JSON are the record
        summary["plot_error"] = str(error)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def _plots(out_dir: Path, runs: dict):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if "perception" in runs:
        rows = runs["perception"]["rows"]
        fig, ax = plt.subplots(figsize=(8, 3))
        ax.plot([r["step"] for r in rows], [100 * r["prediction_error_m"] for r in rows], ".-")
        ax.axhline(5, color="r", lw=0.5)
        ax.axhline(-5, color="r", lw=0.5)
        ax.set(xlabel="step", ylabel="prediction error [cm]", title="Prediction error (predicted - true step length)")
        fig.tight_layout()
        fig.savefig(out_dir / "prediction_error.png", dpi=120)
        plt.close(fig)
    fig, ax = plt.subplots(figsize=(8, 3))
    for mode, label in (("truth", "WOP (without perception)"), ("perception", "SOD (with perception)")):
        if mode in runs:
            rows = runs[mode]["rows"]
            ax.plot([r["step"] for r in rows], [100 * r["foot_placement_error_m"] for r in rows], ".-", label=label)
    ax.set(xlabel="step", ylabel="foot placement error [cm]", title="Foot placement error (contact - stone centre)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out_dir / "foot_placement_error.png", dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--seeds", type=int, nargs="+", default=None,
                        help="walk each seed in turn (run folder per seed) and end with the pooled figures")
    parser.add_argument("--low", type=float, default=0.45)
    parser.add_argument("--high", type=float, default=0.85)
    parser.add_argument("--mode", choices=["perception", "truth", "both"], default="both",
                        help="both: vision in the loop, then the same terrain with the true step lengths")
    parser.add_argument("--in-process", action="store_true", help="all nodes in this process")
    parser.add_argument("--record", action="store_true", help="record all topics to MCAP bags in the run folder")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--estimate-timeout", type=float, default=2.0)
    parser.add_argument("--timeout", type=float, default=1800.0, help="abort a walk after this many wall seconds")
    parser.add_argument("--no-progress", dest="progress", action="store_false")
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error(f"--steps must be at least 1, got {args.steps}")
    from atrias_control.gaits.library import GaitLibrary

    try:
        GaitLibrary.load().check_range(args.low, args.high, names=("--low", "--high"))
    except ValueError as error:
        parser.error(str(error))
    modes = ["perception", "truth"] if args.mode == "both" else [args.mode]
    seeds = args.seeds or [args.seed]
    summaries, all_rows = {}, {mode: [] for mode in modes}
    def run_folder(seed):
        return (args.out or Path("runs")) / f"walk_seed{seed}" if (args.seeds or not args.out) else args.out

    if args.record:
        existing = [str(run_folder(seed) / f"bag_{mode}") for seed in seeds for mode in modes
                    if (run_folder(seed) / f"bag_{mode}").exists()]
        if existing:
            parser.error(f"--record: {', '.join(existing)} exists already; remove it or choose another --out")
    for seed in seeds:
        config = WalkConfig(seed=seed, steps=args.steps, low=args.low, high=args.high, estimate_timeout=args.estimate_timeout,
                            record=args.record, in_process=args.in_process, timeout=args.timeout, progress=args.progress)
        out_dir = run_folder(seed)
        runs = {mode: run_graph(config, mode, out_dir) for mode in modes}
        summaries[seed] = summary = write_outputs(out_dir, runs, config)
        for mode in modes:
            all_rows[mode] += runs[mode]["rows"]
            s = summary[mode]

            def cm(value):
                return "n/a" if value is None else f"{100 * value:.2f} cm"

            outcome = "no fall" if s["completed"] else f"{s['state'].upper()}: {s['reason']}"
            print(f"seed {seed} {mode}: {s['steps']} steps, {outcome}; "
                  f"|prediction error| mean {cm(s['prediction_error_m']['mean'])} "
                  f"max {cm(s['prediction_error_m']['max'])}; "
                  f"|foot placement error| mean {cm(s['foot_placement_error_m']['mean'])} "
                  f"max {cm(s['foot_placement_error_m']['max'])}")
        print(f"run folder: {out_dir}")
    failed = not all(summaries[seed][m]["completed"] for seed in seeds for m in modes)
    if args.seeds is None:
        print(json.dumps(summaries[seeds[0]]))
        return 1 if failed else 0
    pooled = {"seeds": seeds, "steps_requested": args.steps, "range_m": [args.low, args.high]}
    for mode in modes:
        rows = all_rows[mode]
        pooled[mode] = {
            "falls": sum(summaries[seed][mode]["fell"] for seed in seeds),
            "steps": [summaries[seed][mode]["steps"] for seed in seeds],
            "prediction_error_m": _stats([r["prediction_error_m"] for r in rows]),
            "foot_placement_error_m": _stats([r["foot_placement_error_m"] for r in rows]),
            "stops": sum(summaries[seed][mode]["state"] == "stopped" for seed in seeds),
            "retakes": sum(summaries[seed][mode]["retakes"] for seed in seeds),
            "real_time_factor": [summaries[seed][mode]["real_time_factor"] for seed in seeds],
        }
    print(json.dumps(pooled))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
