"""Background jobs (recognition runs, training) with progress a page can follow over SSE.

A :class:`Job` keeps an append-only log of messages (state changes,
progress, recognised events); a Server-Sent-Events client reads it from
where it left off (``Last-Event-ID``), so a reconnect loses nothing.
Jobs run in a small thread pool: the machine has two cores and a run is
CPU-bound, so one job at a time is the default.
"""

from __future__ import annotations

import json
import socket
import threading
import time
import traceback
import uuid
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional

from core.formats import Annotations, FormatError, write_result
from core.video import VideoError

from .rerun_sink import RunCancelled, RunRecorder, WebViewer, record_run
from .store import BadUpload, DataStore, NotFound, StoreError, vocabulary_of

MAX_LOG = 20_000
PROGRESS_EVERY_S = 0.2


def new_id(prefix: str) -> str:
    """Sortable by creation time, unique: ``<prefix>-YYYYmmdd-HHMMSS-<6 hex>``."""
    return f"{prefix}-{time.strftime('%Y%m%d-%H%M%S')}-{uuid.uuid4().hex[:6]}"


@dataclass
class Job:
    id: str
    kind: str
    status: str = "queued"  # queued, running, done, failed, cancelled
    progress: float = 0.0
    message: str = ""
    error: Optional[str] = None
    created: float = field(default_factory=time.time)
    started: Optional[float] = None
    finished: Optional[float] = None
    info: dict = field(default_factory=dict)
    log: list[dict] = field(default_factory=list)
    cancel_requested: threading.Event = field(default_factory=threading.Event)
    changed: threading.Condition = field(default_factory=threading.Condition)

    def emit(self, event: str, **data: Any) -> None:
        with self.changed:
            if len(self.log) < MAX_LOG or event != "progress":
                self.log.append({"event": event, "data": data})
            self.changed.notify_all()

    def summary(self) -> dict:
        return {
            "id": self.id,
            "kind": self.kind,
            "status": self.status,
            "progress": self.progress,
            "message": self.message,
            "error": self.error,
            "created": self.created,
            "started": self.started,
            "finished": self.finished,
            **{k: v for k, v in self.info.items() if not k.startswith("_") and k != "trace"},
        }

    @property
    def done(self) -> bool:
        return self.status in ("done", "failed", "cancelled")


