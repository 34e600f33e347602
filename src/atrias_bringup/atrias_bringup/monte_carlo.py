"""`make eval-mc`: vision in the loop without ROS, one process per seed, seeds in parallel.

Each walk calls the library code the graph's nodes call, in the graph's order: the simulator's
`take_view` at each impact (light on its dome, torso camera, encoders at the exposure), the
estimator's `estimate_step` (camera offset, CNN, seeing heads, fusion of two looks), the controller's
`StepStarter` (rigid impact map, gait blend, clamp counting, retake-then-halt without a usable
estimate) and `IOLinearizingController.compute` every tick. In lockstep the graph's numbers are
the same to the last digit (tests/test_walk.py checks it on a short walk).

Seeds run as Ray tasks: a local Ray instance with `--workers` CPUs by default, an existing
cluster with `--address`. Last line: JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from atrias_control.policy import DEFAULT_HOLD_TICKS, hold_policy
from atrias_control.stepping import HALT, START_PREVIOUS_STEP_M, StepStarter, initial_state
from atrias_interfaces.joints import JOINT_NAMES, stance_swing_to_motors
from atrias_perception.estimator import (
    DEFAULT_FUSION,
    DEFAULT_NEAR_CAMERA,
    DEFAULT_WEIGHTS,
    FUSION_KINDS,
    MAX_USABLE_SIGMA_M,
    NEAR_CAMERA_MODES,
    SECOND_LOOK_WEIGHTS,
    SEEING_TRUNK_WEIGHTS,
    SEEING_WEIGHTS,
    THIRD_LOOK_WEIGHTS,
    StepLengthEstimator,
    camera_x,
    check_near_camera_mode,
    estimate_step,
    lowest_visible_ahead,
    make_fusion,
)
from atrias_sim.terrain import TerrainConfig
from atrias_sim.textures import POOLS as TEXTURE_POOLS
from atrias_sim.textures import POOLS_HELP


@dataclasses.dataclass(frozen=True)
class WalkSettings:
    steps: int
    low: float
    high: float
    weights: str = str(DEFAULT_WEIGHTS)
    seeing: str = ""  # the in-view and next-but-one heads (estimator.SEEING_WEIGHTS); "" = none
    second_look: str = str(SECOND_LOOK_WEIGHTS)  # the next-but-one network LookFusion folds in; "" = none
    third_look: str = ""  # the network of the stone after that (train PRESET=third_look_walk); "" = none
    fusion: str = DEFAULT_FUSION  # estimator.make_fusion: estimator.FUSION_KINDS
    max_sigma_m: float = MAX_USABLE_SIGMA_M  # estimator.estimate_step: a less certain estimate is invalid
    mirror_average: bool = True
    decline: bool = True  # the torso network declines what it cannot see, where its weights carry a limit
    max_retakes: int = 2
    footstep_correction: bool = True
    background: str = ""  # texture pair by name; "" = drawn from the seed, as the simulator node does
    stone: str = ""
    # the photo textures the pair is drawn from (atrias_sim.textures.POOLS, POOLS_HELP)
    texture_pool: str = "walk"
    looks: bool = False  # each picture under a random look (the simulator's look_randomization)
    # "perception": walk on the estimates; "truth": walk on the true step lengths and only record
    # what the estimator says (the sensitivity study: the walk outlives the estimator's errors)
    control: str = "perception"
    # truth only: step onto the true step length plus a Gaussian error of this sigma [m], drawn per
    # step from the walk's seed (the controller's tolerance of perception error: `make tolerance`)
    error_sigma_m: float = 0.0
    camera_shift_m: tuple[float, float] = (0.0, 0.0)  # the torso camera moved forward / up on its mount
    start_previous_step_m: float = START_PREVIOUS_STEP_M  # stepping.initial_state; 0: the first step's own
    # the controller's law every this many ticks, its first-order expansion in between
    # (atrias_control.policy, the controller node's `policy_ticks`); 1: the law every tick
    policy_ticks: int = DEFAULT_HOLD_TICKS
    # keep every picture's own looks (before any fusion) with the true stones in the result's
    # "looks": what fusion_study replays (walk with fusion "none" and control "truth" for that)
    record_looks: bool = False
    # the near depth camera (estimator.NEAR_CAMERA_MODES): "off", "fill" or "fuse"
    near_camera: str = DEFAULT_NEAR_CAMERA
    # the near camera's noise stress: its depth noise times this, its dropout share this (None: the mount's)
    near_noise_scale: float = 1.0
    near_dropout: float | None = None


def walk_vision(seed: int, settings: WalkSettings, on_step=None) -> dict:
    """One vision-in-the-loop walk. Returns the outcome and one row per step walked."""
    if settings.error_sigma_m and settings.control != "truth":
        raise ValueError("error_sigma_m perturbs the true step lengths: it needs control 'truth'")
    if not (math.isfinite(settings.error_sigma_m) and settings.error_sigma_m >= 0):
        raise ValueError(f"error_sigma_m must be finite and >= 0, got {settings.error_sigma_m}")
    check_near_camera_mode(settings.near_camera)
    if not (math.isfinite(settings.near_noise_scale) and settings.near_noise_scale >= 0):
        raise ValueError(f"near_noise_scale must be finite and >= 0, got {settings.near_noise_scale}")
    if settings.near_dropout is not None and not 0 <= settings.near_dropout < 1:
        raise ValueError(f"near_dropout must be in [0, 1), got {settings.near_dropout}")
    from atrias_control.gaits.library import GaitLibrary
    from atrias_description.model import PlanarAtriasModel
    from atrias_description.params import load_robot_params
    from atrias_sim.camera import NearDepthCamera, TorsoCamera
    from atrias_sim.look import LookRanges
    from atrias_sim.simulator import AtriasSimulator, Fall, Impact
    from atrias_sim.terrain import generate
    from atrias_sim.textures import Scenery, TextureSet
    from atrias_sim.view import take_view

    started = time.perf_counter()
    terrain = generate(settings.steps + 2, seed, TerrainConfig(step_length_range=(settings.low, settings.high)))
    textures = TextureSet(pools=(settings.texture_pool,))
    sim = AtriasSimulator(terrain, textures=textures)
    scenery = Scenery(sim.model, textures, seed, settings.background, settings.stone,
                      looks=LookRanges() if settings.looks else None)
    library = GaitLibrary.load()
    first = terrain.stones[1].x - terrain.stones[0].x
    sim.reset(*initial_state(library, first, settings.start_previous_step_m), stance=terrain.stones[0].side)
    params = load_robot_params()
    if settings.camera_shift_m != (0.0, 0.0):  # the simulator's camera and the estimator's kinematics alike
        forward, up = settings.camera_shift_m
        params = dataclasses.replace(params, camera=dataclasses.replace(params.camera, forward=params.camera.forward + forward,
                                                                        up=params.camera.up + up))
        sim.model.cam_pos[sim.model.camera("torso_camera").id] += (forward, 0.0, up)
        mujoco_forward(sim)
    camera = TorsoCamera(sim.model, params.camera)
    mount = params.near_camera
    mount = dataclasses.replace(mount, noise_base_m=mount.noise_base_m * settings.near_noise_scale,
                                noise_per_m2=mount.noise_per_m2 * settings.near_noise_scale,
                                dropout=mount.dropout if settings.near_dropout is None else settings.near_dropout)
    near_camera = NearDepthCamera(sim.model, mount) if settings.near_camera != "off" else None
    estimator = StepLengthEstimator(settings.weights, threads=1, mirror_average=settings.mirror_average,
                                    seeing=settings.seeing or None, second_look=settings.second_look or None,
                                    third_look=settings.third_look or None, decline=settings.decline)
    fusion = make_fusion(settings.fusion)
    model = PlanarAtriasModel(params)
    starter = StepStarter(library, footstep_correction=settings.footstep_correction, max_retakes=settings.max_retakes,
                          start_previous_step_m=settings.start_previous_step_m)
    if settings.policy_ticks > 1:
        starter.controller.prepare_gain()
    rows: list[dict] = []
    looks: list[dict] = []
    outcome = {"state": "finished", "reason": ""}

    def perceive():
        """(view, estimate) for the step about to start, or (view, None) after a halt."""
        view = take_view(sim, scenery, camera, near_camera)
        while True:  # a retake shows the estimator the same picture: in lockstep nothing moved
            estimate = estimate_step(estimator, fusion, model, view.step_index, view.image, JOINT_NAMES,
                                     view.joint_positions, max_sigma_m=settings.max_sigma_m,
                                     near_depth=view.near_depth, near_camera=settings.near_camera)
            if settings.record_looks:
                looks.append(look_record(sim, view, estimate, model))
            if settings.control == "truth" or (estimate.valid and math.isfinite(estimate.step_length_m)):
                return view, estimate
            action, reason = starter.without_step_length(view.step_index, f"invalid estimate: {estimate.status}", late=False)
            if action == HALT:
                outcome.update(state="stopped", reason=reason)
                return view, None

    commanded_errors = np.random.default_rng([seed, 1]).normal(0.0, settings.error_sigma_m, settings.steps + 1) \
        if settings.error_sigma_m else np.zeros(settings.steps + 1)

    def injected(step_index: int) -> dict:
        return {"commanded_error_m": float(commanded_errors[step_index])} if settings.error_sigma_m else {}

    def walked(view, estimate):
        if settings.control == "truth":
            return view.step_length_m + float(commanded_errors[view.step_index])
        return estimate.step_length_m

    loop_started = time.perf_counter()  # the loop alone, as the simulator node times its own
    view, estimate = perceive()
    if estimate is not None:
        starter.first_step(walked(view, estimate))
    tick, policy = 0, None
    while estimate is not None:
        q5, dq5 = sim.pinned_state()
        if settings.policy_ticks == 1:
            sim.set_motor_torque(stance_swing_to_motors(starter.controller.compute(q5, dq5).torque, sim.stance))
        else:  # as the simulator node applies the controller node's held policy
            if policy is None or not policy.covers(tick, sim.step_index):
                policy = hold_policy(starter.controller, q5, dq5, sim.stance, tick, sim.step_index,
                                     settings.policy_ticks)
            sim.set_motor_torque(policy.torque(q5, dq5))
        event = sim.step()
        tick += 1
        if isinstance(event, Fall):
            outcome.update(state="fell", reason=event.reason)
            # the step that fell before its impact: its estimate is often the error that felled it
            rows.append(step_row(sim.step_index, view, estimate, math.nan, on_stone=False)
                        | {"next_stone_view": next_stone_view(sim, view, model), "fell_mid_step": True}
                        | injected(sim.step_index))
            break
        if not isinstance(event, Impact):
            continue
        rows.append(step_row(event.step_index, view, estimate, event.foot_placement_error, event.on_stone)
                    | {"next_stone_view": next_stone_view(sim, view, model)} | injected(event.step_index))
        if on_step is not None:
            on_step()
        if not event.on_stone:
            outcome.update(state="fell", reason=f"step {event.step_index}: foot missed stone {event.target_stone_index}")
            break
        starter.touchdown(event.actual_step_length)
        if sim.step_index >= settings.steps:
            break
        view, estimate = perceive()
        if estimate is not None:
            starter.start(event.actual_step_length, walked(view, estimate), event.pre_impact_q5, event.pre_impact_dq5)
    loop_wall_time_s = time.perf_counter() - loop_started
    camera.close()
    if near_camera is not None:
        near_camera.close()
    walked = sum(not row.get("fell_mid_step") for row in rows)
    return {"seed": seed, **outcome, "steps": walked, "texture_pair": f"{scenery.background}/{scenery.stone}",
            "rows": rows, "controller": dict(starter.counters), "sim_time_s": sim.time,
            **({"looks": looks} if settings.record_looks else {}),
            "wall_time_s": time.perf_counter() - started, "loop_wall_time_s": loop_wall_time_s}


def step_row(step_index: int, view, estimate, foot_placement_error_m: float, on_stone: bool) -> dict:
    return {"step": step_index, "true_step_length_m": view.step_length_m,
            "predicted_step_length_m": estimate.step_length_m,
            "prediction_error_m": estimate.step_length_m - view.step_length_m,
            "predicted_sigma_m": estimate.uncertainty_m, "source": estimate.source,
            "in_view_probability": estimate.in_view_probability, "estimate_valid": estimate.valid,
            # the torso network declined the picture (declining.py); what was walked on stood in for it
            "declined": estimate.declined,
            "camera_offset_m": view.camera_offset_m,
            "foot_placement_error_m": foot_placement_error_m, "on_stone": on_stone,
            # the near camera's own look, before any fusion (NaN where it saw no whole stone)
            "near_look_error_m": estimate.near_look_step_length_m - view.step_length_m,
            "near_look_sigma_m": estimate.near_look_uncertainty_m, "near_look_status": estimate.near_look_status}


NEXT_STONE_VIEWS = ("whole", "cut", "hidden")


def look_record(sim, view, estimate, model) -> dict:
    """A picture's estimate with what a fusion is given beside it (the camera's place in odom and
    the picture's lowest visible point), and the true stones: one line of a fusion study."""
    stones = sim.terrain.stones
    after = view.next_stone_index + 1
    return {"step": view.step_index, "camera_x_m": camera_x(model, JOINT_NAMES, view.joint_positions),
            "lowest_visible_m": lowest_visible_ahead(model, JOINT_NAMES, view.joint_positions),
            "camera_offset_m": estimate.camera_offset_m, "camera_to_stone_m": estimate.camera_to_stone_m,
            "sigma_m": estimate.uncertainty_m, "valid": estimate.valid, "status": estimate.status,
            "declined": estimate.declined,
            "in_view_probability": estimate.in_view_probability,
            "next_but_one_camera_to_stone_m": estimate.next_but_one_camera_to_stone_m,
            "next_but_one_sigma_m": estimate.next_but_one_uncertainty_m,
            "next_but_two_camera_to_stone_m": estimate.next_but_two_camera_to_stone_m,
            "next_but_two_sigma_m": estimate.next_but_two_uncertainty_m,
            "true_step_length_m": view.step_length_m, "next_stone_length_m": stones[view.next_stone_index].length,
            "next_stone_view": next_stone_view(sim, view, model),
            "true_next_but_one_x_m": stones[after].x if after < len(stones) else math.nan}


