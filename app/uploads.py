"""Streaming uploads: a request body to disk with a size limit, a streamed multipart form, a package built from a calibration form.

Nothing is read into memory whole: chunks go to files in a staging folder
as they arrive, and the upload is cut off (413) the moment it passes the
limit.
"""

from __future__ import annotations

import json
import math
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import AsyncIterator, Optional

from pydantic import ValidationError

from core.formats import ID_PATTERN, SequenceMeta, _from_validation_error, parse_annotations, write_package
from core.video import VideoError, open_video

from .store import VIDEO_SUFFIXES, BadUpload, StoreError

_ID_RE = re.compile(ID_PATTERN)
MAX_FIELD_BYTES = 1024 * 1024
MAX_PARTS = 64


class TooLarge(StoreError):
    status = 413


async def stream_to_file(chunks: AsyncIterator[bytes], target: Path, limit: int, declared: Optional[int] = None) -> int:
    """Write an async byte stream to ``target``; stop with 413 past ``limit`` bytes."""
    if declared is not None and declared > limit:
        raise TooLarge(f"the upload is {declared} bytes, more than the limit of {limit} bytes")
    written = 0
    with open(target, "wb") as fh:
        async for chunk in chunks:
            written += len(chunk)
            if written > limit:
                raise TooLarge(f"the upload passed the limit of {limit} bytes")
            fh.write(chunk)
    if written == 0:
        raise BadUpload("the upload is empty")
    return written


@dataclass
class FormData:
    """A parsed multipart form: small text fields in memory, files on disk."""

    fields: dict[str, str] = field(default_factory=dict)
    files: dict[str, tuple[str, Path]] = field(default_factory=dict)  # part name -> (client file name, path)


async def parse_multipart(chunks: AsyncIterator[bytes], content_type: str, folder: Path, limit: int) -> FormData:
    """Stream a ``multipart/form-data`` body: files straight into ``folder``, fields up to 1 MiB each."""
    from python_multipart.multipart import MultipartParser, parse_options_header

    ctype, opts = parse_options_header(content_type or "")
    if ctype != b"multipart/form-data" or b"boundary" not in opts:
        raise BadUpload("expected a multipart/form-data upload (a form with files)", status=415)
    form = FormData()
    state: dict = {"headers": {}, "field": b"", "value": b"", "name": None, "fh": None, "buf": None, "count": 0}

    def on_part_begin() -> None:
        state["headers"] = {}
        state["count"] += 1
        if state["count"] > MAX_PARTS:
            raise BadUpload(f"the form has more than {MAX_PARTS} parts")

    def on_header_field(data: bytes, start: int, end: int) -> None:
        state["field"] += data[start:end]

    def on_header_value(data: bytes, start: int, end: int) -> None:
        state["value"] += data[start:end]

    def on_header_end() -> None:
        state["headers"][state["field"].decode("latin-1").lower()] = state["value"]
        state["field"], state["value"] = b"", b""

    def on_headers_finished() -> None:
        disp, params = parse_options_header(state["headers"].get("content-disposition", b""))
        name = params.get(b"name", b"").decode("utf-8", "replace")
        if not name:
            raise BadUpload("a form part has no name")
        state["name"] = name
        if b"filename" in params:
            fname = params[b"filename"].decode("utf-8", "replace")
            path = folder / f"part{state['count']:03d}{_safe_suffix(fname)}"
            state["fh"] = open(path, "wb")
            form.files[name] = (Path(fname.replace("\\", "/")).name, path)
        else:
            state["buf"] = bytearray()

    def on_part_data(data: bytes, start: int, end: int) -> None:
        if state["fh"] is not None:
            state["fh"].write(data[start:end])
        else:
            state["buf"] += data[start:end]
            if len(state["buf"]) > MAX_FIELD_BYTES:
                raise BadUpload(f"form field {state['name']!r} is longer than {MAX_FIELD_BYTES} bytes")

    def on_part_end() -> None:
        if state["fh"] is not None:
            state["fh"].close()
            state["fh"] = None
        elif state["buf"] is not None:
            try:
                form.fields[state["name"]] = bytes(state["buf"]).decode("utf-8")
            except UnicodeDecodeError:
                raise BadUpload(f"form field {state['name']!r} is not UTF-8 text") from None
            state["buf"] = None

    parser = MultipartParser(
        opts[b"boundary"],
        {
            "on_part_begin": on_part_begin,
            "on_header_field": on_header_field,
            "on_header_value": on_header_value,
            "on_header_end": on_header_end,
            "on_headers_finished": on_headers_finished,
            "on_part_data": on_part_data,
            "on_part_end": on_part_end,
        },
    )
    written = 0
    try:
        async for chunk in chunks:
            written += len(chunk)
            if written > limit:
                raise TooLarge(f"the upload passed the limit of {limit} bytes")
            parser.write(chunk)
        parser.finalize()
    except StoreError:
        raise
    except Exception as e:  # the parser's own errors on a malformed body
        raise BadUpload(f"the form upload is malformed ({e})") from None
    finally:
        if state["fh"] is not None:
            state["fh"].close()
    return form


def _safe_suffix(name: str) -> str:
    suffix = Path(name).suffix.lower()
    return suffix if re.fullmatch(r"\.[a-z0-9]{1,8}", suffix or "") else ""


