"""Synthetic Outdoor Dataset (paper Sec. IV-A), rendered with the walking simulator's world
builder, materials, light and camera class.

Each sample: a stance stone under the stance foot, 1-5 stones ahead at step lengths drawn from
0.15-0.95 m (alternating sides, 0.30-0.35 m off the centre line, 0.10-0.20 m long, 0.60-0.90 m
wide, 0.15 m high); the camera at an offset from the stance foot drawn from
[-0.15, 0.30] x [-0.10, 0.10] x [0.80, 1.20] m (sod-4: [-0.10, 0.20] along) with the torso
camera's orientation (plus a +-2 deg torso pitch jitter); a light on a 6 m dome facing the
stance stone; a random (background, stone) texture pair; the walks' (neutral) look, or with
preset sod-5-looks a random photometric look of the same scenes (`atrias_sim.look`: shadows,
light colour and intensity, ambient, specular, texture scale, exposure, gamma, blur, sensor
noise). Label: next stone centre minus camera, along +x [m] (sod-4-walk-wide: the first stone
ahead wholly in view).

The next stone's visibility: "whole" (near and far edge of its top face inside the cropped
image), "cut" (only its far edge inside: a short step seen from a camera far ahead of the
foot; kept as a labelled positive from sod-5 on, so the network learns a wide sigma there) or
"out" (redrawn; the first such draw per index is kept as an out-of-view negative).
Samples are seeded one by one (seed, index), so any worker renders any sample identically; the
look has its own stream (seed, index, attempt), so the geometry draws do not depend on it.

Storage: `shard_XXXX.npy` (uint8, N x 223 x 149 x 3) + `shard_XXXX.json` (labels and scene
parameters) + `index.json` (version, seed, splits, shard sizes, checksums).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import multiprocessing as mp
import sys
import time
from pathlib import Path

import mujoco
import numpy as np

from atrias_description.params import load_robot_params
from atrias_perception.network import IMAGE_HEIGHT, IMAGE_WIDTH
from atrias_sim.camera import TorsoCamera, dome_light
from atrias_sim.look import Look, LookRanges, LookSetter, finish_image
from atrias_sim.terrain import DATASET_STEP_RANGE, Stone, TerrainConfig, from_stones
from atrias_sim.textures import TextureSet, apply_pair
from atrias_sim.world import DATASET_CAMERA, DATASET_RIG, build_model, place_stone

# sod-5: camera offsets to 0.30 m ahead of the foot (0.30 m steps), cut next stones as labelled
# positives, photometric looks; sod-4: sod-3's images (the same draws, bit for bit) plus, per
# index, the first scene whose next stone was out of view as a negative, and next-but-one labels;
# sod-3: camera pitched 50 deg down (sod-2: 60); whole next stone in view (sod-1: its centre only)
# sod-6: random looks on every picture, and the widened training pool of photo textures (the walk
# pool plus the "train" pool); its companion sod-6-held-out shows only textures never trained on.
DATASET_VERSION = "sod-6"
SPLITS = {"train": 28_900, "val": 5_100, "test": 6_000}
MAX_STONES = 7  # stance stone, one behind, up to five ahead
SHARD_SIZE = 1000
IN_VIEW_MARGIN_PX = 2
# the in-view boundary's zone: a next stone whose near edge lies this close to the cut row, on
# either side, is at the boundary (stone_contrast's split) or nearly whole (train's "whole_or_nearly_cut")
BOUNDARY_ZONE_PX = 5.0


@dataclasses.dataclass(frozen=True)
class Randomization:
    # camera minus stance foot; at impact the walks measure -0.11 (after 0.90 m steps) to 0.24 m
    # (after 0.25 m steps) along
    camera_x: tuple[float, float] = (-0.15, 0.30)
    camera_y: tuple[float, float] = (-0.10, 0.10)
    camera_z: tuple[float, float] = (0.80, 1.20)
    pitch_jitter_deg: float = 2.0
    # stance stone centre minus stance foot along +x [m]
    stance_offset: tuple[float, float] = (-0.03, 0.03)
    step_length: tuple[float, float] = DATASET_STEP_RANGE
    stones_ahead: tuple[int, int] = (1, 5)
    light_radius: float = 6.0
    keep_cut: bool = True  # a cut next stone is a labelled positive (sod-4: redrawn)
    look: LookRanges | None = None  # None: the neutral look, the walks' (sod-4, sod-5)
    texture_pools: tuple[str, ...] = ("walk",)  # atrias_sim.textures.POOLS
    # "next": the label is camera -> the next stone; "first_whole": camera -> the first stone ahead
    # wholly in view, which is the next one unless that is cut or below the picture (then kept,
    # with the label of the one after: what the walks' fusion expects a picture to read)
    label: str = "next"
    # the backgrounds drawn from, by name (textures.json); () = every background of the pools
    backgrounds: tuple[str, ...] = ()


# sod-5: the walks' look; sod-5-looks: the same scenes (geometry, labels, splits) under random
# looks, for renderer robustness; sod-4: the old distribution (its images, given its seed and
# size), to score estimators on it.
SOD4 = Randomization(camera_x=(-0.10, 0.20), keep_cut=False)
# sod-4-walk: sod-4's look and in-view rule, fresh scenes for the walking estimator, with the foot
# anywhere a walk puts it on the stance stone (walks land up to ~6 cm off its centre; sod-4 drew
# +-3 cm, and with the stone's front 6-10 cm ahead of the foot the walking network reads it as
# the next one) and camera offsets a little past the walks' -0.11..0.20 m at 0.45-0.85 m steps
SOD4_WALK = Randomization(camera_x=(-0.12, 0.22), keep_cut=False, stance_offset=(-0.06, 0.06))
# sod-4-walk-wide: the same, with the camera offsets of 0.30-0.90 m walks (to 0.30 m ahead of the
# foot after a short step) and every scene kept, labelled with its first wholly visible stone
SOD4_WALK_WIDE = dataclasses.replace(SOD4_WALK, camera_x=(-0.12, 0.30), label="first_whole")
# sod-4-walk-snow: sod-4-walk on the snow background only, the one whose test error stood out
# (1.36 cm mean and 9.1 % above 3 cm on sod-4-walk's test split, against 0.74-1.00 cm and 1-5 %
# for the other eleven): a slice the walking network trains on beside sod-4-walk
SOD4_WALK_SNOW = dataclasses.replace(SOD4_WALK, backgrounds=("snow",))
# sod-4-walk-back: sod-4-walk with the camera offsets of a mount 0.10 m further back as well as the
# built one's (-0.21..0.11 m and -0.11..0.22 m at impact over 0.30-0.90 m steps; 3 cm more behind): the
# mount study's fine-tuning set (docs/choices.md), the next stone whole in every scene as in sod-4-walk
SOD4_WALK_BACK = dataclasses.replace(SOD4_WALK, camera_x=(-0.24, 0.22))
PRESETS = {"sod-6": Randomization(look=LookRanges(), texture_pools=("walk", "train")),
           "sod-6-held-out": Randomization(look=LookRanges(), texture_pools=("held_out",)),
           "sod-4-walk": SOD4_WALK, "sod-4-walk-wide": SOD4_WALK_WIDE, "sod-4-walk-snow": SOD4_WALK_SNOW,
           "sod-4-walk-back": SOD4_WALK_BACK,
           "sod-4-stance-wide": dataclasses.replace(SOD4, stance_offset=(-0.10, 0.10)),
           "sod-5": Randomization(), "sod-5-looks": Randomization(look=LookRanges()), "sod-4": SOD4}


class DatasetError(RuntimeError):
    pass


def _placeholder_terrain(config: TerrainConfig):
    # Compiled once with MAX_STONES boxes; each sample moves and resizes them.
    stones = [Stone(x=2.0 * i, y=(0.3 if i % 2 == 0 else -0.3), length=0.15, width=0.7, height=config.stone_height)
              for i in range(MAX_STONES)]
    return from_stones(stones, config)


class SceneRenderer:
    """One MuJoCo world + renderer; draws and renders samples."""

    def __init__(self, randomization: Randomization | None = None):
        self.rand = randomization or Randomization()
        self.params = load_robot_params()
        self.terrain_config = TerrainConfig(step_length_range=self.rand.step_length)
        self.textures = TextureSet(pools=self.rand.texture_pools)
        self.model = build_model(_placeholder_terrain(self.terrain_config), self.textures, dataset_camera=True)
        self.data = mujoco.MjData(self.model)
        self.camera = TorsoCamera(self.model, self.params.camera, camera_name=DATASET_CAMERA)
        self.stone_geoms = [self.model.geom(f"stone_{i}").id for i in range(MAX_STONES)]
        self.ground = self.model.geom("ground").id
        self.light = self.model.light("dome").id
        self.rig_mocap = int(self.model.body_mocapid[self.model.body(DATASET_RIG).id])
        self.background_ids, self.stone_ids = self.textures.material_ids(self.model)
        names = [entry["name"] for entry in self.textures.background]
        unknown = sorted(set(self.rand.backgrounds) - set(names))
        if unknown:
            raise DatasetError(f"backgrounds {unknown} are not in the texture pools {self.rand.texture_pools} "
                               f"(they have {', '.join(names)})")
        # draw() picks among these indices (of background_ids, the scene records' numbering)
        self.allowed_backgrounds = [names.index(name) for name in self.rand.backgrounds] or list(range(len(names)))
        self.base_quat = self.model.cam_quat[self.model.camera(DATASET_CAMERA).id].copy()
        self.model.cam_quat[self.model.camera(DATASET_CAMERA).id] = self.base_quat
        self.looks = LookSetter(self.model, self.light, self.background_ids, self.stone_ids)

    def draw(self, rng: np.random.Generator) -> dict:
        r, c = self.rand, self.terrain_config
        side = 1.0 if rng.random() < 0.5 else -1.0
        stance_x = 0.0
        n_ahead = int(rng.integers(r.stones_ahead[0], r.stones_ahead[1] + 1))
        # [behind, stance (foot near its centre), next (step length from the foot), further ...]
        xs = [stance_x - rng.uniform(*r.step_length), stance_x + rng.uniform(*r.stance_offset),
              stance_x + rng.uniform(*r.step_length)]
        for _ in range(n_ahead - 1):
            xs.append(xs[-1] + rng.uniform(*r.step_length))
        stones = []
        for i, x in enumerate(xs):
            s = side if i % 2 == 1 else -side  # index 1 is the stance stone
            stones.append({"x": float(x), "y": float(s * rng.uniform(*c.lateral_offset_range)),
                           "length": float(rng.uniform(*c.stone_length_range)),
                           "width": float(rng.uniform(*c.stone_width_range)), "height": c.stone_height})
        camera = np.array([stance_x + rng.uniform(*r.camera_x), rng.uniform(*r.camera_y),
                           c.stone_height + rng.uniform(*r.camera_z)])
        return {
            "stones": stones,
            "stance_x": stance_x,
            "step_length": float(xs[2] - stance_x),
            "camera": camera.tolist(),
            "camera_offset": (camera - np.array([stance_x, 0.0, c.stone_height])).tolist(),
            "label": float(xs[2] - camera[0]),
            "pitch_jitter": float(math.radians(rng.uniform(-r.pitch_jitter_deg, r.pitch_jitter_deg))),
            "background": self.allowed_backgrounds[int(rng.integers(len(self.allowed_backgrounds)))],
            "stone_texture": int(rng.integers(len(self.stone_ids))),
            "light_seed": int(rng.integers(2**31)),
        }

    def visibility(self, scene, stone_index: int = 2) -> str:
        """"whole" when the stone's top face (near and far edge) lies inside the cropped image,
        "cut" when only its far edge does, else "out". With an edge cut off, the centre (the
        label) is ambiguous by up to half the stone length (5-10 cm). Stone 2 is the next one,
        3 the one after it."""
        if stone_index >= len(scene["stones"]):
            return "out"
        k = self.camera.intrinsics
        inside = [pixel is not None and IN_VIEW_MARGIN_PX <= pixel[0] < k.width - IN_VIEW_MARGIN_PX
                  and IN_VIEW_MARGIN_PX <= pixel[1] < k.height - IN_VIEW_MARGIN_PX
                  for pixel in self.edge_pixels(scene, stone_index)]
        near, far = inside
        return "whole" if near and far else "cut" if far else "out"

    def edge_pixels(self, scene, stone_index: int) -> list[tuple[float, float] | None]:
        """(u, v) in the cropped image of the stone's near and far top edges where they cross the
        camera's vertical plane (the stone is wide), None for an edge behind the camera. Runs the
        kinematics of the scene last applied."""
        cam_id = self.model.camera(DATASET_CAMERA).id
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)
        rot = self.data.cam_xmat[cam_id].reshape(3, 3)
        stone = scene["stones"][stone_index]
        k = self.camera.intrinsics
        pixels = []
        for x in (stone["x"] - stone["length"] / 2, stone["x"] + stone["length"] / 2):
            point = np.array([x, self.data.cam_xpos[cam_id][1], stone["height"]])
            local = rot.T @ (point - self.data.cam_xpos[cam_id])
            if local[2] >= 0:  # behind the camera (MuJoCo cameras look along -z)
                pixels.append(None)
                continue
            pixels.append((k.cx + k.fx * local[0] / -local[2], k.cy - k.fy * local[1] / -local[2]))
        return pixels

    def near_edge_row(self, scene, stone_index: int) -> float | None:
        """The stone's near edge's image row minus the row the in-view rule cuts at (negative:
        inside the picture) [px], None behind the camera. Applies the scene (the record gains
        the light apply() writes into it)."""
        self.apply(scene)
        near = self.edge_pixels(scene, stone_index)[0]
        return None if near is None else float(near[1] - (self.camera.intrinsics.height - IN_VIEW_MARGIN_PX))

    def _in_view(self, scene, stone_index: int = 2) -> bool:
        return self.visibility(scene, stone_index) == "whole"

    def _label(self, scene):
        """The labels of the stones after the next (camera -> the stone after the next, and the
        one after that: NaN if the scene has none) and whether each is wholly in view."""
        stones = scene["stones"]
        for name, index in (("next_but_one", 3), ("next_but_two", 4)):
            scene[f"{name}_label"] = float(stones[index]["x"] - scene["camera"][0]) if len(stones) > index else math.nan
            scene[f"{name}_in_view"] = self._in_view(scene, index)

    def apply(self, scene):
        m = self.model
        for geom, stone in zip(self.stone_geoms, scene["stones"] + [None] * MAX_STONES):
            place_stone(m, geom, None if stone is None else Stone(**stone))
        apply_pair(m, self.ground, self.stone_geoms, self.background_ids[scene["background"]],
                   self.stone_ids[scene["stone_texture"]])
        self.data.mocap_pos[self.rig_mocap] = scene["camera"]
        half = scene["pitch_jitter"] / 2  # positive jitter pitches the camera further down
        self.data.mocap_quat[self.rig_mocap] = (math.cos(half), 0.0, math.sin(half), 0.0)
        stance = scene["stones"][1]
        light = dome_light(m, self.light, np.array([stance["x"], stance["y"], stance["height"]]),
                           np.random.default_rng(scene["light_seed"]), radius=self.rand.light_radius)
        scene["light"] = light.tolist()
        self.looks.apply(Look(**scene.setdefault("look", dataclasses.asdict(Look.neutral()))))

    def render(self, scene) -> np.ndarray:
        return finish_image(self.camera.render(self.data), Look(**scene["look"]))

    def sample(self, seed: int, index: int, negatives: bool = False):
        """(image, scene) for one dataset index; redraws scenes whose next stone is out of view
        (or cut, without keep_cut).

        With negatives, also (image, scene) of the first redrawn draw, or None: what the in-view
        classifier learns to refuse. The draws, and so the positive, are the same."""
        rng = np.random.default_rng([seed, index])
        negative = None
        accepted = ("whole", "cut") if self.rand.keep_cut else ("whole",)
        for attempt in range(100):
            scene = self.draw(rng)
            look = Look.neutral() if self.rand.look is None else Look.draw(
                np.random.default_rng([seed, index, attempt, 0x100C]), self.rand.look)
            scene["look"] = dataclasses.asdict(look)
            self.apply(scene)
            scene["visibility"] = self.visibility(scene)
            if self.rand.label == "first_whole":
                whole = next((i for i in range(2, len(scene["stones"])) if self._in_view(scene, i)), None)
                keep = whole is not None
                if keep:
                    scene["label_stone"] = whole
                    scene["label"] = float(scene["stones"][whole]["x"] - scene["camera"][0])
            else:
                keep = scene["visibility"] in accepted
            if negatives and negative is None and not keep:
                scene["in_view"] = False
                self._label(scene)
                negative = (self.render(scene), scene)
            if keep:
                scene["redraws"] = attempt
                scene["in_view"] = True
                self._label(scene)
                image = self.render(scene)
                return ((image, scene), negative) if negatives else (image, scene)
        raise DatasetError(f"sample {index}: next stone out of view in 100 draws")


# ---- generation ------------------------------------------------------------------------------
def _render_shard(job):
    out_dir, seed, shard, start, count, preset = job
    renderer = SceneRenderer(PRESETS[preset])
    shape = (renderer.params.camera.image_height, renderer.params.camera.image_width, 3)
    images = np.zeros((count, *shape), np.uint8)
    scenes, negative_images, negative_scenes = [], [], []
    for i in range(count):
        (images[i], scene), negative = renderer.sample(seed, start + i, negatives=True)
        scenes.append(scene)
        if negative is not None:
            negative_images.append(negative[0])
            negative_scenes.append({**negative[1], "index": start + i})
    np.save(out_dir / f"shard_{shard:04d}.npy", images)
    np.save(out_dir / f"neg_{shard:04d}.npy", np.array(negative_images, np.uint8).reshape(-1, *shape))
    (out_dir / f"neg_{shard:04d}.json").write_text(json.dumps({"scenes": negative_scenes}))
    meta = {"version": DATASET_VERSION, "preset": preset, "start": start, "count": count,
            "labels": [s["label"] for s in scenes], "visibility": [s["visibility"] for s in scenes],
            "step_lengths": [s["step_length"] for s in scenes],
            "camera_offsets": [s["camera_offset"] for s in scenes],
            "redraws": int(sum(s["redraws"] for s in scenes)), "negatives": len(negative_scenes), "scenes": scenes}
    (out_dir / f"shard_{shard:04d}.json").write_text(json.dumps(meta))  # written last: marks the shard complete
    return shard, count, meta["redraws"]


def generate(out_dir: Path, total: int, seed: int, workers: int, shard_size: int = SHARD_SIZE,
             splits: dict | None = None, preset: str = "sod-6") -> dict:
    from tqdm import tqdm

    if preset not in PRESETS:
        raise DatasetError(f"unknown preset {preset!r}; known: {', '.join(PRESETS)}")
    out_dir.mkdir(parents=True, exist_ok=True)
    splits = splits or _scaled_splits(total)
    if sum(splits.values()) != total:
        raise DatasetError(f"splits {splits} do not add up to {total} images")
    jobs = [(out_dir, seed, k, start, min(shard_size, total - start), preset)
            for k, start in enumerate(range(0, total, shard_size))]
    done = {}
    started = time.perf_counter()
    # resume: keep finished shards of the same version and preset
    todo = [j for j in jobs if not _shard_complete(out_dir, j[2], j[4], preset)]
    with mp.get_context("spawn").Pool(workers) as pool, tqdm(total=total, unit="img", desc="rendering") as bar:
        bar.update(total - sum(j[4] for j in todo))
        for shard, count, redraws in pool.imap_unordered(_render_shard, todo):
            done[shard] = redraws
            bar.update(count)
    shards = []
    redraw_total = 0
    for _, _, k, start, count, _ in jobs:
        path = out_dir / f"shard_{k:04d}.npy"
        meta = json.loads((out_dir / f"shard_{k:04d}.json").read_text())
        redraw_total += meta["redraws"]
        negatives = out_dir / f"neg_{k:04d}.npy"
        shards.append({"file": path.name, "start": start, "count": count, "bytes": path.stat().st_size,
                       "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
                       "negatives": {"file": negatives.name, "count": meta["negatives"], "bytes": negatives.stat().st_size,
                                     "sha256": hashlib.sha256(negatives.read_bytes()).hexdigest()}})
    index = {"version": DATASET_VERSION, "preset": preset, "seed": seed, "total": total, "splits": splits, "shards": shards,
             "image_shape": [IMAGE_HEIGHT, IMAGE_WIDTH, 3], "out_of_view_redraws": redraw_total,
             "negatives": sum(s["negatives"]["count"] for s in shards),
             "randomization": dataclasses.asdict(PRESETS[preset]),
             "generation_wall_time_s": time.perf_counter() - started, "workers": workers}
    (out_dir / "index.json").write_text(json.dumps(index, indent=1))
    return index


def _scaled_splits(total: int) -> dict:
    full = sum(SPLITS.values())
    train = int(round(total * SPLITS["train"] / full))
    val = int(round(total * SPLITS["val"] / full))
    return {"train": train, "val": val, "test": total - train - val}


def _shard_complete(out_dir: Path, shard: int, count: int, preset: str) -> bool:
    path, meta = out_dir / f"shard_{shard:04d}.npy", out_dir / f"shard_{shard:04d}.json"
    negatives = out_dir / f"neg_{shard:04d}.npy"
    if not (path.exists() and meta.exists() and negatives.exists()):
        return False
    try:
        written = json.loads(meta.read_text())
        return (np.load(path, mmap_mode="r").shape[0] == count and written.get("version") == DATASET_VERSION
                and written.get("preset") == preset)
    except (ValueError, OSError):
        return False


# ---- loading ---------------------------------------------------------------------------------
class _Filler:
    """One uint8 array of `total` pictures, filled shard by shard in order."""

    def __init__(self, total: int):
        self.total, self.filled, self._array = total, 0, None

    def add(self, shard: np.ndarray):
        if self._array is None:
            self._array = np.empty((self.total, *shard.shape[1:]), np.uint8)
        if self.filled + len(shard) > self.total:
            raise DatasetError(f"the shards hold more pictures than the index's {self.total}")
        self._array[self.filled:self.filled + len(shard)] = shard
        self.filled += len(shard)

    def array(self, like: np.ndarray | None = None) -> np.ndarray:
        if self._array is None:  # no shard (a dataset without negatives)
            return np.zeros((0, *(like.shape[1:] if like is not None else ())), np.uint8)
        if self.filled != self.total:
            raise DatasetError(f"the shards hold {self.filled} pictures, the index {self.total}")
        return self._array


MOUNT_PITCH_RAD = load_robot_params().camera.pitch_down


def camera_pitch(scene: dict) -> float:
    """The camera's optical axis below the horizontal [rad] in a scene record: the mount's pitch
    and the record's torso pitch jitter (positive pitches further down, SceneRenderer.apply)."""
    return MOUNT_PITCH_RAD + float(scene.get("pitch_jitter", 0.0))


