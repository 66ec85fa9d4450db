"""The actrec data contract, version 1 (shared/spec/formats.md).

Pydantic models and readers/writers for:

- the sequence package (§1): ``sequence.json`` plus ``objects.csv``,
  ``hand2d.csv``, ``limb3d.csv`` and per-camera video, as a directory or a zip;
- ground truth (§2): ``annotations/<sequence-id>.json``;
- recognition results (§3).

Every reader validates and raises :class:`FormatError`, whose message names the
file, the field and the reason.  Nothing is half-read: a reader either returns
a complete object or raises.  Writers write to a temporary name and rename, so
nothing half-written is left behind.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
import shutil
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Literal, Optional

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

SEQUENCE_FORMAT = "actrec.sequence/1"
ANNOTATIONS_FORMAT = "actrec.annotations/1"
RESULT_FORMAT = "actrec.result/1"

ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"
_ID_RE = re.compile(ID_PATTERN)

SCENARIOS = ("tabletop", "workcell")
LAYERS = ("primitive", "task", "action")
EVENT_LAYERS = ("primitive", "task", "action", "mode")
DEFAULT_TOLERANCE_FRAMES = 8

# Limits that keep a hostile or broken upload from exhausting the machine.
MAX_FRAMES = 1_000_000
MAX_CAMERAS = 32
MAX_IMAGE_SIDE = 8192
MAX_CSV_BYTES = 512 * 1024 * 1024
MAX_CSV_ROWS = 20_000_000
MAX_JSON_BYTES = 64 * 1024 * 1024
MAX_LABELS = 100_000
MAX_ZIP_MEMBERS = 200_000
MAX_ZIP_TOTAL_BYTES = 8 * 1024**3
MAX_ZIP_RATIO = 200.0  # uncompressed / compressed per member, beyond which it is a bomb

OBJECTS_COLUMNS = ("frame", "camera", "object", "type", "x", "y", "w", "h")
HAND_COLUMNS = ("frame", "camera", "x", "y")
LIMB_JOINTS = ("elbow", "wrist", "hand")
LIMB_COLUMNS = ("frame",) + tuple(f"{j}_{a}" for j in LIMB_JOINTS for a in "xyz")


class FormatError(ValueError):
    """A file of the data contract is malformed.

    ``file`` is the offending file (as the user named it), ``field`` the field,
    column or JSON path, ``reason`` what was wrong.
    """

    def __init__(self, file: str | os.PathLike | None, field: str | None, reason: str):
        self.file = str(file) if file is not None else None
        self.field = field
        self.reason = reason
        parts = [p for p in (self.file, self.field) if p]
        super().__init__(": ".join(parts + [reason]))


def _loc(loc: Iterable[Any]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _from_validation_error(file: str | os.PathLike | None, err: ValidationError) -> FormatError:
    first = err.errors()[0]
    loc = _loc(first.get("loc", ())) or None
    msg = first.get("msg", "invalid")
    # pydantic prefixes custom errors with "Value error, "
    msg = msg.removeprefix("Value error, ")
    return FormatError(file, loc, msg)


def check_id(value: str, what: str) -> str:
    if not isinstance(value, str) or not _ID_RE.match(value):
        raise ValueError(f"{what} {value!r} must match {ID_PATTERN}")
    return value


# ---------------------------------------------------------------------------
# §1 sequence.json
# ---------------------------------------------------------------------------


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=False)


def _finite(v: float, name: str) -> float:
    if not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number")
    return v


class CameraSpec(_Strict):
    """One camera of a sequence: image size, intrinsics K, view angles, optional extrinsics."""

    id: str
    video: Optional[str] = None
    width: int = Field(gt=0, le=MAX_IMAGE_SIDE)
    height: int = Field(gt=0, le=MAX_IMAGE_SIDE)
    K: list[list[float]]
    tilt_deg: float = 0.0
    pan_deg: float = 0.0
    R: Optional[list[list[float]]] = None
    t: Optional[list[float]] = None

    @field_validator("id")
    @classmethod
    def _id(cls, v: str) -> str:
        return check_id(v, "camera id")

    @field_validator("video")
    @classmethod
    def _video(cls, v: Optional[str]) -> Optional[str]:
        if v is not None:
            _check_relative(v)
        return v

    @field_validator("K")
    @classmethod
    def _k(cls, v: list[list[float]]) -> list[list[float]]:
        a = np.asarray(v, dtype=float)
        if a.shape != (3, 3):
            raise ValueError(f"must be a 3x3 matrix, got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("must hold finite numbers")
        if a[0, 0] <= 0 or a[1, 1] <= 0:
            raise ValueError("focal lengths K[0][0] and K[1][1] must be positive")
        if abs(a[2, 2] - 1.0) > 1e-9 or abs(a[2, 0]) > 1e-9 or abs(a[2, 1]) > 1e-9:
            raise ValueError("last row must be [0, 0, 1]")
        return v

    @field_validator("tilt_deg", "pan_deg")
    @classmethod
    def _angle(cls, v: float) -> float:
        _finite(v, "angle")
        if not -180.0 <= v <= 360.0:
            raise ValueError("angle in degrees out of range [-180, 360]")
        return v

    @field_validator("R")
    @classmethod
    def _r(cls, v: Optional[list[list[float]]]) -> Optional[list[list[float]]]:
        if v is None:
            return v
        a = np.asarray(v, dtype=float)
        if a.shape != (3, 3) or not np.all(np.isfinite(a)):
            raise ValueError("must be a finite 3x3 matrix")
        if not np.allclose(a @ a.T, np.eye(3), atol=1e-4) or np.linalg.det(a) < 0:
            raise ValueError("must be a rotation matrix (orthonormal, det +1)")
        return v

    @field_validator("t")
    @classmethod
    def _t(cls, v: Optional[list[float]]) -> Optional[list[float]]:
        if v is None:
            return v
        a = np.asarray(v, dtype=float)
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            raise ValueError("must be 3 finite numbers")
        return v

    @model_validator(mode="after")
    def _rt_together(self) -> "CameraSpec":
        if (self.R is None) != (self.t is None):
            raise ValueError("R and t must be given together")
        return self

    @property
    def K_array(self) -> np.ndarray:
        return np.asarray(self.K, dtype=float)

    @property
    def focal_px(self) -> float:
        return float(self.K[0][0])

    @property
    def principal_point(self) -> tuple[float, float]:
        return float(self.K[0][2]), float(self.K[1][2])


def _check_relative(name: str) -> None:
    p = Path(name)
    if name == "" or p.is_absolute() or ".." in p.parts or "\\" in name:
        raise ValueError(f"path {name!r} must be relative and stay inside the package")


class SequenceMeta(_Strict):
    """``sequence.json``: what a sequence package holds."""

    format: Literal["actrec.sequence/1"]
    id: str
    scenario: Literal["tabletop", "workcell"]
    fps: float = Field(gt=0, le=10_000)
    frame_count: int = Field(gt=0, le=MAX_FRAMES)
    cameras: list[CameraSpec] = Field(default_factory=list, max_length=MAX_CAMERAS)
    objects: Optional[str] = None
    hand: Optional[str] = None
    limb: Optional[str] = None
    sites: Optional[dict[str, list[float]]] = None

    @field_validator("id")
    @classmethod
    def _id(cls, v: str) -> str:
        return check_id(v, "sequence id")

    @field_validator("objects", "hand", "limb")
    @classmethod
    def _files(cls, v: Optional[str]) -> Optional[str]:
        if v is not None:
            _check_relative(v)
        return v

    @field_validator("sites")
    @classmethod
    def _sites(cls, v: Optional[dict[str, list[float]]]) -> Optional[dict[str, list[float]]]:
        if v is None:
            return v
        for name, pos in v.items():
            check_id(name, "site name")
            if name in ("transfer", "unknown"):
                raise ValueError(f"site name {name!r} is reserved for an action class")
            if len(pos) != 3 or not all(math.isfinite(c) for c in pos):
                raise ValueError(f"site {name!r} must be 3 finite coordinates")
        return v

    @model_validator(mode="after")
    def _unique_cameras(self) -> "SequenceMeta":
        seen: set[str] = set()
        for cam in self.cameras:
            if cam.id in seen:
                raise ValueError(f"duplicate camera id {cam.id!r}")
            seen.add(cam.id)
        return self

    def camera(self, camera_id: str) -> CameraSpec:
        for cam in self.cameras:
            if cam.id == camera_id:
                return cam
        known = ", ".join(c.id for c in self.cameras) or "none"
        raise KeyError(f"sequence {self.id!r} has no camera {camera_id!r} (cameras: {known})")

    @property
    def camera_ids(self) -> list[str]:
        return [c.id for c in self.cameras]


# ---------------------------------------------------------------------------
# §1 observation tables
# ---------------------------------------------------------------------------


@dataclass
class ObjectTable:
    """``objects.csv``: one row per detected object per frame and camera (sorted by frame)."""

    frame: np.ndarray  # (n,) int
    camera: np.ndarray  # (n,) str
    object: np.ndarray  # (n,) str
    type: np.ndarray  # (n,) str
    xywh: np.ndarray  # (n, 4) float, pixel centre and size

    def __len__(self) -> int:
        return int(self.frame.shape[0])

    def for_camera(self, camera: str) -> "ObjectTable":
        m = self.camera == camera
        return ObjectTable(self.frame[m], self.camera[m], self.object[m], self.type[m], self.xywh[m])

    def per_frame(self, camera: str, frame_count: int) -> list[list["ObjectDetection"]]:
        """Detections of one camera grouped by frame: ``out[f]`` lists that frame's objects."""
        out: list[list[ObjectDetection]] = [[] for _ in range(frame_count)]
        sub = self.for_camera(camera)
        for i in range(len(sub)):
            x, y, w, h = (float(v) for v in sub.xywh[i])
            out[int(sub.frame[i])].append(ObjectDetection(str(sub.object[i]), str(sub.type[i]), x, y, w, h))
        return out

    @staticmethod
    def from_rows(rows: list["ObjectRow"]) -> "ObjectTable":
        rows = sorted(rows, key=lambda r: (r.frame, r.camera, r.object))
        return ObjectTable(
            frame=np.array([r.frame for r in rows], dtype=np.int64),
            camera=np.array([r.camera for r in rows], dtype=object),
            object=np.array([r.object for r in rows], dtype=object),
            type=np.array([r.type for r in rows], dtype=object),
            xywh=np.array([[r.x, r.y, r.w, r.h] for r in rows], dtype=float).reshape(-1, 4),
        )


