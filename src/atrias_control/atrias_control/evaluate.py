"""`make eval-control`: the gait library's optimization record, and walks on the rigid reference
simulator with perfect perception. The last output line is one JSON object of the figures."""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from atrias_control.controller import IOLinearizingController
from atrias_control.gaits.library import GaitLibrary
from atrias_control.reference_sim import ReferenceSimulator


def stone_positions(steps: int, low: float, high: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.concatenate([[0.0], np.cumsum(rng.uniform(low, high, steps))])


def walk_report(library, low, high, steps, seed, footstep_correction):
    controller = IOLinearizingController(library, footstep_correction=footstep_correction)
    sim = ReferenceSimulator()
    started = time.perf_counter()
    result = sim.walk(controller, stone_positions(steps, low, high, seed))
    summary = result.summary()
    summary.update({"range_m": [low, high], "seed": seed, "footstep_correction": footstep_correction,
                    "falls": int(result.fell), "wall_time_s": round(time.perf_counter() - started, 1),
                    "clamped_commands": result.clamped_commands})
    return summary


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--library", default=None)
    args = parser.parse_args(argv)
    library = GaitLibrary.load(args.library)
    meta = library.metadata
    print(f"gait library: grid {meta['grid']} m, {len(meta['gaits'])} gaits, built by `{meta['command']}`")
    orbits = {}
    for gait in meta["gaits"]:
        orbits[tuple(gait["orbit"])] = gait
    for (a, b), gait in sorted(orbits.items()):
        print(f"  orbit ({a:.2f}, {b:.2f}) m: {gait['status']}, {gait['iterations']} iterations, "
              f"{gait['wall_time_s']:.1f} s, max constraint violation {gait['max_constraint_violation']:.1e}")
    figures = {
        "optimization": [
            {"orbit_m": [a, b], "status": g["status"], "iterations": g["iterations"],
             "wall_time_s": round(g["wall_time_s"], 2), "max_constraint_violation": g["max_constraint_violation"]}
            for (a, b), g in sorted(orbits.items())
        ],
        "walks": [],
    }
    # The paper's range, the library's full range, and the widest sub-range found to walk
    # every seed (transitions from ~0.2 m straight into ~0.8 m steps can lift the stance foot).
    runs = [((0.45, 0.85), False), ((0.45, 0.85), True),
            ((library.step_length_min, library.step_length_max), True), ((0.30, 0.90), True)]
    for (low, high), correction in runs:
        for seed in args.seeds:
            report = walk_report(library, low, high, args.steps, seed, correction)
            figures["walks"].append(report)
            print(f"reference walk {args.steps} steps, seed {seed}, stones U({low:.2f}, {high:.2f}) m, footstep "
                  f"correction {'on ' if correction else 'off'}: {report['steps']} steps, falls {report['falls']}"
                  + (f" ({report['fall_reason']})" if report["fell"] else "")
                  + (f", |fpe| mean {100 * report['fpe_mean_m']:.2f} cm max {100 * report['fpe_max_m']:.2f} cm, "
                     f"torque peak {report['torque_peak_nm']:.2f} / {library_limit():.0f} N m, "
                     f"min Fz {report['min_vertical_grf_n']:.0f} N, max |Fx/Fz| {report['max_friction_ratio']:.2f}"
                     if report["steps"] else ""), flush=True)
    summary = {}
    for (low, high), correction in runs:
        key = f"U({low:.2f},{high:.2f})" + ("_corrected" if correction else "")
        group = [w for w in figures["walks"] if w["range_m"] == [low, high] and w["footstep_correction"] == correction]
        summary[key] = {"falls": sum(w["falls"] for w in group), "runs": len(group),
                        "fpe_mean_cm": round(100 * float(np.mean([w["fpe_mean_m"] for w in group if w["steps"]])), 3),
                        "fpe_max_cm": round(100 * max(w["fpe_max_m"] for w in group if w["steps"]), 3),
                        "torque_peak_nm": max(w["torque_peak_nm"] for w in group if w["steps"]),
                        "min_vertical_grf_n": round(min(w["min_vertical_grf_n"] for w in group if w["steps"]), 1),
                        "max_friction_ratio": round(max(w["max_friction_ratio"] for w in group if w["steps"]), 3)}
    figures["summary"] = summary
    print(json.dumps(summary))
    print(json.dumps(figures))
    paper_range = [w for w in figures["walks"] if w["range_m"] == [0.45, 0.85]]
    return 0 if all(w["falls"] == 0 for w in paper_range) else 1


def library_limit() -> float:
    from atrias_description.model import default_model

    return default_model().params.torque_limit


if __name__ == "__main__":
    sys.exit(main())
