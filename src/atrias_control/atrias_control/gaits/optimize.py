"""2-step periodic HZD gait optimization by direct collocation (CasADi Opti + IPOPT).

Each step is transcribed on the pinned 5-DOF model with trapezoidal collocation; the virtual
constraints h0(q) = B(alpha, s(q)) are imposed at every node, so the optimized motion lies on
the hybrid zero dynamics of the Bezier gait that the controller later tracks. The two steps
(lengths l0 then l1) are joined by the rigid impact map with leg relabelling, and the second
impact closes the orbit back onto the first step. Constraints follow the paper's Table I.
"""

from __future__ import annotations

import dataclasses
import time

import casadi as ca
import numpy as np

from atrias_control.gaits import bezier
from atrias_description.model import H0, H_THETA, N_MOTORS, N_PINNED, RELABEL, PlanarAtriasModel


@dataclasses.dataclass
class StepSolution:
    """One optimized step: what the gait library stores."""

    step_length: float
    previous_step_length: float
    duration: float
    alpha: np.ndarray  # (4, 6) Bezier coefficients of h0 over s in [0, 1]
    theta_start: float  # phase variable at s = 0
    theta_end: float  # phase variable at s = 1
    q: np.ndarray  # (5, N+1) node trajectory
    dq: np.ndarray
    u: np.ndarray  # (4, N+1) motor torque
    grf: np.ndarray  # (2, N+1)
    impact_impulse: np.ndarray  # impulse at this step's touchdown [Fx, Fz]


@dataclasses.dataclass
class OrbitSolution:
    l0: float
    l1: float
    steps: tuple[StepSolution, StepSolution]
    status: str
    success: bool
    iterations: int
    wall_time_s: float
    max_constraint_violation: float
    cost: float


@dataclasses.dataclass(frozen=True)
class OptimizerSettings:
    nodes: int = 20
    duration_min: float = 0.25
    duration_max: float = 0.9
    duration_guess: float = 0.40
    leg_length_guess: float = 0.90
    phase_rate_max: float = -0.2  # d(theta)/dt <= this: the phase must advance [rad/s]
    touchdown_speed_max: float = -0.05  # swing toe must be descending at impact [m/s]
    smoothness_weight: float = 1e-2
    max_iter: int = 1500
    tol: float = 1e-6


def leg_ik(params, toe_rel: np.ndarray) -> tuple[float, float]:
    """Absolute link angles (th1, th2) that put the toe at toe_rel from the hip (2-vector)."""
    l2, l4 = params.link2.length, params.link4.length
    r = float(np.hypot(*toe_rel))
    cos_knee = np.clip((r**2 - l2**2 - l4**2) / (2 * l2 * l4), -1.0, 1.0)
    knee = float(np.arccos(cos_knee))  # th2 - th1
    # e-angle of a vector v: v/|v| = [-sin phi, cos phi]
    phi_toe = np.arctan2(-toe_rel[0], toe_rel[1])
    ref = l2 * np.array([-np.sin(knee), np.cos(knee)]) + l4 * np.array([0.0, 1.0])
    # Motor angles live around pi (leg pointing down): wrap into [0, 2 pi).
    th1 = float(np.mod(phi_toe - np.arctan2(-ref[0], ref[1]), 2 * np.pi))
    return th1, th1 + knee


def initial_guess(model: PlanarAtriasModel, l_prev: float, l_next: float, settings: OptimizerSettings):
    """A crude walking motion: upright torso, hip at constant height, sine swing arc."""
    n = settings.nodes + 1
    s = np.linspace(0.0, 1.0, n)
    r = settings.leg_length_guess
    height = np.sqrt(r**2 - (max(l_prev, l_next) / 2) ** 2)
    hip_x = -l_prev / 2 + s * (l_prev + l_next) / 2
    swing_x = -l_prev + s * (l_prev + l_next)
    swing_z = 0.18 * np.sin(np.pi * s)
    q = np.zeros((N_PINNED, n))
    for k in range(n):
        hip = np.array([hip_x[k], height])
        q[1:3, k] = leg_ik(model.params, -hip)
        q[3:5, k] = leg_ik(model.params, np.array([swing_x[k], swing_z[k]]) - hip)
    duration = settings.duration_guess
    dq = np.gradient(q, duration / settings.nodes, axis=1)
    ddq = np.gradient(dq, duration / settings.nodes, axis=1)
    return q, dq, ddq, duration


