"""Train the step-length CNN on the Synthetic Outdoor Dataset (`make train`).

Paper settings: MSE loss, Adam with lr 1e-4 and a decay schedule, L2 (0.01) on the dense
layers only, batch 50. Labels are in centimetres, the unit the paper reports and the scale its
Keras L2 default (0.01) was used at. CPU speed-ups (measured in toolchain notes): channels_last
and bfloat16 autocast. Checkpoints every epoch, `--resume` continues from the last one, fixed
seed, a JSON-lines log, and at the end the weights with their metadata beside them.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from atrias_perception.dataset import SPLITS, SODataset
from atrias_perception.inference import CM, bf16_is_fast, downsample_images, forward, load_weights, predict, to_tensor
from atrias_perception.network import IMAGE_HEIGHT, IMAGE_WIDTH, build_network, count_parameters

# targets beyond the next stone, read where that stone is wholly in view
LATER_STONES = ("next_but_one", "next_but_two")


@dataclasses.dataclass
class TrainConfig:
    epochs: int = 20
    batch_size: int = 50
    lr: float = 1e-4
    lr_decay: float = 0.93  # per epoch (exponential)
    l2_dense: float = 0.01
    seed: int = 0
    bf16: bool = dataclasses.field(default_factory=bf16_is_fast)
    threads: int = 2
    # "mse" (paper); "gaussian_nll" (mean and variance from the NLL); "mse+nll" (mean from the MSE
    # alone, the log-variance head fitted to the detached squared error: uncertainty without
    # letting it down-weight hard images in the mean's loss)
    loss: str = "mse"
    downsample: int = 1  # 2: train on 112 x 75 images (the same scenes, 4x fewer pixels)
    architecture: str = "paper"
    schedule: str = "exponential"  # or "cosine" (per batch, to zero at the last epoch)
    flip: bool = False  # mirror half the images left-right (the scenes are symmetric in y)
    # photometric jitter of strength p: per image a gain and a contrast in [1-p, 1+p] and a colour
    # balance in [1-p/2, 1+p/2] per channel; leaves the geometry (so the label) untouched
    photometric: float = 0.0
    select_on: str = "max_cm"  # validation figure that picks the exported epoch
    # state dict (best_model.pt of an earlier run) to start from instead of a fresh initialisation:
    # a second cosine cycle (warm restart) continues a run whose schedule has ended
    init_from: str | None = None
    # after the last epoch, re-estimate the kept epoch's BatchNorm statistics over the whole
    # training set (the running averages only remember the last few dozen batches)
    bn_recalibrate: bool = False
    # coord_seeing: the seeing heads' state (seeing.py's file) to start them from
    init_heads_from: str | None = None
    # "next": camera -> the next stone (the step length); "next_but_one": camera -> the stone
    # after it, trained on the images where that stone is wholly in view (sod-4): the second look;
    # "next_but_two": the one after that (the third look)
    target: str = "next"
    # the target of the run init_from names, when its file does not say (a best_model.pt)
    init_target: str = "next"
    # camera pose numbers (forward, up) beside the image (network.CoordNetConfig.pose_inputs)
    pose_inputs: int = 0
    # "whole": train and validate on the positives whose next stone is wholly in view (Table
    # II's subset); "whole_or_cut": those and the ones whose next stone the picture's lower edge
    # cuts (not those with it below the picture); "whole_or_nearly_cut": the whole ones and the cut
    # ones cut by a few pixels (NEXT_STONE_VISIBILITY); "all": every positive (sod-5 on). For a later
    # stone's target, of the pictures where that stone is wholly in view.
    visibility: str = "all"
    # of the cut next stones `visibility` keeps, this share trains (a fixed draw): how the cut
    # stones' cure at the border and their cost elsewhere scale with their number
    cut_share: float = 1.0
    # > 0: the cut next stones' mean term is a Huber loss of this width [cm] (squared within it,
    # linear beyond), every other picture's stays squared. coord_pitch_more7, which never saw a cut
    # stone, reads the nearly cut ones 11.6 cm off on average: squared, 98 % of the loss (session 35)
    cut_huber_cm: float = 0.0
    # False: the cut next stones' pictures train the mean alone, not the variance head (loss
    # mse+nll). Their large errors widened its range on every picture, not only at the border,
    # and the decline limit with it: 2.6 cm to 5 (session 36)
    cut_fits_variance: bool = True
    # image folders (image_folder's format, e.g. the Blender slice) added to the training set,
    # each picture `extra_repeat` times per epoch; their last `extra_val` pictures validate. A
    # dataset folder (index.json) adds its train split and validates on its val split instead,
    # of the positives `visibility` keeps. extra_repeat is one count for every folder or one per
    # folder (a large MuJoCo slice once beside a small Blender one several times).
    extra_folders: tuple[str, ...] = ()
    extra_repeat: int | tuple[int, ...] = 1
    extra_val: int = 0
    # hard examples: the training pictures init_from's network (mirror averaged) misreads by more
    # than hard_threshold_cm are added hard_repeat more times per epoch (the walks fall on the
    # error tail, which a mean-squared loss over all pictures barely sees)
    hard_repeat: int = 0
    hard_threshold_cm: float = 2.0
    # per training picture, the pose's forward offset (camera minus stance toe) moved by up to this
    # much [m], the label kept: the distance to the next stone does not depend on where the toe is,
    # and the misread pictures are the ones whose reading follows that input (docs/perception.md)
    pose_jitter_m: float = 0.0


def error_table(pred_m: np.ndarray, true_m: np.ndarray) -> dict:
    """The paper's Table II: mean |error|, std, % above 5 cm, max (cm); and the signed mean
    (predicted minus true: negative reads short)."""
    signed = (np.asarray(pred_m, np.float64) - np.asarray(true_m, np.float64)) * CM
    err = np.abs(signed)
    return {"mean_cm": float(err.mean()), "std_cm": float(err.std()), "pct_above_5cm": float(100 * np.mean(err > 5)),
            "max_cm": float(err.max()), "signed_mean_cm": float(signed.mean()), "n": int(len(err))}


def loss_terms(out: torch.Tensor, target: torch.Tensor, kind: str, bounded: torch.Tensor | None = None,
               huber_cm: float = 0.0, bounded_fit_variance: bool = True) -> torch.Tensor:
    """bounded (bool per picture) and huber_cm > 0: those pictures' mean term is a Huber loss of
    that width (TrainConfig.cut_huber_cm); a variance head still fits their true squared error
    unless bounded_fit_variance is False (TrainConfig.cut_fits_variance), when their variance
    term is left out and the rest of the batch's averaged."""
    error = out[:, 0] - target
    squared = error ** 2
    mean_term = squared
    if bounded is not None and huber_cm > 0:
        # equal to the square within huber_cm and linear beyond, with the slope it has there
        huber = torch.where(error.abs() <= huber_cm, squared, 2 * huber_cm * error.abs() - huber_cm ** 2)
        mean_term = torch.where(bounded, huber, squared)
    if kind == "mse":
        return mean_term.mean()
    log_var = out[:, 1].clamp(-8, 10)
    if kind == "gaussian_nll":
        if mean_term is not squared:
            raise ValueError("a bounded mean term needs a mean fitted by its own loss: mse or mse+nll")
        if bounded is not None and not bounded_fit_variance:
            raise ValueError("leaving pictures out of the variance term needs a mean fitted by its own loss: mse+nll")
        return 0.5 * (torch.exp(-log_var) * squared + log_var).mean()
    if kind == "mse+nll":
        variance_term = 0.5 * (torch.exp(-log_var) * squared.detach() + log_var)
        if bounded is not None and not bounded_fit_variance:
            fits = ~bounded
            variance_term = torch.where(fits, variance_term, torch.zeros_like(variance_term)).sum() / fits.sum().clamp(min=1)
        return mean_term.mean() + variance_term.mean()
    raise ValueError(f"unknown loss {kind!r}")


