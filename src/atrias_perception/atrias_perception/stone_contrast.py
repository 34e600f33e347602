"""How much a test picture's next stone stands out from what lies behind it, and Table II by that.

Each scene record is rendered again by the dataset's MuJoCo renderer with and without its next
stone (the look's gain, gamma and blur, no sensor noise). The stone's contrast is the mean, over
its own pixels (MuJoCo's segmentation), of |blur(with) - blur(without)|: RGB averaged, 0-255,
Gaussian blur sigma 2 px so that a stone whose photo shares the ground's colours at that scale
scores low however busy both are. It asks whether the every-picture maxima of Table II are of
stones nobody could see (low contrast) or of visible stones misread (session 31, docs/figures.md),
and of the misreads, whether they read another stone of the scene (session 32).

    python -m atrias_perception.stone_contrast [--data data/sod] [--weights W]   (make eval-contrast)
    python -m atrias_perception.stone_contrast --images data/sod_blender_test     (make eval-contrast IMAGES=...)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from atrias_perception.dataset import BOUNDARY_ZONE_PX
from atrias_perception.inference import MIX_WEIGHTS, WeightsError, load_weights

BLUR_SIGMA_PX = 2.0
# fixed before the first figure (session 31): the bins of Table II, and 8/255 (~3 %) as "stands out"
CONTRAST_BINS = (0.0, 4.0, 8.0, 16.0, 32.0)
STANDS_OUT = 8.0
# fixed before the first figure (session 32): a misread is one off by more than the 10 cm
# maximum; it reads another stone when that stone's distance lies within half the shortest stone
MISREAD_CM = 10.0
SAME_STONE_CM = 5.0
# a scene lies at the in-view rule's boundary when its label stone's near edge is this close to the cut row
AT_BOUNDARY_PX = BOUNDARY_ZONE_PX


class ContrastRenderer:
    """The dataset's renderer for one preset, with a segmentation pass of the same camera."""

    def __init__(self, preset: str):
        import mujoco

        from atrias_perception.dataset import PRESETS, SceneRenderer

        if preset not in PRESETS:
            raise ValueError(f"unknown dataset preset {preset!r} (known: {', '.join(sorted(PRESETS))})")
        self.scenes = SceneRenderer(PRESETS[preset])
        self.camera = self.scenes.camera
        size = self.camera.mount.render_size
        self.segmentation = mujoco.Renderer(self.scenes.model, size, size)
        self.segmentation.enable_segmentation_rendering()
        self._geom = int(mujoco.mjtObj.mjOBJ_GEOM)

    def contrast(self, scene: dict) -> tuple[float, int, np.ndarray]:
        """(the next stone's contrast, its pixel count, the picture rendered again with the look's
        noise: equal to the stored one when the record re-renders faithfully)."""
        import cv2
        import mujoco

        from atrias_sim.look import Look, finish_image
        from atrias_sim.world import place_stone

        scene = json.loads(json.dumps(scene))  # apply() writes into the record
        renderer = self.scenes
        renderer.apply(scene)
        mujoco.mj_kinematics(renderer.model, renderer.data)  # the rig's camera pose, for both renders
        mujoco.mj_camlight(renderer.model, renderer.data)
        stone = int(scene.get("label_stone", 2))
        look = Look(**scene["look"])
        quiet = dataclasses.replace(look, noise_std=0.0)
        raw = self.camera.render(renderer.data)
        self.segmentation.update_scene(renderer.data, camera=self.camera.camera, scene_option=self.camera.scene_option)
        ids = self.camera.crop_image(self.segmentation.render())
        mask = (ids[..., 0] == renderer.stone_geoms[stone]) & (ids[..., 1] == self._geom)
        if not mask.any():
            return float("nan"), 0, finish_image(raw, look)
        with_stone = finish_image(raw, quiet)
        place_stone(renderer.model, renderer.stone_geoms[stone], None, renderer.data)
        without = finish_image(self.camera.render(renderer.data), quiet)
        size = 2 * int(np.ceil(3 * BLUR_SIGMA_PX)) + 1

        def blur(image):
            return cv2.GaussianBlur(image.astype(np.float32), (size, size), BLUR_SIGMA_PX)

        difference = np.abs(blur(with_stone) - blur(without)).mean(axis=2)
        return float(difference[mask].mean()), int(mask.sum()), finish_image(raw, look)

    def near_edge_rows(self, scene: dict, stones: tuple[int, ...]) -> list[float | None]:
        """Per stone of the record, SceneRenderer.near_edge_row [px]."""
        scene = json.loads(json.dumps(scene))
        return [self.scenes.near_edge_row(scene, stone) for stone in stones]

    def at_boundary(self, scene: dict) -> bool:
        """Whether the label stone's near edge lies within AT_BOUNDARY_PX of the row where the
        in-view rule calls it cut. Where the label lies past the next stone (label="first_whole"
        datasets), the stone before it counts too: a few pixels the other way, it would be the label."""
        label_stone = int(scene.get("label_stone", 2))
        stones = (label_stone, label_stone - 1) if label_stone > 2 else (label_stone,)
        return any(row is not None and abs(row) <= AT_BOUNDARY_PX for row in self.near_edge_rows(scene, stones))


