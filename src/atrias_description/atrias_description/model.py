"""Planar ATRIAS dynamics in CasADi, derived from the single parameter file.

Coordinates (REP 103: x forward, z up, pitch positive when the torso leans back):
  floating, 7 DOF: q7 = [x_hip, z_hip, pitch, qa_st, qb_st, qa_sw, qb_sw]
  pinned,   5 DOF: q5 = [pitch, qa_st, qb_st, qa_sw, qb_sw], stance toe at the origin.
Motor angles qa (link 1, "shin upper link") and qb (link 2, thigh) are measured relative to
the torso; absolute link angles are th = pitch + q, and a link at angle th points along
e(th) = [-sin th, cos th], so a leg points straight down at th = pi.

The four-bar is a parallelogram, so its closed chain is exact in these coordinates.
Rotors enter as reflected armature (rotor_inertia * gear_ratio^2 on the motor diagonal), the
same model the MuJoCo `armature` attribute implements. The Grizzle model's small torso-rotor
cross term (rotor_inertia * gear_ratio = 0.035 kg m^2, 2 % of the armature) is left out on
purpose so that this model and the MJCF agree exactly; see docs/choices.md.
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from atrias_description.params import RobotParams, load_robot_params

N_FLOATING = 7
N_PINNED = 5
N_MOTORS = 4
# q5 after a touchdown: the legs swap roles, the pitch stays.
RELABEL = np.array([0, 3, 4, 1, 2])
# Outputs h0(q5) = H0 @ q5: stance leg angle, swing leg angle, stance knee, swing knee.
H0 = np.array(
    [
        [0.0, 0.5, 0.5, 0.0, 0.0],
        [0.0, 0.0, 0.0, 0.5, 0.5],
        [0.0, -1.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, -1.0, 1.0],
    ]
)
# Phase variable theta = H_THETA @ q5: absolute stance-leg angle.
H_THETA = np.array([1.0, 0.5, 0.5, 0.0, 0.0])


def _e(theta):
    return ca.vertcat(-ca.sin(theta), ca.cos(theta))


def _n(theta):
    # Lateral unit vector of a link frame (e rotated by -90 deg).
    return ca.vertcat(ca.cos(theta), ca.sin(theta))


def leg_points(p: RobotParams, hip, pitch, qa, qb) -> dict:
    """Joint and toe positions of one leg (CasADi expressions)."""
    th1, th2 = pitch + qa, pitch + qb
    p1 = hip + p.link1.length * _e(th1)
    knee = hip + p.link2.length * _e(th2)
    return {
        "p1": p1,
        "knee": knee,
        "p3": p1 + p.link3.length * _e(th2),
        "toe": knee + p.link4.length * _e(th1),
    }


def _bodies(p: RobotParams, q7):
    """(mass, COM position, inertia about COM, absolute angle) of every rigid body."""
    hip, pitch = q7[0:2], q7[2]
    bodies = [
        (p.hip_mass, hip, p.hip_inertia, pitch),
        (
            p.torso_mass,
            hip + p.torso_com_along * _e(pitch) + p.torso_com_lateral * _n(pitch),
            p.torso_inertia,
            pitch,
        ),
    ]
    for qa, qb in ((q7[3], q7[4]), (q7[5], q7[6])):
        th1, th2 = pitch + qa, pitch + qb
        pts = leg_points(p, hip, pitch, qa, qb)

        def com(origin, link, th):
            return origin + link.com_along * _e(th) + link.com_lateral * _n(th)

        bodies += [
            (p.link1.mass, com(hip, p.link1, th1), p.link1.inertia + p.gear_inertia, th1),
            (p.link2.mass, com(hip, p.link2, th2), p.link2.inertia + p.gear_inertia, th2),
            (p.link3.mass, com(pts["p1"], p.link3, th2), p.link3.inertia, th2),
            (p.link4.mass, com(pts["knee"], p.link4, th1), p.link4.inertia, th1),
        ]
    return bodies


class PlanarAtriasModel:
    """CasADi functions of the floating and pinned planar ATRIAS models."""

    def __init__(self, params: RobotParams | None = None):
        self.params = params if params is not None else load_robot_params()
        p = self.params
        q7 = ca.SX.sym("q7", N_FLOATING)
        dq7 = ca.SX.sym("dq7", N_FLOATING)

        mass_matrix = ca.SX.zeros(N_FLOATING, N_FLOATING)
        potential = 0
        com_weighted = ca.SX.zeros(2)
        for mass, pos, inertia, angle in _bodies(p, q7):
            jp = ca.jacobian(pos, q7)
            jw = ca.jacobian(angle, q7)
            mass_matrix += mass * (jp.T @ jp) + inertia * (jw.T @ jw)
            potential += mass * p.gravity * pos[1]
            com_weighted += mass * pos
        for i in range(3, 7):
            mass_matrix[i, i] += p.reflected_rotor_inertia
        mass_matrix = ca.simplify(mass_matrix)
        gravity_vector = ca.jacobian(potential, q7).T
        momentum = mass_matrix @ dq7
        bias = (
            ca.jacobian(momentum, q7) @ dq7
            - 0.5 * ca.jacobian(dq7.T @ mass_matrix @ dq7, q7).T
            + gravity_vector
        )
        input_matrix = np.zeros((N_FLOATING, N_MOTORS))
        input_matrix[3:, :] = p.gear_ratio * np.eye(N_MOTORS)
        self.input_matrix7 = input_matrix
        self.input_matrix5 = input_matrix[2:, :]

        stance = leg_points(p, q7[0:2], q7[2], q7[3], q7[4])
        swing = leg_points(p, q7[0:2], q7[2], q7[5], q7[6])
        self.mass_matrix7 = ca.Function("mass_matrix7", [q7], [mass_matrix])
        self.bias7 = ca.Function("bias7", [q7, dq7], [bias])
        self.gravity7 = ca.Function("gravity7", [q7], [gravity_vector])
        self.com7 = ca.Function("com7", [q7], [com_weighted / p.total_mass])
        self.toes7 = ca.Function(
            "toes7",
            [q7],
            [stance["toe"], swing["toe"], ca.jacobian(stance["toe"], q7), ca.jacobian(swing["toe"], q7)],
            ["q7"],
            ["stance_toe", "swing_toe", "stance_jacobian", "swing_jacobian"],
        )
        self.points7 = ca.Function(
            "points7",
            [q7],
            [ca.horzcat(stance["p1"], stance["knee"], stance["p3"], stance["toe"]),
             ca.horzcat(swing["p1"], swing["knee"], swing["p3"], swing["toe"])],
        )

        # Pinned model: the hip hangs off the stance toe at the origin.
        q5 = ca.SX.sym("q5", N_PINNED)
        dq5 = ca.SX.sym("dq5", N_PINNED)
        ddq5 = ca.SX.sym("ddq5", N_PINNED)
        toe_rel = leg_points(p, ca.SX.zeros(2), q5[0], q5[1], q5[2])["toe"]
        q7_of_q5 = ca.vertcat(-toe_rel, q5)
        lift = ca.jacobian(q7_of_q5, q5)
        dq7_of = lift @ dq5
        lift_dot_dq = ca.jacobian(dq7_of, q5) @ dq5
        d7 = self.mass_matrix7(q7_of_q5)
        h7 = self.bias7(q7_of_q5, dq7_of)
        d5 = lift.T @ d7 @ lift
        h5 = lift.T @ (d7 @ lift_dot_dq + h7)
        ddq7 = lift @ ddq5 + lift_dot_dq
        # Ground reaction on the stance toe: first two rows of D7 ddq7 + H7 = B u + J^T lambda
        # (the stance-toe Jacobian has identity hip-translation columns and B has zero rows there).
        grf = (d7 @ ddq7 + h7)[0:2]
        swing_toe = q7_of_q5[0:2] + leg_points(p, ca.SX.zeros(2), q5[0], q5[3], q5[4])["toe"]
        self.lift = ca.Function("lift", [q5, dq5], [q7_of_q5, dq7_of])
        self.pinned_terms = ca.Function("pinned_terms", [q5, dq5], [d5, h5], ["q5", "dq5"], ["D", "H"])
        self.grf = ca.Function("grf", [q5, dq5, ddq5], [grf])
        self.swing_toe = ca.Function(
            "swing_toe", [q5, dq5], [swing_toe, ca.jacobian(swing_toe, q5) @ dq5]
        )
        self.hip = ca.Function("hip", [q5, dq5], [q7_of_q5[0:2], dq7_of[0:2]])

        # Numeric pinned forward dynamics (MX so the 5x5 solve is numeric, not symbolic).
        q5m, dq5m, um = ca.MX.sym("q5", N_PINNED), ca.MX.sym("dq5", N_PINNED), ca.MX.sym("u", N_MOTORS)
        d5m, h5m = self.pinned_terms(q5m, dq5m)
        ddq5m = ca.solve(d5m, self.input_matrix5 @ um - h5m)
        self.forward_dynamics = ca.Function(
            "forward_dynamics", [q5m, dq5m, um], [ddq5m, self.grf(q5m, dq5m, ddq5m)]
        )

    # ---- numeric helpers -------------------------------------------------------------------
    @functools.cached_property
    def fast(self):
        """Compiled (C via ctypes) versions of the functions used at control rate."""
        from types import SimpleNamespace

        from atrias_description.codegen import CompiledFunction

        return SimpleNamespace(
            pinned_terms=CompiledFunction(self.pinned_terms),
            swing_toe=CompiledFunction(self.swing_toe),
            grf=CompiledFunction(self.grf),
            hip=CompiledFunction(self.hip),
        )

    def camera_position(self, q7: np.ndarray, mount=None) -> np.ndarray:
        """Optical centre (x, z) of the torso camera (or of another `mount` with `forward` and
        `up`, such as params.near_camera) from the floating coordinates (forward kinematics)."""
        cam = mount if mount is not None else self.params.camera
        pitch = float(q7[2])
        # Torso frame: "up" along e(pitch) = [-sin, cos], "forward" along [cos, sin].
        return np.array([q7[0] + cam.forward * np.cos(pitch) - cam.up * np.sin(pitch),
                         q7[1] + cam.forward * np.sin(pitch) + cam.up * np.cos(pitch)])

    def camera_offset(self, q7: np.ndarray) -> np.ndarray:
        """Camera minus stance toe (x, z) [m]: what the estimator adds to the CNN's distance."""
        stance_toe = np.asarray(self.toes7(q7)[0]).ravel()
        return self.camera_position(q7) - stance_toe

    def impact(self, q5: np.ndarray, dq5: np.ndarray):
        """Rigid, inelastic, non-slipping touchdown of the swing toe, then leg relabelling.

        Returns (q5_plus, dq5_plus, impulse_on_new_stance_toe [Fx, Fz], old_stance_toe_velocity).
        """
        q7, dq7 = (np.asarray(v, dtype=float).ravel() for v in self.lift(q5, dq5))
        d7 = np.asarray(self.mass_matrix7(q7))
        _, _, j_st, j_sw = (np.asarray(v) for v in self.toes7(q7))
        kkt = np.zeros((9, 9))
        kkt[:7, :7] = d7
        kkt[:7, 7:] = -j_sw.T
        kkt[7:, :7] = j_sw
        rhs = np.concatenate([d7 @ dq7, np.zeros(2)])
        sol = np.linalg.solve(kkt, rhs)
        dq7_plus, impulse = sol[:7], sol[7:]
        old_stance_velocity = j_st @ dq7_plus
        q5_plus = np.asarray(q5, dtype=float)[RELABEL]
        dq5_plus = dq7_plus[2:][RELABEL]
        return q5_plus, dq5_plus, impulse, old_stance_velocity


@functools.lru_cache(maxsize=4)
def default_model() -> PlanarAtriasModel:
    """The model built from the default parameter file (building takes about a second)."""
    return PlanarAtriasModel()
