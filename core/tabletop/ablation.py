"""One ablation of the tabletop recogniser on the experiment's protocol: primitive PER only.

``python -m core.tabletop.ablation DATA [--cameras cam1,cam3] [--person p1] [--train k=v ...] [--param k=v ...] [--seed 1 [2 ...]]``

DATA is a simulated tabletop dataset (``actrec simulate tabletop`` or the
folder an experiment wrote).  As in ``actrec experiment tabletop`` (Li et
al. III), each person's models are trained on camera 2 of the
canonical-layout sequences and tested on every other sequence of that
person, here on the chosen cameras.  ``--train`` sets TrainParams fields,
``--param`` run parameters.  It prints one JSON line: the settings, the
overall PER, S/I/D and the PER per primitive.  The task layer and the
report files are left out, so a setting is compared in a fraction of the
experiment's time; the numbers in docs/tabletop.md that name this command
come from it.

With several ``--seed`` values (each seeds the training's k-means and
calibration and the particle filter) it prints one line per seed and a
last line with the mean and the range of each figure: how far a figure
moves by chance, which a single run cannot tell.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from ..evaluation import score_primitives
from ..formats import load_package, read_annotations
from .diagnose import _kv
from .experiment import TRAIN_CAMERA, _load_manifest
from .recognizer import TabletopRecognizer


def run_ablation(data: Path, cameras: list[str] | None, persons: list[str] | None, train_params: dict[str, Any],
                 run_params: dict[str, Any], seed: int = 1) -> dict[str, Any]:
    entries = _load_manifest(data)["sequences"]
    groups: dict[str, list[dict]] = {}
    for e in entries:
        if persons is None or e["person"] in persons:
            groups.setdefault(e["person"], []).append(e)
    if not groups:
        raise ValueError(f"{data / 'manifest.json'}: no sequences of person(s) {persons}")
    pairs = []
    for person, members in sorted(groups.items()):
        pkgs = {e["id"]: load_package(data / e["id"], check_videos=False) for e in members}
        anns = {e["id"]: read_annotations(data / "annotations" / f"{e['id']}.json", pkgs[e["id"]].meta.frame_count) for e in members}
        train = [(pkgs[e["id"]], anns[e["id"]]) for e in members if e.get("canonical_layout")]
        test = [e["id"] for e in members if not e.get("canonical_layout")]
        if not train or not test:
            raise ValueError(f"person {person!r}: needs canonical-layout sequences to train on and others to test on")
        model = TabletopRecognizer.fit(train, camera=TRAIN_CAMERA, seed=seed, **train_params)
        for sid in test:
            cams = cameras or list(pkgs[sid].meta.camera_ids)
            unknown = sorted(set(cams) - set(pkgs[sid].meta.camera_ids))
            if unknown:
                raise ValueError(f"--cameras: {', '.join(unknown)} not in {sid} (has {', '.join(pkgs[sid].meta.camera_ids)})")
            pairs += [(model.recognize(pkgs[sid], cam, seed=seed, **run_params), anns[sid]) for cam in cams]
    score = score_primitives(pairs)
    overall = score["overall"]
    return {
        "train": train_params, "run": run_params, "cameras": cameras or "all", "persons": sorted(groups), "seed": seed,
        "per": round(overall["per"], 1), "truth": overall["truth"],
        "S": overall["substitution"], "I": overall["insertion"], "D": overall["deletion"],
        "per_primitive": {k: round(v["per"], 1) for k, v in score["per_primitive"].items()},
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("--person", action="append", help="only this person (repeatable)")
    ap.add_argument("--cameras", help="comma-separated test cameras (default: all)")
    ap.add_argument("--train", action="append", default=[], help="training parameter k=v")
    ap.add_argument("--param", action="append", default=[], help="run parameter k=v")
    ap.add_argument("--seed", type=int, nargs="+", default=[1], help="one or more seeds (several: a summary line follows)")
    a = ap.parse_args(argv)
    runs = []
    try:
        for seed in a.seed:
            runs.append(run_ablation(a.data, a.cameras.split(",") if a.cameras else None, a.person, _kv(a.train), _kv(a.param), seed))
            print(json.dumps(runs[-1]), flush=True)
    except ValueError as exc:
        ap.exit(2, f"error: {exc}\n")
    if len(runs) > 1:
        print(json.dumps(summarise_seeds(runs)))


def summarise_seeds(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean and range over seeds of the overall PER, S/I/D and each primitive's PER."""
    def stats(values: list[float]) -> dict[str, float]:
        return {"mean": round(sum(values) / len(values), 2), "min": min(values), "max": max(values)}
    prims = sorted({k for r in runs for k in r["per_primitive"]})
    return {
        "seeds": [r["seed"] for r in runs],
        "per": stats([r["per"] for r in runs]),
        **{k: stats([r[k] for r in runs]) for k in ("S", "I", "D")},
        "per_primitive": {k: stats([r["per_primitive"][k] for r in runs if k in r["per_primitive"]]) for k in prims},
    }


if __name__ == "__main__":
    main()
