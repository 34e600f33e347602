"""The second renderer (Blender) and scoring any folder of pictures (`evaluate --images`)."""

import csv
import json
import os
import shutil

import cv2
import mujoco
import numpy as np
import pytest

from atrias_perception import image_folder
from atrias_perception.image_folder import ImageFolderError
from atrias_sim.camera import crop_to_camera

HAS_BLENDER = bool(os.environ.get("ATRIAS_BLENDER") or shutil.which("blender"))
needs_blender = pytest.mark.skipif(not HAS_BLENDER, reason="Blender not installed: `make blender` (setup installs it)")


@pytest.fixture(scope="module")
def mujoco_folder(tmp_path_factory):
    """Eight MuJoCo pictures of sod-5 scenes (the walks' look), in the image-folder format."""
    from atrias_perception.dataset import PRESETS, SceneRenderer

    renderer = SceneRenderer(PRESETS["sod-5"])
    rows, images, index = [], [], 0
    while len(rows) < 8:
        image, scene = renderer.sample(seed=4343, index=index)
        if scene["visibility"] == "whole":
            rows.append({"file": f"pics/{index:03d}.png", "camera_to_stone_m": f"{scene['label']:.6f}",
                         "camera_forward_m": scene["camera_offset"][0], "camera_up_m": scene["camera_offset"][2]})
            images.append(image)
        index += 1
    out = tmp_path_factory.mktemp("folder")
    image_folder.write(out, rows, images)
    return out


def _copy(folder, tmp_path):
    target = tmp_path / "copy"
    shutil.copytree(folder, target)
    return target


