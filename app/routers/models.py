"""Models: list, inspect (default parameters, vocabulary), upload a model file, train from labeled sequences, delete; background jobs."""

from __future__ import annotations

import shutil

from fastapi import APIRouter, Depends, Query, Request, Response
from fastapi.concurrency import run_in_threadpool

from ..schemas import JobInfo, ModelInfo, Problem, TrainRequest
from ..sse import sse_response
from ..store import BadUpload, StoreError
from ..uploads import stream_to_file
from . import ctx

router = APIRouter(tags=["models"])
ERRORS = {404: {"model": Problem}, 409: {"model": Problem}, 413: {"model": Problem}, 422: {"model": Problem}, 501: {"model": Problem}}
MAX_MODEL_BYTES = 512 * 1024 * 1024


def _info(c, name: str) -> ModelInfo:
    info = c.store.model_info(name)
    try:
        info["default_params"] = dict(c.store.model(name).default_params() or {})
    except ImportError as e:
        info["default_params"] = {}
        info["unavailable"] = f"the {info.get('scenario')} recogniser is not installed ({e})"
    except Exception as e:
        info["default_params"] = {}
        info["unavailable"] = str(e)
    return ModelInfo(**info)


@router.get("/api/models", response_model=list[ModelInfo])
def list_models(scenario: str | None = None, c=Depends(ctx)):
    out = []
    for name in c.store.model_names():
        info = _info(c, name)
        if scenario is None or info.scenario == scenario:
            out.append(info)
    return out


@router.get("/api/models/{name}", response_model=ModelInfo, responses=ERRORS)
def get_model(name: str, c=Depends(ctx)):
    return _info(c, name)


@router.get("/api/models/{name}/file", responses=ERRORS)
def download_model(name: str, c=Depends(ctx)):
    from fastapi.responses import FileResponse

    c.store.model_info(name)
    return FileResponse(c.store.models_dir / f"{name}.json", media_type="application/json", filename=f"{name}.json")


@router.post("/api/models", response_model=ModelInfo, status_code=201, responses=ERRORS)
async def upload_model(request: Request, name: str = Query(..., pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"), replace: bool = False, c=Depends(ctx)):
    """Upload a model file written by ``actrec train`` (request body); it is loaded before it is accepted."""
    staging = c.store.staging_dir("model-")
    try:
        target = staging / "model.json"
        await stream_to_file(request.stream(), target, MAX_MODEL_BYTES)
        await run_in_threadpool(c.store.import_model_file, name, target, replace)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return _info(c, name)


@router.delete("/api/models/{name}", status_code=204, responses=ERRORS)
def delete_model(name: str, c=Depends(ctx)):
    c.store.delete_model(name)
    return Response(status_code=204)


@router.post("/api/models/train", response_model=JobInfo, status_code=202, responses=ERRORS)
def train_model(body: TrainRequest, c=Depends(ctx)):
    """Train a recogniser on sequences with ground truth, as a background job (follow /api/jobs/{id}/events)."""
    job = c.runs.train(body.name, body.scenario, body.sequences, body.camera, body.params)
    return JobInfo(**job.summary())


@router.get("/api/jobs", response_model=list[JobInfo])
def list_jobs(c=Depends(ctx)):
    return [JobInfo(**j.summary()) for j in c.jobs.all()]


@router.get("/api/jobs/{job_id}", response_model=JobInfo, responses=ERRORS)
def get_job(job_id: str, c=Depends(ctx)):
    return JobInfo(**c.jobs.get(job_id).summary())


@router.get("/api/jobs/{job_id}/events", responses={**ERRORS, 200: {"content": {"text/event-stream": {}}}})
def job_events(job_id: str, request: Request, c=Depends(ctx)):
    """Progress of a job as Server-Sent Events: ``status``, ``progress``, ``event`` (runs), ``end``."""
    return sse_response(c.jobs.get(job_id), request)


@router.post("/api/jobs/{job_id}/cancel", response_model=JobInfo, responses=ERRORS)
def cancel_job(job_id: str, c=Depends(ctx)):
    return JobInfo(**c.jobs.cancel(job_id).summary())
