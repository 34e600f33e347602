"""Photo textures: load the fetched set into a model once, then switch materials per image.

The files come from `scripts/fetch_textures.py` (run by the setup command); their sources and
licenses are in assets/textures/manifest.json.
"""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np

from atrias_sim.camera import dome_light
from atrias_sim.look import Look, LookRanges, LookSetter, finish_image
from atrias_sim.world import ASSETS, stone_geoms

TEXTURE_DIR = ASSETS / "textures"
MANIFEST = TEXTURE_DIR / "manifest.json"


class TexturesMissing(FileNotFoundError):
    pass


# The walk pool: the 12 background and 14 stone textures the walking scene draws from and every
# dataset trains on; "train" widens sod-6's training pool; "held_out" is never trained on.
POOLS = ("walk", "train", "held_out")
POOLS_HELP = ("walk (what every estimator trained on), train (the textures sod-6 adds to it; the walking "
              "network never saw them), held_out (no network trained on them)")


class TextureSet:
    """Background and stone textures of the given pools, as materials `bg_<name>` and
    `stone_<name>` (default: the walk pool, 12 backgrounds and 14 stones)."""

    def __init__(self, directory: Path = TEXTURE_DIR, pools: tuple[str, ...] = ("walk",)):
        unknown = set(pools) - set(POOLS)
        if unknown or not pools:
            raise ValueError(f"texture pools must be among {POOLS}, got {pools}")
        manifest = Path(directory) / "manifest.json"
        if not manifest.exists():
            raise TexturesMissing(
                f"photo textures not found ({manifest} missing): run the setup step "
                "`bash scripts/setup.sh` (it runs scripts/fetch_textures.py)")
        entries = [e for e in json.loads(manifest.read_text())["textures"] if e.get("pool", "walk") in pools]
        self.directory = Path(directory)
        self.pools = tuple(pools)
        self.background = [e for e in entries if e["role"] == "background"]
        self.stone = [e for e in entries if e["role"] == "stone"]
        for entry in entries:
            if not (self.directory / entry["file"]).exists():
                raise TexturesMissing(f"texture {entry['file']} missing: rerun `bash scripts/setup.sh`")
        self._model = None

    def add_to_spec(self, spec: mujoco.MjSpec):
        for role, prefix, repeat in (("background", "bg", (6.0, 6.0)), ("stone", "stone", (1.0, 1.0))):
            for entry in getattr(self, role):
                texture = spec.add_texture()
                texture.name = f"tex_{prefix}_{entry['name']}"
                texture.type = mujoco.mjtTexture.mjTEXTURE_2D
                texture.file = str(self.directory / entry["file"])
                material = spec.add_material()
                material.name = f"{prefix}_{entry['name']}"
                material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = texture.name
                material.texrepeat = repeat
                material.texuniform = role == "background"
                material.specular = 0.1
                material.shininess = 0.1

    def material_ids(self, model: mujoco.MjModel):
        background = [model.material(f"bg_{e['name']}").id for e in self.background]
        stone = [model.material(f"stone_{e['name']}").id for e in self.stone]
        return np.array(background), np.array(stone)


def apply_pair(model: mujoco.MjModel, ground_geom: int, stone_geom_ids, background_material: int, stone_material: int):
    """Switch the ground and every stone to one (background, stone) texture pair (~microseconds)."""
    model.geom_matid[ground_geom] = background_material
    model.geom_matid[list(stone_geom_ids)] = stone_material


class Scenery:
    """Dresses the walking world like the dataset's scenes, so that the torso camera sees what
    the CNN was trained on: one (background, stone) photo-texture pair for the whole walk (drawn
    from the seed unless named) and, before each picture, the light on the dome facing the
    stance stone (paper Sec. IV-A). Rendering only: no physics parameter changes."""

    def __init__(self, model: mujoco.MjModel, textures: TextureSet, seed: int, background: str = "", stone: str = "",
                 light_radius: float = 6.0, looks: LookRanges | None = None):
        """looks: an `atrias_sim.look.LookRanges` to draw each picture's photometric look from
        (shadows, light colour and level, ambient, specular, texture scale, exposure, gamma,
        blur, noise), as the dataset sod-6 does; None keeps the neutral look."""
        self.model = model
        self.rng = np.random.default_rng([seed, 0x5CE7E])  # its own stream: the terrain's draws stay as they were
        # Looks have a stream of their own too: the light positions do not depend on them.
        self.look_rng = np.random.default_rng([seed, 0x100C])
        self.look_ranges = looks
        self.look = Look.neutral()
        background_ids, stone_ids = textures.material_ids(model)
        background_names = [e["name"] for e in textures.background]
        stone_names = [e["name"] for e in textures.stone]
        self.background = self._pick("background", background_names, background)
        self.stone = self._pick("stone", stone_names, stone)
        apply_pair(model, model.geom("ground").id, stone_geoms(model), background_ids[background_names.index(self.background)],
                   stone_ids[stone_names.index(self.stone)])
        self.light = model.light("dome").id
        self.light_radius = light_radius
        self.look_setter = LookSetter(model, self.light, background_ids, stone_ids) if looks is not None else None

    def _pick(self, role: str, names: list[str], wanted: str) -> str:
        if not wanted:
            return names[int(self.rng.integers(len(names)))]
        if wanted not in names:
            raise ValueError(f"unknown {role} texture {wanted!r}; known: {', '.join(names)}")
        return wanted

    def light_on(self, stance_stone, data: mujoco.MjData) -> np.ndarray:
        """Move the light for the next picture; returns its position."""
        target = np.array([stance_stone.x, stance_stone.y, stance_stone.height])
        position = dome_light(self.model, self.light, target, self.rng, radius=self.light_radius)
        if self.look_setter is not None:
            self.look = Look.draw(self.look_rng, self.look_ranges)
            self.look_setter.apply(self.look)
        mujoco.mj_camlight(self.model, data)  # the renderer reads the light from data, not the model
        return position

    def finish(self, image: np.ndarray) -> np.ndarray:
        """What the camera adds after the optics for the current look (nothing for the neutral one)."""
        return finish_image(image, self.look)
