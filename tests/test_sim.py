"""Terrain, MuJoCo world, camera and the blind closed loop."""

import numpy as np
import pytest

from atrias_sim.terrain import Stone, TerrainConfig, TerrainError, from_stones, generate


def test_terrain_is_seeded_and_within_the_paper_ranges():
    a, b = generate(50, seed=3), generate(50, seed=3)
    assert a.stones == b.stones
    steps = a.step_lengths
    assert np.all((steps >= 0.45) & (steps <= 0.85))
    for i, stone in enumerate(a.stones):
        assert 0.30 <= abs(stone.y) <= 0.35 and 0.10 <= stone.length <= 0.20 and 0.60 <= stone.width <= 0.90
        assert stone.height == 0.15
        assert stone.side == ("left" if i % 2 == 0 else "right")
    assert generate(50, seed=4).stones != a.stones


@pytest.mark.parametrize("config, message", [
    (TerrainConfig(step_length_range=(0.8, 0.4)), "empty"),
    (TerrainConfig(stone_length_range=(-0.1, 0.2)), "positive"),
    (TerrainConfig(stone_height=0.0), "stone_height"),
    (TerrainConfig(step_length_range=(0.05, 0.1)), "overlap"),
])
def test_invalid_terrain_parameters_are_refused(config, message):
    with pytest.raises(TerrainError, match=message):
        generate(5, 0, config)


def test_overlapping_or_same_side_stones_are_refused():
    left, right = 0.3, -0.3
    with pytest.raises(TerrainError, match="same side"):
        from_stones([Stone(0, left, 0.1, 0.7, 0.15), Stone(0.5, left, 0.1, 0.7, 0.15)])
    with pytest.raises(TerrainError, match="overlap"):
        from_stones([Stone(0, left, 0.2, 0.7, 0.15), Stone(0.05, right, 0.1, 0.7, 0.15),
                     Stone(0.15, left, 0.2, 0.7, 0.15)])


def test_missing_textures_name_the_setup_step(tmp_path):
    from atrias_sim.textures import TextureSet, TexturesMissing

    with pytest.raises(TexturesMissing, match="scripts/setup.sh"):
        TextureSet(tmp_path)


def test_torso_camera_renders_the_cropped_image():
    from atrias_control.gaits.library import GaitLibrary
    from atrias_sim.camera import TorsoCamera
    from atrias_sim.simulator import AtriasSimulator
    from atrias_sim.textures import TextureSet

    library = GaitLibrary.load()
    sim = AtriasSimulator(generate(5, 0), textures=TextureSet())
    sim.reset(*library.start_state(0.6, 0.6))
    camera = TorsoCamera(sim.model, sim.robot.params.camera)
    image = camera.render(sim.data)
    camera.close()
    assert image.shape == (223, 149, 3) and image.dtype == np.uint8
    assert image.std() > 5  # a textured scene, not a blank frame


def test_scenery_dresses_the_walk_like_the_dataset():
    from atrias_sim.simulator import AtriasSimulator
    from atrias_sim.textures import Scenery, TextureSet

    textures = TextureSet()
    terrain = generate(5, 0)
    sim = AtriasSimulator(terrain, textures=textures)
    scenery = Scenery(sim.model, textures, seed=0, background="sand", stone="granite")
    m = sim.model
    assert m.geom_matid[m.geom("ground").id] == m.material("bg_sand").id
    assert all(m.geom_matid[m.geom(f"stone_{i}").id] == m.material("stone_granite").id for i in range(len(terrain.stones)))
    stance = terrain.stones[1]
    import mujoco

    mujoco.mj_kinematics(m, sim.data)  # as after any simulation step
    light = scenery.light_on(stance, sim.data)
    target = np.array([stance.x, stance.y, stance.height])
    assert np.linalg.norm(light - target) == pytest.approx(6.0)  # on the 6 m dome, facing the stance stone
    assert np.allclose(m.light_dir[scenery.light], (target - light) / 6.0)
    assert np.allclose(sim.data.light_xpos[scenery.light], light)  # what the renderer uses
    drawn = Scenery(AtriasSimulator(terrain, textures=textures).model, textures, seed=3)
    assert drawn.background in [e["name"] for e in textures.background]  # drawn from the seed
    with pytest.raises(ValueError, match="unknown stone texture"):
        Scenery(sim.model, textures, seed=0, stone="lava")


