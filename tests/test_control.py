"""Robot model, gait library, controller and the rigid reference simulator (no ROS, no MuJoCo)."""

import json

import numpy as np
import pytest

from atrias_control.controller import IOLinearizingController, NonFiniteInput
from atrias_control.gaits import bezier
from atrias_control.gaits.library import DEFAULT_LIBRARY_FILE, GaitLibrary
from atrias_control.reference_sim import ReferenceSimulator
from atrias_description.model import H0, H_THETA, default_model
from atrias_description.params import DEFAULT_PARAMS_FILE, dynamics_fingerprint, load_robot_params

RNG = np.random.default_rng(0)


def random_q5(n):
    q = np.empty((n, 5))
    q[:, 0] = RNG.uniform(-0.1, 0.1, n)
    for leg in (1, 3):
        a = RNG.uniform(2.6, 3.2, n)
        q[:, leg], q[:, leg + 1] = a, a + RNG.uniform(0.7, 1.6, n)
    return q


@pytest.fixture(scope="module")
def model():
    return default_model()


@pytest.fixture(scope="module")
def library():
    return GaitLibrary.load()


def test_parameter_file_is_the_v06_set():
    params = load_robot_params()
    assert params.total_mass == pytest.approx(61.6, abs=0.05)
    assert params.reflected_rotor_inertia == pytest.approx(1.75)
    assert params.gear_ratio == 50 and params.torque_limit == 7


def test_bad_parameter_file_is_refused(tmp_path):
    text = DEFAULT_PARAMS_FILE.read_text().replace("mass: 0.7671", "mass: -0.7671")
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    with pytest.raises(ValueError, match="link1.mass"):
        load_robot_params(bad)


def test_mass_matrix_is_symmetric_positive_definite(model):
    for q5 in random_q5(20):
        d5, _ = model.pinned_terms(q5, np.zeros(5))
        d5 = np.asarray(d5)
        assert np.allclose(d5, d5.T)
        assert np.linalg.eigvalsh(d5).min() > 0


def test_unactuated_pinned_dynamics_conserve_energy(model):
    """A wrong Coriolis term shows up as energy drift in a passive simulation."""
    sim = ReferenceSimulator(model)
    q, dq = random_q5(1)[0], RNG.normal(0, 0.5, 5)

    def energy(q, dq):
        d5, _ = model.pinned_terms(q, dq)
        q7, _ = model.lift(q, dq)
        com = np.asarray(model.com7(q7)).ravel()
        return 0.5 * dq @ np.asarray(d5) @ dq + model.params.total_mass * model.params.gravity * com[1]

    e0 = energy(q, dq)
    for _ in range(200):
        q, dq = sim._rk4(q, dq, np.zeros(4), 1e-3)
    assert energy(q, dq) == pytest.approx(e0, rel=1e-6, abs=1e-6)


def test_impact_map_stops_the_landing_toe_and_conserves_momentum(model):
    q5 = np.array([0.0, 3.3, 4.2, 2.5, 3.3])
    dq5 = np.array([-0.3, -1.0, 0.3, 1.0, -2.0])
    q7, dq7 = (np.asarray(v).ravel() for v in model.lift(q5, dq5))
    q_plus, dq_plus, impulse, _ = model.impact(q5, dq5)
    assert np.array_equal(q_plus, q5[[0, 3, 4, 1, 2]])
    # The new stance toe is at rest: the pinned model's hip velocity equals the floating one.
    _, _, _, j_sw = (np.asarray(v) for v in model.toes7(q7))
    d7 = np.asarray(model.mass_matrix7(q7))
    sol = np.linalg.solve(np.block([[d7, -j_sw.T], [j_sw, np.zeros((2, 2))]]), np.concatenate([d7 @ dq7, [0, 0]]))
    assert np.allclose(j_sw @ sol[:7], 0, atol=1e-12)
    assert np.allclose(d7 @ (sol[:7] - dq7), j_sw.T @ impulse)  # impulse-momentum balance
    assert np.allclose(dq_plus, sol[2:7][[0, 3, 4, 1, 2]])


def test_library_matches_its_recorded_inputs(library):
    raw = json.loads(DEFAULT_LIBRARY_FILE.read_text())
    assert raw["robot_dynamics_fingerprint"] == dynamics_fingerprint(load_robot_params()), (
        "gait library was optimized for another parameter file: run `make gaits`")
    assert library.step_length_min <= 0.45 and library.step_length_max >= 0.85
    assert all(g["success"] for g in raw["gaits"]), [g["index"] for g in raw["gaits"] if not g["success"]]


