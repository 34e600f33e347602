"""MuJoCo physics of planar ATRIAS on stepping stones: the task layer above the compiled model.

It owns stance bookkeeping, touchdown detection (an event that closes a step), fall detection
and per-step contact measurements. It knows nothing of ROS or of the controller: callers pass
motor torques by motor (left a, left b, right a, right b) and read the pinned-model state the
controller expects.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

from atrias_control.policy import all_finite
from atrias_control.stepping import FALL
from atrias_description.mjcf import FOOT_RADIUS
from atrias_description.model import default_model
from atrias_sim.robot_state import JointMap
from atrias_sim.terrain import Terrain
from atrias_sim.world import StoneWindow, build_model, slot_count

SIDES = ("left", "right")


def other(side: str) -> str:
    return "right" if side == "left" else "left"


@dataclasses.dataclass
class Impact:
    step_index: int  # the step that just ended
    time: float
    stance_leg: str  # the new stance leg
    stone_index: int  # stone landed on, -1 if none
    on_stone: bool
    foot_placement_error: float  # toe x (the foot sphere's centre) minus the target stone's centre x
    target_stone_index: int
    actual_step_length: float
    toe_position: np.ndarray
    camera_position: np.ndarray
    stance_slip: float  # how far the previous stance toe slid during its stance [m]
    stance_penetration: float  # deepest penetration of that toe into its stone [m]
    pre_impact_q5: np.ndarray  # pinned state just before touchdown, old stance leg first
    pre_impact_dq5: np.ndarray


@dataclasses.dataclass
class Fall:
    time: float
    step_index: int
    reason: str


class AtriasSimulator:
    def __init__(self, terrain: Terrain, control_period: float = 1e-3, textures=None):
        self.terrain = terrain
        self.model = build_model(terrain, textures, slots=slot_count(terrain))
        self.window = StoneWindow(self.model, terrain)
        self.data = mujoco.MjData(self.model)
        self.control_period = control_period
        self.substeps = max(1, int(round(control_period / self.model.opt.timestep)))
        if abs(self.substeps * self.model.opt.timestep - control_period) > 1e-12:
            raise ValueError(f"control period {control_period} is not a multiple of the physics step "
                             f"{self.model.opt.timestep}")
        self.joints = JointMap(self.model)
        (_, _), (self._hip_z_qpos, _), (self._pitch_qpos, _) = self.joints.base
        # joint_state()'s gather: JOINT_NAMES (the base, left a, b, right a, b) is the left-stance floating order
        self._state_qpos, self._state_qvel = self.joints.floating_index["left"]
        self.robot = default_model()
        self._foot_geom = {side: self.model.geom(f"{side}_foot").id for side in SIDES}
        self._ground_geom = self.model.geom("ground").id
        self._torso_geom = self.model.geom("torso").id
        self._toe_site = {side: self.model.site(f"{side}_toe").id for side in SIDES}
        self._camera = self.model.camera("torso_camera").id
        self._actuators = [self.model.actuator(f"{side}_motor_{m}").id for side in SIDES for m in "ab"]
        # set_motor_torque's write: a slice when the motors are ctrl[0:4] in order (the MJCF's), cheaper
        self._ctrl_index = slice(0, 4) if self._actuators == [0, 1, 2, 3] else self._actuators
        # pinned_vector()'s gather per stance leg: pitch and the four motors, positions then velocities
        self._pinned_index = {stance: (qpos_index[2:], qvel_index[2:])
                              for stance, (qpos_index, qvel_index) in self.joints.floating_index.items()}
        self.stance = "left"
        self.step_index = 0
        self.target_stone = 1

    # ---- state ----------------------------------------------------------------------------
    def reset(self, q5: np.ndarray, dq5: np.ndarray, stance: str = "left"):
        """Place the robot in pinned state (q5, dq5) with the stance toe on stone 0's centre."""
        stone = self.terrain.stones[0]
        if stone.side != stance:
            raise ValueError(f"stone 0 is on the {stone.side} side, the stance foot is {stance}")
        q7, dq7 = (np.asarray(v, dtype=float).ravel() for v in self.robot.lift(q5, dq5))
        q7[0] += stone.x
        q7[1] += stone.height + FOOT_RADIUS
        mujoco.mj_resetData(self.model, self.data)
        self.window.show(0)
        self.joints.set_floating(self.data, q7, dq7, stance)
        mujoco.mj_forward(self.model, self.data)
        self.stance = stance
        self.step_index = 0
        self.target_stone = 1
        self._stance_toe_start_x = float(self.toe(stance)[0])
        self._step_start_time = 0.0
        self._slip = 0.0
        self._penetration = 0.0

    @property
    def time(self) -> float:
        return float(self.data.time)

    def toe(self, side: str) -> np.ndarray:
        return self.data.site_xpos[self._toe_site[side]]

    def camera_position(self) -> np.ndarray:
        return self.data.cam_xpos[self._camera].copy()

    def floating_state(self):
        """(q7, dq7) in stance/swing order."""
        return self.joints.floating(self.data, self.stance)

    def joint_state(self):
        """(positions, velocities, efforts) in robot.joints.JOINT_NAMES order: what the encoders
        and motor drivers report (the planar base is measured too, as in the paper's simulation)."""
        return (self.data.qpos[self._state_qpos].tolist(), self.data.qvel[self._state_qvel].tolist(),
                [0.0, 0.0, 0.0] + self.data.ctrl[self._actuators].tolist())

    def base_pose(self) -> tuple[float, float, float]:
        """The planar base (x, z, pitch): the torso origin (hip) in the world, pitch leaning back."""
        return tuple(float(self.data.qpos[adr]) for adr, _ in self.joints.base)

    def hinge_angles(self) -> dict[str, float]:
        """Every leg hinge's angle by MJCF joint name (= the URDF's revolute joints): the four
        motors and the four-bar's passive hinges, as MuJoCo has them (the closure is a soft
        constraint, so these are read, not derived from the motors)."""
        return {f"{side}_{joint}": float(self.data.qpos[adr])
                for side, leg in self.joints.legs.items() for joint, (adr, _) in leg.items()}

    def pinned_state(self):
        """(q5, dq5) for the controller: pitch and the four motor angles, stance leg first."""
        q7, dq7 = self.floating_state()
        return q7[2:], dq7[2:]

    def pinned_vector(self) -> np.ndarray:
        """pinned_state() as one 10-vector (q5, dq5): what a held policy reads every tick."""
        qpos_index, qvel_index = self._pinned_index[self.stance]
        return np.concatenate((self.data.qpos[qpos_index], self.data.qvel[qvel_index]))

    # ---- stepping -------------------------------------------------------------------------
    def set_motor_torque(self, torque: np.ndarray):
        """Motor torques [left a, left b, right a, right b] (joints.MOTOR_JOINTS) in N m, motor side."""
        u = np.asarray(torque, dtype=float)
        if u.shape != (4,) or not all_finite(u):
            raise ValueError(f"torque must be 4 finite numbers, got {u}")
        self.data.ctrl[self._ctrl_index] = u

    def step(self):
        """Advance one control period. Returns an Impact, a Fall, or None."""
        mujoco.mj_step(self.model, self.data, nstep=self.substeps)  # MuJoCo's own loop: one call, the same steps
        return self._check_events()

    def _contacts(self) -> list[list[int]]:
        if not self.data.ncon:
            return []
        return self.data.contact.geom.tolist()  # Python ints already

    def _check_events(self):
        # Python floats throughout: the checks run every tick, and a numpy scalar op costs ~10x a
        # float's (19 -> ~7 us a tick); every comparison is the one the numpy version made.
        data = self.data
        t = data.time
        qpos = data.qpos.tolist()
        stance_x, _, stance_z = data.site_xpos[self._toe_site[self.stance]].tolist()
        self._slip = max(self._slip, abs(stance_x - self._stance_toe_start_x))
        stone = self.terrain.stones[self.target_stone - 1] if self.target_stone >= 1 else None
        if stone is not None:
            self._penetration = max(self._penetration, stone.height - (stance_z - FOOT_RADIUS))
        if not (math.isfinite(sum(qpos)) or all(map(math.isfinite, qpos))):  # a finite sum has finite terms
            return Fall(t, self.step_index, "simulation diverged (non-finite state)")
        pitch = qpos[self._pitch_qpos]
        if abs(pitch) > FALL.torso_pitch_rad:
            return Fall(t, self.step_index, f"torso pitch {math.degrees(pitch):.0f} deg")
        hip_height = qpos[self._hip_z_qpos] - stance_z + FOOT_RADIUS
        if hip_height < FALL.hip_height_m:
            return Fall(t, self.step_index, f"hip height {hip_height:.2f} m above the stance foot")
        swing = other(self.stance)
        swing_geom = self._foot_geom[swing]
        swing_x, _, swing_z = data.site_xpos[self._toe_site[swing]].tolist()
        target = self.terrain.stones[min(self.target_stone, len(self.terrain.stones) - 1)]
        if swing_z - FOOT_RADIUS < target.height - 0.03:
            # All stone tops are level and the ground is lower: a swing foot this low has
            # passed beside its stone.
            return Fall(t, self.step_index, f"swing foot dropped below the stone tops at x = {swing_x:.3f} m: "
                                            f"missed stone {self.target_stone} (centre {target.x:.3f} m)")
        for g1, g2 in self._contacts():
            if self._torso_geom in (g1, g2):
                return Fall(t, self.step_index, "torso touched the terrain")
            if swing_geom not in (g1, g2):
                continue
            # Touchdown guard: the swing foot has passed the stance foot, and the step is not
            # just starting (the trailing foot may scuff at lift-off).
            if t - self._step_start_time < 0.15 or swing_x <= stance_x:
                continue
            other_geom = g2 if g1 == swing_geom else g1
            return self._touchdown(other_geom)
        if t - self._step_start_time > 3.0:
            return Fall(t, self.step_index, "no touchdown within 3 s")
        return None

    def _touchdown(self, geom: int) -> Impact | Fall:
        swing = other(self.stance)
        toe = self.toe(swing).copy()
        old_toe = self.toe(self.stance).copy()
        stone_index = self.window.stone_index(geom)
        target = self.terrain.stones[self.target_stone]
        # On the stone = touching a stone's top face (not its side, not the ground).
        on_stone = (stone_index >= 0 and self.terrain.stones[stone_index].contains_x(float(toe[0]))
                    and float(toe[2]) - FOOT_RADIUS > self.terrain.stones[stone_index].height - 0.01)
        q5_pre, dq5_pre = self.pinned_state()
        impact = Impact(
            step_index=self.step_index,
            time=self.time,
            stance_leg=swing,
            stone_index=stone_index,
            on_stone=bool(on_stone),
            foot_placement_error=float(toe[0] - target.x),
            target_stone_index=self.target_stone,
            actual_step_length=float(toe[0] - old_toe[0]),
            toe_position=toe,
            camera_position=self.camera_position(),
            stance_slip=self._slip,
            stance_penetration=self._penetration,
            pre_impact_q5=q5_pre,
            pre_impact_dq5=dq5_pre,
        )
        self.stance = swing
        self.step_index += 1
        self.target_stone += 1
        self.window.show(self.target_stone - 1, self.data)
        self._step_start_time = self.time
        self._stance_toe_start_x = float(toe[0])
        self._slip = 0.0
        self._penetration = 0.0
        return impact

    @property
    def next_stone(self):
        if self.target_stone >= len(self.terrain.stones):
            return None
        return self.terrain.stones[self.target_stone]
