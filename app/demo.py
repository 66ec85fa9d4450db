"""``actrec demo``: simulate a small demo set, train both recognisers, fill a data directory, serve it.

The demo set is the simulators' ``small`` datasets with video: tabletop
(Li et al.: four cameras) and workcell (Hahn et al.: three cameras). The
tabletop model is trained the way Li et al. III-A train it: from one camera
(cam2) on the sequences in the canonical layout; the workcell model on the
sequences the simulator marks as training (Hahn et al. train on two teacher
sequences). When the small set holds too few canonical examples of some
primitive, the tabletop model falls back to all demo sequences (then its
evaluation is on training data, which the demo says when it does). Every package goes through the same validation as an upload,
with its ground truth, so the labeling and evaluation pages have data.
"""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Optional

from core.formats import read_annotations

from .store import DataStore, default_data_dir, vocabulary_of

DEMO_MARKER = "demo.json"
TABLETOP_TRAIN_CAMERA = "cam2"


def default_demo_dir() -> Path:
    return default_data_dir().parent / "actrec-demo"


def _manifest(dataset: Path) -> dict:
    path = dataset / "manifest.json"
    if not path.is_file():
        return {}
    doc = json.loads(path.read_text(encoding="utf-8"))
    return {s["id"]: s for s in doc.get("sequences", []) if isinstance(s, dict) and "id" in s}


def import_dataset(store: DataStore, dataset: Path, log=print) -> list[str]:
    """Accept every package of a simulated dataset into the store, with its ground truth from ``dataset/annotations``."""
    ids = []
    packages = sorted(p for p in dataset.iterdir() if (p / "sequence.json").is_file())
    for src in packages:
        staged = store.staging_dir("demo-") / src.name
        shutil.copytree(src, staged)
        ann_file = dataset / "annotations" / f"{src.name}.json"
        if ann_file.is_file() and not (staged / "annotations.json").exists():
            shutil.copy2(ann_file, staged / "annotations.json")
        pkg, note = store.accept_package_dir(staged, replace=True)
        shutil.rmtree(staged.parent, ignore_errors=True)
        ids.append(pkg.id)
        log(f"  {pkg.id}: {pkg.meta.frame_count} frames, {len(pkg.meta.cameras)} cameras; {note}")
    return ids


def train_demo_model(store: DataStore, scenario: str, ids: list[str], manifest: dict, name: str, log=print) -> dict:
    """Fit the scenario's recogniser on the demo's training sequences and save it in the store."""
    from core.recognizer import recognizer_class

    if scenario == "tabletop":
        train_ids = [i for i in ids if manifest.get(i, {}).get("canonical_layout")] or ids
        camera: Optional[str] = TABLETOP_TRAIN_CAMERA
    else:
        train_ids = [i for i in ids if manifest.get(i, {}).get("split") == "train"] or ids[:1]
        camera = None
    labeled = lambda sel: [(p, a) for p, a in ((store.package(i), store.annotations(i)) for i in sel) if a.labels]  # noqa: E731
    subsets = [labeled(train_ids)] + ([labeled(ids)] if set(train_ids) != set(ids) else [])
    cams: list[Optional[str]] = [camera]
    if camera is not None and subsets[0]:
        all_cams = subsets[0][0][0].meta.camera_ids
        cams = ([camera] if camera in all_cams else []) + [c for c in all_cams if c != camera]
    t0 = time.monotonic()
    model, samples, failures = None, [], []
    # the small demo set may hold too few examples of a primitive in one view: fall back to more data, then to other views
    for subset in subsets:
        for cam in cams:
            try:
                model = recognizer_class(scenario).fit(subset, camera=cam)
                samples, camera = subset, cam
                break
            except ValueError as e:
                failures.append(f"{len(subset)} sequences{' from ' + cam if cam else ''}: {e}")
        if model is not None:
            break
    if model is None:
        raise ValueError(f"the {scenario} demo model cannot be trained: " + "; ".join(failures))
    for f in failures:
        log(f"  {scenario}: could not train on {f}")
    vocab: dict = {}
    for _, ann in samples:
        for layer, entries in vocabulary_of(ann.labels).items():
            vocab.setdefault(layer, [])
            vocab[layer] += [e for e in entries if e not in vocab[layer]]
    info = store.save_model(name, model, info={"vocabulary": vocab, "trained_on": [p.id for p, _ in samples], "camera": camera, "source": "actrec demo"})
    log(f"  model {name}: trained on {len(samples)} sequences{' from ' + camera if camera else ''} in {time.monotonic() - t0:.1f} s")
    return info


