"""Real-time factor through the node graph, separate processes vs one process, in one run, for
perception and truth mode, the image -> estimate message latency, where a lockstep tick's wall
time goes (the simulator's loop: publishing the state, waiting for the command = transport +
controller + executor, physics, /tf and video), and the same walk without ROS (the nodes'
library code in one loop) as the reference, and the floor a lockstep tick stands on through two
processes: the round trip of the tick's own message pair (joint state out, torque command back,
the graph's QoS and executor, no physics and no control law). Last line: JSON.

In one process the monitor's image callback may run after the estimator's, so its
image -> estimate figure there is not a transport latency; read the separate-process one.
Each configuration walks --repeats times (3); its figures are the median walk's."""

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from atrias_bringup.launcher import WalkConfig, run_graph
from atrias_control.policy import DEFAULT_HOLD_TICKS


def without_ros(mode: str, steps: int) -> dict:
    """The same seed and steps walked by the nodes' library code in one loop, no messages."""
    if mode == "perception":
        from atrias_bringup.monte_carlo import WalkSettings, walk_vision

        result = walk_vision(0, WalkSettings(steps=steps, low=0.45, high=0.85))
        # the loop's own time, like the graph's factor (set-up, weights and renderer excluded)
        return {"real_time_factor": round(result["sim_time_s"] / result["loop_wall_time_s"], 3), "steps": result["steps"],
                "state": result["state"]}
    from atrias_control.gaits.library import GaitLibrary
    from atrias_sim.blind_walk import walk
    from atrias_sim.terrain import TerrainConfig, generate

    terrain = generate(steps + 2, 0, TerrainConfig(step_length_range=(0.45, 0.85)))
    summary = walk(terrain, GaitLibrary.load(), steps).summary()
    return {"real_time_factor": round(summary["real_time_factor"], 3), "steps": summary["steps"],
            "state": "fell" if summary["fell"] else "finished"}


PING_TOPIC, PONG_TOPIC = "/bench_graph/joint_states", "/bench_graph/torque"


def _echo(seconds: float):
    """The far end of the round trip: a torque command back for each joint state, as the controller."""
    import rclpy
    from sensor_msgs.msg import JointState

    from atrias_interfaces import graph
    from atrias_interfaces.executors import make_executor
    from atrias_msgs.msg import JointTorqueCommand

    rclpy.init()
    node = rclpy.create_node("bench_graph_echo")
    pub = node.create_publisher(JointTorqueCommand, PONG_TOPIC, graph.STREAM)
    node.create_subscription(JointState, PING_TOPIC, lambda m: pub.publish(JointTorqueCommand(
        tick=m.header.stamp.nanosec, joint_names=graph.MOTOR_JOINTS, motor_torque=[0.0] * 4)), graph.STREAM)
    executor = make_executor()
    executor.add_node(node)
    end = time.monotonic() + seconds
    while time.monotonic() < end and rclpy.ok():
        executor.spin_once(timeout_sec=0.1)
    rclpy.try_shutdown()