def mirror_half(batch: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Mirror a random half of uint8 (N, H, W, 3) images left-right, in place (label unchanged)."""
    mirror = rng.random(len(batch)) < 0.5
    batch[mirror] = batch[mirror, :, ::-1]
    return batch


def jitter_forward_offset(poses: np.ndarray | None, jitter_m: float, rng: np.random.Generator) -> np.ndarray | None:
    """A copy of (N, k) poses with column 0, the forward offset [m], moved by uniform(-jitter_m, jitter_m)."""
    if jitter_m <= 0:
        return poses
    if poses is None or poses.shape[1] < 1:
        raise ValueError("pose_jitter_m needs a network that reads the pose (pose_inputs >= 1)")
    moved = np.array(poses, dtype=np.float32, copy=True)
    moved[:, 0] += rng.uniform(-jitter_m, jitter_m, len(moved)).astype(np.float32)
    return moved


def photometric_jitter(images: torch.Tensor, strength: float, rng: np.random.Generator) -> torch.Tensor:
    """Random lighting and camera-response changes for float (N, 3, H, W) images in [0, 1]: the
    dataset has 12 x 14 texture pairs and one light model, so the network should not learn the
    distance from the exact brightness of a pair."""
    if strength <= 0:
        return images
    n = images.shape[0]
    gain = torch.from_numpy(rng.uniform(1 - strength, 1 + strength, (n, 1, 1, 1)).astype(np.float32))
    balance = torch.from_numpy(rng.uniform(1 - strength / 2, 1 + strength / 2, (n, 3, 1, 1)).astype(np.float32))
    contrast = torch.from_numpy(rng.uniform(1 - strength, 1 + strength, (n, 1, 1, 1)).astype(np.float32))
    mean = images.mean(dim=(1, 2, 3), keepdim=True)
    return ((images - mean) * contrast + mean).mul_(gain * balance).clamp_(0.0, 1.0)


def recalibrate_batchnorm(model: torch.nn.Module, images: np.ndarray, flip: bool, seed: int, batch_size: int = 256,
                          poses: np.ndarray | None = None):
    """Replace every BatchNorm's running mean and variance by their average over `images` (uint8
    N, H, W, 3; their camera poses for a network that reads them), mirrored like in training.
    No weight changes; deterministic for a seed."""
    norms = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    momenta = [m.momentum for m in norms]
    for norm in norms:
        norm.reset_running_stats()
        norm.momentum = None  # cumulative average over all batches
    rng = np.random.default_rng(seed)
    model.train()
    with torch.no_grad():
        for start in range(0, len(images), batch_size):
            batch = images[start:start + batch_size].copy()
            forward(model, to_tensor(mirror_half(batch, rng) if flip else batch),
                    None if poses is None else poses[start:start + batch_size])
    for norm, momentum in zip(norms, momenta):
        norm.momentum = momentum
    model.eval()


@dataclasses.dataclass
class TrainingData:
    """The images and labels one run trains and validates on (uint8 images, labels in m)."""
    train_x: np.ndarray
    train_y: np.ndarray
    val_x: np.ndarray
    val_y: np.ndarray
    # camera minus stance toe (forward, up [m]) of train_x and val_x
    train_pose: np.ndarray | None = None
    val_pose: np.ndarray | None = None
    # coord_seeing only: in-view flags and next-but-one labels of train_x, the validation triple
    train_in_view: np.ndarray | None = None
    train_further: np.ndarray | None = None
    negative_weight: float = 1.0
    val_seeing: tuple | None = None
    extra_val_from: int | None = None  # val_x[extra_val_from:] come from the extra folders
    # per train_x, whether its next stone is cut by the picture's lower edge (TrainConfig.cut_huber_cm
    # bounds their mean term, TrainConfig.cut_fits_variance leaves them out of the variance term)
    train_cut: np.ndarray | None = None


# TrainConfig.visibility: which positives train, by where their next stone lies in the picture.
# "whole_or_nearly_cut": the whole ones and the cut ones whose near edge lies at most
# dataset.BOUNDARY_ZONE_PX below the cut row (nearly whole: the centre the picture leaves open
# by about a hidden sliver, where a deeply cut stone leaves it open by half its length)
NEXT_STONE_VISIBILITY = {"whole": ("whole",), "whole_or_cut": ("whole", "cut"),
                         "whole_or_nearly_cut": ("whole", "cut")}


def load_training_data(data: SODataset, config: TrainConfig, limit: int | None,
                       release_pictures: bool = False) -> TrainingData:
    """release_pictures: drop the dataset's own pictures once its splits are copied (train() does;
    the dataset is then good for its index and labels only). At full size they are GBs, beside two
    72,000-picture slices and the hard pass's copy: coord_pitch_more8's load outgrew 24 GB with them."""
    seeing = config.architecture == "coord_seeing"
    if config.visibility != "all" and seeing:
        raise ValueError(f"visibility {config.visibility!r} selects positives by their next stone: it needs a network "
                         "without the seeing heads (they learn from every picture)")
    if config.extra_folders and (config.target != "next" or seeing):
        raise ValueError("extra_folders hold next-stone labels: they need target 'next' and a network without the "
                         "seeing heads")
    extra_repeats(config)  # checks the counts before the data loads
    if config.cut_share != 1.0 and "cut" not in NEXT_STONE_VISIBILITY.get(config.visibility, ()):
        raise ValueError(f"cut_share {config.cut_share} takes a share of the cut next stones: visibility "
                         f"{config.visibility!r} trains none (whole_or_cut, whole_or_nearly_cut)")
    if config.extra_val < 0:
        raise ValueError(f"extra_val must be >= 0, got {config.extra_val}")
    # the seeing heads' loss takes no cut flags: refused there rather than dropped
    trains_cut = "cut" in NEXT_STONE_VISIBILITY.get(config.visibility, ()) and config.target == "next" and not seeing
    if config.cut_huber_cm < 0 or (config.cut_huber_cm > 0 and not trains_cut):
        raise ValueError(f"cut_huber_cm {config.cut_huber_cm} bounds the loss of the cut next stones: it must be >= 0, "
                         f"and > 0 needs target 'next' and a visibility that trains them (whole_or_cut, "
                         f"whole_or_nearly_cut), not {config.target!r} / {config.visibility!r}")
    if not config.cut_fits_variance and (config.loss != "mse+nll" or not trains_cut):
        raise ValueError(f"cut_fits_variance False leaves the cut next stones out of the variance head's term: it "
                         f"needs loss 'mse+nll', target 'next' and a visibility that trains them, not "
                         f"{config.loss!r} / {config.target!r} / {config.visibility!r}")
    train_x, train_y = data.split("train")
    val_x, val_y = data.split("val")
    train_pose, val_pose = data.poses("train"), data.poses("val")
    # a later stone's split keeps other pictures; cut_huber_cm is refused for it above
    train_cut = _next_stone_cut(data, "train") if config.target == "next" else None
    if config.target in LATER_STONES:
        (train_x, train_y, train_pose), (val_x, val_y, val_pose) = (
            data.later_stone_split(name, config.target, with_poses=True) for name in ("train", "val"))
    elif config.target != "next":
        raise ValueError(f"unknown target {config.target!r}")
    if config.visibility in NEXT_STONE_VISIBILITY:
        keep = {}
        for name in ("train", "val"):
            seen = _keep_visible(data, name, config.visibility, config.cut_share)
            if config.target in LATER_STONES:  # later_stone_split kept the pictures with that stone wholly in view
                seen = seen[np.isfinite(data.later_stone_labels(name, config.target))]
            keep[name] = seen
        train_x, train_y, train_pose = train_x[keep["train"]], train_y[keep["train"]], train_pose[keep["train"]]
        train_cut = None if train_cut is None else train_cut[keep["train"]]
        val_x, val_y, val_pose = val_x[keep["val"]], val_y[keep["val"]], val_pose[keep["val"]]
    elif config.visibility != "all":
        raise ValueError(f"unknown visibility {config.visibility!r}: all, {', '.join(NEXT_STONE_VISIBILITY)}")
    out = TrainingData(train_x, train_y, val_x, val_y, train_pose, val_pose,
                       train_cut=np.zeros(len(train_y), bool) if train_cut is None else train_cut)
    del train_x, val_x  # else these names keep the full-size pictures alive past the downsample below
    if config.architecture == "coord_seeing":
        # positives and the out-of-view negatives; the next-stone label only where it is in view
        out.train_x, out.train_in_view, out.train_further = data.seeing_split("train")
        out.train_y = np.concatenate([train_y, np.full(len(out.train_x) - len(train_y), np.nan, np.float32)])
        out.negative_weight = float(out.train_in_view.sum() / max((~out.train_in_view).sum(), 1))
        out.val_seeing = data.seeing_split("val")
        out.train_pose = out.val_pose = None  # the negatives carry none; this network reads none
        out.train_cut = np.zeros(len(out.train_x), bool)
    if limit:
        out.train_x, out.train_y, out.train_cut = out.train_x[:limit], out.train_y[:limit], out.train_cut[:limit]
        out.train_pose = None if out.train_pose is None else out.train_pose[:limit]
        if out.train_in_view is not None:
            out.train_in_view, out.train_further = out.train_in_view[:limit], out.train_further[:limit]
    # downsampled before the extra folders join: a second 60,000-picture dataset at full size beside
    # the first would not fit in memory (each picture is the same per-image resize either way)
    out.train_x = downsample_images(out.train_x, config.downsample)
    out.val_x = downsample_images(out.val_x, config.downsample)
    if release_pictures:
        data.images = data.negative_images = None  # a split kept as a view keeps its own base alive
        gc.collect()
    if config.extra_folders:
        out = with_extra_folders(out, config)
    if out.val_seeing is not None:
        out.val_seeing = (downsample_images(out.val_seeing[0], config.downsample), *out.val_seeing[1:])
    if config.hard_repeat:
        out = with_hard_examples(out, config)
    return out


def with_hard_examples(out: TrainingData, config: TrainConfig) -> TrainingData:
    """Repeats the training pictures that init_from's network misreads (hard_repeat, hard_threshold_cm)."""
    if config.hard_repeat < 0 or not config.hard_threshold_cm > 0:
        raise ValueError(f"hard_repeat must be >= 0 and hard_threshold_cm > 0, got {config.hard_repeat}, "
                         f"{config.hard_threshold_cm}")
    if not config.init_from or config.architecture == "coord_seeing":
        raise ValueError("hard examples are those init_from's network misreads: they need init_from and a network "
                         "without the seeing heads")
    model, meta = load_weights(Path(config.init_from))
    if int(meta.get("downsample", 1)) != config.downsample:
        raise ValueError(f"{config.init_from} reads images downsampled {meta.get('downsample', 1)}x, this run "
                         f"{config.downsample}x")
    # in chunks: the mirror average holds each chunk twice, and 170,000 pictures twice are 8.7 GB
    chunk = 8192
    pred = np.concatenate([predict(model, out.train_x[k:k + chunk], mirror_average=True,
                                   poses=None if out.train_pose is None else out.train_pose[k:k + chunk])[0]
                           for k in range(0, len(out.train_x), chunk)])
    hard = np.flatnonzero(np.abs(pred - out.train_y) * CM > config.hard_threshold_cm)
    repeated = np.tile(hard, config.hard_repeat)
    out.train_x = _with_repeats(out.train_x, repeated)
    out.train_y = _with_repeats(out.train_y, repeated)
    out.train_cut = _with_repeats(out.train_cut, repeated)
    if out.train_pose is not None:
        out.train_pose = _with_repeats(out.train_pose, repeated)
    print(f"{len(hard)} of {len(pred)} training pictures read more than {config.hard_threshold_cm} cm off by "
          f"{Path(config.init_from).name}: each {config.hard_repeat} more times per epoch")
    return out


