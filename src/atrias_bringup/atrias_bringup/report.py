"""A walk's run folder: steps_<mode>.csv, summary.json and the paper's two plots."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from atrias_bringup.launcher import WalkConfig


def stats(values):
    """mean / std / max of |values|; None (JSON null) where there is nothing to measure."""
    values = [v for v in values if math.isfinite(v)]
    if not values:
        return {"mean": None, "std": None, "max": None}
    import numpy as np

    a = np.abs(np.array(values))
    return {"mean": float(a.mean()), "std": float(a.std()), "max": float(a.max())}


def write_outputs(out_dir: Path, runs: dict, args: WalkConfig) -> dict:
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = {"seed": args.seed, "steps_requested": args.steps, "range_m": [args.low, args.high],
               "texture_pool": args.texture_pool, "looks": args.looks,
               # the estimator's parameters the walk set ("" / absent: the node's defaults)
               "estimator_parameters": args.estimator_params()}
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
            # the steps walked; a step that fell before its impact has a row, but was not walked
            "steps": sum(not r.get("fell_mid_step") for r in rows),
            "fell": state == "fell", "completed": state == "finished", "state": state,
            "reason": run["result"].get("reason", ""), "retakes": run["result"].get("retakes", 0),
            "prediction_error_m": stats([r["prediction_error_m"] for r in rows]),
            "foot_placement_error_m": stats([r["foot_placement_error_m"] for r in rows]),
            "invalid_estimates": sum(1 for r in rows if not r["estimate_valid"] and not r.get("fell_mid_step"))
            if mode == "perception" else 0,
            "controller": run["controller"], "wall_time_s": run["wall_time_s"],
            "image_to_estimate_latency_ms": stats([1e3 * v for v in run["image_to_estimate_latency_s"]]),
            "real_time_factor": run["result"].get("real_time_factor", math.nan),  # stepping loop only
            "lockstep": args.lockstep,
            # where a tick's wall time went, and (free-running) the period between ticks
            "tick_breakdown_us": run["result"].get("tick_breakdown_us"),
            "tick_period_ms": run["result"].get("tick_period_ms"),
            # free-running: ticks that held the last command (it came for an earlier tick), its oldest age
            "late_command_ticks": run["result"].get("late_command_ticks"),
            "command_age_max_ticks": run["result"].get("command_age_max_ticks"),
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
