"""Li et al. III reproduced on the simulated tabletop dataset: Table II, Fig. 6, Fig. 7, Table III.

Protocol (``actrec experiment tabletop [--data D] [--seed 1] [--quick]``):

- primitives (III-A): person-specific models, trained on camera 2 only, on
  the sequences whose objects stand at the canonical place (the simulator's
  ``manifest.json`` marks them ``canonical_layout``); tested on all four
  cameras of that person's other sequences, with and without scaling, both
  with the task layer's top-down path (Li et al. Fig. 1a), and with scaling
  but bottom-up only (the top-down path switched off);
- tasks (III-B): the task models are trained on the primitive sequences
  *detected* from camera 2 (the canonical sequences and the even
  repetitions) and tested on the sequences detected from the other three
  cameras of the odd repetitions, so training and test never share a
  sequence or a view.

Writes ``<out>/tabletop.md`` (tables beside the paper's numbers),
``<out>/tabletop_error_types.png`` (Fig. 6), ``<out>/tabletop_per_camera.png``
(Fig. 7) and ``<out>/tabletop.json`` (the full reports, with every task
decision of Table III: detections, truth, decision and score).
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path
from typing import Any, Optional

from ..evaluation import PAPER_TABLE2, PAPER_TABLE2_OVERALL, PAPER_TABLE3, match_primitives, score_primitives, score_tasks, task_decision
from ..formats import Annotations, Event, Result, load_package, read_annotations
from ..progress import Progress
from ..sim import dataset_or_simulate
from .recognizer import TabletopRecognizer, primitive_symbol
from .tasks import measured_channel

TRAIN_CAMERA = "cam2"
CONDITIONS = {  # name -> run parameters
    "scaling": {"scaling": True, "top_down": True},
    "no_scaling": {"scaling": False, "top_down": True},
    "scaling_bottom_up": {"scaling": True, "top_down": False},
}


def _load_manifest(data: Path) -> dict[str, Any]:
    f = data / "manifest.json"
    if not f.is_file():
        raise ValueError(f"{f}: not found; the experiment needs the simulator's manifest (canonical_layout, person, task, repetition)")
    man = json.loads(f.read_text(encoding="utf-8"))
    for key in ("sequences",):
        if key not in man:
            raise ValueError(f"{f}: field {key!r} missing")
    return man


def _with_task_event(result: Result, label: Optional[str], score: float, last_frame: int) -> Result:
    events = [e for e in result.events if e.layer != "task"]
    events.append(Event(layer="task", label=label, start_frame=0, end_frame=last_frame, score=round(score, 6)))
    return Result(sequence=result.sequence, scenario=result.scenario, camera=result.camera, events=events)


def _symbols(result: Result) -> list[str]:
    return [primitive_symbol(e.label or "", e.object or "") for e in result.layer("primitive")]


def run_experiment(out_dir: Path, seed: int = 1, data: Optional[Path] = None, quick: bool = False) -> dict[str, Any]:
    """Simulate (or read) the dataset, train, recognise, score and write docs/results/tabletop.md."""
    t_start = time.time()
    with dataset_or_simulate("tabletop", data, seed, quick) as (data_dir, _simulated):
        return _run_experiment(Path(out_dir), seed, data_dir, quick, t_start)


def _run_experiment(out_dir: Path, seed: int, data: Path, quick: bool, t_start: float) -> dict[str, Any]:
    out_dir.mkdir(parents=True, exist_ok=True)
    man = _load_manifest(data)
    entries = man["sequences"]
    packages = {e["id"]: load_package(data / e["id"], check_videos=False) for e in entries}
    anns: dict[str, Annotations] = {e["id"]: read_annotations(data / "annotations" / f"{e['id']}.json", packages[e["id"]].meta.frame_count) for e in entries}
    cameras = sorted({c for p in packages.values() for c in p.meta.camera_ids})
    # quick (small) datasets have too few canonical sequences per person: pool the persons
    groups: dict[str, list[dict]] = {}
    for e in entries:
        groups.setdefault("all" if quick else e["person"], []).append(e)

    results: dict[str, list[Result]] = {c: [] for c in CONDITIONS}
    plain_decided: dict[str, dict[int, Result]] = {c: {} for c in CONDITIONS}  # index -> the result decided by Eq. 9 without the channel
    canon_results: dict[str, list[Result]] = {c: [] for c in CONDITIONS}
    models_info: dict[str, Any] = {}
    n_jobs = sum(len(g) for g in groups.values()) * len(CONDITIONS) * len(cameras)
    bar = Progress(n_jobs, desc="tabletop experiment")
    fit_seconds = 0.0
    recog_seconds = 0.0
    n_frames = 0
    try:
        for group, members in sorted(groups.items()):
            train = [e for e in members if e.get("canonical_layout")]
            test = [e for e in members if not e.get("canonical_layout")]
            if not train or not test:
                raise ValueError(f"group {group!r}: needs canonical-layout sequences to train on and others to test on")
            t0 = time.time()
            model = TabletopRecognizer.fit([(packages[e["id"]], anns[e["id"]]) for e in train], camera=TRAIN_CAMERA, seed=seed)
            fit_seconds += time.time() - t0
            models_info[group] = {"train": [e["id"] for e in train], "info": model.info_, "axis_scale": model.axis_scale_, "vertical_floor": model.vertical_floor_}
            for cond, params in CONDITIONS.items():
                for e in train:  # the training view of the training sequences: input of the task models
                    r = model.recognize(packages[e["id"]], TRAIN_CAMERA, seed=seed, **params)
                    canon_results[cond].append(r)
                    bar.advance(len(cameras))
                for e in test:
                    for cam in cameras:
                        t0 = time.time()
                        r = model.recognize(packages[e["id"]], cam, seed=seed, **params)
                        recog_seconds += time.time() - t0
                        n_frames += packages[e["id"]].meta.frame_count
                        results[cond].append(r)
                        bar.advance()
            # the task layer per the paper's protocol
            for cond in CONDITIONS:
                plain, channel = _task_protocol(model, members, results[cond], canon_results[cond], packages, anns)
                plain_decided[cond].update(plain)
                models_info[group].setdefault("task_channel", {})[cond] = channel
    finally:
        bar.close()

    reports: dict[str, Any] = {}
    for cond in CONDITIONS:
        pairs = [(r, anns[r.sequence]) for r in results[cond]]
        task_pairs = [(r, anns[r.sequence]) for r in results[cond] if r.camera != TRAIN_CAMERA and _is_task_test(r.sequence, entries)]
        plain = [plain_decided[cond].get(k, r) for k, r in enumerate(results[cond])]
        plain_pairs = [(r, anns[r.sequence]) for r in plain if r.camera != TRAIN_CAMERA and _is_task_test(r.sequence, entries)]
        reports[cond] = {"primitives": score_primitives(pairs), "tasks": score_tasks(task_pairs), "tasks_plain_eq9": score_tasks(plain_pairs),
                         "task_decisions": [_decision_row(r, p, ann) for (r, ann), (p, _) in zip(task_pairs, plain_pairs)]}
    meta = {
        "seed": seed,
        "data": str(data),
        "quick": quick,
        "dataset_sequences": len(entries),
        "groups": models_info,
        "fit_seconds": round(fit_seconds, 2),
        "recognition_frames_per_second": round(n_frames / recog_seconds, 1) if recog_seconds else None,
        "wall_seconds": round(time.time() - t_start, 1),
        "machine": f"{platform.machine()} {os.cpu_count()} cpus, python {platform.python_version()}",
    }
    (out_dir / "tabletop.json").write_text(json.dumps({"meta": meta, "reports": reports}, indent=1) + "\n", encoding="utf-8")
    _plots(out_dir, reports)
    (out_dir / "tabletop.md").write_text(_markdown(meta, reports), encoding="utf-8")
    print(f"wrote {out_dir / 'tabletop.md'}: PER {_pct(reports['scaling']['primitives']['overall']['per'])}% with scaling, "
          f"{_pct(reports['no_scaling']['primitives']['overall']['per'])}% without")
    return {"meta": meta, "reports": reports}


def _decision_row(result: Result, plain: Result, ann: Annotations) -> dict[str, Any]:
    """One decision of Table III, to inspect: the detections, the truth, the task chosen (None: rejected) and its score,
    with and without the detection channel."""
    truth = ann.layer("task")
    chosen, plain_chosen = result.layer("task"), plain.layer("task")  # one task event each (_with_task_event)
    return {"sequence": result.sequence, "camera": result.camera, "detected": _symbols(result),
            "truth": max(truth, key=lambda l: l.end_frame - l.start_frame).label if truth else None,
            "decided": task_decision(result), "score": chosen[0].score if chosen else None,
            "decided_plain_eq9": task_decision(plain), "score_plain_eq9": plain_chosen[0].score if plain_chosen else None}


def _is_task_test(seq_id: str, entries: list[dict]) -> bool:
    e = next(x for x in entries if x["id"] == seq_id)
    return (not e.get("canonical_layout")) and int(e.get("repetition", 1)) % 2 == 1


def _task_protocol(model: TabletopRecognizer, members: list[dict], results: list[Result], canon: list[Result], packages,
                   anns: dict[str, Annotations]) -> tuple[dict[int, Result], Optional[dict[str, float]]]:
    """Train the task layer on camera-2 detections (canonical + even repetitions), decide this group's results with it.

    The detection channel's probabilities are measured on the same training
    detections against their labels (insertions per detection, deletions
    per labelled primitive, each within [0.01, 0.5]).  Returns the group's
    results decided by the plain Eq. 9 (no channel), by index into
    ``results``, and those probabilities (None without training detections).
    """
    ids = {e["id"]: e for e in members}
    train_seqs: dict[str, list[list[str]]] = {}
    inserted = detected = deleted = labelled = 0
    for r in canon + results:
        e = ids.get(r.sequence)
        if e is None or r.camera != TRAIN_CAMERA:
            continue
        if e.get("canonical_layout") or int(e.get("repetition", 1)) % 2 == 0:
            train_seqs.setdefault(e["task"], []).append(_symbols(r))
            match = match_primitives(anns[r.sequence].layer("primitive"), r.layer("primitive"))
            # a substitution is a missed primitive and a spurious detection in the channel's terms
            inserted += len(match.insertion) + len(match.substitution)
            deleted += len(match.deletion) + len(match.substitution)
            detected, labelled = detected + len(r.layer("primitive")), labelled + len(anns[r.sequence].layer("primitive"))
    plain: dict[int, Result] = {}
    if not train_seqs:
        return plain, None
    channel = measured_channel(inserted, detected, deleted, labelled)
    model.fit_tasks(train_seqs, insertion=0.0, deletion=0.0)
    for k, r in enumerate(results):
        if r.sequence in ids:
            label, score = model.tasks_.decide(_symbols(r))
            plain[k] = _with_task_event(r, label, score, packages[r.sequence].meta.frame_count - 1)
    model.fit_tasks(train_seqs, **channel)
    for k, r in enumerate(results):
        if r.sequence in ids:
            label, score = model.tasks_.decide(_symbols(r))
            results[k] = _with_task_event(r, label, score, packages[r.sequence].meta.frame_count - 1)
    return plain, {k: round(v, 4) for k, v in channel.items()}


def _pct(v: Optional[float]) -> str:
    return "-" if v is None else f"{v:.1f}"


def _plots(out_dir: Path, reports: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    types = ["substitution", "insertion", "deletion"]
    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    x = np.arange(len(types))
    for k, (cond, label) in enumerate((("scaling", "with scaling"), ("no_scaling", "without scaling"))):
        rates = [reports[cond]["primitives"]["per_type"][t]["rate"] or 0.0 for t in types]
        ax.bar(x + (k - 0.5) * 0.38, rates, 0.38, label=label)
    ax.set_xticks(x, types)
    ax.set_ylabel("error rate (% of ground-truth primitives)")
    ax.set_title("Primitive errors by type (cf. Li et al. Fig. 6)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out_dir / "tabletop_error_types.png", dpi=120)
    plt.close(fig)

    cams = sorted(reports["scaling"]["primitives"]["per_camera"])
    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    x = np.arange(len(cams))
    for k, (cond, label) in enumerate((("scaling", "with scaling"), ("no_scaling", "without scaling"))):
        rates = [reports[cond]["primitives"]["per_camera"].get(c, {}).get("per") or 0.0 for c in cams]
        ax.bar(x + (k - 0.5) * 0.38, rates, 0.38, label=label)
    ax.set_xticks(x, cams)
    ax.set_ylabel("PER (%)")
    ax.set_title("Primitive error rate per camera (cf. Li et al. Fig. 7)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out_dir / "tabletop_per_camera.png", dpi=120)
    plt.close(fig)


def _markdown(meta: dict[str, Any], reports: dict[str, Any]) -> str:
    s, n, td = reports["scaling"], reports["no_scaling"], reports["scaling_bottom_up"]
    cmd = "actrec experiment tabletop --seed {}{}{}".format(meta["seed"], " --quick" if meta["quick"] else "", "")
    L: list[str] = []
    L.append("# Li et al. 2007 reproduced: TABLETOP primitive and task recognition")
    L.append("")
    L.append(f"Command: `{cmd}` (dataset: the simulator's default tabletop dataset for seed {meta['seed']}, "
             f"{meta['dataset_sequences']} sequences x 4 cameras, no video; generated by the command itself unless `--data` is given).")
    L.append(f"Machine: {meta['machine']}; training {meta['fit_seconds']} s in all; recognition {meta['recognition_frames_per_second']} frames/s "
             f"(one camera, N = 1000 particles, all threads of a frame); wall time {meta['wall_seconds']} s.")
    L.append("")
    L.append("Protocol (Li et al. III): person-specific models trained on camera 2 only, on the sequences whose objects stand at the "
             "canonical (training) place; tested on all four cameras of every other sequence of the same person. "
             "Parameters as in the paper: N = 1000, M = 50, p0_th = 0.2, beta = 3, theta in [0.8, 1.2], sigma = 0.1. "
             "Choices the paper leaves open: docs/tabletop.md.")
    L.append("")
    L.append("## Table II: primitive error rate (PER, %)")
    L.append("")
    L.append("| primitive | truth (ours) | PER ours | PER ours, no scale | PER ours, bottom-up only | truth (paper) | PER paper | PER paper, no scale |")
    L.append("|---|---|---|---|---|---|---|---|")
    names = sorted(set(s["primitives"]["per_primitive"]) | set(PAPER_TABLE2))
    for name in names:
        a = s["primitives"]["per_primitive"].get(name, {})
        b = n["primitives"]["per_primitive"].get(name, {})
        c = td["primitives"]["per_primitive"].get(name, {})
        paper = PAPER_TABLE2.get(name)
        L.append(f"| {name} | {a.get('truth', 0)} | {_pct(a.get('per'))} | {_pct(b.get('per'))} | {_pct(c.get('per'))} | "
                 f"{paper[0] if paper else '-'} | {paper[1] if paper else '-'} | {paper[2] if paper else '-'} |")
    o, on, ot = s["primitives"]["overall"], n["primitives"]["overall"], td["primitives"]["overall"]
    L.append(f"| **overall** | {o['truth']} | **{_pct(o['per'])}** | **{_pct(on['per'])}** | {_pct(ot['per'])} | 216 | {PAPER_TABLE2_OVERALL[0]} | {PAPER_TABLE2_OVERALL[1]} |")
    L.append("")
    if o["per"] is not None and on["per"]:
        L.append(f"Scaling changes the overall PER from {_pct(on['per'])}% to {_pct(o['per'])}% "
                 f"({(on['per'] - o['per']) / on['per'] * 100:.1f}% relative; paper: 27.8% -> 21.0%, 24.5% relative).")
        L.append("")
        L.append("These are one run at one seed.  The same protocol's primitive PER moves by about 4 points with the seed "
                 "(`python -m core.tabletop.ablation DATA --seed 1 2 3 4` prints the spread; measured figures, and the task ER "
                 "at seeds 1-3, in docs/tabletop.md, \"Known gaps\", round 11).")
        L.append("")
    L.append("## Fig. 6: errors by type (% of ground-truth primitives)")
    L.append("")
    L.append("![error types](tabletop_error_types.png)")
    L.append("")
    L.append("| error type | with scaling | without scaling | with scaling, bottom-up only |")
    L.append("|---|---|---|---|")
    for t in ("substitution", "insertion", "deletion"):
        L.append(f"| {t} | {s['primitives']['per_type'][t]['count']} ({_pct(s['primitives']['per_type'][t]['rate'])}%) | "
                 f"{n['primitives']['per_type'][t]['count']} ({_pct(n['primitives']['per_type'][t]['rate'])}%) | "
                 f"{td['primitives']['per_type'][t]['count']} ({_pct(td['primitives']['per_type'][t]['rate'])}%) |")
    L.append("")
    L.append("## Fig. 7: PER per camera (%)")
    L.append("")
    L.append("![per camera](tabletop_per_camera.png)")
    L.append("")
    L.append("| camera | with scaling | without scaling | with scaling, bottom-up only |")
    L.append("|---|---|---|---|")
    for cam in sorted(s["primitives"]["per_camera"]):
        L.append(f"| {cam} | {_pct(s['primitives']['per_camera'][cam]['per'])} | {_pct(n['primitives']['per_camera'].get(cam, {}).get('per'))} | "
                 f"{_pct(td['primitives']['per_camera'].get(cam, {}).get('per'))} |")
    L.append("")
    L.append("Camera 2 is the training view, but its test sequences have other object layouts than the training ones (as in the paper).")
    L.append("")
    L.append("## Table III: task error rate (ER, %)")
    L.append("")
    L.append("Task models trained on the primitive sequences detected from camera 2 (canonical sequences and even repetitions); "
             "tested on the sequences detected from cameras 1, 3 and 4 of the odd repetitions (each sequence x camera is one decision; "
             "a rejection counts as an error).  Eq. 9 is evaluated through a detection channel (our addition, core/tabletop/tasks.py): "
             "each model may explain a detection as an insertion and miss primitives, with the insertion and deletion probabilities "
             "measured on the camera-2 training detections against their labels (per group below); the column \"plain Eq. 9\" decides "
             "the same detections without it.")
    L.append("")
    L.append("| task | num (ours) | ER ours | ER ours, plain Eq. 9 | ER ours, no scale | ER ours, bottom-up only | rejected (ours) | num (paper) | ER paper | ER paper, no scale |")
    L.append("|---|---|---|---|---|---|---|---|---|---|")
    for task in sorted(set(s["tasks"]["per_task"]) | set(PAPER_TABLE3)):
        a = s["tasks"]["per_task"].get(task, {})
        a0 = s.get("tasks_plain_eq9", {}).get("per_task", {}).get(task, {})
        b = n["tasks"]["per_task"].get(task, {})
        c = td["tasks"]["per_task"].get(task, {})
        paper = PAPER_TABLE3.get(task)
        L.append(f"| {task} | {a.get('num', 0)} | {_pct(a.get('er'))} | {_pct(a0.get('er'))} | {_pct(b.get('er'))} | {_pct(c.get('er'))} | {a.get('rejected', 0)} | "
                 f"{paper[0] if paper else '-'} | {paper[1] if paper else '-'} | {paper[2] if paper else '-'} |")
    L.append("")
    errors = [r for r in s.get("task_decisions", []) if r["decided"] != r["truth"]]
    if errors:
        L.append(f"Task errors with scaling ({len(errors)}; every decision is in tabletop.json, `task_decisions`):")
        L.append("")
        L.append("| sequence | camera | truth | decided | score | detected primitives |")
        L.append("|---|---|---|---|---|---|")
        for r in errors[:30]:
            score = "-" if r["score"] is None else f"{r['score']:.2f}"
            L.append(f"| {r['sequence']} | {r['camera']} | {r['truth']} | {r['decided'] or 'rejected'} | {score} | {', '.join(r['detected']) or '-'} |")
        L.append("")
    L.append("## Learned per-group settings")
    L.append("")
    for g, info in meta["groups"].items():
        L.append(f"- {g}: trained on {len(info['train'])} sequences; HMM states {info['info'].get('n_states')}; "
                 f"vicinity widening (a, b) {info['axis_scale']}, vertical floor (b >= kappa a) {info.get('vertical_floor')}; "
                 f"detection rules (calibrated on held-out replays) {info['info'].get('detection_rule')}; unmatched labels {info['info'].get('unmatched_labels')}; "
                 f"task-layer detection channel (from the camera-2 training detections) {info.get('task_channel')}")
    L.append("")
    return "\n".join(L)