def _table_row(errors_cm: np.ndarray, keep: np.ndarray) -> dict:
    """Table II's n, mean, % > 5 cm and max of the pictures kept."""
    e = errors_cm[keep]
    if not len(e):
        return {"n": 0, "mean_cm": None, "pct_above_5cm": None, "max_cm": None}
    return {"n": int(len(e)), "mean_cm": round(float(e.mean()), 3),
            "pct_above_5cm": round(float(100 * (e > 5).mean()), 2), "max_cm": round(float(e.max()), 2)}


def boundary_table(errors_cm: np.ndarray, boundary: np.ndarray, read: np.ndarray) -> dict:
    """Table II of every picture and of those read, at the in-view boundary and away from it."""
    return {name: {"every": _table_row(errors_cm, keep), "read": _table_row(errors_cm, keep & read)}
            for name, keep in (("at_boundary", boundary), ("away_from_it", ~boundary))}


def contrast_table(errors_cm: np.ndarray, contrast: np.ndarray, read: np.ndarray) -> dict:
    """Table II (n, mean, % > 5 cm, max) of every picture and of those read, per contrast bin and
    on the pictures whose stone stands out."""
    def row(keep):  # Table II of the pictures kept
        return _table_row(errors_cm, keep)

    table = {}
    edges = list(CONTRAST_BINS) + [np.inf]
    for low, high in zip(edges[:-1], edges[1:]):
        keep = (contrast >= low) & (contrast < high)
        table[f"{low:g}-{high:g}"] = {"every": row(keep), "read": row(keep & read)}
    stands_out = contrast >= STANDS_OUT
    table["stands_out"] = {"every": row(stands_out), "read": row(stands_out & read)}
    table["no_stone_pixels"] = {"every": row(np.isnan(contrast)), "read": row(np.isnan(contrast) & read)}
    return table


def nearest_stone(scene: dict, reading_m: float) -> tuple[int, float]:
    """(the stone of the record whose camera distance, stone x - camera x as the label's, lies
    nearest the reading, counted from the label's stone: -1 the stone before it, +1 the one after;
    the reading minus that distance [m])."""
    distances = np.array([stone["x"] for stone in scene["stones"]]) - scene["camera"][0]
    nearest = int(np.argmin(np.abs(distances - reading_m)))
    return nearest - int(scene.get("label_stone", 2)), float(reading_m - distances[nearest])


def misread_table(scenes: list[dict], readings_m: np.ndarray, errors_cm: np.ndarray) -> dict:
    """Of the pictures off by more than MISREAD_CM: how many read another stone of the scene (within
    SAME_STONE_CM of it), which one (relative to the label's), and how many lie near no stone."""
    misread = np.flatnonzero(errors_cm > MISREAD_CM)
    by_stone, near_none = {}, 0
    for i in misread:
        offset, off_m = nearest_stone(scenes[i], float(readings_m[i]))
        if abs(100 * off_m) > SAME_STONE_CM:
            near_none += 1
        else:
            by_stone[f"{offset:+d}"] = by_stone.get(f"{offset:+d}", 0) + 1
    return {"above_cm": MISREAD_CM, "within_cm": SAME_STONE_CM, "n": int(len(misread)),
            "reads_another_stone": int(sum(by_stone.values())), "near_no_stone": near_none,
            "by_stone": dict(sorted(by_stone.items()))}


