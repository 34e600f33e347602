"""Network, dataset loader and estimator input checks (shipped weights are tested separately)."""

import dataclasses
import json
import math
import shutil

import numpy as np
import pytest
import torch

from atrias_perception.estimator import ImageError, WeightsError, check_image, load_weights, save_weights
from atrias_perception.network import (
    CoordNetConfig,
    CoordStepLengthCNN,
    NetworkConfig,
    StepLengthCNN,
    build_network,
    count_parameters,
)


def test_the_paper_network_has_its_parameter_count():
    assert count_parameters(StepLengthCNN()) == 2_493_569
    out = StepLengthCNN().eval()(torch.zeros(2, 3, 223, 149))
    assert out.shape == (2, 1)


def test_the_coordinate_network_predicts_distance_and_log_variance():
    model = CoordStepLengthCNN(CoordNetConfig(), 112, 75).eval()
    assert model(torch.rand(2, 3, 112, 75)).shape == (2, 2)
    assert count_parameters(model) == count_parameters(build_network("coord", {}, 112, 75))
    with pytest.raises(ValueError, match="unknown architecture"):
        build_network("resnet", {}, 112, 75)
    with pytest.raises(ValueError, match="too small"):
        CoordStepLengthCNN(CoordNetConfig(), 8, 8)


def test_mse_plus_nll_leaves_the_mean_gradient_to_the_mse():
    from atrias_perception.train import loss_terms

    out = torch.tensor([[50.0, 2.0], [30.0, -1.0]], requires_grad=True)
    target = torch.tensor([52.0, 29.0])
    loss_terms(out, target, "mse+nll").backward()
    mse_grad = 2 * (out.detach()[:, 0] - target) / 2
    assert torch.allclose(out.grad[:, 0], mse_grad)
    assert torch.all(out.grad[:, 1] != 0)  # the variance head does learn
    with pytest.raises(ValueError, match="unknown loss"):
        loss_terms(out, target, "huber")


def test_a_bounded_pictures_mean_term_pulls_no_harder_than_its_huber_width():
    """TrainConfig.cut_huber_cm: a cut stone read 30 cm off pulls the mean like one read 2 cm off;
    the other pictures' terms stay squared, and the variance head still fits the true error."""
    from atrias_perception.train import loss_terms

    target = torch.tensor([50.0, 50.0, 50.0, 50.0])
    start = torch.tensor([[80.0, 1.0], [80.0, 1.0], [49.0, 0.5], [20.0, 0.0]])
    bounded = torch.tensor([True, False, True, True])
    grads = {}
    for name, mask in (("plain", None), ("bounded", bounded)):
        out = start.clone().requires_grad_(True)
        loss_terms(out, target, "mse+nll", mask, 2.0).backward()
        grads[name] = out.grad
    error = start[:, 0] - target
    assert torch.allclose(grads["plain"][:, 0], 2 * error / 4)
    # bounded and beyond the width: the slope at the width (2 * 2 cm), signed; within it, squared
    assert torch.allclose(grads["bounded"][:, 0], torch.tensor([4.0, 60.0, -2.0, -4.0]) / 4)
    assert torch.allclose(grads["bounded"][:, 1], grads["plain"][:, 1])
    with pytest.raises(ValueError, match="mse or mse\\+nll"):
        loss_terms(start.clone(), target, "gaussian_nll", bounded, 2.0)


def test_a_bounded_picture_can_be_left_out_of_the_variance_heads_term():
    """TrainConfig.cut_fits_variance False: the cut stones train the mean as before but give the
    variance head no pull, and the rest of the batch's variance term is averaged over the rest."""
    from atrias_perception.train import loss_terms

    target = torch.tensor([50.0, 50.0, 50.0, 50.0])
    start = torch.tensor([[80.0, 1.0], [80.0, 1.0], [49.0, 0.5], [20.0, 0.0]])
    bounded = torch.tensor([True, False, True, False])
    grads = {}
    for fits in (True, False):
        out = start.clone().requires_grad_(True)
        loss_terms(out, target, "mse+nll", bounded, 2.0, fits).backward()
        grads[fits] = out.grad
    assert torch.allclose(grads[False][:, 0], grads[True][:, 0])  # the mean term is unchanged
    assert torch.all(grads[False][bounded, 1] == 0) and torch.all(grads[True][bounded, 1] != 0)
    # two of four pictures left in: each pulls the variance head twice as hard as among four
    assert torch.allclose(grads[False][~bounded, 1], 2 * grads[True][~bounded, 1])


def test_a_training_epoch_hands_the_cut_flags_and_their_settings_to_the_loss(monkeypatch):
    """train_epoch passes each batch's cut flags, cut_huber_cm and cut_fits_variance to loss_terms:
    dropped, the defaults would silently train every picture alike."""
    from atrias_perception import train as train_module
    from atrias_perception.network import CoordNetConfig, CoordStepLengthCNN
    from atrias_perception.train import TrainConfig, TrainingData, make_scheduler, train_epoch

    seen = []
    real = train_module.loss_terms

    def recording(out, target, kind, bounded=None, huber_cm=0.0, bounded_fit_variance=True):
        seen.append((kind, None if bounded is None else bounded.tolist(), huber_cm, bounded_fit_variance))
        return real(out, target, kind, bounded, huber_cm, bounded_fit_variance)

    monkeypatch.setattr(train_module, "loss_terms", recording)
    rng = np.random.default_rng(0)
    images = rng.integers(0, 255, (4, 18, 28, 3), np.uint8)
    cut = np.array([False, True, False, True])
    training = TrainingData(images, np.full(4, 0.5, np.float32), images[:2], np.full(2, 0.5, np.float32),
                            train_cut=cut)
    config = TrainConfig(architecture="coord", epochs=1, batch_size=4, threads=1, loss="mse+nll",
                         visibility="whole_or_cut", cut_huber_cm=2.0, cut_fits_variance=False, flip=False)
    model = CoordStepLengthCNN(CoordNetConfig(), 18, 28)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)
    train_epoch(model, optimizer, make_scheduler(optimizer, config, 1), training, config, rng, 0)
    assert seen == [("mse+nll", cut.tolist(), 2.0, False)]


@pytest.mark.parametrize("image, message", [
    (np.zeros((223, 149, 3), np.float32), "uint8"),
    (np.zeros((149, 223, 3), np.uint8), "223 x 149 x 3"),
    (np.zeros((223, 149), np.uint8), "223 x 149 x 3"),
    (np.zeros((223, 149, 4), np.uint8), "223 x 149 x 3"),
    ([[0]], "NumPy"),
])
def test_wrong_images_are_refused(image, message):
    with pytest.raises(ImageError, match=message):
        check_image(image)


@pytest.mark.parametrize("model", [StepLengthCNN(NetworkConfig(blocks=3)), CoordStepLengthCNN(CoordNetConfig(), 112, 75)],
                         ids=["paper", "coord"])
def test_weights_round_trip(model, tmp_path):
    path = tmp_path / "w.pt"
    save_weights(model, path, {"note": "test"})
    loaded, meta = load_weights(path)
    assert meta["note"] == "test" and type(loaded) is type(model)
    x = torch.rand(2, *model.input_shape)
    assert torch.allclose(loaded(x), model.eval()(x))
    assert json.loads(path.with_suffix(".json").read_text())["format"]


def test_corrupt_or_mismatched_weights_files_fail(tmp_path):
    model = StepLengthCNN(NetworkConfig(blocks=3))
    path = tmp_path / "w.pt"
    save_weights(model, path, {"note": "test"})

    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(WeightsError, match="corrupt"):
        load_weights(corrupt)

    payload = torch.load(path, weights_only=True)
    payload["network"]["filters"] = 16  # declares another network than the weights hold
    torch.save(payload, tmp_path / "mismatch.pt")
    with pytest.raises(WeightsError, match="do not match"):
        load_weights(tmp_path / "mismatch.pt")
    with pytest.raises(WeightsError, match="not found"):
        load_weights(tmp_path / "absent.pt")
    payload["network"]["filters"], payload["architecture"] = 32, "transformer"
    torch.save(payload, tmp_path / "unknown.pt")
    with pytest.raises(WeightsError, match="cannot build"):
        load_weights(tmp_path / "unknown.pt")


def test_a_third_look_runs_only_beside_a_second_look_and_must_read_the_third_stone(tmp_path):
    from atrias_perception.estimator import SECOND_LOOK_WEIGHTS, WALK_WEIGHTS, StepLengthEstimator

    with pytest.raises(WeightsError, match="second_look"):
        StepLengthEstimator(WALK_WEIGHTS, third_look=tmp_path / "third.pt")
    with pytest.raises(WeightsError, match="next_but_one stone"):  # the second look given as the third
        StepLengthEstimator(WALK_WEIGHTS, second_look=SECOND_LOOK_WEIGHTS, third_look=SECOND_LOOK_WEIGHTS)


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    from atrias_perception.dataset import generate

    out = tmp_path_factory.mktemp("sod")
    generate(out, total=24, seed=7, workers=1, shard_size=12)
    return out


def test_dataset_labels_and_images(small_dataset):
    from atrias_perception.dataset import SODataset

    data = SODataset(small_dataset)
    assert data.images.shape == (24, 223, 149, 3) and data.images.dtype == np.uint8
    # label = step length - camera x offset, within the randomization ranges
    assert np.allclose(data.labels, data.step_lengths - data.camera_offsets[:, 0], atol=1e-6)
    assert np.all((data.step_lengths >= 0.15) & (data.step_lengths <= 0.95))
    assert np.all((data.camera_offsets[:, 2] >= 0.8) & (data.camera_offsets[:, 2] <= 1.2))
    assert sum(len(range(24)[s]) for s in data.split_slices.values()) == 24
    # Seeded per sample: a re-render of sample 3 is identical (look and textures included).
    from atrias_perception.dataset import PRESETS, SceneRenderer

    assert data.index["preset"] == "sod-6"  # the default
    image, scene = SceneRenderer(PRESETS["sod-6"]).sample(7, 3)
    assert np.array_equal(image, data.images[3])
    assert not np.array_equal(image, SceneRenderer(PRESETS["sod-5"]).sample(7, 3)[0])  # the look is part of it


def test_the_datasets_camera_pitch_is_the_rendered_cameras(small_dataset):
    """poses()' third column (what a network with three pose inputs reads): the dataset camera's
    optical axis below the horizontal as MuJoCo renders it, the mount's 50 deg and the jitter."""
    import mujoco

    from atrias_perception.dataset import PRESETS, SceneRenderer, SODataset
    from atrias_sim.world import DATASET_CAMERA

    data = SODataset(small_dataset)
    poses = data.poses("train")
    assert poses.shape == (data.split_slices["train"].stop, 3)
    assert np.all(np.abs(np.degrees(poses[:, 2]) - 50.0) <= 2.0 + 1e-4)
    renderer = SceneRenderer(PRESETS["sod-6"])
    camera = renderer.model.camera(DATASET_CAMERA).id
    for index in range(3):
        scene = data.scenes[index]
        renderer.apply(scene)
        mujoco.mj_kinematics(renderer.model, renderer.data)
        mujoco.mj_camlight(renderer.model, renderer.data)
        axis = -renderer.data.cam_xmat[camera].reshape(3, 3)[:, 2]
        assert poses[index, 2] == pytest.approx(math.asin(-axis[2]), abs=1e-6)
        assert poses[index, 1] == pytest.approx(renderer.data.cam_xpos[camera][2] - scene["stones"][1]["height"], abs=1e-6)


def test_the_dataset_labels_the_two_stones_after_the_next_where_they_are_whole_in_view(small_dataset):
    from atrias_perception.dataset import DatasetError, SODataset

    data = SODataset(small_dataset)
    for stone, index in (("next_but_one", 3), ("next_but_two", 4)):
        images, labels = data.later_stone_split("train", stone)
        scenes = [sc for sc in data.scenes[data.split_slices["train"]] if sc[f"{stone}_in_view"]]
        assert len(images) == len(labels) == len(scenes) > 0
        assert np.allclose(labels, [sc["stones"][index]["x"] - sc["camera"][0] for sc in scenes], atol=1e-6)
    with pytest.raises(ValueError, match="unknown stone"):
        data.later_stone_split("train", "next_but_three")
    for scene in data.scenes:  # a dataset labelled before the third look
        del scene["next_but_two_label"]
    with pytest.raises(DatasetError, match="no next_but_two labels"):
        data.later_stone_split("train", "next_but_two")
    assert len(data.next_but_one_split("train")[0]) > 0  # the second look's split is as it was


