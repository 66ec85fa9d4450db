"""Hahn et al.'s experiment (Sec. 4, Table 1, Fig. 4) on the simulated workcell dataset.

``actrec experiment workcell [--data D] [--seed N] [--quick] [--out docs/results]``:
simulate the default dataset (2 teacher sequences for training, 20 test
sequences by 8 persons from several viewpoints) unless ``--data`` names one,
train on the training split, recognise every test sequence, score with
:func:`core.evaluation.score_actions` (formats.md §4, Table 1), measure how
disturbances (the simulator's ``manifest.json``) enter and leave safety mode,
and write ``workcell.md`` with our Table 1 beside the paper's and a Fig.
4-style plot ``workcell_fig4.png``.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Optional

import numpy as np

from core.evaluation import PAPER_TABLE1, score_actions
from core.sim import dataset_or_simulate
from core.formats import Annotations, Result, SequencePackage, find_packages, load_package, read_annotations
from core.progress import Progress

from .recognizer import WorkcellRecognizer
from .task import NON_WORKING

ENTER_LIMIT_S = 0.5
RETURN_LIMIT_S = 1.0


def _load_split(data: Path) -> tuple[list[tuple[SequencePackage, Annotations]], list[tuple[SequencePackage, Annotations]], dict]:
    manifest_path = data / "manifest.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.is_file() else {"sequences": []}
    split = {s["id"]: s.get("split") for s in manifest.get("sequences", [])}
    train, test = [], []
    for p in find_packages(data):
        pkg = load_package(p, check_videos=False)
        if pkg.scenario != "workcell":
            continue
        ann_path = data / "annotations" / f"{pkg.id}.json"
        ann = read_annotations(ann_path, pkg.meta.frame_count) if ann_path.is_file() else pkg.annotations
        if ann is None:
            continue
        is_train = split.get(pkg.id) == "train" if pkg.id in split else "-train-" in pkg.id
        (train if is_train else test).append((pkg, ann))
    if not train or not test:
        raise ValueError(f"{data}: need labeled training and test sequences (manifest.json split, or '-train-' in the id); found {len(train)} and {len(test)}")
    return train, test, manifest


def live_episodes(modes: list[str]) -> list[tuple[int, int]]:
    """[first, last] frames of each run of per-frame ``mode == "safety"`` (what a robot controller sees live)."""
    out: list[tuple[int, int]] = []
    start = None
    for t, m in enumerate(modes + ["regular"]):
        if m == "safety" and start is None:
            start = t
        elif m != "safety" and start is not None:
            out.append((start, t - 1))
            start = None
    return out


def disturbance_report(traces_modes: dict[str, list[tuple[int, int]]], manifest: dict, truth: dict[str, Annotations], fps: dict[str, float]) -> dict:
    """Per disturbance of the manifest: when safety mode was entered and left, live.

    ``traces_modes`` holds the live safety episodes per sequence (the frames
    whose trace says ``mode == "safety"``, :func:`live_episodes`).
    ``enter_ms``: first safety frame of the first overlapping episode minus
    the disturbance's first frame; ``return_ms``: first regular frame after
    the last overlapping episode minus the first frame after the
    disturbance (the transfer back to work starts there);
    ``return_after_action_ms``: the same against the begin of the next
    working action.  ``false_episodes``: episodes overlapping no disturbance.
    """
    rows = []
    false = 0
    for entry in manifest.get("sequences", []):
        sid = entry["id"]
        if sid not in traces_modes:
            continue
        episodes = traces_modes[sid]
        used: set[int] = set()
        f = fps[sid]
        actions = [l for l in truth[sid].layer("action") if l.label not in NON_WORKING]
        for k, (a, b) in enumerate(entry.get("disturbances", [])):
            kind = (entry.get("disturbance_kinds") or [""] * 99)[k] if k < len(entry.get("disturbance_kinds") or []) else ""
            hit = [i for i, (s, e) in enumerate(episodes) if s <= b and e >= a]
            nxt = [l.start_frame for l in actions if l.start_frame > b]
            row = {"sequence": sid, "kind": kind, "start": a, "end": b, "entered": bool(hit)}
            if hit:
                used.update(hit)
                s0, e0 = episodes[hit[0]][0], episodes[hit[-1]][1]
                row.update(enter_ms=(s0 - a) / f * 1000.0, return_ms=(e0 - b) / f * 1000.0)
                row["return_after_action_ms"] = (e0 + 1 - nxt[0]) / f * 1000.0 if nxt else None
            rows.append(row)
        false += len(set(range(len(episodes))) - used)
    return {"disturbances": rows, "false_episodes": false}


def _fig4(path: Path, traces, ann: Annotations, fps: float, sites: list[str], title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    T = len(traces)
    t = np.arange(T) / fps
    d = {k: np.array([tr.d_output.get(k, np.nan) for tr in traces]) for k in ["unknown", "transfer", *sites]}
    fig, axes = plt.subplots(3, 1, figsize=(11, 7), sharex=True, gridspec_kw={"height_ratios": [1, 1.6, 1.1]})
    axes[0].plot(t, d["unknown"], color="k", lw=1)
    safety = np.array([tr.mode == "safety" for tr in traces])
    axes[0].fill_between(t, 0, 1, where=safety, color="orange", alpha=0.3, step="mid", label="safety mode")
    axes[0].set_ylabel("d~_unknown")
    axes[0].set_ylim(0, 1.05)
    axes[0].legend(loc="upper right", fontsize=8)
    colours = {"transfer": "tab:blue"}
    palette = ["tab:red", "k", "tab:green", "tab:brown", "tab:purple", "tab:cyan", "tab:olive"]
    for i, s in enumerate(sites):
        colours[s] = palette[i % len(palette)]
    for k in ["transfer", *sites]:
        axes[1].plot(t, d[k], color=colours[k], lw=1, label=k)
    axes[1].set_ylabel("d~_output")
    axes[1].set_ylim(0, 1.05)
    axes[1].legend(loc="upper right", fontsize=8, ncol=len(sites) + 1)
    lanes = {"GT": ann.layer("action"), "recognised": [e for tr in traces for e in tr.events if e.layer == "action"]}
    for row, (name, segs) in enumerate(lanes.items()):
        y = 1 - row
        for s in segs:
            lab = s.label
            col = colours.get(lab, "0.6") if lab != "unknown" else "orange"
            axes[2].barh(y, (s.end_frame - s.start_frame + 1) / fps, left=s.start_frame / fps, color=col, height=0.6)
            if lab not in ("transfer",) and (s.end_frame - s.start_frame) / fps > 0.8:
                axes[2].text((s.start_frame + s.end_frame) / 2 / fps, y, lab, ha="center", va="center", fontsize=7, color="w")
    axes[2].set_yticks([1, 0])
    axes[2].set_yticklabels(list(lanes))
    axes[2].set_xlabel("time [s]")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fmt(v: Optional[float], nd: int = 1) -> str:
    return "–" if v is None else f"{v:.{nd}f}"


def run_experiment(out_dir: Path, seed: int = 1, data: Optional[Path] = None, quick: bool = False) -> dict:
    """Reproduce Hahn et al. Table 1 / Fig. 4 on simulated data; writes ``out_dir/workcell.md`` and ``workcell_fig4.png``."""
    t_start = time.monotonic()
    with dataset_or_simulate("workcell", data, seed, quick) as (data_dir, simulated):
        return _run_experiment(Path(out_dir), seed, data_dir, quick, simulated, t_start)


def _run_experiment(out_dir: Path, seed: int, data: Path, quick: bool, simulated: bool, t_start: float) -> dict:
    os.environ.setdefault("MPLBACKEND", "Agg")
    out_dir.mkdir(parents=True, exist_ok=True)
    data_note = f"simulated here: `simulate_dataset(seed={seed}, video=False, small={quick})`" if simulated else f"`{data}`"
    train, test, manifest = _load_split(data)
    model = WorkcellRecognizer.fit(train, seed=seed)
    sites = model.sites_
    pairs, modes, fps, all_traces = [], {}, {}, {}
    frames = 0
    t_rec = 0.0
    bar = Progress(len(test), desc="workcell experiment")
    for pkg, ann in test:
        t0 = time.perf_counter()
        traces = list(model.run(pkg))
        t_rec += time.perf_counter() - t0
        frames += len(traces)
        events = [e for tr in traces for e in tr.events]
        pairs.append((Result(sequence=pkg.id, scenario="workcell", events=events), ann, pkg.meta.fps))
        modes[pkg.id] = live_episodes([tr.mode for tr in traces])
        fps[pkg.id] = pkg.meta.fps
        all_traces[pkg.id] = (traces, ann, pkg)
        bar.advance()
    bar.close()
    table = score_actions(pairs, classes=sites)
    dist = disturbance_report(modes, manifest, {p.id: a for p, a in test}, fps)

    # Fig. 4: a test sequence with a disturbance if there is one
    disturbed = [r["sequence"] for r in dist["disturbances"]]
    example = disturbed[0] if disturbed else test[0][0].id
    traces, ann, pkg = all_traces[example]
    fig_path = out_dir / "workcell_fig4.png"
    _fig4(fig_path, traces, ann, pkg.meta.fps, sites, f"{example}: d~_unknown (top), d~_output (middle), recognised vs ground truth (bottom)")

    persons = sorted({(s.get("person")) for s in manifest.get("sequences", []) if s.get("split") == "test" and s.get("person")})
    report = {
        "table": table,
        "disturbances": dist,
        "frames": frames,
        "recognition_fps_wall": frames / t_rec if t_rec > 0 else None,
        "train": [p.id for p, _ in train],
        "test": [p.id for p, _ in test],
        "example": example,
    }
    _write_markdown(out_dir / "workcell.md", report, model, data_note, seed, quick, persons, time.monotonic() - t_start)
    print(f"workcell experiment: RR {_fmt(table['overall']['recognition_rate'])} %, WER {_fmt(table['overall']['word_error_rate'])} % -> {out_dir / 'workcell.md'}")
    return report


def _write_markdown(path: Path, report: dict, model: WorkcellRecognizer, data_note: str, seed: int, quick: bool, persons: list, seconds: float) -> None:
    table = report["table"]
    per = table["per_action"]
    sites = model.sites_
    cmd = "actrec experiment workcell --seed {}{}".format(seed, " --quick" if quick else "")
    lines = [
        "# Workcell recognition (Hahn et al.) — Table 1 and Fig. 4 reproduced on simulated data",
        "",
        f"Command: `{cmd}` (seed {seed}); dataset {data_note}.",
        f"Trained on {len(report['train'])} teacher sequence(s) ({', '.join(report['train'])}); tested on "
        f"{len(report['test'])} sequences" + (f" by {len(persons)} persons ({', '.join(persons)})" if persons else "") + ", several viewpoints.",
        f"Recogniser defaults (N = {model.params.N}, M = {model.params.M}, W = {model.params.W}, LDT eps = {model.params.eps}, "
        f"time scales {', '.join(f'{s:g}' for s in model.params.time_scales)}); see docs/workcell.md for every choice.",
        f"{report['frames']} test frames recognised at {_fmt(report['recognition_fps_wall'], 0)} frames/s (wall clock, shared machine; "
        f"bench/bench_workcell.py measures speed properly). Whole experiment: {seconds:.0f} s.",
        "",
        "## Table 1: ours (simulated test set) beside the paper's (20 real sequences)",
        "",
        "| | " + " | ".join(f"{s} ours | {s} paper" for s in sites) + " |",
        "|---|" + "---|---|" * len(sites),
    ]

    def row(name: str, key: str, nd: int = 0) -> str:
        cells = []
        for s in sites:
            o = per.get(s, {}).get(key)
            p = PAPER_TABLE1.get(s, {}).get(key)
            cells.append(_fmt(o, nd) if isinstance(o, (int, float)) or o is None else str(o))
            cells.append("–" if p is None else (f"{p:.{nd}f}" if isinstance(p, float) else str(p)))
        return f"| {name} | " + " | ".join(cells) + " |"

    lines += [
        row("Total [#]", "total"),
        row("Correct [#]", "correct"),
        row("Duplicate [#]", "duplicate"),
        row("Deletion [#]", "deletion"),
        row("Substitution [#]", "substitution"),
        row("Insertion [#]", "insertion"),
        row("Recognition rate [%]", "recognition_rate", 1),
        row("Word error rate [%]", "word_error_rate", 1),
        row("Delay begin, mean [ms]", "delay_begin_mean_ms"),
        row("Delay begin, std [ms]", "delay_begin_std_ms"),
        row("Delay end, mean [ms]", "delay_end_mean_ms"),
        row("Delay end, std [ms]", "delay_end_std_ms"),
        "",
    ]
    o = table["overall"]
    lines += [
        f"Overall: {o['correct']}/{o['total']} correct, recognition rate {_fmt(o['recognition_rate'])} %, word error rate "
        f"{_fmt(o['word_error_rate'])} % (paper: > 90 %, about 10 %), begin delay {_fmt(o['delay_begin_mean_ms'], 0)} ± "
        f"{_fmt(o['delay_begin_std_ms'], 0)} ms, end delay {_fmt(o['delay_end_mean_ms'], 0)} ± {_fmt(o['delay_end_std_ms'], 0)} ms.",
        "Scoring: formats.md §4 (core.evaluation.score_actions); word error rate = (S + I + D) / total, duplicates are counted but not errors.",
        "",
        "## Disturbances and safety mode",
        "",
    ]
    dist = report["disturbances"]
    rows = dist["disturbances"]
    if rows:
        fps_ms = [r for r in rows if r["entered"]]
        n_enter = sum(1 for r in fps_ms if r["enter_ms"] <= ENTER_LIMIT_S * 1000)
        n_ret = sum(1 for r in fps_ms if r["return_ms"] <= RETURN_LIMIT_S * 1000)
        enter = [r["enter_ms"] for r in fps_ms]
        ret = [r["return_ms"] for r in fps_ms]
        ret_act = [r["return_after_action_ms"] for r in fps_ms if r.get("return_after_action_ms") is not None]
        lines += [
            f"{len(fps_ms)} of {len(rows)} disturbances entered safety mode; {n_enter} within {ENTER_LIMIT_S} s of the disturbance's first frame, "
            f"{n_ret} returned to regular mode within {RETURN_LIMIT_S} s of its last frame. False safety episodes (overlapping no disturbance): "
            f"{dist['false_episodes']} in {len(report['test'])} test sequences.",
            "",
            f"Entry delay {np.mean(enter):.0f} ms mean (min {np.min(enter):.0f}, max {np.max(enter):.0f}); return delay after the disturbance's "
            f"last frame {np.mean(ret):.0f} ms mean (max {np.max(ret):.0f})"
            + (f"; relative to the begin of the next working action {np.mean(ret_act):.0f} ms mean (max {np.max(ret_act):.0f})" if ret_act else "")
            + ".",
            "",
            "| sequence | kind | frames | entered after [ms] | left after its end [ms] | left vs. next action begin [ms] |",
            "|---|---|---|---|---|---|",
        ]
        for r in rows:
            if r["entered"]:
                lines.append(
                    f"| {r['sequence']} | {r['kind']} | {r['start']}–{r['end']} | {r['enter_ms']:.0f} | {r['return_ms']:.0f} | {_fmt(r.get('return_after_action_ms'), 0)} |"
                )
            else:
                lines.append(f"| {r['sequence']} | {r['kind']} | {r['start']}–{r['end']} | not entered | – | – |")
        lines.append("")
        lines.append(
            "Entry: the path test (docs/workcell.md) flags the wrist once it is farther from every path the HMM "
            "expects (site of a likely state -> next site of the cycle) than the teachers' known motion was at that "
            "point of the path. A disturbance that leaves the site sideways, backwards or upwards is seen within "
            "a few frames; a reach that first heads along the expected transfer (or passes a site) looks like that "
            "transfer until it overshoots, and is seen late. Return: a window that closes in on a site as the training "
            "transfers do returns to regular mode before the wrist is back in the known envelope, so the return comes "
            "while the worker is still on the way back; \"left after its end\" is measured from the first frame after "
            "the `unknown` segment (the worker turns back to the cycle there), the last column against the begin of "
            "the next working action (negative: regular mode before that action began)."
        )
    else:
        lines.append(f"No disturbances in this dataset. False safety episodes: {dist['false_episodes']}.")
    lines += [
        "",
        "## Fig. 4-style plot",
        "",
        f"![Fig. 4 for {report['example']}](workcell_fig4.png)",
        "",
        f"`{report['example']}`. Top: d~_unknown with the safety episodes shaded. Middle: the other components of d~_output "
        "(transfer and one per site). Bottom: recognised action segments against ground truth (orange: the disturbance).",
        "",
    ]
    path.write_text("\n".join(lines))
