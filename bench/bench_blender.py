"""Blender Cycles: time per picture and noise against samples per pixel, to choose the samples of
`make dataset-blender` (no denoiser: Debian's Blender is built without OpenImageDenoise).

The same 16 scenes (seed 77, not a dataset seed) at 4, 8, 16, 32 and 128 samples, two Blender
processes of one thread each (the dataset's setting). Per setting: images per minute on this
machine, the mean absolute pixel difference to the 128-sample pictures (8-bit levels, before the
camera's noise and blur), and the walking network's (`coord_walk_more`) mean |error| on the finished pictures.
Last line: JSON."""

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from atrias_perception.blender_dataset import draw_scenes
from atrias_perception.estimator import WALK_WEIGHTS, StepLengthEstimator
from atrias_sim import blender_render
from atrias_sim.look import Look, finish_image

SAMPLES = (4, 8, 16, 32, 128)
SCENES = 16


def main():
    scenes = draw_scenes(SCENES, seed=77, preset="sod-5-looks")
    estimator = StepLengthEstimator(WALK_WEIGHTS, threads=2, mirror_average=True)
    crop = scenes[0][3]["camera"]["crop_pixels"]
    rows, pictures = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for samples in SAMPLES:
            jobs = [{"scene": d, "out": f"{tmp}/{samples}_{i}.png"} for i, _, _, d in scenes]
            start = time.perf_counter()
            blender_render.render(jobs, blender_render.BlenderSettings(samples=samples), workers=2)
            wall = time.perf_counter() - start
            raw = [blender_render.read_render(Path(j["out"]), crop) for j in jobs]
            pictures[samples] = raw
            errors = []
            for picture, (_, scene, _, _) in zip(raw, scenes):
                estimate = estimator.estimate(finish_image(picture, Look(**scene["look"])),
                                              scene["camera_offset"][0], scene["camera_offset"][2])
                errors.append(abs(estimate.camera_to_stone_m - scene["label"]) * 100)
            rows[samples] = {"images_per_minute": round(60 * len(jobs) / wall, 1),
                             "seconds_per_image_per_core": round(2 * wall / len(jobs), 2),
                             "estimator_mean_error_cm": round(float(np.mean(errors)), 3)}
    reference = np.stack(pictures[SAMPLES[-1]]).astype(np.float32)
    for samples in SAMPLES:
        difference = np.abs(np.stack(pictures[samples]).astype(np.float32) - reference).mean()
        rows[samples]["mean_abs_difference_to_128_samples"] = round(float(difference), 2)
        print(f"{samples:4d} samples: {rows[samples]['images_per_minute']:6.1f} images/min on 2 cores, "
              f"{rows[samples]['seconds_per_image_per_core']:.2f} s per image per core, pixel difference to 128 samples "
              f"{rows[samples]['mean_abs_difference_to_128_samples']:.2f} levels, estimator error "
              f"{rows[samples]['estimator_mean_error_cm']:.2f} cm", flush=True)
    print(json.dumps({"scenes": SCENES, "workers": 2, "samples": {str(k): v for k, v in rows.items()}}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
