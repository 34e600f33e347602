"""A torque policy held for several control ticks (no rclpy).

The I-O linearizing law is evaluated every `hold_ticks` ticks; in between, the motor side applies
its first-order expansion about the state it was evaluated at,

    u(x) = clip(u(x0) + (du/dx)(x0) (x - x0), -limit, limit),   x = (q5, dq5) pinned,

as a motor drive applies a feedforward torque plus PD gains between two commands of a slower
planner. On the tick the law was evaluated at, x = x0 and the torque is the law's own. The
simulator and the in-process loop both apply it through `HeldPolicy.torque`, so a lockstep walk
through the graph and the same walk in one loop give the same numbers.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from atrias_interfaces.joints import motor_order, stance_swing_to_motors

STATE_SIZE = 10  # pinned q5 and dq5
# The law every 8 ms (125 Hz) and its expansion every 1 ms tick between: on the tuning seeds it
# fell as often as the law every tick (8 of 15) with a lower mean prediction error (0.88 against
# 0.91 cm), and it serves 8 ticks per lockstep round trip (docs/choices.md, held policies)
DEFAULT_HOLD_TICKS = 8


class PolicyError(ValueError):
    pass


_SHAPES = (("feedforward_torque", (4,)), ("reference_state", (STATE_SIZE,)), ("feedback_gain", (4, STATE_SIZE)))


def all_finite(values: np.ndarray) -> bool:
    """np.isfinite(values).all(), cheaper on the 1 kHz path: a finite sum has no NaN or inf among
    its terms, and only an overflowing one needs the full test."""
    return math.isfinite(values.sum()) or bool(np.isfinite(values).all())


@dataclasses.dataclass(frozen=True)
class HeldPolicy:
    tick: int  # the tick the law was evaluated at
    step_index: int
    hold_ticks: int  # applies on ticks tick .. tick + hold_ticks - 1 of the same step
    feedforward_torque: np.ndarray  # (4,) motor order, unsaturated [N m]
    reference_state: np.ndarray  # (10,) q5, dq5 at the tick
    feedback_gain: np.ndarray  # (4, 10) motor order
    torque_limit: float

    def __post_init__(self):
        if self.hold_ticks < 1:
            raise PolicyError(f"hold_ticks must be at least 1, got {self.hold_ticks}")
        for name, shape in _SHAPES:
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != shape:
                raise PolicyError(f"{name} must have shape {shape}, got {value.shape}")
            if not all_finite(value):
                raise PolicyError(f"{name} holds NaN or inf")
        if not self.torque_limit > 0:
            raise PolicyError(f"torque_limit must be positive, got {self.torque_limit}")

    def covers(self, tick: int, step_index: int) -> bool:
        return step_index == self.step_index and self.tick <= tick < self.tick + self.hold_ticks

    def torque(self, q5: np.ndarray, dq5: np.ndarray) -> np.ndarray:
        """Motor torques (MOTOR_JOINTS order) for the pinned state (q5, dq5)."""
        return self.torque_at(np.concatenate([q5, dq5]))

    def torque_at(self, state: np.ndarray) -> np.ndarray:
        """torque() of the pinned state as one 10-vector (q5, dq5): what the simulator applies every tick."""
        torque = self.feedforward_torque + self.feedback_gain @ (state - self.reference_state)
        # np.clip, without its overhead (in place: the sum above is a new array)
        np.maximum(torque, -self.torque_limit, out=torque)
        return np.minimum(torque, self.torque_limit, out=torque)


def hold_policy(controller, q5: np.ndarray, dq5: np.ndarray, stance: str, tick: int, step_index: int,
                hold_ticks: int) -> HeldPolicy:
    """Evaluate the controller's law and its gain at (q5, dq5) and hold them for hold_ticks."""
    output, gain = controller.compute_with_gain(q5, dq5)
    return HeldPolicy(tick=tick, step_index=step_index, hold_ticks=hold_ticks,
                      feedforward_torque=stance_swing_to_motors(output.torque_unsaturated, stance),
                      reference_state=np.concatenate([q5, dq5]).astype(float),
                      feedback_gain=np.asarray(gain)[motor_order(stance)],
                      torque_limit=float(controller.torque_limit))