@dataclass(frozen=True)
class ObjectRow:
    frame: int
    camera: str
    object: str
    type: str
    x: float
    y: float
    w: float
    h: float


@dataclass(frozen=True)
class ObjectDetection:
    """One object seen in one frame of one camera."""

    object: str
    type: str
    x: float
    y: float
    w: float
    h: float


@dataclass
class HandTable:
    """``hand2d.csv``: the operative hand's centre per camera, dense over frames (NaN = not found)."""

    xy: dict[str, np.ndarray]  # camera -> (frame_count, 2)

    def for_camera(self, camera: str) -> np.ndarray:
        if camera not in self.xy:
            raise KeyError(f"hand2d has no rows for camera {camera!r}")
        return self.xy[camera]


@dataclass
class LimbTable:
    """``limb3d.csv``: elbow, wrist, hand in world metres, dense over frames (NaN = lost)."""

    joints: np.ndarray  # (frame_count, 3 joints [elbow, wrist, hand], 3)

    @property
    def elbow(self) -> np.ndarray:
        return self.joints[:, 0]

    @property
    def wrist(self) -> np.ndarray:
        return self.joints[:, 1]

    @property
    def hand(self) -> np.ndarray:
        return self.joints[:, 2]


def _open_text(path: Path, shown: str) -> str:
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise FormatError(shown, None, "file not found") from None
    if size > MAX_CSV_BYTES:
        raise FormatError(shown, None, f"file is {size} bytes, more than the limit of {MAX_CSV_BYTES}")
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise FormatError(shown, None, f"not UTF-8 text ({e.reason} at byte {e.start})") from None


