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

from atrias_description.params import load_robot_params

_CAMERA = load_robot_params().camera
IMAGE_HEIGHT, IMAGE_WIDTH = _CAMERA.image_height, _CAMERA.image_width  # the torso camera's cropped image


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    kernel: tuple[int, int] = (4, 4)
    filters: int = 32
    blocks: int = 3
    dense: int = 256
    dropout: float = 0.0
    batchnorm: bool = True
    predict_uncertainty: bool = False  # second output: log-variance (Gaussian NLL training)


def flat_size(features: nn.Module, channels: int, in_height: int, in_width: int, config) -> int:
    """Length of the flattened feature map (a clear error for inputs too small for the layers)."""
    with torch.no_grad():
        try:
            return features.eval()(torch.zeros(1, channels, in_height, in_width)).numel()
        except RuntimeError as error:
            raise ValueError(f"a {in_height} x {in_width} input is too small for {config}: {error}") from error
        finally:
            features.train()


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
        flat = flat_size(self.features, 3, in_height, in_width, config)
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


# ---- the estimator we ship beside the baseline -----------------------------------------------
@dataclasses.dataclass(frozen=True)
class CoordNetConfig:
    """A cheaper, position-aware network: the step length is mostly *where* the next stone's
    edges sit in the image, so two coordinate channels (CoordConv) are appended to the RGB input;
    3x3 convolutions with BatchNorm after each; a second output predicts the log-variance."""

    widths: tuple[int, ...] = (32, 32, 64, 64, 128, 128)  # pairs per stage; a max-pool after each pair
    stem_stride: int = 2
    dense: int = 256
    dropout: float = 0.0
    predict_uncertainty: bool = True
    # The camera pose relative to the stance toe (forward, up [m], from the encoders) joins the
    # conv features before the dense layers: which visible stone is the next one depends on where
    # the toe is (a stone cut by the lower edge is the next one after a short step, the stance
    # stone after a long one). 3: the camera's pitch below the horizontal [rad] as well (the
    # encoders and the IMU know it; the image alone reads a +-2 deg torso pitch as +-2 cm,
    # docs/perception.md). 0: images alone (the paper's input).
    pose_inputs: int = 0


# Centre and scale of the pose inputs: camera minus stance toe, forward and up [m] (sod-5's
# ranges), and the camera's pitch below the horizontal [rad] (the 50 deg mount, +-2 deg).
POSE_CENTRE = (0.075, 1.0, _CAMERA.pitch_down)
POSE_SCALE = (0.15, 0.2, 0.035)


def _conv_bn(cin: int, cout: int, stride: int = 1) -> list[nn.Module]:
    return [nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]


class CoordStepLengthCNN(nn.Module):
    def __init__(self, config: CoordNetConfig | None = None, in_height: int = IMAGE_HEIGHT, in_width: int = IMAGE_WIDTH):
        super().__init__()
        self.config = config = config or CoordNetConfig()
        ys = torch.linspace(-1.0, 1.0, in_height).view(1, 1, in_height, 1).expand(1, 1, in_height, in_width)
        xs = torch.linspace(-1.0, 1.0, in_width).view(1, 1, 1, in_width).expand(1, 1, in_height, in_width)
        self.register_buffer("coords", torch.cat([ys, xs], 1).contiguous(), persistent=False)
        layers: list[nn.Module] = []
        channels = 5
        for i, width in enumerate(config.widths):
            layers += _conv_bn(channels, width, config.stem_stride if i == 0 else 1)
            channels = width
            if i % 2 == 1:
                layers.append(nn.MaxPool2d(2))
        self.features = nn.Sequential(*layers)
        flat = flat_size(self.features, 5, in_height, in_width, config)
        head: list[nn.Module] = [nn.Flatten(), nn.Linear(flat + config.pose_inputs, config.dense),
                                 nn.BatchNorm1d(config.dense), nn.ReLU(inplace=True)]
        if config.dropout > 0:
            head.append(nn.Dropout(config.dropout))
        head += [nn.Linear(config.dense, config.dense), nn.BatchNorm1d(config.dense), nn.ReLU(inplace=True)]
        self.head = nn.Sequential(*head)
        self.output = nn.Linear(config.dense, 2 if config.predict_uncertainty else 1)
        self.input_shape = (3, in_height, in_width)

    dense_weights = StepLengthCNN.dense_weights

    def forward(self, images: torch.Tensor, pose: torch.Tensor | None = None) -> torch.Tensor:
        """images: float (N, 3, H, W) in [0, 1]; pose: (N, pose_inputs) camera minus stance toe
        [m] (forward, up) and the camera's pitch [rad], for a network with pose inputs. Returns (N, 2): distance [cm],
        log-variance [cm^2]."""
        coords = self.coords.expand(images.shape[0], -1, -1, -1).to(images.dtype)
        flat = self.head[0](self.features(torch.cat([images, coords], 1)))
        if self.config.pose_inputs:
            if pose is None or pose.shape != (images.shape[0], self.config.pose_inputs):
                raise ValueError(f"this network needs the camera pose, (N, {self.config.pose_inputs}) [m]")
            centre = torch.tensor(POSE_CENTRE[:self.config.pose_inputs], dtype=flat.dtype)
            scale = torch.tensor(POSE_SCALE[:self.config.pose_inputs], dtype=flat.dtype)
            flat = torch.cat([flat, (pose.to(flat.dtype) - centre) / scale], 1)
        return self.output(self.head[1:](flat))

    def widen_for_pose(self, state: dict) -> dict:
        """A state dict of the same network with fewer pose inputs (none, or forward and up without
        the pitch), made loadable into this one: the new pose columns of the first dense layer
        start at zero, so it computes what the old one did."""
        key = "head.1.weight"
        old, wide = state[key], self.head[1].weight
        if old.shape[1] == wide.shape[1]:
            return state
        flat = wide.shape[1] - self.config.pose_inputs
        if not flat <= old.shape[1] < wide.shape[1] or old.shape[0] != wide.shape[0]:
            raise ValueError(f"{key}: {tuple(old.shape)} cannot grow into {tuple(wide.shape)}")
        widened = torch.zeros_like(wide)
        widened[:, :old.shape[1]] = old
        return {**state, key: widened}