class JobManager:
    """Runs jobs in a thread pool and keeps them for SSE readers."""

    def __init__(self, workers: int = 1):
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="actrec-job")
        self._jobs: dict[str, Job] = {}
        self._lock = threading.Lock()

    def submit(self, job: Job, work: Callable[[Job], Any]) -> Job:
        with self._lock:
            self._jobs[job.id] = job
        job.emit("status", **job.summary())

        def runner() -> None:
            if job.cancel_requested.is_set():
                self._finish(job, "cancelled", "cancelled before it started")
                return
            job.status, job.started = "running", time.time()
            job.emit("status", **job.summary())
            try:
                work(job)
            except RunCancelled:
                self._finish(job, "cancelled", "cancelled")
            except (StoreError, FormatError, ValueError, KeyError) as e:
                msg = getattr(e, "message", None) or (e.args[0] if isinstance(e, KeyError) and e.args else str(e))
                self._finish(job, "failed", str(msg))
            except Exception as e:  # a bug: keep the trace in the job for the page
                self._finish(job, "failed", f"{type(e).__name__}: {e}", trace=traceback.format_exc())
            else:
                job.progress = 1.0
                self._finish(job, "done", job.message or "done")

        self._pool.submit(runner)
        return job

    def _finish(self, job: Job, status: str, message: str, trace: Optional[str] = None) -> None:
        job.status, job.finished, job.message = status, time.time(), message
        if status == "failed":
            job.error = message
        if trace:
            job.info["trace"] = trace
        for hook in job.info.pop("_on_finish", []):
            try:
                hook(job)
            except Exception:
                pass
        job.emit("status", **job.summary())
        job.emit("end", status=status)

    def get(self, job_id: str) -> Job:
        with self._lock:
            job = self._jobs.get(job_id)
        if job is None:
            raise NotFound(f"no job {job_id!r} in this server session")
        return job

    def find(self, job_id: str) -> Optional[Job]:
        with self._lock:
            return self._jobs.get(job_id)

    def all(self) -> list[Job]:
        with self._lock:
            return sorted(self._jobs.values(), key=lambda j: j.created, reverse=True)

    def cancel(self, job_id: str) -> Job:
        job = self.get(job_id)
        job.cancel_requested.set()
        return job

    def wait(self, job_id: str, timeout: float = 60.0) -> Job:
        job = self.get(job_id)
        deadline = time.monotonic() + timeout
        with job.changed:
            while not job.done:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                job.changed.wait(left)
        return job

    def shutdown(self) -> None:
        for job in self.all():
            job.cancel_requested.set()
        self._pool.shutdown(wait=True, cancel_futures=True)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class RunService:
    """Recognition runs: a run directory per run, a job that records it into Rerun, live events over SSE."""

    def __init__(self, store: DataStore, jobs: JobManager, viewer: Optional[WebViewer] = None, live_grace_s: float = 300.0):
        self.store = store
        self.jobs = jobs
        self.viewer = viewer
        self.live_grace_s = live_grace_s
        self._live: dict[str, tuple[RunRecorder, threading.Timer]] = {}
        self._live_lock = threading.Lock()
        # a run that was going when the server stopped did not finish
        for run_id in store.run_ids():
            rec = store.read_run(run_id)
            if rec.get("status") in ("queued", "running"):
                rec.update(status="interrupted", message="the server stopped during the run")
                store.write_run(run_id, rec)

    # -- live recordings ---------------------------------------------------------

    def _hold(self, run_id: str, recorder: RunRecorder) -> None:
        """Keep a finished run's gRPC server up a while for viewers still reading it, then close the .rrd."""
        timer = threading.Timer(self.live_grace_s, self.release, args=(run_id,))
        timer.daemon = True
        with self._live_lock:
            self._live[run_id] = (recorder, timer)
        timer.start()

    def release(self, run_id: str) -> None:
        """Close a run's recording (stops its gRPC server, completes its .rrd)."""
        with self._live_lock:
            held = self._live.pop(run_id, None)
        if held is None:
            return
        recorder, timer = held
        timer.cancel()
        recorder.close()
        try:
            rec = self.store.read_run(run_id)
            rec["live"] = False
            self.store.write_run(run_id, rec)
        except (NotFound, OSError):
            pass

    def is_live(self, run_id: str) -> bool:
        with self._live_lock:
            return run_id in self._live

    def close_all(self) -> None:
        with self._live_lock:
            ids = list(self._live)
        for run_id in ids:
            self.release(run_id)

    # -- runs ------------------------------------------------------------------------

    def start(self, sequence: str, model_name: str, camera: Optional[str], params: dict) -> dict:
        pkg = self.store.package(sequence)
        model = self.store.model(model_name)
        if model.scenario != pkg.scenario:
            raise BadUpload(f"model {model_name!r} recognises {model.scenario} sequences; {sequence!r} is a {pkg.scenario} sequence")
        if pkg.scenario == "tabletop":
            if camera is None:
                camera = pkg.meta.camera_ids[0] if pkg.meta.camera_ids else None
            if camera not in pkg.meta.camera_ids:
                raise BadUpload(f"sequence {sequence!r} has no camera {camera!r} (cameras: {', '.join(pkg.meta.camera_ids)})")
        else:
            camera = None
        defaults = dict(model.default_params() or {})
        unknown = sorted(set(params) - set(defaults)) if defaults else []
        if unknown:
            raise BadUpload(f"unknown parameter(s) {', '.join(unknown)} for the {model.scenario} recogniser (known: {', '.join(sorted(defaults))})")
        params = {k: _coerce_like(defaults.get(k), v, k) for k, v in params.items()}
        run_id = new_id("run")
        run_dir = self.store.run_dir(run_id)
        run_dir.mkdir(parents=True)
        port = free_port()
        record = {
            "id": run_id,
            "sequence": sequence,
            "scenario": pkg.scenario,
            "model": model_name,
            "camera": camera,
            "params": params,
            "status": "queued",
            "created": time.time(),
            "frame_count": pkg.meta.frame_count,
            "grpc_url": f"rerun+http://127.0.0.1:{port}/proxy",
            "live": True,
        }
        self.store.write_run(run_id, record)
        job = Job(id=run_id, kind="run", info={"sequence": sequence, "model": model_name, "camera": camera})
        job.info["_on_finish"] = [lambda j: self._record_end(j)]

        def work(job: Job) -> None:
            self._execute(job, record, port)

        self.jobs.submit(job, work)
        return record

    def _execute(self, job: Job, record: dict, port: int) -> None:
        run_id = record["id"]
        record.update(status="running", started=time.time())
        self.store.write_run(run_id, record)
        pkg = self.store.package(record["sequence"])
        if not pkg.has_observations:
            pkg = detect_with_progress(job, pkg)
        model = self.store.model(record["model"])
        gt = self.store.annotations(record["sequence"])
        total = pkg.meta.frame_count
        last = [0.0]
        events_seen = [0]

        def on_trace(trace) -> None:
            if job.cancel_requested.is_set():
                raise RunCancelled()
            for ev in trace.events:
                events_seen[0] += 1
                job.emit("event", **json.loads(ev.model_dump_json(exclude_none=True)))
            now = time.monotonic()
            job.progress = (trace.frame + 1) / total
            if now - last[0] >= PROGRESS_EVERY_S or trace.frame + 1 >= total:
                last[0] = now
                job.message = f"recognising: frame {trace.frame + 1} of {total}"
                job.emit("progress", stage="recognise", progress=job.progress, frame=trace.frame + 1, total=total, events=events_seen[0], message=job.message)

        result = record_run(
            model,
            pkg,
            record["camera"],
            record["params"],
            rrd_path=self.store.run_dir(run_id) / "recording.rrd",
            grpc_port=port,
            on_trace=on_trace,
            ground_truth=gt if gt.labels else None,
            keep_recorder=lambda rec: self._hold(run_id, rec),
            label_colors=self.store.label_colors(pkg.scenario),
        )
        write_result(self.store.run_dir(run_id) / "result.json", result)
        job.message = f"{len(result.events)} events in {total} frames"

    def _record_end(self, job: Job) -> None:
        try:
            record = self.store.read_run(job.id)
        except NotFound:
            return
        record.update(status=job.status, message=job.message, error=job.error, finished=job.finished, started=job.started)
        if job.status != "done":
            record["live"] = False
        else:
            record["live"] = self.is_live(job.id)
            record["seconds"] = (job.finished or 0) - (job.started or 0)
        if "trace" in job.info:
            record["trace"] = job.info["trace"]
        self.store.write_run(job.id, record)

    def record(self, run_id: str) -> dict:
        rec = self.store.read_run(run_id)
        job = self.jobs.find(run_id)
        if job is not None and not job.done:
            rec["progress"] = job.progress
            rec["message"] = job.message
        rec["live"] = self.is_live(run_id) or (job is not None and not job.done)
        return rec

    def delete(self, run_id: str) -> None:
        import shutil

        job = self.jobs.find(run_id)
        if job is not None and not job.done:
            raise StoreError(f"run {run_id!r} is still going; cancel it first", status=409)
        self.release(run_id)
        d = self.store.run_dir(run_id)
        if not (d / "run.json").is_file():
            raise NotFound(f"no run {run_id!r}")
        shutil.rmtree(d)

    # -- training ----------------------------------------------------------------------

    def train(self, name: str, scenario: str, sequences: Optional[list[str]], camera: Optional[str], params: dict) -> Job:
        from core.recognizer import recognizer_class

        try:
            cls = recognizer_class(scenario)
        except ValueError as e:
            raise BadUpload(str(e)) from None
        except ImportError as e:
            raise StoreError(f"the {scenario} recogniser is not available in this installation ({e})", status=501) from None
        ids = sequences if sequences else [s for s in self.store.sequence_ids() if self.store.package(s).scenario == scenario]
        samples = []
        for sid in ids:
            pkg = self.store.package(sid)
            if pkg.scenario != scenario:
                raise BadUpload(f"sequence {sid!r} is a {pkg.scenario} sequence, not {scenario}")
            ann = self.store.annotations(sid)
            if ann.labels:
                samples.append((pkg, ann))
        if not samples:
            raise BadUpload(f"no {scenario} sequence in the store has ground truth to train on")
        job = Job(id=new_id("train"), kind="train", info={"model": name, "scenario": scenario, "sequences": [p.id for p, _ in samples]})

        def work(job: Job) -> None:
            job.message = f"training on {len(samples)} sequences"
            job.emit("progress", progress=0.0, message=job.message)
            fitted = []
            for pkg, ann in samples:
                if not pkg.has_observations:
                    pkg = detect_with_progress(job, pkg)
                fitted.append((pkg, ann))
            model = cls.fit(fitted, camera=camera, **params)
            vocab: dict = {}
            for _, ann in samples:
                for layer, entries in vocabulary_of(ann.labels).items():
                    vocab.setdefault(layer, [])
                    vocab[layer] += [e for e in entries if e not in vocab[layer]]
            self.store.save_model(name, model, info={"vocabulary": vocab, "trained_on": [p.id for p, _ in samples], "camera": camera, "source": "trained in the app"})
            job.message = f"model {name!r} trained on {len(samples)} sequences"

        return self.jobs.submit(job, work)