def test_the_next_stones_contrast_comes_from_the_scene_record_rendered_again(small_dataset):
    """stone_contrast renders each record again to the stored pixels, measures the next stone on
    its own pixels, and gives a stone out of the picture no contrast rather than a number."""
    from atrias_perception.dataset import SODataset
    from atrias_perception.inference import MIX_WEIGHTS
    from atrias_perception.stone_contrast import ContrastRenderer, boundary_table, contrast_table, study

    data = SODataset(small_dataset)
    renderer = ContrastRenderer(data.index["preset"])
    contrast, pixels, again = renderer.contrast(data.scenes[0])
    assert np.array_equal(again, data.images[0]) and pixels > 100 and 0 < contrast < 255
    behind = {**data.scenes[0], "label_stone": 0}  # the stone behind the stance one: not in the picture
    assert renderer.contrast(behind)[:2] == (pytest.approx(float("nan"), nan_ok=True), 0)
    table = contrast_table(np.array([1.0, 12.0, 3.0]), np.array([2.0, 20.0, np.nan]), np.array([True, False, True]))
    assert table["0-4"]["every"]["max_cm"] == 1.0 and table["16-32"]["read"]["n"] == 0
    assert table["stands_out"]["every"] == {"n": 1, "mean_cm": 12.0, "pct_above_5cm": 100.0, "max_cm": 12.0}
    assert table["no_stone_pixels"]["read"]["n"] == 1
    # the next stone is whole: its near edge lies inside the cut row; the stone behind is behind the camera or below it
    label_row, behind_row = renderer.near_edge_rows(data.scenes[0], (2, 0))
    assert label_row < 0 and (behind_row is None or behind_row > 0)
    edge = json.loads(json.dumps(data.scenes[0]))  # the next stone moved nearer until its near edge sits on the cut row
    for _ in range(500):
        if renderer.near_edge_rows(edge, (2,))[0] >= -1.0:
            break
        edge["stones"][2]["x"] -= 0.002
    assert renderer.at_boundary(edge)
    if len(edge["stones"]) > 3:  # labelled past the next stone (label="first_whole"), the next one counts too
        past = {**edge, "label_stone": 3}
        assert abs(renderer.near_edge_rows(past, (3,))[0]) > 5 and renderer.at_boundary(past)
    split = boundary_table(np.array([1.0, 30.0]), np.array([False, True]), np.array([True, False]))
    assert split["at_boundary"]["every"]["max_cm"] == 30.0 and split["at_boundary"]["read"]["n"] == 0
    assert split["away_from_it"]["read"]["max_cm"] == 1.0
    # the mask is the next stone's: moved a stone length nearer, its pixels move down the picture
    nearer = json.loads(json.dumps(data.scenes[0]))
    nearer["stones"][2]["x"] -= 0.05
    assert renderer.contrast(nearer)[1] != pixels
    result = study(small_dataset, MIX_WEIGHTS, progress=False)
    # the small set renders in one order, so each record comes back to its pixels (docs/perception.md:
    # a shadowed one rendered after another shadowed one may differ by a few grey levels)
    assert result["rendered_again_identical"] >= result["pictures"] - 2 and result["pictures"] > 0
    bins = {name: cells for name, cells in result["by_contrast"].items() if name != "stands_out"}
    assert sum(cells["every"]["n"] for cells in bins.values()) == result["pictures"]
    assert result["worst"][0]["error_cm"] == max(c["every"]["max_cm"] for c in bins.values() if c["every"]["n"])
    from atrias_perception.stone_contrast import main, misread_table, nearest_stone

    # a scene of stones at 0.5 m intervals; the camera 0.1 m behind the stance stone, the label stone the next
    scene = {"stones": [{"x": x} for x in (-0.5, 0.0, 0.5, 1.0)], "camera": [-0.1, 0.0, 1.0], "label_stone": 2}
    assert nearest_stone(scene, 0.62) == (0, pytest.approx(0.02))
    assert nearest_stone(scene, 1.08) == (1, pytest.approx(-0.02))  # reads the stone after the next
    assert nearest_stone(scene, 0.12)[0] == -1  # reads the stance stone
    table = misread_table([scene] * 4, np.array([0.62, 1.08, 0.12, 0.35]), np.array([2.0, 48.0, 48.0, 25.0]))
    assert table == {"above_cm": 10.0, "within_cm": 5.0, "n": 3, "reads_another_stone": 2, "near_no_stone": 1,
                     "by_stone": {"+1": 1, "-1": 1}}
    assert main(["--data", str(small_dataset / "nowhere")]) == 2
    assert main(["--images", str(small_dataset)]) == 2  # a dataset folder, not a folder of PNGs with records
    assert main(["--data", str(small_dataset), "--limit", "0"]) == 2


def test_a_folder_of_pictures_with_its_scene_records_is_split_at_the_in_view_boundary(small_dataset, tmp_path, capsys):
    """stone_contrast --images: the pictures read from PNGs, the geometry from the records (as the
    Blender sets carry them). Each picture here shows another scene than its record, so every one is
    misread and named by its index; records of another folder, or a row naming none, are errors."""
    from atrias_perception import image_folder
    from atrias_perception.blender_dataset import _row
    from atrias_perception.dataset import SODataset
    from atrias_perception.inference import MIX_WEIGHTS
    from atrias_perception.stone_contrast import folder_study, main

    data = SODataset(small_dataset)
    labels = data.labels[:len(data.scenes)]
    order = np.argsort(labels)
    count = 6  # the three shortest labels, each shown the picture of one of the three longest, and back
    records, shown = list(order[:3]) + list(order[-3:]), list(order[-3:]) + list(order[:3])
    assert labels[order[-3]] - labels[order[2]] > 0.2, "the small set spans its labels"
    rows = [_row(int(i), data.scenes[i], {}, "mujoco") for i in records]
    image_folder.write(tmp_path, rows, [data.images[j] for j in shown])
    (tmp_path / "index.json").write_text(json.dumps({"preset": data.index["preset"]}))
    scenes_json = [{"index": int(i), "scene": data.scenes[i]} for i in records]
    (tmp_path / "scenes.json").write_text(json.dumps(scenes_json))
    result = folder_study(tmp_path, MIX_WEIGHTS)
    split = result["by_boundary"]
    assert result["pictures"] == count == split["at_boundary"]["every"]["n"] + split["away_from_it"]["every"]["n"]
    assert result["misreads"]["n"] == count and {p["index"] for p in result["misread_pictures"]} == set(map(int, records))
    assert main(["--images", str(tmp_path)]) == 0 and "off by more than 10 cm: 6" in capsys.readouterr().out
    with pytest.raises(SystemExit):  # --limit is --data's
        main(["--images", str(tmp_path), "--limit", "3"])
    (tmp_path / "scenes.json").write_text(json.dumps(scenes_json[:-1]))
    with pytest.raises(ValueError, match="names no scene"):
        folder_study(tmp_path, MIX_WEIGHTS)
    (tmp_path / "scenes.json").write_text(json.dumps([{**r, "scene": {**r["scene"], "label": 9.0}} for r in scenes_json]))
    with pytest.raises(ValueError, match="is not this folder's"):
        folder_study(tmp_path, MIX_WEIGHTS)
    (tmp_path / "index.json").unlink()
    with pytest.raises(ValueError, match="no readable scene records"):
        folder_study(tmp_path, MIX_WEIGHTS)
    assert main(["--images", str(tmp_path)]) == 2


def test_the_dataset_keeps_out_of_view_scenes_as_negatives(small_dataset):
    """sod-5: positives are scenes whose next stone is wholly in view or cut (only its far edge in
    the picture); the first out-of-view draw of an index is kept as a negative (what the in-view
    head learns to refuse), with the next-but-one labels."""
    from atrias_perception.dataset import PRESETS, SceneRenderer, SODataset

    data = SODataset(small_dataset)
    assert data.index["version"] == "sod-6" and data.index["negatives"] == len(data.negative_images) > 0
    assert {scene["visibility"] for scene in data.scenes} == {"whole", "cut"}
    assert {scene["visibility"] for scene in data.negative_scenes} == {"out"}
    negative = data.negative_scenes[0]
    (image, scene), (negative_image, negative_scene) = SceneRenderer(PRESETS["sod-6"]).sample(7, negative["index"],
                                                                                             negatives=True)
    assert np.array_equal(image, data.images[negative["index"]]) and not negative_scene["in_view"]
    assert np.array_equal(negative_image, data.negative_images[0])
    images, in_view, next_but_one = data.seeing_split("train")
    assert len(images) == len(in_view) == len(next_but_one) and in_view.sum() == len(range(24)[data.split_slices["train"]])
    known = np.isfinite(next_but_one)
    labels = np.concatenate([data.labels[data.split_slices["train"]], np.full((~in_view).sum(), np.nan)])
    assert np.all(next_but_one[known & in_view] > labels[known & in_view] + 0.1)  # the stone after the next is further


def test_the_look_has_its_own_stream_and_the_sod4_preset_its_old_distribution():
    """The photometric look changes the picture, not the scene's geometry or label; the sod-4
    preset redraws cut stones and renders with the neutral look."""
    import dataclasses

    from atrias_perception.dataset import PRESETS, SceneRenderer
    from atrias_sim.look import Look

    with_look, plain = SceneRenderer(PRESETS["sod-5-looks"]), SceneRenderer(PRESETS["sod-5"])
    for index in range(3):
        (image, scene), (plain_image, plain_scene) = with_look.sample(11, index), plain.sample(11, index)
        assert scene["stones"] == plain_scene["stones"] and scene["label"] == plain_scene["label"]
        assert plain_scene["look"] == dataclasses.asdict(Look.neutral()) and not np.array_equal(image, plain_image)
    old = SceneRenderer(PRESETS["sod-4"])
    scenes = [old.sample(11, index)[1] for index in range(12)]
    assert all(s["visibility"] == "whole" and -0.10 <= s["camera_offset"][0] <= 0.20 for s in scenes)


def test_the_estimator_node_loads_neither_mujoco_nor_the_training_code():
    import subprocess
    import sys

    probe = ("import sys, atrias_perception.estimator_node; "
             "print([m for m in ('mujoco', 'atrias_perception.train', 'atrias_perception.dataset', 'atrias_sim') "
             "if m in sys.modules])")
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip() == "[]"


def _estimate(step_length, sigma=0.01, in_view=0.99, further=math.nan, further_sigma=math.nan, offset=0.1):
    from atrias_perception.estimator import Estimate

    valid = not in_view <= 0.5  # NaN: no seeing heads, valid as before
    return Estimate(step_length - offset, offset, step_length, sigma, 0.0, valid, "ok" if valid else "next stone out of view",
                    in_view_probability=in_view, next_but_one_camera_to_stone_m=further,
                    next_but_one_uncertainty_m=further_sigma)


def test_a_look_that_puts_the_next_stone_behind_the_toe_is_no_step():
    """fused_step (the node's and eval-mc's) refuses a step length below 5 cm, whatever gave it (here the
    previous picture's look at a stone the toe has passed), rather than leave the controller to
    clamp it to the library's shortest step; a positive one passes."""
    from atrias_perception.estimator import LookFusion, fused_step

    fusion = LookFusion()
    fusion.fuse(4, _estimate(0.6, further=0.4, further_sigma=0.02), camera_x_m=1.0)  # stone 2 at odom 1.4 m
    behind = fused_step(fusion, 5, _estimate(1.1, in_view=0.1), camera_x_m=1.6, lowest_visible_m=math.nan,
                        near_camera="off")  # toe at 1.5 m: the previous look is 10 cm behind it
    assert not behind.valid and not behind.picture_saw_next_stone and "not ahead of it" in behind.status, behind
    assert "-10.0 cm" in behind.status and "previous picture" in behind.status
    ahead = fused_step(LookFusion(), 5, _estimate(0.55), camera_x_m=1.6, lowest_visible_m=math.nan, near_camera="off")
    assert ahead.valid and ahead.step_length_m == 0.55
    # nor a stone on the stance stone: nearer the toe than half the shortest stone (seed 866 walked one
    # 0.02 cm ahead of it, clamped to the library's shortest step, and fell)
    from atrias_perception.estimator import MIN_STEP_AHEAD_M
    from atrias_sim.terrain import TerrainConfig

    assert MIN_STEP_AHEAD_M == TerrainConfig().stone_length_range[0] / 2 == 0.05
    for step_length, valid in ((0.0002, False), (0.049, False), (0.051, True)):
        step = fused_step(LookFusion(), 5, _estimate(step_length), camera_x_m=1.6, lowest_visible_m=math.nan,
                          near_camera="off")
        assert step.valid == valid and (valid or "not ahead of it by half the shortest stone, 5 cm" in step.status), step


def test_a_previous_look_behind_the_toe_is_left_out_by_the_ahead_fusion():
    """The previous picture's second look put stone 5 at odom 1.4 m, but the toe now stands at
    1.5 m: that look read the stone under the foot. The default fusion walks on it (it would put
    the stone below the picture) and so refuses the step; `..._ahead` leaves it out and walks on
    this picture's own look."""
    from atrias_perception.estimator import fused_step, make_fusion

    steps = {}
    for kind in ("looks_hidden_farther_agree", "looks_hidden_farther_agree_ahead"):
        fusion = make_fusion(kind)
        fusion.fuse(4, _estimate(0.6, further=0.4, further_sigma=0.02, in_view=math.nan), camera_x_m=1.0)
        steps[kind] = fused_step(fusion, 5, _estimate(0.55, in_view=math.nan), camera_x_m=1.6, lowest_visible_m=0.7,
                                 near_camera="off")
    stopped, ahead = steps.values()
    assert not stopped.valid and "not ahead of it" in stopped.status and "previous picture" in stopped.status
    assert ahead.valid and ahead.step_length_m == 0.55 and ahead.source == "picture"
    # nor one that puts the stone on the stance stone (2 cm ahead of the toe: the guard refuses it)
    fusion = make_fusion("looks_hidden_farther_agree_ahead")
    fusion.fuse(4, _estimate(0.6, further=0.52, further_sigma=0.02, in_view=math.nan), camera_x_m=1.0)
    on_stance = fused_step(fusion, 5, _estimate(0.55, in_view=math.nan), camera_x_m=1.6, lowest_visible_m=0.7,
                           near_camera="off")
    assert on_stance.valid and on_stance.step_length_m == 0.55 and on_stance.source == "picture"
    # a look ahead of the toe is used as before
    fusion = make_fusion("looks_hidden_farther_agree_ahead")
    fusion.fuse(4, _estimate(0.6, further=1.2, further_sigma=0.02, in_view=math.nan), camera_x_m=1.0)
    below = fusion.fuse(5, _estimate(1.3, in_view=math.nan), camera_x_m=1.6, lowest_visible_m=0.7)
    assert below.source == "previous picture" and below.step_length_m == pytest.approx(0.70)


