"""Heads that tell what the estimator sees, on the frozen trunk of the walking step-length CNN (coord_walk).

Each picture shows more than the next stone. Two small heads read the trunk's convolutional
features (the same forward pass that gives the step length):
  * in view: is the next stone wholly in the picture? (logit; trained on `sod-4`'s negatives,
    the scenes the dataset used to redraw)
  * next but one: camera -> the stone after the next [cm] and its log-variance, so that the
    next picture's look at that stone can be fused with this one's.
The trunk and the next-stone head are not retrained: the step length the graph walks on, and
Table II, stay what they were. `make train-seeing` trains the heads (features computed once,
then a few seconds per epoch), `make eval-cnn` reports them.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from atrias_perception.inference import (
    CM,
    SEEING_WEIGHTS,
    WALK_WEIGHTS,
    WeightsError,
    downsample_images,
    load_weights,
    to_tensor,
)
from atrias_perception.network import SeeingHeads

WEIGHTS_FORMAT = "atrias-seeing-heads-1"
IN_VIEW_THRESHOLD = 0.5


def trunk_and_output(model: nn.Module, images: torch.Tensor):
    """The coordinate network's flattened conv features and its own output, in one pass."""
    coords = model.coords.expand(images.shape[0], -1, -1, -1).to(images.dtype)
    features = torch.flatten(model.features(torch.cat([images, coords], 1)), 1)
    return features, model.output(model.head(features))


def state_sha256(model: nn.Module) -> str:
    """The weights' identity, whatever their memory format (the estimator runs channels_last)."""
    digest = hashlib.sha256()
    for name, value in sorted(model.state_dict().items()):
        digest.update(name.encode())
        digest.update(value.detach().contiguous().cpu().numpy().tobytes())
    return digest.hexdigest()


def save_heads(heads: SeeingHeads, path: Path, metadata: dict):
    payload = {"format": WEIGHTS_FORMAT, "in_features": heads.in_features, "metadata": metadata}
    torch.save({**payload, "state_dict": heads.state_dict()}, path)
    Path(path).with_suffix(".json").write_text(json.dumps(payload, indent=1, default=str))


def load_heads(path: Path, trunk: nn.Module) -> SeeingHeads:
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises several types for corrupt files
        raise WeightsError(f"seeing heads {path} are corrupt or not a torch file: {error}") from error
    if not isinstance(payload, dict) or payload.get("format") != WEIGHTS_FORMAT:
        raise WeightsError(f"{path} is not an {WEIGHTS_FORMAT} file")
    if payload["metadata"].get("trunk_sha256") != state_sha256(trunk):
        raise WeightsError(f"seeing heads {path} were trained on another trunk than the estimator's weights")
    heads = SeeingHeads(payload["in_features"])
    heads.load_state_dict(payload["state_dict"])
    return heads.eval()


def evaluate_heads(estimator, images: np.ndarray, in_view: np.ndarray, next_but_one_m: np.ndarray,
                   batch_size: int = 128) -> dict:
    """The heads as the graph runs them (estimator._forward: mirror average), on full-size images."""


    probability, further, further_sigma = [], [], []
    for start in range(0, len(images), batch_size):
        _, _, seen, _ = estimator._forward(downsample_images(images[start:start + batch_size], estimator.downsample))
        probability.append(seen[0])
        further.append(seen[1])
        further_sigma.append(seen[2])
    probability, further, further_sigma = (np.concatenate(v) for v in (probability, further, further_sigma))
    return head_figures(probability, further, further_sigma, in_view, next_but_one_m)


def head_figures(probability: np.ndarray, further_m: np.ndarray, further_sigma_m: np.ndarray, in_view: np.ndarray,
                 next_but_one_m: np.ndarray) -> dict:
    """Precision / recall of 'in view', Table II of the next-but-one head (cm) and its sigma calibration."""
    said = probability > IN_VIEW_THRESHOLD
    true_positive = int(np.sum(said & in_view))
    figures = {"in_view": {"precision": true_positive / max(int(said.sum()), 1),
                           "recall": true_positive / max(int(in_view.sum()), 1),
                           # the case that matters: an out-of-view next stone called in view
                           "out_of_view_called_in_view": int(np.sum(said & ~in_view)),
                           "out_of_view": int(np.sum(~in_view)), "n": int(len(in_view))}}
    known = np.isfinite(next_but_one_m)
    if known.any():
        error = np.abs(further_m[known] - next_but_one_m[known]) * CM
        sigma = further_sigma_m[known] * CM
        figures["next_but_one"] = {"mean_cm": float(error.mean()), "std_cm": float(error.std()),
                                   "pct_above_5cm": float(100 * np.mean(error > 5)), "max_cm": float(error.max()),
                                   "pct_within_1_sigma": float(100 * np.mean(error <= sigma)),
                                   "pct_within_2_sigma": float(100 * np.mean(error <= 2 * sigma)), "n": int(known.sum())}
    return figures


def output_figures(out: torch.Tensor, in_view: np.ndarray, next_but_one_m: np.ndarray) -> dict:
    """head_figures of raw head outputs (logit, cm, log-variance in cm^2)."""
    return head_figures(torch.sigmoid(out[:, 0]).numpy(), out[:, 1].numpy() / CM, np.exp(0.5 * out[:, 2].numpy()) / CM,
                        in_view, next_but_one_m)


