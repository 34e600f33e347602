"""Load the planar ATRIAS parameter file into a frozen dataclass (one source of truth)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import yaml

DEFAULT_PARAMS_FILE = Path(__file__).with_name("atrias_v06.yaml")


@dataclasses.dataclass(frozen=True)
class Link:
    length: float
    mass: float
    inertia: float
    com_along: float
    com_lateral: float


@dataclasses.dataclass(frozen=True)
class CameraMount:
    forward: float
    up: float
    pitch_down: float  # [rad]
    fovy: float  # [rad]
    render_size: int
    crop_fraction: float

    @property
    def crop_pixels(self) -> int:
        return int(round(self.render_size * self.crop_fraction))

    @property
    def image_width(self) -> int:
        return self.render_size - 2 * self.crop_pixels

    @property
    def image_height(self) -> int:
        return self.render_size


@dataclasses.dataclass(frozen=True)
class NearCameraMount:
    """The near depth camera: square image, pinhole, depth along the optical axis with noise."""
    forward: float
    up: float
    pitch_down: float  # [rad]
    fovy: float  # [rad], also the horizontal field of view
    image_size: int
    noise_base_m: float
    noise_per_m2: float
    dropout: float

    def noise_std_m(self, depth_m):
        return self.noise_base_m + self.noise_per_m2 * depth_m**2

    @property
    def focal_length_px(self) -> float:
        """The pinhole's focal length in pixels (square pixels; the field of view spans the image)."""
        return (self.image_size / 2) / math.tan(self.fovy / 2)

    @property
    def principal_point_px(self) -> float:
        """The image centre, in pixels from the first row's (column's) centre."""
        return (self.image_size - 1) / 2


@dataclasses.dataclass(frozen=True)
class RobotParams:
    name: str
    gravity: float
    link1: Link
    link2: Link
    link3: Link
    link4: Link
    hip_mass: float
    hip_inertia: float
    torso_mass: float
    torso_length: float
    torso_com_along: float
    torso_com_lateral: float
    torso_inertia: float
    gear_ratio: float
    rotor_inertia: float
    gear_inertia: float
    torque_limit: float
    joint_speed_limit: float
    knee_min: float
    knee_max: float
    motor_angle_min: float
    motor_angle_max: float
    torso_pitch_max: float
    impact_impulse_max: float
    friction_coefficient: float
    vertical_grf_min: float
    mid_step_clearance: float
    touchdown_speed_min: float
    hip_half_width: float
    camera: CameraMount
    near_camera: NearCameraMount
    source: str

    @property
    def leg_mass(self) -> float:
        return sum(link.mass for link in (self.link1, self.link2, self.link3, self.link4))

    @property
    def total_mass(self) -> float:
        return self.hip_mass + self.torso_mass + 2.0 * self.leg_mass

    @property
    def reflected_rotor_inertia(self) -> float:
        """Rotor inertia seen at the joint; enters the model as joint armature."""
        return self.rotor_inertia * self.gear_ratio**2


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"robot parameter {name} must be a positive finite number, got {value}")
    return value