def test_two_looks_at_a_stone_are_fused_by_their_sigmas():
    """Step k's picture sees stone k+2 from camera x = 1.0 at 1.2 m (odom 2.2 m). At step k+1 the
    toe is at 1.5 m (camera 1.6 m, offset 0.1 m): the previous look says 0.7 m."""
    from atrias_perception.estimator import LookFusion

    def after_one_look(**now):
        fusion = LookFusion()
        fusion.fuse(4, _estimate(0.6, further=1.2, further_sigma=0.02), camera_x_m=1.0)
        return fusion.fuse(5, _estimate(**now), camera_x_m=1.6)

    agreeing = after_one_look(step_length=0.72, sigma=0.01)
    assert agreeing.source == "fused with the previous picture" and agreeing.valid
    assert agreeing.step_length_m == pytest.approx((0.72 / 0.01**2 + 0.70 / 0.02**2) / (1 / 0.01**2 + 1 / 0.02**2))
    assert agreeing.uncertainty_m < 0.01
    assert agreeing.camera_to_stone_m == pytest.approx(agreeing.step_length_m - 0.1)
    # 15 cm apart: one of them read the stone after its own; the shorter look wins
    farther = after_one_look(step_length=0.85, sigma=0.01)
    assert farther.step_length_m == pytest.approx(0.70) and farther.source == "previous picture"
    nearer = after_one_look(step_length=0.55, sigma=0.01)
    assert nearer.step_length_m == 0.55 and nearer.source == "picture"
    unseen = after_one_look(step_length=1.1, in_view=0.1)  # the network reads the stone after
    assert unseen.valid and unseen.step_length_m == pytest.approx(0.70) and unseen.source == "previous picture"
    alone = LookFusion().fuse(5, _estimate(1.1, in_view=0.1), camera_x_m=1.6)  # and no earlier look
    assert not alone.valid and "out of view" in alone.status
    skipped = LookFusion()
    skipped.fuse(3, _estimate(0.6, further=1.2, further_sigma=0.02), camera_x_m=1.0)  # two steps back: not this stone
    assert skipped.fuse(5, _estimate(1.1, in_view=0.1), camera_x_m=1.6).valid is False
    # No seeing heads (in view unknown): the previous look puts the stone 0.6 m ahead of the
    # camera, but the lowest row sees only from 0.7 m on: this picture's 1.3 m is another stone.
    fusion = LookFusion()
    fusion.fuse(4, _estimate(0.6, further=1.2, further_sigma=0.02, in_view=math.nan), camera_x_m=1.0)
    below = fusion.fuse(5, _estimate(1.3, in_view=math.nan), camera_x_m=1.6, lowest_visible_m=0.7)
    assert below.source == "previous picture" and below.step_length_m == pytest.approx(0.70) and "below" in below.status
    # what tells the controller whether the picture's second look is of the stone after the target
    first_picture = LookFusion().fuse(5, _estimate(0.7), camera_x_m=1.6)  # no earlier look: the picture alone
    assert first_picture.source == "picture" and first_picture.picture_saw_next_stone
    assert agreeing.picture_saw_next_stone and nearer.picture_saw_next_stone
    assert not any(e.picture_saw_next_stone for e in (farther, unseen, below))
    # a picture its network declined (its looks spread too far): the previous look stands in, as
    # for a stone out of view; with no earlier look the estimate stays invalid
    declined = dataclasses.replace(_estimate(0.95), valid=False, declined=True, picture_saw_next_stone=False,
                                   status="declined: image and mirror read 9.0 cm apart in sigma")
    fusion = LookFusion(first_look_past_hidden=True)
    fusion.fuse(4, _estimate(0.6, further=1.2, further_sigma=0.02), camera_x_m=1.0)
    instead = fusion.fuse(5, declined, camera_x_m=1.6)
    assert instead.valid and instead.step_length_m == pytest.approx(0.70) and instead.source == "previous picture"
    assert "declined" in instead.status and 5 not in fusion.further  # nor is its look kept for the stone after
    assert not LookFusion().fuse(5, declined, camera_x_m=1.6).valid


def test_the_picture_two_steps_back_gives_its_third_look_when_the_previous_one_cannot_see():
    """Step 5's stone lies at odom 2.2. Picture 3 (camera 0.4) read it as its third stone, 1.8 m
    ahead (sigma 2 cm). Picture 4 (camera 1.0), its next stone cut, read past: its second look
    says 1.45 m (odom 2.45) with sigma 6 cm. Picture 5 (camera 1.6) sees nothing below 0.7 m. The
    two earlier looks disagree: the more certain, the third look, is the one walked on; when they
    agree they are fused; without a third look the second look is all there is."""
    from atrias_perception.estimator import LookFusion

    def step_five(third=1.8, third_sigma=0.02, second=1.45, second_sigma=0.06):
        fusion = LookFusion()
        picture_3 = _estimate(0.6, further=1.2, further_sigma=0.02, in_view=math.nan)
        picture_3.next_but_two_camera_to_stone_m, picture_3.next_but_two_uncertainty_m = third, third_sigma
        fusion.fuse(3, picture_3, camera_x_m=0.4)
        fusion.fuse(4, _estimate(0.6, further=second, further_sigma=second_sigma, in_view=math.nan), camera_x_m=1.0)
        return fusion.fuse(5, _estimate(1.3, in_view=math.nan), camera_x_m=1.6, lowest_visible_m=0.7)

    third = step_five()
    assert third.source == "previous picture" and third.step_length_m == pytest.approx(0.70)
    assert third.uncertainty_m == pytest.approx(0.02)
    agreeing = step_five(second=1.22, second_sigma=0.02)
    assert agreeing.step_length_m == pytest.approx(0.71) and agreeing.uncertainty_m == pytest.approx(0.02 / math.sqrt(2))
    without = step_five(third=math.nan, third_sigma=math.nan)
    assert without.step_length_m == pytest.approx(0.95) and without.uncertainty_m == pytest.approx(0.06)
    no_second = step_five(second_sigma=math.nan)  # a second look without a sigma is no look
    assert no_second.step_length_m == pytest.approx(0.70) and no_second.uncertainty_m == pytest.approx(0.02)
    # A picture whose next stone is hidden keeps its first look for the stone after: its looks
    # read one stone on, so its third look is not at the stone two steps on, and is dropped.
    fusion = LookFusion(first_look_past_hidden=True)
    fusion.fuse(4, _estimate(0.6, further=1.2, further_sigma=0.02, in_view=math.nan), camera_x_m=1.0)
    hidden = _estimate(1.3, sigma=0.012, further=1.9, further_sigma=0.03, in_view=math.nan)
    hidden.next_but_two_camera_to_stone_m, hidden.next_but_two_uncertainty_m = 2.5, 0.03
    fusion.fuse(5, hidden, camera_x_m=1.6, lowest_visible_m=0.7)
    assert 5 in fusion.further and 5 not in fusion.third


def test_a_first_look_that_agrees_with_the_previous_one_shows_the_stone_is_in_view():
    """The previous look puts the next stone at odom 2.2 (0.6 m ahead of camera 1.6), its near
    edge short of the lowest row's 0.60 m: below the picture, by that look alone. This picture
    reads 0.67 m, in view and within the gate of the previous look: with agreeing_look_in_view
    the two are fused; a reading of the stone after (1.3 m) is not in the gate, and the previous
    look stays."""
    from atrias_perception.estimator import LookFusion, make_fusion

    def step_five(fusion, first_look):
        fusion.fuse(4, _estimate(0.6, further=1.2, further_sigma=0.03, in_view=math.nan), camera_x_m=1.0)
        return fusion.fuse(5, _estimate(first_look + 0.1, sigma=0.012, in_view=math.nan), camera_x_m=1.6,
                           lowest_visible_m=0.60)

    assert step_five(make_fusion("looks_hidden"), 0.67).source == "previous picture"
    fused = step_five(make_fusion("looks_hidden_agree"), 0.67)
    assert fused.source == "fused with the previous picture" and 0.70 < fused.step_length_m < 0.77
    assert fused.uncertainty_m < 0.012
    past = step_five(LookFusion(first_look_past_hidden=True, agreeing_look_in_view=True), 1.3)
    assert past.source == "previous picture" and past.step_length_m == pytest.approx(0.70)
    # a first look that agrees but itself lies at the picture's edge does not show the stone whole
    assert step_five(make_fusion("looks_hidden_farther_agree"), 0.64).source == "previous picture"


def test_a_picture_whose_next_stone_is_hidden_keeps_its_first_look_for_the_stone_after():
    """As above: picture 5 (camera 1.6) cannot see the stone at 2.2 and reads 1.2 m ahead of the
    camera (odom 2.8): the stone after the hidden one. Step 6 stands on 2.2 (camera 2.3), where
    that look says 0.6 m; the second look of picture 5 (the stone after 2.8) is not used."""
    from atrias_perception.estimator import LookFusion, make_fusion

    def step_six(fusion, further=3.4, picture_5_first_look=1.3, picture_5_sigma=0.015, picture_6=0.9):
        fusion.fuse(4, _estimate(0.6, further=1.2, further_sigma=0.02, in_view=math.nan), camera_x_m=1.0)
        fusion.fuse(5, _estimate(picture_5_first_look, sigma=picture_5_sigma, in_view=math.nan, further=further - 1.6,
                                 further_sigma=0.03), camera_x_m=1.6, lowest_visible_m=0.7)
        return fusion.fuse(6, _estimate(picture_6, sigma=0.01, in_view=math.nan), camera_x_m=2.3)

    kept = step_six(make_fusion("looks_hidden"))
    assert kept.source == "previous picture" and kept.step_length_m == pytest.approx(0.60)
    assert kept.uncertainty_m == pytest.approx(0.015)
    agreeing = step_six(LookFusion(first_look_past_hidden=True), picture_6=0.61)
    assert agreeing.source == "fused with the previous picture" and 0.60 < agreeing.step_length_m < 0.61
    # by default the second look (the stone at 3.4, 1.1 m from the toe) is the previous look: 0.9 is nearer
    assert step_six(LookFusion()).source == "picture"
    # an uncertain first look read a stone cut by the picture's edge
    assert step_six(LookFusion(first_look_past_hidden=True), picture_5_sigma=0.05).source == "picture"
    # a picture that reads farther than the previous look's next stone (one cut by its edge): by
    # default its second look is kept, with first_look_past_farther its first
    def after_a_farther_reading(fusion):
        fusion.fuse(4, _estimate(0.6, further=1.2, further_sigma=0.02, in_view=math.nan), camera_x_m=1.0)
        farther = fusion.fuse(5, _estimate(1.0, sigma=0.015, in_view=math.nan, further=1.8, further_sigma=0.03),
                              camera_x_m=1.6, lowest_visible_m=0.3)
        assert farther.source == "previous picture" and farther.step_length_m == pytest.approx(0.70)
        return fusion.fuse(6, _estimate(0.31, sigma=0.01, in_view=math.nan), camera_x_m=2.3)

    assert after_a_farther_reading(make_fusion("looks_hidden_farther")).source == "fused with the previous picture"
    assert after_a_farther_reading(make_fusion("looks_hidden")).source == "picture"  # its second look, 1.2 m: longer
    # a first look less than a step past the hidden stone is no look at the stone after it
    assert step_six(LookFusion(first_look_past_hidden=True), picture_5_first_look=0.65).source == "picture"


def test_the_stone_map_steps_onto_a_hidden_stone_an_earlier_picture_saw():
    """Stones at odom 1.0 (the toe's), 1.5, 2.0, 2.35. Standing on 1.0 (camera 1.1), the picture
    sees 1.5 and 2.0. A short step later, standing on 1.5 with the camera 0.2 m ahead, the next
    stone (2.0) is below the picture: it reads 2.35 and beyond. The map still steps onto 2.0."""
    from atrias_perception.estimator import StoneMap, make_fusion

    stones = StoneMap()
    first = stones.fuse(0, _estimate(0.51, sigma=0.01, further=0.9, further_sigma=0.02), camera_x_m=1.1)
    assert first.step_length_m == pytest.approx(0.51) and first.source == "stone map (1 look)"
    assert not first.picture_saw_next_stone  # the map's stone, not the picture's own look, is walked on
    hidden = stones.fuse(1, _estimate(0.85, sigma=0.01, further=1.3, further_sigma=0.03, offset=0.2),
                         camera_x_m=1.7)
    assert hidden.step_length_m == pytest.approx(0.50) and hidden.uncertainty_m == pytest.approx(0.02)
    # the picture's own look (2.35) and the one after (3.0) are two more stones, kept for later
    assert [round(x, 3) for x, _, _ in stones.stones] == [2.0, 2.35, 3.0]
    # Two looks at one stone are fused by their sigmas; the stance stone leaves the map.
    seen_twice = StoneMap()
    seen_twice.fuse(0, _estimate(0.6, sigma=0.02, further=1.2, further_sigma=0.02), camera_x_m=1.0)
    both = seen_twice.fuse(1, _estimate(0.72, sigma=0.01), camera_x_m=1.6)  # toe 1.5: 2.22 against 2.2
    assert both.step_length_m == pytest.approx((0.72 / 0.01**2 + 0.70 / 0.02**2) / (1 / 0.01**2 + 1 / 0.02**2))
    assert both.source == "stone map (2 looks)" and both.uncertainty_m < 0.01
    # A look the network calls uncertain (6 cm) founds no stone beyond a mapped one, but may be
    # the only one there is; a stone nearer the toe than the shortest gait (0.20 m) is no target.
    doubtful = StoneMap()
    doubtful.fuse(0, _estimate(0.5, sigma=0.06, further=1.2, further_sigma=0.06), camera_x_m=1.0)
    assert [round(x, 3) for x, _, _ in doubtful.stones] == [1.4]
    near = StoneMap()
    near.fuse(0, _estimate(0.5, sigma=0.01, further=0.58, further_sigma=0.01), camera_x_m=1.0)  # 1.4 and 1.58
    assert near.fuse(1, _estimate(0.45, sigma=0.01), camera_x_m=1.5).step_length_m == pytest.approx(0.45)  # toe 1.4
    # A retake of a picture replaces its looks (the sigma does not shrink by counting one twice);
    # its own look nearer the toe than 0.20 m is no target either.
    retaken = StoneMap()
    once = retaken.fuse(0, _estimate(0.5, sigma=0.02), camera_x_m=1.0)
    again = retaken.fuse(0, _estimate(0.5, sigma=0.02), camera_x_m=1.0)
    assert again.uncertainty_m == once.uncertainty_m == pytest.approx(0.02) and again.source == "stone map (1 look)"
    assert StoneMap().fuse(0, _estimate(0.15, sigma=0.01), camera_x_m=1.0).valid  # the picture alone, as it came
    as_it_came = StoneMap().fuse(0, _estimate(0.15, sigma=0.01), camera_x_m=1.0)
    assert as_it_came.source == "picture" and as_it_came.picture_saw_next_stone
    # An invalid picture still walks onto a stone an earlier picture mapped.
    blind_now = StoneMap()
    blind_now.fuse(0, _estimate(0.5, sigma=0.01, further=1.0, further_sigma=0.02), camera_x_m=1.0)
    mapped = blind_now.fuse(1, _estimate(1.1, in_view=0.1), camera_x_m=1.6)  # toe 1.5; the stone at 2.0
    assert mapped.valid and mapped.step_length_m == pytest.approx(0.5) and "the stone map's look" in mapped.status
    # No look at all (an invalid picture, nothing mapped): the estimate as it came, still invalid.
    blind = StoneMap().fuse(0, _estimate(1.1, in_view=0.1), camera_x_m=1.6)
    assert not blind.valid
    assert make_fusion("none") is None and isinstance(make_fusion("map"), StoneMap)
    with pytest.raises(ValueError, match="fusion must be one of"):
        make_fusion("kalman")