def _parse_float(text: str, shown: str, line: int, col: str, allow_missing: bool) -> float:
    s = text.strip()
    if s == "" or s.lower() == "nan":
        if allow_missing:
            return math.nan
        raise FormatError(shown, f"line {line}, column {col}", "value is missing")
    try:
        v = float(s)
    except ValueError:
        raise FormatError(shown, f"line {line}, column {col}", f"{s!r} is not a number") from None
    if not math.isfinite(v):
        raise FormatError(shown, f"line {line}, column {col}", f"{s!r} is not a finite number")
    return v


def _parse_frame(text: str, shown: str, line: int, frame_count: int) -> int:
    s = text.strip()
    try:
        f = int(s)
    except ValueError:
        raise FormatError(shown, f"line {line}, column frame", f"{s!r} is not an integer frame") from None
    if not 0 <= f < frame_count:
        raise FormatError(shown, f"line {line}, column frame", f"frame {f} is outside the sequence (0..{frame_count - 1})")
    return f


def _csv_rows(text: str, shown: str, columns: tuple[str, ...]) -> Iterable[tuple[int, list[str]]]:
    reader = csv.reader(io.StringIO(text))
    try:
        header = next(reader)
    except StopIteration:
        raise FormatError(shown, "header", f"file is empty; expected header {','.join(columns)}") from None
    header = [h.strip() for h in header]
    if tuple(header) != columns:
        raise FormatError(shown, "header", f"expected columns {','.join(columns)}, got {','.join(header)}")
    count = 0
    for row in reader:
        line = reader.line_num
        if not row or all(c.strip() == "" for c in row):
            continue
        count += 1
        if count > MAX_CSV_ROWS:
            raise FormatError(shown, None, f"more than {MAX_CSV_ROWS} rows")
        if len(row) != len(columns):
            raise FormatError(shown, f"line {line}", f"expected {len(columns)} fields, got {len(row)}")
        yield line, row


