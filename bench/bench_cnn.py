"""Batch-1 inference latency of the shipped step-length CNN (ms, median and p99), on one
thread (the estimator node's setting, leaving a core for the simulator). Last line: JSON."""

import json
import sys
import time

import numpy as np

from atrias_perception.estimator import DEFAULT_WEIGHTS, StepLengthEstimator


def main():
    weights = sys.argv[1] if len(sys.argv) > 1 else DEFAULT_WEIGHTS
    estimator = StepLengthEstimator(weights, threads=1)
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (50, 223, 149, 3), dtype=np.uint8)
    for image in images[:10]:
        estimator.estimate(image, 0.0)
    times = []
    for _ in range(4):
        for image in images:
            start = time.perf_counter()
            estimator.estimate(image, 0.0)
            times.append(time.perf_counter() - start)
    ms = 1e3 * np.array(times)
    result = {"weights": str(weights), "threads": 1, "latency_ms_median": round(float(np.median(ms)), 2),
              "latency_ms_p99": round(float(np.percentile(ms, 99)), 2), "calls": len(ms)}
    print(f"batch-1 inference: {result['latency_ms_median']} ms median, {result['latency_ms_p99']} ms p99")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
