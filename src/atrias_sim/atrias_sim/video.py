"""Side-view recording of a walk: an MP4 and a PNG strip of every 10th frame (OpenCV)."""

from __future__ import annotations

from pathlib import Path

import cv2
import mujoco
import numpy as np


class SideRecorder:
    def __init__(self, model: mujoco.MjModel, fps: int = 30, width: int = 480, height: int = 320):
        self.renderer = mujoco.Renderer(model, height, width)
        self.period = 1.0 / fps
        self.fps = fps
        self.frames: list[np.ndarray] = []
        self._next = 0.0

    def __call__(self, sim):
        if sim.time + 1e-9 < self._next:
            return
        self._next += self.period
        self.renderer.update_scene(sim.data, camera="side")
        self.frames.append(self.renderer.render().copy())

    def write(self, video_path: Path, strip_path: Path | None = None, strip_every: int = 10, strip_max: int = 12):
        video_path = Path(video_path)
        video_path.parent.mkdir(parents=True, exist_ok=True)
        h, w = self.frames[0].shape[:2]
        writer = cv2.VideoWriter(str(video_path), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (w, h))
        for frame in self.frames:
            writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
        writer.release()
        if strip_path is not None:
            picks = self.frames[::strip_every][:strip_max]
            rows = [np.hstack(picks[i:i + 4] + [np.zeros_like(picks[0])] * (4 - len(picks[i:i + 4])))
                    for i in range(0, len(picks), 4)]
            cv2.imwrite(str(strip_path), cv2.cvtColor(np.vstack(rows), cv2.COLOR_RGB2BGR))
        self.renderer.close()