def _num(value, what: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise BadUpload(f"{what}: {value!r} is not a number") from None
    if not math.isfinite(v):
        raise BadUpload(f"{what}: must be a finite number")
    return v


def build_package_from_form(form: FormData, staged: Path) -> Path:
    """Turn a calibration form plus camera videos into a package folder under ``staged``.

    Form fields: ``sequence`` (JSON) with ``id``, ``scenario``, ``fps``,
    optional ``frame_count`` and ``sites``, and ``cameras``: a list of
    ``{"id", "K" (3x3) or "fx","fy","cx","cy", "pan_deg", "tilt_deg", optional "R","t"}``.
    File parts: ``video:<camera-id>`` per camera; optional ``hand``,
    ``objects``, ``limb`` (CSV) and ``annotations`` (JSON). Image size and,
    when not given, frame count come from the videos.
    """
    raw = form.fields.get("sequence")
    if raw is None:
        raise BadUpload("the form has no 'sequence' field (the calibration: id, scenario, fps, cameras)")
    try:
        spec = json.loads(raw)
    except json.JSONDecodeError as e:
        raise BadUpload(f"the 'sequence' field is not valid JSON ({e.msg} at line {e.lineno} column {e.colno})") from None
    if not isinstance(spec, dict):
        raise BadUpload("the 'sequence' field must be a JSON object")
    cameras = spec.get("cameras")
    if not isinstance(cameras, list) or not cameras:
        raise BadUpload("the calibration names no cameras")
    known_parts = {"hand", "objects", "limb", "annotations"} | {f"video:{c.get('id')}" for c in cameras if isinstance(c, dict)}
    for part in form.files:
        if part not in known_parts:
            raise BadUpload(f"form file {part!r} belongs to no camera of the calibration (cameras: {', '.join(str(c.get('id')) for c in cameras if isinstance(c, dict))})")
    staged.mkdir(parents=True, exist_ok=True)
    cam_specs = []
    frame_counts = {}
    for i, cam in enumerate(cameras):
        if not isinstance(cam, dict):
            raise BadUpload(f"cameras[{i}] must be an object")
        cid = cam.get("id")
        if not isinstance(cid, str) or not _ID_RE.match(cid):
            raise BadUpload(f"cameras[{i}].id {cid!r} must match {ID_PATTERN}")
        if "K" in cam and cam["K"] is not None:
            K = cam["K"]
        else:
            missing = [k for k in ("fx", "fy", "cx", "cy") if cam.get(k) in (None, "")]
            if missing:
                raise BadUpload(f"camera {cid!r}: give K or all of fx, fy, cx, cy (missing {', '.join(missing)})")
            fx, fy, cx, cy = (_num(cam[k], f"camera {cid!r} {k}") for k in ("fx", "fy", "cx", "cy"))
            K = [[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]
        entry = {"id": cid, "K": K, "pan_deg": _num(cam.get("pan_deg", 0.0) or 0.0, f"camera {cid!r} pan_deg"), "tilt_deg": _num(cam.get("tilt_deg", 0.0) or 0.0, f"camera {cid!r} tilt_deg")}
        if cam.get("R") is not None or cam.get("t") is not None:
            entry["R"], entry["t"] = cam.get("R"), cam.get("t")
        part = form.files.get(f"video:{cid}")
        if part is None:
            raise BadUpload(f"camera {cid!r} has no video in the upload (form file 'video:{cid}')")
        client_name, path = part
        suffix = path.suffix.lower()
        if suffix not in VIDEO_SUFFIXES:
            raise BadUpload(f"camera {cid!r} video {client_name!r}: unsupported file type {suffix or '(none)'} (use {', '.join(VIDEO_SUFFIXES)})")
        video_name = f"{cid}{suffix}"
        shutil.move(str(path), staged / video_name)
        try:
            with open_video(staged / video_name, f"camera {cid!r} video {client_name!r}") as src:
                entry["width"], entry["height"] = src.width, src.height
                frame_counts[cid] = src.frame_count
        except VideoError as e:
            raise BadUpload(f"{e} (corrupt or not a video)") from None
        entry["video"] = video_name
        cam_specs.append(entry)
    frame_count = spec.get("frame_count")
    if frame_count in (None, ""):
        counts = set(frame_counts.values())
        if len(counts) != 1:
            raise BadUpload("the camera videos differ in length (" + ", ".join(f"{c}: {n} frames" for c, n in frame_counts.items()) + "); cut them to the same frames")
        frame_count = counts.pop()
    meta_doc = {
        "format": "actrec.sequence/1",
        "id": spec.get("id"),
        "scenario": spec.get("scenario"),
        "fps": spec.get("fps"),
        "frame_count": frame_count,
        "cameras": cam_specs,
    }
    if spec.get("sites") not in (None, {}):
        meta_doc["sites"] = spec["sites"]
    for name, default in (("hand", "hand2d.csv"), ("objects", "objects.csv"), ("limb", "limb3d.csv")):
        if name in form.files:
            shutil.move(str(form.files[name][1]), staged / default)
            meta_doc[name] = default
    try:
        meta = SequenceMeta.model_validate(meta_doc)
    except ValidationError as e:
        raise BadUpload(str(_from_validation_error("calibration form", e))) from None
    if "annotations" in form.files:
        shutil.move(str(form.files["annotations"][1]), staged / "annotations.json")
    write_package(staged, meta)
    return staged
