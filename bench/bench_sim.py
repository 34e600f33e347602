"""Real-time factor of the in-process blind loop (MuJoCo + controller, no ROS) and the render
time of one torso-camera image. Last line: JSON."""

import json
import time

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
    result = {"blind_loop_real_time_factor": round(rtf, 2), "blind_loop_steps": len(log.impacts),
              "render_ms_median": round(1e3 * float(np.median(times)), 2),
              "render_ms_p99": round(1e3 * float(np.percentile(times, 99)), 2)}
    print(f"blind loop: {result['blind_loop_real_time_factor']} sim s per wall s over {len(log.impacts)} steps; "
          f"torso camera render {result['render_ms_median']} ms median, {result['render_ms_p99']} ms p99")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
