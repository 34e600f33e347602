"""Input-output linearizing controller on the pinned 5-DOF model (paper Sec. III-C).

  y  = H0 q - B(alpha, s(q)),   s = (theta(q) - theta_start) / (theta_end - theta_start)
  u  = u* + (LgLf y)^-1 mu,     u* = -(LgLf y)^-1 Lf^2 y,   mu = -Kp y - Kd dy
then saturated to the motor torque limit. The gait (alpha, theta_start, theta_end) is chosen at
each impact by bilinear interpolation in the gait library for (previous, next) step lengths.
Pure NumPy at call time, plus one CasADi-generated function for D(q), H(q, dq).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from atrias_control.gaits import bezier
from atrias_control.gaits.library import Gait, GaitLibrary
from atrias_control.robot.model import H0, H_THETA, PlanarAtriasModel, default_model


@dataclasses.dataclass(frozen=True)
class ControllerGains:
    # Critically damped output dynamics at 20 rad/s (reference gains 228.6 / 14.3 are
    # underdamped; see README "Choices").
    kp: float = 400.0
    kd: float = 40.0


@dataclasses.dataclass
class ControlOutput:
    torque: np.ndarray  # saturated motor torque [N m]
    torque_unsaturated: np.ndarray
    y: np.ndarray
    dy: np.ndarray
    s: float
    saturated: bool


S_MIN, S_MAX = -0.2, 1.3


class NonFiniteInput(ValueError):
    pass


def _check_finite(name: str, value: np.ndarray) -> np.ndarray:
    value = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(value)):
        raise NonFiniteInput(f"{name} contains NaN or inf: {value}")
    return value


class IOLinearizingController:
    def __init__(self, library: GaitLibrary, model: PlanarAtriasModel | None = None,
                 gains: ControllerGains | None = None, footstep_correction: bool = False):
        self.model = model if model is not None else default_model()
        self.library = library
        self.gains = gains or ControllerGains()
        self.torque_limit = self.model.params.torque_limit
        self.footstep_correction = footstep_correction
        self._input_matrix = self.model.input_matrix5
        self.gait: Gait | None = None
        self.commanded_step_length = math.nan
        self.previous_commanded_step_length = math.nan
        self.last_placement_error = 0.0

    # ---- gait switching at impact ---------------------------------------------------------
    def start_step(self, previous_step_length: float, desired_step_length: float) -> Gait:
        """Select the gait for the step that starts now.

        previous_step_length: the step just taken (the gait library's l0);
        desired_step_length: where the next foothold is (l1), before footstep correction.
        """
        for name, value in (("previous step length", previous_step_length),
                            ("desired step length", desired_step_length)):
            if not math.isfinite(value):
                raise NonFiniteInput(f"{name} must be finite, got {value}")
        command = desired_step_length
        if self.footstep_correction:
            command = desired_step_length - self.last_placement_error
        self.previous_commanded_step_length = self.commanded_step_length
        self.commanded_step_length = self.library.clamp(command)
        self.gait = self.library.gait(previous_step_length, self.commanded_step_length)
        return self.gait

    def record_touchdown(self, actual_step_length: float):
        """Footstep-error feedback: remember how far the last step missed its command."""
        if math.isfinite(actual_step_length) and math.isfinite(self.commanded_step_length):
            self.last_placement_error = actual_step_length - self.commanded_step_length

    # ---- the control law -------------------------------------------------------------------
    def phase(self, q5: np.ndarray) -> float:
        gait = self.gait
        return (float(H_THETA @ q5) - gait.theta_start) / (gait.theta_end - gait.theta_start)

    def compute(self, q5: np.ndarray, dq5: np.ndarray) -> ControlOutput:
        if self.gait is None:
            raise RuntimeError("start_step() must select a gait before compute()")
        q5 = _check_finite("joint positions", q5)
        dq5 = _check_finite("joint velocities", dq5)
        gait = self.gait
        span = gait.theta_end - gait.theta_start
        s_raw = (float(H_THETA @ q5) - gait.theta_start) / span
        # Extrapolate the Bezier polynomials a little past [0, 1]: an interpolated gait may touch
        # down slightly after s = 1, and freezing h_d there would jerk the legs (a torque spike
        # that lifts the stance foot). Far outside, hold the posture.
        s = min(max(s_raw, S_MIN), S_MAX)
        hd, dhd, ddhd = bezier.derivatives(gait.alpha, s)
        if s_raw != s:
            dhd = np.zeros_like(dhd)
            ddhd = np.zeros_like(ddhd)
        ds_dq = H_THETA / span
        ds = float(ds_dq @ dq5)
        jac_y = H0 - np.outer(dhd, ds_dq)
        y = H0 @ q5 - hd
        dy = jac_y @ dq5
        d5, h5 = self.model.pinned_terms(q5, dq5)
        d5 = np.asarray(d5)
        rhs = np.linalg.solve(d5, np.column_stack([-np.asarray(h5).ravel(), self._input_matrix]))
        drift, gain = rhs[:, 0], rhs[:, 1:]
        lf2y = jac_y @ drift - ddhd * ds**2
        lglf = jac_y @ gain
        mu = -self.gains.kp * y - self.gains.kd * dy
        u = np.linalg.solve(lglf, mu - lf2y)
        u_sat = np.clip(u, -self.torque_limit, self.torque_limit)
        return ControlOutput(torque=u_sat, torque_unsaturated=u, y=y, dy=dy, s=s_raw,
                             saturated=bool(np.any(u_sat != u)))
