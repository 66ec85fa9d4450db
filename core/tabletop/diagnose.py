"""Error analysis of the tabletop recogniser (Li et al. III protocol): why each primitive error happens.

``python -m core.tabletop.diagnose DATA [--person p1] [--cameras cam2,cam3] [--param k=v ...] [--train k=v ...]``

For every test sequence x camera it runs the recogniser with traces and
lists, per error (deletion, insertion, substitution): sequence, camera,
primitive, frame, the pre-segment of the object's thread around it (start
kind, bounds), the peak of the primitive's end probability (Eq. 8) in the
label's tolerance window, and which model peaked highest there.  It also
reports the pre-segmentation coverage of the labels (which share of labeled
primitives gets a segment containing its time stamp) and, per camera, the
mean (|d|, |v|) of the labeled primitives relative to camera 2 (how much the
views actually distort the features the scaling vector theta absorbs).
"""

from __future__ import annotations

import argparse
import json
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from ..evaluation import match_primitives, primitive_name
from ..formats import Result, load_package, read_annotations
from .features import package_threads, segment_start_kind, segment_thread
from .experiment import TRAIN_CAMERA, _load_manifest
from .recognizer import TabletopRecognizer


def _kv(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for it in items:
        k, _, v = it.partition("=")
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def _segment_at(segs: list[tuple[int, int]], frame: int, tol: int) -> tuple[int, int] | None:
    best = None
    for s, e in segs:
        dist = 0 if s <= frame <= e else min(abs(s - frame), abs(e - frame))
        if dist <= tol and (best is None or dist < best[0]):
            best = (dist, (s, e))
    return None if best is None else best[1]


def diagnose(data: Path, persons: list[str] | None, cameras: list[str] | None, run_params: dict[str, Any], train_params: dict[str, Any],
             seed: int = 1, verbose: bool = True) -> dict[str, Any]:
    man = _load_manifest(data)
    entries = [e for e in man["sequences"] if persons is None or e["person"] in persons]
    by_person: dict[str, list[dict]] = defaultdict(list)
    for e in entries:
        by_person[e["person"]].append(e)
    rows: list[dict[str, Any]] = []
    coverage: dict[tuple[str, str], list[int]] = defaultdict(lambda: [0, 0])
    feat_stats: dict[tuple[str, str], list[np.ndarray]] = defaultdict(list)
    totals = Counter()
    for person, members in sorted(by_person.items()):
        pk = {e["id"]: load_package(data / e["id"], check_videos=False) for e in members}
        an = {e["id"]: read_annotations(data / "annotations" / f"{e['id']}.json", pk[e["id"]].meta.frame_count) for e in members}
        train = [e for e in members if e.get("canonical_layout")]
        test = [e for e in members if not e.get("canonical_layout")]
        model = TabletopRecognizer.fit([(pk[e["id"]], an[e["id"]]) for e in train], camera=TRAIN_CAMERA, seed=seed, **train_params)
        for e in test:
            pkg, ann = pk[e["id"]], an[e["id"]]
            for cam in cameras or pkg.meta.camera_ids:
                _hand, threads = model.threads(pkg, cam)
                segs = {th.track.type: segment_thread(th, model.train_params_.exit_frames) for th in threads}
                tracks = {th.track.type: th for th in threads}
                pend: dict[str, np.ndarray] = {}
                events = []
                T = pkg.meta.frame_count
                for tr in model.run(pkg, cam, seed=seed, **run_params):
                    for key, v in tr.pend.items():
                        pend.setdefault(key, np.zeros(T))[tr.frame] = v
                    events.extend(ev for ev in tr.events if ev.layer == "primitive")
                labels = ann.layer("primitive")
                for lab in labels:
                    seg = _segment_at(segs.get(lab.object, []), lab.end_frame, 0)
                    coverage[(primitive_name(lab.label, lab.object), cam)][0] += seg is not None
                    coverage[(primitive_name(lab.label, lab.object), cam)][1] += 1
                    th = tracks.get(lab.object)
                    if th is not None:
                        sl = slice(max(lab.start_frame, lab.end_frame - lab.tolerance), lab.end_frame + 1)
                        ok = th.valid[sl]
                        if ok.any():
                            feat_stats[(primitive_name(lab.label, lab.object), cam)].append(
                                np.array([np.mean(th.d[sl][ok]), np.mean(np.abs(th.v[sl][ok]))]))
                m = match_primitives(labels, events)
                totals["truth"] += len(labels)
                totals["deletion"] += len(m.deletion)
                totals["insertion"] += len(m.insertion)
                totals["substitution"] += len(m.substitution)

                def context(obj_type: str, frame: int, tol: int) -> dict[str, Any]:
                    seg = _segment_at(segs.get(obj_type, []), frame, tol)
                    th = tracks.get(obj_type)
                    lo, hi = max(0, frame - tol), min(T, frame + tol + 1)
                    peaks = {k: float(v[lo:hi].max()) for k, v in pend.items() if k.startswith(obj_type) and v[lo:hi].max() > 0}
                    winner = max(peaks, key=peaks.get) if peaks else None
                    return {"segment": seg, "start_kind": None if seg is None or th is None else segment_start_kind(th.track, seg[0]),
                            "pend_peaks": {k: round(v, 3) for k, v in sorted(peaks.items(), key=lambda kv: -kv[1])[:3]}, "winner": winner,
                            "min_d": None if th is None or not np.isfinite(th.d[lo:hi]).any() else round(float(np.nanmin(th.d[lo:hi])), 2)}

                for lab in m.deletion:
                    rows.append({"kind": "deletion", "seq": e["id"], "cam": cam, "primitive": primitive_name(lab.label, lab.object),
                                 "frame": lab.end_frame, **context(lab.object, lab.end_frame, lab.tolerance)})
                for lab, ev in m.substitution:
                    rows.append({"kind": "substitution", "seq": e["id"], "cam": cam, "primitive": primitive_name(lab.label, lab.object),
                                 "detected": primitive_name(ev.label, ev.object), "frame": lab.end_frame, **context(lab.object, lab.end_frame, lab.tolerance)})
                for ev in m.insertion:
                    near = min(labels, key=lambda l: abs(l.end_frame - ev.frame), default=None)
                    rows.append({"kind": "insertion", "seq": e["id"], "cam": cam, "primitive": primitive_name(ev.label, ev.object), "frame": ev.frame,
                                 "score": ev.score, "nearest_truth": None if near is None else f"{primitive_name(near.label, near.object)}@{near.end_frame}",
                                 **context(ev.object, ev.frame, 0)})
    if verbose:
        for r in rows:
            print(json.dumps(r))
    summary: dict[str, Any] = {"totals": dict(totals)}
    summary["per_error"] = Counter(f"{r['kind']} {r['primitive']} ({r['start_kind']})" for r in rows).most_common()
    summary["coverage"] = {f"{k[0]} {k[1]}": f"{v[0]}/{v[1]}" for k, v in sorted(coverage.items())}
    ratios = {}
    for (prim, cam), vals in sorted(feat_stats.items()):
        ref = feat_stats.get((prim, TRAIN_CAMERA))
        if ref and cam != TRAIN_CAMERA and vals:
            ratios[f"{prim} {cam}"] = [round(float(x), 3) for x in np.mean(vals, axis=0) / np.maximum(np.mean(ref, axis=0), 1e-9)]
    summary["feature_ratio_vs_cam2 (d, |v|)"] = ratios
    return summary


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("--person", action="append")
    ap.add_argument("--cameras")
    ap.add_argument("--param", action="append", default=[], help="run parameter k=v")
    ap.add_argument("--train", action="append", default=[], help="training parameter k=v")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    s = diagnose(a.data, a.person, a.cameras.split(",") if a.cameras else None, _kv(a.param), _kv(a.train), a.seed, not a.quiet)
    print(json.dumps(s, indent=1))


if __name__ == "__main__":
    main()
