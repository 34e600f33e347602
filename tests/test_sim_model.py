"""The MuJoCo robot model agrees with the CasADi model built from the same parameter file."""

import mujoco
import numpy as np
import pytest

from atrias_description.mjcf import ROBOT_MJCF, robot_mjcf
from atrias_description.model import default_model
from atrias_sim.robot_state import JointMap
from atrias_sim.world import scene_spec

RNG = np.random.default_rng(1)


@pytest.fixture(scope="module")
def mj():
    model = scene_spec().compile()
    return model, mujoco.MjData(model), JointMap(model)


def random_q7():
    q = np.zeros(7)
    q[0], q[1], q[2] = RNG.uniform(-1, 1), RNG.uniform(0.7, 1.1), RNG.uniform(-0.2, 0.2)
    for leg in (3, 5):
        a = RNG.uniform(2.5, 3.3)
        q[leg], q[leg + 1] = a, a + RNG.uniform(0.6, 1.7)
    return q


def test_committed_mjcf_is_generated_from_the_parameter_file():
    assert ROBOT_MJCF.read_text() == robot_mjcf(), "run `python -m atrias_description.mjcf` to regenerate"


def test_total_mass_matches(mj):
    model, _, _ = mj
    assert model.body_mass.sum() == pytest.approx(default_model().params.total_mass)


@pytest.mark.parametrize("stance", ["left", "right"])
def test_mass_matrix_gravity_and_toes_agree(mj, stance):
    model, data, joints = mj
    casadi_model = default_model()
    jac = joints.floating_to_qpos_matrix(stance)
    swing = "right" if stance == "left" else "left"
    for _ in range(10):
        q7 = random_q7()
        joints.set_floating(data, q7, np.zeros(7), stance)
        mujoco.mj_forward(model, data)
        full = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, full)
        reduced = jac.T @ full @ jac
        expected = np.asarray(casadi_model.mass_matrix7(q7))
        # MJCF numbers are written with 9 significant digits.
        assert np.allclose(reduced, expected, atol=1e-7, rtol=1e-7), np.abs(reduced - expected).max()
        gravity = jac.T @ data.qfrc_bias
        assert np.allclose(gravity, np.asarray(casadi_model.gravity7(q7)).ravel(), atol=1e-8)
        stance_toe, swing_toe, _, _ = casadi_model.toes7(q7)
        for side, toe in ((stance, stance_toe), (swing, swing_toe)):
            site = data.site(f"{side}_toe").xpos
            assert site[[0, 2]] == pytest.approx(np.asarray(toe).ravel(), abs=1e-12)
        # The four-bar closes in every configuration the coordinates describe.
        for side in ("left", "right"):
            assert np.allclose(data.site(f"{side}_link3_tip").xpos, data.site(f"{side}_link4_pin").xpos, atol=1e-12)
