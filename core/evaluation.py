"""Scoring of recognition results, shared/spec/formats.md §4.

- Primitives (Li et al. Table II): PER = (S + I + D) / #truth, per primitive,
  per camera, per error type and overall.
- Tasks (Li et al. Table III): ER per task; a rejection counts as wrong.
- Working actions (Hahn et al. Table 1): correct, duplicate, deletion,
  substitution, insertion, recognition rate, word error rate, begin/end
  delays in milliseconds.

Where §4 leaves the order of matching open, this module matches in two
passes so a substitution can never steal the detection that would make a
later primitive correct: first every ground-truth primitive (in time order)
takes the first unused detection of its own label and object inside its
window; then each still-unmatched one takes the first unused detection of
any other label inside its window as a substitution.  Every detection used by
neither pass is an insertion.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Optional

from .formats import Annotations, Event, FormatError, Label, Result, read_annotations, read_result

# The papers' own numbers, shown beside ours.
PAPER_TABLE2 = {  # Li et al. Table II: (num truth, PER % with scaling, PER % without)
    "take tea": (15, 41.6, 39.5),
    "put tea": (15, 8.3, 19.8),
    "take milk": (12, 14.4, 14.4),
    "put milk": (12, 42.1, 52.6),
    "take sugar": (15, 6.3, 16.9),
    "take cup": (45, 17.8, 27.1),
    "put cup": (45, 11.6, 22.2),
    "pour cup": (42, 32.7, 36.9),
    "water plant": (15, 20.8, 19.8),
}
PAPER_TABLE2_OVERALL = (21.0, 27.8)  # weighted means, with / without scaling
PAPER_TABLE3 = {  # Li et al. Table III: (num, ER % with scaling, ER % without)
    "water_plant": (18, 12.3, 13.4),
    "prepare_tea": (18, 14.5, 16.7),
    "prepare_coffee": (18, 7.8, 10.0),
}
PAPER_TABLE1 = {  # Hahn et al. Table 1
    "screw1": dict(total=26, correct=24, duplicate=1, deletion=2, substitution=0, insertion=0, recognition_rate=92.3, word_error_rate=7.7, delay_begin_mean_ms=216, delay_begin_std_ms=902, delay_end_mean_ms=442, delay_end_std_ms=1076),
    "screw2": dict(total=23, correct=21, duplicate=2, deletion=2, substitution=0, insertion=2, recognition_rate=91.3, word_error_rate=17.4, delay_begin_mean_ms=777, delay_begin_std_ms=702, delay_end_mean_ms=246, delay_end_std_ms=588),
    "clean": dict(total=28, correct=27, duplicate=9, deletion=1, substitution=0, insertion=1, recognition_rate=96.4, word_error_rate=7.1, delay_begin_mean_ms=1102, delay_begin_std_ms=1753, delay_end_mean_ms=-1180, delay_end_std_ms=1500),
    "plug": dict(total=32, correct=30, duplicate=0, deletion=2, substitution=0, insertion=1, recognition_rate=93.8, word_error_rate=9.4, delay_begin_mean_ms=364, delay_begin_std_ms=666, delay_end_mean_ms=239, delay_end_std_ms=319),
}
PAPER_FPS = {"tabletop": 15.0, "workcell": 1.0 / 0.071}
NON_WORKING_ACTIONS = ("transfer", "unknown")


def primitive_name(label: str, obj: Optional[str]) -> str:
    """The display key of an object-specific primitive, e.g. ``take cup``."""
    return f"{label} {obj}" if obj else label


def _rate(num: float, den: float) -> Optional[float]:
    return None if den == 0 else 100.0 * num / den


# ---------------------------------------------------------------------------
# primitives
# ---------------------------------------------------------------------------


@dataclass
class PrimitiveMatch:
    """Outcome of matching one sequence's detections against its ground truth."""

    correct: list[tuple[Label, Event]] = field(default_factory=list)
    substitution: list[tuple[Label, Event]] = field(default_factory=list)
    deletion: list[Label] = field(default_factory=list)
    insertion: list[Event] = field(default_factory=list)


