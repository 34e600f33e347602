"""When a network says it cannot see: a limit on the spread of its looks (image and mirror, and
since session 29 the same picture under two bent exposures), fixed on a validation split, above
which a reading is declined rather than used.

The limit belongs to one weights file: `make calibrate-decline` measures it and writes it beside
the weights as `<stem>.decline.json`, with the weights' checksum so that a retrained file never
inherits a stale limit. Table II then comes twice: on every picture (the paper's figure) and on
the pictures read, with the share declined (evaluate.py)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from atrias_perception.inference import (
    MIX_WEIGHTS,
    WeightsError,
    bent_looks,
    downsample_images,
    load_weights,
    mirror_mixture_sigma,
    rms_sigma,
)

# Decline the widest 1 % of validation readings: fixed before any test figure of it (docs/choices.md).
DECLINE_PERCENTILE = 99.0
DECLINE_FORMAT = "atrias-decline-limit-1"
# What the limit is on, by the name a limit file records: the mirror mixture sigma (session 28), or
# that and the exposure shift (the largest move of the mirror-averaged reading
# under the bent exposures, inference.bent_looks) added in quadrature (session 29: on
# validation it flagged the Blender pictures read confidently wrong that image and mirror agree on)
MIRROR = "mirror mixture sigma"
MIRROR_AND_EXPOSURE = "mirror mixture and exposure shift"
MEASURE_GAMMAS = {MIRROR: (), MIRROR_AND_EXPOSURE: (0.7, 1.4)}
DEFAULT_MEASURE = MIRROR_AND_EXPOSURE
# the command line's short names for them
MEASURE_NAMES = {"mirror": MIRROR, "mirror+exposure": MIRROR_AND_EXPOSURE}


def limit_path(weights: Path) -> Path:
    return Path(weights).with_name(Path(weights).stem + ".decline.json")


def _weights_checksum(weights: Path) -> str:
    """The checksum the weights file itself carries (the .pt, not its JSON sidecar, which may lag it)."""
    import torch

    try:
        payload = torch.load(Path(weights), map_location="cpu", weights_only=True)
        return str(payload["state_dict_sha256"])
    except Exception as error:  # torch raises several types for a missing, corrupt or foreign file
        raise WeightsError(f"{weights}: no weights file with a checksum to tie a limit to ({error})") from error


def load_decline(weights: Path) -> tuple[float, str] | None:
    """(the weights' decline limit [m], the measure it is on), or None where none was measured.
    A limit measured on other weights (the file was retrained since) is an error, not a silent figure."""
    path = limit_path(weights)
    if not path.exists():
        return None
    try:
        record = json.loads(path.read_text())
        measured_on, limit = record["state_dict_sha256"], float(record["limit_sigma_m"])
        measure = record.get("measure", MIRROR)  # session 28's files name the mirror measure; older ones none
        gammas = tuple(float(g) for g in record.get("exposure_gammas", ()))
    except (ValueError, KeyError, TypeError, AttributeError) as error:
        raise WeightsError(f"{path} is not a decline limit ({error}): rerun `make calibrate-decline`") from error
    if record.get("format") != DECLINE_FORMAT:
        raise WeightsError(f"{path} is not an {DECLINE_FORMAT} file")
    if not isinstance(measure, str) or measure not in MEASURE_GAMMAS:
        raise WeightsError(f"{path}: unknown measure {measure!r} (known: {', '.join(MEASURE_GAMMAS)})")
    if gammas != MEASURE_GAMMAS[measure]:  # the limit holds for the looks it was measured on only
        raise WeightsError(f"{path} was measured with exposure gammas {list(gammas)}, this code bends "
                           f"{list(MEASURE_GAMMAS[measure])}: rerun `make calibrate-decline`")
    if measured_on != _weights_checksum(weights):
        raise WeightsError(f"{path} was measured on other weights than {weights}: rerun `make calibrate-decline`")
    return limit, measure


def load_limit(weights: Path) -> float | None:
    """The weights' decline limit [m] alone (load_decline), or None."""
    decline = load_decline(weights)
    return None if decline is None else decline[0]


def measures_of(model, images: np.ndarray, poses: np.ndarray | None, bf16: bool = False,
                measures: tuple[str, ...] = tuple(MEASURE_GAMMAS)):
    """(mirror-averaged prediction, its sigma as inference.predict gives it, {measure: spread}) [m] of
    pictures at the network's size: one batch of looks (image, mirror, each gamma's) serves every measure asked."""
    gammas = sorted({g for measure in measures for g in MEASURE_GAMMAS[measure]})
    means, sigmas = bent_looks(model, images, tuple(gammas), bf16=bf16, poses=poses)
    if sigmas is None:
        raise WeightsError("this network predicts no sigma: it cannot say when it cannot see")
    first, mirrored = means[0], means[1]
    pred = (first + mirrored) / 2
    mirror = mirror_mixture_sigma(first, mirrored, sigmas[0], sigmas[1])
    # a reading that moves under a plain change of exposure was not of the stone's geometry
    shifts = {g: np.abs((means[2 + 2 * k] + means[3 + 2 * k]) / 2 - pred) for k, g in enumerate(gammas)}
    spreads = {}
    for measure in measures:
        shift = np.max([shifts[g] for g in MEASURE_GAMMAS[measure]], axis=0) if MEASURE_GAMMAS[measure] else 0.0
        spreads[measure] = np.hypot(mirror, shift)
    return pred, rms_sigma(sigmas[0], sigmas[1]), spreads


def spread_of(model, images: np.ndarray, poses: np.ndarray | None, measure: str, bf16: bool = False):
    """(mirror-averaged prediction, its sigma as inference.predict gives it, the decline measure) [m]
    of pictures at the network's size. bf16 reads them in bfloat16 against a limit measured in float32:
    for training hosts only, as inference.predict says."""
    pred, sigma, spreads = measures_of(model, images, poses, bf16, (measure,))
    return pred, sigma, spreads[measure]


def readings(model, images: np.ndarray, poses: np.ndarray | None, downsample: int, measure: str):
    """(mirror-averaged prediction, its sigma as inference.predict gives it, the decline measure) [m]
    of full-size pictures (downsample: the network's, from its metadata)."""
    return spread_of(model, downsample_images(images, downsample), poses, measure)


def whole_validation(data) -> np.ndarray:
    """Which of a dataset's validation pictures have their next stone wholly in view (Table II's subset)."""
    scenes = data.scenes[data.split_slices["val"]]
    return np.array([scene.get("visibility", "whole") == "whole" for scene in scenes])


def read_table(pred: np.ndarray, spread: np.ndarray, true: np.ndarray, limit_m: float,
               measure: str | None = None) -> dict:
    """Table II on the pictures whose spread is within the limit, and the share declined."""
    from atrias_perception.train import error_table  # not at the top: the estimator node loads no training code

    read = spread <= limit_m
    table = {"limit_sigma_cm": 100 * limit_m, "measure": measure, "pictures": int(len(read)),
             "pct_declined": float(100 * (1 - read.mean())) if len(read) else 0.0}
    if read.any():
        table.update(error_table(pred[read], true[read]))
    else:  # nothing read: no figure to give
        table.update({"n": 0, "mean_cm": None, "std_cm": None, "pct_above_5cm": None, "max_cm": None,
                      "signed_mean_cm": None})
    return table


def calibrate(weights: Path, data_dir: Path, percentile: float = DECLINE_PERCENTILE,
              measure: str = DEFAULT_MEASURE) -> dict:
    """The limit: `percentile` of the decline measure on the validation split's pictures whose
    next stone is wholly in view (the pictures Table II is of)."""
    if measure not in MEASURE_GAMMAS:
        raise ValueError(f"unknown measure {measure!r} (known: {', '.join(MEASURE_GAMMAS)})")
    from atrias_perception.dataset import SODataset
    from atrias_perception.train import error_table

    model, meta = load_weights(weights)
    data = SODataset(data_dir, downsample=int(meta.get("downsample", 1)))
    images, labels = data.split("val")
    whole = whole_validation(data)
    if not whole.any():
        raise ValueError(f"{data_dir}'s validation split has no picture with its next stone wholly in view")
    # the dataset is already downsampled as it loaded
    pred, _, spread = readings(model, images[whole], data.poses("val")[whole], 1, measure)  # loaded downsampled
    limit = float(np.percentile(spread, percentile))
    record = {"format": DECLINE_FORMAT, "weights": Path(weights).name, "state_dict_sha256": _weights_checksum(weights),
              "limit_sigma_m": limit, "percentile": percentile, "measure": measure,
              "exposure_gammas": list(MEASURE_GAMMAS[measure]),
              "dataset": str(data_dir), "dataset_version": data.index.get("version"), "split": "val",
              "subset": "next stone wholly in view", "n": int(whole.sum()),
              "validation_all": error_table(pred, labels[whole]),
              "validation_read": read_table(pred, spread, labels[whole], limit, measure)}
    limit_path(weights).write_text(json.dumps(record, indent=1) + "\n")
    return record


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--weights", type=Path, default=MIX_WEIGHTS)
    parser.add_argument("--data", type=Path, default=Path("data/sod"))
    parser.add_argument("--percentile", type=float, default=DECLINE_PERCENTILE)
    parser.add_argument("--measure", choices=sorted(MEASURE_NAMES), default="mirror+exposure",
                        help="what the limit is on: the image/mirror mixture alone, or with the exposure "
                             "shift added (default: %(default)s)")
    args = parser.parse_args(argv)
    if not 0 < args.percentile <= 100:
        print(f"error: --percentile must be in (0, 100], got {args.percentile}", file=sys.stderr)
        return 2
    from atrias_perception.dataset import DatasetError

    try:
        record = calibrate(args.weights, args.data, args.percentile, MEASURE_NAMES[args.measure])
    except (WeightsError, DatasetError, ValueError, FileNotFoundError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    read = record["validation_read"]
    print(f"{record['weights']}: decline above {100 * record['limit_sigma_m']:.2f} cm (the {args.percentile:g}th "
          f"percentile of {record['n']} validation pictures); validation max {record['validation_all']['max_cm']:.2f} cm, "
          f"on the pictures read {read['max_cm']:.2f} cm; written to {limit_path(args.weights)}")
    print(json.dumps({k: record[k] for k in ("weights", "limit_sigma_m", "measure", "percentile", "n", "validation_all",
                                             "validation_read")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
