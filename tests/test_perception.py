"""Network, dataset loader and estimator input checks (shipped weights are tested separately)."""

import json

import numpy as np
import pytest
import torch

from atrias_perception.estimator import ImageError, WeightsError, check_image, load_weights, save_weights
from atrias_perception.network import NetworkConfig, StepLengthCNN, count_parameters


def test_the_paper_network_has_its_parameter_count():
    assert count_parameters(StepLengthCNN()) == 2_493_569
    out = StepLengthCNN().eval()(torch.zeros(2, 3, 223, 149))
    assert out.shape == (2, 1)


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


def test_weights_round_trip_and_corrupt_or_mismatched_files_fail(tmp_path):
    model = StepLengthCNN(NetworkConfig(blocks=3))
    path = tmp_path / "w.pt"
    save_weights(model, path, {"note": "test"})
    loaded, meta = load_weights(path)
    assert meta["note"] == "test"
    x = torch.rand(1, 3, 223, 149)
    assert torch.allclose(loaded(x), model.eval()(x))
    assert json.loads(path.with_suffix(".json").read_text())["format"]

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
    # Seeded per sample: a re-render of sample 3 is identical.
    from atrias_perception.dataset import SceneRenderer

    image, scene = SceneRenderer().sample(7, 3)
    assert np.array_equal(image, data.images[3])


def test_dataset_loader_detects_a_truncated_shard(small_dataset, tmp_path):
    import shutil

    from atrias_perception.dataset import DatasetError, SODataset

    copy = tmp_path / "copy"
    shutil.copytree(small_dataset, copy)
    shard = copy / "shard_0001.npy"
    shard.write_bytes(shard.read_bytes()[:-5000])
    with pytest.raises(DatasetError, match="truncated"):
        SODataset(copy)


def test_shipped_weights_load_and_beat_a_constant_guess_on_freshly_rendered_images():
    """The committed model on 32 scenes rendered now (seed not used for training)."""
    from atrias_perception.dataset import SceneRenderer
    from atrias_perception.estimator import DEFAULT_WEIGHTS, StepLengthEstimator

    estimator = StepLengthEstimator(DEFAULT_WEIGHTS)
    assert estimator.metadata["dataset_version"] == "sod-1"
    renderer = SceneRenderer()
    truth, predicted = [], []
    for index in range(32):
        image, scene = renderer.sample(seed=4242, index=index)
        estimate = estimator.estimate(image, camera_offset_m=scene["camera_offset"][0])
        assert estimate.valid
        assert estimate.step_length_m == pytest.approx(estimate.camera_to_stone_m + scene["camera_offset"][0])
        truth.append(scene["label"])
        predicted.append(estimate.camera_to_stone_m)
    truth, predicted = np.array(truth), np.array(predicted)
    model_error = np.mean(np.abs(predicted - truth))
    constant_error = np.mean(np.abs(truth - truth.mean()))
    # Trained weights, not a random or constant network. The paper-level target (mean 1.6 cm)
    # is reported by `make eval-cnn`, not asserted here.
    assert model_error < 0.8 * constant_error, (model_error, constant_error)
