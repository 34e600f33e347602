"""The photometric look of one picture: light, shadows, texture scale, exposure, blur, noise.

A `Look` is drawn from `LookRanges` with its own random stream and stored with the scene record,
so any renderer can reproduce it. `apply_look` sets the MuJoCo model (light, headlight,
materials); `finish_image` applies what a camera adds after the optics (exposure, gamma, blur,
sensor noise). `Look.neutral()` is the look of the walks and of the datasets before sod-5:
applying it changes nothing.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import mujoco
import numpy as np


@dataclasses.dataclass(frozen=True)
class LookRanges:
    shadow_probability: float = 0.5
    diffuse: tuple[float, float] = (0.45, 1.0)  # dome light intensity (grey level)
    tint: float = 0.08  # +- per colour channel, relative
    ambient: tuple[float, float] = (0.2, 0.5)  # headlight ambient
    specular: tuple[float, float] = (0.0, 0.3)  # dome light specular
    texture_scale: tuple[float, float] = (0.7, 1.4)  # texture repeats, x and y drawn apart
    gain: tuple[float, float] = (0.85, 1.15)  # exposure
    gamma: tuple[float, float] = (0.8, 1.25)
    blur_probability: float = 0.3
    blur_sigma_px: tuple[float, float] = (0.3, 1.0)
    noise_std: tuple[float, float] = (0.0, 4.0)  # sensor noise [8-bit levels]


@dataclasses.dataclass(frozen=True)
class Look:
    shadows: bool
    diffuse_rgb: tuple[float, float, float]
    ambient: float
    specular: float
    background_scale: tuple[float, float]
    stone_scale: tuple[float, float]
    gain: float
    gamma: float
    blur_sigma_px: float
    noise_std: float
    noise_seed: int

    @staticmethod
    def neutral() -> Look:
        # scene.xml's light and headlight, the textures' own repeats, an untouched image
        return Look(False, (0.75, 0.75, 0.72), 0.35, 0.1, (1.0, 1.0), (1.0, 1.0), 1.0, 1.0, 0.0, 0.0, 0)

    @staticmethod
    def draw(rng: np.random.Generator, ranges: LookRanges) -> Look:
        level = rng.uniform(*ranges.diffuse)
        tint = 1.0 + rng.uniform(-ranges.tint, ranges.tint, 3)
        blur = rng.uniform(*ranges.blur_sigma_px) if rng.random() < ranges.blur_probability else 0.0
        return Look(shadows=bool(rng.random() < ranges.shadow_probability),
                    diffuse_rgb=tuple(float(v) for v in np.clip(level * tint, 0.0, 1.0)),
                    ambient=float(rng.uniform(*ranges.ambient)), specular=float(rng.uniform(*ranges.specular)),
                    background_scale=tuple(float(v) for v in rng.uniform(*ranges.texture_scale, 2)),
                    stone_scale=tuple(float(v) for v in rng.uniform(*ranges.texture_scale, 2)),
                    gain=float(rng.uniform(*ranges.gain)), gamma=float(rng.uniform(*ranges.gamma)),
                    blur_sigma_px=float(blur), noise_std=float(rng.uniform(*ranges.noise_std)),
                    noise_seed=int(rng.integers(2**31)))


class LookSetter:
    """Applies looks to one model; remembers the model's own texture repeats to scale from."""

    def __init__(self, model: mujoco.MjModel, light: int, background_materials, stone_materials):
        self.model = model
        self.light = light
        self.background = np.asarray(background_materials)
        self.stone = np.asarray(stone_materials)
        self.base_repeat = model.mat_texrepeat.copy()

    def apply(self, look: Look):
        m = self.model
        m.light_castshadow[self.light] = look.shadows
        m.light_diffuse[self.light] = look.diffuse_rgb
        m.light_specular[self.light] = (look.specular,) * 3
        m.vis.headlight.ambient[:] = look.ambient
        m.mat_texrepeat[self.background] = self.base_repeat[self.background] * look.background_scale
        m.mat_texrepeat[self.stone] = self.base_repeat[self.stone] * look.stone_scale


def finish_image(image: np.ndarray, look: Look) -> np.ndarray:
    """Exposure, gamma, blur and sensor noise on a rendered uint8 RGB image (a copy)."""
    if look.gain == 1.0 and look.gamma == 1.0 and look.blur_sigma_px == 0.0 and look.noise_std == 0.0:
        return image
    out = image.astype(np.float32) / 255.0
    out = np.clip(out * look.gain, 0.0, 1.0) ** look.gamma
    if look.blur_sigma_px > 0.0:
        size = 2 * math.ceil(3 * look.blur_sigma_px) + 1
        out = cv2.GaussianBlur(out, (size, size), look.blur_sigma_px)
    out = out * 255.0
    if look.noise_std > 0.0:
        out += np.random.default_rng(look.noise_seed).normal(0.0, look.noise_std, out.shape).astype(np.float32)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)
