"""The renderer-robust network's ship rule, its steps on pictures: a candidate beside the network it
would replace, on the same pictures, with the verdict of both paths of the rule written in
docs/perception.md ("The rule `coord_pitch_more18` ships by", session 37). The walks come after;
this says whether they are due and by which path.

    python -m atrias_perception.ship_check --candidate C.pt [--baseline B.pt] [--data data/sod]
        [--held-out data/sod_held_out] [--blender-test data/sod_blender_test]

The candidate is judged by the rule's numbers as written (RULE_BASELINE, coord_pitch_more7's figures);
the baseline is measured on the same pictures and reported beside them, with whether it still gives
them. Path A (session 33's rule): both validation means (sod-6's whole pictures, the five Blender
slices' held-out 2,000; validation.py) below the rule's, and fewer pictures above 5 cm. Path B
(session 37), only where A fails on its means alone: both means within three quarters of the issue's
targets, no more pictures above 5 cm; on each test set (sod-6 test, the held-out textures, the Blender
test split; stone_contrast.py) the every-picture maximum below the rule's, at most BOUNDARY_MISREADS
pictures more than 10 cm off at the in-view boundary over the three and no more away from it than the
rule's; and the maxima of what it reads on sod-6 and Blender at most READ_MAX_CM. A network without a
decline limit is calibrated first (`make calibrate-decline`). The last line is one JSON object."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from atrias_perception.inference import MIX_WEIGHTS, WeightsError

TARGET_MEAN_CM = {"sod6": 1.0, "blender": 1.5}  # the mean targets (MuJoCo, Blender)
MEAN_SHARE = 0.75  # path B: the means within three quarters of them
BOUNDARY_MISREADS = 2  # path B: at most this many pictures > 10 cm off at the boundary, over the three sets
READ_MAX_CM = 10.0  # path B: the max target, on what the candidate reads (sod-6 and Blender)
TEST_SETS = ("sod6_test", "held_out", "blender_test")
# The rule's numbers as written: coord_pitch_more7's figures of sessions 32-34. The candidate is judged
# by these; the baseline measured now is reported beside them (`baseline_as_written`), since a
# baseline measured otherwise would move the rule without a word.
RULE_BASELINE = {"weights": "coord_pitch_more7_cnn_112x75.pt", "sod6_cm": 0.534, "blender_cm": 0.857,
                 "above_5cm": 41, "misread_away": 13,
                 "every_max_cm": {"sod6_test": 48.9, "held_out": 25.6, "blender_test": 22.8}}


def _test_set_figures(result: dict) -> dict:
    """From a stone_contrast study: the every-picture and read maxima [cm], and the pictures more
    than 10 cm off at the in-view boundary and away from it."""
    cells = result["by_boundary"].values()
    every = [c["every"]["max_cm"] for c in cells if c["every"]["max_cm"] is not None]
    read = [c["read"]["max_cm"] for c in cells if c["read"]["max_cm"] is not None]
    at_boundary = int(result["misreads"]["at_boundary"])
    return {"pictures": int(result["pictures"]), "every_max_cm": max(every), "read_max_cm": max(read) if read else None,
            "misread_at_boundary": at_boundary, "misread_away": int(result["misreads"]["n"]) - at_boundary}


def _validation_figures(row: dict) -> dict:
    if "blender_all_cm" not in row:
        raise ValueError("the rule needs the Blender slices' held-out pictures: make dataset-blender-train ... "
                         "dataset-blender-train5")
    return {"sod6_cm": row["sod6_val_whole_cm"], "blender_cm": row["blender_all_cm"],
            "above_5cm": row["sod6_val_whole_above_5cm"] + row["blender_above_5cm"]}


def verdict(candidate: dict, rule: dict = RULE_BASELINE) -> dict:
    """Both paths' verdicts for a candidate's figures (`figures()`), against the rule's numbers."""
    cand = candidate["validation"]
    means_below = cand["sod6_cm"] < rule["sod6_cm"] and cand["blender_cm"] < rule["blender_cm"]
    count_below = cand["above_5cm"] < rule["above_5cm"]
    path_a = means_below and count_below
    checks = {
        "means_within_targets": (cand["sod6_cm"] <= MEAN_SHARE * TARGET_MEAN_CM["sod6"]
                                 and cand["blender_cm"] <= MEAN_SHARE * TARGET_MEAN_CM["blender"]),
        "above_5cm_no_more": cand["above_5cm"] <= rule["above_5cm"],
        "every_max_below": all(candidate[s]["every_max_cm"] < rule["every_max_cm"][s] for s in TEST_SETS),
        "boundary_misreads": sum(candidate[s]["misread_at_boundary"] for s in TEST_SETS) <= BOUNDARY_MISREADS,
        "away_misreads_no_more": sum(candidate[s]["misread_away"] for s in TEST_SETS) <= rule["misread_away"],
        "read_max": all(candidate[s]["read_max_cm"] is not None and candidate[s]["read_max_cm"] <= READ_MAX_CM
                        for s in ("sod6_test", "blender_test")),
    }
    path_b_applies = count_below and not means_below  # A fails on its means alone
    path_b = path_b_applies and all(checks.values())
    return {"path_a": path_a, "path_a_means_below": means_below, "path_a_count_below": count_below,
            "path_b_applies": path_b_applies, "path_b": path_b, "path_b_checks": checks,
            "walks_due": "path A" if path_a else "path B" if path_b else None}


