"""The walk's video: the camera projection its lines use, and the MP4 and strip it writes."""

import cv2
import mujoco
import numpy as np
import pytest

from atrias_control.gaits.library import GaitLibrary
from atrias_sim.camera import TorsoCamera
from atrias_sim.simulator import AtriasSimulator
from atrias_sim.terrain import generate
from atrias_sim.textures import TextureSet


@pytest.fixture(scope="module")
def standing():
    library = GaitLibrary.load()
    terrain = generate(12, 3)
    sim = AtriasSimulator(terrain, textures=TextureSet())
    sim.reset(*library.start_state(0.6, 0.6))
    camera = TorsoCamera(sim.model, sim.robot.params.camera)
    yield sim, camera, terrain
    camera.close()


def test_the_projection_lands_on_the_stone_the_picture_shows(standing):
    """The top-face centre of each stone in view projects onto a pixel that MuJoCo's own
    segmentation of the same picture gives to that stone."""
    from atrias_sim.world import stone_geoms

    sim, camera, terrain = standing
    renderer = mujoco.Renderer(sim.model, camera.mount.render_size, camera.mount.render_size)
    renderer.enable_segmentation_rendering()
    renderer.update_scene(sim.data, camera=camera.camera, scene_option=camera.scene_option)
    segmentation = renderer.render()[:, camera.crop:camera.mount.render_size - camera.crop, 0]
    renderer.close()
    geom_of_stone = {}
    for geom in stone_geoms(sim.model):
        for index, stone in enumerate(terrain.stones):
            if np.allclose(sim.model.geom_pos[geom][:2], [stone.x, stone.y]):
                geom_of_stone[index] = geom
    pose = camera.pose(sim.data)
    centres = np.array([[stone.x, stone.y, stone.height] for stone in terrain.stones])
    pixels, in_front = camera.project(pose, centres)
    height, width = segmentation.shape
    checked = 0
    for index, ((u, v), front) in enumerate(zip(pixels, in_front)):
        if front and 0 <= u < width and 0 <= v < height and index in geom_of_stone:
            assert segmentation[int(round(v)), int(round(u))] == geom_of_stone[index], index
            checked += 1
    assert checked >= 2  # the next stone and the one after it, at least
    behind = camera.project(pose, np.array([pose[0] + 5.0 * pose[1][:, 2]]))[1]  # 5 m behind (it looks along -z)
    assert not behind[0]


def test_a_walk_video_has_every_frame_the_inset_and_a_strip(tmp_path):
    """Frames at the video's rate of sim time, each with the step's picture inset; the strip
    holds the steps asked for; a video that cannot be written says so."""
    from atrias_sim import markers
    from atrias_sim.blind_walk import walk
    from atrias_sim.video import WalkVideo

    library = GaitLibrary.load()
    terrain = generate(6, 5)
    sim = AtriasSimulator(terrain, textures=TextureSet())
    camera = TorsoCamera(sim.model, sim.robot.params.camera)
    video = WalkVideo(sim.model, camera, tmp_path / "walk.mp4", fps=20, strip_steps=[0, 2])
    pictures, view_times = {}, {}

    def on_tick(sim):
        step = markers.next_step(sim)
        if step is not None and step.step_index not in pictures:
            pictures[step.step_index], view_times[step.step_index] = camera.render(sim.data), sim.time
            video.on_view(pictures[step.step_index], step, sim.data)
            video.on_estimate(step.step_index, True, step.true_step_length_m + 0.02, 0.01)
        video.on_tick(sim)

    log = walk(terrain, library, 3, on_tick=on_tick, sim=sim)
    video.close()
    camera.close()
    assert not log.summary()["fell"]
    capture = cv2.VideoCapture(str(tmp_path / "walk.mp4"))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
    assert len(frames) == video.frames == int(np.floor(sim.time * 20 + 1e-6)) + 1
    assert frames[0].shape == (300, 640, 3)
    # the last frame's inset is the picture of the last step begun by then (lossy MP4: a small
    # mean difference; the other steps' pictures differ by far more)
    shown = max(step for step, time in view_times.items() if time <= (len(frames) - 1) / 20)
    picture = pictures[shown].astype(float)
    inset = frames[-1][6:6 + picture.shape[0], 6:6 + picture.shape[1]].astype(float)
    assert np.abs(inset - picture).mean() < 8.0
    assert min(np.abs(inset - other.astype(float)).mean() for step, other in pictures.items() if step != shown) > 15.0
    strip = cv2.imread(str(tmp_path / "walk_strip.png"))
    assert strip.shape == (150, 4 * 320, 3)  # two steps at half size, a row of four


def test_a_video_that_cannot_be_written_is_refused(tmp_path):
    from atrias_sim.video import WalkVideo

    sim = AtriasSimulator(generate(3, 0), textures=TextureSet())
    (tmp_path / "file").write_text("")
    with pytest.raises(RuntimeError, match="cannot write"):
        WalkVideo(sim.model, None, tmp_path / "file" / "walk.mp4")