def next_stone_view(sim, view, model) -> str:
    """Where the step's next stone lay in its picture, from the true geometry at the stone tops'
    level: "whole" (its near edge above the picture's lowest row), "cut" (only its far edge
    above it) or "hidden" (below the picture). The estimator sees none of this."""
    lowest = lowest_visible_ahead(model, JOINT_NAMES, view.joint_positions) + view.camera_offset_m  # ahead of the toe
    half = sim.terrain.stones[view.next_stone_index].length / 2
    if view.step_length_m - half >= lowest:
        return "whole"
    return "cut" if view.step_length_m + half >= lowest else "hidden"


def mujoco_forward(sim):
    import mujoco

    mujoco.mj_forward(sim.model, sim.data)


# ---- the sweep -------------------------------------------------------------------------------
def _abs_stats(values) -> dict:
    a = np.abs(np.asarray([v for v in values if math.isfinite(v)], dtype=float))
    if not len(a):
        return {"mean": None, "std": None, "p99": None, "max": None}
    return {"mean": float(a.mean()), "std": float(a.std()), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def _view_figures(rows: list[dict], total: int) -> dict:
    errors = [r["prediction_error_m"] for r in rows if math.isfinite(r["prediction_error_m"])]
    return {"steps": len(rows), "share": len(rows) / total if total else None, **{
        f"{name}_abs_error_m": value for name, value in _abs_stats(errors).items() if name in ("mean", "max")},
        # steps that did not land on their stone: a miss, or a fall before the impact
        "above_4cm": int(sum(abs(e) > 0.04 for e in errors)), "off_the_stone": sum(not r["on_stone"] for r in rows)}


def pooled_figures(results: list[dict], settings: WalkSettings) -> dict:
    rows = [row for result in results for row in result["rows"]]
    errors = np.array([r["prediction_error_m"] for r in rows])
    sigmas = np.array([r["predicted_sigma_m"] for r in rows])
    falls = sum(r["state"] == "fell" for r in results)
    walked = [r["steps"] for r in results]
    pairs = {}
    for result in results:
        pair = pairs.setdefault(result["texture_pair"], {"seeds": [], "errors": []})
        pair["seeds"].append(result["seed"])
        pair["errors"] += [row["prediction_error_m"] for row in result["rows"] if math.isfinite(row["prediction_error_m"])]
    calibrated = np.isfinite(sigmas) & (sigmas > 0) & np.isfinite(errors)
    return {
        "seeds": [r["seed"] for r in results], "steps_requested": settings.steps, "range_m": [settings.low, settings.high],
        "camera_shift_m": list(settings.camera_shift_m), "near_camera": settings.near_camera,
        "texture_pool": settings.texture_pool,
        "near_noise_scale": settings.near_noise_scale, "near_dropout": settings.near_dropout,
        "falls": falls, "stops": sum(r["state"] == "stopped" for r in results),
        "errors": sum(r["state"] == "error" for r in results),
        "steps_walked": walked, "steps_walked_total": int(sum(walked)),
        # total steps over falls; with no fall, null (the walk reached steps_walked_total without one)
        "steps_between_falls": float(sum(walked) / falls) if falls else None,
        "outcomes": {str(r["seed"]): r["state"] + (f": {r['reason']}" if r["reason"] else "") for r in results},
        "prediction_error_m": {**_abs_stats(errors),
                               "signed_mean": float(errors[np.isfinite(errors)].mean()) if np.isfinite(errors).any() else None},
        "foot_placement_error_m": _abs_stats([r["foot_placement_error_m"] for r in rows]),
        **({"error_sigma_m": settings.error_sigma_m,
            "commanded_error_m": _abs_stats([r["commanded_error_m"] for r in rows])} if settings.error_sigma_m else {}),
        "sigma_calibration": {
            "within_1_sigma": float(np.mean(np.abs(errors[calibrated]) <= sigmas[calibrated])) if calibrated.any() else None,
            "within_2_sigma": float(np.mean(np.abs(errors[calibrated]) <= 2 * sigmas[calibrated])) if calibrated.any() else None,
        },
        "per_texture_pair": {name: {"seeds": p["seeds"], "steps": len(p["errors"]),
                                    "mean_abs_error_m": float(np.mean(np.abs(p["errors"]))) if p["errors"] else None,
                                    "signed_mean_m": float(np.mean(p["errors"])) if p["errors"] else None,
                                    "max_abs_error_m": float(np.max(np.abs(p["errors"]))) if p["errors"] else None}
                             for name, p in sorted(pairs.items())},
        # the walk's pictures by where their next stone lay (next_stone_view): the blind zone's share of the errors
        "per_next_stone_view": {view: _view_figures([r for r in rows if r.get("next_stone_view") == view], len(rows))
                                for view in NEXT_STONE_VIEWS},
        # which look each walked step stood on (estimator.Estimate.source)
        "per_source": {source: _view_figures([r for r in rows if r.get("source") == source], len(rows))
                       for source in sorted({r.get("source", "") for r in rows})},
        **({"near_look": near_look_figures(rows)} if settings.near_camera != "off" else {}),
        "retakes": sum(r["controller"]["retakes"] for r in results),
        "clamped": sum(r["controller"]["clamped"] for r in results),
        # steps walked on something other than their own picture because the torso network declined it
        "declined_steps": sum(bool(r.get("declined")) for r in rows),
        "weights": settings.weights, "decline": settings.decline,
    }


def near_look_figures(rows: list[dict]) -> dict:
    """The near camera's own looks over a walk's pictures: how often it saw the next stone whole,
    its Table II on those, its sigma's calibration, and why it saw none whole where it did not."""
    looked = [r for r in rows if r.get("near_look_status")]
    whole = [r for r in looked if r["near_look_status"] == "ok"]
    errors = np.abs([r["near_look_error_m"] for r in whole])
    sigmas = np.asarray([r["near_look_sigma_m"] for r in whole])
    reasons: dict[str, int] = {}
    for r in looked:
        if r["near_look_status"] != "ok":
            reasons[r["near_look_status"]] = reasons.get(r["near_look_status"], 0) + 1
    return {"pictures": len(looked), "whole": len(whole), "whole_share": len(whole) / len(looked) if looked else None,
            "error_m": _abs_stats(errors) if len(errors) else None,
            "above_5cm": int(np.sum(errors > 0.05)),
            "within_1_sigma": float(np.mean(errors <= sigmas)) if len(errors) else None,
            "within_2_sigma": float(np.mean(errors <= 2 * sigmas)) if len(errors) else None,
            "not_whole": dict(sorted(reasons.items(), key=lambda item: -item[1]))}


def seed_line(result: dict) -> str:
    errors = [abs(r["prediction_error_m"]) for r in result["rows"] if math.isfinite(r["prediction_error_m"])]
    fpe = [abs(r["foot_placement_error_m"]) for r in result["rows"] if math.isfinite(r["foot_placement_error_m"])]
    outcome = "no fall" if result["state"] == "finished" else f"{result['state'].upper()}: {result['reason']}"
    line = f"seed {result['seed']}: {result['steps']} steps, {outcome}"
    if result.get("texture_pair"):
        line += f"; {result['texture_pair']}"
    if errors:
        line += f"; |prediction error| mean {100 * np.mean(errors):.2f} cm max {100 * np.max(errors):.2f} cm"
    if fpe:
        line += f"; |fpe| mean {100 * np.mean(fpe):.2f} cm max {100 * np.max(fpe):.2f} cm"
    return line + (f"; {result['wall_time_s']:.0f} s" if result["rows"] else "")


def run_sweep(seeds: list[int], settings: WalkSettings | list[WalkSettings], workers: int = 2, address: str | None = None,
              progress: bool = True, journal: Path | None = None) -> list[dict]:
    """Walk every seed (with its settings, or one for all) as a Ray task; results in the seeds'
    order, each also appended to `journal` (JSON lines) as it comes."""
    jobs = list(zip(seeds, settings if isinstance(settings, list) else [settings] * len(seeds)))
    import ray

    from atrias_bringup.progress import progress as progress_bar

    env = {name: os.environ[name] for name in ("MUJOCO_GL", "OMP_NUM_THREADS") if name in os.environ}
    if address:
        ray.init(address=address, runtime_env={"env_vars": env}, log_to_driver=False)
    else:
        ray.init(num_cpus=workers, include_dashboard=False, runtime_env={"env_vars": env}, log_to_driver=False)
    try:
        @ray.remote
        class Progress:
            def __init__(self):
                self.steps = 0

            def add(self):
                self.steps += 1

            def get(self):
                return self.steps

        counter = Progress.remote()

        @ray.remote(num_cpus=1)
        def walk_task(seed, settings):
            try:
                return walk_vision(seed, settings, on_step=lambda: counter.add.remote())
            except Exception as error:  # one broken walk must not lose the sweep: report it
                return {"seed": seed, "state": "error", "reason": f"{type(error).__name__}: {error}", "steps": 0,
                        "texture_pair": "", "rows": [], "controller": {"retakes": 0, "clamped": 0},
                        "sim_time_s": 0.0, "wall_time_s": 0.0}

        pending = {walk_task.remote(seed, job_settings): (k, job_settings) for k, (seed, job_settings) in enumerate(jobs)}
        results = {}
        total = sum(job.steps for _, job in jobs)
        with progress_bar(total, "vision walks", enabled=progress) as bar:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
                bar.set(ray.get(counter.get.remote()))
                for ref in done:
                    result = ray.get(ref)
                    k, job_settings = pending.pop(ref)
                    results[k] = result
                    if journal is not None:
                        with open(journal, "a", encoding="utf-8") as stream:
                            stream.write(json.dumps(result) + "\n")
                    total -= job_settings.steps - result["steps"]  # a fall ends a walk early
                    bar.set_total(total)
                    bar.write(seed_line(result))
        return [results[k] for k in range(len(jobs))]
    finally:
        ray.shutdown()


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", required=True)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--low", type=float, default=0.45)
    parser.add_argument("--high", type=float, default=0.85)
    parser.add_argument("--workers", type=int, default=2, help="local Ray CPUs (one walk each)")
    parser.add_argument("--address", default=None, help="an existing Ray cluster (e.g. ray://host:10001); default: local")
    parser.add_argument("--weights", default=str(DEFAULT_WEIGHTS))
    parser.add_argument("--no-decline", action="store_true",
                        help="read every picture, even where the weights carry a decline limit (declining.py)")
    parser.add_argument("--second-look", default=str(SECOND_LOOK_WEIGHTS),
                        help='the next-but-one network LookFusion folds in; "" = none (one look per stone)')
    parser.add_argument("--third-look", default="",
                        help=f"a network of the stone after the next but one (e.g. {THIRD_LOOK_WEIGHTS}), folded in "
                             'for the steps two pictures into the blind zone; "" = none (the default)')
    parser.add_argument("--seeing", default="", help=f"seeing heads to walk with (e.g. {SEEING_WEIGHTS}, with --weights "
                                                     f"{SEEING_TRUNK_WEIGHTS}: their trunk); default none")
    parser.add_argument("--out", default="runs/eval_mc", help="walks.jsonl (a walk a line, as they end) and figures.json")
    parser.add_argument("--control", choices=["perception", "truth"], default="perception",
                        help="truth: walk on the true step lengths, still recording every estimate")
    parser.add_argument("--error-sigma", type=float, default=0.0,
                        help="with --control truth: step onto the true step length plus a Gaussian error of this "
                             "sigma [m] (the controller's tolerance of perception error)")
    parser.add_argument("--start-previous-step", type=float, default=START_PREVIOUS_STEP_M,
                        help="the step the walk starts after [m] (stepping.initial_state); 0: the first step's own length")
    parser.add_argument("--texture-pool", choices=TEXTURE_POOLS, default=WalkSettings.texture_pool,
                        help=f"the photo textures each walk's (background, stone) pair is drawn from: {POOLS_HELP}")
    parser.add_argument("--looks", action=argparse.BooleanOptionalAction, default=WalkSettings.looks,
                        help="each picture under a random photometric look (as in sod-6)")
    parser.add_argument("--policy-ticks", type=int, default=WalkSettings.policy_ticks,
                        help="the control law every N ticks, its first-order expansion between (atrias_control.policy)")
    parser.add_argument("--fusion", choices=FUSION_KINDS, default=WalkSettings.fusion,
                        help="looks: the previous picture's look at the next stone (LookFusion); map: every look "
                             "at every stone, by place in odom (StoneMap); none: each picture alone; looks_hidden: LookFusion "
                             "that keeps a hidden-next picture's first look as the look at the stone after it; "
                             "looks_hidden_farther: and that of a picture reading past the previous look's stone; "
                             "..._agree: a first look that agrees with the previous look is taken as in view, and fused")
    parser.add_argument("--max-sigma", type=float, default=WalkSettings.max_sigma_m,
                        help="an estimate with a larger sigma [m] is invalid: the walk retakes, then stops before "
                             "the step (inf: none is refused)")
    parser.add_argument("--camera-shift", type=float, nargs=2, default=(0.0, 0.0), metavar=("FORWARD", "UP"),
                        help="the torso camera moved on its mount [m], in the simulator and in the estimator's "
                             "kinematics alike (the mount study of docs/choices.md)")
    parser.add_argument("--near-camera", choices=NEAR_CAMERA_MODES, default=WalkSettings.near_camera,
                        help="the near depth camera: off; fill (only where the torso camera cannot answer); fuse "
                             "(wherever it sees the next stone whole; estimator.with_near_look)")
    parser.add_argument("--near-noise-scale", type=float, default=1.0,
                        help="the near camera's depth noise times this (its stress test; 1: the mount's model)")
    parser.add_argument("--near-dropout", type=float, default=None,
                        help="the share of the near camera's pixels without a depth (default: the mount's)")
    parser.add_argument("--no-progress", dest="progress", action="store_false")
    args = parser.parse_args(argv)
    if args.third_look and not args.second_look:
        parser.error("--third-look runs beside a second look: give --second-look too")
    if args.third_look and not Path(args.third_look).exists():
        parser.error(f"--third-look {args.third_look}: no such file")
    if not all(math.isfinite(v) and abs(v) <= 0.5 for v in args.camera_shift):
        parser.error(f"--camera-shift must be two finite numbers within 0.5 m, got {args.camera_shift}")
    if not (math.isfinite(args.error_sigma) and 0 <= args.error_sigma <= 0.2):
        parser.error(f"--error-sigma must be within 0-0.2 m, got {args.error_sigma}")
    if args.error_sigma and args.control != "truth":
        parser.error("--error-sigma perturbs the true step lengths: give --control truth")
    if not args.max_sigma > 0:
        parser.error(f"--max-sigma must be positive (inf: none refused), got {args.max_sigma}")
    if not (math.isfinite(args.near_noise_scale) and 0 <= args.near_noise_scale <= 100):
        parser.error(f"--near-noise-scale must be within 0-100, got {args.near_noise_scale}")
    if args.near_dropout is not None and not 0 <= args.near_dropout < 1:
        parser.error(f"--near-dropout must be in [0, 1), got {args.near_dropout}")
    if (args.near_noise_scale != 1.0 or args.near_dropout is not None) and args.near_camera == "off":
        parser.error("--near-noise-scale / --near-dropout stress the near camera: give --near-camera fill or fuse")
    if args.policy_ticks < 1:
        parser.error(f"--policy-ticks must be at least 1, got {args.policy_ticks}")
    if args.steps < 1:
        parser.error(f"--steps must be at least 1, got {args.steps}")
    if args.workers < 1:
        parser.error(f"--workers must be at least 1, got {args.workers}")
    if len(set(args.seeds)) != len(args.seeds):
        parser.error(f"--seeds lists a seed twice: {args.seeds}")
    from atrias_perception.inference import existing_weights  # read as the estimator node reads its parameter

    try:
        args.weights = str(existing_weights(args.weights))
    except ValueError as error:
        parser.error(str(error))
    from atrias_control.gaits.library import GaitLibrary

    try:
        GaitLibrary.load().check_range(args.low, args.high, names=("--low", "--high"))
        TerrainConfig(step_length_range=(args.low, args.high)).validate()
        library = GaitLibrary.load()
        if args.start_previous_step and not library.step_length_min <= args.start_previous_step <= library.step_length_max:
            raise ValueError(f"--start-previous-step {args.start_previous_step} m lies outside the gait library's "
                             f"{library.step_length_min}-{library.step_length_max} m")
    except ValueError as error:
        parser.error(str(error))
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    settings = WalkSettings(steps=args.steps, low=args.low, high=args.high, weights=args.weights, seeing=args.seeing,
                            second_look=args.second_look, third_look=args.third_look, control=args.control,
                            error_sigma_m=args.error_sigma,
                            start_previous_step_m=args.start_previous_step, looks=args.looks,
                            policy_ticks=args.policy_ticks, fusion=args.fusion, max_sigma_m=args.max_sigma,
                            camera_shift_m=tuple(args.camera_shift), near_camera=args.near_camera,
                            texture_pool=args.texture_pool,
                            near_noise_scale=args.near_noise_scale, near_dropout=args.near_dropout,
                            decline=not args.no_decline)
    started = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "walks.jsonl").unlink(missing_ok=True)
    results = run_sweep(args.seeds, settings, workers=args.workers, address=args.address, progress=args.progress,
                        journal=out / "walks.jsonl")
    figures = pooled_figures(results, settings)
    figures["wall_time_s"] = time.perf_counter() - started
    figures["workers"] = args.workers
    (out / "figures.json").write_text(json.dumps(figures, indent=1))
    print(json.dumps(figures))
    return 0 if all(r["state"] == "finished" for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