def as_written(baseline: dict, rule: dict = RULE_BASELINE) -> dict:
    """Whether the baseline measured now gives the rule's numbers (to their rounding): where it does
    not, the pictures or the network differ from those the rule was written on."""
    base = baseline["validation"]
    return {"weights": baseline["weights"] == rule["weights"],
            "means": round(base["sod6_cm"], 3) == rule["sod6_cm"] and round(base["blender_cm"], 3) == rule["blender_cm"],
            "above_5cm": base["above_5cm"] == rule["above_5cm"],
            "misread_away": sum(baseline[s]["misread_away"] for s in TEST_SETS) == rule["misread_away"],
            "every_max": all(round(baseline[s]["every_max_cm"], 1) == rule["every_max_cm"][s] for s in TEST_SETS)}


def figures(weights: Path, validation_row: dict, data_dir: Path, held_out_dir: Path, blender_test_dir: Path) -> dict:
    from atrias_perception import declining, stone_contrast

    limit_m, measure = declining.load_decline(weights)
    out = {"weights": Path(weights).name, "decline_limit_cm": 100 * limit_m, "decline_measure": measure,
           "validation": _validation_figures(validation_row),
           # beside the rule, not in it: sod-6's nearly cut validation pictures, and what the limit declines of them
           "nearly_cut": {"n": validation_row["n_sod6_nearly_cut"],
                          **{k: v for k, v in validation_row.items() if k.startswith("sod6_val_nearly_cut")},
                          **{k: v for k, v in validation_row["decline"][measure].items() if k.startswith("sod6_nearly_cut")}}}
    out["sod6_test"] = _test_set_figures(stone_contrast.study(data_dir, weights, progress=False))
    out["held_out"] = _test_set_figures(stone_contrast.study(held_out_dir, weights, progress=False))
    out["blender_test"] = _test_set_figures(stone_contrast.folder_study(blender_test_dir, weights))
    return out


def check(candidate: Path, baseline: Path, data_dir: Path, held_out_dir: Path, blender_test_dir: Path,
          slices: list[Path]) -> dict:
    from atrias_perception import declining, validation
    from atrias_perception.validation import BLENDER_SLICES

    for weights in (candidate, baseline):
        if not Path(weights).exists():
            raise FileNotFoundError(f"{weights} not found")
    if Path(candidate).stem == Path(baseline).stem:  # validate-mix keys its figures by the file's name
        raise ValueError(f"the candidate and the baseline need files of different names, not {Path(candidate).name} twice")
    for weights in (candidate, baseline):
        decline = declining.load_decline(weights)
        if decline is None:
            print(f"{Path(weights).name}: no decline limit, calibrating it (as make calibrate-decline)", flush=True)
            declining.calibrate(weights, data_dir)
        elif decline[1] != declining.DEFAULT_MEASURE:
            raise ValueError(f"{Path(weights).name}'s decline limit is on the {decline[1]!r} measure; the rule reads "
                             f"its own limit on the default one: make calibrate-decline WEIGHTS={weights}")
    rows = validation.compare([baseline, candidate], data_dir, slices)["weights"]
    result = {name: figures(weights, rows[Path(weights).stem], data_dir, held_out_dir, blender_test_dir)
              for name, weights in (("baseline", baseline), ("candidate", candidate))}
    result["verdict"] = verdict(result["candidate"])
    # the rule's 41 and its Blender mean are of the five slices' held-out 2,000: other slices, no verdict
    result["verdict"]["on_the_rules_slices"] = [Path(s).name for s in slices] == [Path(s).name for s in BLENDER_SLICES]
    if not result["verdict"]["on_the_rules_slices"]:
        result["verdict"]["walks_due"] = None
    result["baseline_as_written"] = as_written(result["baseline"])
    result["rule"] = RULE_BASELINE
    result["slices"] = [str(s) for s in slices]
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--candidate", type=Path, required=True)
    parser.add_argument("--baseline", type=Path, default=MIX_WEIGHTS, help="the network it would replace")
    parser.add_argument("--data", type=Path, default=Path("data/sod"))
    parser.add_argument("--held-out", type=Path, default=Path("data/sod_held_out"))
    parser.add_argument("--blender-test", type=Path, default=Path("data/sod_blender_test"))
    parser.add_argument("--blender", type=Path, nargs="*", default=None,
                        help="the Blender slices whose held-out pictures validate (default: validation.BLENDER_SLICES)")
    args = parser.parse_args(argv)
    from atrias_perception.validation import BLENDER_SLICES

    slices = args.blender if args.blender is not None else [Path(s) for s in BLENDER_SLICES]
    needed = {args.data / "index.json": "make dataset", args.held_out / "index.json": "make dataset-held-out",
              args.blender_test / "index.json": "make dataset-blender",
              # index.json is written last: a slice still rendering has none
              **{Path(s) / "index.json": "make dataset-blender-train ... dataset-blender-train5" for s in slices}}
    missing = [f"{path} ({how})" for path, how in needed.items() if not Path(path).exists()]
    if missing:
        print(f"missing: {', '.join(missing)}", file=sys.stderr)
        return 2
    from atrias_perception.dataset import DatasetError
    from atrias_perception.image_folder import ImageFolderError

    try:
        result = check(args.candidate, args.baseline, args.data, args.held_out, args.blender_test, slices)
    except (WeightsError, DatasetError, ImageFolderError, ValueError, OSError) as error:  # OSError: a limit unwritable
        print(f"error: {error}", file=sys.stderr)
        return 2
    for name in ("baseline", "candidate"):
        row = result[name]
        print(f"{name} {row['weights']}: validation {row['validation']}")
        for test_set in TEST_SETS:
            print(f"  {test_set}: {row[test_set]}")
    print(f"verdict: {result['verdict']}")
    print(f"the baseline measured now against the rule's numbers: {result['baseline_as_written']}")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
