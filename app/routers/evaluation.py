"""Evaluation of runs against the ground truth (formats.md §4), with the papers' numbers beside ours; CSV and JSON downloads."""

from __future__ import annotations

import csv
import io
import json
from typing import Optional

from fastapi import APIRouter, Depends, Query, Response

from core import evaluation as ev
from core.formats import read_result

from ..schemas import EvaluationRequest, Problem
from ..store import BadUpload, NotFound
from . import ctx

router = APIRouter(tags=["evaluation"])
ERRORS = {404: {"model": Problem}, 422: {"model": Problem}}


def select_runs(c, runs: Optional[list[str]], sequences: Optional[list[str]]) -> list[dict]:
    """The named runs, or the latest finished run per (sequence, camera, model) whose sequence has ground truth."""
    if runs:
        out = []
        for rid in runs:
            rec = c.store.read_run(rid)
            if rec.get("status") != "done":
                raise BadUpload(f"run {rid!r} has not finished ({rec.get('status')})")
            out.append(rec)
    else:
        seen: set = set()
        out = []
        for rid in c.store.run_ids():  # newest first
            rec = c.store.read_run(rid)
            key = (rec.get("sequence"), rec.get("camera"), rec.get("model"))
            if rec.get("status") != "done" or key in seen:
                continue
            seen.add(key)
            out.append(rec)
    if sequences:
        out = [r for r in out if r["sequence"] in sequences]
    return out


def _row(name: str, ours: dict, keys: list[str]) -> list:
    return [name] + [ours.get(k) for k in keys]


def build_tables(report: dict) -> list[dict]:
    """formats.md §4 tables with the papers' numbers in the last columns."""
    tables = []
    prim = report.get("primitives")
    if prim:
        cols = ["truth", "correct", "substitution", "insertion", "deletion", "per"]
        rows = []
        for name, c in prim["per_primitive"].items():
            paper = ev.PAPER_TABLE2.get(name)
            rows.append(_row(name, c, cols) + ([paper[0], paper[1], paper[2]] if paper else [None, None, None]))
        o = prim["overall"]
        rows.append(_row("overall", o, cols) + [sum(v[0] for v in ev.PAPER_TABLE2.values()), ev.PAPER_TABLE2_OVERALL[0], ev.PAPER_TABLE2_OVERALL[1]])
        tables.append({"id": "primitives", "title": "Primitives (Li et al. Table II): PER per primitive", "columns": ["primitive", "truth", "correct", "S", "I", "D", "PER %", "paper truth", "paper PER %", "paper PER % (no scaling)"], "rows": rows})
        tables.append({"id": "primitives_per_camera", "title": "Primitives per camera (Li et al. Fig. 7)", "columns": ["camera", "truth", "correct", "S", "I", "D", "PER %"], "rows": [_row(k, v, cols) for k, v in prim["per_camera"].items()]})
        tables.append({"id": "primitives_per_type", "title": "Primitive errors per type (Li et al. Fig. 6)", "columns": ["error type", "count", "rate %"], "rows": [[k, v["count"], v["rate"]] for k, v in prim["per_type"].items()]})
    tasks = report.get("tasks")
    if tasks:
        rows = []
        for name, c in tasks["per_task"].items():
            paper = ev.PAPER_TABLE3.get(name)
            rows.append([name, c["num"], c["errors"], c["rejected"], c["er"]] + ([paper[0], paper[1], paper[2]] if paper else [None, None, None]))
        o = tasks["overall"]
        rows.append(["overall", o["num"], o["errors"], None, o["er"], None, None, None])
        tables.append({"id": "tasks", "title": "Tasks (Li et al. Table III): error rate per task", "columns": ["task", "num", "errors", "rejected", "ER %", "paper num", "paper ER %", "paper ER % (no scaling)"], "rows": rows})
    acts = report.get("actions")
    if acts:
        keys = ["total", "correct", "duplicate", "deletion", "substitution", "insertion", "recognition_rate", "word_error_rate", "delay_begin_mean_ms", "delay_begin_std_ms", "delay_end_mean_ms", "delay_end_std_ms"]
        names = ["total", "correct", "duplicate", "deletion", "substitution", "insertion", "recognition rate %", "word error rate %", "delay begin mean ms", "delay begin std ms", "delay end mean ms", "delay end std ms"]
        classes = list(acts["per_action"]) + ["overall"]
        columns = ["metric"]
        for cl in classes:
            columns += [cl, f"{cl} (paper)"] if cl in ev.PAPER_TABLE1 else [cl]
        rows = []
        for key, label in zip(keys, names):
            row: list = [label]
            for cl in classes:
                ours = acts["overall"] if cl == "overall" else acts["per_action"][cl]
                row.append(ours.get(key))
                if cl in ev.PAPER_TABLE1:
                    row.append(ev.PAPER_TABLE1[cl].get(key))
            rows.append(row)
        tables.append({"id": "actions", "title": "Working actions (Hahn et al. Table 1)", "columns": columns, "rows": rows})
    return tables