def _misreads(renderer: ContrastRenderer, scenes: list[dict], pred: np.ndarray, errors_cm: np.ndarray,
              read: np.ndarray, boundary: np.ndarray, contrast: np.ndarray | None = None) -> tuple[dict, list[dict]]:
    """misread_table, with how many lie at the in-view boundary (boundary: ContrastRenderer.at_boundary
    per picture, the split's), and each misread picture worst first: its reading, the stone nearest
    it, the near-edge rows of the label stone and of that one."""
    pictures = []
    for m in np.flatnonzero(errors_cm > MISREAD_CM):
        label_stone = int(scenes[m].get("label_stone", 2))
        offset, off_m = nearest_stone(scenes[m], float(pred[m]))
        rows = renderer.near_edge_rows(scenes[m], (label_stone, label_stone + offset))
        pictures.append({
            "index": scenes[m].get("index"), "error_cm": round(float(errors_cm[m]), 2),
            "reading_m": round(float(pred[m]), 3), "nearest_stone": offset, "nearest_off_cm": round(100 * off_m, 1),
            "label_near_edge_px": rows[0], "read_near_edge_px": rows[1], "at_boundary": bool(boundary[m]),
            "contrast": round(float(contrast[m]), 1) if contrast is not None and np.isfinite(contrast[m]) else None,
            "read": bool(read[m])})
    table = misread_table(scenes, pred, errors_cm)
    table["at_boundary"] = sum(p["at_boundary"] for p in pictures)
    return table, sorted(pictures, key=lambda p: -p["error_cm"])


def folder_study(directory: Path, weights: Path) -> dict:
    """The boundary split and the misreads of a folder of pictures (`evaluate --images`' format) that
    carries its scene records (scenes.json and index.json, as the Blender dataset writes them): the
    pictures read from their PNGs, the geometry from the records. No contrast: that needs MuJoCo's
    pictures of the same scenes."""
    from atrias_perception import declining, image_folder
    from atrias_perception.inference import pose_inputs

    directory = Path(directory)
    if not Path(weights).exists():
        raise FileNotFoundError(f"{weights} not found")
    try:
        preset = json.loads((directory / "index.json").read_text())["preset"]
        records = {int(r["index"]): {**r["scene"], "index": int(r["index"])}
                   for r in json.loads((directory / "scenes.json").read_text())}
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise ValueError(f"{directory} has no readable scene records (index.json with its preset, scenes.json): "
                         f"the boundary needs them ({error})") from error
    renderer = ContrastRenderer(str(preset))  # an unknown preset fails before the pictures are read
    decline = declining.load_decline(weights)
    if decline is None:
        raise WeightsError(f"{weights} has no decline limit: `make calibrate-decline WEIGHTS={weights}`")
    limit_m, measure = decline
    model, meta = load_weights(weights)
    images, labels, poses, rows = image_folder.load(directory, pose_inputs=pose_inputs(model))
    if "index" not in rows[0]:
        raise ValueError(f"{directory / image_folder.LABELS_FILE} has no index column: nothing ties a picture to its "
                         "scene record")
    scenes = []
    for row, label in zip(rows, labels):
        try:
            scene = records[int(float(row.get("index") or ""))]
        except (KeyError, ValueError, OverflowError) as error:
            raise ValueError(f"{directory}: {row.get('file')} names no scene of scenes.json ({error})") from error
        if abs(float(scene["label"]) - label) > 1e-4:  # the records of another folder
            raise ValueError(f"{directory}: {row.get('file')} is labelled {label:.4f} m, its scene record "
                             f"{float(scene['label']):.4f} m: scenes.json is not this folder's")
        scenes.append(scene)
    pred, _, spread = declining.readings(model, images, poses, int(meta.get("downsample", 1)), measure)
    errors_cm = 100 * np.abs(pred - labels)
    read = spread <= limit_m
    boundary = np.array([renderer.at_boundary(scene) for scene in scenes])
    misreads, misread_pictures = _misreads(renderer, scenes, pred, errors_cm, read, boundary)
    return {"dataset": str(directory), "weights": Path(weights).name, "pictures": int(len(scenes)),
            "by_boundary": boundary_table(errors_cm, boundary, read),
            "misreads": misreads, "misread_pictures": misread_pictures}


