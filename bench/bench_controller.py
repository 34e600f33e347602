"""Controller compute time per call (median, p99) on states from a reference walk.
Last line: JSON."""

import json
import time

import numpy as np

from atrias_control.controller import IOLinearizingController
from atrias_control.gaits.library import GaitLibrary
from atrias_control.reference_sim import ReferenceSimulator


def main():
    library = GaitLibrary.load()
    controller = IOLinearizingController(library)
    sim = ReferenceSimulator()
    controller.start_step(0.6, 0.6)
    q, dq = library.start_state(0.6, 0.6)
    states = []
    for _ in range(600):
        states.append((q.copy(), dq.copy()))
        q, dq = sim._rk4(q, dq, controller.compute(q, dq).torque, 1e-3)
    for q, dq in states[:100]:  # warm-up
        controller.compute(q, dq)
    times = []
    for _ in range(5):
        for q, dq in states:
            start = time.perf_counter_ns()
            controller.compute(q, dq)
            times.append(time.perf_counter_ns() - start)
    times_us = np.array(times) / 1e3
    result = {"controller_call_median_us": round(float(np.median(times_us)), 1),
              "controller_call_p99_us": round(float(np.percentile(times_us, 99)), 1), "calls": len(times)}
    print(f"controller compute(): median {result['controller_call_median_us']} us, p99 {result['controller_call_p99_us']} us "
          f"over {len(times)} calls")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
