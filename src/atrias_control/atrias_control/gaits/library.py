"""The gait library: optimized steps on a (previous, next) step-length grid, and bilinear
interpolation of their Bezier coefficients (the paper's four-corner scheme when the grid has
two values per axis; piecewise bilinear over the cells when it has more).

Regenerate with `python -m atrias_control.gaits.library build` (`make gaits`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

DEFAULT_LIBRARY_FILE = Path(__file__).with_name("gait_library.json")
FORMAT_VERSION = 1


@dataclasses.dataclass(frozen=True)
class Gait:
    """What the controller needs for one step."""

    alpha: np.ndarray  # (4, 6)
    theta_start: float
    theta_end: float
    duration: float
    previous_step_length: float  # as looked up: clamped into the library range
    step_length: float
    clamped: int = 0  # how many of the two step lengths asked for lay outside the range and were clamped


class StepLengthOutOfRange(UserWarning):
    pass


class GaitLibrary:
    def __init__(self, grid: np.ndarray, alpha: np.ndarray, theta_start: np.ndarray,
                 theta_end: np.ndarray, duration: np.ndarray, metadata: dict | None = None):
        self.grid = np.asarray(grid, dtype=float)
        self.alpha = np.asarray(alpha, dtype=float)  # (n, n, 4, 6), index [previous, next]
        self.theta_start = np.asarray(theta_start, dtype=float)
        self.theta_end = np.asarray(theta_end, dtype=float)
        self.duration = np.asarray(duration, dtype=float)
        self.metadata = metadata or {}
        n = len(self.grid)
        if n < 2 or np.any(np.diff(self.grid) <= 0):
            raise ValueError("gait library grid must hold at least two increasing step lengths")
        if self.alpha.shape[:2] != (n, n):
            raise ValueError(f"gait library alpha has shape {self.alpha.shape}, grid has {n} values")

    @property
    def step_length_min(self) -> float:
        return float(self.grid[0])

    @property
    def step_length_max(self) -> float:
        return float(self.grid[-1])

    def check_range(self, low: float, high: float, names=("low", "high")):
        """Refuse a step-length range the library cannot walk (ValueError naming the bound)."""
        if not (math.isfinite(low) and math.isfinite(high)):
            raise ValueError(f"{names[0]} and {names[1]} must be finite, got {low}, {high}")
        if low >= high:
            raise ValueError(f"{names[0]} ({low}) must be below {names[1]} ({high})")
        # name each bound that is out, so a user knows which argument to change
        lowest, highest = self.step_length_min, self.step_length_max
        outside = [f"{name} {value} m" for name, value in zip(names, (low, high)) if not lowest <= value <= highest]
        if outside:
            verb = "lies" if len(outside) == 1 else "lie"
            raise ValueError(f"{' and '.join(outside)} {verb} outside the gait library's {lowest}-{highest} m")

    def clamp(self, step_length: float) -> float:
        """Clamp into the library range (never extrapolate; `gait` says how many it clamped)."""
        if not math.isfinite(step_length):
            raise ValueError(f"step length must be finite, got {step_length}")
        return min(max(step_length, self.step_length_min), self.step_length_max)

    def _cell(self, value: float):
        i = int(np.clip(np.searchsorted(self.grid, value, side="right") - 1, 0, len(self.grid) - 2))
        t = (value - self.grid[i]) / (self.grid[i + 1] - self.grid[i])
        return i, float(t)

    def gait(self, previous_step_length: float, step_length: float) -> Gait:
        """Bilinear interpolation of the gait for (previous, next) step lengths, each clamped into
        the library range (the gait's `clamped` counts them)."""
        lp, ln = self.clamp(previous_step_length), self.clamp(step_length)
        i, ti = self._cell(lp)
        j, tj = self._cell(ln)
        weights = ((i, j, (1 - ti) * (1 - tj)), (i + 1, j, ti * (1 - tj)),
                   (i, j + 1, (1 - ti) * tj), (i + 1, j + 1, ti * tj))

        def mix(table):
            return sum(w * table[a, b] for a, b, w in weights)

        return Gait(alpha=mix(self.alpha), theta_start=float(mix(self.theta_start)),
                    theta_end=float(mix(self.theta_end)), duration=float(mix(self.duration)),
                    previous_step_length=lp, step_length=ln,
                    clamped=int(lp != previous_step_length) + int(ln != step_length))

    # ---- persistence ---------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path | None = None) -> GaitLibrary:
        path = Path(path) if path is not None else DEFAULT_LIBRARY_FILE
        if not path.exists():
            raise FileNotFoundError(f"gait library {path} not found: run `make gaits` to build it")
        data = json.loads(path.read_text(encoding="utf-8"))
        if data.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"gait library {path} has format {data.get('format_version')}, expected {FORMAT_VERSION}")
        gaits = data["gaits"]
        grid = np.array(data["grid"])
        n = len(grid)
        alpha = np.zeros((n, n, 4, 6))
        th0, th1, dur = np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n))
        start_q, start_dq = np.zeros((n, n, 5)), np.zeros((n, n, 5))
        for entry in gaits:
            a, b = entry["index"]
            alpha[a, b] = entry["alpha"]
            start_q[a, b] = np.asarray(entry["q"])[:, 0]
            start_dq[a, b] = np.asarray(entry["dq"])[:, 0]
            th0[a, b], th1[a, b], dur[a, b] = entry["theta_start"], entry["theta_end"], entry["duration"]
        metadata = {k: v for k, v in data.items() if k != "gaits"}
        metadata["gaits"] = [{k: v for k, v in g.items() if k not in ("alpha", "q", "dq", "u")} for g in gaits]
        library = cls(grid, alpha, th0, th1, dur, metadata)
        library.raw = data
        library._start_q, library._start_dq = start_q, start_dq
        return library

    def start_state(self, previous_step_length: float, step_length: float):
        """Interpolated post-impact state (q5, dq5) of the optimized orbits, to start a walk."""
        i, ti = self._cell(min(max(previous_step_length, self.step_length_min), self.step_length_max))
        j, tj = self._cell(min(max(step_length, self.step_length_min), self.step_length_max))
        w = ((i, j, (1 - ti) * (1 - tj)), (i + 1, j, ti * (1 - tj)), (i, j + 1, (1 - ti) * tj), (i + 1, j + 1, ti * tj))
        q = sum(wk * self._start_q[a, b] for a, b, wk in w)
        dq = sum(wk * self._start_dq[a, b] for a, b, wk in w)
        # Put the interpolated state on the interpolated gait's zero dynamics (y = 0, dy = 0),
        # keeping its phase rate: H0 q = alpha[:, 0], theta(q) = theta_start.
        from atrias_control.gaits import bezier
        from atrias_description.model import H0, H_THETA

        gait = self.gait(previous_step_length, step_length)
        rows = np.vstack([H0, H_THETA])
        q = np.linalg.solve(rows, np.concatenate([gait.alpha[:, 0], [gait.theta_start]]))
        theta_rate = float(H_THETA @ dq)
        _, dhd, _ = bezier.derivatives(gait.alpha, 0.0)
        dq = np.linalg.solve(rows, np.concatenate([dhd * theta_rate / (gait.theta_end - gait.theta_start), [theta_rate]]))
        return q, dq