class GaitOptimizer:
    """Builds the 2-step NLP once; solve() changes only the step-length parameters."""

    def __init__(self, model: PlanarAtriasModel, settings: OptimizerSettings | None = None):
        self.model = model
        self.settings = settings or OptimizerSettings()
        self._build()

    def _build(self):
        m, st, p = self.model, self.settings, self.model.params
        n = st.nodes
        opti = ca.Opti()
        self.opti = opti
        self.lengths = opti.parameter(2)
        self.vars = []
        cost = 0
        for k in range(2):
            q = opti.variable(N_PINNED, n + 1)
            dq = opti.variable(N_PINNED, n + 1)
            ddq = opti.variable(N_PINNED, n + 1)
            u = opti.variable(N_MOTORS, n + 1)
            duration = opti.variable()
            alpha = opti.variable(4, bezier.DEGREE + 1)
            impulse = opti.variable(2)
            dq7_plus = opti.variable(7)
            self.vars.append(dict(q=q, dq=dq, ddq=ddq, u=u, T=duration, alpha=alpha, F=impulse, dq7p=dq7_plus))
            h = duration / n
            opti.subject_to(opti.bounded(st.duration_min, duration, st.duration_max))
            theta = H_THETA.reshape(1, -1) @ q
            theta0, theta1 = theta[0], theta[n]
            grf_all = []
            for i in range(n + 1):
                d5, h5 = m.pinned_terms(q[:, i], dq[:, i])
                opti.subject_to(d5 @ ddq[:, i] + h5 - m.input_matrix5 @ u[:, i] == 0)
                s_i = (theta[i] - theta0) / (theta1 - theta0)
                opti.subject_to(H0 @ q[:, i] == alpha @ ca.vertcat(*bezier.basis(s_i)))
                grf = m.grf(q[:, i], dq[:, i], ddq[:, i])
                grf_all.append(grf)
                opti.subject_to(grf[1] >= p.vertical_grf_min)
                opti.subject_to(opti.bounded(-p.friction_coefficient * grf[1], grf[0], p.friction_coefficient * grf[1]))
                opti.subject_to(H_THETA.reshape(1, -1) @ dq[:, i] <= st.phase_rate_max)
                toe, toe_vel = m.swing_toe(q[:, i], dq[:, i])
                if 0 < i < n:
                    opti.subject_to(toe[1] >= 0.0)
                if i == n // 2:
                    opti.subject_to(toe[1] >= p.mid_step_clearance)
                if i == n:
                    opti.subject_to(toe[0] == self.lengths[k])
                    opti.subject_to(toe[1] == 0.0)
                    opti.subject_to(opti.bounded(p.touchdown_speed_min, toe_vel[1], st.touchdown_speed_max))
                if i < n:
                    opti.subject_to(q[:, i + 1] - q[:, i] == h / 2 * (dq[:, i] + dq[:, i + 1]))
                    opti.subject_to(dq[:, i + 1] - dq[:, i] == h / 2 * (ddq[:, i] + ddq[:, i + 1]))
            self.vars[k]["grf"] = ca.horzcat(*grf_all)
            # Joint limits, torso pitch, speeds, torque.
            opti.subject_to(opti.bounded(-p.torso_pitch_max, q[0, :], p.torso_pitch_max))
            opti.subject_to(opti.bounded(p.motor_angle_min, q[1:, :], p.motor_angle_max))
            opti.subject_to(opti.bounded(p.knee_min, q[2, :] - q[1, :], p.knee_max))
            opti.subject_to(opti.bounded(p.knee_min, q[4, :] - q[3, :], p.knee_max))
            opti.subject_to(opti.bounded(-p.joint_speed_limit, dq[1:, :], p.joint_speed_limit))
            opti.subject_to(opti.bounded(-p.torque_limit, u, p.torque_limit))
            # Paper's cost: integral of |u|^2 over the step divided by the step length.
            weights = np.ones(n + 1)
            weights[[0, n]] = 0.5
            cost += h * ca.sum2(ca.sum1(u**2) * weights.reshape(1, -1)) / self.lengths[k]
            # Small smoothness term: keeps IPOPT from crawling along torque chatter.
            cost += st.smoothness_weight * ca.sumsqr(ca.diff(u, 1, 1))
        # Impacts: end of step k -> start of step (k+1) mod 2.
        for k in range(2):
            a, b = self.vars[k], self.vars[(k + 1) % 2]
            q7, dq7_minus = m.lift(a["q"][:, n], a["dq"][:, n])
            d7 = m.mass_matrix7(q7)
            _, _, j_st, j_sw = m.toes7(q7)
            opti.subject_to(d7 @ (a["dq7p"] - dq7_minus) - j_sw.T @ a["F"] == 0)
            opti.subject_to(j_sw @ a["dq7p"] == 0)
            opti.subject_to(opti.bounded(0.0, a["F"][1], p.impact_impulse_max))
            opti.subject_to(opti.bounded(-p.friction_coefficient * a["F"][1], a["F"][0], p.friction_coefficient * a["F"][1]))
            opti.subject_to((j_st @ a["dq7p"])[1] >= 0.0)  # the old stance toe lifts off
            opti.subject_to(b["q"][:, 0] == a["q"][RELABEL, n])
            opti.subject_to(b["dq"][:, 0] == a["dq7p"][2:][RELABEL])
        opti.minimize(cost)
        self.cost = cost
        opti.solver(
            "ipopt",
            {"print_time": False, "expand": True},
            {"max_iter": st.max_iter, "tol": st.tol, "print_level": 0, "sb": "yes",
             # The cost valley is very flat near the optimum (IPOPT crawls for thousands of
             # iterations at ~1e-3 relative gain): accept once the cost stops moving while
             # the constraints hold to 1e-6. The status says which criterion ended it.
             "acceptable_tol": 1e-1, "acceptable_constr_viol_tol": 1e-6,
             "acceptable_obj_change_tol": 1e-4, "acceptable_iter": 10},
        )

    def _set_guess(self, l0: float, l1: float, warm: OrbitSolution | None):
        lengths = (l0, l1)
        for k in range(2):
            v = self.vars[k]
            if warm is not None:
                step = warm.steps[k]
                q, dq, u, duration = step.q, step.dq, step.u, step.duration
                ddq = np.gradient(dq, duration / self.settings.nodes, axis=1)
                alpha = step.alpha
            else:
                q, dq, ddq, duration = initial_guess(self.model, lengths[k - 1], lengths[k], self.settings)
                u = np.zeros((N_MOTORS, q.shape[1]))
                theta = H_THETA @ q
                alpha = bezier.fit((theta - theta[0]) / (theta[-1] - theta[0]), H0 @ q)
            self.opti.set_initial(v["q"], q)
            self.opti.set_initial(v["dq"], dq)
            self.opti.set_initial(v["ddq"], ddq)
            self.opti.set_initial(v["u"], u)
            self.opti.set_initial(v["T"], duration)
            self.opti.set_initial(v["alpha"], alpha)
            self.opti.set_initial(v["F"], [0.0, 5.0])
            self.opti.set_initial(v["dq7p"], np.zeros(7))

    def solve(self, l0: float, l1: float, warm: OrbitSolution | None = None) -> OrbitSolution:
        self.opti.set_value(self.lengths, [l0, l1])
        self._set_guess(l0, l1, warm)
        start = time.perf_counter()
        try:
            sol = self.opti.solve()
            value = sol.value
            success = True
        except RuntimeError:
            value = self.opti.debug.value
            success = False
        wall = time.perf_counter() - start
        stats = self.opti.stats()
        g = np.asarray(value(self.opti.g)).ravel()
        lbg = np.asarray(value(self.opti.lbg)).ravel()
        ubg = np.asarray(value(self.opti.ubg)).ravel()
        violation = float(np.max(np.concatenate([np.maximum(lbg - g, 0), np.maximum(g - ubg, 0), [0.0]])))
        steps = []
        lengths = (l0, l1)
        for k in range(2):
            v = self.vars[k]
            q = np.asarray(value(v["q"]))
            theta = H_THETA @ q
            steps.append(
                StepSolution(
                    step_length=lengths[k],
                    previous_step_length=lengths[k - 1],
                    duration=float(value(v["T"])),
                    alpha=np.asarray(value(v["alpha"])),
                    theta_start=float(theta[0]),
                    theta_end=float(theta[-1]),
                    q=q,
                    dq=np.asarray(value(v["dq"])),
                    u=np.asarray(value(v["u"])),
                    grf=np.asarray(value(v["grf"])),
                    impact_impulse=np.asarray(value(v["F"])).ravel(),
                )
            )
        return OrbitSolution(
            l0=l0,
            l1=l1,
            steps=(steps[0], steps[1]),
            status=str(stats.get("return_status", "unknown")),
            success=success and bool(stats.get("success", False)),
            iterations=int(stats.get("iter_count", -1)),
            wall_time_s=wall,
            max_constraint_violation=violation,
            cost=float(value(self.cost)),
        )