def read_objects_csv(path: Path, meta: SequenceMeta, shown: str | None = None) -> ObjectTable:
    """Read and validate ``objects.csv`` against the sequence's cameras and frame count."""
    shown = shown or str(path)
    cams = set(meta.camera_ids)
    rows: list[ObjectRow] = []
    seen: dict[tuple[int, str, str], int] = {}
    types: dict[str, str] = {}
    for line, r in _csv_rows(_open_text(path, shown), shown, OBJECTS_COLUMNS):
        f = _parse_frame(r[0], shown, line, meta.frame_count)
        cam, obj, typ = r[1].strip(), r[2].strip(), r[3].strip()
        if cam not in cams:
            raise FormatError(shown, f"line {line}, column camera", f"unknown camera {cam!r} (sequence.json lists {', '.join(sorted(cams)) or 'none'})")
        try:
            check_id(obj, "object id")
        except ValueError as e:
            raise FormatError(shown, f"line {line}, column object", str(e)) from None
        if not typ:
            raise FormatError(shown, f"line {line}, column type", "object type is empty")
        if types.setdefault(obj, typ) != typ:
            raise FormatError(shown, f"line {line}, column type", f"object {obj!r} was type {types[obj]!r}, now {typ!r}")
        key = (f, cam, obj)
        if key in seen:
            raise FormatError(shown, f"line {line}", f"duplicate object {obj!r} in frame {f} of camera {cam!r} (first on line {seen[key]})")
        seen[key] = line
        x, y, w, h = (_parse_float(r[i], shown, line, OBJECTS_COLUMNS[i], False) for i in range(4, 8))
        if w <= 0 or h <= 0:
            raise FormatError(shown, f"line {line}, columns w,h", "object size must be positive")
        rows.append(ObjectRow(f, cam, obj, typ, x, y, w, h))
    return ObjectTable.from_rows(rows)


def read_hand_csv(path: Path, meta: SequenceMeta, shown: str | None = None) -> HandTable:
    """Read ``hand2d.csv`` into dense per-camera arrays (NaN where the hand was not found)."""
    shown = shown or str(path)
    cams = set(meta.camera_ids)
    xy = {c: np.full((meta.frame_count, 2), np.nan) for c in meta.camera_ids}
    seen: set[tuple[int, str]] = set()
    for line, r in _csv_rows(_open_text(path, shown), shown, HAND_COLUMNS):
        f = _parse_frame(r[0], shown, line, meta.frame_count)
        cam = r[1].strip()
        if cam not in cams:
            raise FormatError(shown, f"line {line}, column camera", f"unknown camera {cam!r} (sequence.json lists {', '.join(sorted(cams)) or 'none'})")
        if (f, cam) in seen:
            raise FormatError(shown, f"line {line}", f"duplicate row for frame {f} of camera {cam!r}")
        seen.add((f, cam))
        x = _parse_float(r[2], shown, line, "x", True)
        y = _parse_float(r[3], shown, line, "y", True)
        if math.isnan(x) != math.isnan(y):
            raise FormatError(shown, f"line {line}", "x and y must both be given or both be empty")
        xy[cam][f] = (x, y)
    return HandTable(xy)


