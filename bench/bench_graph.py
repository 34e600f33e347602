"""Real-time factor through the node graph, separate processes vs one process, in one run, for
perception and truth mode, the image -> estimate message latency, where a lockstep tick's wall
time goes (the simulator's loop: publishing the state, waiting for the command = transport +
controller + executor, physics, /tf and video), and the same walk without ROS (the nodes'
library code in one loop) as the reference. Last line: JSON.

In one process the monitor's image callback may run after the estimator's, so its
image -> estimate figure there is not a transport latency; read the separate-process one."""

import argparse
import json
import sys
from pathlib import Path

from atrias_bringup.launcher import WalkConfig, run_graph


def without_ros(mode: str, steps: int) -> dict:
    """The same seed and steps walked by the nodes' library code in one loop, no messages."""
    if mode == "perception":
        from atrias_bringup.monte_carlo import WalkSettings, walk_vision

        result = walk_vision(0, WalkSettings(steps=steps, low=0.45, high=0.85))
        return {"real_time_factor": round(result["sim_time_s"] / result["wall_time_s"], 3), "steps": result["steps"],
                "state": result["state"]}
    from atrias_control.gaits.library import GaitLibrary
    from atrias_sim.blind_walk import walk
    from atrias_sim.terrain import TerrainConfig, generate

    terrain = generate(steps + 2, 0, TerrainConfig(step_length_range=(0.45, 0.85)))
    summary = walk(terrain, GaitLibrary.load(), steps).summary()
    return {"real_time_factor": round(summary["real_time_factor"], 3), "steps": summary["steps"],
            "state": "fell" if summary["fell"] else "finished"}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--modes", nargs="+", default=["perception", "truth"])
    cli = parser.parse_args(argv)
    results = {}
    for mode in cli.modes:
        for in_process in (False, True):
            args = WalkConfig(seed=0, steps=cli.steps, in_process=in_process, timeout=900.0, progress=False)
            run = run_graph(args, mode, Path("runs/bench_graph"))
            sim_time = run["result"].get("sim_time_s", float("nan"))
            lat = sorted(run["image_to_estimate_latency_s"])
            key = f"{mode}_{'one_process' if in_process else 'separate_processes'}"
            results[key] = {"real_time_factor": round(run["result"].get("real_time_factor", float("nan")), 3),
                            "sim_time_s": round(sim_time, 2),
                            "steps": len(run["rows"]), "state": run["result"].get("state"),
                            "image_to_estimate_ms_median": round(1e3 * lat[len(lat) // 2], 2) if lat else None,
                            "image_to_estimate_ms_max": round(1e3 * lat[-1], 2) if lat else None,
                            "tick_breakdown_us": run["result"].get("tick_breakdown_us")}
            print(f"{key}: RTF {results[key]['real_time_factor']} over {sim_time:.2f} sim s "
                  f"({results[key]['steps']} steps, {results[key]['state']}), image->estimate "
                  f"{results[key]['image_to_estimate_ms_median']} ms median", flush=True)
        results[f"{mode}_without_ros"] = without_ros(mode, cli.steps)
        print(f"{mode}_without_ros: RTF {results[f'{mode}_without_ros']['real_time_factor']}", flush=True)
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
