"""`make sensitivity`: how the estimator's error grows outside what it was trained on.

The paper's sensitivity study, in this project's terms: walks on the true step lengths (so a
walk outlives the estimator's mistakes) that record what the estimator says at every step,
  * over the gait library's whole range, 0.20-0.90 m (the walks train on 0.45-0.85 m, the
    dataset spans 0.15-0.95 m but redraws scenes whose next stone is not wholly in view), and
  * with the torso camera moved on its mount, forward/back and up/down, beyond the dataset's
    camera offsets (camera minus stance toe: -0.10..0.20 m along, 0.80..1.20 m above).
Figures: |prediction error| per step-length bin and per camera shift, with the share of
estimates the estimator flagged invalid. Same library code and Ray sweep as `make eval-mc`;
the last line is JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

from atrias_bringup.monte_carlo import WalkSettings, run_sweep

STEP_BINS_M = np.round(np.arange(0.20, 0.95, 0.05), 2)
# (forward, up) shifts of the camera on its mount [m]; (0, 0) is the robot as built
CAMERA_SHIFTS_M = [(-0.20, 0.0), (-0.10, 0.0), (0.0, 0.0), (0.10, 0.0), (0.20, 0.0), (0.0, -0.20), (0.0, 0.20)]


def _stats(rows) -> dict:
    errors = np.abs([r["prediction_error_m"] for r in rows if math.isfinite(r["prediction_error_m"])])
    flagged = sum(not r["estimate_valid"] for r in rows)
    if not len(errors):
        return {"steps": len(rows), "flagged_invalid": flagged, "mean_abs_error_m": None, "p95_abs_error_m": None,
                "max_abs_error_m": None}
    return {"steps": len(rows), "flagged_invalid": flagged, "mean_abs_error_m": float(errors.mean()),
            "p95_abs_error_m": float(np.percentile(errors, 95)), "max_abs_error_m": float(errors.max()),
            "share_above_5cm": float(np.mean(errors > 0.05))}


def by_step_length(rows) -> dict:
    bins = {}
    for low in STEP_BINS_M[:-1]:
        inside = [r for r in rows if low <= r["true_step_length_m"] < low + 0.05]
        if inside:
            bins[f"{low:.2f}-{low + 0.05:.2f}"] = _stats(inside)
    return bins


def plot(out: Path, step_bins: dict, shifts: dict):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 3.6))
    centres = [np.mean([float(v) for v in name.split("-")]) for name in step_bins]
    for key, label in (("mean_abs_error_m", "mean"), ("p95_abs_error_m", "95th percentile")):
        left.plot(centres, [100 * (b[key] or np.nan) for b in step_bins.values()], ".-", label=label)
    left.axvspan(0.45, 0.85, color="0.9", label="walks' range")
    left.set(xlabel="true step length [m]", ylabel="|prediction error| [cm]", title="error vs step length")
    left.legend()
    names = list(shifts)
    right.bar(range(len(names)), [100 * (shifts[n]["mean_abs_error_m"] or np.nan) for n in names])
    right.set_xticks(range(len(names)), names, rotation=30, fontsize=7)
    right.set(ylabel="mean |prediction error| [cm]", title="error vs camera shift (forward, up) [m]")
    fig.tight_layout()
    fig.savefig(out / "sensitivity.png", dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[500, 501, 502, 503])
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--address", default=None)
    parser.add_argument("--out", type=Path, default=Path("runs/sensitivity"))
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error(f"--steps must be at least 1, got {args.steps}")
    # the torso camera's network is what this studies (the paper's figure): no near camera beside it
    base = WalkSettings(steps=args.steps, low=0.45, high=0.85, control="truth", near_camera="off")
    jobs = [(seed, dataclasses.replace(base, low=0.20, high=0.90)) for seed in args.seeds]
    jobs += [(seed, dataclasses.replace(base, camera_shift_m=shift)) for shift in CAMERA_SHIFTS_M for seed in args.seeds[:2]]
    args.out.mkdir(parents=True, exist_ok=True)
    results = run_sweep([s for s, _ in jobs], [w for _, w in jobs], workers=args.workers, address=args.address,
                        journal=args.out / "walks.jsonl")
    range_rows = [row for (_, w), r in zip(jobs, results) if w.low == 0.20 for row in r["rows"]]
    shifts = {}
    for (_, settings), result in zip(jobs, results):
        if settings.low == 0.20:
            continue
        shifts.setdefault(str(settings.camera_shift_m), []).extend(
            {**row, "walk_state": result["state"]} for row in result["rows"])
    figures = {"step_length_bins": by_step_length(range_rows),
               "camera_shifts": {name: {**_stats(rows), "camera_offset_m": [min(r["camera_offset_m"] for r in rows),
                                                                              max(r["camera_offset_m"] for r in rows)]}
                                 for name, rows in shifts.items() if rows},
               "seeds": args.seeds, "steps": args.steps,
               "falls_on_true_step_lengths": sum(r["state"] == "fell" for r in results)}
    try:
        plot(args.out, figures["step_length_bins"], figures["camera_shifts"])
    except Exception as error:  # the figures are a convenience; the JSON is the record
        figures["plot_error"] = str(error)
    for name, b in figures["step_length_bins"].items():
        print(f"step {name} m: {b['steps']} steps, mean |error| {100 * (b['mean_abs_error_m'] or math.nan):.1f} cm, "
              f"p95 {100 * (b['p95_abs_error_m'] or math.nan):.1f} cm, {b['flagged_invalid']} flagged invalid")
    for name, b in figures["camera_shifts"].items():
        print(f"camera shift {name}: offsets {b['camera_offset_m'][0]:.2f}..{b['camera_offset_m'][1]:.2f} m, "
              f"mean |error| {100 * (b['mean_abs_error_m'] or math.nan):.1f} cm, "
              f"p95 {100 * (b['p95_abs_error_m'] or math.nan):.1f} cm")
    (args.out / "figures.json").write_text(json.dumps(figures, indent=1))
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
