"""What /tf costs the walk: truth-mode walks (simulator + controller, lockstep) with /tf every
10 ms of sim time against /tf at the impacts only (tf_period_s 0), interleaved so a loaded
machine slows both alike, in one process and (--separate) as the walk entrypoint runs them,
and the cost of one /tf message (build + publish) on its own. Last line: JSON.

  python bench/bench_tf.py [--steps 4] [--repeats 3] [--separate]
"""

import argparse
import json
import statistics
import sys
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor


def walk_separate(steps: int, tf_period_s: float) -> dict:
    """Separate processes through the launcher (rclpy initialised and shut down inside)."""
    from pathlib import Path

    from atrias_bringup.launcher import WalkConfig, run_graph

    run = run_graph(WalkConfig(seed=3, steps=steps, progress=False, tf_period_s=tf_period_s), "truth",
                    Path("runs/bench_tf"))
    result = run["result"]
    return {"state": result["state"], "ticks": round(result["sim_time_s"] / 0.001), "loop_wall_s": result["loop_wall_time_s"]}


def walk(steps: int, tf_period_s: float) -> dict:
    from atrias_control.controller_node import ControllerNode
    from atrias_sim.simulator_node import SimulatorNode

    executor = SingleThreadedExecutor()
    sim = SimulatorNode(steps=steps, seed=3, wait_for_nodes="atrias_controller", tf_period_s=tf_period_s)
    controller = ControllerNode(mode="truth")
    for node in (sim, controller):
        executor.add_node(node)
    try:
        result = sim.run(executor)
        return {"state": result["state"], "ticks": sim.tick, "loop_wall_s": result["loop_wall_time_s"]}
    finally:
        sim.close()
        executor.shutdown()
        for node in (sim, controller):
            node.destroy_node()


def publish_cost_us(calls: int = 2000) -> float:
    """Median wall time of one _publish_tf (9 transforms from the URDF, built and published)."""
    from atrias_sim.simulator_node import SimulatorNode

    sim = SimulatorNode(wait_for_nodes="")
    try:
        times = []
        for _ in range(calls):
            start = time.perf_counter()
            sim._publish_tf()
            times.append(time.perf_counter() - start)
        return 1e6 * statistics.median(times)
    finally:
        sim.close()
        sim.destroy_node()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--separate", action="store_true", help="separate processes (the walk entrypoint's way)")
    args = parser.parse_args(argv)
    runs = {"tf_10ms": [], "tf_impacts_only": []}
    if args.separate:
        for _ in range(args.repeats):
            for key, period in (("tf_10ms", 0.01), ("tf_impacts_only", 0.0)):
                runs[key].append(walk_separate(args.steps, period))
                print(f"{key} (separate processes): {runs[key][-1]}", flush=True)
    rclpy.init()
    try:
        for _ in range(0 if args.separate else args.repeats):
            for key, period in (("tf_10ms", 0.01), ("tf_impacts_only", 0.0)):
                run = walk(args.steps, period)
                runs[key].append(run)
                print(f"{key}: {run['state']}, {run['ticks']} ticks in {run['loop_wall_s']:.2f} s "
                      f"({1e3 * run['loop_wall_s'] / run['ticks']:.3f} ms/tick)", flush=True)
        per_tf_us = publish_cost_us()
    finally:
        rclpy.try_shutdown()
    summary = {key: {"ms_per_tick_median": round(1e3 * statistics.median(r["loop_wall_s"] / r["ticks"] for r in rs), 4),
                     "loop_wall_s": [round(r["loop_wall_s"], 3) for r in rs],
                     "states": sorted({r["state"] for r in rs})} for key, rs in runs.items()}
    with_tf, without = summary["tf_10ms"]["ms_per_tick_median"], summary["tf_impacts_only"]["ms_per_tick_median"]
    summary["walk_slowdown_percent"] = round(100 * (with_tf / without - 1), 2)
    summary["one_tf_message_us_median"] = round(per_tf_us, 1)
    # one /tf per 10 ticks: its share of a tick, from the walk's own tick time
    summary["tf_share_of_tick_percent"] = round(100 * per_tf_us / 10 / (1e3 * without), 2)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
