"""What the walk's video costs: vision walks through the node graph (separate processes, as
`make walk` runs them) with and without the video, interleaved so that a loaded machine slows
both alike. Reports each walk's wall time (start-up included), the video's frames and the
median overhead. Target (issue 16): under 20 % of a 100-step walk. Last line: JSON.

  python bench/bench_video.py [--steps 100] [--repeats 2] [--seed 7]
"""

import argparse
import json
import statistics
import tempfile
from pathlib import Path

from atrias_bringup.launcher import WalkConfig, run_graph


def one_walk(steps: int, seed: int, video: bool, out: Path) -> dict:
    run = run_graph(WalkConfig(seed=seed, steps=steps, progress=False, video=video), "perception", out)
    result = run["result"]
    frames = None
    if video:
        import cv2

        frames = int(cv2.VideoCapture(str(out / "video_perception.mp4")).get(cv2.CAP_PROP_FRAME_COUNT))
    return {"video": video, "state": result["state"], "steps": result["steps"], "wall_time_s": round(run["wall_time_s"], 2),
            "sim_time_s": round(result.get("sim_time_s", float("nan")), 3), "frames": frames}


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args()
    walks = []
    with tempfile.TemporaryDirectory() as folder:
        for repeat in range(args.repeats):
            for video in (repeat % 2 == 0, repeat % 2 == 1):  # alternate which goes first
                walks.append(one_walk(args.steps, args.seed, video, Path(folder) / f"walk{len(walks)}"))
                print(json.dumps(walks[-1]), flush=True)
    with_video = [w["wall_time_s"] for w in walks if w["video"]]
    without = [w["wall_time_s"] for w in walks if not w["video"]]
    overhead = statistics.median(with_video) / statistics.median(without) - 1.0
    print(json.dumps({"steps": args.steps, "seed": args.seed, "repeats": args.repeats,
                      "wall_time_s_with_video": with_video, "wall_time_s_without": without,
                      "frames": [w["frames"] for w in walks if w["video"]],
                      "all_finished": all(w["state"] == "finished" for w in walks),
                      "video_overhead": round(overhead, 3), "target_met": overhead < 0.20}))


if __name__ == "__main__":
    main()