def retrain_if_stale(store: DataStore, name: str, log=print) -> bool:
    """Refit a stored demo model that no longer loads (its recogniser's model format moved on), on the same sequences and camera.

    Returns whether it was refitted. Without this a reused demo folder would
    offer no model to run once the recogniser's file version changes.
    """
    from core.formats import FormatError
    from core.recognizer import recognizer_class

    try:
        store.model(name)
        return False
    except (FormatError, ValueError) as e:
        reason = str(e)
    info = store.model_info(name)
    log(f"actrec demo: model {name} no longer loads ({reason}); refitting it on {', '.join(info.get('trained_on') or [])}")
    samples = [(store.package(i), store.annotations(i)) for i in info.get("trained_on") or []]
    t0 = time.monotonic()
    model = recognizer_class(info["scenario"]).fit(samples, camera=info.get("camera"))
    store.save_model(name, model, info={k: info[k] for k in ("vocabulary", "trained_on", "camera", "source") if k in info})
    log(f"  model {name}: refitted in {time.monotonic() - t0:.1f} s")
    return True


def prepare_demo(data_dir: Path, seed: int = 1, tabletop_dataset: Optional[Path] = None, workcell_dataset: Optional[Path] = None, video: bool = True, log=print) -> dict:
    """Fill ``data_dir`` with the demo set and its two models; returns what was made.

    Simulates the datasets unless given (``tabletop_dataset`` /
    ``workcell_dataset``: folders written by the simulators). A data
    directory already prepared with the same seed is reused as it is.
    """
    data_dir = Path(data_dir)
    marker = data_dir / DEMO_MARKER
    if marker.is_file() and tabletop_dataset is None and workcell_dataset is None:
        doc = json.loads(marker.read_text(encoding="utf-8"))
        if doc.get("seed") == seed and doc.get("video") == video:
            store = DataStore(data_dir)
            if all(s in store.sequence_ids() for s in doc.get("sequences", [])) and all(m in store.model_names() for m in doc.get("models", [])):
                log(f"actrec demo: reusing the demo set in {data_dir}")
                for name in doc.get("models", []):
                    retrain_if_stale(store, name, log)
                return doc
    store = DataStore(data_dir)
    work = Path(tempfile.mkdtemp(prefix="actrec-demo-"))
    made: dict = {"seed": seed, "video": video, "sequences": [], "models": []}
    try:
        for scenario, given in (("tabletop", tabletop_dataset), ("workcell", workcell_dataset)):
            dataset = Path(given) if given is not None else work / scenario
            if given is None:
                log(f"actrec demo: simulating the {scenario} demo set (seed {seed}) ...")
                if scenario == "tabletop":
                    from core.sim.tabletop import simulate_dataset
                else:
                    from core.sim.workcell import simulate_dataset
                simulate_dataset(dataset, seed=seed, video=video, small=True)
            log(f"actrec demo: loading the {scenario} sequences into {data_dir}")
            ids = import_dataset(store, dataset, log)
            made["sequences"] += ids
            name = f"{scenario}-demo"
            train_demo_model(store, scenario, ids, _manifest(dataset), name, log)
            made["models"].append(name)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    from core.formats import _atomic_write_text

    _atomic_write_text(marker, json.dumps(made, indent=1) + "\n")
    return made


def run_demo(host: str = "127.0.0.1", port: int = 8000, data_dir: Optional[Path] = None, seed: int = 1) -> None:
    """Prepare the demo set (simulate, train, store), then serve it and print the URL."""
    from .server import serve

    data_dir = Path(data_dir) if data_dir is not None else default_demo_dir()
    made = prepare_demo(data_dir, seed=seed, log=lambda s: print(s, file=sys.stderr, flush=True))
    first = next((s for s in made["sequences"] if s.startswith("tabletop")), made["sequences"][0] if made["sequences"] else "")
    print(f"actrec demo: {len(made['sequences'])} sequences and models {', '.join(made['models'])} are ready.", flush=True)
    print(f"Open http://{'127.0.0.1' if host in ('0.0.0.0', '::') else host}:{port}/  (label: /label/{first}, evaluation: /evaluation)", flush=True)
    serve(host=host, port=port, data_dir=data_dir)