def build(grid: list[float], out: Path, nodes: int) -> dict:
    from tqdm import tqdm

    from atrias_control.gaits.optimize import GaitOptimizer, OptimizerSettings
    from atrias_description.model import PlanarAtriasModel
    from atrias_description.params import DEFAULT_PARAMS_FILE, dynamics_fingerprint

    model = PlanarAtriasModel()
    settings = OptimizerSettings(nodes=nodes)
    optimizer = GaitOptimizer(model, settings)
    n = len(grid)
    # Each unordered pair (a, b) is one 2-step orbit: step 1 (length a after b) fills corner
    # [b, a], step 2 (length b after a) fills corner [a, b]. Solve from the middle outwards so
    # each orbit warm-starts from a solved neighbour.
    pairs = sorted(((a, b) for a in range(n) for b in range(a, n)),
                   key=lambda ab: (abs(grid[ab[0]] - grid[ab[1]]), abs(grid[ab[0]] + grid[ab[1]] - grid[0] - grid[-1])))
    solved: dict[tuple[int, int], object] = {}
    entries = []
    started = time.perf_counter()
    bar = tqdm(pairs, desc="gait orbits", unit="orbit", file=sys.stdout)
    for a, b in bar:
        warm = None
        if solved:
            near = min(solved, key=lambda ab: abs(grid[ab[0]] - grid[a]) + abs(grid[ab[1]] - grid[b]))
            warm = solved[near]
        orbit = optimizer.solve(grid[a], grid[b], warm=warm)
        if not orbit.success and warm is not None:
            retry = optimizer.solve(grid[a], grid[b], warm=None)
            if retry.success or retry.max_constraint_violation < orbit.max_constraint_violation:
                orbit = retry
        solved[(a, b)] = orbit
        bar.write(f"  orbit ({grid[a]:.3f}, {grid[b]:.3f}) m: {orbit.status}, {orbit.iterations} iterations, "
                  f"{orbit.wall_time_s:.1f} s, max violation {orbit.max_constraint_violation:.2e}, cost {orbit.cost:.3f}")
        for step, index in ((orbit.steps[0], (b, a)), (orbit.steps[1], (a, b))):
            entries.append({
                "index": list(index),
                "previous_step_length": step.previous_step_length,
                "step_length": step.step_length,
                "orbit": [grid[a], grid[b]],
                "status": orbit.status,
                "success": orbit.success,
                "iterations": orbit.iterations,
                "wall_time_s": orbit.wall_time_s,
                "max_constraint_violation": orbit.max_constraint_violation,
                "cost": orbit.cost,
                "duration": step.duration,
                "theta_start": step.theta_start,
                "theta_end": step.theta_end,
                "alpha": step.alpha.tolist(),
                "max_abs_torque": float(np.max(np.abs(step.u))),
                "min_vertical_grf": float(np.min(step.grf[1])),
                "max_friction_ratio": float(np.max(np.abs(step.grf[0] / step.grf[1]))),
                "impact_impulse": step.impact_impulse.tolist(),
                "q": step.q.tolist(),
                "dq": step.dq.tolist(),
                "u": step.u.tolist(),
            })
    # A diagonal orbit (a, a) fills [a, a] twice; keep the second (step 2) entry.
    unique = {tuple(e["index"]): e for e in entries}
    data = {
        "format_version": FORMAT_VERSION,
        "grid": list(grid),
        "nodes": nodes,
        "optimizer_settings": dataclasses.asdict(settings),
        "robot_params_file": DEFAULT_PARAMS_FILE.name,
        "robot_dynamics_fingerprint": dynamics_fingerprint(model.params),
        "total_wall_time_s": time.perf_counter() - started,
        "command": "python -m atrias_control.gaits.library build --grid " + ",".join(f"{g:g}" for g in grid)
                   + f" --nodes {nodes}",
        "gaits": [unique[(a, b)] for a in range(n) for b in range(n)],
    }
    out.write_text(json.dumps(data, indent=1), encoding="utf-8")
    return data


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="optimize every orbit of the grid and write the library")
    b.add_argument("--grid", default="0.2,0.9", help="comma-separated step lengths [m]")
    b.add_argument("--nodes", type=int, default=20)
    b.add_argument("--out", type=Path, default=DEFAULT_LIBRARY_FILE)
    args = parser.parse_args(argv)
    grid = sorted(float(v) for v in args.grid.split(","))
    data = build(grid, args.out, args.nodes)
    failed = [g["index"] for g in data["gaits"] if not g["success"]]
    print(json.dumps({"grid": grid, "gaits": len(data["gaits"]), "failed": failed,
                      "total_wall_time_s": round(data["total_wall_time_s"], 1)}))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
