"""`make eval-near-test`: Table II of the walking network `coord_walk_more` (the graph's torso network
until session 30) and the near depth camera together, on a dataset's test scenes (no rclpy).

Each test scene of a dataset folder is applied again in a dataset world that also holds the near
camera where the torso carries it (world.DATASET_NEAR_CAMERA, on the same rig as the torso
camera), its depth is rendered with the mount's noise, and `near_stone.find_next_stone` reads it;
the torso network reads the stored picture (mirror averaged, as it walks), and
`estimator.with_near_look` joins the two as the walks do (the default mode, fuse). The scene is the picture's
scene: the torso picture rendered again must equal the stored one, and the command stops if it
does not.

Three tables on the pictures whose next stone is wholly in view: the torso network alone, the near
look alone (where it says it sees the stone whole) and the two fused. The dataset scenes hold no
robot under the camera (the world's robot stands parked at the origin, hidden from both
cameras), so the near camera sees no legs here; in the walks it looks past them.
Last line: JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

import mujoco
import numpy as np

NOISE_STREAM = 78  # the near camera's noise of a scene: (dataset seed, scene index, this)
CHECKED_PICTURES = 20  # the first pictures rendered again and compared with the stored ones


def near_look_of_scene(renderer, near_camera, scene: dict, rng: np.random.Generator):
    """(near look, torso picture) of one dataset scene: applied, its near depth rendered and read."""
    from atrias_perception.near_stone import find_next_stone
    from atrias_sim.world import DATASET_NEAR_CAMERA

    renderer.apply(scene)
    mujoco.mj_kinematics(renderer.model, renderer.data)
    mujoco.mj_camlight(renderer.model, renderer.data)
    depth = near_camera.render(renderer.data, rng)
    position = renderer.data.cam_xpos[renderer.model.camera(DATASET_NEAR_CAMERA).id]
    stance_top = scene["stones"][1]["height"]
    mount = near_camera.mount
    # the rig's pitch jitter is the torso's pitch: positive pitches both cameras further down
    look = find_next_stone(depth, mount, float(position[0] - scene["stance_x"]), float(position[2] - stance_top),
                           mount.pitch_down + scene["pitch_jitter"], top_level_m=0.0)
    return look, renderer.render(scene)


def score(data_dir: Path, weights: Path | None = None, limit: int | None = None, progress: bool = True) -> dict:
    from tqdm import tqdm

    from atrias_description.params import load_robot_params
    from atrias_perception.dataset import PRESETS, SceneRenderer, SODataset
    from atrias_perception.estimator import (
        DEFAULT_NEAR_CAMERA,
        MAX_USABLE_SIGMA_M,
        WALK_WEIGHTS,
        Estimate,
        load_weights,
        with_near_look,
    )
    from atrias_perception.evaluate import calibration, test_scenes
    from atrias_perception.inference import downsample_images, predict
    from atrias_perception.train import error_table
    from atrias_sim.camera import NearDepthCamera
    from atrias_sim.world import DATASET_NEAR_CAMERA

    weights = Path(weights or WALK_WEIGHTS)
    data = SODataset(data_dir)
    preset = data.index.get("preset")
    if preset not in PRESETS:
        raise ValueError(f"{data_dir} was drawn with preset {preset!r}, which this version cannot draw again")
    images, labels = data.split("test")
    scenes = test_scenes(data, data_dir)
    if len(scenes) != len(labels):
        raise ValueError(f"{data_dir}: {len(scenes)} scene records for {len(labels)} test pictures")
    count = len(labels) if limit is None else min(limit, len(labels))
    images, labels, scenes = images[:count], labels[:count], scenes[:count]
    poses = data.poses("test")[:count]
    first_index = data.split_slices["test"].start
    seed = int(data.index["seed"])

    model, meta = load_weights(weights)
    pred, sigma = predict(model, downsample_images(images, int(meta.get("downsample", 1))), mirror_average=True,
                          poses=poses)
    renderer = SceneRenderer(PRESETS[preset])
    near_camera = NearDepthCamera(renderer.model, load_robot_params().near_camera, camera_name=DATASET_NEAR_CAMERA,
                                  hide_robot=True)
    rows = []
    try:
        for i in tqdm(range(count), unit="scene", desc="near looks", disable=not progress, mininterval=1.0):
            scene = scenes[i]
            look, picture = near_look_of_scene(renderer, near_camera, scene,
                                               np.random.default_rng([seed, first_index + i, NOISE_STREAM]))
            if i < CHECKED_PICTURES and not np.array_equal(picture, images[i]):
                raise ValueError(f"{data_dir}: test picture {i} rendered again differs from the stored one: "
                                 "the scene records do not describe these pictures")
            offset = float(scene["camera_offset"][0])
            torso = Estimate(float(pred[i]), offset, float(pred[i]) + offset, float(sigma[i]), 0.0, True, "ok",
                             source="picture")
            fused = with_near_look(torso, look, DEFAULT_NEAR_CAMERA)  # as the walks join them
            rows.append((look, fused))
    finally:
        near_camera.close()
        renderer.camera.close()
    visibility = np.array([scene.get("visibility", "whole") for scene in scenes])
    whole = visibility == "whole"
    near_whole = np.array([look.whole for look, _ in rows])
    near_pred = np.array([look.step_length_m - float(scene["camera_offset"][0]) if look.whole else math.nan
                          for (look, _), scene in zip(rows, scenes)])
    near_sigma = np.array([look.uncertainty_m for look, _ in rows])
    fused_pred = np.array([fused.camera_to_stone_m for _, fused in rows])
    fused_sigma = np.array([fused.uncertainty_m for _, fused in rows])
    vetoed = np.array([fused.source == "near camera" for _, fused in rows])
    seen = whole & near_whole

    def table(prediction, uncertainty, keep):
        row = error_table(prediction[keep], labels[keep])
        row["uncertainty"] = calibration(prediction[keep], uncertainty[keep], labels[keep])
        return row

    reasons: dict[str, int] = {}
    for (look, _), keep in zip(rows, whole):
        if keep and not look.whole:
            reason = re.sub(r"is \d+ cm long", "is N cm long", look.status)  # one count for every length
            reasons[reason] = reasons.get(reason, 0) + 1
    return {
        "dataset": str(data_dir), "preset": preset, "weights": str(weights), "pictures": int(whole.sum()),
        "torso_network": table(pred, sigma, whole),
        "near_look": {**table(near_pred, near_sigma, seen), "pct_whole": float(100 * seen.sum() / max(whole.sum(), 1)),
                      "not_whole": dict(sorted(reasons.items(), key=lambda item: -item[1]))},
        "walking_estimator": {**table(fused_pred, fused_sigma, whole),
                              "pct_near_camera_overruled_torso": float(100 * (vetoed & whole).sum() / max(whole.sum(), 1)),
                              "pct_above_sigma_limit": float(100 * (fused_sigma[whole] > MAX_USABLE_SIGMA_M).mean())},
    }


def _line(name: str, row: dict) -> str:
    return (f"  {name:42s} mean |error| {row['mean_cm']:.3f} cm, std {row['std_cm']:.3f} cm, {row['pct_above_5cm']:.3f} % "
            f"above 5 cm, max {row['max_cm']:.2f} cm ({row['n']} pictures; {row['uncertainty']['pct_within_1_sigma']:.1f} % "
            f"within 1 sigma)")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=Path("data/sod4_test"),
                        help="a dataset folder (`make dataset-sod4-test`: 6,000 test scenes of sod-4's distribution)")
    parser.add_argument("--weights", type=Path, default=None,
                        help="the torso network (default: the walking network, inference.WALK_WEIGHTS; read without declining)")
    parser.add_argument("--limit", type=int, default=None, help="the first N test scenes only")
    parser.add_argument("--no-progress", action="store_true")
    from atrias_perception.estimator import DEFAULT_NEAR_CAMERA

    args = parser.parse_args(argv)
    if args.limit is not None and args.limit < 1:
        parser.error(f"--limit must be at least 1, got {args.limit}")
    if not (args.data / "index.json").exists():
        print(f"error: {args.data} holds no dataset (index.json); `make dataset-sod4-test` draws its 6,000 test scenes",
              file=sys.stderr)
        return 2
    try:
        out = score(args.data, args.weights, args.limit, progress=not args.no_progress)
    except (ValueError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"{out['dataset']} ({out['preset']}), next stone wholly in view:")
    print(_line("torso network alone", out["torso_network"]))
    print(_line(f"near look alone (whole in {out['near_look']['pct_whole']:.1f} %)", out["near_look"]))
    print(_line(f"walking estimator (torso + near camera, {DEFAULT_NEAR_CAMERA})", out["walking_estimator"]))
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
