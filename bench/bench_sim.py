"""Real-time factor of the in-process blind loop (MuJoCo + controller, no ROS), the render
time of one torso-camera image, and what one control tick of the simulator costs: MuJoCo's
steps and the task layer's event checks (touchdown, falls). Last line: JSON."""

import json
import time
import timeit

import mujoco
import numpy as np

from atrias_control.gaits.library import GaitLibrary
from atrias_sim.blind_walk import walk
from atrias_sim.camera import TorsoCamera
from atrias_sim.simulator import AtriasSimulator
from atrias_sim.terrain import generate
from atrias_sim.textures import TextureSet


def main():
    library = GaitLibrary.load()
    log = walk(generate(32, seed=11), library, steps=30)
    rtf = log.sim_time_s / log.wall_time_s

    terrain = generate(8, seed=12)
    sim = AtriasSimulator(terrain, textures=TextureSet())
    sim.reset(*library.start_state(0.6, 0.6))
    camera = TorsoCamera(sim.model, sim.robot.params.camera)
    for _ in range(5):
        camera.render(sim.data)
    times = []
    for _ in range(100):
        start = time.perf_counter()
        camera.render(sim.data)
        times.append(time.perf_counter() - start)
    camera.close()
    # one tick from the start state (the stance foot in contact, as in a walk): the median of 7 runs
    # of 100 ticks each, every run from the start state again (unpowered, the robot sags)
    def timed(call, ticks: int) -> float:
        sim.reset(*library.start_state(0.6, 0.6))
        return timeit.timeit(call, number=ticks) / ticks

    physics = [timed(lambda: mujoco.mj_step(sim.model, sim.data, nstep=sim.substeps), 100) for _ in range(7)]
    checks = [timed(sim._check_events, 2000) for _ in range(7)]
    result = {"blind_loop_real_time_factor": round(rtf, 2), "blind_loop_steps": len(log.impacts),
              "render_ms_median": round(1e3 * float(np.median(times)), 2),
              "render_ms_p99": round(1e3 * float(np.percentile(times, 99)), 2),
              "tick_physics_us": round(1e6 * float(np.median(physics)), 1),
              "tick_event_checks_us": round(1e6 * float(np.median(checks)), 1)}
    print(f"blind loop: {result['blind_loop_real_time_factor']} sim s per wall s over {len(log.impacts)} steps; "
          f"torso camera render {result['render_ms_median']} ms median, {result['render_ms_p99']} ms p99; a tick: "
          f"physics {result['tick_physics_us']} us, event checks {result['tick_event_checks_us']} us")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