def load_robot_params(path: str | Path | None = None) -> RobotParams:
    path = Path(path) if path is not None else DEFAULT_PARAMS_FILE
    with open(path, encoding="utf-8") as stream:
        raw = yaml.safe_load(stream)
    links = {}
    for key in ("link1", "link2", "link3", "link4"):
        entry = raw["links"][key]
        links[key] = Link(
            length=_positive(f"{key}.length", entry["length"]),
            mass=_positive(f"{key}.mass", entry["mass"]),
            inertia=_positive(f"{key}.inertia", entry["inertia"]),
            com_along=float(entry["com_along"]),
            com_lateral=float(entry["com_lateral"]),
        )
    if abs(links["link3"].length - links["link2"].length) > 1e-12:
        raise ValueError("the four-bar must be a parallelogram: link3.length == link2.length")
    motor, limits, torso = raw["motor"], raw["limits"], raw["torso"]
    deg = math.radians
    return RobotParams(
        name=str(raw["name"]),
        gravity=_positive("gravity", raw["gravity"]),
        **links,
        hip_mass=_positive("hip.mass", raw["hip"]["mass"]),
        hip_inertia=_positive("hip.inertia", raw["hip"]["inertia"]),
        torso_mass=_positive("torso.mass", torso["mass"]),
        torso_length=_positive("torso.length", torso["length"]),
        torso_com_along=float(torso["com_along"]),
        torso_com_lateral=float(torso["com_lateral"]),
        torso_inertia=_positive("torso.inertia", torso["inertia"]),
        gear_ratio=_positive("motor.gear_ratio", motor["gear_ratio"]),
        rotor_inertia=_positive("motor.rotor_inertia", motor["rotor_inertia"]),
        gear_inertia=_positive("motor.gear_inertia", motor["gear_inertia"]),
        torque_limit=_positive("motor.torque_limit", motor["torque_limit"]),
        joint_speed_limit=_positive("motor.joint_speed_limit", motor["joint_speed_limit"]),
        knee_min=deg(limits["knee_min_deg"]),
        knee_max=deg(limits["knee_max_deg"]),
        motor_angle_min=deg(limits["motor_angle_min_deg"]),
        motor_angle_max=deg(limits["motor_angle_max_deg"]),
        torso_pitch_max=deg(limits["torso_pitch_max_deg"]),
        impact_impulse_max=_positive("limits.impact_impulse_max", limits["impact_impulse_max"]),
        friction_coefficient=_positive("limits.friction_coefficient", limits["friction_coefficient"]),
        vertical_grf_min=_positive("limits.vertical_grf_min", limits["vertical_grf_min"]),
        mid_step_clearance=_positive("limits.mid_step_clearance", limits["mid_step_clearance"]),
        touchdown_speed_min=float(limits["touchdown_speed_min"]),
        hip_half_width=_positive("hip_half_width", raw["hip_half_width"]),
        camera=CameraMount(
            forward=float(raw["camera"]["forward"]),
            up=float(raw["camera"]["up"]),
            pitch_down=deg(raw["camera"]["pitch_down_deg"]),
            fovy=deg(_positive("camera.fovy_deg", raw["camera"]["fovy_deg"])),
            render_size=int(raw["camera"]["render_size"]),
            crop_fraction=float(raw["camera"]["crop_fraction"]),
        ),
        near_camera=_near_camera(raw["near_camera"]),
        source=str(path),
    )


def _near_camera(raw: dict) -> NearCameraMount:
    dropout = float(raw["dropout"])
    if not 0.0 <= dropout < 1.0:
        raise ValueError(f"near_camera.dropout must be in [0, 1), got {dropout}")
    size = int(raw["image_size"])
    if size < 8:
        raise ValueError(f"near_camera.image_size must be at least 8, got {size}")
    noise = [float(raw["noise_base_m"]), float(raw["noise_per_m2"])]
    if not all(math.isfinite(v) and v >= 0 for v in noise):
        raise ValueError(f"near_camera noise terms must be finite and >= 0, got {noise}")
    return NearCameraMount(forward=float(raw["forward"]), up=float(raw["up"]),
                           pitch_down=math.radians(float(raw["pitch_down_deg"])),
                           fovy=math.radians(_positive("near_camera.fovy_deg", raw["fovy_deg"])), image_size=size,
                           noise_base_m=noise[0], noise_per_m2=noise[1], dropout=dropout)


def dynamics_fingerprint(params: RobotParams) -> str:
    """Hash of every parameter the dynamics and the gait constraints depend on (not the camera,
    the leg spacing or the file path): what a stored gait library must match."""
    import hashlib
    import json

    fields = dataclasses.asdict(params)
    for key in ("camera", "near_camera", "source", "hip_half_width", "name"):
        fields.pop(key)
    return hashlib.sha256(json.dumps(fields, sort_keys=True).encode()).hexdigest()
