"""`make fusion-study`: fusion rules compared on the same looks, without walking them.

Record: walks on the true step lengths (`--control truth`: the walk never reads the estimates, so
the pictures and their looks do not depend on any rule), each picture's own looks kept before any
fusion (`WalkSettings.record_looks`), with the true stones. Replay: every fusion kind of
`estimator.FUSION_KINDS`, the estimator's own classes, is fed those looks in order, and its
estimates are scored against the truth: how many are off by more than half their stone (a step
that misses it), by more than 4 cm, too uncertain to step on (sigma above the 4 cm limit), and
the mean error. Tuning seeds only (README, rule for defaults). Last line: JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from atrias_bringup.monte_carlo import NEXT_STONE_VIEWS, WalkSettings, run_sweep
from atrias_perception.estimator import FUSION_KINDS, MAX_USABLE_SIGMA_M, Estimate, fused_step, make_fusion


def record(seeds: list[int], steps: int, low: float, high: float, workers: int = 2, progress: bool = True,
           third_look: str = "") -> list[dict]:
    """Every picture's looks of truth-controlled walks, in walk order (each record with its seed)."""
    # the torso camera's looks alone: the fusions replayed here are of its pictures (no near camera)
    settings = WalkSettings(steps=steps, low=low, high=high, control="truth", fusion="none",
                            max_sigma_m=math.inf, record_looks=True, third_look=third_look, near_camera="off")
    results = run_sweep(seeds, settings, workers=workers, progress=progress)
    broken = [f"seed {r['seed']}: {r['reason']}" for r in results if r["state"] == "error"]
    if broken:
        raise RuntimeError("walks that could not be recorded: " + "; ".join(broken))
    return [{"seed": r["seed"], **look} for r in results for look in r["looks"]]


def replay(looks: list[dict], kind: str, max_sigma_m: float = MAX_USABLE_SIGMA_M) -> list[Estimate]:
    """What fusion `kind` makes of the recorded looks, one estimate per look (as estimate_step)."""
    out, fusion, seed = [], None, None
    for look in looks:
        if look["seed"] != seed:  # a walk of its own: a fresh fusion
            fusion, seed = make_fusion(kind), look["seed"]
        offset = look["camera_offset_m"]
        estimate = Estimate(look["camera_to_stone_m"], offset, look["camera_to_stone_m"] + offset, look["sigma_m"], 0.0,
                            look["valid"], look["status"], picture_saw_next_stone=look["valid"],
                            in_view_probability=look["in_view_probability"],
                            next_but_one_camera_to_stone_m=look["next_but_one_camera_to_stone_m"],
                            next_but_one_uncertainty_m=look["next_but_one_sigma_m"],
                            next_but_two_camera_to_stone_m=look.get("next_but_two_camera_to_stone_m", math.nan),
                            next_but_two_uncertainty_m=look.get("next_but_two_sigma_m", math.nan),
                            declined=bool(look.get("declined", False)))
        out.append(fused_step(fusion, look["step"], estimate, look["camera_x_m"], look["lowest_visible_m"], max_sigma_m))
    return out


def score(looks: list[dict], estimates: list[Estimate]) -> dict:
    errors = np.array([e.step_length_m - look["true_step_length_m"] if e.valid else math.nan
                       for look, e in zip(looks, estimates)])
    half = np.array([look["next_stone_length_m"] / 2 for look in looks])
    valid = np.isfinite(errors)
    figures = {"estimates": len(looks), "invalid": int((~valid).sum()),
               "off_the_stone": int((np.abs(errors[valid]) > half[valid]).sum()),
               "above_4cm": int((np.abs(errors[valid]) > 0.04).sum()),
               "mean_abs_error_m": float(np.abs(errors[valid]).mean()) if valid.any() else None}
    views = np.array([look["next_stone_view"] for look in looks])
    figures["off_the_stone_by_next_stone_view"] = {
        view: int((np.abs(errors[valid & (views == view)]) > half[valid & (views == view)]).sum()) for view in NEXT_STONE_VIEWS}
    return figures


def has_third_looks(looks: list[dict]) -> bool:
    return any(math.isfinite(look.get("next_but_two_camera_to_stone_m", math.nan)) for look in looks)


def without_third_looks(looks: list[dict]) -> list[dict]:
    return [{**look, "next_but_two_camera_to_stone_m": math.nan, "next_but_two_sigma_m": math.nan} for look in looks]


def study(looks: list[dict], kinds=FUSION_KINDS) -> dict:
    """Every kind on the looks; where they hold third looks, each kind with them ("<kind>+third")
    and without."""
    views = [look["next_stone_view"] for look in looks]
    thirds = has_third_looks(looks)
    plain = without_third_looks(looks) if thirds else looks
    fusions = {kind: score(looks, replay(plain, kind)) for kind in kinds}
    if thirds:
        fusions |= {f"{kind}+third": score(looks, replay(looks, kind)) for kind in kinds if kind.startswith("looks")}
    return {"pictures": len(looks), "next_stone_view": {view: views.count(view) for view in NEXT_STONE_VIEWS},
            "fusions": fusions}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[400, 401, 402, 403, 404])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--low", type=float, default=0.30)
    parser.add_argument("--high", type=float, default=0.90)
    parser.add_argument("--kinds", nargs="+", choices=FUSION_KINDS, default=list(FUSION_KINDS))
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--looks", type=Path, help="the recorded looks (JSON): read if it exists, else recorded there")
    parser.add_argument("--third-look", default="", help="record with this third-look network too "
                        "(make train PRESET=third_look_walk): each LookFusion kind is scored with and without it")
    parser.add_argument("--no-progress", dest="progress", action="store_false")
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error(f"--steps must be at least 1, got {args.steps}")
    if not args.low < args.high:
        parser.error(f"--low ({args.low}) must be below --high ({args.high})")
    if args.looks is not None and args.looks.exists():
        looks = json.loads(args.looks.read_text())
        if args.third_look and not has_third_looks(looks):
            parser.error(f"--third-look: {args.looks} was recorded without a third look (record anew elsewhere)")
    else:
        looks = record(args.seeds, args.steps, args.low, args.high, args.workers, args.progress, args.third_look)
        if args.looks is not None:
            args.looks.parent.mkdir(parents=True, exist_ok=True)
            args.looks.write_text(json.dumps(looks))
    figures = {"seeds": sorted({look["seed"] for look in looks}), "range_m": [args.low, args.high],
               **study(looks, args.kinds)}
    for kind, f in figures["fusions"].items():
        print(f"{kind:28s} off the stone {f['off_the_stone']:4d}  above 4 cm {f['above_4cm']:4d}  "
              f"invalid {f['invalid']:4d}  mean {100 * (f['mean_abs_error_m'] or math.nan):.3f} cm")
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
