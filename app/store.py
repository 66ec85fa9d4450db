"""The web app's on-disk data store.

Layout of a data directory (``actrec serve --data DIR``)::

    DIR/sequences/<id>/          accepted sequence packages (formats.md §1), one folder each
    DIR/annotations/<id>.json    the ground truth of each sequence (formats.md §2)
    DIR/annotations/.history/<id>/<revision>.json   every earlier revision
    DIR/models/<name>.json       recogniser model files (core.recognizer.Recognizer.save)
    DIR/models/<name>.info.json  what the app knows about a model (vocabulary, training set)
    DIR/runs/<run-id>/           run.json, result.json, recording.rrd of each recognition run
    DIR/tmp/                     staging of uploads; nothing here is ever "accepted"

Every accepted object appears by one atomic rename, so a crash or a bad
upload leaves nothing half-stored under the final names.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
import threading
import time
import uuid
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Optional

import cv2
import numpy as np

from core.formats import (
    ID_PATTERN,
    Annotations,
    FormatError,
    Label,
    SequenceMeta,
    SequencePackage,
    check_id,
    extract_package_zip,
    load_package,
    parse_annotations,
    read_annotations,
    write_annotations,
)
from core.video import VideoError, open_video

_ID_RE = re.compile(ID_PATTERN)
VIDEO_SUFFIXES = (".avi", ".mp4", ".mov", ".mkv", ".webm", ".m4v", ".mjpg", ".mjpeg")


class StoreError(Exception):
    """An error the HTTP layer turns into a response: ``status`` and a message a person understands."""

    status = 400

    def __init__(self, message: str, status: Optional[int] = None, detail: Any = None):
        super().__init__(message)
        self.message = message
        if status is not None:
            self.status = status
        self.detail = detail


class NotFound(StoreError):
    status = 404


class Conflict(StoreError):
    """A write named a stale revision (409); ``detail`` holds the current state."""

    status = 409


class BadUpload(StoreError):
    status = 422


def default_data_dir() -> Path:
    """``$XDG_DATA_HOME/actrec`` (``~/.local/share/actrec`` when unset)."""
    base = os.environ.get("XDG_DATA_HOME") or os.path.join(os.path.expanduser("~"), ".local", "share")
    return Path(base) / "actrec"


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def check_video_matches(pkg: SequencePackage) -> None:
    """Decode-check every camera's video against ``sequence.json``: frame count, resolution, first/middle/last frame.

    Raises :class:`BadUpload` naming the camera and the file.
    """
    meta = pkg.meta
    for cam in meta.cameras:
        if cam.video is None:
            continue
        path = pkg.root / cam.video
        shown = f"camera {cam.id!r} video {cam.video!r}"
        try:
            src = open_video(path, shown)
        except VideoError as e:
            raise BadUpload(f"{e} (corrupt or not a video)") from None
        with src:
            if (src.width, src.height) != (cam.width, cam.height):
                raise BadUpload(f"{shown}: frames are {src.width}x{src.height}, sequence.json says {cam.width}x{cam.height}")
            if src.frame_count != meta.frame_count:
                raise BadUpload(f"{shown}: holds {src.frame_count} frames, sequence.json says frame_count {meta.frame_count}")
            for idx in sorted({0, meta.frame_count // 2, meta.frame_count - 1}):
                try:
                    img = src.read(idx)
                except (VideoError, IndexError) as e:
                    raise BadUpload(f"{shown}: frame {idx} cannot be decoded ({e}); the file is truncated or corrupt") from None
                if img.shape[:2] != (cam.height, cam.width):
                    raise BadUpload(f"{shown}: frame {idx} is {img.shape[1]}x{img.shape[0]}, expected {cam.width}x{cam.height}")


def validate_labels_for(meta: SequenceMeta, ann: Annotations) -> None:
    """The checks of formats.md §2 that need the sequence: frames inside it, layers of its scenario, action names = sites."""
    try:
        ann.check_frames(meta.frame_count, f"annotations of {meta.id}")
    except FormatError as e:
        raise BadUpload(str(e)) from None
    allowed_layers = {"tabletop": {"primitive", "task"}, "workcell": {"action"}}[meta.scenario]
    actions = set(meta.sites or {}) | {"transfer", "unknown"}
    for i, lab in enumerate(ann.labels):
        if lab.layer not in allowed_layers:
            raise BadUpload(f"labels[{i}] ({lab.label!r}): layer {lab.layer!r} does not belong to a {meta.scenario} sequence (use {', '.join(sorted(allowed_layers))})")
        if lab.layer == "action" and lab.label not in actions:
            raise BadUpload(f"labels[{i}]: action {lab.label!r} is neither a site of the sequence nor transfer/unknown (sites: {', '.join(sorted(meta.sites or {})) or 'none'})")


@dataclass
class SequenceInfo:
    id: str
    scenario: str
    fps: float
    frame_count: int
    cameras: list[dict]
    has_video: bool
    has_observations: bool
    sites: Optional[dict]
    labels: int
    revision: int


class FrameCache:
    """JPEG frames decoded on demand, an LRU of at most ``max_bytes``; one open video per camera."""

    def __init__(self, max_bytes: int = 96 * 1024 * 1024, quality: int = 85):
        self.max_bytes = max_bytes
        self.quality = quality
        self._lru: "OrderedDict[tuple, bytes]" = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()
        self._sources: dict[tuple[str, str], Any] = {}
        self._source_locks: dict[tuple[str, str], threading.Lock] = {}

    def get(self, seq: str, cam: str, frame: int, video_path: Path) -> bytes:
        key = (seq, cam, frame)
        with self._lock:
            data = self._lru.get(key)
            if data is not None:
                self._lru.move_to_end(key)
                return data
            lock = self._source_locks.setdefault((seq, cam), threading.Lock())
        with lock:
            with self._lock:
                data = self._lru.get(key)
                if data is not None:
                    return data
                src = self._sources.get((seq, cam))
            if src is None:
                src = open_video(video_path, f"{seq}/{cam}")
                with self._lock:
                    self._sources[(seq, cam)] = src
            img = src.read(frame)
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
            if not ok:
                raise VideoError(f"{seq}/{cam}: cannot encode frame {frame} as JPEG")
            data = buf.tobytes()
        with self._lock:
            self._lru[key] = data
            self._bytes += len(data)
            while self._bytes > self.max_bytes and self._lru:
                _, old = self._lru.popitem(last=False)
                self._bytes -= len(old)
        return data

    def forget(self, seq: str) -> None:
        with self._lock:
            for key in [k for k in self._lru if k[0] == seq]:
                self._bytes -= len(self._lru.pop(key))
            for key in [k for k in self._sources if k[0] == seq]:
                self._sources.pop(key).close()


class DataStore:
    """Sequences, ground truth (with revisions), models and runs under one data directory."""

    def __init__(self, root: str | os.PathLike, max_upload_bytes: int = 2 * 1024**3):
        self.root = Path(root)
        self.max_upload_bytes = max_upload_bytes
        self.sequences_dir = self.root / "sequences"
        self.annotations_dir = self.root / "annotations"
        self.history_dir = self.annotations_dir / ".history"
        self.models_dir = self.root / "models"
        self.runs_dir = self.root / "runs"
        self.tmp_dir = self.root / "tmp"
        for d in (self.sequences_dir, self.annotations_dir, self.history_dir, self.models_dir, self.runs_dir, self.tmp_dir):
            d.mkdir(parents=True, exist_ok=True)
        # staging left over from a crash is never accepted: clear it
        for leftover in self.tmp_dir.iterdir():
            shutil.rmtree(leftover, ignore_errors=True) if leftover.is_dir() else leftover.unlink(missing_ok=True)
        self.frames = FrameCache()
        self._locks: dict[str, threading.Lock] = {}
        self._locks_guard = threading.Lock()
        self._packages: dict[str, tuple[float, SequencePackage]] = {}
        self._models: dict[str, tuple[float, Any]] = {}
        self._import_lock = threading.Lock()

    # -- locks ---------------------------------------------------------------

    def lock(self, seq_id: str) -> threading.Lock:
        """The per-sequence lock every ground-truth write holds."""
        with self._locks_guard:
            return self._locks.setdefault(seq_id, threading.Lock())

    def staging_dir(self, prefix: str = "upload-") -> Path:
        return Path(tempfile.mkdtemp(prefix=prefix, dir=self.tmp_dir))

    # -- sequences -------------------------------------------------------------

    def _seq_dir(self, seq_id: str) -> Path:
        if not isinstance(seq_id, str) or not _ID_RE.match(seq_id):
            raise NotFound(f"no sequence {seq_id!r} (ids match {ID_PATTERN})")
        return self.sequences_dir / seq_id

    def sequence_ids(self) -> list[str]:
        return sorted(p.name for p in self.sequences_dir.iterdir() if (p / "sequence.json").is_file())

    def package(self, seq_id: str) -> SequencePackage:
        root = self._seq_dir(seq_id)
        meta_path = root / "sequence.json"
        try:
            mtime = meta_path.stat().st_mtime
        except FileNotFoundError:
            raise NotFound(f"no sequence {seq_id!r}") from None
        cached = self._packages.get(seq_id)
        if cached and cached[0] == mtime:
            return cached[1]
        pkg = load_package(root)
        self._packages[seq_id] = (mtime, pkg)
        return pkg

    def info(self, seq_id: str) -> SequenceInfo:
        pkg = self.package(seq_id)
        ann = self.annotations(seq_id)
        return SequenceInfo(
            id=pkg.id,
            scenario=pkg.scenario,
            fps=pkg.meta.fps,
            frame_count=pkg.meta.frame_count,
            cameras=[{"id": c.id, "width": c.width, "height": c.height, "has_video": c.video is not None, "tilt_deg": c.tilt_deg, "pan_deg": c.pan_deg} for c in pkg.meta.cameras],
            has_video=any(c.video for c in pkg.meta.cameras),
            has_observations=pkg.has_observations,
            sites=pkg.meta.sites,
            labels=len(ann.labels),
            revision=ann.revision,
        )

    def accept_package_dir(self, staged: Path, replace: bool = False) -> tuple[SequencePackage, str]:
        """Validate a staged package directory fully, then move it into the store in one rename.

        Returns the accepted package and a note on its ground truth. On any
        error the staged folder is removed and nothing is stored.
        """
        try:
            try:
                pkg = load_package(staged)
            except FormatError as e:
                raise BadUpload(_relative_message(str(e), staged)) from None
            check_video_matches(pkg)
            if pkg.annotations is not None:
                validate_labels_for(pkg.meta, pkg.annotations)
            with self._import_lock:
                final = self._seq_dir(pkg.id)
                if final.exists():
                    if not replace:
                        raise Conflict(f"a sequence {pkg.id!r} already exists; delete it first or upload with replace")
                    self.delete_sequence(pkg.id, keep_annotations=True)
                os.replace(staged, final)
                _fsync_dir(self.sequences_dir)
        except BaseException:
            shutil.rmtree(staged, ignore_errors=True)
            raise
        self._packages.pop(pkg.id, None)
        self.frames.forget(pkg.id)
        pkg = self.package(pkg.id)
        note = "no ground truth in the package"
        if pkg.annotations is not None:
            with self.lock(pkg.id):
                if (self.annotations_dir / f"{pkg.id}.json").exists():
                    note = "the package's annotations.json was not imported: the store already holds ground truth for this sequence"
                else:
                    write_annotations(self.annotations_dir / f"{pkg.id}.json", pkg.annotations)
                    note = f"{len(pkg.annotations.labels)} labels imported from the package's annotations.json"
        return pkg, note

    def import_zip(self, zip_path: Path, shown: str, replace: bool = False) -> tuple[SequencePackage, str]:
        staging = self.staging_dir("zip-")
        target = staging / "pkg"
        try:
            try:
                extract_package_zip(zip_path, target, shown=shown)
            except FormatError as e:
                raise BadUpload(str(e)) from None
            result = self.accept_package_dir(target, replace=replace)
        finally:
            shutil.rmtree(staging, ignore_errors=True)
        return result

    def delete_sequence(self, seq_id: str, keep_annotations: bool = True) -> None:
        root = self._seq_dir(seq_id)
        if not root.exists():
            raise NotFound(f"no sequence {seq_id!r}")
        self.frames.forget(seq_id)
        self._packages.pop(seq_id, None)
        trash = self.staging_dir("delete-")
        os.replace(root, trash / seq_id)
        shutil.rmtree(trash, ignore_errors=True)
        if not keep_annotations:
            (self.annotations_dir / f"{seq_id}.json").unlink(missing_ok=True)

    def frame_jpeg(self, seq_id: str, camera: str, frame: int) -> bytes:
        pkg = self.package(seq_id)
        try:
            cam = pkg.meta.camera(camera)
        except KeyError as e:
            raise NotFound(e.args[0]) from None
        if cam.video is None:
            raise NotFound(f"camera {camera!r} of sequence {seq_id!r} has no video")
        if not 0 <= frame < pkg.meta.frame_count:
            raise NotFound(f"frame {frame} is outside sequence {seq_id!r} (0..{pkg.meta.frame_count - 1})")
        try:
            return self.frames.get(seq_id, camera, frame, pkg.root / cam.video)
        except (VideoError, IndexError) as e:
            raise StoreError(f"cannot decode frame {frame} of camera {camera!r}: {e}", status=500) from None

    # -- ground truth ----------------------------------------------------------

    def _ann_path(self, seq_id: str) -> Path:
        self._seq_dir(seq_id)
        return self.annotations_dir / f"{seq_id}.json"

    def annotations(self, seq_id: str) -> Annotations:
        """The current ground truth (revision 0 with no labels when none was written)."""
        path = self._ann_path(seq_id)
        if not path.is_file():
            return Annotations(sequence=seq_id, revision=0, labels=[])
        return read_annotations(path)

    def history(self, seq_id: str) -> list[dict]:
        folder = self.history_dir / seq_id
        out = []
        if folder.is_dir():
            for p in folder.glob("*.json"):
                if p.stem.isdigit():
                    st = p.stat()
                    out.append({"revision": int(p.stem), "saved_at": st.st_mtime})
        return sorted(out, key=lambda r: r["revision"])

    def annotations_revision(self, seq_id: str, revision: int) -> Annotations:
        current = self.annotations(seq_id)
        if revision == current.revision:
            return current
        path = self.history_dir / seq_id / f"{int(revision)}.json"
        if not path.is_file():
            raise NotFound(f"sequence {seq_id!r} has no stored revision {revision}")
        return read_annotations(path)

    def write_labels(self, seq_id: str, base_revision: int, labels: list[Label]) -> Annotations:
        """Replace the labels of a sequence, if ``base_revision`` is still current (else :class:`Conflict`).

        Holds the sequence's lock; keeps the previous revision under
        ``annotations/.history``; writes atomically (temp file, fsync, rename).
        """
        return self.update_labels(seq_id, base_revision, lambda _current: labels)

    def update_labels(self, seq_id: str, base_revision: int, change: Callable[[list[Label]], list[Label]]) -> Annotations:
        pkg = self.package(seq_id)
        path = self._ann_path(seq_id)
        with self.lock(seq_id):
            current = self.annotations(seq_id)
            if base_revision != current.revision:
                raise Conflict(
                    f"the ground truth of {seq_id!r} changed since you read it (you read revision {base_revision}, it is now {current.revision}); reload and apply your change again",
                    detail=json.loads(current.model_dump_json(exclude_none=True)),
                )
            labels = change([l.model_copy() for l in current.labels])
            new = _make_annotations(seq_id, current.revision + 1, labels)
            validate_labels_for(pkg.meta, new)
            if path.is_file():
                hist = self.history_dir / seq_id
                hist.mkdir(parents=True, exist_ok=True)
                write_annotations(hist / f"{current.revision}.json", current)
            write_annotations(path, new)
            _fsync_dir(self.annotations_dir)
            return new

    def add_label(self, seq_id: str, base_revision: int, label: dict) -> tuple[Annotations, Label]:
        label = dict(label)
        label.setdefault("id", uuid.uuid4().hex)
        holder: dict = {}

        def change(labels: list[Label]) -> list[Label]:
            if any(l.id == label["id"] for l in labels):
                raise Conflict(f"label id {label['id']!r} already exists in {seq_id!r}")
            new = _make_label(label, seq_id)
            holder["label"] = new
            return labels + [new]

        ann = self.update_labels(seq_id, base_revision, change)
        return ann, holder["label"]

    def change_label(self, seq_id: str, base_revision: int, label_id: str, fields: dict) -> tuple[Annotations, Label]:
        holder: dict = {}

        def change(labels: list[Label]) -> list[Label]:
            for i, l in enumerate(labels):
                if l.id == label_id:
                    merged = {**l.model_dump(exclude_none=True), **{k: v for k, v in fields.items()}, "id": label_id}
                    merged = {k: v for k, v in merged.items() if v is not None}
                    labels[i] = holder["label"] = _make_label(merged, seq_id)
                    return labels
            raise NotFound(f"sequence {seq_id!r} has no label {label_id!r}")

        ann = self.update_labels(seq_id, base_revision, change)
        return ann, holder["label"]

    def remove_label(self, seq_id: str, base_revision: int, label_id: str) -> Annotations:
        def change(labels: list[Label]) -> list[Label]:
            kept = [l for l in labels if l.id != label_id]
            if len(kept) == len(labels):
                raise NotFound(f"sequence {seq_id!r} has no label {label_id!r}")
            return kept

        return self.update_labels(seq_id, base_revision, change)

    # -- models ----------------------------------------------------------------

    def _model_path(self, name: str) -> Path:
        if not isinstance(name, str) or not _ID_RE.match(name):
            raise NotFound(f"no model {name!r} (names match {ID_PATTERN})")
        return self.models_dir / f"{name}.json"

    def model_names(self) -> list[str]:
        return sorted(p.stem for p in self.models_dir.glob("*.json") if not p.name.endswith(".info.json"))

    def model(self, name: str):
        """The loaded recogniser (cached until its file changes)."""
        from core.recognizer import load_model

        path = self._model_path(name)
        try:
            mtime = path.stat().st_mtime
        except FileNotFoundError:
            raise NotFound(f"no model {name!r}") from None
        cached = self._models.get(name)
        if cached and cached[0] == mtime:
            return cached[1]
        model = load_model(path)
        self._models[name] = (mtime, model)
        return model

    def model_info(self, name: str) -> dict:
        path = self._model_path(name)
        if not path.is_file():
            raise NotFound(f"no model {name!r}")
        info_path = self.models_dir / f"{name}.info.json"
        info: dict = {}
        if info_path.is_file():
            try:
                info = json.loads(info_path.read_text(encoding="utf-8"))
            except (OSError, json.JSONDecodeError):
                info = {}
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
            info.setdefault("scenario", doc.get("scenario"))
        except (OSError, json.JSONDecodeError):
            pass
        info["name"] = name
        info["size_bytes"] = path.stat().st_size
        info["saved_at"] = path.stat().st_mtime
        return info

    def save_model(self, name: str, model, info: Optional[dict] = None, replace: bool = True) -> dict:
        path = self._model_path(name)
        if path.exists() and not replace:
            raise Conflict(f"a model {name!r} already exists")
        model.save(path)
        self._models.pop(name, None)
        from core.formats import _atomic_write_text

        _atomic_write_text(self.models_dir / f"{name}.info.json", json.dumps({**(info or {}), "scenario": model.scenario}, indent=1) + "\n")
        return self.model_info(name)

    def import_model_file(self, name: str, staged: Path, replace: bool = False) -> dict:
        """Accept an uploaded model file after :func:`core.recognizer.load_model` has read it."""
        from core.recognizer import load_model

        path = self._model_path(name)
        try:
            try:
                model = load_model(staged)
            except FormatError as e:
                raise BadUpload(_relative_message(str(e), staged.parent, "the model file")) from None
            except ImportError as e:
                raise StoreError(f"the model's recogniser is not available in this installation ({e})", status=501) from None
            if path.exists() and not replace:
                raise Conflict(f"a model {name!r} already exists")
            os.replace(staged, path)
        finally:
            staged.unlink(missing_ok=True)
        self._models.pop(name, None)
        info_path = self.models_dir / f"{name}.info.json"
        info_path.unlink(missing_ok=True)
        from core.formats import _atomic_write_text

        info: dict = {"scenario": model.scenario, "source": "upload"}
        trained_view = getattr(model, "camera_", None)  # the view a tabletop model was trained from, if it says
        if isinstance(trained_view, str):
            info["camera"] = trained_view
        _atomic_write_text(info_path, json.dumps(info, indent=1) + "\n")
        return self.model_info(name)

    def delete_model(self, name: str) -> None:
        path = self._model_path(name)
        if not path.exists():
            raise NotFound(f"no model {name!r}")
        path.unlink()
        (self.models_dir / f"{name}.info.json").unlink(missing_ok=True)
        self._models.pop(name, None)

    # -- runs ------------------------------------------------------------------

    def run_dir(self, run_id: str) -> Path:
        if not isinstance(run_id, str) or not _ID_RE.match(run_id):
            raise NotFound(f"no run {run_id!r}")
        return self.runs_dir / run_id

    def run_ids(self) -> list[str]:
        return sorted((p.name for p in self.runs_dir.iterdir() if (p / "run.json").is_file()), reverse=True)

    def read_run(self, run_id: str) -> dict:
        path = self.run_dir(run_id) / "run.json"
        try:
            return json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise NotFound(f"no run {run_id!r}") from None

    def write_run(self, run_id: str, record: dict) -> None:
        from core.formats import _atomic_write_text

        _atomic_write_text(self.run_dir(run_id) / "run.json", json.dumps(record, indent=1) + "\n")

    # -- vocabulary --------------------------------------------------------------

    def vocabulary(self, scenario: str, model_name: Optional[str] = None, repo_vocab_dir: Optional[Path] = None) -> dict:
        """Label suggestions for the labeling page: from the model's training labels, else the store's ground truth, else the paper's."""
        vocab: dict[str, list] = {}
        source = None
        names = [model_name] if model_name else [n for n in self.model_names() if self.model_info(n).get("scenario") == scenario]
        for name in names:
            try:
                info = self.model_info(name)
            except NotFound:
                continue
            if info.get("scenario") == scenario and info.get("vocabulary"):
                _merge_vocab(vocab, info["vocabulary"])
                source = source or f"model {name}"
        if not vocab:
            for seq in self.sequence_ids():
                try:
                    if self.package(seq).scenario != scenario:
                        continue
                    _merge_vocab(vocab, vocabulary_of(self.annotations(seq).labels))
                except (FormatError, StoreError):
                    continue
            if vocab:
                source = "ground truth in the store"
        if not vocab and repo_vocab_dir is not None:
            path = repo_vocab_dir / f"{scenario}.json"
            if path.is_file():
                doc = json.loads(path.read_text(encoding="utf-8"))
                _merge_vocab(vocab, doc.get("layers", {}))
                source = f"paper vocabulary ({doc.get('source', path.name)})"
        return {"scenario": scenario, "source": source, "layers": vocab}

    def label_colors(self, scenario: str, repo_vocab_dir: Optional[Path] = None) -> dict[str, list[int]]:
        """The colour of every label name of ``scenario`` (app.colors): paper vocabulary, then models' and the store's labels."""
        from .colors import label_colors, names_of_layers

        extra: list[str] = []
        for name in self.model_names():
            try:
                info = self.model_info(name)
            except NotFound:
                continue
            if info.get("scenario") == scenario:
                extra += names_of_layers(info.get("vocabulary") or {})
        for seq in self.sequence_ids():
            try:
                if self.package(seq).scenario == scenario:
                    extra += names_of_layers(vocabulary_of(self.annotations(seq).labels))
            except (FormatError, StoreError):
                continue
        return label_colors(scenario, extra, repo_vocab_dir)