def read_limb_csv(path: Path, meta: SequenceMeta, shown: str | None = None) -> LimbTable:
    """Read ``limb3d.csv`` into a dense (frame_count, 3, 3) array (NaN where tracking was lost)."""
    shown = shown or str(path)
    joints = np.full((meta.frame_count, 3, 3), np.nan)
    seen: set[int] = set()
    for line, r in _csv_rows(_open_text(path, shown), shown, LIMB_COLUMNS):
        f = _parse_frame(r[0], shown, line, meta.frame_count)
        if f in seen:
            raise FormatError(shown, f"line {line}", f"duplicate row for frame {f}")
        seen.add(f)
        vals = [_parse_float(r[i], shown, line, LIMB_COLUMNS[i], True) for i in range(1, 10)]
        joints[f] = np.asarray(vals).reshape(3, 3)
    return LimbTable(joints)


def _atomic_write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _fmt(v: float) -> str:
    return "" if not math.isfinite(v) else repr(round(float(v), 6))


def objects_csv_text(table: ObjectTable) -> str:
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(OBJECTS_COLUMNS)
    for i in range(len(table)):
        w.writerow([int(table.frame[i]), table.camera[i], table.object[i], table.type[i], *(_fmt(v) for v in table.xywh[i])])
    return out.getvalue()


def hand_csv_text(table: HandTable) -> str:
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(HAND_COLUMNS)
    for cam in sorted(table.xy):
        for f, (x, y) in enumerate(table.xy[cam]):
            if math.isfinite(x) and math.isfinite(y):
                w.writerow([f, cam, _fmt(x), _fmt(y)])
    return out.getvalue()


def limb_csv_text(table: LimbTable) -> str:
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(LIMB_COLUMNS)
    for f in range(table.joints.shape[0]):
        w.writerow([f, *(_fmt(v) for v in table.joints[f].reshape(-1))])
    return out.getvalue()


# ---------------------------------------------------------------------------
# §2 annotations
# ---------------------------------------------------------------------------


class Label(_Strict):
    """One ground-truth segment. A primitive's time stamp is ``end_frame``."""

    id: str = Field(min_length=1, max_length=64)
    layer: Literal["primitive", "task", "action"]
    label: str = Field(min_length=1, max_length=64)
    object: Optional[str] = Field(default=None, min_length=1, max_length=64)
    start_frame: int = Field(ge=0)
    end_frame: int = Field(ge=0)
    tolerance_frames: Optional[int] = Field(default=None, ge=0, le=10_000)

    @model_validator(mode="after")
    def _order(self) -> "Label":
        if self.start_frame > self.end_frame:
            raise ValueError(f"label {self.id!r}: start_frame {self.start_frame} is after end_frame {self.end_frame}")
        if self.layer == "primitive" and self.object is None:
            raise ValueError(f"label {self.id!r}: a primitive label needs the object type it acts on")
        return self

    @property
    def tolerance(self) -> int:
        return DEFAULT_TOLERANCE_FRAMES if self.tolerance_frames is None else self.tolerance_frames


class Annotations(_Strict):
    """``annotations/<sequence-id>.json``."""

    format: Literal["actrec.annotations/1"] = ANNOTATIONS_FORMAT
    sequence: str
    revision: int = Field(default=0, ge=0)
    labels: list[Label] = Field(default_factory=list, max_length=MAX_LABELS)

    @field_validator("sequence")
    @classmethod
    def _seq(cls, v: str) -> str:
        return check_id(v, "sequence id")

    @model_validator(mode="after")
    def _unique_ids(self) -> "Annotations":
        seen: set[str] = set()
        for lab in self.labels:
            if lab.id in seen:
                raise ValueError(f"duplicate label id {lab.id!r}")
            seen.add(lab.id)
        return self

    def layer(self, layer: str) -> list[Label]:
        return sorted((l for l in self.labels if l.layer == layer), key=lambda l: (l.start_frame, l.end_frame))

    def check_frames(self, frame_count: int, shown: str | None = None) -> None:
        """Reject labels that name frames outside a sequence of ``frame_count`` frames."""
        for i, lab in enumerate(self.labels):
            if lab.end_frame >= frame_count:
                raise FormatError(shown, f"labels[{i}].end_frame", f"frame {lab.end_frame} is outside the sequence (0..{frame_count - 1})")