def test_library_trajectories_satisfy_the_model_and_table_one(model, library):
    params = model.params
    for gait in library.raw["gaits"]:
        q, dq, u = (np.asarray(gait[k]) for k in ("q", "dq", "u"))
        toe, vel = model.swing_toe(q[:, -1], dq[:, -1])
        assert float(toe[0]) == pytest.approx(gait["step_length"], abs=1e-6)
        assert float(toe[1]) == pytest.approx(0.0, abs=1e-6)
        assert float(vel[1]) < 0
        assert np.max(np.abs(u)) <= params.torque_limit + 1e-6
        assert gait["min_vertical_grf"] >= params.vertical_grf_min - 1e-3
        assert gait["max_friction_ratio"] <= params.friction_coefficient + 1e-6
        assert 0 <= gait["impact_impulse"][1] <= params.impact_impulse_max + 1e-6
        # Virtual constraints hold at the nodes.
        theta = H_THETA @ q
        s = (theta - theta[0]) / (theta[-1] - theta[0])
        alpha = np.asarray(gait["alpha"])
        for k in range(q.shape[1]):
            assert np.allclose(H0 @ q[:, k], bezier.evaluate(alpha, s[k]), atol=1e-6)


def test_bilinear_interpolation_and_clamping(library):
    g = library.grid
    corner = library.gait(g[0], g[-1])
    assert np.allclose(corner.alpha, library.alpha[0, -1])
    mid = library.gait((g[0] + g[1]) / 2, g[0])
    assert np.allclose(mid.alpha, (library.alpha[0, 0] + library.alpha[1, 0]) / 2)
    assert corner.clamped == mid.clamped == 0
    far = library.gait(g[0], g[-1] + 0.5)
    assert far.step_length == g[-1] and far.clamped == 1
    both = library.gait(g[0] - 0.1, g[-1] + 0.5)
    assert (both.previous_step_length, both.step_length, both.clamped) == (g[0], g[-1], 2)
    with pytest.raises(ValueError):
        library.gait(float("nan"), 0.5)


def test_the_step_starter_counts_the_step_lengths_the_lookup_clamped(library):
    from atrias_control.stepping import StepStarter

    g = library.grid
    starter = StepStarter(library, footstep_correction=False, start_previous_step_m=0)
    starter.first_step(g[-1] + 0.3)  # started after a step as long as the first: both beyond the range
    assert starter.counters["clamped"] == 2 and starter.controller.commanded_step_length == g[-1]
    starter.first_step(0.6)
    assert starter.counters["clamped"] == 2 and starter.controller.commanded_step_length == 0.6
    assert starter.counters["steps"] == 2
    starter = StepStarter(library, footstep_correction=False, start_previous_step_m=0.8)  # after a long step
    starter.first_step(g[-1] + 0.3)
    assert starter.counters["clamped"] == 1 and starter.controller.commanded_step_length == g[-1]
    with pytest.raises(ValueError, match="start_previous_step_m"):
        StepStarter(library, start_previous_step_m=g[-1] + 0.1)


def test_a_walk_can_start_after_a_long_step_whatever_the_first_one(library):
    """initial_state's default (START_PREVIOUS_STEP_M, 0.8) is the orbit of (0.8, first step):
    its camera sits behind the stance toe, so a short first step's stone is in the first picture;
    previous_step_m=0 starts on the orbit of the first step, where after a short one it sits far ahead."""
    from atrias_control.stepping import START_PREVIOUS_STEP_M, initial_state
    from atrias_description.model import default_model

    assert START_PREVIOUS_STEP_M == 0.8
    model = default_model()
    for first in (0.3, 0.6, 0.9):
        q, dq = initial_state(library, first)
        np.testing.assert_allclose(q, library.start_state(0.8, first)[0])
        q7 = np.asarray(model.lift(q, dq)[0]).ravel()
        assert model.camera_offset(q7)[0] < 0.0  # the camera behind the stance toe
        np.testing.assert_allclose(initial_state(library, first, previous_step_m=0)[0], library.start_state(first, first)[0])
    q_short, dq_short = initial_state(library, 0.3, previous_step_m=0)
    assert model.camera_offset(np.asarray(model.lift(q_short, dq_short)[0]).ravel())[0] > 0.15