def _merge_vocab(into: dict, layers: dict) -> None:
    for layer, entries in layers.items():
        have = into.setdefault(layer, [])
        for e in entries:
            if e not in have:
                have.append(e)


def vocabulary_of(labels: Iterable[Label]) -> dict:
    """The label (and, for primitives, object) pairs a set of labels uses, per layer, in first-seen order."""
    out: dict[str, list] = {}
    for lab in labels:
        entry = {"label": lab.label} if lab.object is None else {"label": lab.label, "object": lab.object}
        have = out.setdefault(lab.layer, [])
        if entry not in have:
            have.append(entry)
    return out


def _make_annotations(seq_id: str, revision: int, labels: list) -> Annotations:
    from pydantic import ValidationError

    from core.formats import _from_validation_error

    try:
        return Annotations.model_validate({"sequence": seq_id, "revision": revision, "labels": [l.model_dump(exclude_none=True) if isinstance(l, Label) else l for l in labels]})
    except ValidationError as e:
        raise BadUpload(str(_from_validation_error(f"annotations of {seq_id}", e))) from None


def _make_label(data: dict, seq_id: str) -> Label:
    from pydantic import ValidationError

    from core.formats import _from_validation_error

    try:
        return Label.model_validate(data)
    except ValidationError as e:
        raise BadUpload(str(_from_validation_error(f"label of {seq_id}", e))) from None


def _relative_message(message: str, staged: Path, replacement: str = "package") -> str:
    """Strip the server's staging path from a message: the user knows the files by their names in the upload."""
    s = str(staged)
    message = message.replace(s + os.sep, "").replace(s, replacement)
    return message