def _detect_observations(pipeline, pkg, on_unit: Callable[[int], None]):
    """``core.vision.pipeline.detect_observations`` with a progress callback (one call per frame and camera).

    Until ``detect_observations`` takes ``progress`` itself, this composes the
    same public steps (``open_camera_videos``, ``detect_tabletop`` /
    ``detect_workcell``) so a long detection can report how far it is.
    """
    import inspect
    from dataclasses import replace

    if "progress" in inspect.signature(pipeline.detect_observations).parameters:
        return pipeline.detect_observations(pkg, progress=on_unit)
    sources = pipeline.open_camera_videos(pkg)
    try:
        meta = pkg.meta.model_copy(deep=True)
        if pkg.scenario == "tabletop":
            hand, objects = pipeline.detect_tabletop(pkg, sources, progress=on_unit)
            meta.hand = meta.hand or "hand2d.csv"
            if objects is not None:
                meta.objects = meta.objects or "objects.csv"
            return replace(pkg, meta=meta, hand=hand, objects=objects if objects is not None else pkg.objects)
        limb = pipeline.detect_workcell(pkg, sources, progress=on_unit)
        meta.limb = meta.limb or "limb3d.csv"
        return replace(pkg, meta=meta, limb=limb)
    finally:
        for s in sources.values():
            s.close()