def test_controller_reproduces_the_optimized_torque_on_the_orbit(model, library):
    gait = library.raw["gaits"][len(library.raw["gaits"]) // 2]
    controller = IOLinearizingController(library)
    controller.start_step(gait["previous_step_length"], gait["step_length"])
    q, dq, u = (np.asarray(gait[k]) for k in ("q", "dq", "u"))
    errors = []
    for k in range(2, q.shape[1] - 2):
        out = controller.compute(q[:, k], dq[:, k])
        assert np.allclose(out.y, 0, atol=1e-6)
        errors.append(np.max(np.abs(out.torque - u[:, k])))
    # Collocation (trapezoidal, 20 nodes) vs the continuous law: small, not zero.
    assert np.median(errors) < 0.5


def test_controller_refuses_non_finite_input(library):
    controller = IOLinearizingController(library)
    with pytest.raises(NonFiniteInput):
        controller.start_step(0.6, float("inf"))
    controller.start_step(0.6, 0.6)
    q, dq = library.start_state(0.6, 0.6)
    q[2] = np.nan
    with pytest.raises(NonFiniteInput):
        controller.compute(q, dq)


def test_a_held_policy_is_the_law_at_its_state_and_the_laws_first_order_expansion_near_it(library):
    from atrias_control.policy import HeldPolicy, PolicyError, hold_policy
    from atrias_interfaces.joints import stance_swing_to_motors

    controller = IOLinearizingController(library)
    controller.start_step(0.6, 0.7)
    q, dq = library.start_state(0.6, 0.6)
    policy = hold_policy(controller, q, dq, "right", tick=40, step_index=3, hold_ticks=4)
    law = controller.compute(q, dq)
    np.testing.assert_array_equal(policy.torque(q, dq), stance_swing_to_motors(law.torque, "right"))
    assert policy.covers(40, 3) and policy.covers(43, 3)
    assert not policy.covers(44, 3) and not policy.covers(39, 3) and not policy.covers(41, 4)
    # the gain is the law's derivative: central differences agree, column by column
    with_gain, gain = controller.compute_with_gain(q, dq)
    for field in ("torque", "torque_unsaturated", "y", "dy"):  # one compiled call, the law's own numbers
        np.testing.assert_array_equal(getattr(with_gain, field), getattr(law, field))
    assert with_gain.s == law.s
    for k in range(10):
        step = np.zeros(10)
        step[k] = 1e-6
        plus = controller.compute(q + step[:5], dq + step[5:]).torque_unsaturated
        minus = controller.compute(q - step[:5], dq - step[5:]).torque_unsaturated
        np.testing.assert_allclose(gain[:, k], (plus - minus) / 2e-6, rtol=1e-4, atol=1e-3)
    # a millisecond's worth of motion away, the expansion is the law to well under a percent of its torque
    dq_dt = 1e-3 * dq
    near = stance_swing_to_motors(controller.compute(q + dq_dt, dq).torque_unsaturated, "right")
    assert np.max(np.abs(policy.torque(q + dq_dt, dq) - near)) < 1e-3 * max(1.0, np.max(np.abs(near)))
    state = np.concatenate([q + dq_dt, dq])
    expected = np.clip(policy.feedforward_torque + policy.feedback_gain @ (state - policy.reference_state),
                       -policy.torque_limit, policy.torque_limit)
    np.testing.assert_array_equal(policy.torque_at(state), expected)  # the held law, written out
    before = state.copy()
    policy.torque_at(state)
    np.testing.assert_array_equal(state, before)  # in place only on its own sum
    huge = np.zeros((4, 10))
    huge[0, :2] = 1e308  # finite, though its sum overflows: not refused
    HeldPolicy(tick=0, step_index=0, hold_ticks=4, feedforward_torque=np.zeros(4), reference_state=np.zeros(10),
               feedback_gain=huge, torque_limit=1.0)
    for bad in ({"hold_ticks": 0}, {"feedback_gain": np.zeros((4, 9))}, {"reference_state": np.full(10, np.nan)},
                {"torque_limit": 0.0}, {"feedforward_torque": np.array([0.0, np.inf, 0.0, 0.0])},
                {"feedback_gain": np.where(np.eye(4, 10) > 0, -np.inf, 0.0)}):
        fields = {"tick": 0, "step_index": 0, "hold_ticks": 4, "feedforward_torque": np.zeros(4),
                  "reference_state": np.zeros(10), "feedback_gain": np.zeros((4, 10)), "torque_limit": 1.0, **bad}
        with pytest.raises(PolicyError):
            HeldPolicy(**fields)


def test_reference_walk_places_the_feet(library):
    stones = np.concatenate([[0.0], np.cumsum([0.6, 0.55, 0.7, 0.5, 0.65, 0.6, 0.6])])
    result = ReferenceSimulator().walk(IOLinearizingController(library, footstep_correction=True), stones)
    assert not result.fell, result.fall_reason
    errors = [abs(s.foot_placement_error) for s in result.steps]
    assert len(errors) == len(stones) - 1
    assert max(errors) < 0.03