def match_primitives(truth: list[Label], detections: list[Event]) -> PrimitiveMatch:
    """Match primitive detections to ground truth by the windows of formats.md §4 (two passes, see module doc)."""
    truth = sorted(truth, key=lambda l: (l.end_frame, l.start_frame))
    dets = sorted(detections, key=lambda e: e.frame)
    used = [False] * len(dets)
    assigned: dict[int, tuple[str, int]] = {}

    def window(lab: Label) -> range:
        return range(lab.end_frame - lab.tolerance, lab.end_frame + lab.tolerance + 1)

    for gi, lab in enumerate(truth):
        w = window(lab)
        for di, det in enumerate(dets):
            if not used[di] and det.frame in w and det.label == lab.label and det.object == lab.object:
                used[di] = True
                assigned[gi] = ("correct", di)
                break
    for gi, lab in enumerate(truth):
        if gi in assigned:
            continue
        w = window(lab)
        for di, det in enumerate(dets):
            if not used[di] and det.frame in w:
                used[di] = True
                assigned[gi] = ("substitution", di)
                break
    m = PrimitiveMatch()
    for gi, lab in enumerate(truth):
        kind, di = assigned.get(gi, ("deletion", -1))
        if kind == "correct":
            m.correct.append((lab, dets[di]))
        elif kind == "substitution":
            m.substitution.append((lab, dets[di]))
        else:
            m.deletion.append(lab)
    m.insertion = [d for d, u in zip(dets, used) if not u]
    return m


def _counts() -> dict:
    return {"truth": 0, "correct": 0, "substitution": 0, "insertion": 0, "deletion": 0}


def _finish(c: dict) -> dict:
    c["per"] = _rate(c["substitution"] + c["insertion"] + c["deletion"], c["truth"])
    return c


def score_primitives(pairs: Iterable[tuple[Result, Annotations]]) -> dict:
    """PER per primitive, per camera, per error type and overall (Li et al. Table II, Fig. 6, Fig. 7)."""
    per_prim: dict[str, dict] = defaultdict(_counts)
    per_cam: dict[str, dict] = defaultdict(_counts)
    overall = _counts()
    n_results = 0
    for result, ann in pairs:
        n_results += 1
        m = match_primitives(ann.layer("primitive"), result.layer("primitive"))
        cam = result.camera or "-"
        for bucket in (overall, per_cam[cam]):
            bucket["truth"] += len(m.correct) + len(m.substitution) + len(m.deletion)
            bucket["correct"] += len(m.correct)
            bucket["substitution"] += len(m.substitution)
            bucket["deletion"] += len(m.deletion)
            bucket["insertion"] += len(m.insertion)
        for lab, _ in m.correct:
            k = per_prim[primitive_name(lab.label, lab.object)]
            k["truth"] += 1
            k["correct"] += 1
        for lab, _ in m.substitution:
            k = per_prim[primitive_name(lab.label, lab.object)]
            k["truth"] += 1
            k["substitution"] += 1
        for lab in m.deletion:
            k = per_prim[primitive_name(lab.label, lab.object)]
            k["truth"] += 1
            k["deletion"] += 1
        for det in m.insertion:  # an insertion is charged to the primitive that was (wrongly) detected
            per_prim[primitive_name(det.label or "", det.object)]["insertion"] += 1
    total = overall["truth"]
    per_type = {k: {"count": overall[k], "rate": _rate(overall[k], total)} for k in ("substitution", "insertion", "deletion")}
    return {
        "results": n_results,
        "overall": _finish(overall),
        "per_primitive": {k: _finish(v) for k, v in sorted(per_prim.items())},
        "per_camera": {k: _finish(v) for k, v in sorted(per_cam.items())},
        "per_type": per_type,
    }


# ---------------------------------------------------------------------------
# tasks
# ---------------------------------------------------------------------------


def task_decision(result: Result) -> Optional[str]:
    """The result's task decision: its highest-scoring task event (None = rejected or none)."""
    tasks = result.layer("task")
    if not tasks:
        return None
    best = max(tasks, key=lambda e: (e.label is not None, -math.inf if e.score is None else e.score))
    return best.label


def score_tasks(pairs: Iterable[tuple[Result, Annotations]]) -> dict:
    """Task error rate per task (Li et al. Table III). Each result (sequence x camera) is one decision."""
    per: dict[str, dict] = defaultdict(lambda: {"num": 0, "errors": 0, "rejected": 0})
    for result, ann in pairs:
        truth = ann.layer("task")
        if not truth:
            continue
        gt = max(truth, key=lambda l: l.end_frame - l.start_frame).label
        dec = task_decision(result)
        c = per[gt]
        c["num"] += 1
        if dec != gt:
            c["errors"] += 1
            if dec is None:
                c["rejected"] += 1
    out = {k: dict(v, er=_rate(v["errors"], v["num"])) for k, v in sorted(per.items())}
    num = sum(v["num"] for v in per.values())
    err = sum(v["errors"] for v in per.values())
    return {"per_task": out, "overall": {"num": num, "errors": err, "er": _rate(err, num)}}


