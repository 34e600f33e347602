"""A folder of labelled pictures: `labels.csv` plus the RGB PNGs it names.

The exchange format for pictures that did not come from this project's dataset shards: renders
of another renderer (the Blender split writes this), or photographs. `labels.csv` needs the
columns `file` (a path relative to the folder) and `camera_to_stone_m` (camera centre to the next
stone's centre along the walking direction [m], the dataset's label); more columns are kept.
The pictures are what the torso camera gives after its crop: 223 rows x 149 columns, 8-bit RGB.

Reading checks every row before anything is scored: a problem anywhere is an
`ImageFolderError` that names each file and what is wrong with it.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from atrias_perception.network import IMAGE_HEIGHT, IMAGE_WIDTH

LABELS_FILE = "labels.csv"
REQUIRED_COLUMNS = ("file", "camera_to_stone_m")
# Networks that read the camera pose beside the image need it per picture: camera minus stance toe,
# forward and up [m], and (networks with three pose inputs) the camera's optical axis below the
# horizontal [rad]; a network reads the first of these it needs.
POSE_COLUMNS = ("camera_forward_m", "camera_up_m", "camera_pitch_rad")
POSE_MEANINGS = ("camera minus stance toe, forward [m]", "camera minus stance toe, up [m]",
                 "the camera's optical axis below the horizontal [rad]")
MAX_REPORTED = 20


class ImageFolderError(ValueError):
    pass


def read_rows(directory: Path) -> list[dict]:
    """The rows of labels.csv, each with its line number under "_line"."""
    directory = Path(directory)
    path = directory / LABELS_FILE
    if not directory.is_dir():
        raise ImageFolderError(f"{directory} is not a folder")
    if not path.is_file():
        raise ImageFolderError(f"{path} not found: the folder needs a {LABELS_FILE} with columns "
                               f"{', '.join(REQUIRED_COLUMNS)}")
    try:
        # utf-8-sig: a spreadsheet's byte-order mark is not part of the first column's name
        with path.open(newline="", encoding="utf-8-sig") as handle:
            reader = csv.DictReader(handle)
            columns = reader.fieldnames or []
            missing = [c for c in REQUIRED_COLUMNS if c not in columns]
            if missing:
                raise ImageFolderError(f"{path} lacks the column(s) {', '.join(missing)} "
                                       f"(it has: {', '.join(columns) or 'none'})")
            rows = [{**row, "_line": reader.line_num} for row in reader]
    except (UnicodeDecodeError, csv.Error, OSError) as error:
        raise ImageFolderError(f"{path} is not a readable CSV file: {error}") from error
    if not rows:
        raise ImageFolderError(f"{path} names no picture")
    return rows


def _read_png(path: Path) -> np.ndarray:
    import cv2

    if not path.exists():
        raise ImageFolderError(f"{path}: file not found")
    if not path.is_file():
        raise ImageFolderError(f"{path}: not a file")
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ImageFolderError(f"{path}: not a readable image")
    if image.dtype != np.uint8:
        raise ImageFolderError(f"{path}: {image.dtype} pixels, need 8-bit")
    channels = 1 if image.ndim == 2 else image.shape[2]
    if channels != 3:
        raise ImageFolderError(f"{path}: {channels} channel(s), need 3 (RGB)")
    if image.shape[:2] != (IMAGE_HEIGHT, IMAGE_WIDTH):
        raise ImageFolderError(f"{path}: {image.shape[0]} x {image.shape[1]} pixels (rows x columns), need "
                               f"{IMAGE_HEIGHT} x {IMAGE_WIDTH}, the torso camera's cropped picture")
    return np.ascontiguousarray(image[:, :, ::-1])  # OpenCV reads BGR


def _number(row: dict, column: str, line: int, path: Path) -> float:
    text = (row.get(column) or "").strip()
    try:
        value = float(text)
    except ValueError:
        raise ImageFolderError(f"{path} line {line} ({row.get('file')}): {column} is {text!r}, not a number") from None
    if not math.isfinite(value):
        raise ImageFolderError(f"{path} line {line} ({row.get('file')}): {column} is {text!r}")
    return value


def load(directory: Path, pose_inputs: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, list[dict]]:
    """(images N x 223 x 149 x 3 uint8 RGB, labels [m], poses N x pose_inputs or None, rows)."""
    directory = Path(directory)
    if not 0 <= pose_inputs <= len(POSE_COLUMNS):
        raise ValueError(f"pose_inputs must be 0..{len(POSE_COLUMNS)}, got {pose_inputs}")
    rows = read_rows(directory)
    labels_path = directory / LABELS_FILE
    pose_columns = POSE_COLUMNS[:pose_inputs]
    need_poses = bool(pose_columns)
    missing = [c for c in pose_columns if c not in rows[0]]
    if missing:
        meanings = "; ".join(f"{c}: {m}" for c, m in zip(POSE_COLUMNS, POSE_MEANINGS) if c in missing)
        raise ImageFolderError(f"this network reads the camera pose beside the picture: {labels_path} needs the "
                               f"column(s) {', '.join(missing)} ({meanings}); or score with a network that reads "
                               "the image alone (--weights coord_cnn_112x75.pt)")
    problems, images, labels, poses = [], [], [], []
    root = directory.resolve()
    for row in rows:
        line = row.pop("_line")
        try:
            name = (row.get("file") or "").strip()
            if not name:
                raise ImageFolderError(f"{labels_path} line {line}: empty file name")
            picture = (directory / name).resolve()
            if root not in picture.parents:
                raise ImageFolderError(f"{labels_path} line {line}: {name} lies outside {directory}")
            labels.append(_number(row, "camera_to_stone_m", line, labels_path))
            if need_poses:
                poses.append([_number(row, c, line, labels_path) for c in pose_columns])
            images.append(_read_png(directory / name))
        except ImageFolderError as error:
            problems.append(str(error))
    if problems:
        shown = "\n  ".join(problems[:MAX_REPORTED])
        more = f"\n  ... and {len(problems) - MAX_REPORTED} more" if len(problems) > MAX_REPORTED else ""
        raise ImageFolderError(f"{len(problems)} of {len(rows)} pictures in {directory} cannot be scored "
                               f"(nothing was scored):\n  {shown}{more}")
    return (np.stack(images), np.asarray(labels, np.float64),
            np.asarray(poses, np.float32) if need_poses else None, rows)


def write_png(path: Path, image: np.ndarray):
    """An RGB uint8 picture as PNG (written under a temporary name, then renamed)."""
    import cv2

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".part.png")
    if not cv2.imwrite(str(partial), np.ascontiguousarray(image[:, :, ::-1])):
        raise ImageFolderError(f"{path}: could not be written")
    partial.replace(path)


def write(directory: Path, rows: list[dict], images: list[np.ndarray] | None = None):
    """labels.csv of rows (each with at least the required columns), and each image as rows[i]['file']."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    if images is not None:
        for row, image in zip(rows, images, strict=True):
            write_png(directory / row["file"], image)
    columns = list(REQUIRED_COLUMNS) + sorted({k for row in rows for k in row} - set(REQUIRED_COLUMNS))
    with (directory / LABELS_FILE).open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
