"""`make eval-cnn`: the paper's Table II on the 6,000 test images (those whose next stone is wholly in
view; the cut ones apart), on each test set given, and its figures
(predicted vs true, error histogram, best-8 and worst-8 images annotated with the true (red) and
predicted (blue) step lines and the foot placement point (yellow)). Last line: JSON."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from atrias_perception.dataset import SODataset
from atrias_perception.declining import load_decline, load_limit, read_table, readings
from atrias_perception.estimator import (
    BASELINE_WEIGHTS,
    MAX_USABLE_SIGMA_M,
    SECOND_LOOK_WEIGHTS,
    SEEING_WEIGHTS,
    load_weights,
)
from atrias_perception.image_folder import ImageFolderError
from atrias_perception.inference import (
    MIX_WEIGHTS,
    PAPER_FULL_WEIGHTS,
    PAPER_SOD6_WEIGHTS,
    POSE_WEIGHTS,
    PREVIOUS_MIX_WEIGHTS,
    PREVIOUS_SECOND_LOOK_WEIGHTS,
    PREVIOUS_SEEING_WEIGHTS,
    PREVIOUS_WEIGHTS,
    SEEING_TRUNK_WEIGHTS,
    WALK_WEIGHTS,
    WeightsError,
    downsample_images,
    predict,
)
from atrias_perception.train import error_table


def _project(point, camera_pos, pitch_down, fy, cx, cy):
    """Pixel of a world point for the dataset camera (looking +x, pitched down, no roll)."""
    d = np.asarray(point) - np.asarray(camera_pos)
    # camera frame: x right (-y world), y up, looking along the pitched +x axis
    c, s = math.cos(pitch_down), math.sin(pitch_down)
    forward = d[0] * c - d[2] * s
    up = d[0] * s + d[2] * c
    right = -d[1]
    if forward <= 1e-6:
        return None
    return cx + fy * right / forward, cy - fy * up / forward


def annotate(image, scene, predicted_label, mount):
    import cv2

    from atrias_sim.camera import intrinsics

    k = intrinsics(mount)
    out = cv2.cvtColor(image, cv2.COLOR_RGB2BGR).copy()
    cam = scene["camera"]
    pitch = mount.pitch_down + scene["pitch_jitter"]
    top = scene["stones"][2]["height"]
    for x, colour in ((cam[0] + scene["label"], (0, 0, 255)), (cam[0] + predicted_label, (255, 0, 0))):
        a = _project((x, cam[1] - 1.0, top), cam, pitch, k.fy, k.cx, k.cy)
        b = _project((x, cam[1] + 1.0, top), cam, pitch, k.fy, k.cx, k.cy)
        if a and b:
            cv2.line(out, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), colour, 1)
    foot = _project((cam[0] + predicted_label, scene["stones"][2]["y"], top), cam, pitch, k.fy, k.cx, k.cy)
    if foot and 0 <= foot[0] < out.shape[1]:
        cv2.circle(out, (int(foot[0]), int(foot[1])), 3, (0, 255, 255), -1)
    return out


def figures(out_dir: Path, pred, true, images, scenes, mount):
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    err_cm = (pred - true) * 100
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ax[0].scatter(true * 100, pred * 100, s=2, alpha=0.4)
    lim = [min(true.min(), pred.min()) * 100, max(true.max(), pred.max()) * 100]
    ax[0].plot(lim, lim, "k--", lw=1)
    ax[0].set(xlabel="true camera-to-stone distance [cm]", ylabel="predicted [cm]", title="Predicted vs true")
    ax[1].hist(err_cm, bins=80)
    ax[1].set(xlabel="prediction error [cm]", ylabel="images", title="Prediction error histogram")
    fig.tight_layout()
    fig.savefig(out_dir / "pred_vs_true_and_histogram.png", dpi=120)
    plt.close(fig)
    order = np.argsort(np.abs(err_cm))
    for name, picks in (("best8", order[:8]), ("worst8", order[-8:][::-1])):
        tiles = []
        for i in picks:
            tile = annotate(images[i], scenes[i], float(pred[i]), mount)
            cv2.putText(tile, f"{err_cm[i]:+.2f} cm", (3, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1)
            tiles.append(tile)
        cv2.imwrite(str(out_dir / f"{name}.png"), np.hstack(tiles))


def calibration(pred, sigma, true) -> dict:
    """How honest the predicted uncertainty is: RMS of error/sigma (1 if calibrated) and the
    share of errors inside 1 and 2 sigma (68 / 95 % for a Gaussian)."""
    z = np.abs(pred - true) / sigma
    return {"sigma_median_cm": float(np.median(sigma) * 100), "z_rms": float(np.sqrt(np.mean(z ** 2))),
            "pct_within_1_sigma": float(100 * np.mean(z <= 1)), "pct_within_2_sigma": float(100 * np.mean(z <= 2))}


def test_scenes(data: SODataset, directory: Path) -> list[dict]:
    scenes = []
    start = data.split_slices["test"].start
    for shard in data.index["shards"]:
        if shard["start"] + shard["count"] <= start:
            continue
        meta_shard = json.loads((directory / shard["file"]).with_suffix(".json").read_text())
        scenes += meta_shard["scenes"][max(0, start - shard["start"]):]
    return scenes


def _visibility(data: SODataset, scenes: list[dict]) -> np.ndarray:
    # sod-4 and older kept only wholly visible next stones
    return np.array([scene.get("visibility", "whole") for scene in scenes])


def print_read(read: dict, indent: str = " " * 42):
    """One line: the share declined and Table II on the pictures read (under a model's row by default)."""
    if not read["n"]:
        print(f"{indent}declined all {read['pictures']} (spread above {read['limit_sigma_cm']:.2f} cm)", flush=True)
        return
    print(f"{indent}declined {read['pct_declined']:.2f} % (spread above {read['limit_sigma_cm']:.2f} cm); read: mean "
          f"{read['mean_cm']:.3f} cm, std {read['std_cm']:.3f} cm, {read['pct_above_5cm']:.3f} % above 5 cm, "
          f"max {read['max_cm']:.2f} cm ({read['n']})", flush=True)


def _predictions_and_spread(model, meta: dict, weights: Path, images: np.ndarray, mirror: bool, poses):
    """(prediction, sigma, decline measure [m], (decline limit [m], measure name)): the last two None
    unless the weights carry a decline limit and the mirror is taken (every measure starts from it)."""
    decline = load_decline(weights) if mirror else None
    if decline is None:
        pred, sigma = predict(model, downsample_images(images, int(meta.get("downsample", 1))), mirror_average=mirror,
                              poses=poses)
        return pred, sigma, None, None
    return (*readings(model, images, poses, int(meta.get("downsample", 1)), decline[1]), decline)


def score_test_set(data_dir: Path, runs, figures_dir: Path | None, mount) -> dict:
    """Table II per model on one dataset's test split: on the images whose next stone is wholly in
    view (the paper's table), and apart on those whose stone is cut by the picture's edge."""
    data = SODataset(data_dir)
    images, labels = data.split("test")
    scenes = test_scenes(data, data_dir)
    visibility = _visibility(data, scenes)
    out = {"dataset": str(data_dir), "dataset_version": data.index["version"], "preset": data.index.get("preset"),
           "images": int(len(labels)), "models": {}}
    for weights, mirror in runs:
        model, meta = load_weights(weights)
        pred, sigma, spread, decline = _predictions_and_spread(model, meta, weights, images, mirror, data.poses("test"))
        name = Path(weights).stem + (" + mirror average" if mirror else "")
        row = {"weights": str(weights), "mirror_average": mirror, "trained_on": meta.get("dataset_version")}
        for subset in ("whole", "cut"):
            keep = visibility == subset
            if not keep.any():
                continue
            row[subset] = error_table(pred[keep], labels[keep])
            if sigma is not None:
                row[subset]["uncertainty"] = calibration(pred[keep], sigma[keep], labels[keep])
            if decline is not None:
                row[subset]["read"] = read_table(pred[keep], spread[keep], labels[keep], *decline)
            print(f"  {name:40s} {subset:5s} mean |error| {row[subset]['mean_cm']:.3f} cm, std {row[subset]['std_cm']:.3f} cm, "
                  f"{row[subset]['pct_above_5cm']:.3f} % above 5 cm, max {row[subset]['max_cm']:.2f} cm "
                  f"({row[subset]['n']} images)", flush=True)
            if decline is not None:
                print_read(row[subset]["read"])
        if figures_dir is not None:
            keep = np.flatnonzero(visibility == "whole")
            figures(figures_dir / name.replace(" + ", "_").replace(" ", "_"), pred[keep], labels[keep], images[keep],
                    [scenes[i] for i in keep], mount)
        out["models"][name] = row
    return out


TABLE_KEYS = ("n", "mean_cm", "std_cm", "pct_above_5cm", "max_cm", "signed_mean_cm")


def score_image_folder(directory: Path, weights: Path = WALK_WEIGHTS, mirror_average: bool = True) -> dict:
    """Table II of one network on a folder of labelled pictures (image_folder's format)."""
    from atrias_perception import image_folder
    from atrias_perception.inference import pose_inputs

    model, meta = load_weights(weights)
    images, labels, poses, _ = image_folder.load(directory, pose_inputs=pose_inputs(model))
    pred, sigma, spread, decline = _predictions_and_spread(model, meta, weights, images, mirror_average, poses)
    table = {k: error_table(pred, labels)[k] for k in TABLE_KEYS}
    if sigma is not None:
        table["uncertainty"] = calibration(pred, sigma, labels)
    if decline is not None:
        table["read"] = read_table(pred, spread, labels, *decline)
    return {**table, "images": str(directory), "weights": str(weights), "mirror_average": mirror_average,
            "trained_on": meta.get("dataset_version")}


def main_images(args) -> int:
    try:
        table = score_image_folder(args.images, args.weights, mirror_average=not args.single_pass)
    except (ImageFolderError, WeightsError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"Table II of {Path(table['weights']).name} ({'single pass' if args.single_pass else 'mirror average'}) "
          f"on {table['n']} pictures of {args.images}:")
    print(f"  mean |error| {table['mean_cm']:.3f} cm, std {table['std_cm']:.3f} cm, {table['pct_above_5cm']:.3f} % above "
          f"5 cm, max {table['max_cm']:.2f} cm, signed mean {table['signed_mean_cm']:+.3f} cm")
    if "read" in table:  # the weights carry a decline limit (declining.py)
        print_read(table["read"], indent="  ")
    print("  paper (its own test set): mean 1.618 cm, std 1.32 cm, 2.116 % above 5 cm, max 10.38 cm")
    print(json.dumps(table))
    return 0


# The renderer issue's targets: mean (and max) |error| [cm] per test set
TARGETS = {"mujoco_test": {"mean_cm": 1.0, "max_cm": 10.0}, "blender_test": {"mean_cm": 1.5, "max_cm": 10.0},
           "held_out_textures": {"mean_cm": 2.0}}


def _renderer_of(directory: Path) -> str:
    from atrias_perception.image_folder import read_rows

    return read_rows(directory)[0].get("renderer", "")


def three_tables(top: dict, test_sets: dict, folders: dict, top_name: str) -> dict:
    """Table II of one network (mirror average) on the MuJoCo test split, the Blender test split and
    the held-out textures, each with its targets and whether they are met."""
    def row(scored: dict) -> dict:
        return {k: scored[k] for k in (*TABLE_KEYS, "read") if k in scored}

    tables = {"mujoco_test": row(top)}
    for scored in test_sets.values():
        if scored.get("preset") == "sod-6-held-out":
            tables["held_out_textures"] = row(scored["models"][top_name]["whole"])
    for directory, rows in folders.items():
        # the first folder of Blender renders (blender_dataset's labels say which renderer drew them)
        if "blender_test" not in tables and top_name in rows and _renderer_of(Path(directory)) == "blender":
            tables["blender_test"] = row(rows[top_name])
    for name, table in tables.items():
        table["targets"] = TARGETS[name]
        table["targets_met"] = all(table[k] <= v for k, v in TARGETS[name].items())
        if "read" in table:  # the same targets on the pictures it reads (it declined the rest)
            table["targets_met_on_read"] = bool(table["read"]["n"]) and all(
                table["read"][k] <= v for k, v in TARGETS[name].items())
    return tables


def second_look_tables(data: SODataset, weights=None) -> dict:
    """Table II of the shipped second look and the one before it (or `weights`), camera -> the
    stone after the next, on the test images where that stone is wholly in view (mirror averaged,
    as they walk); and the same by where the next stone lies in the picture (whole, cut by the
    lower edge, below it), with how often a look errs by more than 5 cm with a sigma the walks'
    limit (MAX_USABLE_SIGMA_M) lets through. sod-4-walk keeps only whole next stones; sod-4-walk-wide has all three."""
    tables = {}
    images, labels = data.next_but_one_split("test")
    kept = np.isfinite(data.later_stone_labels("test", "next_but_one"))
    next_stone = np.array([scene.get("visibility", "whole") for scene in data.scenes[data.split_slices["test"]]])[kept]
    for path in weights or (SECOND_LOOK_WEIGHTS, PREVIOUS_SECOND_LOOK_WEIGHTS):
        path = Path(path)
        if not path.exists() or not len(labels) or path.stem in tables:
            continue
        model, meta = load_weights(path)
        pred, sigma = predict(model, downsample_images(images, int(meta.get("downsample", 1))), mirror_average=True)
        row = {**error_table(pred, labels), "uncertainty": calibration(pred, sigma, labels), "by_next_stone": {}}
        for where in ("whole", "cut", "out"):
            keep = next_stone == where
            if keep.any():
                trusted_wrong = (sigma[keep] <= MAX_USABLE_SIGMA_M) & (np.abs(pred[keep] - labels[keep]) > 0.05)
                row["by_next_stone"][where] = {**error_table(pred[keep], labels[keep]),
                                               "trusted_above_5cm": int(trusted_wrong.sum())}
        tables[path.stem] = row
        print(f"second look {path.stem} (camera -> the stone after the next, {row['n']} test images with it in view): "
              f"mean |error| {row['mean_cm']:.3f} cm, std {row['std_cm']:.3f} cm, "
              f"{row['pct_above_5cm']:.3f} % above 5 cm, max {row['max_cm']:.2f} cm; "
              f"{row['uncertainty']['pct_within_1_sigma']:.1f} % within 1 sigma, "
              f"{row['uncertainty']['pct_within_2_sigma']:.1f} % within 2", flush=True)
        for where, cell in row["by_next_stone"].items():
            print(f"  next stone {where}: {cell['n']} images, mean {cell['mean_cm']:.2f} cm, {cell['pct_above_5cm']:.1f} % "
                  f"above 5 cm, max {cell['max_cm']:.1f}; above 5 cm with sigma <= 4 cm: {cell['trusted_above_5cm']}", flush=True)
    return tables


def next_stone_lengths(scenes: list[dict]) -> np.ndarray:
    """The length [m] of each scene's next stone: the one whose centre is one step ahead of the toe."""
    lengths = []
    for scene in scenes:
        ahead = scene["stance_x"] + scene["step_length"]
        lengths.append(min(scene["stones"], key=lambda stone: abs(stone["x"] - ahead))["length"])
    return np.array(lengths)


def tail_table(pred: np.ndarray, true: np.ndarray, stone_lengths: np.ndarray) -> dict:
    """The error tail that walks fall on: counts above 3 / 4 / 5 cm, and beyond half the next stone's
    length, where a foot put down at the estimate would miss the stone's top (`make tolerance`)."""
    err = np.abs(pred - true)
    beyond = err > stone_lengths / 2
    return {"n": int(len(err)), "mean_cm": float(err.mean() * 100), "p99_cm": float(np.percentile(err, 99) * 100),
            "max_cm": float(err.max() * 100), **{f"above_{cm}cm": int((err > cm / 100).sum()) for cm in (3, 4, 5)},
            "beyond_half_stone": int(beyond.sum()), "beyond_half_stone_rate": float(beyond.mean()),
            "beyond_half_stone_short_stones": int((beyond & (stone_lengths < 0.12)).sum())}


def tail_tables(directories: list[Path], weights: list[Path]) -> dict:
    """tail_table per test split and network (mirror averaged, as they walk), on the pictures whose
    next stone is wholly in view, and per background texture."""
    from atrias_sim.textures import TextureSet

    names = [entry["name"] for entry in TextureSet().background]
    out = {}
    for directory in directories:
        data = SODataset(directory)
        images, labels = data.split("test")
        scenes = test_scenes(data, directory)
        whole = _visibility(data, scenes) == "whole"
        lengths = next_stone_lengths(scenes)
        backgrounds = np.array([scene["background"] for scene in scenes])
        tables = out[str(directory)] = {}
        for path in weights:
            model, meta = load_weights(path)
            pred, _ = predict(model, downsample_images(images[whole], int(meta.get("downsample", 1))), mirror_average=True,
                              poses=data.poses("test")[whole])
            row = tail_table(pred, labels[whole], lengths[whole])
            row["by_background"] = {
                (names[b] if 0 <= b < len(names) else str(b)): tail_table(pred[keep], labels[whole][keep], lengths[whole][keep])
                for b in np.unique(backgrounds[whole]) if (keep := backgrounds[whole] == b).any()}
            tables[path.stem] = row
            print(f"{directory} {path.stem}: mean {row['mean_cm']:.3f} cm, p99 {row['p99_cm']:.2f}, max {row['max_cm']:.2f}; "
                  f"above 3 / 4 / 5 cm {row['above_3cm']} / {row['above_4cm']} / {row['above_5cm']} of {row['n']}; "
                  f"beyond half the next stone {row['beyond_half_stone']} ({row['beyond_half_stone_short_stones']} on "
                  f"stones under 12 cm)", flush=True)
        del data, images
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--images", type=Path, default=None,
                        help="score a folder of pictures instead: DIR/labels.csv (columns file, camera_to_stone_m) "
                             "and the 223 x 149 RGB PNGs it names")
    parser.add_argument("--single-pass", action="store_true", help="with --images: no mirror average")
    parser.add_argument("--data", type=Path, default=Path("data/sod"))
    parser.add_argument("--also", type=Path, nargs="*", default=None,
                        help="further test sets (default, where present: data/sod_held_out, `make dataset-held-out`; "
                             "data/sod_looks, `make dataset-looks`; data/sod4_test, `make dataset-sod4-test`)")
    parser.add_argument("--image-sets", type=Path, nargs="*", default=None,
                        help="folders of pictures scored as with --images (default, where present: "
                             "data/sod_blender_test, `make dataset-blender`, and its MuJoCo twin data/sod_blender_test/mujoco)")
    # the walking network by default: it reads a folder without camera-pose columns (the
    # renderer-robust MIX_WEIGHTS and the graph's DEFAULT_WEIGHTS need them: --weights either for
    # folders that have them)
    parser.add_argument("--weights", type=Path, default=WALK_WEIGHTS, help="the model the top-level figures are of")
    default_baselines = [MIX_WEIGHTS, PREVIOUS_MIX_WEIGHTS, PREVIOUS_WEIGHTS, POSE_WEIGHTS, BASELINE_WEIGHTS,
                         PAPER_FULL_WEIGHTS, PAPER_SOD6_WEIGHTS]
    parser.add_argument("--baseline", type=Path, nargs="*", default=default_baselines,
                        help="further weights files evaluated on the same images (table rows; of the default "
                             "list, those shipped)")
    parser.add_argument("--figures", type=Path, default=Path("runs/cnn_eval"))
    parser.add_argument("--second-look-only", action="store_true",
                        help="only the second looks' Table II on the test splits of DATA and --also, by where the next "
                             "stone lies (`make eval-second-look`)")
    parser.add_argument("--second-looks", type=Path, nargs="*", default=None,
                        help="with --second-look-only: the second looks scored (default: the shipped one and the one before)")
    parser.add_argument("--tail-only", action="store_true",
                        help="only the error tail (tail_table) of --weights and --baseline on DATA's test split and "
                             "those of --also (`make eval-tail`)")
    args = parser.parse_args(argv)
    if args.images is not None:
        return main_images(args)
    if args.tail_only:
        directories = [args.data, *(args.also or [])]
        baselines = [Path(b) for b in args.baseline if Path(b) != Path(args.weights)]
        if args.baseline is default_baselines:  # a file named on the command line must exist; a default may not yet
            baselines = [b for b in baselines if b.exists()]
        weights = [Path(args.weights), *baselines]
        missing = [str(p) for p in [*weights, *(d / "index.json" for d in directories)] if not p.exists()]
        if missing:
            print(f"error: missing {', '.join(missing)}", file=sys.stderr)
            return 2
        print(json.dumps({"tail": tail_tables(directories, weights)}))
        return 0
    if args.second_look_only:
        directories = [args.data, *(args.also or [])]
        weights = [Path(w) for w in args.second_looks] if args.second_looks else None
        missing = [str(p) for p in [*(weights or []), *(d / "index.json" for d in directories)] if not p.exists()]
        if missing:
            print(f"error: missing {', '.join(missing)}", file=sys.stderr)
            return 2
        out = {}
        for directory in directories:
            data = SODataset(directory)
            print(f"{directory} ({data.index.get('preset')}):", flush=True)
            out[str(directory)] = {"dataset_version": data.index.get("version"), "preset": data.index.get("preset"),
                                   "second_look": second_look_tables(data, weights)}
            del data
        print(json.dumps(out))
        return 0
    from atrias_description.params import load_robot_params

    mount = load_robot_params().camera
    # --weights mirror averaged (as the graph reads), then each model's single pass.
    others = [b for b in args.baseline if Path(b) != Path(args.weights) and Path(b).exists()]
    runs = [(args.weights, True)] + [(w, False) for w in [args.weights, *others]]
    for robust in (PREVIOUS_MIX_WEIGHTS, MIX_WEIGHTS):  # the renderer-robust estimators as they would run: mirror averaged
        if Path(robust) in map(Path, others):
            runs.insert(1, (robust, True))
    for weights, mirror in runs:  # a stale decline limit stops the run here, not after minutes of scoring
        try:
            if mirror:
                load_limit(weights)
        except WeightsError as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
    also = args.also if args.also is not None else [
        d for d in (Path("data/sod_held_out"), Path("data/sod_looks"), Path("data/sod4_test")) if (d / "index.json").exists()]
    image_sets = args.image_sets if args.image_sets is not None else [
        d for d in (Path("data/sod_blender_test"), Path("data/sod_blender_test/mujoco")) if (d / "labels.csv").exists()]
    test_sets = {}
    for directory in [args.data, *also]:
        print(f"test split of {directory}:")
        scored = score_test_set(directory, runs, args.figures if directory == args.data else None, mount)
        test_sets[f"{scored['dataset_version']} ({directory.name})"] = scored
    folders = {}
    for directory in image_sets:
        print(f"pictures of {directory}:")
        folders[str(directory)] = rows = {}
        for weights, mirror in runs:
            name = Path(weights).stem + (" + mirror average" if mirror else "")
            try:
                rows[name] = score_image_folder(directory, weights, mirror)
            except ImageFolderError as error:
                print(f"  not scored: {error}", flush=True)
                folders[str(directory)] = {"error": str(error)}
                break
            print(f"  {name:40s} mean |error| {rows[name]['mean_cm']:.3f} cm, std {rows[name]['std_cm']:.3f} cm, "
                  f"{rows[name]['pct_above_5cm']:.3f} % above 5 cm, max {rows[name]['max_cm']:.2f} cm, signed mean "
                  f"{rows[name]['signed_mean_cm']:+.3f} cm ({rows[name]['n']} pictures)", flush=True)
            if "read" in rows[name]:
                print_read(rows[name]["read"])
    print("paper (its own test set):  mean 1.618 cm, std 1.32 cm, 2.116 % above 5 cm, max 10.38 cm")
    data = SODataset(args.data)
    seeing = None
    if len(data.negative_images):
        from atrias_perception.estimator import StepLengthEstimator
        from atrias_perception.seeing import evaluate_heads

        estimator = StepLengthEstimator(args.weights, threads=2, mirror_average=True)
        if not estimator.sees and SEEING_WEIGHTS.exists():  # the heads on the frozen trunk
            try:
                estimator = StepLengthEstimator(args.weights, threads=2, mirror_average=True, seeing=SEEING_WEIGHTS)
            except WeightsError:  # the heads are for another trunk: score them on the one they were trained on
                trunk, heads = ((SEEING_TRUNK_WEIGHTS, SEEING_WEIGHTS) if Path(args.weights) == Path(WALK_WEIGHTS)
                                else (PREVIOUS_WEIGHTS, PREVIOUS_SEEING_WEIGHTS))
                estimator = StepLengthEstimator(trunk, threads=2, mirror_average=True, seeing=heads)
                print(f"seeing heads on the trunk they were trained on, {trunk.name}")
        seeing = evaluate_heads(estimator, *data.seeing_split("test")) if estimator.sees else None
    if seeing:
        view, further = seeing["in_view"], seeing["next_but_one"]
        print(f"in view (test positives + {view['out_of_view']} out-of-view negatives): precision {view['precision']:.4f}, "
              f"recall {view['recall']:.4f}, {view['out_of_view_called_in_view']} out-of-view called in view")
        print(f"next but one ({further['n']} test images with it wholly in view): mean |error| {further['mean_cm']:.3f} cm, "
              f"std {further['std_cm']:.3f} cm, {further['pct_above_5cm']:.3f} % above 5 cm, max {further['max_cm']:.2f} cm; "
              f"{further['pct_within_1_sigma']:.1f} % within 1 sigma, {further['pct_within_2_sigma']:.1f} % within 2")
    second_look = second_look_tables(data)
    main_set = next(iter(test_sets.values()))
    top_name = Path(args.weights).stem + " + mirror average"
    top = main_set["models"][top_name]["whole"]
    tables = three_tables(top, test_sets, folders, top_name)
    # the same three tables for every other model scored with its mirror average off (single pass)
    tables_by_model = {}
    for weights, mirror in runs:
        name = Path(weights).stem + (" + mirror average" if mirror else "")
        if "whole" in main_set["models"][name]:
            tables_by_model[name] = three_tables(main_set["models"][name]["whole"], test_sets, folders, name)
    table = {**{k: top[k] for k in ("mean_cm", "std_cm", "pct_above_5cm", "max_cm", "n")}, "weights": str(args.weights),
             "mirror_average": True, "dataset_version": main_set["dataset_version"], "subset": "next stone wholly in view",
             "tables": tables, "tables_by_model": tables_by_model, "test_sets": test_sets, "image_sets": folders,
             # the renderer issue's three tables of the estimator for other renderers and looks
             "tables_renderer_robust": tables_by_model.get(Path(MIX_WEIGHTS).stem + " + mirror average"),
             "renderer_robust_weights": str(MIX_WEIGHTS),
             # the paper's network at full size with the paper's settings, single pass as the paper scored it
             "tables_paper_full_size": tables_by_model.get(Path(PAPER_FULL_WEIGHTS).stem),
             "tables_paper_full_size_sod6": tables_by_model.get(Path(PAPER_SOD6_WEIGHTS).stem),
             "paper": {"mean_cm": 1.618, "std_cm": 1.32, "pct_above_5cm": 2.116, "max_cm": 10.38}, "seeing": seeing,
             "second_look": second_look}
    print(json.dumps(table))
    return 0


if __name__ == "__main__":
    sys.exit(main())
