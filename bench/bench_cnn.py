"""Batch-1 inference latency of the shipped step-length CNNs (ms, median and p99), on one
thread (the estimator node's setting, leaving a core for the simulator). Last line: JSON."""

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from atrias_perception.estimator import BASELINE_WEIGHTS, DEFAULT_WEIGHTS, StepLengthEstimator


def latency(weights, mirror_average: bool) -> dict:
    estimator = StepLengthEstimator(weights, threads=1, mirror_average=mirror_average)
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (50, 223, 149, 3), dtype=np.uint8)
    pose = (0.0, 1.0, math.radians(50.0))  # camera over the toe, 1 m up, the dataset's nominal pitch
    for image in images[:10]:
        estimate = estimator.estimate(image, *pose)
        if not (estimate.valid or estimate.declined):  # refused before the network ran: no latency to time
            raise SystemExit(f"{weights}: the estimator refused the benchmark's picture: {estimate.status}")
    times = []
    for _ in range(4):
        for image in images:
            start = time.perf_counter()
            estimator.estimate(image, *pose)
            times.append(time.perf_counter() - start)
    ms = 1e3 * np.array(times)
    return {"latency_ms_median": round(float(np.median(ms)), 2), "latency_ms_p99": round(float(np.percentile(ms, 99)), 2),
            "calls": len(ms)}


def main():
    """Both shipped models, with the estimator's mirror averaging (the graph's setting) and without."""
    weights = sys.argv[1:] or [DEFAULT_WEIGHTS, BASELINE_WEIGHTS]
    result = {"threads": 1, "models": {}}
    for path in weights:
        for mirror in (True, False):
            name = f"{Path(path).stem}{' + mirror average' if mirror else ''}"
            result["models"][name] = row = latency(path, mirror)
            print(f"{name:36s} batch-1: {row['latency_ms_median']} ms median, {row['latency_ms_p99']} ms p99", flush=True)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
