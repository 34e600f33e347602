"""Map between MuJoCo's qpos/qvel and the CasADi model's coordinates.

MuJoCo has two passive hinges per leg (four-bar links 3 and 4) whose angles are fixed by the
motor angles: link 3 turns qb - qa relative to link 1, link 4 turns qa - qb relative to link 2.
"""

from __future__ import annotations

import mujoco
import numpy as np

LEG_JOINTS = ("motor_a", "link3_hinge", "motor_b", "link4_hinge")


class JointMap:
    def __init__(self, model: mujoco.MjModel):
        def adr(name):
            return int(model.jnt_qposadr[model.joint(name).id]), int(model.jnt_dofadr[model.joint(name).id])

        self.base = [adr(n) for n in ("base_x", "base_z", "base_pitch")]
        self.legs = {side: {j: adr(f"{side}_{j}") for j in LEG_JOINTS} for side in ("left", "right")}
        self.nq, self.nv = model.nq, model.nv
        # floating()'s gather, per stance leg: [x, z, pitch, qa_st, qb_st, qa_sw, qb_sw]
        self.floating_index: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for stance in ("left", "right"):
            swing = "right" if stance == "left" else "left"
            pairs = list(self.base) + [self.legs[side][motor] for side in (stance, swing) for motor in ("motor_a", "motor_b")]
            self.floating_index[stance] = (np.array([a for a, _ in pairs]), np.array([d for _, d in pairs]))

    def floating_to_qpos_matrix(self, stance: str) -> np.ndarray:
        """J with qvel = J @ dq7 for q7 = [x, z, pitch, qa_st, qb_st, qa_sw, qb_sw]."""
        swing = "right" if stance == "left" else "left"
        jac = np.zeros((self.nv, 7))
        for col, (_, dof) in enumerate(self.base):
            jac[dof, col] = 1.0
        for side, col in ((stance, 3), (swing, 5)):
            leg = self.legs[side]
            jac[leg["motor_a"][1], col] = 1.0
            jac[leg["motor_b"][1], col + 1] = 1.0
            jac[leg["link3_hinge"][1], [col, col + 1]] = (-1.0, 1.0)
            jac[leg["link4_hinge"][1], [col, col + 1]] = (1.0, -1.0)
        return jac

    def set_floating(self, data: mujoco.MjData, q7, dq7, stance: str):
        jac = self.floating_to_qpos_matrix(stance)
        # Every joint is a scalar hinge or slide, so qpos and qvel share the same layout.
        data.qpos[:] = jac @ np.asarray(q7, dtype=float)
        data.qvel[:] = jac @ np.asarray(dq7, dtype=float)

    def floating(self, data: mujoco.MjData, stance: str):
        qpos_index, qvel_index = self.floating_index[stance]
        return data.qpos[qpos_index], data.qvel[qvel_index]  # copies, not views