def _read_json(path: Path, shown: str) -> Any:
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise FormatError(shown, None, "file not found") from None
    if size > MAX_JSON_BYTES:
        raise FormatError(shown, None, f"file is {size} bytes, more than the limit of {MAX_JSON_BYTES}")
    return parse_json_bytes(path.read_bytes(), shown)


def parse_json_bytes(data: bytes, shown: str) -> Any:
    try:
        return json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise FormatError(shown, None, f"not UTF-8 text ({e.reason} at byte {e.start})") from None
    except json.JSONDecodeError as e:
        raise FormatError(shown, f"line {e.lineno} column {e.colno}", f"invalid JSON: {e.msg}") from None


def parse_annotations(data: Any, shown: str, frame_count: int | None = None) -> Annotations:
    if not isinstance(data, dict):
        raise FormatError(shown, None, "expected a JSON object")
    try:
        ann = Annotations.model_validate(data)
    except ValidationError as e:
        raise _from_validation_error(shown, e) from None
    if frame_count is not None:
        ann.check_frames(frame_count, shown)
    return ann


def read_annotations(path: str | os.PathLike, frame_count: int | None = None) -> Annotations:
    p = Path(path)
    return parse_annotations(_read_json(p, str(p)), str(p), frame_count)


def write_annotations(path: str | os.PathLike, ann: Annotations) -> None:
    _atomic_write_text(Path(path), ann.model_dump_json(indent=1, exclude_none=True) + "\n")


# ---------------------------------------------------------------------------
# §3 results
# ---------------------------------------------------------------------------


class Event(_Strict):
    """A recognised event: a primitive at ``frame``, or a task/action/mode segment."""

    layer: Literal["primitive", "task", "action", "mode"]
    label: Optional[str] = None
    object: Optional[str] = None
    frame: Optional[int] = Field(default=None, ge=0)
    start_frame: Optional[int] = Field(default=None, ge=0)
    end_frame: Optional[int] = Field(default=None, ge=0)
    score: Optional[float] = None

    @model_validator(mode="after")
    def _shape(self) -> "Event":
        if self.layer == "primitive":
            if self.frame is None:
                raise ValueError("a primitive event needs frame")
            if self.label is None:
                raise ValueError("a primitive event needs a label")
        else:
            if self.start_frame is None or self.end_frame is None:
                raise ValueError(f"a {self.layer} event needs start_frame and end_frame")
            if self.start_frame > self.end_frame:
                raise ValueError(f"start_frame {self.start_frame} is after end_frame {self.end_frame}")
            if self.label is None and self.layer != "task":
                raise ValueError(f"a {self.layer} event needs a label (only a rejected task has null)")
        if self.score is not None and not math.isfinite(self.score):
            raise ValueError("score must be finite")
        return self


class Result(_Strict):
    """A recognition run's output (§3)."""

    format: Literal["actrec.result/1"] = RESULT_FORMAT
    sequence: str
    scenario: Literal["tabletop", "workcell"]
    camera: Optional[str] = None
    events: list[Event] = Field(default_factory=list)

    @field_validator("sequence")
    @classmethod
    def _seq(cls, v: str) -> str:
        return check_id(v, "sequence id")

    def layer(self, layer: str) -> list[Event]:
        return [e for e in self.events if e.layer == layer]


def read_result(path: str | os.PathLike) -> Result:
    p = Path(path)
    data = _read_json(p, str(p))
    if not isinstance(data, dict):
        raise FormatError(str(p), None, "expected a JSON object")
    try:
        return Result.model_validate(data)
    except ValidationError as e:
        raise _from_validation_error(str(p), e) from None


def write_result(path: str | os.PathLike, result: Result) -> None:
    _atomic_write_text(Path(path), result.model_dump_json(indent=1, exclude_none=True) + "\n")


# ---------------------------------------------------------------------------
# §1 the package as a whole
# ---------------------------------------------------------------------------


@dataclass
class SequencePackage:
    """A loaded, validated sequence package (directory form)."""

    root: Path
    meta: SequenceMeta
    objects: Optional[ObjectTable] = None
    hand: Optional[HandTable] = None
    limb: Optional[LimbTable] = None
    annotations: Optional[Annotations] = None  # the package's own annotations.json, if any

    @property
    def id(self) -> str:
        return self.meta.id

    @property
    def scenario(self) -> str:
        return self.meta.scenario

    def video_path(self, camera: str) -> Optional[Path]:
        cam = self.meta.camera(camera)
        return None if cam.video is None else self.root / cam.video

    @property
    def has_observations(self) -> bool:
        if self.scenario == "tabletop":
            return self.hand is not None
        return self.limb is not None