def _with_repeats(array: np.ndarray, repeated: np.ndarray) -> np.ndarray:
    """array followed by array[repeated], written straight into one new array (a concatenation
    of array[repeated] would hold that copy too: GBs for the pictures)."""
    out = np.empty((len(array) + len(repeated),) + array.shape[1:], array.dtype)
    out[:len(array)] = array
    np.take(array, repeated, axis=0, out=out[len(array):])
    return out


def extra_repeats(config: TrainConfig) -> tuple[int, ...]:
    """How many times per epoch each of extra_folders' training pictures is shown."""
    repeats = config.extra_repeat
    repeats = tuple(repeats) if isinstance(repeats, (tuple, list)) else (repeats,) * len(config.extra_folders)
    if len(repeats) != len(config.extra_folders):
        raise ValueError(f"extra_repeat gives {len(repeats)} counts for {len(config.extra_folders)} extra_folders")
    if any(not isinstance(r, int) or isinstance(r, bool) or r < 1 for r in repeats):
        raise ValueError(f"extra_repeat must be whole numbers >= 1, got {config.extra_repeat!r}")
    return repeats


def _keep_visible(slice_: SODataset, split: str, visibility: str, cut_share: float = 1.0) -> np.ndarray:
    """The positives of a dataset slice's split that `visibility` trains on (all where "all");
    of the cut ones it keeps, a fixed draw of `cut_share` (TrainConfig.cut_share)."""
    if not 0.0 < cut_share <= 1.0:
        raise ValueError(f"cut_share must lie in (0, 1], got {cut_share}")
    scenes = slice_.scenes[slice_.split_slices[split]]
    if visibility not in NEXT_STONE_VISIBILITY:
        return np.ones(len(scenes), dtype=bool)
    keep = np.array([sc.get("visibility", "whole") in NEXT_STONE_VISIBILITY[visibility] for sc in scenes], dtype=bool)
    if visibility == "whole_or_nearly_cut":
        keep &= _nearly_whole(slice_, scenes)
    if cut_share < 1.0:
        # drawn per dataset seed and split, so every run of a preset trains on the same pictures
        draw = np.random.default_rng([int(slice_.index.get("seed", 0)), list(SPLITS).index(split)])
        keep &= ~_next_stone_cut(slice_, split) | (draw.random(len(scenes)) < cut_share)
    return keep


def _next_stone_cut(slice_: SODataset, split: str) -> np.ndarray:
    """Per scene of the split, whether the picture's lower edge cuts its next stone."""
    return np.array([sc.get("visibility", "whole") == "cut" for sc in slice_.scenes[slice_.split_slices[split]]], bool)


def nearly_cut(slice_: SODataset, split: str) -> np.ndarray:
    """Per scene of the split, whether its next stone is cut, by at most BOUNDARY_ZONE_PX: the
    pictures visibility "whole_or_nearly_cut" adds to the whole ones."""
    return _keep_visible(slice_, split, "whole_or_nearly_cut") & _next_stone_cut(slice_, split)


def _nearly_whole(slice_: SODataset, scenes: list[dict]) -> np.ndarray:
    """Per scene, whether its next stone is whole or cut by at most BOUNDARY_ZONE_PX (the
    dataset's renderer places the record's camera; ~0.2 ms a scene)."""
    from atrias_perception.dataset import BOUNDARY_ZONE_PX, PRESETS, SceneRenderer

    preset = slice_.index.get("preset")
    if preset not in PRESETS:
        raise ValueError(f"{slice_.directory}: dataset preset {preset!r} unknown: the cut depth needs its camera")
    renderer = SceneRenderer(PRESETS[preset])
    keep = np.ones(len(scenes), dtype=bool)
    for i, scene in enumerate(scenes):
        if scene.get("visibility", "whole") == "cut":
            row = renderer.near_edge_row(json.loads(json.dumps(scene)), 2)
            keep[i] = row is not None and row <= BOUNDARY_ZONE_PX
    return keep


def with_extra_folders(out: TrainingData, config: TrainConfig) -> TrainingData:
    """Adds each folder's pictures (repeated) to the training set; its last extra_val validate.
    The validation records keep the two sources apart (validate's val_extra figures)."""
    from atrias_perception import image_folder

    extra_train, extra_val = [], []
    for folder in config.extra_folders:
        if not (Path(folder) / image_folder.LABELS_FILE).exists():
            # a dataset of shards (a slice such as sod-4-walk-snow): its train split trains, its val
            # split validates, and its test split stays unseen
            # downsampled shard by shard as it loads: 100,000 full-size pictures are 10 GB
            slice_ = SODataset(Path(folder), downsample=config.downsample)
            for split, into in (("train", extra_train), ("val", extra_val)):
                images, labels = slice_.split(split)
                keep = _keep_visible(slice_, split, config.visibility, config.cut_share)
                into.append((images[keep], labels[keep].astype(np.float32), slice_.poses(split)[keep],
                             _next_stone_cut(slice_, split)[keep]))
            del slice_, images  # the parts kept are copies
            gc.collect()
            continue
        images, labels, poses, _ = image_folder.load(Path(folder), pose_inputs=config.pose_inputs)
        # the pose numbers this network does not read need not be in the folder (NaN, never read)
        width = len(image_folder.POSE_COLUMNS)
        poses = np.hstack([np.zeros((len(labels), 0), np.float32) if poses is None else poses,
                           np.full((len(labels), width - config.pose_inputs), np.nan, np.float32)])
        images = downsample_images(images, config.downsample)
        if len(labels) <= config.extra_val:
            raise ValueError(f"{folder}: {len(labels)} pictures, fewer than extra_val {config.extra_val} + 1")
        cut = len(labels) - config.extra_val
        # a folder says nothing of cut stones (the Blender slices hold whole ones only): squared, as before
        extra_train.append((images[:cut], labels[:cut].astype(np.float32), poses[:cut], np.zeros(cut, bool)))
        extra_val.append((images[cut:], labels[cut:].astype(np.float32), poses[cut:], None))
    repeats = extra_repeats(config)
    shown = [part for part, repeat in zip(extra_train, repeats) for _ in range(repeat)]
    out.train_x = np.concatenate([out.train_x] + [x for x, _, _, _ in shown])
    out.train_y = np.concatenate([out.train_y] + [y for _, y, _, _ in shown])
    out.train_pose = np.concatenate([out.train_pose] + [p for _, _, p, _ in shown])
    out.train_cut = np.concatenate([out.train_cut] + [c for _, _, _, c in shown])
    out.extra_val_from = len(out.val_x)
    out.val_x = np.concatenate([out.val_x] + [x for x, _, _, _ in extra_val])
    out.val_y = np.concatenate([out.val_y] + [y for _, y, _, _ in extra_val])
    out.val_pose = np.concatenate([out.val_pose] + [p for _, _, p, _ in extra_val])
    added = ", ".join(f"{len(y)} x {r} from {f}" for (_, y, _, _), r, f in zip(extra_train, repeats, config.extra_folders))
    print(f"added {added}; {sum(len(y) for _, y, _, _ in extra_val)} of theirs validate")
    return out