def camera_pitches(scenes: list[dict]) -> np.ndarray:
    return np.array([camera_pitch(scene) for scene in scenes], dtype=np.float32)


class SODataset:
    """Loads a generated dataset into RAM (uint8) and checks every shard against the index."""

    def __init__(self, directory: Path, downsample: int = 1):
        """downsample: each shard's pictures resized as it loads (inference.downsample_images), for
        a slice that only trains at 112 x 75: a quarter of the memory of the full-size pictures."""
        self.directory = Path(directory)
        if downsample != 1:
            from atrias_perception.inference import downsample_images
        else:
            def downsample_images(images, _factor):
                return images
        index_path = self.directory / "index.json"
        if not index_path.exists():
            raise DatasetError(f"{index_path} not found: generate the dataset with `make dataset`")
        self.index = json.loads(index_path.read_text())
        labels, step_lengths, offsets, scenes = [], [], [], []
        negative_scenes = []
        # Each shard is copied into one array sized from the index as it loads: a list of shards
        # joined at the end would hold the dataset twice for a moment (2 x 6 GB for sod-4-walk).
        images = _Filler(sum(int(shard["count"]) for shard in self.index["shards"]))
        negative_images = _Filler(sum(int(shard["negatives"]["count"]) for shard in self.index["shards"]
                                      if "negatives" in shard))
        for shard in self.index["shards"]:
            images.add(downsample_images(self._load_array(self.directory / shard["file"], shard["bytes"], shard["count"]),
                                         downsample))
            meta = json.loads((self.directory / shard["file"]).with_suffix(".json").read_text())
            labels += meta["labels"]
            step_lengths += meta["step_lengths"]
            offsets += meta["camera_offsets"]
            scenes += meta["scenes"]
            if "negatives" in shard:  # sod-4 on
                entry = shard["negatives"]
                negative_images.add(downsample_images(
                    self._load_array(self.directory / entry["file"], entry["bytes"], entry["count"]), downsample))
                negative_scenes += json.loads((self.directory / entry["file"]).with_suffix(".json").read_text())["scenes"]
        self.images = images.array()
        self.labels = np.asarray(labels, dtype=np.float32)
        self.step_lengths = np.asarray(step_lengths, dtype=np.float32)
        self.camera_offsets = np.asarray(offsets, dtype=np.float32)
        self.camera_pitches = camera_pitches(scenes)
        self.scenes = scenes
        splits = self.index["splits"]
        edges = np.cumsum([0, splits["train"], splits["val"], splits["test"]])
        self.split_slices = {name: slice(int(edges[i]), int(edges[i + 1])) for i, name in enumerate(("train", "val", "test"))}
        # Out-of-view negatives (sod-4): each belongs to the split of the index it was drawn for.
        self.negative_images = negative_images.array(like=self.images)
        self.negative_scenes = negative_scenes
        self.negative_split = np.array([self._split_of(scene["index"]) for scene in negative_scenes], dtype=object)

    def _split_of(self, index: int) -> str:
        return next(name for name, s in self.split_slices.items() if s.start <= index < s.stop)

    @staticmethod
    def _load_array(path: Path, size: int, count: int) -> np.ndarray:
        if not path.exists():
            raise DatasetError(f"shard {path} is missing")
        if path.stat().st_size != size:
            raise DatasetError(f"shard {path} is truncated: {path.stat().st_size} bytes, index says {size}")
        try:
            array = np.load(path)
        except ValueError as error:
            raise DatasetError(f"shard {path} is corrupt: {error}") from error
        if array.shape[0] != count or array.dtype != np.uint8:
            raise DatasetError(f"shard {path} holds {array.shape} {array.dtype}, index says {count} uint8")
        return array

    def poses(self, name: str) -> np.ndarray:
        """(N, 3) camera minus stance toe, forward and up [m], and the camera's pitch below the
        horizontal [rad] of the split's positives: what a network with pose inputs reads beside
        each image (walks get it from the encoders); a network reads the first pose_inputs."""
        s = self.split_slices[name]
        return np.ascontiguousarray(np.column_stack([self.camera_offsets[s][:, [0, 2]], self.camera_pitches[s]]))

    def next_but_one_split(self, name: str, with_poses: bool = False):
        """(images, camera -> the stone after the next [m]) of the split's positives where that
        stone is wholly in view: what the second look trains on (and their poses)."""
        return self.later_stone_split(name, "next_but_one", with_poses)

    def later_stone_split(self, name: str, stone: str, with_poses: bool = False):
        """next_but_one_split for stone "next_but_one" or "next_but_two" (the one after that: the
        third look; datasets labelled since session 15 have it)."""
        s = self.split_slices[name]
        if stone not in ("next_but_one", "next_but_two"):
            raise ValueError(f"unknown stone {stone!r}: next_but_one or next_but_two")
        if stone == "next_but_two" and len(self.scenes[s]) and "next_but_two_label" not in self.scenes[s][0]:
            raise DatasetError(f"{self.directory} has no next_but_two labels: it was made before they were "
                               "(regenerate it with its make target, e.g. `make dataset-walk`)")
        labels = self.later_stone_labels(name, stone)
        keep = np.isfinite(labels)
        if with_poses:
            return self.images[s][keep], labels[keep], self.poses(name)[keep]
        return self.images[s][keep], labels[keep]

    def later_stone_labels(self, name: str, stone: str) -> np.ndarray:
        """Camera -> `stone` [m] for each positive of the split, NaN where it is not wholly in view."""
        return np.array([sc.get(f"{stone}_label", np.nan) if sc.get(f"{stone}_in_view") else np.nan
                         for sc in self.scenes[self.split_slices[name]]], dtype=np.float32)

    def seeing_split(self, name: str):
        """What the seeing heads train on, positives then negatives of the split: images, in-view
        flags, next-but-one labels [m] (NaN where that stone is not wholly in view or absent)."""
        s = self.split_slices[name]
        keep = self.negative_split == name
        positives, negatives = self.scenes[s], [scene for scene, k in zip(self.negative_scenes, keep) if k]

        def next_but_one(scenes):
            return np.array([sc["next_but_one_label"] if sc.get("next_but_one_in_view") else np.nan for sc in scenes],
                            dtype=np.float32)

        images = np.concatenate([self.images[s], self.negative_images[keep]])
        in_view = np.concatenate([np.ones(len(positives), bool), np.zeros(len(negatives), bool)])
        return images, in_view, np.concatenate([next_but_one(positives), next_but_one(negatives)])

    def split(self, name: str):
        if name not in self.split_slices:
            raise ValueError(f"unknown split {name!r}; this dataset has {sorted(self.split_slices)}")
        s = self.split_slices[name]
        return self.images[s], self.labels[s]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("data/sod"))
    parser.add_argument("--total", type=int, default=sum(SPLITS.values()))
    parser.add_argument("--seed", type=int, default=2017)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--shard-size", type=int, default=SHARD_SIZE)
    parser.add_argument("--preset", choices=sorted(PRESETS), default="sod-6",
                        help="sod-6 (default: random looks, widened texture pool), sod-6-held-out (textures never "
                             "trained on), sod-5 (the walks' look), sod-5-looks (sod-5's scenes, random looks) or "
                             "sod-4's distribution")
    parser.add_argument("--test-only", action="store_true", help="every image in the test split")
    args = parser.parse_args(argv)
    if args.total < 1:
        parser.error(f"--total must be at least 1, got {args.total}")
    splits = {"train": 0, "val": 0, "test": args.total} if args.test_only else None
    index = generate(args.out, args.total, args.seed, args.workers, args.shard_size, splits, args.preset)
    size = sum(s["bytes"] for s in index["shards"])
    print(json.dumps({"images": index["total"], "splits": index["splits"], "bytes": size,
                      "wall_time_s": round(index["generation_wall_time_s"], 1),
                      "out_of_view_redraws": index["out_of_view_redraws"], "dir": str(args.out)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