# ---------------------------------------------------------------------------
# working actions
# ---------------------------------------------------------------------------


def _overlaps(a0: int, a1: int, b0: int, b1: int) -> bool:
    return a0 <= b1 and b0 <= a1


def _action_counts() -> dict:
    return {"total": 0, "correct": 0, "duplicate": 0, "deletion": 0, "substitution": 0, "insertion": 0, "_db": [], "_de": []}


def score_actions(pairs: Iterable[tuple[Result, Annotations, float]], classes: Optional[list[str]] = None) -> dict:
    """Hahn et al. Table 1 metrics per working-action class (formats.md §4).

    ``pairs`` holds (result, annotations, fps). ``classes`` are the scored
    labels; by default every ground-truth action label except ``transfer``
    and ``unknown``. Detections of unscored labels neither substitute nor
    insert, so emitting transfer segments does not turn deletions into
    substitutions.
    """
    pairs = list(pairs)
    if classes is None:
        found = {l.label for _, a, _ in pairs for l in a.layer("action")}
        classes = sorted(found - set(NON_WORKING_ACTIONS))
    scored = set(classes)
    per = {c: _action_counts() for c in classes}
    for result, ann, fps in pairs:
        gts = [l for l in ann.layer("action") if l.label in scored]
        dets = sorted((e for e in result.layer("action") if e.label in scored), key=lambda e: (e.start_frame, e.end_frame))
        explained = [False] * len(dets)  # part of a correct/duplicate/substitution
        for g in gts:
            c = per[g.label]
            c["total"] += 1
            over = [i for i, d in enumerate(dets) if _overlaps(g.start_frame, g.end_frame, d.start_frame, d.end_frame)]
            same = [i for i in over if dets[i].label == g.label]
            if same:
                c["correct"] += 1
                c["duplicate"] += len(same) - 1
                first = dets[same[0]]
                c["_db"].append((first.start_frame - g.start_frame) / fps * 1000.0)
                c["_de"].append((first.end_frame - g.end_frame) / fps * 1000.0)
                for i in same:
                    explained[i] = True
            elif over:
                c["substitution"] += 1
                for i in over:
                    explained[i] = True
            else:
                c["deletion"] += 1
        for i, d in enumerate(dets):
            if explained[i]:
                continue
            hits_own = any(g.label == d.label and _overlaps(g.start_frame, g.end_frame, d.start_frame, d.end_frame) for g in gts)
            if not hits_own:
                per[d.label]["insertion"] += 1

    def finish(c: dict) -> dict:
        db, de = c.pop("_db"), c.pop("_de")
        c["recognition_rate"] = _rate(c["correct"], c["total"])
        c["word_error_rate"] = _rate(c["substitution"] + c["insertion"] + c["deletion"], c["total"])
        for key, vals in (("delay_begin", db), ("delay_end", de)):
            c[f"{key}_mean_ms"] = (sum(vals) / len(vals)) if vals else None
            c[f"{key}_std_ms"] = _std(vals)
        return c

    all_c = _action_counts()
    for c in per.values():
        for k in ("total", "correct", "duplicate", "deletion", "substitution", "insertion"):
            all_c[k] += c[k]
        all_c["_db"] += c["_db"]
        all_c["_de"] += c["_de"]
    return {"per_action": {k: finish(v) for k, v in per.items()}, "overall": finish(all_c)}


def _std(vals: list[float]) -> Optional[float]:
    if len(vals) < 2:
        return 0.0 if vals else None
    m = sum(vals) / len(vals)
    return math.sqrt(sum((v - m) ** 2 for v in vals) / (len(vals) - 1))


# ---------------------------------------------------------------------------
# files
# ---------------------------------------------------------------------------