def study(data_dir: Path, weights: Path, limit: int | None = None, progress: bool = True) -> dict:
    from tqdm import tqdm

    from atrias_perception import declining
    from atrias_perception.dataset import SODataset

    if limit is not None and limit < 1:
        raise ValueError(f"--limit must be at least 1, got {limit}")
    if not Path(weights).exists():
        raise FileNotFoundError(f"{weights} not found")
    data = SODataset(data_dir)
    renderer = ContrastRenderer(str(data.index.get("preset")))  # an unknown preset fails before minutes of reading
    test = data.split_slices["test"]
    scenes = data.scenes[test]
    whole = np.flatnonzero(np.array([scene.get("visibility", "whole") for scene in scenes]) == "whole")[:limit]
    if not len(whole):
        raise ValueError(f"{data_dir}'s test split has no picture with its next stone wholly in view")
    decline = declining.load_decline(weights)
    if decline is None:
        raise WeightsError(f"{weights} has no decline limit: `make calibrate-decline WEIGHTS={weights}`")
    limit_m, measure = decline
    model, meta = load_weights(weights)
    images = data.images[test][whole]
    pred, _, spread = declining.readings(model, images, data.poses("test")[whole], int(meta.get("downsample", 1)), measure)
    errors_cm = 100 * np.abs(pred - data.labels[test][whole])
    contrast, pixels, faithful = np.empty(len(whole)), np.empty(len(whole), int), 0
    boundary = np.zeros(len(whole), bool)
    for k, i in enumerate(tqdm(whole, desc="contrast", disable=not progress)):
        contrast[k], pixels[k], again = renderer.contrast(scenes[i])
        faithful += bool(np.array_equal(again, images[k]))
        boundary[k] = renderer.at_boundary(scenes[i])
    read = spread <= limit_m
    worst = np.argsort(-errors_cm)[:10]
    picture_scenes = [{**scenes[i], "index": int(test.start + i)} for i in whole]  # the dataset's index
    nearest = {w: nearest_stone(picture_scenes[w], float(pred[w])) for w in worst}
    misreads, misread_pictures = _misreads(renderer, picture_scenes, pred, errors_cm, read, boundary, contrast)
    textures = renderer.scenes.textures
    backgrounds, stones = [e["name"] for e in textures.background], [e["name"] for e in textures.stone]
    return {"dataset": str(data_dir), "weights": Path(weights).name, "pictures": int(len(whole)),
            "rendered_again_identical": faithful, "stands_out_at": STANDS_OUT,
            "by_contrast": contrast_table(errors_cm, contrast, read),
            "by_boundary": boundary_table(errors_cm, boundary, read),
            "misreads": misreads, "misread_pictures": misread_pictures,
            "worst": [{"error_cm": round(float(errors_cm[w]), 2), "reading_m": round(float(pred[w]), 3),
                       "nearest_stone": nearest[w][0], "nearest_off_cm": round(100 * nearest[w][1], 1),
                       "contrast": round(float(contrast[w]), 1) if np.isfinite(contrast[w]) else None,
                       "stone_pixels": int(pixels[w]), "read": bool(read[w]),
                       "background": backgrounds[picture_scenes[w]["background"]],
                       "stone_texture": stones[picture_scenes[w]["stone_texture"]]} for w in worst]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=Path("data/sod"))
    parser.add_argument("--weights", type=Path, default=MIX_WEIGHTS)
    parser.add_argument("--limit", type=int, default=None, help="the first N test pictures only")
    parser.add_argument("--images", type=Path, default=None,
                        help="a folder of pictures with its scene records (a Blender set): the boundary split only")
    args = parser.parse_args(argv)
    if args.images and args.limit is not None:
        parser.error("--limit is for --data; --images scores every picture of the folder")
    from atrias_perception.dataset import DatasetError
    from atrias_perception.image_folder import ImageFolderError

    try:
        result = folder_study(args.images, args.weights) if args.images else study(args.data, args.weights, args.limit)
    except (WeightsError, DatasetError, ImageFolderError, ValueError, FileNotFoundError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if args.images:
        print(f"{result['pictures']} pictures of {result['dataset']}; {result['weights']}, every picture / read:")
    else:
        print(f"{result['pictures']} test pictures of {result['dataset']}, {result['rendered_again_identical']} "
              f"rendered again to the same pixels; {result['weights']}, every picture / read:")
    for name, cells in result.get("by_contrast", {}).items():
        every, read = cells["every"], cells["read"]
        print(f"  contrast {name:>12}: {every['n']:5d} mean {every['mean_cm']} max {every['max_cm']} | "
              f"read {read['n']:5d} mean {read['mean_cm']} max {read['max_cm']}")
    for name, cells in result["by_boundary"].items():
        every, read = cells["every"], cells["read"]
        print(f"  {name.replace('_', ' '):>17}: {every['n']:5d} mean {every['mean_cm']} max {every['max_cm']} | "
              f"read {read['n']:5d} mean {read['mean_cm']} max {read['max_cm']}")
    misreads = result["misreads"]
    print(f"  off by more than {misreads['above_cm']:g} cm: {misreads['n']}, of which {misreads['reads_another_stone']} "
          f"read another stone within {misreads['within_cm']:g} cm {misreads['by_stone']}, "
          f"{misreads['near_no_stone']} no stone; {misreads['at_boundary']} at the in-view boundary "
          f"(a near edge within {AT_BOUNDARY_PX:g} px of the cut row)")
    for picture in result["misread_pictures"]:
        print(f"  misread: {picture}")
    for worst in result.get("worst", []):
        print(f"  worst: {worst}")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