def test_random_looks_change_each_picture_but_not_the_light_path():
    """look_randomization: a new look per picture from its own stream; the light's dome
    positions (and so everything else about the walk) are those of the neutral walk."""
    import mujoco

    from atrias_sim.camera import TorsoCamera
    from atrias_sim.look import Look, LookRanges
    from atrias_sim.simulator import AtriasSimulator
    from atrias_sim.textures import Scenery, TextureSet

    textures, terrain = TextureSet(), generate(5, 0)
    lights, pictures, looks = {}, {}, []
    for ranges in (None, LookRanges()):
        sim = AtriasSimulator(terrain, textures=textures)
        scenery = Scenery(sim.model, textures, seed=11, looks=ranges)
        camera = TorsoCamera(sim.model, sim.robot.params.camera)
        mujoco.mj_kinematics(sim.model, sim.data)
        lights[ranges is None], pictures[ranges is None] = [], []
        for stone in terrain.stones[1:4]:
            lights[ranges is None].append(scenery.light_on(stone, sim.data))
            pictures[ranges is None].append(scenery.finish(camera.render(sim.data)))
            if ranges is not None:
                looks.append(scenery.look)
        camera.close()
    assert np.allclose(lights[True], lights[False])
    assert len(set(looks)) == 3 and Look.neutral() not in looks
    assert all(np.abs(a.astype(int) - b).mean() > 1.0 for a, b in zip(pictures[True], pictures[False]))


def test_blind_walk_on_stones_places_every_foot():
    from atrias_control.gaits.library import GaitLibrary
    from atrias_sim.blind_walk import walk

    log = walk(generate(14, seed=5), GaitLibrary.load(), steps=12)
    assert log.fall is None, log.fall
    assert len(log.impacts) == 12
    assert all(impact.on_stone for impact in log.impacts)
    summary = log.summary()
    assert summary["fpe_max_m"] < 0.05
    assert summary["slip_max_m"] < 0.02
    # Stance legs alternate and every impact lands on its target stone.
    assert [i.stance_leg for i in log.impacts[:4]] == ["right", "left", "right", "left"]
    assert all(i.stone_index == i.target_stone_index for i in log.impacts)


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning", "ignore:overflow encountered:RuntimeWarning")
def test_motor_torques_are_written_only_when_they_are_four_finite_numbers():
    from atrias_control.gaits.library import GaitLibrary
    from atrias_sim.simulator import AtriasSimulator

    sim = AtriasSimulator(generate(4, seed=2))
    sim.reset(*GaitLibrary.load().start_state(0.6, 0.6))
    sim.set_motor_torque(np.array([1.0, -2.0, 3.0, 1e308]))
    np.testing.assert_array_equal(sim.data.ctrl[sim._actuators], [1.0, -2.0, 3.0, 1e308])
    sim.set_motor_torque([1e308, 1e308, 0.0, 0.0])  # finite, though their sum is not
    for bad in ([0.0, np.nan, 0.0, 0.0], [np.inf, 0.0, 0.0, -np.inf], [0.0, 0.0, 0.0], np.zeros((2, 2))):
        with pytest.raises(ValueError, match="4 finite numbers"):
            sim.set_motor_torque(bad)
    np.testing.assert_array_equal(sim.data.ctrl[sim._actuators], [1e308, 1e308, 0.0, 0.0])  # left as it was
    for stance in ("left", "right"):
        sim.stance = stance
        np.testing.assert_array_equal(sim.pinned_vector(), np.concatenate(sim.pinned_state()))


def test_a_foot_that_misses_the_stone_ends_the_walk():
    """Perception that reports 12 cm too short a step makes the foot land before the stone."""
    from atrias_control.gaits.library import GaitLibrary
    from atrias_sim.blind_walk import walk

    terrain = generate(8, seed=1)
    log = walk(terrain, GaitLibrary.load(), steps=6, footstep_correction=False,
               step_length_for=lambda sim, impact: sim.next_stone.x - impact.toe_position[0] - 0.12)
    assert log.fall is not None
    assert "missed stone 2" in log.fall.reason