def read_sequence_meta(path: Path, shown: str | None = None) -> SequenceMeta:
    shown = shown or str(path)
    data = _read_json(path, shown)
    if not isinstance(data, dict):
        raise FormatError(shown, None, "expected a JSON object")
    try:
        return SequenceMeta.model_validate(data)
    except ValidationError as e:
        raise _from_validation_error(shown, e) from None


def load_package(path: str | os.PathLike, *, check_videos: bool = True) -> SequencePackage:
    """Load a sequence package from a directory (zips: see :func:`extract_package_zip`).

    Validates ``sequence.json`` and every file it names; with ``check_videos``
    each camera's ``video`` must exist (a file, or a folder of frames).
    """
    root = Path(path)
    if root.is_file() and zipfile.is_zipfile(root):
        raise FormatError(str(root), None, "is a zip; extract it with extract_package_zip() first")
    meta_path = root / "sequence.json"
    if not root.is_dir():
        raise FormatError(str(root), None, "not a directory or a zip file")
    if not meta_path.is_file():
        raise FormatError(str(meta_path), None, "sequence.json not found in the package")
    meta = read_sequence_meta(meta_path)
    pkg = SequencePackage(root=root, meta=meta)
    if meta.scenario == "workcell" and not meta.sites:
        raise FormatError(str(meta_path), "sites", "a workcell sequence needs the 3D sites of its working actions")
    if meta.objects:
        pkg.objects = read_objects_csv(root / meta.objects, meta, str(root / meta.objects))
    if meta.hand:
        pkg.hand = read_hand_csv(root / meta.hand, meta, str(root / meta.hand))
    if meta.limb:
        pkg.limb = read_limb_csv(root / meta.limb, meta, str(root / meta.limb))
    if check_videos:
        for cam in meta.cameras:
            if cam.video is not None and not (root / cam.video).exists():
                raise FormatError(str(meta_path), f"cameras[{cam.id}].video", f"video {cam.video!r} of camera {cam.id!r} not found in the package")
    if not any(c.video for c in meta.cameras) and not pkg.has_observations:
        raise FormatError(str(meta_path), None, "the package carries neither video nor observations (hand/limb)")
    ann_path = root / "annotations.json"
    if ann_path.is_file():
        pkg.annotations = read_annotations(ann_path, meta.frame_count)
        if pkg.annotations.sequence != meta.id:
            raise FormatError(str(ann_path), "sequence", f"names sequence {pkg.annotations.sequence!r}, the package is {meta.id!r}")
    return pkg


