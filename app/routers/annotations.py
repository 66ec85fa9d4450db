"""Ground truth of a sequence (formats.md §2): read, replace, add/change/remove one label, history, CSV and ELAN export/import.

Every write names the revision it read; a stale one gets 409 with the
current state, so no update is lost. Writes hold the sequence's lock and
are atomic (temp file, fsync, rename); earlier revisions are kept.
"""

from __future__ import annotations

import json

from fastapi import APIRouter, Depends, Query, Request, Response
from fastapi.concurrency import run_in_threadpool

from ..annotation_io import annotations_to_csv, annotations_to_eaf, labels_from_csv, labels_from_eaf
from ..schemas import AnnotationsOut, AnnotationsPut, LabelAdd, LabelChange, LabelWrite, Problem, RevisionInfo, Vocabulary
from ..store import BadUpload
from ..uploads import TooLarge
from . import ctx

router = APIRouter(tags=["annotations"])
ERRORS = {404: {"model": Problem}, 409: {"model": Problem}, 422: {"model": Problem}}
MAX_IMPORT_BYTES = 16 * 1024 * 1024


def _out(ann) -> AnnotationsOut:
    return AnnotationsOut(**json.loads(ann.model_dump_json()))


@router.get("/api/sequences/{sequence_id}/annotations", response_model=AnnotationsOut, responses=ERRORS)
def get_annotations(sequence_id: str, revision: int | None = Query(None, description="an earlier revision (default: the current one)"), c=Depends(ctx)):
    c.store.package(sequence_id)
    ann = c.store.annotations(sequence_id) if revision is None else c.store.annotations_revision(sequence_id, revision)
    return _out(ann)


@router.put("/api/sequences/{sequence_id}/annotations", response_model=AnnotationsOut, responses=ERRORS)
def put_annotations(sequence_id: str, body: AnnotationsPut, c=Depends(ctx)):
    """Replace all labels. ``revision`` is the one you read; the stored one becomes revision + 1."""
    return _out(c.store.write_labels(sequence_id, body.revision, body.labels))


@router.post("/api/sequences/{sequence_id}/labels", response_model=LabelWrite, status_code=201, responses=ERRORS)
def add_label(sequence_id: str, body: LabelAdd, c=Depends(ctx)):
    ann, lab = c.store.add_label(sequence_id, body.revision, body.label.model_dump(exclude_none=True))
    return LabelWrite(annotations=_out(ann), label=lab)


@router.patch("/api/sequences/{sequence_id}/labels/{label_id}", response_model=LabelWrite, responses=ERRORS)
def change_label(sequence_id: str, label_id: str, body: LabelChange, c=Depends(ctx)):
    fields = body.model_dump(exclude={"revision"}, exclude_unset=True)
    ann, lab = c.store.change_label(sequence_id, body.revision, label_id, fields)
    return LabelWrite(annotations=_out(ann), label=lab)


@router.delete("/api/sequences/{sequence_id}/labels/{label_id}", response_model=AnnotationsOut, responses=ERRORS)
def remove_label(sequence_id: str, label_id: str, revision: int = Query(..., ge=0, description="the revision you read"), c=Depends(ctx)):
    return _out(c.store.remove_label(sequence_id, revision, label_id))


@router.get("/api/sequences/{sequence_id}/annotations/history", response_model=list[RevisionInfo], responses=ERRORS)
def history(sequence_id: str, c=Depends(ctx)):
    """Earlier revisions kept in the store (readable with ``?revision=``)."""
    c.store.package(sequence_id)
    return c.store.history(sequence_id)


@router.get("/api/sequences/{sequence_id}/annotations.csv", responses={**ERRORS, 200: {"content": {"text/csv": {}}}})
def export_csv(sequence_id: str, c=Depends(ctx)):
    ann = c.store.annotations(sequence_id)
    return Response(annotations_to_csv(ann), media_type="text/csv; charset=utf-8", headers={"Content-Disposition": f'attachment; filename="{sequence_id}.csv"'})


@router.get("/api/sequences/{sequence_id}/annotations.eaf", responses={**ERRORS, 200: {"content": {"application/xml": {}}}})
def export_eaf(sequence_id: str, c=Depends(ctx)):
    """ELAN .eaf: one tier per layer, time slots in milliseconds."""
    pkg = c.store.package(sequence_id)
    ann = c.store.annotations(sequence_id)
    first_video = next((cam.video for cam in pkg.meta.cameras if cam.video), None)
    return Response(annotations_to_eaf(ann, pkg.meta.fps, media_url=first_video), media_type="application/xml", headers={"Content-Disposition": f'attachment; filename="{sequence_id}.eaf"'})


@router.post("/api/sequences/{sequence_id}/annotations/import", response_model=AnnotationsOut, responses=ERRORS)
async def import_annotations(
    sequence_id: str,
    request: Request,
    revision: int = Query(..., ge=0, description="the revision you read; the import replaces all labels"),
    format: str = Query(..., pattern="^(csv|eaf)$"),
    c=Depends(ctx),
):
    """Replace the labels with a CSV or ELAN .eaf file sent as the request body."""
    pkg = c.store.package(sequence_id)
    body = bytearray()
    async for chunk in request.stream():
        body += chunk
        if len(body) > MAX_IMPORT_BYTES:
            raise TooLarge(f"the {format.upper()} file is larger than {MAX_IMPORT_BYTES} bytes")
    try:
        text = bytes(body).decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise BadUpload(f"the {format.upper()} file is not UTF-8 text (byte {e.start})") from None
    labels = labels_from_csv(text) if format == "csv" else labels_from_eaf(text, pkg.meta.fps)
    ann = await run_in_threadpool(c.store.write_labels, sequence_id, revision, labels)
    return _out(ann)


@router.get("/api/vocabulary/{scenario}", response_model=Vocabulary)
def vocabulary(scenario: str, model: str | None = None, c=Depends(ctx)):
    """Labels to offer on the labeling page: the model's training labels, else the store's ground truth, else the paper's vocabulary."""
    if scenario not in ("tabletop", "workcell"):
        raise BadUpload(f"unknown scenario {scenario!r} (tabletop or workcell)", status=404)
    from ..colors import to_hex

    out = c.store.vocabulary(scenario, model, c.vocab_dir)
    out["colors"] = {name: to_hex(rgb) for name, rgb in c.store.label_colors(scenario, c.vocab_dir).items()}
    return out
