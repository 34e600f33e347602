"""The second renderer: the dataset's scene records rendered with Blender Cycles (the paper's
renderer), headless on the CPU.

A scene record (stones, camera, light, texture pair, look: what `SceneRenderer.draw` and
`apply` produce) becomes a plain description (`describe`): the camera's pose as MuJoCo computes
it, the shared pinhole model (vertical field of view, square render, crop), stone boxes, and the
photometric choices MuJoCo does not have: a sun with cast shadows, a sky, photo textures mapped
in world units with box projection, hue/saturation/value and bump per surface, and Blender's view
transform (Filmic or Standard). Labels do not depend on the renderer: the same record gives
the same label in either.

`blender_worker.py` renders the descriptions inside Blender; this module writes its job files,
runs one Blender process per worker, and crops and finishes the pictures (exposure, gamma, blur,
sensor noise: `atrias_sim.look.finish_image`, the same code as for MuJoCo).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

import numpy as np

WORKER = Path(__file__).with_name("blender_worker.py")
BLENDER_PACKAGE = "blender"  # Debian's; 3.4 on bookworm


class BlenderMissing(RuntimeError):
    pass


class BlenderFailed(RuntimeError):
    pass


def find_blender() -> str:
    override = os.environ.get("ATRIAS_BLENDER")
    if override:
        if not (os.path.isfile(override) and os.access(override, os.X_OK)):
            raise BlenderMissing(f"ATRIAS_BLENDER={override} is not an executable file")
        return override
    path = shutil.which("blender")
    if not path:
        raise BlenderMissing(f"Blender not found: install Debian's package `{BLENDER_PACKAGE}` "
                             f"(`apt-get install {BLENDER_PACKAGE}`, or `make blender`), or set ATRIAS_BLENDER")
    return path


@dataclasses.dataclass(frozen=True)
class BlenderSettings:
    # Cycles path-traced samples per pixel (no denoiser: Debian's build lacks OpenImageDenoise);
    # docs/perception.md has the measured choice.
    samples: int = 16
    threads: int = 1  # per Blender process; run one process per core


@dataclasses.dataclass(frozen=True)
class BlenderLookRanges:
    """What Blender adds to a scene's look. From the record's `atrias_sim.look.Look` come the
    light's colour and level, the ambient level (as the sky's strength), the texture scales, and,
    after the render, gain, gamma, blur and noise; its `shadows` and `specular` are not used
    (Blender's sun always casts shadows; each surface draws its own specular), and `exposure`
    below comes on top of the look's gain."""

    filmic_probability: float = 0.5  # else Standard (plain sRGB)
    sun_strength: tuple[float, float] = (2.5, 5.0)  # W/m^2 at the look's diffuse level 0.75
    sun_angle_deg: tuple[float, float] = (0.5, 6.0)  # the sun's disc: shadow softness
    sky_strength: tuple[float, float] = (0.4, 1.2)  # at the look's ambient level 0.35
    background_tile_m: tuple[float, float] = (0.12, 0.35)
    stone_tile_m: tuple[float, float] = (0.15, 0.6)
    hue_shift: float = 0.04  # +- of the colour wheel
    saturation: tuple[float, float] = (0.7, 1.3)
    value: tuple[float, float] = (0.8, 1.2)
    roughness: tuple[float, float] = (0.5, 1.0)
    specular: tuple[float, float] = (0.1, 0.5)
    bump: tuple[float, float] = (0.0, 0.4)
    exposure: tuple[float, float] = (-0.3, 0.3)


def _surface(rng: np.random.Generator, texture: Path, tile_range, scale, ranges: BlenderLookRanges) -> dict:
    tile = rng.uniform(*tile_range)
    return {"texture": str(texture), "tile_m": [float(tile / scale[0]), float(tile / scale[1])],
            "rotation_rad": float(rng.uniform(0, 2 * math.pi)), "offset": [float(v) for v in rng.uniform(0, 1, 2)],
            "hue_shift": float(rng.uniform(-ranges.hue_shift, ranges.hue_shift)),
            "saturation": float(rng.uniform(*ranges.saturation)), "value": float(rng.uniform(*ranges.value)),
            "roughness": float(rng.uniform(*ranges.roughness)), "specular": float(rng.uniform(*ranges.specular)),
            "bump": float(rng.uniform(*ranges.bump))}


def describe(scene: dict, camera_position, camera_rotation, mount, textures, seed,
             ranges: BlenderLookRanges | None = None) -> dict:
    """The Blender description of one scene record (after `SceneRenderer.apply`, which set its
    light and look). camera_rotation: 3 x 3, columns the camera's x right, y up, z backward."""
    ranges = ranges or BlenderLookRanges()
    rng = np.random.default_rng([int(v) for v in np.atleast_1d(seed)] + [0xB1E])
    look = scene["look"]
    stance = scene["stones"][1]
    target = np.array([stance["x"], stance["y"], stance["height"]])
    direction = target - np.asarray(scene["light"], float)
    diffuse = np.asarray(look["diffuse_rgb"], float)
    level = float(diffuse.mean())
    background = textures.directory / textures.background[scene["background"]]["file"]
    stone_texture = textures.directory / textures.stone[scene["stone_texture"]]["file"]
    return {
        "camera": {"position": [float(v) for v in camera_position],
                   "rotation": np.asarray(camera_rotation, float).tolist(),
                   "fovy_rad": float(mount.fovy), "render_size": int(mount.render_size),
                   "crop_pixels": int(mount.crop_pixels)},
        "stones": [{"center": [s["x"], s["y"], s["height"] / 2], "size": [s["length"], s["width"], s["height"]]}
                   for s in scene["stones"]],
        "ground": _surface(rng, background, ranges.background_tile_m, look["background_scale"], ranges),
        "stone": _surface(rng, stone_texture, ranges.stone_tile_m, look["stone_scale"], ranges),
        "sun": {"direction": (direction / np.linalg.norm(direction)).tolist(),
                "strength": float(rng.uniform(*ranges.sun_strength) * level / 0.75),
                "colour": (diffuse / max(level, 1e-6)).clip(0, 2).tolist(),
                "angle_rad": float(math.radians(rng.uniform(*ranges.sun_angle_deg))), "shadows": True},
        "sky": {"colour": [0.62, 0.72, 0.86], "strength": float(rng.uniform(*ranges.sky_strength) * look["ambient"] / 0.35)},
        "view_transform": "Filmic" if rng.random() < ranges.filmic_probability else "Standard",
        "exposure": float(rng.uniform(*ranges.exposure)),
        "seed": int(rng.integers(2**31)),
    }


def read_render(path: Path, crop_pixels: int) -> np.ndarray:
    """A worker's square RGB PNG, cropped as the torso camera crops."""
    import cv2

    from atrias_sim.camera import crop_to_camera

    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise BlenderFailed(f"{path}: Blender wrote no readable picture")
    return crop_to_camera(image[:, :, ::-1], crop_pixels)


def render(jobs: list[dict], settings: BlenderSettings | None = None, workers: int = 1, on_done=None,
           blender: str | None = None, timeout_s: float | None = None) -> int:
    """Render jobs ({"scene": description, "out": square PNG path, optional "mode": "mask"}) over
    `workers` Blender processes; skips jobs whose PNG exists. on_done(path) per finished picture.
    Returns how many were rendered."""
    settings = settings or BlenderSettings()
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    blender = blender or find_blender()
    todo = [j for j in jobs if not Path(j["out"]).exists()]
    if not todo:
        return 0
    chunks = [todo[k::workers] for k in range(workers) if todo[k::workers]]
    render_size = {j["scene"]["camera"]["render_size"] for j in todo}
    if len(render_size) != 1:
        raise ValueError(f"one render size per call, got {sorted(render_size)}")
    spec_settings = {**dataclasses.asdict(settings), "render_size": render_size.pop()}
    errors, lock, rendered = [], threading.Lock(), [0]
    with tempfile.TemporaryDirectory(prefix="atrias_blender_") as tmp:
        def run(index, chunk):
            job_file = Path(tmp) / f"jobs_{index}.json"
            job_file.write_text(json.dumps({"settings": spec_settings, "jobs": chunk}))
            command = [blender, "-b", "--factory-startup", "-noaudio", "--python-exit-code", "3",
                       "--python", str(WORKER), "--", str(job_file)]
            process, timer, tail = None, None, []
            try:
                process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                           errors="replace")
                timer = threading.Timer(timeout_s, process.kill) if timeout_s else None
                if timer:
                    timer.start()
                for line in process.stdout:
                    if line.startswith("ATRIAS_BLENDER_DONE "):
                        with lock:
                            rendered[0] += 1
                            if on_done:
                                on_done(line.split(" ", 1)[1].strip())
                    else:
                        tail = (tail + [line.rstrip()])[-30:]
                code = process.wait()
                if code != 0:
                    with lock:
                        errors.append(f"Blender worker {index} exited with {code}:\n" + "\n".join(tail))
            except Exception as error:  # noqa: BLE001 - a thread's error must reach the caller
                with lock:
                    errors.append(f"Blender worker {index} failed: {error!r}")
            finally:
                if timer:
                    timer.cancel()
                if process is not None and process.poll() is None:
                    process.kill()
                    process.wait()

        threads = [threading.Thread(target=run, args=(k, chunk)) for k, chunk in enumerate(chunks)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    if errors:
        raise BlenderFailed("\n".join(errors))
    return rendered[0]
