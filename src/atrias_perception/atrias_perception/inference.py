"""Running a trained step-length network (no dataset, no MuJoCo, no training code): what the
estimator node, training, evaluation and the Monte Carlo loop share."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

CM = 100.0  # the networks work in centimetres


def bf16_is_fast() -> bool:
    """bfloat16 autocast only pays on CPUs with native bf16 (AVX512-BF16 / AMX); elsewhere it is
    emulated and ~50x slower than fp32."""
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return "avx512_bf16" in flags or "amx_bf16" in flags


def downsample_images(images: np.ndarray, factor: int) -> np.ndarray:
    """Area-average resize of uint8 (N, H, W, 3) images by an integer factor (what the estimator
    applies to its input for a model trained this way)."""
    if factor == 1:
        return images
    import cv2

    h, w = images.shape[1:3]
    size = ((w + factor - 1) // factor, (h + factor - 1) // factor)
    return np.stack([cv2.resize(image, size, interpolation=cv2.INTER_AREA) for image in images])


def to_tensor(images_uint8: np.ndarray) -> torch.Tensor:
    """uint8 (N, H, W, 3) RGB -> float (N, 3, H, W) in [0, 1], channels_last memory."""
    tensor = torch.from_numpy(np.ascontiguousarray(images_uint8)).permute(0, 3, 1, 2).float().div_(255.0)
    return tensor.contiguous(memory_format=torch.channels_last)


def predict(model: torch.nn.Module, images: np.ndarray, batch_size: int = 250, bf16: bool | None = None,
            mirror_average: bool = False):
    """Predictions in metres (and sigma in metres when the model predicts uncertainty).

    mirror_average: also predict on the left-right mirrored image and average the two. The
    scenes are symmetric about the walking line and the label does not change under the mirror,
    so this is a second, nearly independent look at the same distance (sigma: the RMS of the
    two, since their errors are correlated).
    """
    if mirror_average:
        # One forward pass over image and mirror together (batch-1 calls in the graph pay once).
        n = len(images)
        both, sigma = predict(model, np.concatenate([images, images[:, :, ::-1]]), batch_size, bf16)
        combined = None if sigma is None else np.sqrt((sigma[:n] ** 2 + sigma[n:] ** 2) / 2)
        return (both[:n] + both[n:]) / 2, combined
    model.eval()
    bf16 = bf16_is_fast() if bf16 is None else bf16
    means, sigmas = [], []
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        for start in range(0, len(images), batch_size):
            out = model(to_tensor(images[start:start + batch_size])).float()
            means.append(out[:, 0].numpy() / CM)
            if out.shape[1] > 1:
                sigmas.append(np.exp(0.5 * out[:, 1].numpy()) / CM)
    mean = np.concatenate(means)
    return (mean, np.concatenate(sigmas)) if sigmas else (mean, None)


