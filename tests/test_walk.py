"""The walk entrypoint as a user runs it: separate processes, real DDS, the shipped CNN."""

import csv
import dataclasses
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

# Walks of one DDS domain share their topics: each walk here has a domain of its own.
WALL_CLOCK_COLUMNS = ("inference_latency_s", "image_to_estimate_latency_s")  # not the walk's numbers
DOMAIN_BASE = 90 + 4 * (os.getpid() % 3)  # 90..101, four domains per test session


def start_walk(out, domain_offset, *extra):
    env = {**os.environ, "ROS_DOMAIN_ID": str(DOMAIN_BASE + domain_offset)}
    return subprocess.Popen([sys.executable, "-m", "atrias_bringup.walk", "--steps", "3", "--seed", "4", "--mode",
                             "perception", "--out", str(out), "--no-progress", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def finish_walk(process, out):
    stdout, stderr = process.communicate(timeout=300)
    assert process.returncode == 0, stdout[-2000:] + stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())["perception"]
    with open(out / "steps_perception.csv", encoding="utf-8") as stream:
        rows = [{k: v for k, v in row.items() if k not in WALL_CLOCK_COLUMNS} for row in csv.DictReader(stream)]
    return summary, rows


@pytest.fixture(scope="module")
def walks(tmp_path_factory):
    """The same 3-step walk four times at once, each in its own DDS domain: once plain (no video),
    three times recorded (with video). Run together they also load the two cores, as a slow start
    would."""
    out = tmp_path_factory.mktemp("walks")
    folders = [out / "plain"] + [out / f"recorded{attempt}" for attempt in range(3)]
    # the plain walk without its video: the recorded ones (with theirs) must equal it all the same
    # a step waits for its estimate far longer than the default: four walks on two cores (and CI's
    # own load) can keep an estimator busy for seconds, and this fixture tests recording, not timeouts
    processes = [start_walk(folder, i, "--estimate-timeout", "30", *(("--record",) if i else ("--no-video",)))
                 for i, folder in enumerate(folders)]
    try:
        return [(folder, *finish_walk(process, folder)) for folder, process in zip(folders, processes)]
    finally:
        for process in processes:
            if process.poll() is None:
                process.kill()


@pytest.fixture(scope="module")
def plain_walk(walks):
    return walks[0][1:]


@pytest.fixture(scope="module")
def recorded_walks(walks):
    """(run folder, summary, rows) of each recorded walk."""
    return walks[1:]


def test_recording_changes_nothing_three_times_in_a_row(recorded_walks, plain_walk):
    """A recorder is one more reader of every topic: the walk must not start on it, the estimator
    must not miss a picture, and lockstep makes the per-step numbers the same to the last digit
    (the video, which only the recorded walks write, changes nothing either)."""
    from rosbags.rosbag2 import Reader

    plain_summary, plain = plain_walk
    assert plain_summary["completed"] and len(plain) == 3
    for attempt, (folder, summary, rows) in enumerate(recorded_walks):
        assert summary["completed"], summary
        assert rows == plain, f"recorded walk {attempt} differs"
        assert summary["controller"]["invalid_estimates"] == 0
        with Reader(folder / "bag_perception") as bag:
            images = [c for c in bag.connections if c.topic == "/camera/image_raw"]
            assert sum(1 for _ in bag.messages(connections=images)) >= 4  # steps 0-3, the first one included


def test_a_recorded_walk_holds_what_a_viewer_needs_and_a_viewer_can_decode_it(recorded_walks):
    """The robot (URDF), its frames (/tf every 10 ms of sim time, /tf_static) and the scene's
    markers are in the bag, and every channel decodes from the file's own schemas."""
    from atrias_bringup.bag import bag_info, check_bag

    bag = recorded_walks[0][0] / "bag_perception"
    counts = {t["topic"]: t["count"] for t in bag_info(bag)["topics"]}
    assert counts["/robot_description"] == counts["/tf_static"] == 1, counts
    assert counts["/tf"] >= counts["/joint_states"] // 10, counts  # a 1 kHz tick, /tf every 10 ticks
    assert counts["/atrias/markers"] >= 7, counts  # 4 scenes (step 0 and 3 impacts), 3+ predictions
    pictures = counts["/camera/image_raw"]
    assert pictures >= 4 and counts["/camera/near/depth"] == counts["/camera/near/camera_info"] == pictures, counts
    assert check_bag(bag)["problems"] == []


def test_a_walk_leaves_its_video_and_strip_in_the_run_folder(walks):
    """The default walk writes video_<mode>.mp4 (20 frames per second of sim time) and the strip
    of its steps (three steps here: one row of three half-size frames)."""
    import cv2

    from atrias_control.gaits.library import GaitLibrary

    assert not (walks[0][0] / "video_perception.mp4").exists()  # --no-video
    folder, summary, rows = walks[1]
    capture = cv2.VideoCapture(str(folder / "video_perception.mp4"))
    frames = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    size = capture.get(cv2.CAP_PROP_FRAME_WIDTH), capture.get(cv2.CAP_PROP_FRAME_HEIGHT)
    assert capture.get(cv2.CAP_PROP_FPS) == 20 and size == (640, 300)
    durations = [gait["duration"] for gait in GaitLibrary.load().raw["gaits"]]  # 0.29-0.75 s a step
    assert 3 * min(durations) * 20 <= frames <= 3 * max(durations) * 20 + 2, frames
    strip = cv2.imread(str(folder / "video_perception_strip.png"))
    assert strip is not None and strip.shape == (150, 4 * 320, 3)


def test_a_recorded_walk_is_stamped_with_sim_time(recorded_walks):
    """Bag timestamps come from /clock: each /clock message is stamped with its own time, each
    impact within a few ticks of its header stamp, and the bag lasts as long as the walk's sim
    time (not the wall time it took)."""
    from rosbags.rosbag2 import Reader

    from atrias_bringup.bag import clock_nanoseconds, project_typestore

    folder, summary, _ = recorded_walks[0]
    typestore = project_typestore()
    with Reader(folder / "bag_perception") as bag:
        by_topic = {c.topic: c for c in bag.connections}
        clocks = [(stamp, clock_nanoseconds(data)) for _, stamp, data in bag.messages([by_topic["/clock"]])]
        impacts = [(stamp, typestore.deserialize_cdr(data, "atrias_msgs/msg/ImpactEvent"))
                   for _, stamp, data in bag.messages([by_topic["/atrias/impact"]])]
        stamps = [stamp for _, stamp, _ in bag.messages()]
    assert len(clocks) > 50 and all(stamp == clock for stamp, clock in clocks)
    # /clock every 10 ms (a tick whose command is late publishes its state, and clock, again)
    assert {b - a for (_, a), (_, b) in zip(clocks, clocks[1:])} - {0} == {10_000_000}
    assert len(impacts) == 3
    for stamp, impact in impacts:
        header_ns = impact.header.stamp.sec * 1_000_000_000 + impact.header.stamp.nanosec
        # the last /clock the recorder had served: up to a clock period (10 ms) and the backlog of its executor
        assert abs(header_ns - stamp) <= 200_000_000, (stamp, header_ns)
    assert stamps == sorted(stamps)
    walked_s = clocks[-1][1] / 1e9
    assert stamps[0] == 0 and abs(stamps[-1] / 1e9 - walked_s) < 0.01, (stamps[0], stamps[-1], walked_s)
    assert summary["wall_time_s"] > 2 * walked_s  # so the check above does tell sim time from wall time


def test_clock_nanoseconds_reads_both_byte_orders_and_refuses_a_short_message():
    import struct

    from atrias_bringup.bag import clock_nanoseconds

    assert clock_nanoseconds(b"\x00\x01\x00\x00" + struct.pack("<iI", 3, 25)) == 3_000_000_025
    assert clock_nanoseconds(b"\x00\x00\x00\x00" + struct.pack(">iI", 3, 25)) == 3_000_000_025
    with pytest.raises(ValueError, match="12 bytes"):
        clock_nanoseconds(b"\x00\x01\x00\x00")


def test_the_in_process_loop_gives_the_graphs_numbers(plain_walk):
    """`make eval-mc` walks without ROS; it must call what the nodes call, in their order."""
    from atrias_bringup.monte_carlo import WalkSettings, pooled_figures, walk_vision

    _, graph_rows = plain_walk
    result = walk_vision(4, WalkSettings(steps=3, low=0.45, high=0.85))
    assert result["state"] == "finished" and len(result["rows"]) == len(graph_rows) == 3
    for mine, theirs in zip(result["rows"], graph_rows):
        for key in ("true_step_length_m", "predicted_step_length_m", "predicted_sigma_m", "foot_placement_error_m"):
            assert mine[key] == float(theirs[key]), key  # bit for bit: both are lockstep and deterministic
    assert all(row["next_stone_view"] in ("whole", "cut", "hidden") for row in result["rows"])
    # the default walks the near camera's look beside the torso camera's, in the graph as here
    assert all("near camera" in row["source"] for row in result["rows"]), [row["source"] for row in result["rows"]]
    near = pooled_figures([result], WalkSettings(steps=3, low=0.45, high=0.85))["near_look"]
    assert near["pictures"] == near["whole"] == 3 and near["error_m"]["max"] < 0.015


def test_a_walk_on_textures_no_network_trained_on_draws_its_pair_from_that_pool():
    """--texture-pool held_out: the robustness walks on photos the estimators never saw."""
    import json

    from atrias_bringup.monte_carlo import WalkSettings, walk_vision
    from atrias_sim.textures import MANIFEST

    held_out = {e["name"] for e in json.loads(MANIFEST.read_text())["textures"] if e.get("pool") == "held_out"}
    result = walk_vision(6, WalkSettings(steps=2, low=0.45, high=0.85, texture_pool="held_out", control="truth"))
    background, stone = result["texture_pair"].split("/")
    assert result["state"] == "finished" and {background, stone} <= held_out, result["texture_pair"]
    with pytest.raises(ValueError, match="texture pools must be among"):
        walk_vision(6, WalkSettings(steps=2, low=0.45, high=0.85, texture_pool="photos"))


def test_the_next_stones_place_in_the_picture_is_told_from_the_true_geometry():
    """eval-mc's next_stone_view: whole, cut by the picture's lowest row, or below it."""
    from types import SimpleNamespace

    from atrias_bringup.monte_carlo import next_stone_view
    from atrias_control.gaits.library import GaitLibrary
    from atrias_description.model import default_model
    from atrias_interfaces.joints import JOINT_NAMES
    from atrias_perception.estimator import camera_offset_at_impact, lowest_visible_ahead
    from atrias_sim.simulator import AtriasSimulator
    from atrias_sim.terrain import generate

    sim = AtriasSimulator(generate(4, seed=2))
    sim.reset(*GaitLibrary.load().start_state(0.6, 0.6))
    model = default_model()
    positions = sim.joint_state()[0]
    offset = camera_offset_at_impact(model, JOINT_NAMES, positions)
    lowest = lowest_visible_ahead(model, JOINT_NAMES, positions) + offset  # ahead of the toe
    assert 0.05 < lowest < 0.6
    half = sim.terrain.stones[1].length / 2
    for step, expected in ((lowest + half + 0.01, "whole"), (lowest, "cut"), (lowest - half - 0.01, "hidden")):
        view = SimpleNamespace(joint_positions=positions, camera_offset_m=offset, step_length_m=step, next_stone_index=1)
        assert next_stone_view(sim, view, model) == expected


def test_the_camera_pose_from_the_encoders_is_where_mujoco_puts_the_torso_camera():
    """camera_pose_at_impact (what a network with pose inputs reads): forward and up to the leading
    toe and the optical axis below the horizontal, against MuJoCo's own camera frame, upright and
    with the torso pitched."""
    from atrias_control.gaits.library import GaitLibrary
    from atrias_description.model import default_model
    from atrias_interfaces.joints import JOINT_NAMES
    from atrias_perception.estimator import camera_pose_at_impact
    from atrias_sim.simulator import AtriasSimulator
    from atrias_sim.terrain import generate

    sim = AtriasSimulator(generate(4, seed=2))
    q5, dq5 = GaitLibrary.load().start_state(0.6, 0.6)
    for lean in (0.0, 0.05, -0.04):  # [rad] added to the torso's absolute pitch
        q5 = np.array(q5, dtype=float)
        q5[0] += lean
        sim.reset(q5, dq5)
        forward, up, pitch = camera_pose_at_impact(default_model(), JOINT_NAMES, sim.joint_state()[0])
        camera = sim.data.cam_xpos[sim._camera]
        toe = max((sim.toe(side) for side in ("left", "right")), key=lambda t: t[0])
        axis = -sim.data.cam_xmat[sim._camera].reshape(3, 3)[:, 2]  # MuJoCo cameras look along -z
        assert forward == pytest.approx(camera[0] - toe[0], abs=1e-9)
        assert up == pytest.approx(camera[2] - toe[2], abs=1e-9)
        assert pitch == pytest.approx(math.asin(-axis[2]), abs=1e-9), lean
    assert all(math.isnan(v) for v in camera_pose_at_impact(default_model(), JOINT_NAMES[:-1], sim.joint_state()[0][:-1]))


def test_a_fusion_replayed_on_recorded_looks_gives_the_walks_own_estimates():
    """fusion_study: the looks of a truth-controlled walk, recorded before any fusion and fed to
    a fusion kind, give the estimates the same walk made with that fusion, to the digit."""
    from atrias_bringup.fusion_study import replay, score
    from atrias_bringup.monte_carlo import WalkSettings, walk_vision

    settings = WalkSettings(steps=6, low=0.30, high=0.90, control="truth", near_camera="off")
    recorded = walk_vision(401, dataclasses.replace(settings, fusion="none", record_looks=True))
    looks = [{"seed": 401, **look} for look in recorded["looks"]]
    assert len(looks) == 6 and {look["next_stone_view"] for look in looks} <= {"whole", "cut", "hidden"}
    for kind in ("looks_hidden_farther_agree", "map"):
        walked = walk_vision(401, dataclasses.replace(settings, fusion=kind))
        replayed = replay(looks, kind)
        assert [e.step_length_m for e in replayed] == [row["predicted_step_length_m"] for row in walked["rows"]], kind
        assert [e.uncertainty_m for e in replayed] == [row["predicted_sigma_m"] for row in walked["rows"]], kind
    figures = score(looks, replay(looks, "none"))
    assert figures["estimates"] == 6 and figures["off_the_stone"] <= figures["estimates"] - figures["invalid"]


def test_the_walk_offers_the_estimators_fusions():
    """walk.py writes the list out (importing the estimator would load torch in the launcher)."""
    from atrias_bringup.walk import FUSION_KINDS
    from atrias_perception.estimator import FUSION_KINDS as ESTIMATOR_FUSION_KINDS

    assert FUSION_KINDS == ESTIMATOR_FUSION_KINDS


def test_the_walk_offers_the_estimators_near_camera_modes():
    from atrias_bringup.walk import NEAR_CAMERA_MODES
    from atrias_perception.estimator import NEAR_CAMERA_MODES as ESTIMATOR_MODES

    assert NEAR_CAMERA_MODES == ESTIMATOR_MODES


def test_a_bag_folder_that_exists_is_refused_before_the_walk(tmp_path, capsys):
    from atrias_bringup.walk import main

    (tmp_path / "bag_perception").mkdir()
    with pytest.raises(SystemExit) as exit_info:
        main(["--steps", "1", "--mode", "perception", "--out", str(tmp_path), "--record"])
    assert exit_info.value.code == 2 and "exists already" in capsys.readouterr().err


def test_a_second_walk_on_a_domain_another_walk_holds_is_refused(tmp_path, capsys, monkeypatch):
    """Two walks on one domain read each other's topics (a recorded walk beside `make walk
    STEPS=1000` once ran 182 of its 120 steps and fell): the second is told what to do instead."""
    from atrias_bringup.launcher import domain_lock
    from atrias_bringup.walk import main

    domain = DOMAIN_BASE + 3
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    holder = subprocess.Popen([sys.executable, "-c", "import sys\nfrom atrias_bringup.launcher import domain_lock\n"
                               "with domain_lock():\n    print('held', flush=True)\n    sys.stdin.read()"],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        assert main(["--steps", "1", "--mode", "truth", "--out", str(tmp_path), "--no-progress"]) == 2
    finally:
        holder.communicate(timeout=30)  # its stdin closed: it lets go and exits
    err = capsys.readouterr().err
    assert f"another walk is running on ROS_DOMAIN_ID {domain}" in err and f"ROS_DOMAIN_ID={domain + 1}" in err
    assert not (tmp_path / "summary.json").exists()
    with domain_lock(), domain_lock():  # gone with its holder; a walk command's own walks nest
        pass


@pytest.mark.parametrize("argv, message", [(["--steps", "0"], "--steps"), (["--low", "0.8", "--high", "0.5"], "--low"),
                                           (["--low", "0.1"], "--low 0.1 m lies outside the gait library"),
                                           (["--high", "0.95"], "--high 0.95 m lies outside the gait library"),
                                           (["--low", "0.95", "--high", "1.0"],
                                            "--low 0.95 m and --high 1.0 m lie outside the gait library"),
                                           (["--weights", "no_such_cnn.pt"], "--weights 'no_such_cnn.pt': no such file")])
def test_bad_walk_arguments_name_the_argument(argv, message, capsys):
    from atrias_bringup.walk import main

    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2 and message in capsys.readouterr().err


def test_the_sweep_runs_seeds_as_ray_tasks_and_reports_a_broken_walk(tmp_path):
    """A local Ray instance with one worker: a walk that cannot start (no such weights) is an
    'error' outcome with its reason, journaled; the sweep itself goes on."""
    from atrias_bringup.monte_carlo import WalkSettings, pooled_figures, run_sweep

    settings = WalkSettings(steps=2, low=0.45, high=0.85, weights=str(tmp_path / "absent.pt"))
    results = run_sweep([5], settings, workers=1, progress=False, journal=tmp_path / "walks.jsonl")
    assert results[0]["state"] == "error" and "not found" in results[0]["reason"]
    assert json.loads((tmp_path / "walks.jsonl").read_text())["seed"] == 5
    assert pooled_figures(results, settings)["errors"] == 1


def test_a_step_that_fell_before_its_impact_keeps_its_estimate_but_is_not_counted_walked():
    from atrias_bringup.monte_carlo import WalkSettings, pooled_figures, seed_line

    def row(error, fpe, **extra):
        return {"prediction_error_m": error, "predicted_sigma_m": 0.01, "foot_placement_error_m": fpe, **extra}

    fell = {"seed": 3, "state": "fell", "reason": "torso pitch -34 deg", "steps": 2, "texture_pair": "snow/rock",
            "rows": [row(0.01, 0.012, next_stone_view="whole", on_stone=True),
                     row(-0.02, -0.018, next_stone_view="whole", on_stone=True),
                     row(0.31, float("nan"), fell_mid_step=True, next_stone_view="cut", on_stone=False)],
            "controller": {"retakes": 0, "clamped": 0}, "wall_time_s": 1.0}
    figures = pooled_figures([fell], WalkSettings(steps=10, low=0.45, high=0.85))
    assert figures["steps_walked"] == [2] and figures["falls"] == 1
    assert figures["prediction_error_m"]["max"] == pytest.approx(0.31)  # the error that felled it is counted
    assert figures["foot_placement_error_m"]["max"] == pytest.approx(0.018)  # no landing, no placement error
    views = figures["per_next_stone_view"]
    assert (views["whole"]["steps"], views["cut"]["steps"], views["hidden"]["steps"]) == (2, 1, 0)
    assert views["cut"]["above_4cm"] == 1 and views["cut"]["off_the_stone"] == 1 and views["whole"]["above_4cm"] == 0
    assert views["hidden"]["mean_abs_error_m"] is None
    line = seed_line(fell)
    assert "2 steps, FELL" in line and "max 31.00 cm" in line and "nan" not in line


@pytest.mark.parametrize("argv, message", [(["--seeds"], "--seeds"), (["--seeds", "1", "--steps", "0"], "--steps"),
                                           (["--seeds", "1", "--low", "0.9", "--high", "0.5"], "--low"),
                                           (["--seeds", "1", "--low", "0.1"], "outside the gait library"),
                                           (["--seeds", "1", "1"], "twice"),
                                           (["--seeds", "1", "--camera-shift", "nan", "0"], "--camera-shift"),
                                           (["--seeds", "1", "--camera-shift", "0", "2"], "--camera-shift"),
                                           (["--seeds", "1", "--third-look", "x.pt", "--second-look", ""], "--second-look"),
                                           (["--seeds", "1", "--third-look", "absent.pt"], "no such file"),
                                           (["--seeds", "1", "--error-sigma", "0.02"], "--control truth"),
                                           (["--seeds", "1", "--control", "truth", "--error-sigma", "-1"],
                                            "--error-sigma"),
                                           (["--seeds", "1", "--near-dropout", "1.0"], "--near-dropout"),
                                           (["--seeds", "1", "--near-noise-scale", "nan"], "--near-noise-scale"),
                                           (["--seeds", "1", "--near-camera", "off", "--near-noise-scale", "3"],
                                            "--near-camera fill or fuse"),
                                           (["--seeds", "1", "--near-camera", "sonar"], "--near-camera"),
                                           (["--seeds", "1", "--texture-pool", "photos"], "--texture-pool"),
                                           (["--seeds", "1", "--weights", "no_such_cnn.pt"], "--weights")])
def test_bad_monte_carlo_arguments_name_the_argument(argv, message, capsys):
    from atrias_bringup.monte_carlo import parse_args

    with pytest.raises(SystemExit) as exit_info:
        parse_args(argv)
    assert exit_info.value.code == 2 and message in capsys.readouterr().err


def test_monte_carlo_weights_are_a_path_or_a_file_of_the_estimators_folder():
    """As the estimator node reads its parameter (and walk --weights): a bare shipped file name."""
    from atrias_bringup.monte_carlo import parse_args
    from atrias_perception.inference import DEFAULT_WEIGHTS, PREVIOUS_MIX_WEIGHTS

    assert parse_args(["--seeds", "1", "--weights", PREVIOUS_MIX_WEIGHTS.name]).weights == str(PREVIOUS_MIX_WEIGHTS)
    assert parse_args(["--seeds", "1"]).weights == str(DEFAULT_WEIGHTS)


def test_the_graphs_step_that_fell_before_its_impact_has_its_row(rclpy_context, tmp_path):
    """As eval-mc's: the estimate of the step that fell is in steps.csv, and it is not walked."""
    from atrias_bringup.launcher import WalkConfig
    from atrias_bringup.monitor import Monitor
    from atrias_bringup.report import write_outputs
    from atrias_msgs.msg import GroundTruthStep, ImpactEvent, StepLengthEstimate

    monitor = Monitor()
    try:
        for step in (0, 1):
            monitor.impacts[step] = ImpactEvent(step_index=step, on_stone=True, foot_placement_error_m=0.01,
                                                step_length_actual_m=0.5)
        for step in (0, 1, 2):
            monitor.truths[step] = GroundTruthStep(step_index=step, step_length_m=0.5)
            monitor.estimates[step] = StepLengthEstimate(step_length_m=0.5 + 0.3 * (step == 2), valid=True,
                                                         uncertainty_m=0.01)
        monitor.status = {"state": "fell", "reason": "torso pitch -34 deg"}
        rows = monitor.rows()
        assert [r["fell_mid_step"] for r in rows] == [False, False, True]
        assert rows[2]["prediction_error_m"] == pytest.approx(0.3) and math.isnan(rows[2]["foot_placement_error_m"])
        run = {"result": monitor.status, "rows": rows, "controller": {}, "wall_time_s": 1.0,
               "image_to_estimate_latency_s": []}
        summary = write_outputs(tmp_path, {"perception": run}, WalkConfig(seed=1, steps=5))["perception"]
        assert summary["steps"] == 2 and summary["fell"] and summary["prediction_error_m"]["max"] == pytest.approx(0.3)
        with open(tmp_path / "steps_perception.csv", encoding="utf-8") as stream:
            assert [row["fell_mid_step"] for row in csv.DictReader(stream)] == ["False", "False", "True"]
        monitor.impacts[1].on_stone = False  # the fall was that landing: no step after it
        assert len(monitor.rows()) == 2
        monitor.status = {"state": "finished"}
        assert len(monitor.rows()) == 2  # the stone after the last: no step was walked toward it
    finally:
        monitor.destroy_node()


def test_a_walk_leaves_none_of_its_nodes_behind_for_the_next_one(tmp_path):
    """bench-graph walks again and again in one process. A monitor left alive after its walk kept
    its readers and its word "ready" (transient local) in the graph, and the next walk's simulator
    took that for the new monitor's and started before the new one listened: the walk then read
    as "simulator exited without a status" (2 of 3 truth walks of one bench run). In a process of
    its own (this session's rclpy context is taken): a walk, then a look at the graph."""
    probe = f"""
import json, time, rclpy
from pathlib import Path
from atrias_bringup.launcher import WalkConfig, run_graph
walked = run_graph(WalkConfig(seed=3, steps=2, in_process=True, timeout=120.0, progress=False), "truth", Path({str(tmp_path)!r}))
rclpy.init()
node = rclpy.create_node("leftover_probe")
deadline = time.monotonic() + 2.0  # discovery of anything still alive in this domain
while time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.1)
print(json.dumps({{"state": walked["result"]["state"], "rows": len(walked["rows"]), "nodes": node.get_node_names()}}))
"""
    env = {**os.environ, "ROS_DOMAIN_ID": str(DOMAIN_BASE + 3)}
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=180, env=env)
    assert result.returncode == 0, result.stderr[-2000:]
    seen = json.loads(result.stdout.strip().splitlines()[-1])
    assert seen["state"] == "finished" and seen["rows"] == 2
    assert "atrias_walk_monitor" not in seen["nodes"], seen["nodes"]


def test_a_truth_walk_with_an_injected_error_steps_where_it_is_told(tmp_path):
    """`make tolerance`'s walks: the controller is given the true step length plus a Gaussian
    error drawn from the walk's seed, and its foot lands that far from the stone's centre."""
    from atrias_bringup.monte_carlo import WalkSettings, walk_vision

    settings = WalkSettings(steps=4, low=0.45, high=0.85, control="truth", error_sigma_m=0.02, second_look="")
    result = walk_vision(12, settings)
    drawn = np.random.default_rng([12, 1]).normal(0.0, 0.02, settings.steps + 1)
    rows = result["rows"]
    assert rows and [r["commanded_error_m"] for r in rows] == pytest.approx(drawn[:len(rows)])
    landed = [r for r in rows if math.isfinite(r["foot_placement_error_m"])]
    assert landed and all(abs(r["foot_placement_error_m"] - r["commanded_error_m"]) < 0.015 for r in landed)
    assert max(abs(r["commanded_error_m"]) for r in rows) > 0.005  # an error was injected at all
    with pytest.raises(ValueError, match="control 'truth'"):
        walk_vision(12, dataclasses.replace(settings, control="perception"))


def test_the_tolerance_studys_first_guess_and_its_bad_arguments(capsys):
    from atrias_bringup.tolerance import main, miss_probability

    rng = np.random.default_rng(0)
    lengths = rng.uniform(0.10, 0.20, 1_000_000)
    errors = rng.normal(0.0, 0.02, 1_000_000)
    assert miss_probability(0.02) == pytest.approx(np.mean(np.abs(errors) > lengths / 2), rel=0.08)  # ~1,700 misses drawn
    assert miss_probability(0.0) == 0.0 and miss_probability(0.005) < miss_probability(0.01) < miss_probability(0.02)
    for argv, message in ((["--sigmas", "0"], "--sigmas"), (["--sigmas", "nan"], "--sigmas"),
                          (["--steps", "0"], "--steps"), (["--low", "0.8", "--high", "0.5"], "--low"),
                          (["--seeds"], "--seeds")):
        with pytest.raises(SystemExit) as exit_info:
            main(argv)
        assert exit_info.value.code == 2 and message in capsys.readouterr().err


def test_the_fitted_margin_returns_the_rate_it_was_fitted_to():
    from atrias_bringup.tolerance import fitted_margin, miss_probability

    for sigma, margin in ((0.02, 0.01), (0.03, -0.005)):
        rate = miss_probability(sigma, margin)
        assert fitted_margin(sigma, rate) == pytest.approx(margin, abs=1e-6)
    assert fitted_margin(0.02, 0.0) is None
