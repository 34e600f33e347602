"""The README's main command: walk ATRIAS on random stepping stones with vision in the loop.

Starts the node graph (separate processes by default, `--in-process` for one), walks N steps
on a seeded random terrain, optionally records every topic to an MCAP bag, and writes a run
folder: steps.csv, the paper's two plots (prediction error per step; foot placement error with
perception vs without), summary.json. Exit code 0 only if every walk finished its steps.

  atrias_sim/simulator_node  --/clock /joint_states /camera/image_raw /camera/joint_states /atrias/impact
                                /atrias/ground_truth-->
  atrias_perception/step_length_estimator  --/atrias/step_length_estimate-->
  atrias_control/controller_node  --/atrias/joint_torque_command--> simulator
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from atrias_bringup.launcher import DomainBusy, WalkConfig, domain_lock, run_graph
from atrias_bringup.report import stats, write_outputs
from atrias_sim.textures import POOLS as TEXTURE_POOLS
from atrias_sim.textures import POOLS_HELP

# estimator.FUSION_KINDS, written out: importing the estimator would load torch in the launcher
FUSION_KINDS = ("looks", "looks_hidden", "looks_hidden_farther", "looks_hidden_agree", "looks_hidden_farther_agree",
                "looks_hidden_farther_agree_ahead", "map", "none")
NEAR_CAMERA_MODES = ("off", "fill", "fuse")  # estimator.NEAR_CAMERA_MODES, for the same reason


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--seeds", type=int, nargs="+", default=None,
                        help="walk each seed in turn (run folder per seed) and end with the pooled figures")
    parser.add_argument("--low", type=float, default=0.45)
    parser.add_argument("--high", type=float, default=0.85)
    parser.add_argument("--mode", choices=["perception", "truth", "both"], default="both",
                        help="both: vision in the loop, then the same terrain with the true step lengths")
    parser.add_argument("--in-process", action="store_true", help="all nodes in this process")
    parser.add_argument("--record", action="store_true", help="record all topics to MCAP bags in the run folder")
    parser.add_argument("--bag-wall-time", dest="bag_sim_time", action="store_false",
                        help="stamp bag messages with the wall clock at receipt (default: the last /clock, sim time)")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--no-video", dest="video", action="store_false",
                        help="no video_<mode>.mp4 (side view, the step's picture, true and predicted step) in the run folder")
    parser.add_argument("--estimate-timeout", type=float, default=2.0)
    parser.add_argument("--timeout", type=float, default=1800.0, help="abort a walk after this many wall seconds")
    parser.add_argument("--no-progress", dest="progress", action="store_false")
    parser.add_argument("--free-run", action="store_true",
                        help="no lockstep: the simulator runs at --real-time-factor, the graph keeps up or not (a robot)")
    parser.add_argument("--real-time-factor", type=float, default=1.0, help="with --free-run")
    parser.add_argument("--looks", action=argparse.BooleanOptionalAction, default=WalkConfig.looks,
                        help="each picture under a random photometric look (the simulator's look_randomization)")
    parser.add_argument("--texture-pool", choices=TEXTURE_POOLS, default=WalkConfig.texture_pool,
                        help=f"the photo textures the walk's (background, stone) pair is drawn from: {POOLS_HELP}")
    parser.add_argument("--policy-ticks", type=int, default=WalkConfig.policy_ticks,
                        help="lockstep: the controller's law every N ticks, its first-order expansion between")
    parser.add_argument("--fusion", choices=FUSION_KINDS, default=WalkConfig.fusion,
                        help="the estimator's fusion of looks: the previous picture's (looks), every look by place "
                             "in odom (map), none; looks_hidden: looks, and a picture whose next stone is hidden keeps "
                             "its first look as the look at the stone after it; looks_hidden_farther: and one reading past "
                             "the previous look's stone; ..._agree: a first look agreeing with the previous look "
                             "is in view, fused; default: the estimator's own "
                             "(estimator.DEFAULT_FUSION)")
    parser.add_argument("--near-camera", choices=NEAR_CAMERA_MODES, default=WalkConfig.near_camera or None,
                        help="the estimator's near depth camera: off, fill (only where the torso camera cannot "
                             "answer), fuse (wherever it sees the next stone whole); default: the estimator's own "
                             "(estimator.DEFAULT_NEAR_CAMERA)")
    parser.add_argument("--weights", default="",
                        help="the estimator's torso network, a path or a file of the package's weights/ (e.g. "
                             "coord_walk_more_cnn_112x75.pt, the walking network before session 30, which reads every "
                             "picture); default: the estimator's own (the renderer-robust one, declining)")
    args = parser.parse_args(argv)
    if args.weights:
        from atrias_perception.inference import existing_weights  # the node's own reading of its parameter

        try:
            existing_weights(args.weights)
        except ValueError as error:
            parser.error(str(error))
    if args.policy_ticks < 1:
        parser.error(f"--policy-ticks must be at least 1, got {args.policy_ticks}")
    if args.steps < 1:
        parser.error(f"--steps must be at least 1, got {args.steps}")
    if not 0 < args.real_time_factor <= 100:
        parser.error(f"--real-time-factor must be in (0, 100], got {args.real_time_factor}")
    from atrias_control.gaits.library import GaitLibrary

    try:
        GaitLibrary.load().check_range(args.low, args.high, names=("--low", "--high"))
    except ValueError as error:
        parser.error(str(error))
    modes = ["perception", "truth"] if args.mode == "both" else [args.mode]
    seeds = args.seeds or [args.seed]
    def run_folder(seed):
        return (args.out or Path("runs")) / f"walk_seed{seed}" if (args.seeds or not args.out) else args.out

    if args.record:
        existing = [str(run_folder(seed) / f"bag_{mode}") for seed in seeds for mode in modes
                    if (run_folder(seed) / f"bag_{mode}").exists()]
        if existing:
            parser.error(f"--record: {', '.join(existing)} exists already; remove it or choose another --out")
    try:
        with domain_lock():  # the whole command's walks: no other walk slips in between two of them
            return _walk(args, modes, seeds, run_folder)
    except DomainBusy as error:
        print(f"error: {error}", file=sys.stderr)
        return 2


def _walk(args, modes, seeds, run_folder) -> int:
    summaries, all_rows = {}, {mode: [] for mode in modes}
    for seed in seeds:
        config = WalkConfig(seed=seed, steps=args.steps, low=args.low, high=args.high, estimate_timeout=args.estimate_timeout,
                            record=args.record, bag_sim_time=args.bag_sim_time, in_process=args.in_process,
                            timeout=args.timeout, progress=args.progress, video=args.video,
                            lockstep=not args.free_run, real_time_factor=args.real_time_factor, looks=args.looks,
                            texture_pool=args.texture_pool,
                            policy_ticks=args.policy_ticks, fusion=args.fusion, near_camera=args.near_camera or "",
                            weights=args.weights)
        out_dir = run_folder(seed)
        runs = {mode: run_graph(config, mode, out_dir) for mode in modes}
        summaries[seed] = summary = write_outputs(out_dir, runs, config)
        for mode in modes:
            all_rows[mode] += runs[mode]["rows"]
            s = summary[mode]

            def cm(value):
                return "n/a" if value is None else f"{100 * value:.2f} cm"

            outcome = "no fall" if s["completed"] else f"{s['state'].upper()}: {s['reason']}"
            print(f"seed {seed} {mode}: {s['steps']} steps, {outcome}; "
                  f"|prediction error| mean {cm(s['prediction_error_m']['mean'])} "
                  f"max {cm(s['prediction_error_m']['max'])}; "
                  f"|foot placement error| mean {cm(s['foot_placement_error_m']['mean'])} "
                  f"max {cm(s['foot_placement_error_m']['max'])}")
            if s.get("late_command_ticks") is not None:  # free-running
                periods = s.get("tick_period_ms") or {}
                print(f"  free-running: tick period p50 {periods.get('p50')} ms, p99 {periods.get('p99')} ms; "
                      f"{s['late_command_ticks']} ticks held a late command (the oldest {s['command_age_max_ticks']} ticks)")
        print(f"run folder: {out_dir}")
    failed = not all(summaries[seed][m]["completed"] for seed in seeds for m in modes)
    if args.seeds is None:
        print(json.dumps(summaries[seeds[0]]))
        return 1 if failed else 0
    pooled = {"seeds": seeds, "steps_requested": args.steps, "range_m": [args.low, args.high]}
    for mode in modes:
        rows = all_rows[mode]
        pooled[mode] = {
            "falls": sum(summaries[seed][mode]["fell"] for seed in seeds),
            "steps": [summaries[seed][mode]["steps"] for seed in seeds],
            "prediction_error_m": stats([r["prediction_error_m"] for r in rows]),
            "foot_placement_error_m": stats([r["foot_placement_error_m"] for r in rows]),
            "stops": sum(summaries[seed][mode]["state"] == "stopped" for seed in seeds),
            "retakes": sum(summaries[seed][mode]["retakes"] for seed in seeds),
            "real_time_factor": [summaries[seed][mode]["real_time_factor"] for seed in seeds],
        }
    print(json.dumps(pooled))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
