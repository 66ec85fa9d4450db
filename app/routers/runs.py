"""Recognition runs: start (a background job recorded into Rerun), follow (SSE), result, .rrd download, cancel, delete; the viewer."""

from __future__ import annotations

import json
from urllib.parse import quote

from fastapi import APIRouter, Depends, Request, Response
from fastapi.responses import FileResponse

from ..schemas import Problem, ResultOut, RunInfo, RunRequest
from ..sse import sse_response
from ..store import NotFound, StoreError
from . import ctx

router = APIRouter(tags=["runs"])
ERRORS = {404: {"model": Problem}, 409: {"model": Problem}, 422: {"model": Problem}, 501: {"model": Problem}}


def viewer_link(c, rec: dict, request: Request | None = None) -> dict:
    """Where the embedded viewer reads this run: live from its gRPC server, or, once closed, the .rrd over HTTP."""
    base = c.viewer_url()
    rec = dict(rec)
    rec["rrd_url"] = f"/api/runs/{rec['id']}/recording.rrd"
    if base is None:
        rec["viewer_url"] = None
        return rec
    if rec.get("live") and rec.get("grpc_url"):
        source = rec["grpc_url"]
    else:
        origin = f"{request.url.scheme}://{request.url.netloc}" if request is not None else ""
        source = origin + rec["rrd_url"]
    rec["viewer_url"] = f"{base}/?url={quote(source, safe='')}"
    return rec


@router.post("/api/runs", response_model=RunInfo, status_code=202, responses=ERRORS)
def start_run(body: RunRequest, request: Request, c=Depends(ctx)):
    """Start recognising a sequence with a model (tabletop: one camera) and the given parameters.

    The run records into its own Rerun recording: live over gRPC on
    127.0.0.1 (``viewer_url`` opens it in the embedded web viewer) and into
    ``recording.rrd``. Follow it at ``/api/runs/{id}/events``.
    """
    rec = c.runs.start(body.sequence, body.model, body.camera, body.params)
    rec["live"] = True
    return viewer_link(c, rec, request)


@router.get("/api/runs", response_model=list[RunInfo])
def list_runs(request: Request, sequence: str | None = None, c=Depends(ctx)):
    out = []
    for run_id in c.store.run_ids():
        try:
            rec = c.runs.record(run_id)
        except (NotFound, json.JSONDecodeError):
            continue
        if sequence is None or rec.get("sequence") == sequence:
            out.append(viewer_link(c, rec, request))
    return out


@router.get("/api/runs/{run_id}", response_model=RunInfo, responses=ERRORS)
def get_run(run_id: str, request: Request, c=Depends(ctx)):
    return viewer_link(c, c.runs.record(run_id), request)


@router.get("/api/runs/{run_id}/events", responses={**ERRORS, 200: {"content": {"text/event-stream": {}}}})
def run_events(run_id: str, request: Request, c=Depends(ctx)):
    """Server-Sent Events: ``status``, ``progress`` (frame of total), ``event`` (each recognised event as it becomes final), ``end``."""
    job = c.jobs.find(run_id)
    if job is None:
        c.store.read_run(run_id)
        raise StoreError(f"run {run_id!r} is not running in this server session; read /api/runs/{run_id}/result", status=410)
    return sse_response(job, request)


@router.get("/api/runs/{run_id}/result", response_model=ResultOut, responses=ERRORS)
def get_result(run_id: str, c=Depends(ctx)):
    path = c.store.run_dir(run_id) / "result.json"
    if not path.is_file():
        rec = c.store.read_run(run_id)
        raise StoreError(f"run {run_id!r} has no result ({rec.get('status')}{': ' + rec['error'] if rec.get('error') else ''})", status=409 if rec.get("status") in ("queued", "running") else 404)
    return Response(path.read_bytes(), media_type="application/json")


@router.get("/api/runs/{run_id}/recording.rrd", responses={**ERRORS, 200: {"content": {"application/octet-stream": {}}}})
def get_recording(run_id: str, c=Depends(ctx)):
    """The run's Rerun recording. A finished run still held open for live viewers is closed first, so the file is complete."""
    rec = c.store.read_run(run_id)
    if rec.get("status") in ("queued", "running"):
        raise StoreError(f"run {run_id!r} is still going; the recording is complete when it ends", status=409)
    c.runs.release(run_id)
    path = c.store.run_dir(run_id) / "recording.rrd"
    if not path.is_file():
        raise NotFound(f"run {run_id!r} has no recording")
    headers = {}
    if c.viewer is not None:
        headers["Access-Control-Allow-Origin"] = c.viewer.url  # the embedded viewer (another port) loads it
    return FileResponse(path, media_type="application/octet-stream", filename=f"{rec['sequence']}-{run_id}.rrd", headers=headers)


@router.post("/api/runs/{run_id}/cancel", response_model=RunInfo, responses=ERRORS)
def cancel_run(run_id: str, request: Request, c=Depends(ctx)):
    c.store.read_run(run_id)
    if c.jobs.find(run_id) is not None:
        c.jobs.cancel(run_id)
    return viewer_link(c, c.runs.record(run_id), request)


@router.delete("/api/runs/{run_id}", status_code=204, responses=ERRORS)
def delete_run(run_id: str, c=Depends(ctx)):
    c.runs.delete(run_id)
    return Response(status_code=204)


@router.get("/api/viewer", tags=["runs"])
def viewer(c=Depends(ctx)):
    """The Rerun web viewer (from the rerun-sdk wheel, on 127.0.0.1); started on first request."""
    url = c.viewer_url()
    return {"url": url, "available": url is not None}