# ---- training --------------------------------------------------------------------------------
def features_of(model: nn.Module, images: np.ndarray, mirror: bool, batch_size: int = 256) -> torch.Tensor:
    from tqdm import tqdm

    out = []
    with torch.no_grad():  # float32, as inference.predict
        for start in tqdm(range(0, len(images), batch_size), desc="trunk features" + (" (mirror)" if mirror else ""),
                          unit="batch", file=sys.stderr):
            batch = images[start:start + batch_size]
            out.append(trunk_and_output(model, to_tensor(batch[:, :, ::-1] if mirror else batch))[0].float())
    return torch.cat(out)


def head_losses(out: torch.Tensor, in_view: torch.Tensor, next_but_one_cm: torch.Tensor, negative_weight: float = 1.0):
    # the classes are weighted to balance (out-of-view scenes are ~1 in 5): the costly mistake is
    # an out-of-view stone called in view
    weight = torch.where(in_view, torch.ones_like(out[:, 0]), torch.full_like(out[:, 0], negative_weight))
    classify = nn.functional.binary_cross_entropy_with_logits(out[:, 0], in_view.float(), weight=weight)
    known = torch.isfinite(next_but_one_cm)
    if not known.any():
        return classify, out.sum() * 0.0
    error2 = (out[known, 1] - next_but_one_cm[known]) ** 2
    log_var = out[known, 2].clamp(-8, 10)
    # the variance learns how wrong the distance is, without discounting hard images from its loss
    nll = 0.5 * (torch.exp(-log_var) * error2.detach() + log_var)
    return classify, error2.mean() + nll.mean()


def train_heads(data_dir: Path, weights: Path, out: Path, epochs: int = 40, lr: float = 1e-3, seed: int = 0,
                batch_size: int = 256) -> dict:
    from atrias_perception.dataset import SODataset


    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    trunk, trunk_meta = load_weights(weights)
    trunk.eval()
    data = SODataset(data_dir)
    factor = int(trunk_meta.get("downsample", 1))
    split = {}
    for name in ("train", "val"):
        images, in_view, next_but_one = data.seeing_split(name)
        images = downsample_images(images, factor)
        # the scenes are symmetric about the walking line: the mirror keeps every label
        looks = [features_of(trunk, images, False)] + ([features_of(trunk, images, True)] if name == "train" else [])
        features = torch.cat(looks)
        repeat = 2 if name == "train" else 1
        split[name] = (features, torch.from_numpy(np.tile(in_view, repeat)),
                       torch.from_numpy(np.tile(next_but_one, repeat) * CM), np.tile(next_but_one, repeat))
    heads = SeeingHeads(split["train"][0].shape[1])
    known = np.isfinite(split["train"][3])
    with torch.no_grad():  # start the distance at the mean label, its variance at the labels' spread
        heads.next_but_one[-1].bias[0] = float(np.mean(split["train"][3][known]) * CM)
        heads.next_but_one[-1].bias[1] = float(np.log(np.var(split["train"][3][known] * CM)))
    train_in_view = split["train"][1].numpy()
    negative_weight = float(train_in_view.sum() / max((~train_in_view).sum(), 1))
    optimizer = torch.optim.Adam(heads.parameters(), lr=lr, weight_decay=0.0)
    n = len(split["train"][0])
    steps = epochs * math.ceil(n / batch_size)
    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda k: 0.5 * (1 + math.cos(math.pi * min(k, steps) / steps)))
    best, log = None, []
    started = time.perf_counter()
    for epoch in range(1, epochs + 1):
        heads.train()
        order = rng.permutation(n)
        for start in range(0, n, batch_size):
            pick = torch.from_numpy(order[start:start + batch_size])
            features, in_view, next_but_one_cm = (t[pick] for t in split["train"][:3])
            classify, regress = head_losses(heads(features), in_view, next_but_one_cm, negative_weight)
            optimizer.zero_grad()
            (classify + regress).backward()  # two separate networks: Adam scales each on its own
            optimizer.step()
            schedule.step()
        heads.eval()
        with torch.no_grad():
            val_out = heads(split["val"][0])
        figures = output_figures(val_out, split["val"][1].numpy(), split["val"][3])
        # kept: fewest out-of-view stones called in view, then the next-but-one mean error
        score = (figures["in_view"]["out_of_view_called_in_view"], figures["next_but_one"]["mean_cm"])
        log.append({"epoch": epoch, **figures, "wall_s": time.perf_counter() - started})
        print(json.dumps(log[-1]), flush=True)
        if best is None or score < best[0]:
            best = (score, epoch, {k: v.clone() for k, v in heads.state_dict().items()}, figures)
    heads.load_state_dict(best[2])
    metadata = {"command": " ".join(sys.argv), "seed": seed, "epochs": epochs, "lr": lr, "batch_size": batch_size,
                "negative_weight": negative_weight,
                "trunk_weights": Path(weights).name, "trunk_sha256": state_sha256(trunk), "dataset": data.index["version"],
                "dataset_seed": data.index["seed"], "best_epoch": best[1], "val": best[3], "log": log}
    save_heads(heads, out, metadata)
    return metadata


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=Path("data/sod_walk"), help="a dataset with negatives (sod-4-walk)")
    parser.add_argument("--weights", type=Path, default=WALK_WEIGHTS, help="the trunk (kept frozen)")
    parser.add_argument("--out", type=Path, default=SEEING_WEIGHTS)
    parser.add_argument("--epochs", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.set_num_threads(2)
    metadata = train_heads(args.data, args.weights, args.out, epochs=args.epochs, seed=args.seed)
    print(json.dumps({"best_epoch": metadata["best_epoch"], **metadata["val"], "out": str(args.out)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