def detect_with_progress(job: Job, pkg):
    """Detect a video-only package's observations (core.vision), reporting stage ``detect`` progress on ``job``.

    A detection failure becomes a :class:`StoreError` whose message names the
    package's files by their names in the package, not the server's paths.
    """
    try:
        from core.vision import pipeline
    except ImportError:
        raise StoreError(f"{pkg.id} has video but no observations, and the vision front end (core.vision.pipeline) is not available in this installation", status=501) from None
    tabletop = pkg.scenario == "tabletop"
    units = max(1, pkg.meta.frame_count * (len(pkg.meta.cameras) if tabletop else 1))
    what = "the hand and the objects" if tabletop else "the hand-forearm pose"
    done, last = [0], [0.0]

    def report(force: bool = False) -> None:
        now = time.monotonic()
        if force or now - last[0] >= PROGRESS_EVERY_S or done[0] >= units:
            last[0] = now
            job.progress = min(1.0, done[0] / units)
            job.message = f"detecting {what} in the video of {pkg.id}: {done[0]} of {units} {'camera frames' if tabletop else 'frames'}"
            job.emit("progress", stage="detect", progress=job.progress, frame=done[0], total=units, message=job.message)

    def on_unit(n: int = 1) -> None:
        if job.cancel_requested.is_set():
            raise RunCancelled()
        done[0] += int(n)
        report()

    report(force=True)
    try:
        return _detect_observations(pipeline, pkg, on_unit)
    except (FormatError, VideoError) as e:
        root = str(pkg.root)
        msg = str(e).replace(root + "/", "").replace(root, pkg.id)
        raise StoreError(f"detection in the video failed: {msg}", status=422) from None


def _coerce_like(default: Any, value: Any, name: str) -> Any:
    """Give a parameter the type of its default (the page sends strings and numbers)."""
    if default is None:
        return value
    try:
        if isinstance(default, bool):
            if isinstance(value, str):
                if value.lower() in ("true", "1", "yes", "on"):
                    return True
                if value.lower() in ("false", "0", "no", "off"):
                    return False
                raise ValueError
            return bool(value)
        if isinstance(default, int):
            f = float(value)
            if f != int(f):
                raise ValueError
            return int(f)
        if isinstance(default, float):
            return float(value)
        if isinstance(default, (list, tuple)):
            if isinstance(value, str):
                value = json.loads(value) if value.strip().startswith("[") else [float(v) for v in value.split(",") if v.strip()]
            if not isinstance(value, (list, tuple)):
                raise ValueError
            kind = type(default[0]) if default else float
            return [kind(v) for v in value]
    except (TypeError, ValueError):
        raise BadUpload(f"parameter {name}: {value!r} is not a {type(default).__name__}") from None
    return value