def _rewrite_labels(folder, rows, columns=None):
    columns = columns or list(rows[0])
    with (folder / "labels.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)


def test_evaluate_images_prints_table_two_and_a_json_line(mujoco_folder, tmp_path, capsys):
    from atrias_perception.evaluate import main

    assert main(["--images", str(mujoco_folder)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    table = json.loads(lines[-1])
    for key in ("n", "mean_cm", "std_cm", "pct_above_5cm", "max_cm", "signed_mean_cm"):
        assert key in table
    assert table["n"] == 8
    # the shipped estimator on the walks' own look: about 1 cm (Table II); far below a guess's ~20 cm
    assert table["mean_cm"] < 3.0
    # the table is of these labels: shift every label by 10 cm and the signed mean moves by -10
    rows = list(csv.DictReader((mujoco_folder / "labels.csv").open()))
    shifted = _copy(mujoco_folder, tmp_path)
    _rewrite_labels(shifted, [{**r, "camera_to_stone_m": float(r["camera_to_stone_m"]) + 0.10} for r in rows])
    assert main(["--images", str(shifted)]) == 0
    moved = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert moved["signed_mean_cm"] == pytest.approx(table["signed_mean_cm"] - 10.0, abs=1e-3)


def _break(kind, folder):
    rows = list(csv.DictReader((folder / "labels.csv").open()))
    victim = folder / rows[3]["file"]
    if kind == "missing column":
        _rewrite_labels(folder, rows, ["file", "camera_forward_m"])
        return "camera_to_stone_m"
    if kind == "missing picture":
        victim.unlink()
        return rows[3]["file"]
    if kind == "unreadable picture":
        victim.write_bytes(b"not a png at all")
        return rows[3]["file"]
    if kind == "wrong size":
        cv2.imwrite(str(victim), np.zeros((149, 223, 3), np.uint8))
        return rows[3]["file"]
    if kind == "four channels":
        cv2.imwrite(str(victim), np.zeros((223, 149, 4), np.uint8))
        return rows[3]["file"]
    if kind == "grey":
        cv2.imwrite(str(victim), np.zeros((223, 149), np.uint8))
        return rows[3]["file"]
    if kind == "label not a number":
        rows[3]["camera_to_stone_m"] = "about one metre"
        _rewrite_labels(folder, rows)
        return rows[3]["file"]
    if kind == "not utf-8":
        (folder / "labels.csv").write_bytes(b"file,camera_to_stone_m\n\xff\xfe\xfa,0.5\n")
        return "labels.csv"
    if kind == "outside the folder":
        rows[3]["file"] = "../../elsewhere.png"
        _rewrite_labels(folder, rows)
        return "outside"
    if kind == "no rows":
        _rewrite_labels(folder, rows[:0], list(rows[0]))
        return "names no picture"
    raise AssertionError(kind)


@pytest.mark.parametrize("kind", ["missing column", "missing picture", "unreadable picture", "wrong size",
                                  "four channels", "grey", "label not a number", "not utf-8", "outside the folder",
                                  "no rows"])
def test_a_bad_folder_is_refused_naming_the_file_and_nothing_is_scored(kind, mujoco_folder, tmp_path, capsys):
    from atrias_perception.evaluate import main

    folder = _copy(mujoco_folder, tmp_path)
    named = _break(kind, folder)
    with pytest.raises(ImageFolderError, match=named.replace(".", r"\.")):
        image_folder.load(folder)
    assert main(["--images", str(folder)]) == 2
    out = capsys.readouterr()
    assert named in out.err and out.out.strip() == ""  # no table, no JSON line


def test_a_spreadsheet_byte_order_mark_is_not_part_of_the_header(mujoco_folder, tmp_path):
    folder = _copy(mujoco_folder, tmp_path)
    text = (folder / "labels.csv").read_text()
    (folder / "labels.csv").write_text("\ufeff" + text, encoding="utf-8")
    assert len(image_folder.load(folder)[1]) == 8


def test_textures_come_in_disjoint_pools():
    from atrias_sim.textures import TextureSet

    walk, held_out = TextureSet(), TextureSet(pools=("held_out",))
    wide = TextureSet(pools=("walk", "train"))
    assert (len(walk.background), len(walk.stone)) == (12, 14)  # the pool the walks draw from, as before
    names = {e["name"] for e in walk.background + walk.stone}
    held = {e["name"] for e in held_out.background + held_out.stone}
    assert held and not held & {e["name"] for e in wide.background + wide.stone}
    assert names < {e["name"] for e in wide.background + wide.stone}
    with pytest.raises(ValueError, match="pools"):
        TextureSet(pools=("everything",))


def test_a_missing_blender_names_the_package(monkeypatch, tmp_path):
    from atrias_sim import blender_render

    monkeypatch.delenv("ATRIAS_BLENDER", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(blender_render.BlenderMissing, match="apt-get install blender"):
        blender_render.find_blender()


@needs_blender
def test_blender_and_mujoco_put_the_stones_on_the_same_pixels(tmp_path):
    """One scene record, both renderers: MuJoCo's segmentation and Blender's flat mask of the
    stones agree pixel for pixel (the camera model is shared), for three scenes."""
    from atrias_perception.blender_dataset import draw_scenes
    from atrias_sim import blender_render
    from atrias_sim.world import DATASET_CAMERA

    scenes = draw_scenes(3, seed=515, preset="sod-6")
    jobs = [{"scene": d, "out": str(tmp_path / f"mask_{i}.png"), "mode": "mask"} for i, _, _, d in scenes]
    assert blender_render.render(jobs, workers=1) == 3
    from atrias_perception.dataset import PRESETS, SceneRenderer

    renderer = SceneRenderer(PRESETS["sod-6"])
    camera = renderer.model.camera(DATASET_CAMERA).id
    crop = renderer.params.camera.crop_pixels
    gl = renderer.camera.renderer
    for (index, scene, _, _), job in zip(scenes, jobs):
        renderer.apply(scene)
        mujoco.mj_kinematics(renderer.model, renderer.data)
        mujoco.mj_camlight(renderer.model, renderer.data)
        gl.enable_segmentation_rendering()
        try:
            gl.update_scene(renderer.data, camera=camera, scene_option=renderer.camera.scene_option)
            segmentation = gl.render()
        finally:
            gl.disable_segmentation_rendering()
        mujoco_mask = crop_to_camera(np.isin(segmentation[:, :, 0], renderer.stone_geoms)
                                     & (segmentation[:, :, 1] == int(mujoco.mjtObj.mjOBJ_GEOM)), crop)
        blender_mask = blender_render.read_render(job["out"], crop)[:, :, 0] > 127
        assert blender_mask.shape == mujoco_mask.shape == (223, 149)
        assert mujoco_mask.sum() > 500, "the scene shows stones"
        disagree = np.count_nonzero(blender_mask ^ mujoco_mask)
        assert disagree <= 0.002 * mujoco_mask.size, (index, disagree)


@needs_blender
def test_blender_pictures_keep_the_colours_in_rgb_order(tmp_path):
    """An orange ground (sand) under red bricks: red > green > blue in Blender's picture as in
    MuJoCo's (a BGR/RGB swap would invert it)."""
    from atrias_perception import blender_dataset
    from atrias_perception.dataset import PRESETS, SceneRenderer
    from atrias_sim import blender_render

    renderer = SceneRenderer(PRESETS["sod-5"])
    _, scene = renderer.sample(seed=515, index=0)
    scene["background"] = [e["name"] for e in renderer.textures.background].index("sand")
    scene["stone_texture"] = [e["name"] for e in renderer.textures.stone].index("brick")
    description = blender_dataset.describe(renderer, scene, (515, 0))
    mujoco_picture = renderer.render(scene)
    job = {"scene": description, "out": str(tmp_path / "photo.png")}
    blender_render.render([job], blender_render.BlenderSettings(samples=4))
    blender_picture = blender_render.read_render(job["out"], renderer.params.camera.crop_pixels)
    for picture in (mujoco_picture, blender_picture):
        red, green, blue = picture.reshape(-1, 3).mean(axis=0)
        assert red > green > blue, (red, green, blue)


@needs_blender
def test_the_blender_split_has_the_dataset_labels_resumes_and_is_scored(tmp_path, capsys):
    from atrias_perception import blender_dataset
    from atrias_perception.dataset import PRESETS, SceneRenderer
    from atrias_perception.evaluate import main

    out = tmp_path / "blender"
    index = blender_dataset.generate(out, total=2, seed=616, workers=1, samples=2)
    assert index["rendered_now"] == 2 and index["images"] == 2
    again = blender_dataset.generate(out, total=2, seed=616, workers=1, samples=2)
    assert again["rendered_now"] == 0  # resume: nothing rendered twice
    images, labels, poses, rows = image_folder.load(out, pose_inputs=2)
    assert images.shape == (2, 223, 149, 3) and not list((out / "raw").iterdir())
    renderer = SceneRenderer(PRESETS["sod-6"])
    for row, label in zip(rows, labels):
        _, scene = renderer.sample(616, int(row["index"]))
        assert label == pytest.approx(scene["label"], abs=1e-6)  # the renderer does not change the label
    twin, _, _, _ = image_folder.load(out / "mujoco")
    assert twin.shape == images.shape and not np.array_equal(twin, images)  # another renderer's pictures
    with pytest.raises(Exception, match="other settings"):
        blender_dataset.generate(out, total=2, seed=616, workers=1, samples=8)
    assert main(["--images", str(out)]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["n"] == 2
