"""One ablation of the tabletop recogniser on the experiment's protocol: primitive PER only.

``python -m core.tabletop.ablation DATA [--cameras cam1,cam3] [--person p1] [--train k=v ...] [--param k=v ...] [--rule [PERSON:]PRIMITIVE=RULE ...] [--seed 1 [2 ...]]``

DATA is a simulated tabletop dataset (``actrec simulate tabletop`` or the
folder an experiment wrote).  As in ``actrec experiment tabletop`` (Li et
al. III), each person's models are trained on camera 2 of the
canonical-layout sequences and tested on every other sequence of that
person, here on the chosen cameras.  ``--train`` sets TrainParams fields,
``--param`` run parameters; ``--rule`` replaces the detection rule the
training calibrated for one primitive (``pour/cup=exit``: every variant of
it, for every person; ``p1:pour/cup=exit``: for p1 only), to measure what
the calibration's choice costs.  It prints one JSON line: the settings, the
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
from .recognizer import DETECTION_RULES, TabletopRecognizer, reported_symbol


def parse_rule_overrides(items: list[str]) -> list[tuple[str | None, str, str]]:
    """``[PERSON:]PRIMITIVE=RULE`` items as (person or None, primitive, rule); a clear error names a bad one."""
    out = []
    for it in items:
        target, sep, rule = it.partition("=")
        person, colon, prim = target.rpartition(":")
        if not sep or not prim or "/" not in prim:
            raise ValueError(f"--rule {it!r}: expected [PERSON:]VERB/OBJECT=RULE, e.g. p1:pour/cup=exit")
        if rule not in DETECTION_RULES:
            raise ValueError(f"--rule {it!r}: rule must be one of {', '.join(DETECTION_RULES)}")
        out.append((person if colon else None, prim, rule))
    return out


def override_rules(model: TabletopRecognizer, person: str, overrides: list[tuple[str | None, str, str]]) -> None:
    """Set the detection rule of every model of each named primitive (all its context variants)."""
    for who, prim, rule in overrides:
        if who is not None and who != person:
            continue
        names = [n for n in model.detection_rule_ if reported_symbol(n) == prim]
        if not names:
            known = sorted({reported_symbol(n) for n in model.detection_rule_})
            raise ValueError(f"--rule: person {person!r} has no calibrated primitive {prim!r} (has {', '.join(known) or 'none'})")
        for n in names:
            model.detection_rule_[n] = rule


def run_ablation(data: Path, cameras: list[str] | None, persons: list[str] | None, train_params: dict[str, Any],
                 run_params: dict[str, Any], seed: int = 1, rules: list[tuple[str | None, str, str]] | None = None) -> dict[str, Any]:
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
        override_rules(model, person, rules or [])
        for sid in test:
            cams = cameras or list(pkgs[sid].meta.camera_ids)
            unknown = sorted(set(cams) - set(pkgs[sid].meta.camera_ids))
            if unknown:
                raise ValueError(f"--cameras: {', '.join(unknown)} not in {sid} (has {', '.join(pkgs[sid].meta.camera_ids)})")
            pairs += [(model.recognize(pkgs[sid], cam, seed=seed, **run_params), anns[sid]) for cam in cams]
    score = score_primitives(pairs)
    overall = score["overall"]
    return {
        "train": train_params, "run": run_params, **({"rules": [f"{w + ':' if w else ''}{p}={r}" for w, p, r in rules]} if rules else {}),
        "cameras": cameras or "all", "persons": sorted(groups), "seed": seed,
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
    ap.add_argument("--rule", action="append", default=[], help="[PERSON:]PRIMITIVE=RULE: replace a calibrated detection rule")
    ap.add_argument("--seed", type=int, nargs="+", default=[1], help="one or more seeds (several: a summary line follows)")
    a = ap.parse_args(argv)
    runs = []
    try:
        rules = parse_rule_overrides(a.rule)
        for seed in a.seed:
            runs.append(run_ablation(a.data, a.cameras.split(",") if a.cameras else None, a.person, _kv(a.train), _kv(a.param), seed, rules))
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
