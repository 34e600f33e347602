"""The paper's step-length CNN (Sec. IV-B), in PyTorch.

Six 4x4 convolutions of 32 filters ('valid' padding, ReLU); after every two of them a 2x2
max-pool and a BatchNorm; then two dense layers of 256 (ReLU), a BatchNorm, and a linear output:
the distance from the camera to the next stone centre [m]. With a 3 x 223 x 149 input this has
2,493,569 trainable parameters (the paper: "roughly 2.5 million").
"""

from __future__ import annotations

import dataclasses

import torch
from torch import nn

IMAGE_HEIGHT, IMAGE_WIDTH = 223, 149


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    kernel: tuple[int, int] = (4, 4)
    filters: int = 32
    blocks: int = 3
    dense: int = 256
    dropout: float = 0.0
    batchnorm: bool = True
    predict_uncertainty: bool = False  # second output: log-variance (Gaussian NLL training)


class StepLengthCNN(nn.Module):
    def __init__(self, config: NetworkConfig | None = None, in_height: int = IMAGE_HEIGHT, in_width: int = IMAGE_WIDTH):
        super().__init__()
        self.config = config = config or NetworkConfig()
        layers: list[nn.Module] = []
        channels = 3
        for _ in range(config.blocks):
            for _ in range(2):
                layers += [nn.Conv2d(channels, config.filters, config.kernel), nn.ReLU(inplace=True)]
                channels = config.filters
            layers.append(nn.MaxPool2d(2))
            if config.batchnorm:
                layers.append(nn.BatchNorm2d(config.filters))
            if config.dropout > 0:
                layers.append(nn.Dropout2d(config.dropout))
        self.features = nn.Sequential(*layers)
        with torch.no_grad():
            try:
                flat = self.features(torch.zeros(1, 3, in_height, in_width)).numel()
            except RuntimeError as error:
                raise ValueError(f"a {in_height} x {in_width} input is too small for {config}: {error}") from error
        head: list[nn.Module] = [nn.Flatten(), nn.Linear(flat, config.dense), nn.ReLU(inplace=True)]
        if config.dropout > 0:
            head.append(nn.Dropout(config.dropout))
        head += [nn.Linear(config.dense, config.dense), nn.ReLU(inplace=True)]
        if config.dropout > 0:
            head.append(nn.Dropout(config.dropout))
        if config.batchnorm:
            head.append(nn.BatchNorm1d(config.dense))
        self.head = nn.Sequential(*head)
        self.output = nn.Linear(config.dense, 2 if config.predict_uncertainty else 1)
        self.input_shape = (3, in_height, in_width)

    def dense_weights(self):
        """The weights L2 regularization applies to (dense layers only, as in the paper)."""
        return [m.weight for m in [*self.head, self.output] if isinstance(m, nn.Linear)]

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """images: float (N, 3, H, W) in [0, 1]. Returns (N, 1) distance [m], or (N, 2) with log-variance."""
        return self.output(self.head(self.features(images)))


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
