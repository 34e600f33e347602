"""Videos of a walk (OpenCV MP4, mp4v), written frame by frame so that a walk of any length
needs the same memory.

SideRecorder: the side camera alone (the blind walk's video).
WalkVideo: the vision walk as a roboticist wants to see it: the side view of the robot on the
stones, the step's torso-camera picture inset, and at each impact the true (red) and the
predicted (blue) landing points, drawn both in the side view and as lines across the next
stone in the picture, with the step number and the prediction error. A PNG strip of evenly
spaced steps goes beside the MP4.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import os
import queue
import threading
import time
from pathlib import Path

import cv2
import mujoco
import numpy as np

from atrias_sim.world import stone_geoms

TRUE_RGB = (230, 25, 25)
PREDICTED_RGB = (25, 80, 255)
TEXT_RGB = (255, 255, 255)
BURST_WAIT_S = 0.5
STRIP_DELAY_S = 0.1  # a strip frame this long after its step's picture: the estimate has come


def _open_writer(path: Path, fps: int, width: int, height: int) -> cv2.VideoWriter:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise RuntimeError(f"OpenCV cannot write a video to {path}: {error}") from None
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    if not writer.isOpened():
        raise RuntimeError(f"OpenCV cannot write an mp4v video to {path}")
    return writer


def _strip(frames: list[np.ndarray], columns: int = 4) -> np.ndarray:
    rows = [np.hstack(frames[i:i + columns] + [np.zeros_like(frames[0])] * (columns - len(frames[i:i + columns])))
            for i in range(0, len(frames), columns)]
    return np.vstack(rows)


class SideRecorder:
    """The side camera at `fps` frames per second of sim time; call it every tick."""

    def __init__(self, model: mujoco.MjModel, fps: int = 30, width: int = 480, height: int = 320):
        self.renderer = mujoco.Renderer(model, height, width)
        self.period, self.fps, self.size = 1.0 / fps, fps, (width, height)
        self.writer: cv2.VideoWriter | None = None
        self.strip: list[np.ndarray] = []
        self.frames = 0
        self._next = 0.0

    def start(self, video_path: Path):
        self.writer = _open_writer(Path(video_path), self.fps, *self.size)

    def __call__(self, sim):
        if sim.time + 1e-9 < self._next:
            return
        self._next += self.period
        self.renderer.update_scene(sim.data, camera="side")
        frame = self.renderer.render()
        if self.frames % 10 == 0 and len(self.strip) < 12:
            self.strip.append(frame.copy())
        self.writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
        self.frames += 1

    def close(self, strip_path: Path | None = None):
        if self.writer is not None:
            self.writer.release()
        if strip_path is not None and self.strip:
            cv2.imwrite(str(strip_path), cv2.cvtColor(_strip(self.strip), cv2.COLOR_RGB2BGR))
        self.renderer.close()


GROUND_RGBA = (0.36, 0.40, 0.30, 1.0)
GROUND_HALF_SIZE_M = (15.0, 5.0, 0.01)  # the video's ground: a box that follows the side camera


def video_model(model: mujoco.MjModel) -> mujoco.MjModel:
    """The video's own copy of the walk's model, with a plain box for ground: MuJoCo draws its
    infinite plane as a grid of many quads, 2/3 of a software-rendered side-view frame (24 ->
    11 ms of CPU at 480 x 270). The inset shows the ground as the robot saw it."""
    model = copy.deepcopy(model)
    ground = model.geom("ground").id
    model.geom_type[ground] = mujoco.mjtGeom.mjGEOM_BOX
    model.geom_size[ground] = GROUND_HALF_SIZE_M
    model.geom_matid[ground] = -1
    model.geom_rgba[ground] = GROUND_RGBA
    return model


class WalkVideo:
    """The vision walk's video. The simulator calls `on_tick` every tick, `on_view` with each
    step's picture, `on_estimate` when the step's estimate comes, and `close` at the end.

    Rendering and encoding run on a thread of their own (MuJoCo and OpenCV release the GIL), on
    a copy of the model fed with a snapshot of the state per frame: the walk's loop only copies
    the state, and the rendering uses the time the loop spends waiting for its commands.

    next_step arguments are atrias_sim.markers.NextStep (step_index, stance_toe_x, foot_y, top_z,
    true_step_length_m): the same points the markers draw."""

    QUEUE_FRAMES = 120  # the loop waits when the renderer is this far behind (memory stays bounded)

    def __init__(self, model: mujoco.MjModel, camera, path: Path, fps: int = 20, width: int = 640, height: int = 300,
                 strip_steps: list[int] | None = None):
        """camera: the walk's TorsoCamera (its pose and projection); strip_steps: the steps whose
        frame (0.1 s of sim time after the step's picture, its estimate drawn) the strip shows."""
        self.camera, self.path = camera, Path(path)
        self.fps, self.period, self.size = fps, 1.0 / fps, (width, height)
        self.writer = _open_writer(self.path, fps, width, height)
        self.strip_steps = set(strip_steps or [])
        self.strip: dict[int, np.ndarray] = {}
        self.frames = 0
        self._next = 0.0
        self._overlay: _Overlay | None = None  # what the frames draw over the side view
        self._step = None  # the NextStep being walked
        self._predicted: tuple[bool, float, float] | None = None  # valid, step length, sigma
        self._strip_at: float | None = None  # sim time of the next strip frame
        self._closed = False
        self._error: BaseException | None = None
        self._stones = np.array(stone_geoms(model), dtype=int)
        self._queue: queue.Queue = queue.Queue(maxsize=self.QUEUE_FRAMES)
        self._thread = threading.Thread(target=self._render_loop, args=(video_model(model),), daemon=True,
                                        name="walk-video")
        self._thread.start()

    # ---- events (the walk's thread) ----------------------------------------------------------
    def on_view(self, image: np.ndarray, next_step, data: mujoco.MjData):
        self._step, self._predicted = next_step, None
        self._pose = self.camera.pose(data)
        self._raw_picture = np.array(image, copy=True)
        self._update_overlay()
        self._strip_at = data.time + STRIP_DELAY_S if next_step.step_index in self.strip_steps else None

    def on_estimate(self, step_index: int, valid: bool, step_length_m: float, sigma_m: float):
        if self._step is None or step_index != self._step.step_index:
            return  # a stale estimate of another step
        self._predicted = (bool(valid), float(step_length_m), float(sigma_m))
        self._update_overlay()

    def on_tick(self, sim):
        if sim.time + 1e-9 < self._next or self._closed:
            return
        self._next += self.period
        if self._error is not None:
            raise RuntimeError(f"the walk video failed: {self._error}") from self._error
        strip_step = None
        if self._strip_at is not None and sim.time >= self._strip_at:
            strip_step, self._strip_at = self._step.step_index, None
        model, stones = sim.model, self._stones  # the stone window moves stones, each picture the light
        self._queue.put((sim.data.qpos.copy(), model.geom_pos[stones], model.geom_size[stones], model.light_pos.copy(),
                         model.light_dir.copy(), self._overlay, strip_step))
        self.frames += 1

    def close(self):
        if self._closed:
            return
        self._closed = True
        self._queue.put(None)
        self._thread.join()
        self.writer.release()
        if self.strip:
            frames = [self.strip[k] for k in sorted(self.strip)]
            cv2.imwrite(str(self.strip_path), cv2.cvtColor(_strip(frames), cv2.COLOR_RGB2BGR))
        if self._error is not None:
            raise RuntimeError(f"the walk video failed: {self._error}") from self._error

    @property
    def strip_path(self) -> Path:
        return self.path.with_name(self.path.stem + "_strip.png")

    # ---- what the frames show ----------------------------------------------------------------
    def _points(self):
        """(rgb, step length) of the points to draw: the truth, and the prediction if valid."""
        points = [(TRUE_RGB, self._step.true_step_length_m)]
        if self._predicted is not None and self._predicted[0]:
            points.append((PREDICTED_RGB, self._predicted[1]))
        return points

    def _update_overlay(self):
        picture = self._raw_picture.copy()
        step = self._step
        posts = []
        for rgb, length in self._points():
            x = step.stance_toe_x + length
            posts.append((x, step.foot_y, step.top_z, rgb))
            # a line across the next stone's top at the landing point (the planar robot's feet
            # keep their lateral plane; the line spans +-0.15 m around it)
            ends = np.array([[x, step.foot_y + dy, step.top_z] for dy in (-0.15, 0.15)])
            pixels, in_front = self.camera.project(self._pose, ends)
            if in_front.all() and np.isfinite(pixels).all():
                a, b = (tuple(int(round(c)) for c in p) for p in pixels)
                cv2.line(picture, a, b, rgb, 2, cv2.LINE_AA)
        self._overlay = _Overlay(picture, tuple(posts), self._caption())  # a new object: frames queued keep theirs

    def _caption(self) -> str:
        step = self._step
        text = f"step {step.step_index}  true {step.true_step_length_m:.3f} m"
        if self._predicted is None:
            return text + "  (no estimate)"
        valid, length, sigma = self._predicted
        if not valid:
            return text + "  estimate invalid"
        return text + (f"  predicted {length:.3f} m +- {100 * sigma:.1f} cm  error "
                       f"{100 * (length - step.true_step_length_m):+.1f} cm")

    # ---- the render thread -------------------------------------------------------------------
    def _render_loop(self, model: mujoco.MjModel):
        renderer = None
        try:
            with contextlib.suppress(OSError, AttributeError):
                # The lowest priority, for this thread and the GL threads it starts: the walk's
                # loop (and in lockstep the other nodes) come first, the video uses what is left.
                os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
            width, height = self.size
            renderer = mujoco.Renderer(model, height, width)  # its GL context belongs to this thread
            data = mujoco.MjData(model)
            ground, side = model.geom("ground").id, model.camera("side").id
            while (job := self._next_job()) is not None:
                if self._error is not None:
                    continue  # drain, so that the walk never blocks on a dead renderer
                qpos, geom_pos, geom_size, light_pos, light_dir, overlay, strip_step = job
                model.geom_pos[self._stones], model.geom_size[self._stones] = geom_pos, geom_size
                model.light_pos[:], model.light_dir[:] = light_pos, light_dir
                data.qpos[:] = qpos
                mujoco.mj_forward(model, data)
                # under the camera, its top face at z = 0 (a world geom: its pose is read from data)
                data.geom_xpos[ground] = (data.cam_xpos[side][0], 0.0, -GROUND_HALF_SIZE_M[2])
                frame = self._compose(renderer, data, overlay)
                self.writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
                if strip_step is not None:
                    self.strip[strip_step] = cv2.resize(frame, (width // 2, height // 2), interpolation=cv2.INTER_AREA)
        except BaseException as error:  # said by the walk's thread at its next frame or at close
            self._error = error
            while self._queue.get() is not None:
                pass
        finally:
            if renderer is not None:
                renderer.close()

    def _next_job(self):
        if self._queue.empty():
            # Let a few frames gather and render them in a burst: frames rendered one at a time
            # inside the walk cost more CPU each than in a tight loop (warm GL threads, likely).
            time.sleep(BURST_WAIT_S)
        return self._queue.get()

    @staticmethod
    def _compose(renderer: mujoco.Renderer, data: mujoco.MjData, overlay: _Overlay | None) -> np.ndarray:
        renderer.update_scene(data, camera="side")
        # shadows and reflections: a third of a software-rendered side-view frame
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION):
            renderer.scene.flags[flag] = 0
        if overlay is None:
            return renderer.render().copy()
        scene = renderer.scene
        for x, y, z, rgb in overlay.posts:
            if scene.ngeom >= scene.maxgeom:
                break
            # a thin post standing on the landing point
            mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_BOX, np.array([0.01, 0.03, 0.08]),
                                np.array([x, y, z + 0.08]), np.eye(3).flatten(),
                                np.array([*np.array(rgb) / 255.0, 1.0], dtype=np.float32))
            scene.ngeom += 1
        frame = renderer.render().copy()
        h, w = overlay.picture.shape[:2]
        frame[6:6 + h, 6:6 + w] = overlay.picture
        cv2.rectangle(frame, (5, 5), (6 + w, 6 + h), TEXT_RGB, 1)
        cv2.putText(frame, overlay.caption, (8, frame.shape[0] - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, TEXT_RGB, 1,
                    cv2.LINE_AA)
        return frame


@dataclasses.dataclass(frozen=True)
class _Overlay:
    picture: np.ndarray  # the step's torso-camera picture with the step lines
    posts: tuple  # (x, y, z, rgb) landing points for the side view
    caption: str
