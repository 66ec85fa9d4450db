"""Sequences: upload (a package zip, or camera videos plus a calibration form), list, inspect, delete, frames as JPEG."""

from __future__ import annotations

import shutil
from typing import Optional

from fastapi import APIRouter, Depends, Query, Request, Response
from fastapi.concurrency import run_in_threadpool

from ..schemas import Problem, SequenceSummary, UploadResult
from ..store import BadUpload
from ..uploads import build_package_from_form, parse_multipart, stream_to_file
from . import ctx

router = APIRouter(prefix="/api/sequences", tags=["sequences"])
ERRORS = {400: {"model": Problem}, 404: {"model": Problem}, 409: {"model": Problem}, 413: {"model": Problem}, 422: {"model": Problem}}


def _summary(c, seq_id: str) -> SequenceSummary:
    return SequenceSummary(**c.store.info(seq_id).__dict__)


def _declared_length(request: Request) -> Optional[int]:
    try:
        return int(request.headers["content-length"])
    except (KeyError, ValueError):
        return None


@router.get("", response_model=list[SequenceSummary])
def list_sequences(c=Depends(ctx)):
    """Every accepted sequence, with its ground-truth revision and label count."""
    out = []
    for sid in c.store.sequence_ids():
        try:
            out.append(_summary(c, sid))
        except Exception:  # a package damaged on disk must not hide the others
            continue
    return out


@router.post("", response_model=UploadResult, status_code=201, responses=ERRORS)
async def upload_package(request: Request, filename: str = Query("package.zip", description="the file's name, for messages"), replace: bool = False, c=Depends(ctx)):
    """Upload one sequence package as a .zip (formats.md §1), streamed as the request body.

    Validated before it is accepted: safe extraction (no escaping entries,
    no zip bombs), sequence.json and every table it names, and each video
    decoded (frame count and resolution as sequence.json says). The
    package's own annotations.json fills the ground-truth store.
    """
    ctype = (request.headers.get("content-type") or "").split(";")[0].strip()
    if ctype.startswith("multipart/"):
        raise BadUpload("send the zip as the request body (Content-Type: application/zip), or use /api/sequences/from-videos for a form", status=415)
    staging = c.store.staging_dir("upload-")
    try:
        target = staging / "upload.zip"
        await stream_to_file(request.stream(), target, c.store.max_upload_bytes, _declared_length(request))
        pkg, note = await run_in_threadpool(c.store.import_zip, target, filename, replace)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return UploadResult(sequence=_summary(c, pkg.id), annotations=note)


@router.post("/from-videos", response_model=UploadResult, status_code=201, responses=ERRORS)
async def upload_videos(request: Request, replace: bool = False, c=Depends(ctx)):
    """Upload camera videos plus a calibration form; the server builds the package.

    multipart/form-data: field ``sequence`` = JSON ``{"id", "scenario", "fps",
    "frame_count"?, "sites"?, "cameras": [{"id", "fx","fy","cx","cy" or "K",
    "pan_deg", "tilt_deg", "R"?, "t"?}]}``; file ``video:<camera-id>`` per
    camera; optional files ``hand``, ``objects``, ``limb`` (CSV),
    ``annotations`` (JSON).
    """
    staging = c.store.staging_dir("form-")
    try:
        form = await parse_multipart(request.stream(), request.headers.get("content-type", ""), staging, c.store.max_upload_bytes)
        pkg_dir = await run_in_threadpool(build_package_from_form, form, staging / "pkg")
        pkg, note = await run_in_threadpool(c.store.accept_package_dir, pkg_dir, replace)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return UploadResult(sequence=_summary(c, pkg.id), annotations=note)


@router.get("/{sequence_id}", response_model=SequenceSummary, responses=ERRORS)
def get_sequence(sequence_id: str, c=Depends(ctx)):
    return _summary(c, sequence_id)


@router.get("/{sequence_id}/meta", responses=ERRORS)
def get_sequence_meta(sequence_id: str, c=Depends(ctx)):
    """The package's sequence.json as stored."""
    return c.store.package(sequence_id).meta.model_dump(exclude_none=True)


@router.delete("/{sequence_id}", status_code=204, responses=ERRORS)
def delete_sequence(sequence_id: str, c=Depends(ctx)):
    """Remove a sequence's package; its ground truth stays in the store (re-upload finds it again)."""
    c.store.delete_sequence(sequence_id, keep_annotations=True)
    return Response(status_code=204)


@router.get("/{sequence_id}/frames/{camera}/{frame}.jpg", responses={**ERRORS, 200: {"content": {"image/jpeg": {}}}})
def get_frame(sequence_id: str, camera: str, frame: int, request: Request, c=Depends(ctx)):
    """One camera's frame, decoded by the server (frame-exact) and JPEG-encoded; kept in an LRU cache."""
    data = c.store.frame_jpeg(sequence_id, camera, frame)
    return Response(content=data, media_type="image/jpeg", headers={"Cache-Control": "private, max-age=300"})


@router.get("/{sequence_id}/observations", responses=ERRORS)
def get_observations(sequence_id: str, c=Depends(ctx)):
    """The package's observations for overlays: per camera the 2D hand track (tabletop), or the 3D wrist (workcell)."""
    import math

    pkg = c.store.package(sequence_id)
    out: dict = {"hand": {}, "wrist": None}
    if pkg.hand is not None:
        for cam, xy in pkg.hand.xy.items():
            out["hand"][cam] = [None if not (math.isfinite(x) and math.isfinite(y)) else [round(float(x), 2), round(float(y), 2)] for x, y in xy]
    if pkg.limb is not None:
        out["wrist"] = [None if not all(math.isfinite(v) for v in w) else [round(float(v), 4) for v in w] for w in pkg.limb.wrist]
    return out