def test_the_lowest_visible_point_follows_the_camera_mount():
    """At the 0.6 m orbit's start the camera is ~1.14 m above the stones, the lowest row looks
    80 deg below the horizon (50 deg pitch + half the 60 deg field of view): ~0.20 m ahead."""
    from atrias_control.gaits.library import GaitLibrary
    from atrias_description.model import default_model
    from atrias_interfaces.joints import JOINT_NAMES
    from atrias_perception.estimator import lowest_visible_ahead

    model = default_model()
    q7 = np.asarray(model.lift(*GaitLibrary.load().start_state(0.6, 0.6))[0]).ravel()
    height = model.camera_position(q7)[1]
    assert lowest_visible_ahead(model, JOINT_NAMES, list(q7)) == pytest.approx(
        height / math.tan(math.radians(80) - q7[2]), rel=1e-6)
    assert math.isnan(lowest_visible_ahead(model, JOINT_NAMES[:-1], list(q7[:-1])))


def test_the_camera_offset_is_taken_to_the_leading_toe_on_either_stance():
    """A picture is taken at an impact, the stance toe leading, on the left or the right leg; the
    joint state does not say which. The offset is to the leading toe either way, in any order."""
    from atrias_control.gaits.library import GaitLibrary
    from atrias_description.model import default_model
    from atrias_interfaces.joints import JOINT_NAMES, floating_order
    from atrias_perception.estimator import camera_offset_at_impact

    model = default_model()
    q7 = np.asarray(model.lift(*GaitLibrary.load().start_state(0.6, 0.6))[0]).ravel()  # stance leg first
    expected = float(model.camera_offset(q7)[0])
    trailing = float(model.camera_offset(q7[[0, 1, 2, 5, 6, 3, 4]])[0])  # the swing toe taken for the stance one
    assert trailing > expected + 0.3  # about a step length apart: the mistake a wrong stance would make
    for stance in ("left", "right"):
        by_joint = dict(zip(floating_order(stance), q7))  # this leg's motors hold the stance joints
        positions = [by_joint[name] for name in JOINT_NAMES]
        assert camera_offset_at_impact(model, JOINT_NAMES, positions) == pytest.approx(expected, abs=1e-12), stance
        assert camera_offset_at_impact(model, JOINT_NAMES[::-1], positions[::-1]) == pytest.approx(expected, abs=1e-12)
    assert math.isnan(camera_offset_at_impact(model, JOINT_NAMES[:-1], positions[:-1]))


def test_a_next_stone_is_whole_cut_or_out_of_view():
    from atrias_perception.dataset import PRESETS, SceneRenderer

    renderer = SceneRenderer()
    scene = renderer.draw(np.random.default_rng(1))
    camera_x = scene["camera"][0]
    nxt = scene["stones"][2]
    nxt["length"] = 0.15
    seen = []
    for ahead in np.arange(-0.3, 0.5, 0.005):  # the stone slides out from under the camera
        nxt["x"] = camera_x + ahead
        renderer.apply(scene)
        if not seen or seen[-1] != renderer.visibility(scene):
            seen.append(renderer.visibility(scene))
    assert seen == ["out", "cut", "whole"]
    assert PRESETS["sod-5"].keep_cut and not PRESETS["sod-4"].keep_cut  # sod-4 redrew cut stones


def test_the_wide_walk_preset_labels_each_picture_with_its_first_wholly_visible_stone():
    """sod-4-walk-wide keeps scenes whose next stone is cut or below the picture, labelled with
    the stone after it: what a walk's picture reads there."""
    from atrias_perception.dataset import PRESETS, SceneRenderer

    renderer = SceneRenderer(PRESETS["sod-4-walk-wide"])
    kinds = set()
    for index in range(40):
        _, scene = renderer.sample(11, index)
        renderer.apply(scene)
        whole = scene["label_stone"]
        assert scene["label"] == pytest.approx(scene["stones"][whole]["x"] - scene["camera"][0])
        assert renderer.visibility(scene, whole) == "whole"
        assert all(renderer.visibility(scene, i) != "whole" for i in range(2, whole))
        assert (whole == 2) == (scene["visibility"] == "whole")
        kinds.add(scene["visibility"])
    assert kinds >= {"whole", "cut"}  # both kinds, at camera offsets to 0.30 m

def test_the_snow_slice_draws_the_walk_presets_scenes_on_snow_alone():
    """sod-4-walk-snow is sod-4-walk with one background: the same geometry draws, snow under
    every one (the textures after it are drawn otherwise), and a background no pool holds is
    refused by name."""
    import dataclasses

    from atrias_perception.dataset import PRESETS, DatasetError, SceneRenderer

    snow, walk = SceneRenderer(PRESETS["sod-4-walk-snow"]), SceneRenderer(PRESETS["sod-4-walk"])
    names = [entry["name"] for entry in walk.textures.background]
    for index in range(20):
        rng_seed = [5, index]
        drawn, plain = snow.draw(np.random.default_rng(rng_seed)), walk.draw(np.random.default_rng(rng_seed))
        assert names[drawn["background"]] == "snow"
        geometry = ("stones", "camera", "label", "step_length", "pitch_jitter")  # drawn before the textures
        assert {k: drawn[k] for k in geometry} == {k: plain[k] for k in geometry}
    with pytest.raises(DatasetError, match="moon_dust"):
        SceneRenderer(dataclasses.replace(PRESETS["sod-4-walk"], backgrounds=("moon_dust",)))


def test_dataset_loader_detects_a_truncated_shard(small_dataset, tmp_path):
    import shutil

    from atrias_perception.dataset import DatasetError, SODataset

    copy = tmp_path / "copy"
    shutil.copytree(small_dataset, copy)
    shard = copy / "shard_0001.npy"
    shard.write_bytes(shard.read_bytes()[:-5000])
    with pytest.raises(DatasetError, match="truncated"):
        SODataset(copy)


# Mean |error| bound on 32 freshly rendered scenes, per shipped model (the full test-set numbers
# come from `make eval-cnn`); each bound is ~1.5x what the model measured, so a regression or a
# wrong file fails, and a constant guess (~20 cm) is far outside.
SHIPPED = {"coord_walk_more_cnn_112x75": 0.013, "coord_walk_hard2_cnn_112x75": 0.013, "coord_walk_hard_cnn_112x75": 0.013,
           "coord_walk_cnn_112x75": 0.013,
           "coord_cnn_112x75": 0.013, "paper_cnn_112x75": 0.055,  # 0.84 / 3.6 cm
           "coord_pitch_mix_cnn_112x75": 0.017,  # renderer-robust, on sod-6's random looks: 1.04 cm
           "coord_pitch_hard_cnn_112x75": 0.014,  # the renderer-robust one before: 0.89 cm here
           "coord_pitch_more_cnn_112x75": 0.008,  # the renderer-robust one before: 0.50 cm here
           "coord_pitch_more2_cnn_112x75": 0.007,  # the renderer-robust one before: 0.46 cm here
           "coord_pitch_more3_cnn_112x75": 0.007,  # shipped in session 29 until coord_pitch_more4: 0.48 cm here
           "coord_pitch_more4_cnn_112x75": 0.007,  # shipped in session 29 until coord_pitch_more5: 0.44 cm here
           "coord_pitch_more5_cnn_112x75": 0.007,  # the shipped renderer-robust one: 0.42 cm here
           "paper_sod4_cnn_223x149": 0.06,  # the paper's network at full size: 3.99 cm here
           "paper_cnn_223x149": 0.13}  # the same on sod-6, epoch 1 (the paper's rule): 9.7 cm here, a constant 15.5


def renderer_for(metadata: dict):
    """Scenes of the distribution a model was trained on (sod-3's images are sod-4's positives)."""
    from atrias_perception.dataset import PRESETS, SceneRenderer

    version = metadata["dataset_version"]
    return SceneRenderer(PRESETS[metadata.get("dataset_preset") or ("sod-4" if version in ("sod-3", "sod-4") else version)])


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_weights_are_accurate_on_freshly_rendered_images(name):
    """The committed models on 32 scenes rendered now (seed not used for training)."""
    from atrias_perception.dataset import camera_pitch
    from atrias_perception.estimator import WEIGHTS_DIR, StepLengthEstimator

    estimator = StepLengthEstimator(WEIGHTS_DIR / f"{name}.pt", decline=False)  # accuracy on every picture
    assert estimator.metadata["dataset_version"].startswith("sod-")
    renderer = renderer_for(estimator.metadata)
    truth, predicted, sigma = [], [], []
    for index in range(32):
        image, scene = renderer.sample(seed=4242, index=index)
        if scene["visibility"] != "whole":  # sod-6 keeps cut next stones; the networks learn whole ones
            continue
        estimate = estimator.estimate(image, scene["camera_offset"][0], scene["camera_offset"][2], camera_pitch(scene))
        assert estimate.valid
        assert estimate.step_length_m == pytest.approx(estimate.camera_to_stone_m + scene["camera_offset"][0])
        truth.append(scene["label"])
        predicted.append(estimate.camera_to_stone_m)
        sigma.append(estimate.uncertainty_m)
    truth, predicted = np.array(truth), np.array(predicted)
    model_error = np.mean(np.abs(predicted - truth))
    assert model_error < SHIPPED[name], (model_error, np.mean(np.abs(truth - truth.mean())))
    assert np.all(np.isfinite(sigma)) and np.all(np.array(sigma) > 0)


def test_a_network_reads_in_float32_unless_bfloat16_is_asked_for():
    """bfloat16 autocast changes the reading (hosts with native bf16 would walk other walks): the
    estimator, evaluation and the Monte Carlo loop read in float32 on every host."""
    from atrias_perception.estimator import WEIGHTS_DIR, StepLengthEstimator
    from atrias_perception.inference import predict

    estimator = StepLengthEstimator(WEIGHTS_DIR / "coord_walk_more_cnn_112x75.pt")
    assert estimator.bf16 is False
    images = np.random.default_rng(3).integers(0, 256, (4, *estimator.model.input_shape[1:], 3), dtype=np.uint8)
    with torch.no_grad():
        exact = estimator.model(torch.from_numpy(images).permute(0, 3, 1, 2).float().div(255.0))[:, 0].numpy() / 100.0
    np.testing.assert_allclose(predict(estimator.model, images)[0], exact, rtol=0, atol=1e-6)
    lowered = predict(estimator.model, images, bf16=True)[0]  # what autocast gives: another reading
    assert np.all(np.isfinite(lowered)) and not np.array_equal(lowered, exact)


def test_photometric_jitter_changes_lighting_not_geometry():
    import torch

    from atrias_perception.dataset import SceneRenderer
    from atrias_perception.train import photometric_jitter, to_tensor

    image, _ = SceneRenderer().sample(seed=4242, index=0)
    batch = to_tensor(np.stack([image, image]))
    assert torch.equal(photometric_jitter(batch.clone(), 0.0, np.random.default_rng(0)), batch)
    jittered = photometric_jitter(batch.clone(), 0.2, np.random.default_rng(0))
    again = photometric_jitter(batch.clone(), 0.2, np.random.default_rng(0))
    assert torch.equal(jittered, again) and jittered.shape == batch.shape
    assert jittered.min() >= 0 and jittered.max() <= 1
    assert not torch.equal(jittered[0], jittered[1])  # drawn per image
    # lighting only: the image's edges stay where they were (pixelwise correlation with the original)
    for k in range(2):
        a, b = batch[k].mean(0).flatten(), jittered[k].mean(0).flatten()
        assert torch.corrcoef(torch.stack([a, b]))[0, 1] > 0.95


def test_batchnorm_recalibration_uses_the_whole_set_and_forgets_the_old_statistics():
    import torch

    from atrias_perception.network import CoordStepLengthCNN
    from atrias_perception.train import recalibrate_batchnorm, to_tensor

    torch.manual_seed(0)
    model = CoordStepLengthCNN(in_height=112, in_width=75)
    images = np.random.default_rng(0).integers(0, 256, (64, 112, 75, 3), dtype=np.uint8)
    first_norm = model.features[1]
    with torch.no_grad():
        first_norm.running_mean.fill_(5.0)
        x = to_tensor(images)
        conv_out = model.features[0](torch.cat([x, model.coords.expand(len(x), -1, -1, -1)], 1))
    recalibrate_batchnorm(model, images, flip=False, seed=0, batch_size=32)
    assert torch.allclose(first_norm.running_mean, conv_out.mean(dim=(0, 2, 3)), atol=1e-5)
    assert first_norm.momentum == 0.1 and not model.training
    state = {k: v.clone() for k, v in model.state_dict().items()}
    with torch.no_grad():
        first_norm.running_var.fill_(3.0)
    recalibrate_batchnorm(model, images, flip=False, seed=0, batch_size=32)
    assert all(torch.equal(state[k], v) for k, v in model.state_dict().items())