def _result_files(paths: list[Path]) -> list[Path]:
    files: list[Path] = []
    for p in paths:
        if p.is_dir():
            files.extend(sorted(q for q in p.glob("*.json")))
        elif p.is_file():
            files.append(p)
        else:
            raise FormatError(str(p), None, "no such result file or directory")
    if not files:
        raise FormatError(", ".join(map(str, paths)), None, "no result files found")
    return files


def evaluate(results: list[Result], annotations: dict[str, Annotations], fps: Optional[dict[str, float]] = None) -> dict:
    """Score results against ground truth; ``fps`` maps sequence id -> frame rate (for delays in ms)."""
    fps = fps or {}
    report: dict = {}
    missing = sorted({r.sequence for r in results if r.sequence not in annotations})
    if missing:
        raise FormatError(None, "annotations", f"no ground truth for sequence(s): {', '.join(missing)}")
    table = [r for r in results if r.scenario == "tabletop"]
    work = [r for r in results if r.scenario == "workcell"]
    if table:
        pairs = [(r, annotations[r.sequence]) for r in table]
        report["primitives"] = score_primitives(pairs)
        report["tasks"] = score_tasks(pairs)
    if work:
        report["actions"] = score_actions([(r, annotations[r.sequence], fps.get(r.sequence, PAPER_FPS["workcell"])) for r in work])
    return report


def evaluate_paths(result_paths: list[Path], annotations_dir: Path, fps: Optional[dict[str, float]] = None) -> dict:
    """Read result files (or directories of them) and ``annotations_dir/<sequence>.json``, then :func:`evaluate`."""
    results = [read_result(f) for f in _result_files(result_paths)]
    anns: dict[str, Annotations] = {}
    for seq in sorted({r.sequence for r in results}):
        f = Path(annotations_dir) / f"{seq}.json"
        if not f.is_file():
            raise FormatError(str(f), None, f"no ground truth for sequence {seq!r}")
        anns[seq] = read_annotations(f)
    return evaluate(results, anns, fps)


def _pct(v: Optional[float]) -> str:
    return "-" if v is None else f"{v:.1f}"


def _ms(v: Optional[float]) -> str:
    return "-" if v is None else f"{v:.0f}"


def format_report(report: dict) -> str:
    """The §4 tables as plain text."""
    lines: list[str] = []
    if "primitives" in report:
        p = report["primitives"]
        lines.append("Primitives (Li et al. Table II)")
        lines.append(f"{'primitive':<16}{'truth':>6}{'C':>5}{'S':>5}{'I':>5}{'D':>5}{'PER%':>8}")
        for name, c in [*p["per_primitive"].items(), ("overall", p["overall"])]:
            lines.append(f"{name:<16}{c['truth']:>6}{c['correct']:>5}{c['substitution']:>5}{c['insertion']:>5}{c['deletion']:>5}{_pct(c['per']):>8}")
        lines.append("")
        lines.append("per camera: " + ", ".join(f"{k} {_pct(v['per'])}%" for k, v in p["per_camera"].items()))
        lines.append("per error type: " + ", ".join(f"{k} {v['count']} ({_pct(v['rate'])}%)" for k, v in p["per_type"].items()))
        lines.append("")
    if "tasks" in report:
        t = report["tasks"]
        lines.append("Tasks (Li et al. Table III)")
        lines.append(f"{'task':<18}{'num':>5}{'errors':>8}{'rejected':>10}{'ER%':>7}")
        for name, c in t["per_task"].items():
            lines.append(f"{name:<18}{c['num']:>5}{c['errors']:>8}{c['rejected']:>10}{_pct(c['er']):>7}")
        lines.append("")
    if "actions" in report:
        a = report["actions"]
        names = list(a["per_action"])
        lines.append("Working actions (Hahn et al. Table 1)")
        lines.append(f"{'':<24}" + "".join(f"{n:>10}" for n in names) + f"{'all':>10}")
        cols = [a["per_action"][n] for n in names] + [a["overall"]]
        for key, fmt in (
            ("total", str), ("correct", str), ("duplicate", str), ("deletion", str), ("substitution", str), ("insertion", str),
            ("recognition_rate", _pct), ("word_error_rate", _pct),
            ("delay_begin_mean_ms", _ms), ("delay_begin_std_ms", _ms), ("delay_end_mean_ms", _ms), ("delay_end_std_ms", _ms),
        ):
            lines.append(f"{key:<24}" + "".join(f"{fmt(c[key]):>10}" for c in cols))
    return "\n".join(lines).rstrip() + "\n"
