"""`make tolerance`: how large a step-length error the controller survives.

Walks on the true step lengths plus a Gaussian error of each sigma (drawn per step from the
walk's seed, `WalkSettings.error_sigma_m`), on terrains the estimator is never tuned on. A foot
that lands more than half a stone's length from the stone's centre is off it; one that lands
at the very edge can roll off it in the next step (the stance toe is a point). So the walks
measure the fall rate per step against the first guess, P(|error| > L / 2) with the stone
length L uniform over the terrain's range, and fit the margin m for which P(|error| > L/2 - m)
is the measured rate: how far inside a stone's edge a foot must land. What a 10,000-step walk
without a fall asks of perception follows: at most ~1e-4 of its errors beyond L/2 - m. Same
library code and Ray sweep as `make eval-mc`; the last line is JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from atrias_bringup.monte_carlo import WalkSettings, run_sweep
from atrias_sim.terrain import TerrainConfig

SIGMAS_M = (0.015, 0.02, 0.025, 0.03)  # at 1 cm the first guess is 2e-5 falls per 1,000 steps
SEEDS = tuple(range(500, 510))  # not the tuning seeds (300-309, 400-404) nor the report seeds (100-109, 200-204)


def miss_probability(sigma_m: float, margin_m: float = 0.0, stone_length_range=TerrainConfig().stone_length_range,
                     samples: int = 2001) -> float:
    """P(|e| > L/2 - margin) for e ~ N(0, sigma^2) and L uniform over stone_length_range."""
    if sigma_m <= 0:
        return 0.0
    lengths = np.linspace(*stone_length_range, samples)
    return float(np.mean([math.erfc(max(length / 2 - margin_m, 0.0) / (sigma_m * math.sqrt(2))) for length in lengths]))


def fitted_margin(sigma_m: float, falls_per_step: float) -> float | None:
    """The margin m [m] for which P(|e| > L/2 - m) is the measured fall rate: how far inside a
    stone's edge a foot must land to stay up (negative: the walks fell less than the first guess)."""
    if not falls_per_step > 0:
        return None
    low, high = -0.05, 0.05
    for _ in range(60):  # bisection: miss_probability grows with the margin
        middle = (low + high) / 2
        low, high = (middle, high) if miss_probability(sigma_m, middle) < falls_per_step else (low, middle)
    return (low + high) / 2


def summary(sigma_m: float, results: list[dict]) -> dict:
    rows = [row for result in results for row in result["rows"]]
    walked = int(sum(r["steps"] for r in results))
    falls = sum(r["state"] == "fell" for r in results)
    landed = [r for r in rows if math.isfinite(r["foot_placement_error_m"])]
    return {
        "error_sigma_m": sigma_m, "falls": falls, "steps_walked": [r["steps"] for r in results],
        "steps_walked_total": walked, "steps_between_falls": walked / falls if falls else None,
        "falls_per_1000_steps": 1000 * falls / walked if walked else None,
        "predicted_falls_per_1000_steps": 1000 * miss_probability(sigma_m),
        "fitted_margin_m": fitted_margin(sigma_m, falls / walked) if walked else None,
        "max_abs_foot_placement_error_m": max((abs(r["foot_placement_error_m"]) for r in landed), default=None),
        "max_abs_commanded_error_m": max((abs(r["commanded_error_m"]) for r in rows), default=None),
        "outcomes": {str(r["seed"]): r["state"] + (f": {r['reason']}" if r["reason"] else "") for r in results},
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sigmas", type=float, nargs="+", default=list(SIGMAS_M), help="error sigmas [m]")
    parser.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS))
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--low", type=float, default=0.45)
    parser.add_argument("--high", type=float, default=0.85)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--address", default=None, help="an existing Ray cluster; default: local")
    parser.add_argument("--no-progress", dest="progress", action="store_false")
    args = parser.parse_args(argv)
    if not args.seeds:
        parser.error("--seeds: give at least one seed")
    if not all(math.isfinite(s) and 0 < s <= 0.2 for s in args.sigmas):
        parser.error(f"--sigmas must be within (0, 0.2] m, got {args.sigmas}")
    if args.steps < 1:
        parser.error(f"--steps must be at least 1, got {args.steps}")
    if args.workers < 1:
        parser.error(f"--workers must be at least 1, got {args.workers}")
    try:
        TerrainConfig(step_length_range=(args.low, args.high)).validate()
        from atrias_control.gaits.library import GaitLibrary

        GaitLibrary.load().check_range(args.low, args.high, names=("--low", "--high"))
    except ValueError as error:
        parser.error(str(error))
    started = time.perf_counter()
    # the estimator's second look is not needed to step on the truth: one network per picture
    jobs = [WalkSettings(steps=args.steps, low=args.low, high=args.high, control="truth", error_sigma_m=sigma,
                         second_look="", near_camera="off") for sigma in args.sigmas for _ in args.seeds]
    results = run_sweep(list(args.seeds) * len(args.sigmas), jobs, workers=args.workers, address=args.address,
                        progress=args.progress)
    per_sigma = [summary(sigma, results[k * len(args.seeds):(k + 1) * len(args.seeds)])
                 for k, sigma in enumerate(args.sigmas)]
    for row in per_sigma:
        print(f"sigma {100 * row['error_sigma_m']:.1f} cm: {row['falls']} falls in {row['steps_walked_total']} steps "
              f"({row['falls_per_1000_steps']:.2f} per 1,000; P(|e| > L/2) predicts "
              f"{row['predicted_falls_per_1000_steps']:.2f}"
              + (f"; the rate of P(|e| > L/2 {'-' if row['fitted_margin_m'] >= 0 else '+'} "
                 f"{100 * abs(row['fitted_margin_m']):.1f} cm)" if row["fitted_margin_m"] is not None else "") + ")")
    print(json.dumps({"seeds": list(args.seeds), "steps_requested": args.steps, "range_m": [args.low, args.high],
                      "per_sigma": per_sigma, "wall_time_s": time.perf_counter() - started}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