def initial_model(config: TrainConfig, network: dict, data: SODataset, training: TrainingData) -> torch.nn.Module:
    seeing = config.architecture == "coord_seeing"
    model = build_network(config.architecture, network, *training.train_x.shape[1:3]).to(memory_format=torch.channels_last)
    with torch.no_grad():
        # Start the output at the mean label: Adam moves each weight by ~lr per step, so at
        # lr 1e-4 a zero-initialised bias would need ~5e5 steps to reach ~50 cm.
        model.output.bias[0] = float(np.nanmean(training.train_y) * CM)
    if config.init_from:
        state = torch.load(config.init_from, map_location="cpu", weights_only=True)
        # what the network started from reads: a shipped file says; a run's best_model.pt is its preset's
        init_target = state.get("metadata", {}).get("train_config", {}).get("target", config.init_target)
        state = state.get("state_dict", state)  # a best_model.pt, or a shipped weights file
        if config.pose_inputs:
            state = model.widen_for_pose(state)  # a network without pose inputs starts this one
        missing, _ = model.load_state_dict(state, strict=not seeing)
        print(f"initialised from {config.init_from}" + (f" ({len(missing)} tensors of the seeing heads new)" if missing else ""))
        if config.target != init_target and config.target in LATER_STONES:
            # a network that found a nearer stone, shifted by the mean step to this target's
            start = (data.split("train")[1] if init_target == "next"
                     else data.later_stone_split("train", init_target)[1])
            with torch.no_grad():
                model.output.bias[0] += float((np.mean(training.train_y) - np.nanmean(start)) * CM)
    if seeing and config.init_heads_from:
        model.seeing.load_state_dict(torch.load(config.init_heads_from, map_location="cpu", weights_only=True)["state_dict"])
        print(f"seeing heads initialised from {config.init_heads_from}")
    return model


def make_scheduler(optimizer, config: TrainConfig, batches_per_epoch: int):
    if config.schedule == "cosine":  # stepped per batch
        return torch.optim.lr_scheduler.LambdaLR(
            optimizer, lambda i: 0.5 * (1 + math.cos(math.pi * min(i / (config.epochs * batches_per_epoch), 1.0))))
    return torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=config.lr_decay)  # stepped per epoch


def train_epoch(model, optimizer, scheduler, training: TrainingData, config: TrainConfig, rng: np.random.Generator,
                epoch: int) -> list[float]:
    """One pass over the training images in a random order; returns the batch losses."""
    from tqdm import tqdm

    seeing = config.architecture == "coord_seeing"
    model.train()
    order = rng.permutation(len(training.train_x))
    losses = []
    bar = tqdm(range(0, len(order) - config.batch_size + 1, config.batch_size), desc=f"epoch {epoch + 1}/{config.epochs}",
               unit="batch", file=sys.stdout, mininterval=5)
    for start in bar:
        idx = np.sort(order[start:start + config.batch_size])
        batch = training.train_x[idx]
        if config.flip:
            mirror_half(batch, rng)
        images = photometric_jitter(to_tensor(batch), config.photometric, rng)
        target = torch.from_numpy(training.train_y[idx] * CM)
        poses = None if training.train_pose is None else training.train_pose[idx]
        poses = jitter_forward_offset(poses, config.pose_jitter_m, rng)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=config.bf16):
            out = forward(model, images, poses).float()
        if seeing:
            from atrias_perception.seeing import head_losses

            known = torch.isfinite(target)
            classify, further = head_losses(out[:, 2:], torch.from_numpy(training.train_in_view[idx]),
                                            torch.from_numpy(training.train_further[idx] * CM), training.negative_weight)
            loss = loss_terms(out[known], target[known], config.loss) + classify + 0.01 * further
        else:
            cut = None if training.train_cut is None else torch.from_numpy(training.train_cut[idx])
            loss = loss_terms(out, target, config.loss, cut, config.cut_huber_cm, config.cut_fits_variance)
        reg = config.l2_dense * sum((w.float() ** 2).sum() for w in model.dense_weights())
        optimizer.zero_grad(set_to_none=True)
        (loss + reg).backward()
        optimizer.step()
        if config.schedule == "cosine":
            scheduler.step()
        losses.append(loss.item())
        if len(losses) % 20 == 0:
            bar.set_postfix(loss=f"{np.mean(losses[-20:]):.3f}")
    if config.schedule != "cosine":
        scheduler.step()
    return losses


def validate(model, training: TrainingData, config: TrainConfig) -> tuple[dict, dict]:
    """(Table II of the validation images, the log record's validation fields)."""
    pred, sigma = predict(model, training.val_x, poses=training.val_pose)  # float32: the figure evaluation reports
    val = error_table(pred, training.val_y)
    record = {"val_mean_cm": val["mean_cm"], "val_max_cm": val["max_cm"], "val_pct_above_5cm": val["pct_above_5cm"]}
    cut = training.extra_val_from
    if cut is not None and cut < len(pred):
        record["val_dataset_mean_cm"] = error_table(pred[:cut], training.val_y[:cut])["mean_cm"]
        record["val_extra_mean_cm"] = error_table(pred[cut:], training.val_y[cut:])["mean_cm"]
    if sigma is not None:
        record["val_sigma_ratio_rms"] = float(np.sqrt(np.mean(((pred - training.val_y) / sigma) ** 2)))
    if training.val_seeing is not None:
        from atrias_perception.seeing import output_figures

        images = training.val_seeing[0]
        with torch.no_grad():
            out = torch.cat([model.eval()(to_tensor(images[k:k + 250:]))[:, 2:].float() for k in range(0, len(images), 250)])
        record["val_seeing"] = output_figures(out, *training.val_seeing[1:])
    val["residual_std_m"] = float(np.std(pred - training.val_y))
    return val, record


class Checkpoints:
    """Per-epoch checkpoints in the run folder (the last two kept), resume, and the JSON-lines log."""

    def __init__(self, out_dir: Path):
        self.out_dir = out_dir
        out_dir.mkdir(parents=True, exist_ok=True)
        self.log_path = out_dir / "train_log.jsonl"

    def resume(self, model, optimizer, scheduler):
        """(next epoch, best, rng, resumed file name) from the newest checkpoint, or None."""
        checkpoints = sorted(self.out_dir.glob("checkpoint_epoch_*.pt"))
        if not checkpoints:
            return None
        state = torch.load(checkpoints[-1], map_location="cpu", weights_only=False)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["torch_rng"])
        return state["epoch"] + 1, state["best"], state["rng"], checkpoints[-1].name

    def start_fresh(self):
        if self.log_path.exists():
            self.log_path.unlink()

    def log(self, record: dict):
        print(json.dumps(record), flush=True)
        with open(self.log_path, "a", encoding="utf-8") as log:
            log.write(json.dumps(record) + "\n")

    def save(self, model, optimizer, scheduler, epoch: int, best: dict, rng):
        torch.save({"model": model.state_dict(), "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
                    "epoch": epoch, "best": best, "rng": rng, "torch_rng": torch.get_rng_state()},
                   self.out_dir / f"checkpoint_epoch_{epoch + 1:03d}.pt")
        for old in sorted(self.out_dir.glob("checkpoint_epoch_*.pt"))[:-2]:
            old.unlink()


