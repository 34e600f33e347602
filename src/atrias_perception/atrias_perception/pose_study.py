"""`make pose-study`: where a network's error on a test split comes from, by what the picture's
scene record knows and the network may not (the camera's pitch, its lateral offset, forward and
up offsets, the distance itself).

For each quantity: the correlation with the signed error, the slope of a straight-line fit, the
mean |error| left once that line is taken away, and the mean |error| and signed mean in five
quantile bins; and the tail's share of the mean (the pictures above 5 cm). What found the
pitch: `coord_mix5` (forward and up beside the image, no pitch) read +-2 cm at the +-2 deg ends
of the torso pitch jitter. The last line is JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from atrias_perception.dataset import DatasetError, SODataset
from atrias_perception.inference import MIX_WEIGHTS, PREVIOUS_MIX_WEIGHTS, WeightsError, downsample_images, load_weights, predict

CM = 100.0
TAIL_CM = 5.0  # Table II's "above 5 cm"


def quantities(data: SODataset, split: str, keep: np.ndarray) -> dict[str, np.ndarray]:
    s = data.split_slices[split]
    offsets = data.camera_offsets[s][keep]
    return {"pitch_jitter_deg": np.degrees(data.camera_pitches[s][keep]) - np.degrees(np.median(data.camera_pitches[s])),
            "camera_lateral_m": offsets[:, 1], "camera_forward_m": offsets[:, 0], "camera_up_m": offsets[:, 2],
            "camera_to_stone_m": data.labels[s][keep]}


def study(data: SODataset, weights: Path, split: str = "test") -> dict:
    model, meta = load_weights(weights)
    images, labels = data.split(split)
    whole = np.array([sc.get("visibility", "whole") == "whole" for sc in data.scenes[data.split_slices[split]]])
    pred, _ = predict(model, downsample_images(images[whole], int(meta.get("downsample", 1))), mirror_average=True,
                      poses=data.poses(split)[whole])
    error = (pred - labels[whole]) * CM
    if len(error) < 3:
        raise DatasetError(f"{data.directory}: {len(error)} {split} pictures with the next stone whole, too few to fit a line")
    magnitude = np.abs(error)
    tail = magnitude > TAIL_CM
    out = {"weights": Path(weights).name, "n": int(whole.sum()), "mean_cm": float(magnitude.mean()),
           "signed_mean_cm": float(error.mean()),
           # the few misreads against the many small errors: how much of the mean the tail holds
           "tail": {"above_cm": TAIL_CM, "n": int(tail.sum()), "share_of_mean": float(magnitude[tail].sum() / magnitude.sum()),
                    "mean_cm_of_the_rest": float(magnitude[~tail].mean()) if (~tail).any() else None},
           "by": {}}
    for name, x in quantities(data, split, whole).items():
        slope, intercept = np.polyfit(x, error, 1)
        edges = np.quantile(x, np.linspace(0, 1, 6))
        bins = []
        for low, high in zip(edges[:-1], edges[1:]):
            inside = (x >= low) & (x <= high)
            empty = not inside.any()  # a tiny split's quantiles can repeat
            bins.append({"from": float(low), "to": float(high), "n": int(inside.sum()),
                         "mean_cm": None if empty else float(np.abs(error[inside]).mean()),
                         "signed_mean_cm": None if empty else float(error[inside].mean())})
        out["by"][name] = {"correlation": float(np.corrcoef(x, error)[0, 1]), "slope_cm_per_unit": float(slope),
                           "mean_cm_without_the_line": float(np.abs(error - (slope * x + intercept)).mean()), "bins": bins}
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=Path("data/sod"))
    parser.add_argument("--weights", type=Path, nargs="+", default=[PREVIOUS_MIX_WEIGHTS, MIX_WEIGHTS])
    args = parser.parse_args(argv)
    try:
        data = SODataset(args.data)
        results = [study(data, w) for w in args.weights]
    except (DatasetError, WeightsError, FileNotFoundError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    for result in results:
        print(f"{result['weights']} on {result['n']} test pictures of {args.data} (next stone whole): mean |error| "
              f"{result['mean_cm']:.3f} cm, signed {result['signed_mean_cm']:+.3f}")
        tail = result["tail"]
        rest = "-" if tail["mean_cm_of_the_rest"] is None else f"{tail['mean_cm_of_the_rest']:.3f} cm"
        print(f"  {tail['n']} pictures above {tail['above_cm']:g} cm hold {100 * tail['share_of_mean']:.1f} % of the mean; "
              f"the rest read {rest}")
        for name, by in result["by"].items():
            bins = ", ".join("-" if b["n"] == 0 else f"{b['signed_mean_cm']:+.2f}" for b in by["bins"])
            print(f"  {name:18s} correlation {by['correlation']:+.3f}, slope {by['slope_cm_per_unit']:+.3f} cm per unit, "
                  f"{by['mean_cm_without_the_line']:.3f} cm without the line; signed mean by quintile {bins}")
    print(json.dumps({"pose_study": results}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
