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
                    "clamped_commands": library.clamp_count})
    library.clamp_count = 0
    return summary


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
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
    ranges = [(0.45, 0.85), (library.step_length_min, library.step_length_max)]
    for low, high in ranges:
        for correction in (False, True):
            report = walk_report(library, low, high, args.steps, args.seed, correction)
            figures["walks"].append(report)
            print(f"reference walk {args.steps} steps, stones U({low:.2f}, {high:.2f}) m, footstep correction "
                  f"{'on ' if correction else 'off'}: {report['steps']} steps, falls {report['falls']}"
                  + (f" ({report['fall_reason']})" if report["fell"] else "")
                  + (f", |fpe| mean {100 * report['fpe_mean_m']:.2f} cm max {100 * report['fpe_max_m']:.2f} cm, "
                     f"torque peak {report['torque_peak_nm']:.2f} / {library_limit():.0f} N m, "
                     f"min Fz {report['min_vertical_grf_n']:.0f} N, max |Fx/Fz| {report['max_friction_ratio']:.2f}"
                     if report["steps"] else ""))
    print(json.dumps(figures))
    return 0 if all(w["falls"] == 0 for w in figures["walks"]) else 1


def library_limit() -> float:
    from atrias_control.robot.model import default_model

    return default_model().params.torque_limit


if __name__ == "__main__":
    sys.exit(main())
