"""Stepping-stone terrain: one column of stones, alternately left and right of the centre line.

Stone i is stepped on by foot i % 2 (stone 0, under the starting stance foot, is on that foot's
side). Distances along the walk (+x) are between stone centres; the paper's ranges are the
defaults. The ground between stones is `stone_height` lower, so a foot that misses falls.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

WALK_STEP_RANGE = (0.45, 0.85)
DATASET_STEP_RANGE = (0.15, 0.95)


class TerrainError(ValueError):
    pass


@dataclasses.dataclass(frozen=True)
class Stone:
    x: float  # centre along the walk [m]
    y: float  # centre across the walk [m], + is left
    length: float  # along the walk [m]
    width: float  # across the walk [m]
    height: float  # top face above the ground [m]

    @property
    def side(self) -> str:
        return "left" if self.y > 0 else "right"

    def contains_x(self, x: float) -> bool:
        return abs(x - self.x) <= self.length / 2


@dataclasses.dataclass(frozen=True)
class TerrainConfig:
    step_length_range: tuple[float, float] = WALK_STEP_RANGE
    lateral_offset_range: tuple[float, float] = (0.30, 0.35)
    stone_length_range: tuple[float, float] = (0.10, 0.20)
    stone_width_range: tuple[float, float] = (0.60, 0.90)
    stone_height: float = 0.15
    first_side: str = "left"

    def validate(self):
        for name in ("step_length_range", "lateral_offset_range", "stone_length_range", "stone_width_range"):
            low, high = getattr(self, name)
            if not (math.isfinite(low) and math.isfinite(high)):
                raise TerrainError(f"{name} must be finite, got {(low, high)}")
            if low <= 0 or high <= 0:
                raise TerrainError(f"{name} must be positive, got {(low, high)}")
            if low > high:
                raise TerrainError(f"{name} is empty: low {low} > high {high}")
        if not (self.stone_height > 0 and math.isfinite(self.stone_height)):
            raise TerrainError(f"stone_height must be positive, got {self.stone_height}")
        if self.first_side not in ("left", "right"):
            raise TerrainError(f"first_side must be 'left' or 'right', got {self.first_side!r}")
        # Consecutive stones are on opposite sides, so the same side's stones are two steps
        # apart: they must not overlap along the walk.
        if 2 * self.step_length_range[0] <= self.stone_length_range[1]:
            raise TerrainError("stones of one side would overlap: 2 x min step length must exceed the max stone length")


@dataclasses.dataclass(frozen=True)
class Terrain:
    stones: tuple[Stone, ...]
    seed: int | None
    config: TerrainConfig

    @property
    def step_lengths(self) -> np.ndarray:
        xs = np.array([s.x for s in self.stones])
        return np.diff(xs)


def generate(n_stones: int, seed: int, config: TerrainConfig | None = None, start_x: float = 0.0) -> Terrain:
    config = config or TerrainConfig()
    config.validate()
    if n_stones < 2:
        raise TerrainError(f"need at least 2 stones, got {n_stones}")
    rng = np.random.default_rng(seed)
    stones = []
    x = start_x
    sign = 1.0 if config.first_side == "left" else -1.0
    for i in range(n_stones):
        if i > 0:
            x += rng.uniform(*config.step_length_range)
        stones.append(Stone(
            x=float(x),
            y=float(sign * rng.uniform(*config.lateral_offset_range)),
            length=float(rng.uniform(*config.stone_length_range)),
            width=float(rng.uniform(*config.stone_width_range)),
            height=config.stone_height,
        ))
        sign = -sign
    return Terrain(stones=tuple(stones), seed=seed, config=config)


def from_stones(stones, config: TerrainConfig | None = None) -> Terrain:
    """A terrain from explicit stones, checked like a generated one."""
    config = config or TerrainConfig()
    stones = tuple(stones)
    if len(stones) < 2:
        raise TerrainError("need at least 2 stones")
    for i, stone in enumerate(stones):
        if min(stone.length, stone.width, stone.height) <= 0:
            raise TerrainError(f"stone {i} has a non-positive size: {stone}")
        if i and stone.x <= stones[i - 1].x:
            raise TerrainError(f"stone {i} is not ahead of stone {i - 1}")
        if i and (stone.y > 0) == (stones[i - 1].y > 0):
            raise TerrainError(f"stones {i - 1} and {i} are on the same side")
        if i >= 2 and stone.x - stone.length / 2 <= stones[i - 2].x + stones[i - 2].length / 2:
            raise TerrainError(f"stones {i - 2} and {i} overlap")
    return Terrain(stones=stones, seed=None, config=config)