def transport_round_trip(count: int = 3000, warm_up: int = 500) -> dict:
    import rclpy
    from sensor_msgs.msg import JointState

    from atrias_interfaces import graph
    from atrias_interfaces.executors import make_executor
    from atrias_msgs.msg import JointTorqueCommand

    echo = subprocess.Popen([sys.executable, __file__, "--echo-for", "120"])
    rclpy.init()
    try:
        node = rclpy.create_node("bench_graph_ping")
        pub = node.create_publisher(JointState, PING_TOPIC, graph.STREAM)
        answered = [-1]
        node.create_subscription(JointTorqueCommand, PONG_TOPIC, lambda m: answered.__setitem__(0, m.tick), graph.STREAM)
        executor = make_executor()
        executor.add_node(node)
        deadline = time.monotonic() + 60
        while not (pub.get_subscription_count() and node.count_publishers(PONG_TOPIC)) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        zeros = [0.0] * len(graph.JOINT_NAMES)
        trips = []
        for i in range(warm_up + count):
            start = time.perf_counter()
            msg = JointState(name=graph.JOINT_NAMES, position=zeros, velocity=zeros, effort=zeros)
            msg.header.stamp.nanosec = i
            pub.publish(msg)
            sent = start
            while answered[0] != i:
                now = time.perf_counter()
                if echo.poll() is not None or now - start > 30:
                    raise RuntimeError("the echo process stopped answering")
                if i < warm_up and now - sent > 0.5:
                    # discovery is not symmetric: the echo's reply may not reach us until its writer
                    # has matched our reader, so the warm-up pings are sent again until one comes back
                    pub.publish(msg)
                    sent = now
                executor.spin_once(timeout_sec=0.01)
            trips.append(time.perf_counter() - start)
        trips_us = np.array(trips[warm_up:]) * 1e6
        return {"median_us": round(float(np.median(trips_us)), 1), "p90_us": round(float(np.percentile(trips_us, 90)), 1),
                "mean_us": round(float(trips_us.mean()), 1), "count": count}
    finally:
        rclpy.try_shutdown()
        echo.kill()
        echo.wait()


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--modes", nargs="+", default=["perception", "truth"])
    parser.add_argument("--policy-ticks", type=int, nargs="+", default=[DEFAULT_HOLD_TICKS, 1],
                        help="the controller's law every N ticks (a held policy between); keys of N other than the "
                             f"default ({DEFAULT_HOLD_TICKS}) end in _policyN (_policy1: the law every tick)")
    parser.add_argument("--repeats", type=int, default=3,
                        help="walks per configuration; the figures are the median walk's (this machine's "
                             "neighbours move single runs by up to 60 %%), every walk's factor is listed")
    parser.add_argument("--skip-round-trip", action="store_true")
    parser.add_argument("--echo-for", type=float, help=argparse.SUPPRESS)  # the round trip's far end
    cli = parser.parse_args(argv)
    if cli.repeats < 1:
        parser.error(f"--repeats must be at least 1, got {cli.repeats}")
    if cli.echo_for:
        _echo(cli.echo_for)
        return 0
    results = {}
    for mode in cli.modes:
        for policy_ticks, in_process in ((n, p) for n in cli.policy_ticks for p in (False, True)):
            args = WalkConfig(seed=0, steps=cli.steps, in_process=in_process, timeout=900.0, progress=False,
                              policy_ticks=policy_ticks)
            runs = [run_graph(args, mode, Path("runs/bench_graph")) for _ in range(cli.repeats)]
            factors = [r["result"].get("real_time_factor", float("nan")) for r in runs]
            # the median walk (a walk without a factor, one that aborted, sorts last)
            order = sorted(range(len(runs)), key=lambda i: (not np.isfinite(factors[i]), factors[i]))
            run = runs[order[(len(order) - 1) // 2]]
            sim_time = run["result"].get("sim_time_s", float("nan"))
            lat = sorted(run["image_to_estimate_latency_s"])
            key = f"{mode}_{'one_process' if in_process else 'separate_processes'}"
            key += f"_policy{policy_ticks}" if policy_ticks != DEFAULT_HOLD_TICKS else ""
            results[key] = {"real_time_factor": round(run["result"].get("real_time_factor", float("nan")), 3),
                            "real_time_factor_of_each_walk": [round(f, 3) for f in factors],
                            "sim_time_s": round(sim_time, 2),
                            "steps": sum(not r.get("fell_mid_step") for r in run["rows"]), "state": run["result"].get("state"),
                            "image_to_estimate_ms_median": round(1e3 * lat[len(lat) // 2], 2) if lat else None,
                            "image_to_estimate_ms_max": round(1e3 * lat[-1], 2) if lat else None,
                            "tick_breakdown_us": run["result"].get("tick_breakdown_us")}
            print(f"{key}: RTF {results[key]['real_time_factor']} over {sim_time:.2f} sim s "
                  f"({results[key]['steps']} steps, {results[key]['state']}), image->estimate "
                  f"{results[key]['image_to_estimate_ms_median']} ms median", flush=True)
        walks = [without_ros(mode, cli.steps) for _ in range(cli.repeats)]
        median = sorted(walks, key=lambda w: w["real_time_factor"])[(len(walks) - 1) // 2]
        results[f"{mode}_without_ros"] = {**median, "real_time_factor_of_each_walk": [w["real_time_factor"] for w in walks]}
        print(f"{mode}_without_ros: RTF {results[f'{mode}_without_ros']['real_time_factor']}", flush=True)
    if cli.skip_round_trip:
        print(json.dumps(results))
        return 0
    trip = transport_round_trip()
    # one message pair per lockstep tick: 1 ms of sim time costs at least this round trip
    trip["real_time_factor_ceiling"] = round(1e3 / trip["median_us"], 2)
    results["transport_round_trip"] = trip
    print(f"transport round trip (joint state -> torque command, two processes): {trip['median_us']} us median, "
          f"p90 {trip['p90_us']} us; at most RTF {trip['real_time_factor_ceiling']} for a lockstep tick", flush=True)
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
