"""Blind closed loop in one process (no ROS): MuJoCo + gait-library controller fed the true
step length at every impact. `make eval-blind` runs it on 3 seeds; the last line is JSON."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import numpy as np

from atrias_control.gaits.library import GaitLibrary
from atrias_control.stepping import StepStarter, initial_state
from atrias_interfaces.joints import stance_swing_to_motors
from atrias_sim.simulator import AtriasSimulator, Fall, Impact
from atrias_sim.terrain import TerrainConfig, generate


@dataclasses.dataclass
class WalkLog:
    impacts: list[Impact]
    fall: Fall | None
    sim_time_s: float
    wall_time_s: float
    clamped_commands: int

    def summary(self) -> dict:
        fpe = np.array([abs(i.foot_placement_error) for i in self.impacts]) if self.impacts else np.array([np.nan])
        slip = np.array([i.stance_slip for i in self.impacts]) if self.impacts else np.array([np.nan])
        pen = np.array([i.stance_penetration for i in self.impacts]) if self.impacts else np.array([np.nan])
        return {
            "steps": len(self.impacts),
            "fell": self.fall is not None,
            "fall_reason": self.fall.reason if self.fall else "",
            "fpe_mean_m": float(fpe.mean()),
            "fpe_max_m": float(fpe.max()),
            "slip_mean_m": float(slip.mean()),
            "slip_max_m": float(slip.max()),
            "penetration_max_m": float(pen.max()),
            "real_time_factor": self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else float("nan"),
            "clamped_commands": self.clamped_commands,
        }


def walk(terrain, library: GaitLibrary, steps: int, footstep_correction: bool = True,
         on_tick=None, step_length_for=None, sim: AtriasSimulator | None = None) -> WalkLog:
    """Walk `steps` steps. step_length_for(sim, impact) -> desired step length (default: truth)."""
    sim = sim or AtriasSimulator(terrain)
    starter = StepStarter(library, footstep_correction=footstep_correction)
    stones = terrain.stones
    first = stones[1].x - stones[0].x
    sim.reset(*initial_state(library, first), stance=stones[0].side)
    starter.first_step(first)
    impacts: list[Impact] = []
    fall = None
    started = time.perf_counter()
    while len(impacts) < steps:
        q5, dq5 = sim.pinned_state()
        sim.set_motor_torque(stance_swing_to_motors(starter.controller.compute(q5, dq5).torque, sim.stance))
        event = sim.step()
        if on_tick is not None:
            on_tick(sim)
        if isinstance(event, Fall):
            fall = event
            break
        if isinstance(event, Impact):
            impacts.append(event)
            if not event.on_stone:
                fall = Fall(event.time, event.step_index,
                            f"step {event.step_index}: foot missed stone {event.target_stone_index} "
                            f"(placement error {100 * event.foot_placement_error:+.1f} cm)")
                break
            starter.touchdown(event.actual_step_length)
            nxt = sim.next_stone
            if nxt is None:
                break
            truth = nxt.x - float(event.toe_position[0])
            desired = truth if step_length_for is None else step_length_for(sim, event)
            starter.start(event.actual_step_length, desired, event.pre_impact_q5, event.pre_impact_dq5)
    wall = time.perf_counter() - started
    return WalkLog(impacts, fall, sim.time, wall, starter.counters["clamped"])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--low", type=float, default=0.45)
    parser.add_argument("--high", type=float, default=0.85)
    parser.add_argument("--no-footstep-correction", action="store_true")
    parser.add_argument("--video", default=None, help="write the first seed's walk as MP4 + PNG strip here")
    args = parser.parse_args(argv)
    library = GaitLibrary.load()
    runs = []
    for seed in args.seeds:
        terrain = generate(args.steps + 2, seed, TerrainConfig(step_length_range=(args.low, args.high)))
        recorder = None
        sim = AtriasSimulator(terrain)
        if args.video and seed == args.seeds[0]:
            from atrias_sim.video import SideRecorder

            recorder = SideRecorder(sim.model)
            recorder.start(args.video)
        log = walk(terrain, library, args.steps, footstep_correction=not args.no_footstep_correction,
                   on_tick=recorder, sim=sim)
        if recorder is not None:
            recorder.close(str(args.video).rsplit(".", 1)[0] + "_strip.png")
        summary = log.summary()
        summary["seed"] = seed
        runs.append(summary)
        print(f"seed {seed}: {summary['steps']} steps, {'FELL: ' + summary['fall_reason'] if summary['fell'] else 'no fall'}, "
              f"|fpe| mean {100 * summary['fpe_mean_m']:.2f} cm max {100 * summary['fpe_max_m']:.2f} cm, "
              f"slip mean {1000 * summary['slip_mean_m']:.2f} mm max {1000 * summary['slip_max_m']:.2f} mm, "
              f"RTF {summary['real_time_factor']:.2f}", flush=True)
    total = {
        "range_m": [args.low, args.high],
        "steps_per_seed": args.steps,
        "falls": sum(r["fell"] for r in runs),
        "fpe_mean_m": float(np.mean([r["fpe_mean_m"] for r in runs])),
        "fpe_max_m": float(np.max([r["fpe_max_m"] for r in runs])),
        "slip_mean_m": float(np.mean([r["slip_mean_m"] for r in runs])),
        "slip_max_m": float(np.max([r["slip_max_m"] for r in runs])),
        "runs": runs,
    }
    print(json.dumps(total))
    return 0 if total["falls"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
