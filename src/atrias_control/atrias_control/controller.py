"""Input-output linearizing controller on the pinned 5-DOF model (paper Sec. III-C).

  y  = H0 q - B(alpha, s(q)),   s = (theta(q) - theta_start) / (theta_end - theta_start)
  u  = u* + (LgLf y)^-1 mu,     u* = -(LgLf y)^-1 Lf^2 y,   mu = -Kp y - Kd dy
then saturated to the motor torque limit. The gait (alpha, theta_start, theta_end) is chosen at
each impact by bilinear interpolation in the gait library for (previous, next) step lengths.
At call time one CasADi-generated C function evaluates the whole law (no rclpy, no CasADi VM).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import casadi as ca
import numpy as np

from atrias_control.gaits import bezier
from atrias_control.gaits.library import Gait, GaitLibrary
from atrias_description.codegen import CompiledFunction
from atrias_description.model import H0, H_THETA, PlanarAtriasModel, default_model


@dataclasses.dataclass(frozen=True)
class ControllerGains:
    # Critically damped output dynamics at 20 rad/s (reference gains 228.6 / 14.3 are
    # underdamped; see docs/choices.md).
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
    if not np.isfinite(value).all():
        raise NonFiniteInput(f"{name} contains NaN or inf: {value}")
    return value


class IOLinearizingController:
    def __init__(self, library: GaitLibrary, model: PlanarAtriasModel | None = None,
                 gains: ControllerGains | None = None, footstep_correction: bool = False,
                 impact_blend: bool = True):
        self.model = model if model is not None else default_model()
        self.library = library
        self.gains = gains or ControllerGains()
        self.torque_limit = self.model.params.torque_limit
        self.footstep_correction = footstep_correction
        self.impact_blend = impact_blend
        self._law = control_law(self.model)
        self._law_gain = None  # control_law_gain(model), compiled on first use
        self._gait_vector = None
        self.gait: Gait | None = None
        self.commanded_step_length = math.nan
        self.last_placement_error = 0.0

    # ---- gait switching at impact ---------------------------------------------------------
    def start_step(self, previous_step_length: float, desired_step_length: float,
                   q5: np.ndarray | None = None, dq5: np.ndarray | None = None) -> Gait:
        """Select the gait for the step that starts now.

        previous_step_length: the step just taken (the gait library's l0);
        desired_step_length: where the next foothold is (l1), before footstep correction.
        q5, dq5: the post-impact state. When given, the gait's first two Bezier coefficients
        (and theta_start) are reset so that y = 0 and dy = 0 right after the impact: the
        interpolated gait rarely starts exactly where the last step ended, and the output
        error would otherwise ask for a torque spike that saturates the motors and can lift the
        stance foot. The end of the step (coefficients 2-5, theta_end) and with it the foot
        placement are unchanged.
        """
        for name, value in (("previous step length", previous_step_length),
                            ("desired step length", desired_step_length)):
            if not math.isfinite(value):
                raise NonFiniteInput(f"{name} must be finite, got {value}")
        command = desired_step_length
        if self.footstep_correction:
            command = desired_step_length - self.last_placement_error
        self.gait = self.library.gait(previous_step_length, command)
        self.commanded_step_length = self.gait.step_length  # the command, clamped into the library range
        if q5 is not None and dq5 is not None and self.impact_blend:
            self.gait = self._blend_into(self.gait, _check_finite("post-impact positions", q5),
                                         _check_finite("post-impact velocities", dq5))
        self._gait_vector = np.concatenate([self.gait.alpha.ravel(order="F"),
                                            [self.gait.theta_start, self.gait.theta_end, self.gains.kp, self.gains.kd]])
        return self.gait

    @staticmethod
    def _blend_into(gait: Gait, q5: np.ndarray, dq5: np.ndarray) -> Gait:
        theta0 = float(H_THETA @ q5)
        span = gait.theta_end - theta0
        theta_rate = float(H_THETA @ dq5)
        if span * (gait.theta_end - gait.theta_start) <= 0 or abs(span) < 0.05 or theta_rate * span <= 0:
            return gait  # the phase would not advance from here: keep the library gait
        alpha = gait.alpha.copy()
        degree = alpha.shape[1] - 1
        alpha[:, 0] = H0 @ q5
        alpha[:, 1] = alpha[:, 0] + (H0 @ dq5) * span / (degree * theta_rate)
        return dataclasses.replace(gait, alpha=alpha, theta_start=theta0)

    def record_touchdown(self, actual_step_length: float):
        """Footstep-error feedback: remember how far the last step missed its command."""
        if math.isfinite(actual_step_length) and math.isfinite(self.commanded_step_length):
            self.last_placement_error = actual_step_length - self.commanded_step_length

    # ---- the control law -------------------------------------------------------------------
    def compute(self, q5: np.ndarray, dq5: np.ndarray) -> ControlOutput:
        if self.gait is None:
            raise RuntimeError("start_step() must select a gait before compute()")
        q5 = _check_finite("joint positions", q5)
        dq5 = _check_finite("joint velocities", dq5)
        return self._output(*self._law(q5, dq5, self._gait_vector))

    def _output(self, u, y, dy, s) -> ControlOutput:
        u_sat = np.clip(u, -self.torque_limit, self.torque_limit)
        return ControlOutput(torque=u_sat, torque_unsaturated=u, y=y, dy=dy, s=float(s[0]),
                             saturated=bool(np.any(u_sat != u)))

    def prepare_gain(self):
        """Build the gain's compiled function now (~0.2 s), not inside the first step."""
        if self._law_gain is None:
            self._law_gain = control_law_gain(self.model)

    def compute_with_gain(self, q5: np.ndarray, dq5: np.ndarray) -> tuple[ControlOutput, np.ndarray]:
        """compute(), and the law's gain d u_unsaturated / d (q5, dq5) at this state (4 x 10): what
        a held policy (atrias_control.policy) extrapolates the torque with between two calls."""
        if self.gait is None:
            raise RuntimeError("start_step() must select a gait before compute_with_gain()")
        self.prepare_gain()
        q5 = _check_finite("joint positions", q5)
        dq5 = _check_finite("joint velocities", dq5)
        *law, gain = self._law_gain(q5, dq5, self._gait_vector)  # one call: the gain shares the law's terms
        return self._output(*law), gain


@functools.lru_cache(maxsize=4)
def control_law_gain(model: PlanarAtriasModel) -> CompiledFunction:
    """control_law's outputs and d u / d (q5, dq5) (before saturation), one compiled function: the
    same numbers as control_law, bit for bit, in less than half the time of two calls (28 against 66 us)."""
    law = control_law(model).function
    q, dq = ca.SX.sym("q5", 5), ca.SX.sym("dq5", 5)
    gait = ca.SX.sym("gait", law.size_in(2))
    outputs = law(q, dq, gait)
    return CompiledFunction(ca.Function("io_control_law_with_gain", [q, dq, gait],
                                        [*outputs, ca.jacobian(outputs[0], ca.vertcat(q, dq))]))


@functools.lru_cache(maxsize=4)
def control_law(model: PlanarAtriasModel) -> CompiledFunction:
    """The whole I-O linearizing law as one compiled function of (q5, dq5, gait vector).

    gait vector = [alpha (4x6, column-major), theta_start, theta_end, kp, kd].
    Past S_MIN/S_MAX the phase saturates, so its derivatives vanish and h_d holds still.
    """
    q = ca.SX.sym("q5", 5)
    dq = ca.SX.sym("dq5", 5)
    gait = ca.SX.sym("gait", 4 * (bezier.DEGREE + 1) + 4)
    alpha = ca.reshape(gait[: 4 * (bezier.DEGREE + 1)], 4, bezier.DEGREE + 1)
    theta_start, theta_end, kp, kd = (gait[-4 + i] for i in range(4))
    s_raw = (ca.dot(ca.DM(H_THETA), q) - theta_start) / (theta_end - theta_start)
    s = ca.fmin(ca.fmax(s_raw, S_MIN), S_MAX)
    hd = alpha @ ca.vertcat(*bezier.basis(s))
    y = ca.DM(H0) @ q - hd
    jac_y = ca.jacobian(y, q)
    dy = jac_y @ dq
    d5, h5 = model.pinned_terms(q, dq)
    drift = ca.solve(d5, -h5)
    gain = ca.solve(d5, ca.DM(model.input_matrix5))
    lf2y = jac_y @ drift + ca.jacobian(dy, q) @ dq
    lglf = jac_y @ gain
    u = ca.solve(lglf, -kp * y - kd * dy - lf2y)
    return CompiledFunction(ca.Function("io_control_law", [q, dq, gait], [u, y, dy, s_raw]))
