"""`make dataset-blender`: SOD scenes rendered with Blender Cycles (the paper's renderer).

The scenes are the dataset's own records: `SceneRenderer(PRESETS[preset]).sample(seed, index)`
draws stones, camera, light, texture pair and look exactly as `make dataset` does for that
(seed, index), and computes the label and the next stone's visibility; only scenes whose next
stone is wholly in view are kept (Table II's subset). Each is rendered twice: by Blender
(`images/`, with shadows, world-scale textures, Filmic or Standard view) and by MuJoCo
(`mujoco/images/`, the same record as the MuJoCo dataset renders it), so the two renderers can
be scored on the same scenes. Both folders are in the image-folder format (labels.csv + PNGs),
which `python -m atrias_perception.evaluate --images DIR` scores.

Resumable: finished pictures are kept; a rerun renders what is missing.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import mujoco

from atrias_perception import image_folder
from atrias_perception.dataset import DATASET_VERSION, PRESETS, DatasetError, SceneRenderer, camera_pitch
from atrias_sim import blender_render
from atrias_sim.look import Look, finish_image
from atrias_sim.world import DATASET_CAMERA

BATCH = 40  # jobs per round of Blender processes: a killed run loses at most one round


def describe(renderer: SceneRenderer, scene: dict, seed) -> dict:
    """The Blender description of a scene record, with the camera pose MuJoCo gives it."""
    renderer.apply(scene)
    mujoco.mj_kinematics(renderer.model, renderer.data)
    mujoco.mj_camlight(renderer.model, renderer.data)
    camera = renderer.model.camera(DATASET_CAMERA).id
    return blender_render.describe(scene, renderer.data.cam_xpos[camera], renderer.data.cam_xmat[camera].reshape(3, 3),
                                   renderer.params.camera, renderer.textures, seed)


def draw_scenes(total: int, seed: int, preset: str, first_index: int = 0):
    """(index, scene, MuJoCo image, Blender description) for the first `total` indices from
    first_index whose next stone is wholly in view."""
    renderer = SceneRenderer(PRESETS[preset])
    out, index = [], first_index
    while len(out) < total:
        image, scene = renderer.sample(seed, index)
        if scene["visibility"] == "whole":
            out.append((index, scene, image, describe(renderer, scene, (seed, index))))
        index += 1
    return out


def _row(index: int, scene: dict, description: dict, renderer_name: str) -> dict:
    return {"file": f"images/{index:06d}.png", "camera_to_stone_m": f"{scene['label']:.6f}", "index": index,
            "renderer": renderer_name, "step_length_m": f"{scene['step_length']:.6f}",
            "camera_forward_m": f"{scene['camera_offset'][0]:.6f}", "camera_up_m": f"{scene['camera_offset'][2]:.6f}",
            "camera_pitch_rad": f"{camera_pitch(scene):.6f}",
            "background": scene["background"], "stone_texture": scene["stone_texture"],
            "shadows": True if renderer_name == "blender" else scene["look"]["shadows"],
            "view_transform": description["view_transform"] if renderer_name == "blender" else "",
            "next_but_one_m": (f"{scene['next_but_one_label']:.6f}" if scene.get("next_but_one_in_view") else "")}


def generate(out_dir: Path, total: int, seed: int, workers: int, samples: int, preset: str = "sod-6",
             first_index: int = 0) -> dict:
    from tqdm import tqdm

    if total < 1:
        raise DatasetError(f"total must be at least 1, got {total}")
    if workers < 1:
        raise DatasetError(f"workers must be at least 1, got {workers}")
    if samples < 1:
        raise DatasetError(f"samples must be at least 1, got {samples}")
    blender = blender_render.find_blender()
    out_dir = Path(out_dir)
    settings_file = out_dir / "settings.json"
    from atrias_sim.textures import MANIFEST

    # Everything the pictures depend on: a resumed run with any of it changed would mix two sets.
    settings = {"seed": seed, "preset": preset, "samples": samples, "first_index": first_index,
                "blender_look": dataclasses.asdict(blender_render.BlenderLookRanges()),
                "dataset_version": DATASET_VERSION, "randomization": dataclasses.asdict(PRESETS[preset]),
                "textures_spec_sha256": json.loads(MANIFEST.read_text()).get("spec_sha256")}
    settings = json.loads(json.dumps(settings))  # as it reads back (tuples become lists)
    if settings_file.exists() and {k: v for k, v in json.loads(settings_file.read_text()).items()
                                   if k in settings} != settings:
        raise DatasetError(f"{out_dir} holds pictures made with other settings ({settings_file}); "
                           "pick another --out or delete it")
    (out_dir / "raw").mkdir(parents=True, exist_ok=True)
    (out_dir / "images").mkdir(exist_ok=True)
    (out_dir / "mujoco" / "images").mkdir(parents=True, exist_ok=True)
    settings_file.write_text(json.dumps(settings, indent=1))
    started = time.perf_counter()
    scenes = draw_scenes(total, seed, preset, first_index)
    blender_rows, mujoco_rows = [], []
    for index, scene, image, description in scenes:
        mujoco_rows.append(_row(index, scene, description, "mujoco"))
        blender_rows.append(_row(index, scene, description, "blender"))
        image_folder.write_png(out_dir / "mujoco" / mujoco_rows[-1]["file"], image)  # in hand: always fresh
    image_folder.write(out_dir / "mujoco", mujoco_rows)
    (out_dir / "scenes.json").write_text(json.dumps([{"index": i, "scene": s, "blender": d}
                                                    for i, s, _, d in scenes]))
    todo = [(i, s, d) for i, s, _, d in scenes if not (out_dir / f"images/{i:06d}.png").exists()]
    for stale in (out_dir / "raw").glob("*.png"):  # a killed run's render whose picture was finished
        if (out_dir / "images" / stale.name).exists():
            stale.unlink()
    crop = scenes[0][3]["camera"]["crop_pixels"]
    render_started = time.perf_counter()
    with tqdm(total=total, initial=total - len(todo), unit="img", desc="blender") as bar:
        for start in range(0, len(todo), BATCH):
            batch = todo[start:start + BATCH]
            jobs = [{"scene": d, "out": str(out_dir / f"raw/{i:06d}.png")} for i, _, d in batch]
            blender_render.render(jobs, blender_render.BlenderSettings(samples=samples), workers=workers,
                                  blender=blender, on_done=lambda _: bar.update(1))
            for (i, scene, _), job in zip(batch, jobs):
                # The camera's own processing (exposure, gamma, blur, noise), as for MuJoCo pictures.
                picture = finish_image(blender_render.read_render(Path(job["out"]), crop), Look(**scene["look"]))
                image_folder.write_png(out_dir / f"images/{i:06d}.png", picture)
                Path(job["out"]).unlink()
    render_s = time.perf_counter() - render_started
    image_folder.write(out_dir, blender_rows)
    index = {**settings, "images": total, "rendered_now": len(todo), "workers": workers,
             "blender_render_s": round(render_s, 1), "wall_time_s": round(time.perf_counter() - started, 1),
             "images_per_minute": round(60 * len(todo) / render_s, 1) if todo else None,
             "last_index": scenes[-1][0]}
    (out_dir / "index.json").write_text(json.dumps(index, indent=1))
    return index


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("data/sod_blender_test"))
    parser.add_argument("--total", type=int, default=1000)
    # 2019: not a seed of any MuJoCo dataset (2017 sod-5, 2018 the sod-4 test draw)
    parser.add_argument("--seed", type=int, default=2019)
    parser.add_argument("--workers", type=int, default=2, help="Blender processes (one thread each)")
    parser.add_argument("--samples", type=int, default=blender_render.BlenderSettings.samples)
    parser.add_argument("--preset", choices=sorted(PRESETS), default="sod-6")
    parser.add_argument("--first-index", type=int, default=0, help="first dataset index to draw (disjoint slices)")
    args = parser.parse_args(argv)
    try:
        index = generate(args.out, args.total, args.seed, args.workers, args.samples, args.preset, args.first_index)
    except (DatasetError, blender_render.BlenderMissing, blender_render.BlenderFailed) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(json.dumps({k: index[k] for k in ("images", "rendered_now", "samples", "workers", "blender_render_s",
                                            "wall_time_s", "images_per_minute", "seed", "last_index")} | {"dir": str(args.out)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