def train(dataset_dir: Path, out_dir: Path, config: TrainConfig, network: dict, resume: bool,
          weights_out: Path | None = None, limit: int | None = None) -> dict:
    torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    if config.pose_jitter_m and not config.pose_inputs:  # before minutes of loading pictures
        raise ValueError("pose_jitter_m needs a network that reads the pose (pose_inputs >= 1)")
    data = SODataset(dataset_dir)
    # the dataset's pictures are needed past the load only to start a later stone's network
    training = load_training_data(data, config, limit, release_pictures=config.target == "next")
    if config.pose_inputs:
        if config.architecture != "coord":
            raise ValueError("pose inputs exist for the coordinate network only")
        network = {**network, "pose_inputs": config.pose_inputs}
    model = initial_model(config, network, data, training)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    scheduler = make_scheduler(optimizer, config, len(training.train_x) // config.batch_size)
    checkpoints = Checkpoints(out_dir)
    start_epoch = 0
    best = {f"val_{config.select_on}": math.inf}
    resumed = checkpoints.resume(model, optimizer, scheduler) if resume else None
    if resumed is not None:
        start_epoch, best, rng, name = resumed
        print(f"resumed from {name}")
    elif not resume:
        checkpoints.start_fresh()
    print(f"{count_parameters(model):,} trainable parameters; {len(training.train_x)} train / {len(training.val_x)} val images")
    for epoch in range(start_epoch, config.epochs):
        started = time.perf_counter()
        losses = train_epoch(model, optimizer, scheduler, training, config, rng, epoch)
        val, val_record = validate(model, training, config)
        elapsed = time.perf_counter() - started
        checkpoints.log({"epoch": epoch + 1, "train_loss": float(np.mean(losses)), "lr": optimizer.param_groups[0]["lr"],
                         **{k: v for k, v in val_record.items() if k != "val_sigma_ratio_rms" and k != "val_seeing"},
                         "epoch_time_s": elapsed, "images_per_s": len(training.train_x) / elapsed,
                         **{k: v for k, v in val_record.items() if k in ("val_sigma_ratio_rms", "val_seeing")}})
        # The paper tunes for the worst-case error (select_on="max_cm"); the max is noisy, so
        # the coordinate network is picked on the mean.
        if val[config.select_on] < best[f"val_{config.select_on}"]:
            best = {"val_max_cm": val["max_cm"], "val_mean_cm": val["mean_cm"], "epoch": epoch + 1,
                    "val_residual_std_m": val["residual_std_m"]}
            torch.save(model.state_dict(), out_dir / "best_model.pt")
            if weights_out is not None:
                export(out_dir / "best_model.pt", weights_out, network, config, data.index, best, dataset_dir,
                       training.train_x.shape[1:3])
        checkpoints.save(model, optimizer, scheduler, epoch, best, rng)
    kept = out_dir / "best_model.pt"
    if config.bn_recalibrate:
        best, kept = recalibrated(model, kept, training, config, best)
    if weights_out is not None:
        export(kept, weights_out, network, config, data.index, best, dataset_dir, training.train_x.shape[1:3])
    return best


def recalibrated(model, kept: Path, training: TrainingData, config: TrainConfig, best: dict) -> tuple[dict, Path]:
    """The kept epoch with its BatchNorm statistics re-estimated over the training set."""
    model.load_state_dict(torch.load(kept, map_location="cpu", weights_only=True))
    recalibrate_batchnorm(model, training.train_x, config.flip, config.seed, poses=training.train_pose)
    val, _ = validate(model, training, config)
    best = {**best, "val_mean_cm_before_bn_recalibration": best["val_mean_cm"],
            "val_max_cm_before_bn_recalibration": best["val_max_cm"],
            "val_mean_cm": val["mean_cm"], "val_max_cm": val["max_cm"],
            "val_residual_std_m": val["residual_std_m"], "bn_recalibrated": True}
    kept = kept.with_name("best_model_bn_recalibrated.pt")
    torch.save(model.state_dict(), kept)
    print(f"BatchNorm statistics re-estimated on {len(training.train_x)} training images: validation mean "
          f"{best['val_mean_cm_before_bn_recalibration']:.3f} -> {val['mean_cm']:.3f} cm")
    return best, kept


def export(state_path: Path, weights_out: Path, network: dict, config: TrainConfig, index: dict, best: dict,
           dataset_dir: Path, input_hw=(IMAGE_HEIGHT, IMAGE_WIDTH)):
    from atrias_perception.inference import save_weights

    model = build_network(config.architecture, network, *input_hw)
    model.load_state_dict(torch.load(state_path, map_location="cpu", weights_only=True))
    save_weights(model, weights_out, {
        "dataset_version": index["version"], "dataset_preset": index.get("preset"), "dataset_seed": index["seed"],
        "dataset_total": index["total"],
        "dataset_dir": str(dataset_dir), "train_config": dataclasses.asdict(config), "best": best,
        "command": "python -m atrias_perception.train " + " ".join(sys.argv[1:]), "downsample": config.downsample,
    })
    print(f"wrote {weights_out}")


# Named settings. "paper": the paper's network and optimizer at full size (a GPU job in float32;
# ~5 min an epoch under bfloat16 on a CPU that has it).
# "paper_112x75": the shipped baseline, the same network on 2x-downsampled images at 10x the lr
# (at 1e-4 it learns too slowly for the epochs a CPU affords, see docs/perception.md). "coord": the shipped
# estimator (network.CoordStepLengthCNN), trained in four cosine cycles (warm restarts):
# "coord_stage1" (12 epochs from scratch), "coord_stage2" (20 epochs from its best epoch at half
# the peak lr), "coord_stage3" (12 more at a quarter), "coord" (10 at 3e-4 with photometric
# jitter). A preset's "after" names the run it starts from; main() runs (or resumes) that one
# first, recursively.
_WEIGHTS = Path(__file__).with_name("weights")
# What every cycle of the coordinate network shares.
_COORD = {"architecture": "coord", "schedule": "cosine", "batch_size": 64, "l2_dense": 1e-4, "loss": "mse+nll",
          "downsample": 2, "flip": True, "select_on": "mean_cm"}
BLENDER_SHARE_REPEATS = (1, 3, 8)  # `make share-study`: the Blender slice's repeats per epoch
def _blender_round(init_from: str, slices: int, repeat: int) -> dict:
    """One more round of the renderer-robust network from `init_from`'s weights: 3 cosine epochs at
    1e-4 beside both 61,000-scene sod-6 draws (once an epoch) and the first `slices` Blender slices
    (`repeat` times each), the pictures it misreads by more than 2 cm twice more. slices=0: the sod-6
    draws alone (a comparison that needs no Blender render)."""
    blender = tuple(f"data/sod_blender_train{n if n > 1 else ''}" for n in range(1, slices + 1))
    return {**_COORD, "pose_inputs": 3, "lr": 1e-4, "epochs": 3, "photometric": 0.2, "bn_recalibrate": True,
            "visibility": "whole", "init_from": str(_WEIGHTS / f"{init_from}_cnn_112x75.pt"),
            "extra_folders": ("data/sod_more", "data/sod_more2") + blender,
            "extra_repeat": (1, 1) + (repeat,) * slices, "extra_val": 400, "hard_repeat": 2, "hard_threshold_cm": 2.0}


PRESETS = {
    "paper": {"architecture": "paper", "lr": 1e-4, "lr_decay": 0.93, "batch_size": 50, "l2_dense": 0.01, "loss": "mse",
              "downsample": 1, "epochs": 20},
    # the same on sod-4 (data/sod4, `make dataset-sod4`), the distribution nearest the paper's SOD
    "paper_sod4": {"architecture": "paper", "lr": 1e-4, "lr_decay": 0.93, "batch_size": 50, "l2_dense": 0.01,
                   "loss": "mse", "downsample": 1, "epochs": 20},
    "paper_112x75": {"architecture": "paper", "lr": 1e-3, "lr_decay": 0.75, "batch_size": 50, "l2_dense": 0.01,
                     "loss": "mse", "downsample": 2, "epochs": 8},
    "coord_stage1": {**_COORD, "lr": 2e-3, "epochs": 12},
    "coord_stage2": {**_COORD, "lr": 1e-3, "epochs": 20, "after": "coord_stage1"},
    "coord_stage3": {**_COORD, "lr": 5e-4, "epochs": 12, "after": "coord_stage2"},
    "coord": {**_COORD, "lr": 3e-4, "epochs": 10, "photometric": 0.2, "bn_recalibrate": True, "after": "coord_stage3"},
    # the shipped coordinate network with the seeing heads (started from their frozen-trunk
    # training, `make train-seeing`), trained together on sod-4's positives and negatives
    # the second look: the coordinate network, started from the shipped one, taught the stone
    # after the next (what the next picture fuses with its own look, estimator.LookFusion)
    "second_look": {**_COORD, "target": "next_but_one", "lr": 3e-4, "epochs": 12, "photometric": 0.2,
                    "bn_recalibrate": True, "init_from": str(_WEIGHTS / "coord_cnn_112x75.pt")},
    # sod-5 (camera offsets to 0.30 m, cut next stones as positives): the shipped network
    # fine-tuned on it with the camera pose (forward, up) beside the image, since a stone cut by
    # the lower edge is the next stone after a short step and the stance stone after a long one.
    # "coord_wide", the same without the pose, was stopped after one epoch (3.0 cm on sod-5's
    # wholly visible validation stones, against 1.4 for the network it started from).
    "coord_wide": {**_COORD, "lr": 3e-4, "epochs": 8, "photometric": 0.2, "bn_recalibrate": True,
                   "init_from": str(_WEIGHTS / "coord_cnn_112x75.pt")},
    "coord_pose": {**_COORD, "pose_inputs": 2, "lr": 3e-4, "epochs": 6, "photometric": 0.2, "bn_recalibrate": True,
                   "init_from": str(_WEIGHTS / "coord_cnn_112x75.pt")},
    # sod-6 (a random look on every picture, the widened texture pool), from the shipped network,
    # on wholly visible next stones. Without the pose (`coord_looks`, stopped after 3 of 6
    # epochs at 3.6 cm on the validation stones, flat from epoch 2 and alike at every camera
    # offset, shadow or texture): random texture scale takes away the ground's grain as a ruler,
    # and the image alone leaves the camera height (0.8-1.2 m, +-20 % of every distance) open; the
    # walks know it from the encoders, so `coord_looks_pose` reads it beside the image.
    "coord_looks": {**_COORD, "lr": 3e-4, "epochs": 6, "photometric": 0.2, "bn_recalibrate": True,
                    "init_from": str(_WEIGHTS / "coord_cnn_112x75.pt"), "visibility": "whole"},
    "coord_looks_pose": {**_COORD, "pose_inputs": 2, "lr": 3e-4, "epochs": 6, "photometric": 0.2,
                         "bn_recalibrate": True, "init_from": str(_WEIGHTS / "coord_cnn_112x75.pt"),
                         "visibility": "whole"},
    # then the Blender slice mixed in (`make dataset-blender-train`: 2,000 pictures at 8 samples,
    # the first 1,600 each 3 times per epoch, a sixth of what an epoch sees; the last 400
    # validate) for 3 more epochs at half the peak lr
    "coord_mix": {**_COORD, "pose_inputs": 2, "lr": 1.5e-4, "epochs": 3, "photometric": 0.2, "bn_recalibrate": True,
                  "after": "coord_looks_pose", "visibility": "whole",
                  "extra_folders": ("data/sod_blender_train",), "extra_repeat": 3, "extra_val": 400},
    # a warm restart of the same mix, longer (an epoch takes ~1 min on 2 idle cores at 112 x 75)
    "coord_mix2": {**_COORD, "pose_inputs": 2, "lr": 4e-4, "epochs": 16, "photometric": 0.2, "bn_recalibrate": True,
                   "after": "coord_mix", "visibility": "whole",
                   "extra_folders": ("data/sod_blender_train",), "extra_repeat": 3, "extra_val": 400},
    # and once more (once shipped as inference.MIX_WEIGHTS)
    "coord_mix3": {**_COORD, "pose_inputs": 2, "lr": 3e-4, "epochs": 20, "photometric": 0.2, "bn_recalibrate": True,
                   "after": "coord_mix2", "visibility": "whole",
                   "extra_folders": ("data/sod_blender_train",), "extra_repeat": 3, "extra_val": 400},
    # The Blender share chosen by validation (`make share-study`): from coord_mix3, the same
    # short budget at 1, 3 and 8 repeats of the Blender slice per epoch (5 %, 14 % and 30 % of an
    # epoch's pictures); the lowest sum of the sod-6 and Blender validation means wins.
    **{f"coord_mix_share{repeat}": {**_COORD, "pose_inputs": 2, "lr": 1.5e-4, "epochs": 3, "photometric": 0.2,
                                    "bn_recalibrate": True, "after": "coord_mix3", "visibility": "whole",
                                    "extra_folders": ("data/sod_blender_train",), "extra_repeat": repeat,
                                    "extra_val": 400}
       for repeat in BLENDER_SHARE_REPEATS},
    # a fifth warm restart at the share the study chose (8 repeats: sod-6 2.228 / Blender 3.365
    # cm against 2.219 / 3.456 at 3 and 2.218 / 3.498 at 1)
    "coord_mix4": {**_COORD, "pose_inputs": 2, "lr": 3e-4, "epochs": 16, "photometric": 0.2, "bn_recalibrate": True,
                   "after": "coord_mix3", "visibility": "whole",
                   "extra_folders": ("data/sod_blender_train",), "extra_repeat": 8, "extra_val": 400},
    # more Blender (`make dataset-blender-train2`: 4,000 more pictures), at about the share the
    # study chose (5,200 distinct pictures x 2: 28 % of an epoch); the first slice's last 400
    # and the new one's last 400 validate
    "coord_mix5": {**_COORD, "pose_inputs": 2, "lr": 3e-4, "epochs": 12, "photometric": 0.2, "bn_recalibrate": True,
                   "after": "coord_mix4", "visibility": "whole",
                   "extra_folders": ("data/sod_blender_train", "data/sod_blender_train2"), "extra_repeat": 2,
                   "extra_val": 400},
    # coord_mix5 with the camera's pitch as a third pose input (its weights for the pitch start at
    # zero): on sod-6's test split coord_mix5's signed error follows the +-2 deg torso pitch jitter
    # at 1.26 cm per degree (docs/perception.md), which the encoders and the IMU measure
    "coord_pitch": {**_COORD, "pose_inputs": 3, "lr": 3e-4, "epochs": 6, "photometric": 0.2, "bn_recalibrate": True,
                    "init_from": str(_WEIGHTS / "coord_mix5_cnn_112x75.pt"), "visibility": "whole"},
    # a warm restart, longer: coord_pitch's validation mean fell 1.93 -> 1.52 cm in its 6 epochs
    "coord_pitch2": {**_COORD, "pose_inputs": 3, "lr": 3e-4, "epochs": 10, "photometric": 0.2, "bn_recalibrate": True,
                     "after": "coord_pitch", "visibility": "whole"},
    # and the Blender slice mixed in again at the share the study chose (`make dataset-blender-train`:
    # 1,600 pictures x 8, 34 % of an epoch; its last 400 validate): coord_pitch and coord_pitch2
    # trained on sod-6 alone, and the Blender test split read 1.86 cm against 1.12 on MuJoCo's
    # render of the same scenes. The peak lr at two thirds of coord_pitch2's: a shorter cycle.
    "coord_pitch_mix": {**_COORD, "pose_inputs": 3, "lr": 2e-4, "epochs": 10, "photometric": 0.2,
                        "bn_recalibrate": True, "after": "coord_pitch2", "visibility": "whole",
                        "extra_folders": ("data/sod_blender_train",), "extra_repeat": 8, "extra_val": 400},
    # coord_pitch_mix's error tail is the field of view's edges (docs/perception.md, "The tail"):
    # 52 of sod-6's 5,099 whole test pictures above 5 cm hold 13 % of its mean, near stones read
    # long and far ones short. A warm restart from the shipped file with the pictures it misreads
    # by more than 2 cm twice more, and both Blender slices (5,200 distinct pictures x 3, ~a third
    # of an epoch, the share the study chose)
    "coord_pitch_hard": {**_COORD, "pose_inputs": 3, "lr": 1.5e-4, "epochs": 10, "photometric": 0.2,
                         "bn_recalibrate": True, "visibility": "whole",
                         "init_from": str(_WEIGHTS / "coord_pitch_mix_cnn_112x75.pt"),
                         "extra_folders": ("data/sod_blender_train", "data/sod_blender_train2"), "extra_repeat": 3,
                         "extra_val": 400, "hard_repeat": 2, "hard_threshold_cm": 2.0},
    # coord_pitch_hard reads its own training pictures at 0.43 cm and sod-6's test split at 1.07
    # (no training picture above 2.5 cm, 57 test ones above 5): it has learnt its 28,900 scenes
    # rather than the task. A warm restart with 61,000 more whole scenes of sod-6's distribution
    # (`make dataset-more`: another seed, once per epoch), both Blender slices 5 times (a fifth
    # of an epoch) and the pictures coord_pitch_hard misreads by more than 2 cm twice more
    "coord_pitch_more": {**_COORD, "pose_inputs": 3, "lr": 1.5e-4, "epochs": 10, "photometric": 0.2,
                         "bn_recalibrate": True, "visibility": "whole",
                         "init_from": str(_WEIGHTS / "coord_pitch_hard_cnn_112x75.pt"),
                         "extra_folders": ("data/sod_more", "data/sod_blender_train", "data/sod_blender_train2"),
                         "extra_repeat": (1, 5, 5), "extra_val": 400, "hard_repeat": 2, "hard_threshold_cm": 2.0},
    # coord_pitch_more's validation and test means fell by a third with the 61,000 scenes: once
    # more from it with 61,000 more (`make dataset-more2`, a third seed), 8 epochs (session 27
    # stopped it after 6; session 28 resumed it to 8, and it kept epoch 5, BatchNorm re-estimated)
    "coord_pitch_more2": {**_COORD, "pose_inputs": 3, "lr": 1.5e-4, "epochs": 8, "photometric": 0.2,
                          "bn_recalibrate": True, "visibility": "whole",
                          "init_from": str(_WEIGHTS / "coord_pitch_more_cnn_112x75.pt"),
                          "extra_folders": ("data/sod_more", "data/sod_more2", "data/sod_blender_train",
                                            "data/sod_blender_train2"),
                          "extra_repeat": (1, 1, 5, 5), "extra_val": 400, "hard_repeat": 2, "hard_threshold_cm": 2.0},
    # Blender's pictures are the ones still read confidently wrong: coord_pitch_more2 once more
    # beside a third Blender slice (`make dataset-blender-train3`), 3 cosine epochs at 1e-4 (session 28;
    # shipped in session 29, then replaced by coord_pitch_more4 the same session, and that by
    # coord_pitch_more5 in session 30)
    "coord_pitch_more3": _blender_round("coord_pitch_more2", slices=3, repeat=5),
    # coord_pitch_more3 cut Blender's validation mean by a sixth with 4,000 more Blender pictures:
    # once more beside a fourth slice (`make dataset-blender-train4`), the same schedule (session 29)
    "coord_pitch_more4": _blender_round("coord_pitch_more3", slices=4, repeat=5),
    # and once more beside a fifth slice (`make dataset-blender-train5`), the same schedule (session 29; shipped in 30).
    # Each slice 3 times, not 5: with five slices x 5 (copies) the run outgrew 24 GB and was killed
    "coord_pitch_more5": _blender_round("coord_pitch_more4", slices=5, repeat=3),
    # session 31: the every-picture maxima are of stones that stand out (`make eval-contrast`), so
    # once more on the same pictures with the ones coord_pitch_more5 misreads by more than 2 cm 8
    # times more, not 2 (no new slice: the CPU hours went to the paper's network). The hard pass runs on
    # the epoch's pictures after the slices are repeated, so a misread Blender picture comes 3 x 9 times
    # an epoch, as with 2 it came 3 x 3 (the same weighting as before, scaled)
    "coord_pitch_more6": {**_blender_round("coord_pitch_more5", slices=5, repeat=3), "hard_repeat": 8},
    # once more on coord_pitch_more5's pictures, its forward-offset input moved by up to 3 cm per
    # picture (session 32: the pictures it misreads are those whose reading follows that input;
    # 3 cm stays well inside the 15 cm shortest step, so the next stone is still told from the stance one)
    "coord_pitch_more7": {**_blender_round("coord_pitch_more5", slices=5, repeat=3), "pose_jitter_m": 0.03},
    # once more from coord_pitch_more7 with the cut next stones of the three sod-6 draws too (26,578
    # pictures; their label is the stone's centre, as recorded). Session 32: half the pictures read
    # more than 10 cm off are whole stones a few pixels above the bottom edge, read as the stone
    # after them, as cut ones are by a network that never saw a cut stone labelled. The hard pass
    # runs over them too, so the cut pictures coord_pitch_more7 misreads come 3 times an epoch
    # (session 33: the border's misreads ended, the whole-picture means doubled; not shipped, docs/perception.md)
    "coord_pitch_more8": {**_blender_round("coord_pitch_more7", slices=5, repeat=3), "pose_jitter_m": 0.03,
                          "visibility": "whole_or_cut"},
    # session 34: the same with only the nearly whole cut stones (cut by at most 5 px, the boundary
    # zone's width), whose centre the picture does settle: coord_pitch_more8's deeply cut ones
    # doubled every whole-picture mean
    "coord_pitch_more9": {**_blender_round("coord_pitch_more7", slices=5, repeat=3), "pose_jitter_m": 0.03,
                          "visibility": "whole_or_nearly_cut"},
    # the control for coord_pitch_more8 and more9: coord_pitch_more7's recipe once more, from it
    "coord_pitch_more10": {**_blender_round("coord_pitch_more7", slices=5, repeat=3), "pose_jitter_m": 0.03},
    # the dose: coord_pitch_more9 with a quarter of its nearly cut stones (session 34: the cost on whole
    # pictures grew with the count of cut stones, 0.025-0.027 cm per 1,000 at either depth)
    "coord_pitch_more11": {**_blender_round("coord_pitch_more7", slices=5, repeat=3), "pose_jitter_m": 0.03,
                           "visibility": "whole_or_nearly_cut", "cut_share": 0.25},
    # session 35: coord_pitch_more9 with the nearly cut stones' loss bounded (Huber, 2 cm wide). At
    # coord_pitch_more7's weights they are read 11.6 cm off on average, so squared, the one or two of
    # them in a batch of 64 outweigh the rest: the cost on whole pictures may be that pull (the pair
    # below halved it on the sod-6 draws alone; docs/perception.md)
    "coord_pitch_more12": {**_blender_round("coord_pitch_more7", slices=5, repeat=3), "pose_jitter_m": 0.03,
                           "visibility": "whole_or_nearly_cut", "cut_huber_cm": 2.0},
    # the same pair on the three sod-6 draws alone (no Blender slice: a new machine renders the five
    # slices in ~2 h): coord_pitch_more9 and coord_pitch_more12 without them, judged on the MuJoCo sets
    "coord_pitch_more13": {**_blender_round("coord_pitch_more7", slices=0, repeat=3), "pose_jitter_m": 0.03,
                           "visibility": "whole_or_nearly_cut"},
    "coord_pitch_more14": {**_blender_round("coord_pitch_more7", slices=0, repeat=3), "pose_jitter_m": 0.03,
                           "visibility": "whole_or_nearly_cut", "cut_huber_cm": 2.0},
    # and a narrower bound (0.5 cm: no more pull than a whole picture's mean error): does the rest of the cost go?
    "coord_pitch_more15": {**_blender_round("coord_pitch_more7", slices=0, repeat=3), "pose_jitter_m": 0.03,
                           "visibility": "whole_or_nearly_cut", "cut_huber_cm": 0.5},
    # session 36: coord_pitch_more14 with the cut stones out of the variance head's term: they had
    # widened its range, and so the decline limit, on the whole pictures too
    "coord_pitch_more16": {**_blender_round("coord_pitch_more7", slices=0, repeat=3), "pose_jitter_m": 0.03,
                           "visibility": "whole_or_nearly_cut", "cut_huber_cm": 2.0, "cut_fits_variance": False},
    # and over 6 epochs rather than 3: is the rest of the cost the short schedule's transient?
    "coord_pitch_more17": {**_blender_round("coord_pitch_more7", slices=0, repeat=3), "pose_jitter_m": 0.03,
                           "visibility": "whole_or_nearly_cut", "cut_huber_cm": 2.0, "cut_fits_variance": False,
                           "epochs": 6},
    # the same with the five Blender slices (coord_pitch_more12's pictures): the round the ship rule
    # can judge, for a machine that has rendered them (not trained yet)
    "coord_pitch_more18": {**_blender_round("coord_pitch_more7", slices=5, repeat=3), "pose_jitter_m": 0.03,
                           "visibility": "whole_or_nearly_cut", "cut_huber_cm": 2.0, "cut_fits_variance": False,
                           "epochs": 6},
    # the second look on sod-6: the shipped second look fine-tuned on sod-6's random looks and
    # widened texture pool (the walks' pictures get a random look when the estimator is coord_mix)
    "second_look_looks": {**_COORD, "target": "next_but_one", "lr": 3e-4, "epochs": 5, "photometric": 0.2,
                          "bn_recalibrate": True, "init_from": str(_WEIGHTS / "second_look_cnn_112x75.pt")},
    # not trained yet (this session's CPU went to coord_pose): the second look with the pose inputs
    "second_look_pose": {**_COORD, "pose_inputs": 2, "target": "next_but_one", "lr": 3e-4, "epochs": 5,
                         "photometric": 0.2, "bn_recalibrate": True,
                         "init_from": str(_WEIGHTS / "second_look_cnn_112x75.pt")},
    # the walking estimator once more, on 43,350 fresh scenes of the walks' own distribution
    # (`make dataset-walk`: sod-4's look, the foot anywhere within 6 cm of the stance stone's
    # centre), at a tenth of coord's first peak lr
    "coord_walk": {**_COORD, "lr": 2e-4, "epochs": 10, "photometric": 0.2, "bn_recalibrate": True,
                   "init_from": str(_WEIGHTS / "coord_cnn_112x75.pt")},
    # the second look once more, on the walks' own distribution (the same 43,350 scenes as
    # coord_walk, 80 % of them with the stone after the next wholly in view): a warm restart from
    # the shipped second look, whose validation mean was still falling when its schedule ended
    "second_look_walk": {**_COORD, "target": "next_but_one", "lr": 2e-4, "epochs": 12, "photometric": 0.2,
                         "bn_recalibrate": True, "init_from": str(_WEIGHTS / "second_look_cnn_112x75.pt")},
    # the walking estimator once more, beside a slice on its worst background (`make
    # dataset-walk-snow`: its 7,225 training pictures take snow from a twelfth of an epoch to a
    # fifth): a short warm restart at half coord_walk's lr
    "coord_walk_snow": {**_COORD, "lr": 1e-4, "epochs": 4, "photometric": 0.2, "bn_recalibrate": True,
                        "init_from": str(_WEIGHTS / "coord_walk_cnn_112x75.pt"), "extra_folders": ("data/sod_walk_snow",)},
    # the walking estimator on sod-4-walk-wide (camera offsets to 0.30 m, cut and hidden next
    # stones kept, each picture labelled with its first wholly visible stone): a short warm restart
    # coord_walk's own error tail: a warm restart on sod-4-walk with the pictures it misreads by more
    # than 2 cm shown four times an epoch
    "coord_walk_hard": {**_COORD, "lr": 1e-4, "epochs": 3, "photometric": 0.2, "bn_recalibrate": True,
                        "init_from": str(_WEIGHTS / "coord_walk_cnn_112x75.pt"), "hard_repeat": 3, "hard_threshold_cm": 2.0},
    # the same once more, from coord_walk_hard and the pictures it still misreads
    "coord_walk_hard2": {**_COORD, "lr": 1e-4, "epochs": 3, "photometric": 0.2, "bn_recalibrate": True,
                         "init_from": str(_WEIGHTS / "coord_walk_hard_cnn_112x75.pt"), "hard_repeat": 3,
                         "hard_threshold_cm": 2.0},
    # coord_walk_hard2 on twice the pictures: sod-4-walk beside a second draw of it (`make
    # dataset-walk2`, another seed), with the pictures it misreads by more than 2 cm across both
    # shown four times an epoch (on the new draw those are misreadings of pictures it never saw)
    "coord_walk_more": {**_COORD, "lr": 1e-4, "epochs": 3, "photometric": 0.2, "bn_recalibrate": True,
                        "init_from": str(_WEIGHTS / "coord_walk_hard2_cnn_112x75.pt"), "hard_repeat": 3,
                        "hard_threshold_cm": 2.0, "extra_folders": ("data/sod_walk2",)},
    # coord_walk_more beside a slice on its worst background (`make dataset-walk-snow`), the
    # misreadings across all three repeated: a short warm restart (session 17, measured, not shipped)
    "coord_walk_more_snow": {**_COORD, "lr": 1e-4, "epochs": 2, "photometric": 0.2, "bn_recalibrate": True,
                             "init_from": str(_WEIGHTS / "coord_walk_more_cnn_112x75.pt"), "hard_repeat": 3,
                             "hard_threshold_cm": 2.0, "extra_folders": ("data/sod_walk2", "data/sod_walk_snow")},
    # coord_walk_more on pictures it never saw: sod-4-walk beside a third draw (`make
    # dataset-walk3`), its misreadings across both repeated; two cosine epochs (session 18)
    "coord_walk_more3": {**_COORD, "lr": 1e-4, "epochs": 2, "photometric": 0.2, "bn_recalibrate": True,
                         "init_from": str(_WEIGHTS / "coord_walk_more_cnn_112x75.pt"), "hard_repeat": 3,
                         "hard_threshold_cm": 2.0, "extra_folders": ("data/sod_walk3",)},
    "coord_walk_wide": {**_COORD, "lr": 1.5e-4, "epochs": 6, "photometric": 0.2, "bn_recalibrate": True,
                        "init_from": str(_WEIGHTS / "coord_walk_cnn_112x75.pt")},
    # the mount study (docs/choices.md): both walking networks, a short warm restart each on
    # sod-4-walk-back (`make dataset-walk-back`: camera offsets of the built mount and of one
    # 0.10 m further back, whose pictures leave fewer next stones cut at 0.30-0.90 m)
    "coord_walk_back": {**_COORD, "lr": 1e-4, "epochs": 4, "photometric": 0.2, "bn_recalibrate": True,
                        "init_from": str(_WEIGHTS / "coord_walk_cnn_112x75.pt")},
    "second_look_walk_back": {**_COORD, "target": "next_but_one", "lr": 1e-4, "epochs": 4, "photometric": 0.2,
                              "bn_recalibrate": True, "init_from": str(_WEIGHTS / "second_look_walk_cnn_112x75.pt")},
    # the walks' second look on sod-4-walk-wide (every scene kept, next stones cut or below the
    # picture among them): the stops at 0.30-0.90 m follow a picture whose next stone was cut and
    # whose second look then read the stone after the one it names (docs/choices.md); sod-4-walk's
    # second look never saw a cut next stone. A short warm restart (session 18)
    "second_look_walk_wide": {**_COORD, "target": "next_but_one", "lr": 1e-4, "epochs": 4, "photometric": 0.2,
                              "bn_recalibrate": True, "init_from": str(_WEIGHTS / "second_look_walk_cnn_112x75.pt")},
    # the same without the pictures whose next stone is below the picture: there the stone after
    # it is the first one seen, which a picture alone cannot tell from a whole next stone's (the
    # first run read whole ones 6.0 cm off against 1.8); the walks' fusion takes the first look
    # for that stone there (LookFusion, first_look_past_hidden)
    "second_look_walk_cut": {**_COORD, "target": "next_but_one", "visibility": "whole_or_cut", "lr": 1e-4, "epochs": 4,
                             "photometric": 0.2, "bn_recalibrate": True,
                             "init_from": str(_WEIGHTS / "second_look_walk_cnn_112x75.pt")},
    # the third look (session 15): camera -> the stone after the next but one, for the steps
    # whose own and previous pictures both have the next stone cut or hidden (the stops at
    # 0.30-0.90 m, docs/choices.md); a warm restart from the walks' second look
    "third_look_walk": {**_COORD, "target": "next_but_two", "lr": 2e-4, "epochs": 5, "photometric": 0.2,
                        "bn_recalibrate": True, "init_from": str(_WEIGHTS / "second_look_walk_cnn_112x75.pt")},
    "coord_seeing": {**_COORD, "architecture": "coord_seeing", "lr": 1e-4, "epochs": 4, "photometric": 0.2,
                     "bn_recalibrate": True, "init_from": str(_WEIGHTS / "coord_cnn_112x75.pt"),
                     "init_heads_from": str(_WEIGHTS / "seeing_heads_112x75.pt")},
}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", choices=sorted(PRESETS), default="coord")
    parser.add_argument("--data", type=Path, default=Path("data/sod"))
    parser.add_argument("--out", type=Path, default=None, help="checkpoints and log (default data/train/<preset>)")
    parser.add_argument("--weights-out", type=Path, default=None)
    parser.add_argument("--epochs", type=int, default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--lr", type=float, default=None)
    parser.add_argument("--lr-decay", type=float, default=None)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--uncertainty", action="store_true", help="paper network: also predict a log-variance (NLL)")
    parser.add_argument("--limit", type=int, default=None, help="use only the first N training images")
    parser.add_argument("--downsample", type=int, default=None, help="2: train at 112 x 75; 1: full 223 x 149")
    args = parser.parse_args(argv)
    preset = dict(PRESETS[args.preset])
    for key in ("epochs", "lr", "lr_decay", "downsample"):
        if getattr(args, key) is not None:
            preset[key] = getattr(args, key)
    out = args.out or Path("data/train") / args.preset
    after = preset.pop("after", None)
    if after is not None:
        first = out.parent / after  # the earlier stage's run sits beside this one
        if not (first / "best_model.pt").exists() or not (
                first / f"checkpoint_epoch_{PRESETS[after]['epochs']:03d}.pt").exists():
            print(f"stage {after} first ({first})")
            stage_args = ["--preset", after, "--data", str(args.data), "--out", str(first), "--seed", str(args.seed),
                          "--threads", str(args.threads), "--resume"]
            if main(stage_args + (["--limit", str(args.limit)] if args.limit else [])) != 0:
                return 1
        preset["init_from"] = str(first / "best_model.pt")
        preset["init_target"] = PRESETS[after].get("target", "next")
    network = {}
    if preset["architecture"] == "paper" and args.uncertainty:
        network, preset["loss"] = {"predict_uncertainty": True}, "gaussian_nll"
    config = TrainConfig(seed=args.seed, threads=args.threads, **preset)
    best = train(args.data, out, config, network, args.resume, args.weights_out, args.limit)
    print(json.dumps(best))
    return 0


if __name__ == "__main__":
    sys.exit(main())