def test_the_view_and_the_walk_do_not_depend_on_the_walks_length():
    """Same seed, 10, 38 and 1,000 steps: the same model, the same steps, the same pictures.

    The world holds a window of stone slots that follows the robot, and fixed clip planes; the
    24 steps walked here recycle every slot at least once."""
    from atrias_control.gaits.library import GaitLibrary
    from atrias_sim.blind_walk import walk
    from atrias_sim.camera import TorsoCamera
    from atrias_sim.simulator import AtriasSimulator
    from atrias_sim.textures import Scenery, TextureSet

    library, textures = GaitLibrary.load(), TextureSet()
    runs = {}
    for stones in (12, 40, 1002):
        terrain = generate(stones, seed=11)
        sim = AtriasSimulator(terrain, textures=textures)
        scenery = Scenery(sim.model, textures, seed=11)
        camera = TorsoCamera(sim.model, sim.robot.params.camera)
        pictures = {}

        def on_tick(sim, pictures=pictures, scenery=scenery, terrain=terrain, camera=camera):
            if sim.step_index in (1, 10, 24) and sim.step_index not in pictures:  # the impact tick
                scenery.light_on(terrain.stones[sim.target_stone - 1], sim.data)
                pictures[sim.step_index] = camera.render(sim.data)

        log = walk(terrain, library, steps=min(24, stones - 2), on_tick=on_tick, sim=sim)
        camera.close()
        assert log.fall is None, log.fall
        assert all(i.stone_index == i.target_stone_index for i in log.impacts)
        runs[stones] = (sim.model.ngeom, [i.foot_placement_error for i in log.impacts], pictures)
    assert runs[12][0] == runs[40][0] == runs[1002][0]
    assert runs[12][1] == runs[1002][1][:10] and runs[40][1] == runs[1002][1]
    assert np.array_equal(runs[12][2][1], runs[1002][2][1])  # first impact: 10 vs 1,000 steps
    assert all(np.array_equal(runs[40][2][k], runs[1002][2][k]) for k in (1, 10, 24))
    assert runs[12][2][1].std() > 5


def test_a_view_taken_without_its_pictures_renders_them_later_as_they_would_have_been():
    """take_view without cameras (no reader wants the pictures) keeps the light's and look's draws;
    render_pictures while the simulator stands at the view gives the same pictures, and refuses
    once the simulator moved on."""
    from atrias_control.gaits.library import GaitLibrary
    from atrias_control.stepping import initial_state
    from atrias_sim.camera import NearDepthCamera, TorsoCamera
    from atrias_sim.look import LookRanges
    from atrias_sim.simulator import AtriasSimulator
    from atrias_sim.textures import Scenery, TextureSet
    from atrias_sim.view import render_pictures, take_view

    library, textures, terrain = GaitLibrary.load(), TextureSet(), generate(6, 17)
    views = []
    for cameras in (True, False):
        sim = AtriasSimulator(terrain, textures=textures)
        sim.reset(*initial_state(library, terrain.stones[1].x - terrain.stones[0].x), stance=terrain.stones[0].side)
        scenery = Scenery(sim.model, textures, seed=17, looks=LookRanges())
        camera, near = TorsoCamera(sim.model, sim.robot.params.camera), NearDepthCamera(sim.model, sim.robot.params.near_camera)
        first = take_view(sim, scenery, camera if cameras else None, near if cameras else None)
        second = take_view(sim, scenery, camera if cameras else None, near if cameras else None)  # the next draws
        if not cameras:
            assert first.image is None and first.near_depth is None
            second = render_pictures(second, sim, scenery, camera, near)
        views.append(second)
        if not cameras:
            sim.step()
            with pytest.raises(ValueError, match="moved on"):
                render_pictures(second, sim, scenery, camera, near)
        camera.close()
        near.close()
    with_cameras, later = views
    assert np.array_equal(with_cameras.image, later.image) and with_cameras.image.std() > 5
    assert np.array_equal(with_cameras.near_depth, later.near_depth, equal_nan=True)
