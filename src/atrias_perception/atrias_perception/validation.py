"""The renderer-robust networks' ship rule, measured: mirror-averaged validation means on sod-6's
validation split (next stone wholly in view) and on each Blender training slice's last 400 pictures
(the ones the presets hold out, `extra_val`), for every weights file given, on the same pictures;
and, per decline measure (declining.py), what a limit at the 99th percentile on sod-6's split
declines and leaves on both. Beside them, outside the rule: sod-6's validation pictures whose next
stone is nearly cut (train.nearly_cut), their mean, and what the limit declines of them.

    python -m atrias_perception.validation --weights A.pt B.pt [--data data/sod] [--blender DIR ...]

The last line is one JSON object: per weights file, the sod-6 mean, each slice's mean, the mean of
the first two slices (the "old 800" the earlier rules used) and of every slice present [cm], and
`decline`: per measure the limit, the share declined and the max read on both sources."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from atrias_perception.declining import DECLINE_PERCENTILE, MEASURE_GAMMAS, measures_of, whole_validation
from atrias_perception.inference import WeightsError, downsample_images, load_weights, pose_inputs

BLENDER_SLICES = ("data/sod_blender_train", "data/sod_blender_train2", "data/sod_blender_train3",
                  "data/sod_blender_train4", "data/sod_blender_train5")
HELD_OUT = 400  # the presets' extra_val: a picture folder's last 400 validate (train.with_extra_folders)


def _sod_validation(data_dir: Path, downsample: int):
    """sod-6's validation pictures whose next stone is whole, and those whose next stone is nearly
    cut (the ones the cut-stone rounds train on, reported beside the rule's figures, not in them)."""
    from atrias_perception.dataset import SODataset
    from atrias_perception.train import nearly_cut

    data = SODataset(data_dir, downsample=downsample)
    images, labels = data.split("val")
    poses = data.poses("val")
    return tuple((images[keep], labels[keep], poses[keep]) for keep in (whole_validation(data), nearly_cut(data, "val")))


def _slice_validation(folder: Path, pose_count: int, downsample: int):
    from atrias_perception import image_folder

    images, labels, poses, _ = image_folder.load(folder, pose_inputs=pose_count)
    if len(labels) <= HELD_OUT:
        raise ValueError(f"{folder}: {len(labels)} pictures, no more than the {HELD_OUT} held out")
    cut = len(labels) - HELD_OUT
    return downsample_images(images[cut:], downsample), labels[cut:], None if poses is None else poses[cut:]


def _readings(model, images, labels, poses) -> dict:
    """|error| [cm] of the mirror-averaged reading and each decline measure [m] of every picture."""
    pred, _, measures = measures_of(model, images, poses)
    return {"error_cm": 100 * np.abs(pred - labels), "measures": measures}


def _declined(sod: dict, blender: list[dict], sod_nearly_cut: dict | None = None) -> dict:
    """Per measure: the limit at DECLINE_PERCENTILE on sod-6's whole split, and what it declines and
    leaves there, on the Blender slices and on sod-6's nearly cut pictures."""
    out = {}
    for measure in MEASURE_GAMMAS:
        limit = float(np.percentile(sod["measures"][measure], DECLINE_PERCENTILE))
        row = {"limit_cm": 100 * limit}
        sources = ([("sod6", [sod])] + ([("blender", blender)] if blender else [])
                   + ([("sod6_nearly_cut", [sod_nearly_cut])] if sod_nearly_cut else []))
        for name, parts in sources:
            error = np.concatenate([p["error_cm"] for p in parts])
            read = np.concatenate([p["measures"][measure] for p in parts]) <= limit
            row[f"{name}_pct_declined"] = float(100 * (1 - read.mean()))
            row[f"{name}_read_max_cm"] = float(error[read].max()) if read.any() else None
            row[f"{name}_read_above_5cm"] = int((error[read] > 5).sum())
        out[measure] = row
    return out


def compare(weights: list[Path], data_dir: Path, slices: list[Path]) -> dict:
    results, cache = {}, {}
    for path in weights:
        model, meta = load_weights(path)
        downsample = int(meta.get("downsample", 1))
        pose_count = pose_inputs(model)
        key = ("sod", downsample)
        if key not in cache:
            cache[key] = _sod_validation(data_dir, downsample)
        whole, cut = cache[key]
        sod = _readings(model, *whole)
        row = {"sod6_val_whole_cm": float(sod["error_cm"].mean()), "n_sod6": int(len(whole[1])),
               "sod6_val_whole_above_5cm": int((sod["error_cm"] > 5).sum()),
               "sod6_val_whole_max_cm": float(sod["error_cm"].max()), "n_sod6_nearly_cut": int(len(cut[1]))}
        sod_cut = _readings(model, *cut) if len(cut[1]) else None
        if sod_cut:  # labelled with the stone's centre, which the hidden sliver leaves nearly determined
            row["sod6_val_nearly_cut_cm"] = float(sod_cut["error_cm"].mean())
            row["sod6_val_nearly_cut_above_5cm"] = int((sod_cut["error_cm"] > 5).sum())
            row["sod6_val_nearly_cut_max_cm"] = float(sod_cut["error_cm"].max())
        per_slice = []
        for folder in slices:
            key = (str(folder), pose_count, downsample)
            if key not in cache:
                cache[key] = _slice_validation(folder, pose_count, downsample)
            per_slice.append(_readings(model, *cache[key]))
            row[f"{folder.name}_cm"] = float(per_slice[-1]["error_cm"].mean())
        if per_slice:  # each slice holds out the same count, so a plain average is the pooled mean
            means = [float(p["error_cm"].mean()) for p in per_slice]
            if [Path(f).name for f in slices[:2]] == [Path(f).name for f in BLENDER_SLICES[:2]]:
                row["blender_first_two_cm"] = float(np.mean(means[:2]))  # the earlier rules' "old 800"
            row["blender_all_cm"] = float(np.mean(means))
            every = np.concatenate([p["error_cm"] for p in per_slice])  # every picture, declined or not
            row["blender_above_5cm"], row["blender_max_cm"] = int((every > 5).sum()), float(every.max())
        row["decline"] = _declined(sod, per_slice, sod_cut)
        results[Path(path).stem] = row
        print(Path(path).stem, " ".join(f"{k} {v:.4f}" if isinstance(v, float) else f"{k} {v}"
                                        for k, v in row.items() if k.endswith(("_cm", "_5cm"))), flush=True)
        for measure, figures in row["decline"].items():
            print(f"  {measure}: " + ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
                                               for k, v in figures.items()), flush=True)
    return {"slices": [str(s) for s in slices], "held_out_per_slice": HELD_OUT, "weights": results}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--weights", type=Path, nargs="+", required=True)
    parser.add_argument("--data", type=Path, default=Path("data/sod"))
    parser.add_argument("--blender", type=Path, nargs="*", default=None,
                        help="Blender picture folders, each holding out its last 400 (default: those of "
                             "BLENDER_SLICES present; the JSON names the ones scored)")
    args = parser.parse_args(argv)
    slices = args.blender if args.blender is not None else [Path(s) for s in BLENDER_SLICES if Path(s).exists()]
    missing = [s for s in [args.data / "index.json", *slices] if not Path(s).exists()]
    if missing:
        print(f"missing: {', '.join(map(str, missing))} (make dataset, make dataset-blender-train...)", file=sys.stderr)
        return 2
    from atrias_perception.dataset import DatasetError

    try:
        print(json.dumps(compare(args.weights, args.data, slices)))
    except (WeightsError, DatasetError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
