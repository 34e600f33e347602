"""What happens at a foot impact, written once: the node, the blind loop and the Monte Carlo
loop all call it.

A step starts from (the step just taken, the step length wanted next, the pre-impact state):
the rigid impact map gives the post-impact state, the next gait is blended into it, and the
step lengths the gait lookup clamped are counted. Without a usable step length the robot never
steps on a guess: the step's picture is taken again (`RETAKE`, at most `max_retakes` times),
then the walk ends before the step (`HALT`) with the reason.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from atrias_control.controller import IOLinearizingController
from atrias_control.gaits.library import GaitLibrary

RETAKE, HALT = "retake", "halt"


@dataclasses.dataclass(frozen=True)
class FallLimits:
    """When a walk has fallen, for both simulators (MuJoCo and the rigid reference)."""
    torso_pitch_rad: float = 0.6  # ~34 deg either way
    hip_height_m: float = 0.5  # hip above the stance toe


FALL = FallLimits()

# The step a walk starts after [m]; 0: a step as long as the first (the orbit of the first step).
# After a long one the camera sits behind the stance toe, so a short first step's stone is in the
# first picture, which has no earlier picture to fall back on (after a short step the camera is up
# to 0.24 m ahead, and a 0.30-0.42 m first stone lies below the picture; docs/choices.md, First step).
START_PREVIOUS_STEP_M = 0.8


def initial_state(library: GaitLibrary, first_step_length: float,
                  previous_step_m: float = START_PREVIOUS_STEP_M) -> tuple[np.ndarray, np.ndarray]:
    """(q5, dq5) a walk starts from: just after the touchdown of a previous_step_m step, on the
    way to the first stone (the simulators reset to it; the controller's step 0 matches it).
    previous_step_m = 0: the first step's own length."""
    return library.start_state(previous_step_m or first_step_length, first_step_length)


@dataclasses.dataclass(frozen=True)
class StepLength:
    """A step length as perception or the ground truth gave it; usable only if valid and finite."""
    value: float
    valid: bool = True
    reason: str = ""

    @property
    def usable(self) -> bool:
        return self.valid and math.isfinite(self.value)


class StepStarter:
    def __init__(self, library: GaitLibrary, footstep_correction: bool = True, max_retakes: int = 2,
                 start_previous_step_m: float = START_PREVIOUS_STEP_M):
        if max_retakes < 0:
            raise ValueError(f"max_retakes must be >= 0, got {max_retakes}")
        if start_previous_step_m and not library.step_length_min <= start_previous_step_m <= library.step_length_max:
            raise ValueError(f"start_previous_step_m {start_previous_step_m} is outside the gait library's "
                             f"{library.step_length_min}-{library.step_length_max} m")
        self.start_previous_step_m = start_previous_step_m
        self.controller = IOLinearizingController(library, footstep_correction=footstep_correction)
        self.max_retakes = max_retakes
        self.retakes_this_step = 0
        self.counters = {"steps": 0, "clamped": 0, "invalid_estimates": 0, "late_estimates": 0, "retakes": 0,
                         "halts": 0, "provisional_starts": 0, "provisional_from_look": 0, "switches": 0}
        self.last_desired = math.nan  # the last step length asked for (before footstep correction)

    def first_step(self, step_length: float):
        """Step 0, from `initial_state` with the same previous step, towards step_length."""
        self._start(lambda: self.controller.start_step(self.start_previous_step_m or step_length, step_length))
        self.last_desired = step_length

    def touchdown(self, actual_step_length: float):
        """A step ended (footstep-error feedback for the next command)."""
        self.controller.record_touchdown(actual_step_length)

    def start(self, actual_step_length: float, step_length: float, q_pre: np.ndarray, dq_pre: np.ndarray):
        """Start the step after an impact; q_pre, dq_pre: the pinned state just before it, old stance first."""
        # The soft MuJoCo contact has not finished the velocity jump at the detection tick:
        # blend the new gait into the state the rigid impact map predicts.
        q_plus, dq_plus, _, _ = self.controller.model.impact(q_pre, dq_pre)
        self._start(lambda: self.controller.start_step(actual_step_length, step_length, q_plus, dq_plus))
        self.last_desired = step_length

    def start_provisional(self, actual_step_length: float, q_pre: np.ndarray, dq_pre: np.ndarray,
                          step_length: float = math.nan):
        """Free-running: the physics does not wait for the estimate. Start the step at once on
        `step_length` (the previous picture's look at this step's stone, where there is one), else
        on the last step length asked for; `switch` selects the step's own gait when its estimate
        comes."""
        from_look = math.isfinite(step_length)
        self.start(actual_step_length, step_length if from_look else self.last_desired, q_pre, dq_pre)
        self.counters["provisional_starts"] += 1
        self.counters["provisional_from_look"] += from_look

    def switch(self, actual_step_length: float, step_length: float, q_pre: np.ndarray, dq_pre: np.ndarray):
        """The estimate came for a provisionally started step: its gait, blended from the same
        impact state (the phase has moved on; the outputs follow the new gait from here)."""
        q_plus, dq_plus, _, _ = self.controller.model.impact(q_pre, dq_pre)
        self.counters["clamped"] += self.controller.start_step(actual_step_length, step_length, q_plus, dq_plus).clamped
        self.counters["switches"] += 1
        self.last_desired = step_length

    def _start(self, start_step):
        self.counters["clamped"] += start_step().clamped
        self.counters["steps"] += 1
        self.retakes_this_step = 0

    def without_step_length(self, step_index: int, why: str, late: bool) -> tuple[str, str]:
        """(RETAKE or HALT, reason) for a step whose step length is missing, late or unusable."""
        self.counters["late_estimates" if late else "invalid_estimates"] += 1
        if self.retakes_this_step < self.max_retakes:
            self.retakes_this_step += 1
            self.counters["retakes"] += 1
            return RETAKE, f"step {step_index}: {why}; retake {self.retakes_this_step} of {self.max_retakes}"
        self.counters["halts"] += 1
        return HALT, f"no estimate: step {step_index}: {why} (after {self.max_retakes} retakes)"

    def report(self, step_index: int) -> dict:
        return {"step_index": step_index, "commanded_step_length_m": self.controller.commanded_step_length,
                **self.counters}