def write_package(
    root: str | os.PathLike,
    meta: SequenceMeta,
    objects: Optional[ObjectTable] = None,
    hand: Optional[HandTable] = None,
    limb: Optional[LimbTable] = None,
    annotations: Optional[Annotations] = None,
) -> Path:
    """Write a package directory: sequence.json and the tables it names.

    Video files (named by ``meta.cameras[*].video``) are the caller's to put
    in place; they may be written before or after.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    if objects is not None:
        _atomic_write_text(root / (meta.objects or "objects.csv"), objects_csv_text(objects))
    if hand is not None:
        _atomic_write_text(root / (meta.hand or "hand2d.csv"), hand_csv_text(hand))
    if limb is not None:
        _atomic_write_text(root / (meta.limb or "limb3d.csv"), limb_csv_text(limb))
    if annotations is not None:
        write_annotations(root / "annotations.json", annotations)
    _atomic_write_text(root / "sequence.json", meta.model_dump_json(indent=1, exclude_none=True) + "\n")
    return root


def extract_package_zip(zip_path: str | os.PathLike, dest: str | os.PathLike, shown: str | None = None) -> Path:
    """Safely extract a package zip into the new directory ``dest`` and return the package root.

    Rejects members that escape the folder (absolute, ``..``, links), absurd
    sizes, counts or compression ratios (zip bombs) before writing anything;
    on any error ``dest`` is removed again.  The zip may wrap the package in a
    single top-level folder.
    """
    zip_path = Path(zip_path)
    shown = shown or str(zip_path)
    dest = Path(dest)
    if dest.exists():
        raise FileExistsError(f"{dest} already exists")
    try:
        zf = zipfile.ZipFile(zip_path)
    except (zipfile.BadZipFile, OSError) as e:
        raise FormatError(shown, None, f"not a readable zip file ({e})") from None
    with zf:
        infos = zf.infolist()
        if len(infos) > MAX_ZIP_MEMBERS:
            raise FormatError(shown, None, f"holds {len(infos)} entries, more than the limit of {MAX_ZIP_MEMBERS}")
        total = 0
        names: set[str] = set()
        for info in infos:
            name = info.filename
            parts = Path(name).parts
            if name.startswith(("/", "\\")) or re.match(r"^[A-Za-z]:", name) or ".." in parts or "\\" in name:
                raise FormatError(shown, name, "zip entry escapes the package folder")
            mode = (info.external_attr >> 16) & 0o170000
            if mode == 0o120000:
                raise FormatError(shown, name, "zip entry is a symbolic link")
            if info.flag_bits & 0x1:
                raise FormatError(shown, name, "zip entry is encrypted")
            if name in names:
                raise FormatError(shown, name, "duplicate zip entry")
            names.add(name)
            total += info.file_size
            if total > MAX_ZIP_TOTAL_BYTES:
                raise FormatError(shown, None, f"unpacks to more than {MAX_ZIP_TOTAL_BYTES} bytes")
            if info.file_size > 1024 * 1024 and info.compress_size > 0 and info.file_size / info.compress_size > MAX_ZIP_RATIO:
                raise FormatError(shown, name, f"compression ratio {info.file_size / info.compress_size:.0f}:1 looks like a zip bomb")
        files = [n for n in names if not n.endswith("/")]
        if "sequence.json" in files:
            prefix = ""
        else:
            tops = {n.split("/", 1)[0] for n in names}
            cand = [f for f in files if f.count("/") == 1 and f.endswith("/sequence.json")]
            if len(tops) == 1 and len(cand) == 1:
                prefix = cand[0][: -len("sequence.json")]
            else:
                raise FormatError(shown, None, "no sequence.json at the top of the zip (or inside a single top-level folder)")
        tmp = Path(tempfile.mkdtemp(prefix=".extract-", dir=dest.parent if dest.parent.exists() else None))
        try:
            for info in infos:
                if info.is_dir() or not info.filename.startswith(prefix):
                    continue
                rel = info.filename[len(prefix):]
                target = tmp / rel
                target.parent.mkdir(parents=True, exist_ok=True)
                written = 0
                with zf.open(info) as src, open(target, "wb") as dst:
                    while True:
                        chunk = src.read(1 << 20)
                        if not chunk:
                            break
                        written += len(chunk)
                        if written > info.file_size:  # header lied about the size
                            raise FormatError(shown, info.filename, "zip entry is larger than its header says")
                        dst.write(chunk)
            dest.parent.mkdir(parents=True, exist_ok=True)
            os.replace(tmp, dest)
        except zipfile.BadZipFile as e:
            shutil.rmtree(tmp, ignore_errors=True)
            raise FormatError(shown, None, f"corrupt zip ({e})") from None
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    return dest


def open_package(path: str | os.PathLike, workdir: str | os.PathLike | None = None) -> SequencePackage:
    """Load a package from a directory or a zip (extracted under ``workdir`` or a temp dir)."""
    p = Path(path)
    if p.is_file():
        base = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix="actrec-pkg-"))
        root = extract_package_zip(p, base / p.stem, shown=str(p))
        try:
            return load_package(root)
        except BaseException:
            shutil.rmtree(root, ignore_errors=True)
            raise
    return load_package(p)


def find_packages(path: str | os.PathLike) -> list[Path]:
    """A package (dir or zip), or a directory whose sub-directories/zips are packages."""
    p = Path(path)
    if p.is_file() or (p / "sequence.json").is_file():
        return [p]
    if not p.is_dir():
        raise FormatError(str(p), None, "no such package or directory")
    found = sorted(c for c in p.iterdir() if (c.is_dir() and (c / "sequence.json").is_file()) or (c.is_file() and c.suffix == ".zip"))
    if not found:
        raise FormatError(str(p), None, "holds no sequence packages")
    return found