def evaluate_runs(c, runs: Optional[list[str]], sequences: Optional[list[str]]) -> dict:
    recs = select_runs(c, runs, sequences)
    if not recs:
        raise NotFound("no finished run to evaluate (start a run on a sequence with ground truth first)")
    results, anns, fps = [], {}, {}
    skipped = []
    for rec in recs:
        path = c.store.run_dir(rec["id"]) / "result.json"
        if not path.is_file():
            skipped.append({"run": rec["id"], "why": "no result file"})
            continue
        ann = c.store.annotations(rec["sequence"])
        if not ann.labels:
            skipped.append({"run": rec["id"], "why": f"sequence {rec['sequence']} has no ground truth"})
            continue
        results.append(read_result(path))
        anns[rec["sequence"]] = ann
        try:
            fps[rec["sequence"]] = c.store.package(rec["sequence"]).meta.fps
        except NotFound:
            pass
    if not results:
        raise NotFound("none of the selected runs has a sequence with ground truth: " + "; ".join(f"{s['run']}: {s['why']}" for s in skipped))
    report = ev.evaluate(results, anns, fps)
    used = [r for r in recs if r["id"] not in {s["run"] for s in skipped}]
    return {
        "runs": [{k: r.get(k) for k in ("id", "sequence", "camera", "model", "params")} for r in used],
        "skipped": skipped,
        "report": report,
        "tables": build_tables(report),
        "text": ev.format_report(report),
    }


def tables_csv(doc: dict) -> str:
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    for t in doc["tables"]:
        w.writerow([f"# {t['title']}"])
        w.writerow(t["columns"])
        for row in t["rows"]:
            w.writerow(["" if v is None else (round(v, 3) if isinstance(v, float) else v) for v in row])
        w.writerow([])
    return out.getvalue()


@router.post("/api/evaluation", responses=ERRORS)
def evaluate(body: EvaluationRequest, c=Depends(ctx)):
    """Score runs: PER per primitive / camera / error type, task ER, Hahn Table 1, each beside the paper's numbers."""
    return evaluate_runs(c, body.runs, body.sequences)


def _split(v: Optional[str]) -> Optional[list[str]]:
    return [s for s in v.split(",") if s] if v else None


@router.get("/api/evaluation.json", responses=ERRORS)
def evaluate_json(runs: Optional[str] = Query(None, description="comma-separated run ids"), sequences: Optional[str] = None, c=Depends(ctx)):
    doc = evaluate_runs(c, _split(runs), _split(sequences))
    return Response(json.dumps(doc, indent=1), media_type="application/json", headers={"Content-Disposition": 'attachment; filename="evaluation.json"'})


@router.get("/api/evaluation.csv", responses={**ERRORS, 200: {"content": {"text/csv": {}}}})
def evaluate_csv(runs: Optional[str] = Query(None, description="comma-separated run ids"), sequences: Optional[str] = None, c=Depends(ctx)):
    doc = evaluate_runs(c, _split(runs), _split(sequences))
    return Response(tables_csv(doc), media_type="text/csv; charset=utf-8", headers={"Content-Disposition": 'attachment; filename="evaluation.csv"'})
