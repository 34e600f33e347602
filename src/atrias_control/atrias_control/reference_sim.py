"""Rigid hybrid-model reference simulator (the paper's "accurate physics simulator").

Pinned 5-DOF stance dynamics integrated with RK4 at the control period (zero-order-hold
torque), an event at swing-toe touchdown located inside the last period, then the rigid
impact map with leg relabelling. Independent of MuJoCo: it checks the gaits and the controller
against the same model they were designed on.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

import numpy as np

from atrias_control.controller import IOLinearizingController
from atrias_control.stepping import FALL
from atrias_description.model import PlanarAtriasModel, default_model


@dataclasses.dataclass
class StepRecord:
    index: int
    desired_step_length: float
    commanded_step_length: float
    actual_step_length: float
    foot_placement_error: float
    duration: float
    max_abs_torque: float
    max_abs_torque_unsaturated: float
    min_vertical_grf: float
    max_friction_ratio: float
    impact_impulse: tuple[float, float]
    saturated_ticks: int


@dataclasses.dataclass
class WalkResult:
    steps: list[StepRecord]
    fell: bool
    fall_reason: str
    stance_toe_x: float
    clamped_commands: int = 0  # step lengths the walk's gait lookups clamped into the library range

    def summary(self) -> dict:
        if not self.steps:
            return {"steps": 0, "fell": self.fell, "fall_reason": self.fall_reason}
        fpe = np.array([abs(s.foot_placement_error) for s in self.steps])
        return {
            "steps": len(self.steps),
            "fell": self.fell,
            "fall_reason": self.fall_reason,
            "fpe_mean_m": float(fpe.mean()),
            "fpe_max_m": float(fpe.max()),
            "torque_peak_nm": float(max(s.max_abs_torque for s in self.steps)),
            "torque_peak_unsaturated_nm": float(max(s.max_abs_torque_unsaturated for s in self.steps)),
            "saturated_ticks": int(sum(s.saturated_ticks for s in self.steps)),
            "min_vertical_grf_n": float(min(s.min_vertical_grf for s in self.steps)),
            "max_friction_ratio": float(max(s.max_friction_ratio for s in self.steps)),
            "max_impact_impulse_ns": float(max(s.impact_impulse[1] for s in self.steps)),
        }


class ReferenceSimulator:
    def __init__(self, model: PlanarAtriasModel | None = None, control_period: float = 1e-3,
                 max_step_time: float = 2.0):
        self.model = model if model is not None else default_model()
        self.dt = control_period
        self.max_step_time = max_step_time
        self._b = self.model.input_matrix5
        self._fast = self.model.fast

    def _accel(self, q, dq, u):
        d5, h5 = self._fast.pinned_terms(q, dq)
        return np.linalg.solve(d5, self._b @ u - h5.ravel())

    def _rk4(self, q, dq, u, h):
        k1q, k1v = dq, self._accel(q, dq, u)
        k2q, k2v = dq + 0.5 * h * k1v, self._accel(q + 0.5 * h * k1q, dq + 0.5 * h * k1v, u)
        k3q, k3v = dq + 0.5 * h * k2v, self._accel(q + 0.5 * h * k2q, dq + 0.5 * h * k2v, u)
        k4q, k4v = dq + h * k3v, self._accel(q + h * k3q, dq + h * k3v, u)
        return (q + h / 6 * (k1q + 2 * k2q + 2 * k3q + k4q),
                dq + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v))

    def _swing_height(self, q, dq):
        pos, vel = self._fast.swing_toe(q, dq)
        return float(pos[1]), float(vel[1]), float(pos[0])

    def walk(self, controller: IOLinearizingController, stone_positions: Sequence[float],
             step_length_for: Callable[[int, float], float] | None = None) -> WalkResult:
        """Walk from stone 0 over the given stone centres (x along the walk, stance toe on stone 0).

        step_length_for(step_index, true_step_length) returns what perception reports; the
        default is perfect perception (the true distance from the stance toe to the next stone).
        """
        stones = np.asarray(stone_positions, dtype=float)
        if len(stones) < 3 or np.any(np.diff(stones) <= 0):
            raise ValueError("need at least three increasing stone positions")
        perceive = step_length_for or (lambda _i, true_length: true_length)
        first_previous = float(stones[1] - stones[0])
        stance_x = float(stones[0])
        true_next = float(stones[1] - stance_x)
        q, dq = controller.library.start_state(first_previous, true_next)
        previous = first_previous
        steps: list[StepRecord] = []
        clamped = 0
        for index in range(len(stones) - 1):
            true_next = float(stones[index + 1] - stance_x)
            clamped += controller.start_step(previous, perceive(index, true_next), q, dq).clamped
            t, max_u, max_u_raw, min_fz, max_ratio, saturated = 0.0, 0.0, 0.0, math.inf, 0.0, 0
            height, _, _ = self._swing_height(q, dq)
            touchdown = None
            while t < self.max_step_time:
                out = controller.compute(q, dq)
                u = out.torque
                grf = self._fast.grf(q, dq, self._accel(q, dq, u))
                fx, fz = float(grf[0]), float(grf[1])
                max_u = max(max_u, float(np.max(np.abs(u))))
                max_u_raw = max(max_u_raw, float(np.max(np.abs(out.torque_unsaturated))))
                saturated += int(out.saturated)
                min_fz = min(min_fz, fz)
                if fz <= 0.0:
                    return WalkResult(steps, True, f"step {index}: stance foot lifts off (Fz = {fz:.1f} N)", stance_x, clamped)
                max_ratio = max(max_ratio, abs(fx) / fz)
                q_new, dq_new = self._rk4(q, dq, u, self.dt)
                new_height, _, _ = self._swing_height(q_new, dq_new)
                if out.s > 0.5 and new_height <= 0.0 < height:
                    # Locate the touchdown inside this period by secant iteration on the RK4 step.
                    lo, hi, h_lo, h_hi = 0.0, self.dt, height, new_height
                    for _ in range(30):
                        mid = hi - h_hi * (hi - lo) / (h_hi - h_lo)
                        qm, dqm = self._rk4(q, dq, u, mid)
                        hm, _, _ = self._swing_height(qm, dqm)
                        if abs(hm) < 1e-9:
                            break
                        if hm > 0:
                            lo, h_lo = mid, hm
                        else:
                            hi, h_hi = mid, hm
                    touchdown = (qm, dqm, t + mid)
                    break
                q, dq, height, t = q_new, dq_new, new_height, t + self.dt
                if abs(q[0]) > FALL.torso_pitch_rad or not np.all(np.isfinite(q)):
                    return WalkResult(steps, True, f"step {index}: torso pitch {q[0]:.2f} rad", stance_x, clamped)
                hip_z = float(self._fast.hip(q, dq)[0][1])
                if hip_z < FALL.hip_height_m:
                    return WalkResult(steps, True, f"step {index}: hip height {hip_z:.2f} m", stance_x, clamped)
            if touchdown is None:
                return WalkResult(steps, True, f"step {index}: no touchdown within {self.max_step_time} s", stance_x, clamped)
            q, dq, duration = touchdown
            _, _, toe_x = self._swing_height(q, dq)
            q, dq, impulse, old_stance_velocity = self.model.impact(q, dq)
            if impulse[1] <= 0.0:
                return WalkResult(steps, True, f"step {index}: impact impulse pulls the toe ({impulse[1]:.2f} N s)",
                                  stance_x, clamped)
            if old_stance_velocity[1] < 0.0:
                return WalkResult(steps, True, f"step {index}: trailing toe does not lift off after impact", stance_x, clamped)
            controller.record_touchdown(toe_x)
            steps.append(StepRecord(
                index=index, desired_step_length=true_next, commanded_step_length=controller.commanded_step_length,
                actual_step_length=toe_x, foot_placement_error=toe_x - true_next, duration=duration,
                max_abs_torque=max_u, max_abs_torque_unsaturated=max_u_raw, min_vertical_grf=min_fz,
                max_friction_ratio=max_ratio, impact_impulse=(float(impulse[0]), float(impulse[1])),
                saturated_ticks=saturated))
            stance_x += toe_x
            previous = toe_x
        return WalkResult(steps, False, "", stance_x, clamped)
