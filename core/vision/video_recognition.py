"""Tabletop recognition from rendered video against recognition from the simulator's exact observations (issue 5).

``python -m core.vision.video_recognition --out DIR [--seed 1] [--reps 4 5] [--persons p1 p2] [--tasks ...] [--no-fuse-views] [--image-size 640x480]``

Li et al.'s protocol as in ``actrec experiment tabletop``: person-specific
models trained on camera 2 of the canonical-layout repetitions, tested on all
four cameras of the chosen later repetitions, whose packages are rendered
with video.  With ``--train-from same`` (default) the training repetitions are
rendered and detected too and every condition's models learn from
observations of its own kind (Li et al. trained on their own tracker's
output); ``--train-from exact`` trains all conditions on the simulator's
exact observations.  Each test package is recognised three times:

- ``exact``: the simulator's ``hand2d.csv`` and ``objects.csv``;
- ``video hand``: the hand detected from the video, the exact objects;
- ``video hand + objects``: hand and objects detected from the video (the
  view templates the package carries, SIFT + NCC, views fused).

The detected packages are written under ``DIR/detected`` once and reused on a
rerun (the detection is the slow part: a few minutes per package, nearly all of
it the objects); ``--objects-from EARLIER/detected`` re-detects only the hand
and keeps the objects detected there.  The
sequences are the ones of the default dataset of the same seed
(``core.sim.tabletop.simulate_sequence``), so ``exact`` agrees with the
experiment's figures for those repetitions.  ``--image-size``: every package
(training ones too) simulated and rendered by cameras of that size (the same
scene; the exact observations' features do not change with the size).
Prints a table and writes ``DIR/video_recognition_<train-from>.json``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Optional

from ..evaluation import score_primitives
from ..formats import load_package, read_annotations, write_annotations, write_package
from ..progress import Progress
from ..sim import tabletop as tt
from ..tabletop.experiment import TRAIN_CAMERA
from ..tabletop.recognizer import TabletopRecognizer
from .pipeline import detect_package

CONDITIONS = ("exact", "video hand", "video hand + objects")


def _simulated(seed: int, person: str, task: str, rep: int, root: Path, video: bool,
               image_size: tuple[int, int] = (tt.IMAGE_WIDTH, tt.IMAGE_HEIGHT)) -> Path:
    """Write one sequence of the default dataset (and its annotations) under ``root`` unless it is there.

    Raises ValueError if the package there was simulated at another image size (its detections would be stale)."""
    sid = tt.sequence_id(person, task, rep)
    pkg_dir = root / sid
    ann = root / "annotations" / f"{sid}.json"
    if (pkg_dir / "sequence.json").exists():
        have = load_package(pkg_dir, check_videos=False).meta.cameras
        if have and (have[0].width, have[0].height) != tuple(image_size):
            raise ValueError(f"{pkg_dir} was simulated at {have[0].width}x{have[0].height}, not {image_size[0]}x{image_size[1]}: "
                             "use another --out for another image size")
    if not (pkg_dir / "sequence.json").exists() or not ann.exists():
        sim = tt.simulate_sequence(seed, person, task, rep, video=video, image_size=image_size)
        if pkg_dir.exists():
            shutil.rmtree(pkg_dir)  # a half-written package of an interrupted run
        tt.write_sequence(sim, root, video=video)
        ann.parent.mkdir(parents=True, exist_ok=True)
        write_annotations(ann, sim.annotations)
    return pkg_dir


def _without_observations(pkg_dir: Path, root: Path, objects_csv: Optional[Path] = None) -> Path:
    """A copy of a package with its videos and templates but no hand2d.csv / objects.csv (what a user uploads).

    With ``objects_csv`` (an earlier run's detected objects) the copy carries that file as its objects.csv, so
    the detection finds only the hand and keeps those objects.
    """
    bare = root / pkg_dir.name
    if bare.exists():
        shutil.rmtree(bare)
    bare.mkdir(parents=True)
    pkg = load_package(pkg_dir)
    for cam in pkg.meta.cameras:
        if cam.video:
            shutil.copy2(pkg_dir / cam.video, bare / cam.video)
    if (pkg_dir / "templates").is_dir():
        shutil.copytree(pkg_dir / "templates", bare / "templates")
    meta = pkg.meta.model_copy(deep=True)
    meta.hand = None
    meta.objects = None
    if objects_csv is not None:
        shutil.copy2(objects_csv, bare / "objects.csv")
        meta.objects = "objects.csv"
    write_package(bare, meta)
    return bare


def _variants(video_root: Path, det_root: Path, bare_root: Path, sid_dir: Path,
              objects_from: Optional[Path] = None, fuse_views: bool = True) -> dict[str, Any]:
    """The three observation kinds of one rendered package (detecting it once, cached under ``det_root``).

    With ``objects_from`` (an earlier run's ``detected`` folder) a package detected there keeps its detected
    objects and only the hand is detected again (after a hand-tracker change).
    """
    det = det_root / sid_dir.name
    if not (det / "sequence.json").exists():
        objects_csv = None
        if objects_from is not None:
            earlier = load_package(objects_from / sid_dir.name, check_videos=False) if (objects_from / sid_dir.name / "sequence.json").exists() else None
            if earlier is not None and earlier.meta.objects:
                objects_csv = objects_from / sid_dir.name / earlier.meta.objects
        detect_package(_without_observations(sid_dir, bare_root, objects_csv), det_root, fuse_views=fuse_views)
    exact = load_package(sid_dir, check_videos=False)
    detected = load_package(det, check_videos=False)
    return {"exact": exact, "video hand": replace(exact, hand=detected.hand), "video hand + objects": detected}


def run(out: Path, seed: int = 1, reps: tuple[int, ...] = (4, 5), persons: tuple[str, ...] = tuple(tt.PERSONS),
        tasks: tuple[str, ...] = tt.TASKS, train_from: str = "same", objects_from: Optional[Path] = None,
        fuse_views: bool = True, image_size: tuple[int, int] = (tt.IMAGE_WIDTH, tt.IMAGE_HEIGHT)) -> dict[str, Any]:
    """``train_from="same"``: each condition's models are trained on the training sequences' observations of
    the same kind (rendered and detected like the test ones: what a user of the tool does); ``"exact"``: all
    conditions use the models trained on the simulator's exact observations.  ``objects_from``: see :func:`_variants`.
    ``fuse_views=False``: each camera's hand track as tracked (``actrec detect --no-fuse-views``)."""
    if train_from not in ("same", "exact"):
        raise ValueError(f"train_from must be 'same' or 'exact', got {train_from!r}")
    image_size = tt.check_image_size(image_size)
    out = Path(out)
    if objects_from is not None:
        objects_from = Path(objects_from)
        if not objects_from.is_dir():
            raise ValueError(f"objects_from: {objects_from} is not a folder of detected packages")
        if objects_from.resolve() == (out / "detected").resolve():
            raise ValueError(f"objects_from: {objects_from} is this run's own detected folder; choose another --out")
    video_root, det_root, bare_root = out / "video", out / "detected", out / "bare"
    canon = range(1, tt.CANONICAL_REPETITIONS + 1)
    bad = [r for r in reps if r in canon]
    if bad:
        raise ValueError(f"--reps: repetitions {bad} are canonical-layout training repetitions; test ones start at {tt.CANONICAL_REPETITIONS + 1}")
    pairs: dict[str, list] = {c: [] for c in CONDITIONS}
    t0 = time.time()
    jobs = [(p, t, r) for p in persons for t in tasks for r in list(canon) * (train_from == "same") + list(reps)]
    bar = Progress(len(jobs), desc="video recognition")
    try:
        for person in persons:
            train: dict[str, list] = {c: [] for c in CONDITIONS}
            for task in tasks:
                for rep in canon:
                    if train_from == "same":
                        d = _simulated(seed, person, task, rep, video_root, video=True, image_size=image_size)
                        kinds = _variants(video_root, det_root, bare_root, d, objects_from, fuse_views)
                        bar.advance()
                    else:
                        d = _simulated(seed, person, task, rep, out / "train", video=False, image_size=image_size)
                        kinds = {c: load_package(d, check_videos=False) for c in CONDITIONS}
                    ann = read_annotations(d.parent / "annotations" / f"{d.name}.json", kinds["exact"].meta.frame_count)
                    for c in CONDITIONS:
                        train[c].append((kinds[c], ann))
            models = {c: TabletopRecognizer.fit(train[c], camera=TRAIN_CAMERA, seed=seed) for c in CONDITIONS}
            for task in tasks:
                for rep in reps:
                    d = _simulated(seed, person, task, rep, video_root, video=True, image_size=image_size)
                    kinds = _variants(video_root, det_root, bare_root, d, objects_from, fuse_views)
                    ann = read_annotations(video_root / "annotations" / f"{d.name}.json", kinds["exact"].meta.frame_count)
                    for cond, pkg in kinds.items():
                        for cam in pkg.meta.camera_ids:
                            pairs[cond].append((models[cond].recognize(pkg, cam, seed=seed), ann))
                    bar.advance()
    finally:
        bar.close()
    report = {c: score_primitives(pairs[c]) for c in CONDITIONS}
    meta = {"seed": seed, "reps": list(reps), "persons": list(persons), "tasks": list(tasks), "train_from": train_from,
            "wall_seconds": round(time.time() - t0, 1), "test_sequences": len(persons) * len(tasks) * len(reps), "fuse_views": fuse_views,
            "image_size": list(image_size)}
    (out / f"video_recognition_{train_from}.json").write_text(json.dumps({"meta": meta, "reports": report}, indent=1) + "\n", encoding="utf-8")
    return {"meta": meta, "reports": report}


def format_table(result: dict[str, Any]) -> str:
    lines = ["| observations | PER | S | I | D | truth |", "|---|---|---|---|---|---|"]
    for cond in CONDITIONS:
        o = result["reports"][cond]["overall"]
        lines.append(f"| {cond} | {o['per']:.1f} % | {o['substitution']} | {o['insertion']} | {o['deletion']} | {o['truth']} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="working folder (packages, detections, the JSON report)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--reps", type=int, nargs="+", default=[4, 5])
    ap.add_argument("--persons", nargs="+", default=list(tuple(tt.PERSONS)))
    ap.add_argument("--tasks", nargs="+", default=list(tt.TASKS))
    ap.add_argument("--train-from", choices=("same", "exact"), default="same",
                    help="same: train each condition on detected training sequences of its kind; exact: on the simulator's observations")
    ap.add_argument("--objects-from", type=Path, default=None,
                    help="an earlier run's DIR/detected: packages detected there keep those objects and only the hand is detected again")
    ap.add_argument("--no-fuse-views", action="store_true",
                    help="detect each camera's hand on its own (no correction across the calibrated views)")
    ap.add_argument("--image-size", default="320x240", metavar="WxH", help="the cameras' image size (default Li et al.'s 320x240)")
    a = ap.parse_args(argv)
    try:
        image_size = tt.parse_image_size(a.image_size)
    except ValueError as e:
        ap.error(f"--image-size: {e}")
    unknown = sorted(set(a.persons) - set(tuple(tt.PERSONS))) + sorted(set(a.tasks) - set(tt.TASKS))
    if unknown:
        ap.error(f"unknown person(s)/task(s): {', '.join(unknown)} (persons: {', '.join(tuple(tt.PERSONS))}; tasks: {', '.join(tt.TASKS)})")
    res = run(Path(a.out), a.seed, tuple(a.reps), tuple(a.persons), tuple(a.tasks), a.train_from, a.objects_from,
              fuse_views=not a.no_fuse_views, image_size=image_size)
    print(format_table(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