def test_training_checkpoints_resumes_and_starts_from_an_earlier_run(small_dataset, tmp_path):
    import json

    import torch

    from atrias_perception.train import TrainConfig, train

    def config(**changes):
        return TrainConfig(**{**dict(architecture="coord", epochs=1, batch_size=8, lr=1e-3, loss="mse+nll",
                                     downsample=2, flip=True, schedule="cosine", select_on="mean_cm", threads=1),
                              **changes})

    first = tmp_path / "stage1"
    train(small_dataset, first, config(), {}, resume=False)
    train(small_dataset, first, config(epochs=2), {}, resume=True)
    log = [json.loads(line) for line in (first / "train_log.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in log] == [1, 2]  # resumed at epoch 2, not restarted
    assert (first / "checkpoint_epoch_002.pt").exists()
    # a finished run resumed with BatchNorm recalibration trains nothing more and exports that
    from atrias_perception.estimator import load_weights

    train(small_dataset, first, config(epochs=2, bn_recalibrate=True), {}, resume=True, weights_out=tmp_path / "w.pt")
    assert len((first / "train_log.jsonl").read_text().splitlines()) == 2
    _, metadata = load_weights(tmp_path / "w.pt")
    assert metadata["best"]["bn_recalibrated"] and "val_mean_cm_before_bn_recalibration" in metadata["best"]
    # a second stage at lr 0 must keep the first stage's weights exactly (BatchNorm statistics aside)
    second = tmp_path / "stage2"
    train(small_dataset, second, config(lr=0.0, init_from=str(first / "best_model.pt")), {}, resume=False)
    before = torch.load(first / "best_model.pt", weights_only=True)
    after = torch.load(second / "best_model.pt", weights_only=True)
    weights = [k for k in before if k.endswith("weight")]
    assert weights and all(torch.equal(before[k], after[k]) for k in weights)
    # a second look started from the next-stone network is shifted by the mean step to the stone
    # after; one started from a second look is not shifted again
    shifted, kept = tmp_path / "second_look", tmp_path / "second_look_again"
    train(small_dataset, shifted, config(lr=0.0, target="next_but_one", init_from=str(first / "best_model.pt")), {},
          resume=False)
    train(small_dataset, kept, config(lr=0.0, target="next_but_one", init_from=str(shifted / "best_model.pt"),
                                      init_target="next_but_one"), {}, resume=False)
    bias = {run: torch.load(run / "best_model.pt", weights_only=True)["output.bias"][0].item() for run in (first, shifted, kept)}
    assert bias[shifted] > bias[first] + 20  # cm: the stone after is a step (>= 0.15 m) farther
    assert bias[kept] == bias[shifted]


def _six_training_pictures_as_a_folder(dataset_dir, tmp_path):
    """The dataset, its training labels and a picture folder (image_folder's format, forward and
    up beside each) of its first six training pictures."""
    from atrias_perception import image_folder
    from atrias_perception.dataset import SODataset

    data = SODataset(dataset_dir)
    images, labels = data.split("train")
    poses = data.poses("train")
    rows = [{"file": f"p/{i}.png", "camera_to_stone_m": float(labels[i]), "camera_forward_m": float(poses[i, 0]),
             "camera_up_m": float(poses[i, 1])} for i in range(6)]
    folder = tmp_path / "extra"
    image_folder.write(folder, rows, list(images[:6]))
    return data, labels, folder


def test_training_mixes_in_a_folder_of_pictures_and_validates_each_source_apart(small_dataset, tmp_path):
    """The Blender slice's way into training (coord_mix): a picture folder added to the training
    set `extra_repeat` times, its last `extra_val` pictures validating beside the dataset's."""
    import json

    from atrias_perception.train import TrainConfig, load_training_data, train

    data, labels, folder = _six_training_pictures_as_a_folder(small_dataset, tmp_path)
    config = TrainConfig(architecture="coord", epochs=1, batch_size=8, lr=1e-3, loss="mse+nll", downsample=2,
                         schedule="cosine", select_on="mean_cm", threads=1, visibility="whole",
                         extra_folders=(str(folder),), extra_repeat=2, extra_val=2)
    whole = sum(sc["visibility"] == "whole" for sc in data.scenes[data.split_slices["train"]])
    training = load_training_data(data, config, None)
    assert len(training.train_x) == whole + 2 * 4 and training.extra_val_from == len(training.val_x) - 2
    assert np.allclose(training.val_y[-2:], labels[4:6], atol=1e-6)
    train(small_dataset, tmp_path / "run", config, {}, resume=False)
    record = json.loads((tmp_path / "run" / "train_log.jsonl").read_text().splitlines()[-1])
    assert {"val_dataset_mean_cm", "val_extra_mean_cm"} <= set(record)
    with pytest.raises(ValueError, match="fewer than extra_val"):
        load_training_data(data, TrainConfig(**{**config.__dict__, "extra_val": 6}), None)


def test_a_dataset_slice_joins_training_once_beside_a_folder_repeated_with_the_stones_its_visibility_keeps(
        small_dataset, tmp_path):
    """coord_pitch_more's mix: a MuJoCo slice (a dataset of shards) once per epoch, of its
    positives the run's visibility keeps (whole ones; whole and cut for coord_pitch_more8), beside a
    picture folder shown twice."""
    from atrias_perception.dataset import SODataset
    from atrias_perception.train import TrainConfig, load_training_data

    data, labels, folder = _six_training_pictures_as_a_folder(small_dataset, tmp_path)
    config = TrainConfig(architecture="coord", downsample=2, visibility="whole", extra_val=2,
                         extra_folders=(str(small_dataset), str(folder)), extra_repeat=(1, 2))

    def whole(split):
        return sum(sc["visibility"] == "whole" for sc in data.scenes[data.split_slices[split]])

    cut = sum(sc["visibility"] == "cut" for sc in data.scenes[data.split_slices["train"]])
    assert cut > 0  # else the visibility filter would go untested
    training = load_training_data(data, config, None)
    assert len(training.train_x) == 2 * whole("train") + 2 * 4
    assert len(training.val_x) == 2 * whole("val") + 2
    with_cut = load_training_data(data, TrainConfig(**{**config.__dict__, "visibility": "whole_or_cut"}), None)
    assert len(with_cut.train_x) == 2 * (whole("train") + cut) + 2 * 4
    # the cut flags (TrainConfig.cut_huber_cm): the slice's cut ones, as many as the dataset's, none of the folder's
    assert with_cut.train_cut.sum() == 2 * cut and not with_cut.train_cut[-2 * 4:].any()
    # the slice loads downsampled shard by shard: the same pictures as the full-size ones resized
    from atrias_perception.inference import downsample_images
    assert np.array_equal(SODataset(small_dataset, downsample=2).images, downsample_images(data.images, 2))
    for bad in ((1,), (1, 0), (1, 2.5)):
        with pytest.raises(ValueError, match="extra_repeat"):
            load_training_data(data, TrainConfig(**{**config.__dict__, "extra_repeat": bad}), None)


def test_a_network_that_reads_the_pitch_trains_on_a_folder_with_it_and_names_the_column_it_lacks(
        small_dataset, tmp_path):
    from atrias_perception import image_folder
    from atrias_perception.dataset import SODataset
    from atrias_perception.evaluate import score_image_folder
    from atrias_perception.train import TrainConfig, load_training_data, train

    data = SODataset(small_dataset)
    images, labels = data.split("train")
    poses = data.poses("train")
    rows = [{"file": f"p/{i}.png", "camera_to_stone_m": float(labels[i]), "camera_forward_m": float(poses[i, 0]),
             "camera_up_m": float(poses[i, 1]), "camera_pitch_rad": float(poses[i, 2])} for i in range(6)]
    folder = tmp_path / "extra"
    image_folder.write(folder, rows, list(images[:6]))
    (folder / "index.json").write_text("{}")  # blender_dataset writes one beside labels.csv: still a picture folder
    config = TrainConfig(architecture="coord", pose_inputs=3, epochs=1, batch_size=8, lr=1e-3, loss="mse+nll",
                         downsample=2, schedule="cosine", select_on="mean_cm", threads=1, visibility="whole",
                         extra_folders=(str(folder),), extra_repeat=1, extra_val=2)
    training = load_training_data(data, config, None)
    assert training.train_pose.shape[1] == 3 and np.allclose(training.val_pose[-2:], poses[4:6], atol=1e-6)
    train(small_dataset, tmp_path / "run", config, {}, resume=False, weights_out=tmp_path / "pitch.pt")
    assert score_image_folder(folder, tmp_path / "pitch.pt")["n"] == 6
    image_folder.write(folder, [{k: v for k, v in row.items() if k != "camera_pitch_rad"} for row in rows])
    with pytest.raises(image_folder.ImageFolderError, match="camera_pitch_rad"):
        score_image_folder(folder, tmp_path / "pitch.pt")
    with pytest.raises(image_folder.ImageFolderError, match="camera_pitch_rad"):
        load_training_data(data, config, None)
    image_folder.load(folder, pose_inputs=2)  # a network of two pose inputs needs no pitch


def test_the_pose_study_bins_a_networks_error_by_what_the_scene_knows(small_dataset, tmp_path, capsys):
    from atrias_perception import pose_study
    from atrias_perception.dataset import SODataset
    from atrias_perception.inference import MIX_WEIGHTS

    data = SODataset(small_dataset)
    result = pose_study.study(data, MIX_WEIGHTS)
    whole = sum(sc["visibility"] == "whole" for sc in data.scenes[data.split_slices["test"]])
    assert result["n"] == whole and set(result["by"]) >= {"pitch_jitter_deg", "camera_to_stone_m"}
    pitch = result["by"]["pitch_jitter_deg"]
    assert len(pitch["bins"]) == 5 and -1 <= pitch["correlation"] <= 1
    assert pitch["mean_cm_without_the_line"] <= result["mean_cm"] + 1e-9  # a fitted line never adds error
    tail = result["tail"]
    assert 0 <= tail["share_of_mean"] <= 1 and 0 <= tail["n"] <= result["n"]
    if tail["mean_cm_of_the_rest"] is not None:
        assert tail["mean_cm_of_the_rest"] <= result["mean_cm"] + 1e-9 and tail["mean_cm_of_the_rest"] <= 5.0
    assert pose_study.main(["--data", str(tmp_path / "none")]) == 2
    assert "make dataset" in capsys.readouterr().err


def test_a_second_dataset_joins_training_downsampled_with_its_own_validation(small_dataset):
    """coord_walk_more's way to more pictures: a dataset folder (index.json) as an extra folder adds
    its train split at the run's resolution and validates on its val split."""
    from atrias_perception.dataset import SODataset
    from atrias_perception.inference import downsample_images
    from atrias_perception.train import TrainConfig, load_training_data

    data = SODataset(small_dataset)
    base = dict(architecture="coord", epochs=1, batch_size=8, downsample=2, threads=1)
    plain = load_training_data(data, TrainConfig(**base), None)
    both = load_training_data(data, TrainConfig(**base, extra_folders=(str(small_dataset),)), None)
    n, images = len(plain.train_x), data.split("train")[0]
    assert both.train_x.shape[1:] == plain.train_x.shape[1:] == downsample_images(images[:1], 2).shape[1:]
    assert len(both.train_x) == 2 * n and np.array_equal(both.train_x[n:], plain.train_x)
    assert np.array_equal(both.train_y[n:], plain.train_y) and np.array_equal(both.train_pose[n:], plain.train_pose)
    assert both.extra_val_from == len(plain.val_x) and np.array_equal(both.val_x[len(plain.val_x):], plain.val_x)


def test_the_tail_counts_errors_beyond_half_the_next_stone(small_dataset, capsys):
    """make eval-tail: the next stone's length is the one a step ahead of the toe, and an error counts
    as beyond half the stone where a foot put down there would miss its top."""
    from atrias_perception.dataset import SODataset
    from atrias_perception.estimator import WALK_WEIGHTS
    from atrias_perception.evaluate import main, next_stone_lengths, tail_table, test_scenes

    data = SODataset(small_dataset)
    scenes = test_scenes(data, small_dataset)
    lengths = next_stone_lengths(scenes)
    for scene, length in zip(scenes, lengths):
        ahead = [stone for stone in scene["stones"] if abs(stone["x"] - scene["stance_x"] - scene["step_length"]) < 1e-9]
        assert len(ahead) == 1 and ahead[0]["length"] == length
    true, stone = np.array([0.5, 0.5, 0.5, 0.5]), np.array([0.10, 0.10, 0.20, 0.11])
    row = tail_table(true + np.array([0.049, -0.051, 0.06, 0.056]), true, stone)
    assert (row["beyond_half_stone"], row["beyond_half_stone_short_stones"], row["above_5cm"]) == (2, 2, 3)
    assert row["beyond_half_stone_rate"] == 0.5 and abs(row["max_cm"] - 6.0) < 1e-9
    assert main(["--tail-only", "--data", str(small_dataset), "--weights", str(WALK_WEIGHTS), "--baseline"]) == 0
    tables = json.loads(capsys.readouterr().out.splitlines()[-1])["tail"][str(small_dataset)]
    assert tables[WALK_WEIGHTS.stem]["n"] == sum(sc.get("visibility", "whole") == "whole" for sc in scenes)
    assert main(["--tail-only", "--data", str(small_dataset / "absent")]) == 2
    assert "absent" in capsys.readouterr().err


def test_the_second_look_is_scored_by_where_the_next_stone_lies(small_dataset, capsys):
    """make eval-second-look: every test picture with the stone after the next wholly in view is
    counted once, under whole, cut or out for its next stone, with its own error; a missing file
    is refused."""
    from atrias_perception.dataset import SODataset
    from atrias_perception.estimator import SECOND_LOOK_WEIGHTS
    from atrias_perception.evaluate import main, second_look_tables
    from atrias_perception.inference import downsample_images, predict

    data = SODataset(small_dataset)
    test = data.split_slices["test"]
    kept = [i for i, sc in enumerate(data.scenes[test]) if sc.get("next_but_one_in_view")]
    assert len(kept) >= 3
    # the fixture's kept test pictures all show their next stone whole: mark two otherwise
    data.scenes[test.start + kept[0]]["visibility"], data.scenes[test.start + kept[1]]["visibility"] = "cut", "out"
    row = second_look_tables(data, [SECOND_LOOK_WEIGHTS])[SECOND_LOOK_WEIGHTS.stem]
    assert row["n"] == len(kept) == sum(cell["n"] for cell in row["by_next_stone"].values())
    assert {where: cell["n"] for where, cell in row["by_next_stone"].items()} == {"whole": len(kept) - 2, "cut": 1, "out": 1}
    model, meta = load_weights(SECOND_LOOK_WEIGHTS)
    images, labels = data.next_but_one_split("test")
    pred, _ = predict(model, downsample_images(images, int(meta.get("downsample", 1))), mirror_average=True)
    for where, rank in (("cut", 0), ("out", 1)):  # each cell holds its own picture's error
        assert abs(row["by_next_stone"][where]["mean_cm"] - abs(pred[rank] - labels[rank]) * 100) < 1e-3
    assert main(["--second-look-only", "--data", str(small_dataset), "--second-looks", str(SECOND_LOOK_WEIGHTS)]) == 0
    out = json.loads(capsys.readouterr().out.splitlines()[-1])[str(small_dataset)]["second_look"][SECOND_LOOK_WEIGHTS.stem]
    assert out["n"] == len(kept)
    assert main(["--second-look-only", "--data", str(small_dataset), "--second-looks", str(small_dataset / "none.pt")]) == 2
    assert "none.pt" in capsys.readouterr().err


def test_a_later_stone_trains_on_the_pictures_whose_next_stone_it_allows(small_dataset):
    """TrainConfig.visibility for a second look: of the pictures with the stone after the next
    wholly in view, those whose next stone is whole or cut (their labels and poses, train and
    val); an unknown value is refused."""
    from atrias_perception.dataset import SODataset
    from atrias_perception.train import TrainConfig, load_training_data

    data = SODataset(small_dataset)
    train = data.split_slices["train"]
    kept = [i for i, sc in enumerate(data.scenes[train]) if sc.get("next_but_one_in_view")]
    data.scenes[train.start + kept[0]]["visibility"] = "out"  # sod-6 keeps whole and cut ones only
    base = dict(architecture="coord", epochs=1, batch_size=8, downsample=1, threads=1, target="next_but_one")
    poses, counts = data.poses("train"), {}
    for visibility, allowed in (("all", ("whole", "cut", "out")), ("whole", ("whole",)), ("whole_or_cut", ("whole", "cut"))):
        training = load_training_data(data, TrainConfig(**base, visibility=visibility), None)
        chosen = [i for i in kept if data.scenes[train.start + i].get("visibility", "whole") in allowed]
        assert len(training.train_y) == len(chosen)
        counts[visibility] = len(chosen)
        assert np.allclose(training.train_y, [data.scenes[train.start + i]["next_but_one_label"] for i in chosen])
        assert np.allclose(training.train_pose, poses[chosen])
        val = [sc for sc in data.scenes[data.split_slices["val"]]
               if sc.get("next_but_one_in_view") and sc.get("visibility", "whole") in allowed]
        assert len(training.val_y) == len(val)
    assert counts["all"] == counts["whole_or_cut"] + 1 >= counts["whole"] + 1
    with pytest.raises(ValueError, match="visibility"):
        load_training_data(data, TrainConfig(**base, visibility="hidden"), None)


def test_nearly_cut_stones_train_and_deeply_cut_ones_do_not(small_dataset):
    """TrainConfig.visibility "whole_or_nearly_cut": the whole next stones, and the cut ones whose
    near edge lies at most BOUNDARY_ZONE_PX below the cut row; not one cut deeper."""
    from atrias_perception.dataset import BOUNDARY_ZONE_PX, PRESETS, SceneRenderer, SODataset
    from atrias_perception.train import _keep_visible

    data = SODataset(small_dataset)
    renderer = SceneRenderer(PRESETS[data.index["preset"]])
    train = data.split_slices["train"]
    whole = next(i for i, sc in enumerate(data.scenes[train]) if sc["visibility"] == "whole")
    cut_by = {}
    for want in (2.0, 3 * BOUNDARY_ZONE_PX):  # the next stone moved nearer until cut by about this much
        scene = json.loads(json.dumps(data.scenes[train.start + whole]))
        while renderer.near_edge_row(scene, 2) < want:
            scene["stones"][2]["x"] -= 0.001
        assert renderer.visibility(scene) == "cut"
        scene["visibility"] = "cut"
        cut_by[want] = scene
    scenes = data.scenes
    data.scenes = scenes[:train.start] + [cut_by[2.0], cut_by[3 * BOUNDARY_ZONE_PX]] + scenes[train.start + 2:]
    keep = _keep_visible(data, "train", "whole_or_nearly_cut")
    assert list(keep[:2]) == [True, False]
    assert list(_keep_visible(data, "train", "whole_or_cut")[:2]) == [True, True]
    rest = [sc["visibility"] for sc in data.scenes[train][2:]]
    assert keep[2:][np.array(rest) == "whole"].all() and not keep[2:][np.array(rest) == "out"].any()
    # a share of the cut ones, the same draw every time; the whole ones all stay
    for k, scene in enumerate(data.scenes[train]):
        scene["visibility"] = "whole" if k < 3 else "cut"
    some = _keep_visible(data, "train", "whole_or_cut", cut_share=0.5)
    assert some[:3].all() and 0 < some[3:].sum() < len(some) - 3
    assert np.array_equal(some, _keep_visible(data, "train", "whole_or_cut", 0.5))
    with pytest.raises(ValueError, match="cut_share"):
        _keep_visible(data, "train", "whole_or_cut", cut_share=0.0)
    # a share of cut stones where the visibility trains none is refused, not ignored
    from atrias_perception.train import TrainConfig, load_training_data

    for visibility in ("all", "whole"):
        with pytest.raises(ValueError, match="cut_share"):
            load_training_data(data, TrainConfig(architecture="coord", epochs=1, batch_size=8, downsample=1, threads=1,
                                                 visibility=visibility, cut_share=0.5), None)
    # the cut flags follow the kept pictures (cut_huber_cm bounds their loss); refused where none trains
    base = dict(architecture="coord", epochs=1, batch_size=8, downsample=1, threads=1)
    training = load_training_data(data, TrainConfig(**base, visibility="whole_or_cut", cut_huber_cm=2.0), None)
    assert training.train_cut.tolist() == [False] * 3 + [True] * (len(training.train_y) - 3)
    assert len(load_training_data(data, TrainConfig(**base), 5).train_cut) == 5
    for visibility in ("all", "whole"):
        with pytest.raises(ValueError, match="cut_huber_cm"):
            load_training_data(data, TrainConfig(**base, visibility=visibility, cut_huber_cm=2.0), None)
    # cut_fits_variance False needs a variance head fitted beside the mean and cut stones to leave out;
    # each refusal below breaks one condition alone
    fitted = dict(base, loss="mse+nll", visibility="whole_or_cut")
    leaves_out = load_training_data(data, TrainConfig(**fitted, cut_fits_variance=False), None)
    assert leaves_out.train_cut.any() and not leaves_out.train_cut.all()
    for settings in ({"visibility": "whole"}, {"loss": "mse"}, {"loss": "gaussian_nll"},
                     {"target": "next_but_one"}, {"architecture": "coord_seeing", "visibility": "all"}):
        with pytest.raises(ValueError, match="cut_fits_variance"):
            load_training_data(data, TrainConfig(**{**fitted, **settings}, cut_fits_variance=False), None)
    with pytest.raises(ValueError, match="cut_huber_cm"):
        load_training_data(data, TrainConfig(**{**fitted, "architecture": "coord_seeing", "visibility": "all"},
                                             cut_huber_cm=2.0), None)


def test_training_repeats_the_pictures_its_starting_network_misreads(small_dataset):
    """coord_walk_hard's way to the error tail: the training pictures init_from's network misreads
    by more than hard_threshold_cm, added hard_repeat more times; refused without a network."""
    from atrias_perception.dataset import SODataset
    from atrias_perception.estimator import WALK_WEIGHTS
    from atrias_perception.inference import predict
    from atrias_perception.train import TrainConfig, load_training_data

    data = SODataset(small_dataset)
    base = dict(architecture="coord", epochs=1, batch_size=8, downsample=2, threads=1)
    plain = load_training_data(data, TrainConfig(**base), None)
    model, _ = load_weights(WALK_WEIGHTS)  # the walking network (coord_walk)
    pred, _ = predict(model, plain.train_x, mirror_average=True, poses=plain.train_pose)
    errors_cm = np.abs(pred - plain.train_y) * 100
    threshold = float(np.median(errors_cm))  # about half of them are hard
    hard = np.flatnonzero(errors_cm > threshold)
    assert 0 < len(hard) < len(errors_cm)
    config = TrainConfig(**base, init_from=str(WALK_WEIGHTS), hard_repeat=2, hard_threshold_cm=threshold)
    training = load_training_data(data, config, None)
    n = len(plain.train_x)
    assert len(training.train_x) == n + 2 * len(hard)
    assert np.array_equal(training.train_x[n:], np.concatenate([plain.train_x[hard]] * 2))
    assert np.array_equal(training.train_y[n:], np.concatenate([plain.train_y[hard]] * 2))
    assert np.array_equal(training.train_pose[n:], np.concatenate([plain.train_pose[hard]] * 2))
    assert np.array_equal(training.train_cut[n:], np.concatenate([plain.train_cut[hard]] * 2))
    assert np.array_equal(training.val_x, plain.val_x)  # validation untouched
    # train() drops the dataset's own pictures once they are copied: the same training data
    released = SODataset(small_dataset)
    again = load_training_data(released, config, None, release_pictures=True)
    assert released.images is None and np.array_equal(again.train_x, training.train_x)
    with pytest.raises(ValueError, match="need init_from"):
        load_training_data(data, TrainConfig(**base, hard_repeat=2), None)
    with pytest.raises(ValueError, match="hard_repeat must be >= 0"):
        load_training_data(data, TrainConfig(**base, init_from=str(WALK_WEIGHTS), hard_repeat=-1), None)
    with pytest.raises(ValueError, match="downsampled"):
        load_training_data(data, TrainConfig(**{**base, "downsample": 1}, init_from=str(WALK_WEIGHTS),
                                             hard_repeat=1), None)


def test_seeing_heads_train_on_the_dataset_and_are_refused_on_another_trunk(small_dataset, tmp_path):
    """make train-seeing on a small dataset; the estimator then says whether the next stone is in view
    and refuses to use an estimate it calls out of view; heads of another trunk are refused."""
    from atrias_perception.dataset import DATASET_VERSION, SceneRenderer
    from atrias_perception.estimator import PREVIOUS_WEIGHTS, StepLengthEstimator
    from atrias_perception.seeing import train_heads

    out = tmp_path / "heads.pt"
    metadata = train_heads(small_dataset, PREVIOUS_WEIGHTS, out, epochs=2, batch_size=8)
    assert metadata["dataset"] == DATASET_VERSION and len(metadata["log"]) == 2 and out.exists()
    estimator = StepLengthEstimator(PREVIOUS_WEIGHTS, seeing=out)
    assert estimator.sees
    (image, scene), _ = SceneRenderer().sample(7, 5, negatives=True)
    estimate = estimator.estimate(image, scene["camera_offset"][0])
    assert 0.0 <= estimate.in_view_probability <= 1.0 and math.isfinite(estimate.next_but_one_camera_to_stone_m)
    assert estimate.valid == (estimate.in_view_probability > 0.5)
    assert estimate.valid or "out of view" in estimate.status
    assert estimate.picture_saw_next_stone == estimate.valid  # an out-of-view picture saw no next stone
    blind = estimator.estimate(image, math.nan)
    assert not blind.valid and not blind.picture_saw_next_stone and "not finite" in blind.status
    plain = StepLengthEstimator(PREVIOUS_WEIGHTS)  # the heads change nothing of the step length
    assert plain.estimate(image, scene["camera_offset"][0]).camera_to_stone_m == pytest.approx(estimate.camera_to_stone_m,
                                                                                               abs=1e-6)
    other = CoordStepLengthCNN(CoordNetConfig(), 112, 75)
    save_weights(other, tmp_path / "other.pt", {"downsample": 2})
    with pytest.raises(WeightsError, match="another trunk"):
        StepLengthEstimator(tmp_path / "other.pt", seeing=out)
    posed = CoordStepLengthCNN(CoordNetConfig(pose_inputs=2), 112, 75)
    save_weights(posed, tmp_path / "posed.pt", {"downsample": 2})
    with pytest.raises(WeightsError, match="pose"):
        StepLengthEstimator(tmp_path / "posed.pt", seeing=out)


def test_a_network_with_pose_inputs_starts_as_the_one_without_and_needs_the_pose(tmp_path):
    """widen_for_pose: the pose columns start at zero, so the widened network computes what the
    old one did; the estimator refuses to guess without the camera height."""
    import dataclasses

    from atrias_perception.estimator import PREVIOUS_WEIGHTS, StepLengthEstimator
    from atrias_perception.inference import load_weights, predict

    old, _ = load_weights(PREVIOUS_WEIGHTS)
    posed = CoordStepLengthCNN(dataclasses.replace(old.config, pose_inputs=2), *old.input_shape[1:])
    posed.load_state_dict(posed.widen_for_pose(old.state_dict()))
    images = (np.random.default_rng(0).random((3, *old.input_shape[1:], 3)) * 255).astype(np.uint8)
    poses = np.array([[0.1, 1.0, math.nan], [0.3, 0.8, math.nan], [-0.15, 1.2, math.nan]])  # no pitch read
    # the same function; a wider layer may sum in another order (float32 rounding, thread count)
    np.testing.assert_allclose(predict(posed, images, poses=poses)[0], predict(old, images)[0], rtol=1e-6, atol=1e-6)
    with pytest.raises(WeightsError, match="pose"):
        predict(posed, images)
    save_weights(posed, tmp_path / "posed.pt", {"downsample": 2})
    estimator = StepLengthEstimator(tmp_path / "posed.pt")
    image = np.zeros((223, 149, 3), np.uint8)
    assert estimator.estimate(image, 0.1, 1.0).valid
    refused = estimator.estimate(image, 0.1)
    assert not refused.valid and "height" in refused.status
    # and once more with the pitch: three pose inputs, the third starting at zero
    pitched = CoordStepLengthCNN(dataclasses.replace(old.config, pose_inputs=3), *old.input_shape[1:])
    pitched.load_state_dict(pitched.widen_for_pose(posed.state_dict()))
    pitched_poses = np.column_stack([poses[:, :2], [0.80, 0.87, 0.95]])
    np.testing.assert_allclose(predict(pitched, images, poses=pitched_poses)[0], predict(old, images)[0], rtol=1e-6,
                               atol=1e-6)
    with pytest.raises(WeightsError, match="non-finite"):
        predict(pitched, images, poses=poses)
    save_weights(pitched, tmp_path / "pitched.pt", {"downsample": 2})
    estimator = StepLengthEstimator(tmp_path / "pitched.pt")
    assert estimator.estimate(image, 0.1, 1.0, 0.87).valid
    refused = estimator.estimate(image, 0.1, 1.0)
    assert not refused.valid and "pitch" in refused.status


def _pictures_seeing(estimator, seed: int, count: int, stone: str):
    """(image, scene, estimate) of the first `count` dataset scenes whose `stone` is wholly in view."""
    renderer = renderer_for(estimator.second_look_metadata)
    for index in range(count):
        image, scene = renderer.sample(seed, index)
        if scene[f"{stone}_in_view"]:
            yield image, scene, estimator.estimate(image, scene["camera_offset"][0], scene["camera_offset"][2])


def test_the_third_look_reads_the_stone_after_the_next_but_one():
    """The shipped third-look network, run after the second look on its thread (off by default)."""
    from atrias_perception.estimator import SECOND_LOOK_WEIGHTS, WALK_WEIGHTS, StepLengthEstimator
    from atrias_perception.inference import THIRD_LOOK_WEIGHTS, downsample_images, predict

    estimator = StepLengthEstimator(WALK_WEIGHTS, second_look=SECOND_LOOK_WEIGHTS, third_look=THIRD_LOOK_WEIGHTS)
    errors = []
    for image, scene, estimate in _pictures_seeing(estimator, 43, 16, "next_but_two"):
        assert estimate.next_but_two_uncertainty_m > 0
        errors.append(abs(estimate.next_but_two_camera_to_stone_m - scene["next_but_two_label"]))
        third, third_sigma = predict(estimator.third_look, downsample_images(image[None], estimator.downsample),
                                     bf16=estimator.bf16, mirror_average=True)
        assert (estimate.next_but_two_camera_to_stone_m, estimate.next_but_two_uncertainty_m) == (
            float(third[0]), float(third_sigma[0]))
    assert len(errors) >= 4 and np.median(errors) < 0.08  # validation: mean 3.8 cm
    assert math.isnan(StepLengthEstimator(WALK_WEIGHTS, second_look=SECOND_LOOK_WEIGHTS).estimate(
        image, scene["camera_offset"][0]).next_but_two_camera_to_stone_m)


def test_the_second_look_reads_the_stone_after_the_next():
    """The shipped second-look network (camera -> the stone after the next), as LookFusion uses it."""
    from atrias_perception.estimator import SECOND_LOOK_WEIGHTS, WALK_WEIGHTS, StepLengthEstimator
    from atrias_perception.inference import downsample_images, predict

    estimator = StepLengthEstimator(WALK_WEIGHTS, second_look=SECOND_LOOK_WEIGHTS)
    errors = []
    for image, scene, estimate in _pictures_seeing(estimator, 41, 12, "next_but_one"):
        assert estimate.valid and estimate.next_but_one_uncertainty_m > 0
        errors.append(abs(estimate.next_but_one_camera_to_stone_m - scene["next_but_one_label"]))
        # the two networks run side by side, on two threads: the same numbers as one after the other
        small = downsample_images(image[None], estimator.downsample)
        first, first_sigma = predict(estimator.model, small, bf16=estimator.bf16, mirror_average=True)
        second, second_sigma = predict(estimator.second_look, small, bf16=estimator.bf16, mirror_average=True)
        assert (estimate.camera_to_stone_m, estimate.uncertainty_m) == (float(first[0]), float(first_sigma[0]))
        assert (estimate.next_but_one_camera_to_stone_m, estimate.next_but_one_uncertainty_m) == (
            float(second[0]), float(second_sigma[0]))
    assert len(errors) >= 6 and np.median(errors) < 0.05  # validation: mean 2.1 cm


def test_the_walking_estimators_table_renders_each_test_scene_again_and_refuses_records_that_do_not_match(
        small_dataset, tmp_path, capsys):
    import json
    import shutil

    from atrias_perception import near_test

    assert near_test.main(["--data", str(small_dataset), "--no-progress"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for table in ("torso_network", "near_look", "walking_estimator"):
        assert out[table]["n"] >= 1 and math.isfinite(out[table]["mean_cm"]), out
    assert out["walking_estimator"]["n"] == out["torso_network"]["n"] == out["pictures"]
    # a scene record that is not its picture's: named, nothing scored
    tampered = tmp_path / "sod"
    shutil.copytree(small_dataset, tampered)
    shard = sorted(tampered.glob("shard_*.json"))[-1]
    meta = json.loads(shard.read_text())
    for scene in meta["scenes"]:
        scene["camera"][2] += 0.05
    shard.write_text(json.dumps(meta))
    assert near_test.main(["--data", str(tampered), "--no-progress"]) == 2
    assert "differs from the stored one" in capsys.readouterr().err
    assert near_test.main(["--data", str(tmp_path / "none")]) == 2
    assert "make dataset-sod4-test" in capsys.readouterr().err


def test_the_mirror_mixture_sigma_adds_the_looks_disagreement_to_their_sigmas():
    from atrias_perception.inference import mirror_mixture_sigma

    same = mirror_mixture_sigma(np.array([0.5]), np.array([0.5]), np.array([0.03]), np.array([0.04]))
    assert same[0] == pytest.approx(math.sqrt((0.03 ** 2 + 0.04 ** 2) / 2))
    # two sure looks 20 cm apart: the reading is +-10 cm, not the 1 mm either claims
    apart = mirror_mixture_sigma(np.array([0.4]), np.array([0.6]), np.array([0.001]), np.array([0.001]))
    assert apart[0] == pytest.approx(math.sqrt(0.001 ** 2 + 0.1 ** 2))


def _copied_weights(source, tmp_path):
    target = tmp_path / source.name
    shutil.copy(source, target)
    shutil.copy(source.with_suffix(".json"), target.with_suffix(".json"))
    return target


def _test_split_as_folder(dataset_dir, folder):
    """The dataset's test split (images, labels, poses) and a picture folder of it, every pose column beside."""
    from atrias_perception import image_folder
    from atrias_perception.dataset import SODataset

    data = SODataset(dataset_dir)
    images, labels = data.split("test")
    poses = data.poses("test")
    rows = [{"file": f"p/{i}.png", "camera_to_stone_m": float(labels[i]), "camera_forward_m": float(poses[i, 0]),
             "camera_up_m": float(poses[i, 1]), "camera_pitch_rad": float(poses[i, 2])} for i in range(len(labels))]
    image_folder.write(folder, rows, list(images))
    return images, labels, poses, folder


def test_a_network_declines_the_pictures_whose_looks_spread_beyond_its_validation_limit(small_dataset, tmp_path, capsys):
    from atrias_perception.declining import calibrate, limit_path, load_limit, readings
    from atrias_perception.evaluate import main
    from atrias_perception.inference import MIX_WEIGHTS, PREVIOUS_MIX_WEIGHTS, WeightsError, load_weights

    weights = _copied_weights(MIX_WEIGHTS, tmp_path)
    assert load_limit(weights) is None  # no limit measured for this copy yet: nothing declined
    record = calibrate(weights, small_dataset, percentile=50)
    assert limit_path(weights).exists() and load_limit(weights) == pytest.approx(record["limit_sigma_m"])
    assert 0 < record["validation_read"]["pct_declined"] <= 50
    # a folder of the test split's pictures: exactly those whose spread is above the limit are declined
    images, labels, poses, folder = _test_split_as_folder(small_dataset, tmp_path / "pictures")
    model, meta = load_weights(weights)
    _, _, spread = readings(model, images, poses, int(meta.get("downsample", 1)), record["measure"])
    assert main(["--images", str(folder), "--weights", str(weights)]) == 0
    out = capsys.readouterr().out
    read = json.loads(out.strip().splitlines()[-1])["read"]
    assert read["pictures"] == len(labels) and read["n"] == int((spread <= record["limit_sigma_m"]).sum())
    assert f"declined {read['pct_declined']:.2f} %" in out and read["pct_declined"] > 0
    # the default measure bends the exposure too: never less spread than image and mirror alone
    from atrias_perception.declining import MIRROR, MIRROR_AND_EXPOSURE

    assert record["measure"] == MIRROR_AND_EXPOSURE and record["exposure_gammas"] == [0.7, 1.4]
    _, _, mirror_only = readings(model, images, poses, int(meta.get("downsample", 1)), MIRROR)
    assert np.all(spread >= mirror_only - 1e-9) and np.any(spread > mirror_only + 1e-4)
    # the estimator the nodes run says so too: an invalid estimate, "declined", unless told not to decline
    from atrias_perception.estimator import SECOND_LOOK_WEIGHTS, StepLengthEstimator

    wide = int(np.argmax(spread))
    assert spread[wide] > record["limit_sigma_m"]
    pose = (float(poses[wide, 0]), float(poses[wide, 1]), float(poses[wide, 2]))
    declined = StepLengthEstimator(weights, second_look=SECOND_LOOK_WEIGHTS).estimate(images[wide], *pose)
    assert not declined.valid and declined.declined and declined.status.startswith("declined")
    assert "bent exposures" in declined.status and f"{100 * spread[wide]:.1f} cm" in declined.status
    assert not declined.picture_saw_next_stone
    # the second look is another network's reading of the stone after: it stays for the next picture
    assert math.isfinite(declined.next_but_one_camera_to_stone_m) and declined.next_but_one_uncertainty_m > 0
    read_anyway = StepLengthEstimator(weights, decline=False).estimate(images[wide], *pose)
    assert read_anyway.valid and not read_anyway.declined
    # the weights file replaced since the limit was measured (its JSON sidecar left as it was): refused
    shutil.copy(PREVIOUS_MIX_WEIGHTS, weights)
    with pytest.raises(WeightsError, match="calibrate-decline"):
        load_limit(weights)
    assert main(["--images", str(folder), "--weights", str(weights)]) == 2
    assert "calibrate-decline" in capsys.readouterr().err


def test_the_looks_go_as_one_batch_and_read_as_each_look_alone(small_dataset):
    """bent_looks stacks image, mirror and both under each gamma into one batch (one forward pass a
    picture in the graph): each row must be that look read on its own, and a picture's measure must
    not depend on the pictures read beside it."""
    from atrias_perception.dataset import SODataset
    from atrias_perception.declining import MEASURE_GAMMAS, MIRROR_AND_EXPOSURE, spread_of
    from atrias_perception.inference import MIX_WEIGHTS, bent_looks, downsample_images, exposure_bent, load_weights, predict

    data = SODataset(small_dataset)
    model, meta = load_weights(MIX_WEIGHTS)
    images = downsample_images(data.split("test")[0][:7], int(meta["downsample"]))
    poses = data.poses("test")[:7]
    gammas = MEASURE_GAMMAS[MIRROR_AND_EXPOSURE]
    means, sigmas = bent_looks(model, images, gammas, batch_size=12, poses=poses)  # blocks of 2 pictures: 4 batches
    alone = [exposure_bent(images, gamma) for gamma in gammas]
    for row, look in enumerate(look for exposed in [images, *alone] for look in (exposed, exposed[:, :, ::-1])):
        mean, sigma = predict(model, look, poses=poses)
        assert np.allclose(means[row], mean, atol=1e-6) and np.allclose(sigmas[row], sigma, atol=1e-6), row
    assert not np.allclose(means[0], means[2], atol=1e-4)  # a bent exposure is another look
    pred, _, spread = spread_of(model, images, poses, MIRROR_AND_EXPOSURE)
    one_pred, _, one_spread = spread_of(model, images[3:4], poses[3:4], MIRROR_AND_EXPOSURE)
    assert one_pred[0] == pytest.approx(pred[3], abs=1e-6) and one_spread[0] == pytest.approx(spread[3], abs=1e-6)


def test_the_shipped_renderer_robust_network_carries_its_own_decline_limit():
    from atrias_perception.declining import limit_path, load_limit
    from atrias_perception.inference import DEFAULT_WEIGHTS, MIX_WEIGHTS, WALK_WEIGHTS

    record = json.loads(limit_path(MIX_WEIGHTS).read_text())
    assert record["percentile"] == 99.0 and record["dataset_version"] == "sod-6" and record["split"] == "val"
    assert 0.005 < load_limit(MIX_WEIGHTS) < 0.10  # checked against the shipped weights' checksum
    assert record["measure"] == "mirror mixture and exposure shift"  # session 29's measure ships with it
    # the graph walks with the renderer-robust network (coord_pitch_more7 since session 33, after
    # its tuning walks), declining on its own limit
    assert DEFAULT_WEIGHTS == MIX_WEIGHTS and DEFAULT_WEIGHTS.name == "coord_pitch_more7_cnn_112x75.pt"
    assert 0.005 < load_limit(DEFAULT_WEIGHTS) < 0.10
    assert load_limit(WALK_WEIGHTS) is None  # the walking network before it reads every picture


def test_a_limit_file_names_its_measure_and_an_unknown_one_is_refused(small_dataset, tmp_path):
    from atrias_perception.declining import MIRROR, MIRROR_AND_EXPOSURE, calibrate, limit_path, load_decline
    from atrias_perception.inference import MIX_WEIGHTS, WeightsError

    weights = _copied_weights(MIX_WEIGHTS, tmp_path)
    mirror = calibrate(weights, small_dataset, measure=MIRROR)
    assert load_decline(weights) == (pytest.approx(mirror["limit_sigma_m"]), MIRROR)
    record = json.loads(limit_path(weights).read_text())
    # a session-28 file without the gammas, and an older one without a measure: the mirror measure
    limit_path(weights).write_text(json.dumps({k: v for k, v in record.items() if k not in ("measure", "exposure_gammas")}))
    assert load_decline(weights)[1] == MIRROR
    for broken, match in (({"measure": "image and its neighbour"}, "unknown measure"), ({"measure": ["a"]}, "unknown measure"),
                          ({"measure": MIRROR_AND_EXPOSURE, "exposure_gammas": [0.5, 2.0]}, "gammas"),
                          ({"measure": MIRROR_AND_EXPOSURE, "exposure_gammas": []}, "gammas")):
        limit_path(weights).write_text(json.dumps({**record, **broken}))
        with pytest.raises(WeightsError, match=match):
            load_decline(weights)


def test_the_ship_rule_scores_every_network_on_the_same_held_out_pictures(small_dataset, tmp_path, monkeypatch, capsys):
    from atrias_perception import validation
    from atrias_perception.dataset import SODataset
    from atrias_perception.declining import MIRROR, MIRROR_AND_EXPOSURE, calibrate, readings, whole_validation
    from atrias_perception.inference import MIX_WEIGHTS, PREVIOUS_MIX_WEIGHTS, load_weights

    images, labels, poses, folder = _test_split_as_folder(small_dataset, tmp_path / "slice")
    monkeypatch.setattr(validation, "HELD_OUT", 3)  # a slice holds out its last pictures, as the presets do
    result = validation.compare([MIX_WEIGHTS, PREVIOUS_MIX_WEIGHTS], small_dataset, [folder])
    row = result["weights"][MIX_WEIGHTS.stem]
    assert set(result["weights"]) == {MIX_WEIGHTS.stem, PREVIOUS_MIX_WEIGHTS.stem}
    # the sod-6 figure is the one the decline calibration reports for the same split
    copy = _copied_weights(MIX_WEIGHTS, tmp_path)
    assert row["sod6_val_whole_cm"] == pytest.approx(calibrate(copy, small_dataset)["validation_all"]["mean_cm"])
    model, meta = load_weights(MIX_WEIGHTS)
    pred, _, _ = readings(model, images[-3:], poses[-3:], int(meta.get("downsample", 1)), MIRROR)
    assert row["slice_cm"] == pytest.approx(100 * np.mean(np.abs(pred - labels[-3:])), rel=1e-5)
    assert row["blender_all_cm"] == row["slice_cm"] and "blender_first_two_cm" not in row  # not the old 800
    errors_cm = 100 * np.abs(pred - labels[-3:])  # the tail over every picture, declined or not
    assert row["blender_max_cm"] == pytest.approx(errors_cm.max(), rel=1e-5)
    assert row["blender_above_5cm"] == int((errors_cm > 5).sum())
    sod_images, sod_labels = SODataset(small_dataset).split("val")
    whole = whole_validation(SODataset(small_dataset))
    sod_pred, _, _ = readings(model, sod_images[whole], SODataset(small_dataset).poses("val")[whole],
                              int(meta.get("downsample", 1)), MIRROR)
    sod_errors_cm = 100 * np.abs(sod_pred - sod_labels[whole])
    assert row["sod6_val_whole_max_cm"] == pytest.approx(sod_errors_cm.max(), rel=1e-5)
    assert row["sod6_val_whole_above_5cm"] == int((sod_errors_cm > 5).sum())
    # each measure's limit is the one the calibration writes for it, on the same split
    for measure in (MIRROR, MIRROR_AND_EXPOSURE):
        limit = calibrate(copy, small_dataset, measure=measure)["limit_sigma_m"]
        assert row["decline"][measure]["limit_cm"] == pytest.approx(100 * limit, rel=1e-5)
        assert 0 < row["decline"][measure]["sod6_pct_declined"] <= 50
    # the nearly cut pictures are reported beside the rule's figures: none in so small a split here,
    # so taken as the whole ones, they must give the whole ones' figures
    from atrias_perception import train as train_module

    assert row["n_sod6_nearly_cut"] == int(train_module.nearly_cut(SODataset(small_dataset), "val").sum())
    monkeypatch.setattr(train_module, "nearly_cut", lambda data, split: whole_validation(data))
    as_cut = validation.compare([MIX_WEIGHTS], small_dataset, [folder])["weights"][MIX_WEIGHTS.stem]
    assert as_cut["sod6_val_nearly_cut_cm"] == pytest.approx(row["sod6_val_whole_cm"])
    assert as_cut["sod6_val_nearly_cut_max_cm"] == pytest.approx(row["sod6_val_whole_max_cm"])
    for measure in (MIRROR, MIRROR_AND_EXPOSURE):
        figures = as_cut["decline"][measure]
        assert figures["sod6_nearly_cut_pct_declined"] == pytest.approx(figures["sod6_pct_declined"])
        assert figures["sod6_nearly_cut_read_max_cm"] == pytest.approx(figures["sod6_read_max_cm"])
    # a slice no larger than what it holds out, or a missing one, is an error, not a figure
    monkeypatch.setattr(validation, "HELD_OUT", len(labels))
    with pytest.raises(ValueError, match="held out"):
        validation.compare([MIX_WEIGHTS], small_dataset, [folder])
    assert validation.main(["--weights", str(MIX_WEIGHTS), "--data", str(small_dataset),
                            "--blender", str(tmp_path / "nowhere")]) == 2
    assert "make dataset" in capsys.readouterr().err


def test_the_forward_offset_jitter_moves_that_input_only_and_within_its_bound():
    """pose_jitter_m: a copy of the poses with the forward offset moved by at most the bound, the
    height and pitch untouched; nothing to move without poses is an error, not a silent no-op."""
    from atrias_perception.train import PRESETS, jitter_forward_offset

    poses = np.tile(np.array([[0.05, 1.0, 0.87]], np.float32), (500, 1))
    moved = jitter_forward_offset(poses, 0.03, np.random.default_rng(0))
    assert moved is not poses and np.array_equal(poses[:, 0], np.full(500, 0.05, np.float32))
    shift = moved[:, 0] - poses[:, 0]
    assert np.abs(shift).max() <= 0.03 + 1e-6 and shift.std() > 0.01  # spread over the bound, not a constant
    assert np.array_equal(moved[:, 1:], poses[:, 1:])
    assert jitter_forward_offset(poses, 0.0, np.random.default_rng(0)) is poses
    with pytest.raises(ValueError, match="pose_inputs"):
        jitter_forward_offset(None, 0.03, np.random.default_rng(0))
    assert PRESETS["coord_pitch_more7"]["pose_jitter_m"] == 0.03 and PRESETS["coord_pitch_more7"]["pose_inputs"] == 3


def _figures(sod6=0.58, blender=0.90, above=40, sets=None):
    """ship_check.figures' shape; each test set its own figures, by default within path B's bounds."""
    passing = {"sod6_test": (30.0, 9.0, 0, 5), "held_out": (20.0, 12.0, 0, 4), "blender_test": (15.0, 8.0, 0, 4)}
    test_sets = {**passing, **(sets or {})}
    return {"validation": {"sod6_cm": sod6, "blender_cm": blender, "above_5cm": above},
            **{name: {"pictures": 100, "every_max_cm": m, "read_max_cm": r, "misread_at_boundary": b, "misread_away": a}
               for name, (m, r, b, a) in test_sets.items()}}


def test_the_ship_rule_takes_path_b_only_where_path_a_fails_on_its_means_alone():
    """ship_check.verdict against the rule's numbers as written (coord_pitch_more7's: 0.534 / 0.857 cm,
    41 above 5 cm, 13 misread away, maxima 48.9 / 25.6 / 22.8 cm), each bound probed at its edge."""
    from atrias_perception.ship_check import verdict

    # better everywhere: path A, whatever path B would say
    assert verdict(_figures(0.52, 0.85, 40))["walks_due"] == "path A"
    for sod6, blender in ((0.534, 0.85), (0.52, 0.857), (0.52, 0.90), (0.60, 0.85)):  # one mean not below: not A
        assert not verdict(_figures(sod6, blender, 40))["path_a"], (sod6, blender)
    # means above the rule's, within three quarters of the targets, the maxima lower: path B, at each edge too
    for figures in (_figures(), _figures(0.75, 1.125, 40),
                    _figures(sets={"sod6_test": (48.8, 10.0, 1, 5), "blender_test": (22.7, 10.0, 1, 4)})):
        out = verdict(figures)
        assert not out["path_a"] and out["path_b_applies"] and out["path_b"] and out["walks_due"] == "path B"
    # each bound, broken alone on one set, stops it
    for broken, check in (({"sod6": 0.751}, "means_within_targets"), ({"blender": 1.126}, "means_within_targets"),
                          ({"sets": {"held_out": (25.6, 12.0, 0, 4)}}, "every_max_below"),
                          ({"sets": {"blender_test": (22.8, 8.0, 0, 4)}}, "every_max_below"),
                          ({"sets": {"sod6_test": (48.9, 9.0, 0, 5)}}, "every_max_below"),
                          ({"sets": {"held_out": (20.0, 12.0, 3, 4)}}, "boundary_misreads"),
                          ({"sets": {"blender_test": (15.0, 8.0, 0, 5)}}, "away_misreads_no_more"),
                          ({"sets": {"blender_test": (15.0, 10.01, 0, 4)}}, "read_max"),
                          ({"sets": {"sod6_test": (30.0, 10.01, 0, 5)}}, "read_max"),
                          ({"sets": {"sod6_test": (30.0, None, 0, 5)}}, "read_max")):
        out = verdict(_figures(**broken))
        assert out["path_b_applies"] and not out["path_b"] and out["walks_due"] is None, broken
        assert [name for name, held in out["path_b_checks"].items() if not held] == [check], broken
    # the held-out textures' read maximum is not bounded (that target is on the mean)
    assert verdict(_figures(sets={"held_out": (20.0, 19.0, 0, 4)}))["path_b"]
    # the count not below 41: path A fails on more than its means, path B does not apply
    out = verdict(_figures(above=41))
    assert not out["path_b_applies"] and out["walks_due"] is None


def test_the_ship_check_scores_both_networks_on_the_same_pictures(small_dataset, tmp_path, monkeypatch, capsys):
    """ship_check end to end on small sets: the candidate calibrated where it has no limit, its
    validation figures those of validate-mix, each test set's those of eval-contrast."""
    from atrias_perception import image_folder, ship_check, stone_contrast, validation
    from atrias_perception.blender_dataset import _row
    from atrias_perception.dataset import SODataset
    from atrias_perception.declining import limit_path
    from atrias_perception.inference import MIX_WEIGHTS, PREVIOUS_MIX_WEIGHTS

    _, _, _, slice_folder = _test_split_as_folder(small_dataset, tmp_path / "slice")
    monkeypatch.setattr(validation, "HELD_OUT", 3)
    data = SODataset(small_dataset)
    blender = tmp_path / "blender_test"
    records = list(range(6))
    image_folder.write(blender, [_row(i, data.scenes[i], {}, "mujoco") for i in records], [data.images[i] for i in records])
    (blender / "index.json").write_text(json.dumps({"preset": data.index["preset"]}))
    (blender / "scenes.json").write_text(json.dumps([{"index": i, "scene": data.scenes[i]} for i in records]))
    (tmp_path / "candidate").mkdir()
    candidate = _copied_weights(PREVIOUS_MIX_WEIGHTS, tmp_path / "candidate")
    assert not limit_path(candidate).exists()
    args = ["--candidate", str(candidate), "--baseline", str(MIX_WEIGHTS), "--data", str(small_dataset),
            "--held-out", str(small_dataset), "--blender-test", str(blender), "--blender", str(slice_folder)]
    assert ship_check.main(args) == 2  # a slice still rendering (no index.json yet) is missing, not scored
    assert "slice" in capsys.readouterr().err
    (slice_folder / "index.json").write_text("{}")
    assert ship_check.main(args) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert limit_path(candidate).exists()  # calibrated first, as make calibrate-decline
    rows = validation.compare([MIX_WEIGHTS, candidate], small_dataset, [slice_folder])["weights"]
    assert result["candidate"]["validation"]["sod6_cm"] == pytest.approx(rows[candidate.stem]["sod6_val_whole_cm"])
    assert result["baseline"]["validation"]["blender_cm"] == pytest.approx(rows[MIX_WEIGHTS.stem]["blender_all_cm"])
    assert result["candidate"]["nearly_cut"]["n"] == rows[candidate.stem]["n_sod6_nearly_cut"]
    contrast = stone_contrast.study(small_dataset, candidate, progress=False)
    every = max(c["every"]["max_cm"] for c in contrast["by_boundary"].values() if c["every"]["max_cm"] is not None)
    assert result["candidate"]["sod6_test"]["every_max_cm"] == pytest.approx(every)
    assert result["candidate"]["blender_test"]["pictures"] == len(records)
    from atrias_perception.declining import DEFAULT_MEASURE, load_decline

    assert result["candidate"]["decline_measure"] == DEFAULT_MEASURE
    assert result["candidate"]["decline_limit_cm"] == pytest.approx(100 * load_decline(candidate)[0])
    verdict = ship_check.verdict(result["candidate"])
    assert result["verdict"] == {**verdict, "on_the_rules_slices": False, "walks_due": None}  # one small slice here
    assert result["baseline_as_written"]["weights"]  # the shipped MIX_WEIGHTS is the rule's network
    # a missing set names the make target that renders it; one network twice is an error
    nowhere = [str(tmp_path / "nowhere") if a == str(blender) else a for a in args]
    assert ship_check.main(nowhere) == 2
    assert capsys.readouterr().err == f"missing: {tmp_path / 'nowhere' / 'index.json'} (make dataset-blender)\n"
    assert ship_check.main(["--candidate", str(MIX_WEIGHTS), *args[2:]]) == 2
    assert "different names" in capsys.readouterr().err
    from atrias_perception.declining import MIRROR, calibrate

    calibrate(candidate, small_dataset, measure=MIRROR)  # a limit on another measure than the rule reads
    assert ship_check.main(args) == 2 and "make calibrate-decline" in capsys.readouterr().err