class SeeingHeads(nn.Module):
    """What else a picture shows, read from the coordinate network's flattened conv features:
    is the next stone wholly in view (a logit), and camera -> the stone after it [cm] with its
    log-variance [cm^2]. Two separate small networks (3584-256-256, BatchNorm)."""

    def __init__(self, in_features: int, dense: int = 256):
        super().__init__()

        def mlp(outputs):
            return nn.Sequential(nn.Linear(in_features, dense), nn.BatchNorm1d(dense), nn.ReLU(inplace=True),
                                 nn.Linear(dense, dense), nn.BatchNorm1d(dense), nn.ReLU(inplace=True),
                                 nn.Linear(dense, outputs))

        self.in_features = in_features
        self.in_view = mlp(1)
        self.next_but_one = mlp(2)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """(N, 3): in-view logit, next-but-one distance [cm], its log-variance [cm^2]."""
        return torch.cat([self.in_view(features), self.next_but_one(features)], 1)


class CoordSeeingCNN(CoordStepLengthCNN):
    """The coordinate network with the seeing heads on its trunk, trained together. Outputs
    (N, 5): next-stone distance [cm], its log-variance, in-view logit, next-but-one distance
    [cm], its log-variance. The first two are what CoordStepLengthCNN gives."""

    def __init__(self, config: CoordNetConfig | None = None, in_height: int = IMAGE_HEIGHT, in_width: int = IMAGE_WIDTH):
        super().__init__(config, in_height, in_width)
        self.seeing = SeeingHeads(self.head[1].in_features)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        coords = self.coords.expand(images.shape[0], -1, -1, -1).to(images.dtype)
        features = torch.flatten(self.features(torch.cat([images, coords], 1)), 1)
        return torch.cat([self.output(self.head(features)), self.seeing(features)], 1)


ARCHITECTURES = {"paper": (NetworkConfig, StepLengthCNN), "coord": (CoordNetConfig, CoordStepLengthCNN),
                 "coord_seeing": (CoordNetConfig, CoordSeeingCNN)}


def architecture_of(model: nn.Module) -> str:
    for name, (_, cls) in ARCHITECTURES.items():
        if type(model) is cls:
            return name
    raise ValueError(f"unknown network class {type(model).__name__}")


def build_network(architecture: str, config: dict | None, in_height: int, in_width: int) -> nn.Module:
    """A network from its architecture name and config fields (as stored in a weights file)."""
    if architecture not in ARCHITECTURES:
        raise ValueError(f"unknown architecture {architecture!r}; known: {sorted(ARCHITECTURES)}")
    config_cls, model_cls = ARCHITECTURES[architecture]
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in (config or {}).items()}
    return model_cls(config_cls(**fields), in_height, in_width)
