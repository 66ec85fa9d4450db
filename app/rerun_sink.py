"""Turns a recognition run into a Rerun recording: live over gRPC and into an .rrd file.

One ``rr.RecordingStream`` per run, with two sinks (recipes.md): a gRPC
server on 127.0.0.1 that the page's embedded web viewer reads while the run
goes on, and a :class:`rerun.FileSink` that becomes the run's downloadable
``.rrd``. Times are set on the run's own stream, in the thread that logs
(``set_time`` is thread-local).

Entity tree (what a blueprint opens on)::

    cameras/<cam>/image          EncodedImage of every camera, every frame
    cameras/<cam>/hand           hand position (Points2D) and hand_trail (LineStrips2D)   [recognised camera]
    cameras/<cam>/vicinity       object vicinities, Li et al. Eq. 2 (Ellipses2D)          [recognised camera]
    cameras/<cam>/objects        object boxes (Boxes2D)                                   [recognised camera]
    world/sites, world/limb, world/wrist_trail, world/wrist_raw, world/cameras/<cam>  3D scene
    likelihood/pend/<object>/<primitive>     Li Eq. 8 end probability per primitive
    likelihood/state/<state>, likelihood/action/<class>, discriminant/<class>   Hahn Eq. 3-4
    particles/<thread>           BarChart of the particle mass over models / states
    particles/phase              particles over (phase, state)
    lanes/truth/<layer>/<label>, lanes/recognised/<layer>/<label>   ground truth against recognised events
    events                       TextLog of every event as it becomes final
"""

from __future__ import annotations

import os
import threading
import uuid
from pathlib import Path
from typing import Any, Callable, Iterable, Optional

os.environ.setdefault("RERUN_ANALYTICS", "false")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import rerun as rr  # noqa: E402
import rerun.blueprint as rrb  # noqa: E402

from core.formats import Annotations, Event, Result, SequencePackage  # noqa: E402
from core.recognizer import FrameTrace, TabletopTrace, WorkcellTrace  # noqa: E402
from core.video import VideoError, open_video  # noqa: E402

APP_ID = "actrec"
HAND_TRAIL_FRAMES = 30
WRIST_TRAIL_FRAMES = 90
JPEG_QUALITY = 80

_PALETTE = np.array(
    [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189], [140, 86, 75], [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207]],
    dtype=np.uint8,
)


def color_for(name: str) -> list[int]:
    """A stable colour per name, so a label has one colour in every view."""
    h = 0
    for ch in name:
        h = (h * 131 + ord(ch)) & 0xFFFFFFFF
    return [int(c) for c in _PALETTE[h % len(_PALETTE)]]


def _path_part(s: Optional[str]) -> str:
    """An entity path segment: keep readable names, escape what Rerun treats as syntax."""
    s = "none" if s is None else str(s)
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in s) or "_"


class JpegFrames:
    """A camera's frames as JPEG bytes, read in order.

    Motion-JPEG frames are already JPEGs: OpenCV hands out the raw packets
    (``CAP_PROP_FORMAT = -1``) and they are logged as they are; any other
    video (or a folder of frames) is decoded and re-encoded.
    """

    def __init__(self, path: Path, name: str):
        self.path, self.name = Path(path), name
        self._raw: Optional[cv2.VideoCapture] = None
        self._next = 0
        self._src = None
        if self.path.is_file():
            cap = cv2.VideoCapture(str(self.path))
            if cap.isOpened() and cap.set(cv2.CAP_PROP_FORMAT, -1):
                ok, pkt = cap.read()
                data = pkt.tobytes() if ok and pkt is not None else b""
                if data[:2] == b"\xff\xd8" and cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) is not None:
                    self._raw, self._next, self._first = cap, 1, data
                else:
                    cap.release()
            else:
                cap.release()
        if self._raw is None:
            self._src = open_video(self.path, name)

    def get(self, frame: int) -> Optional[bytes]:
        if self._raw is not None:
            if frame == 0 and self._next == 1 and self._first is not None:
                data, self._first = self._first, None
                return data
            if frame < self._next:  # went back: reopen and skip ahead
                self._raw.release()
                self._raw = cv2.VideoCapture(str(self.path))
                self._raw.set(cv2.CAP_PROP_FORMAT, -1)
                self._next, self._first = 0, None
            while self._next < frame:
                if not self._raw.grab():
                    return None
                self._next += 1
            ok, pkt = self._raw.read()
            self._next += 1
            return pkt.tobytes() if ok and pkt is not None else None
        assert self._src is not None
        if not 0 <= frame < self._src.frame_count:
            return None
        try:
            img = self._src.read(frame)
        except (VideoError, IndexError):
            return None
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        return buf.tobytes() if ok else None

    def close(self) -> None:
        if self._raw is not None:
            self._raw.release()
            self._raw = None
        if self._src is not None:
            self._src.close()
            self._src = None


class RunRecorder:
    """Logs one run (package + camera) into a per-run recording stream with a gRPC server and a file sink."""

    def __init__(
        self,
        package: SequencePackage,
        camera: Optional[str],
        rrd_path: str | os.PathLike,
        grpc_port: Optional[int] = None,
        ground_truth: Optional[Annotations] = None,
        log_images: bool = True,
        recording_id: Optional[str] = None,
        run_name: Optional[str] = None,
    ):
        self.package = package
        self.meta = package.meta
        self.camera = camera
        self.rrd_path = Path(rrd_path)
        self.rrd_path.parent.mkdir(parents=True, exist_ok=True)
        self.grpc_port = grpc_port
        self.log_images = log_images
        self.stream = rr.RecordingStream(APP_ID, recording_id=recording_id or uuid.uuid4().hex)
        sinks: list[Any] = []
        if grpc_port is not None:
            sinks.append(rr.GrpcServerSink(bind_ip="127.0.0.1", port=int(grpc_port)))
        sinks.append(rr.FileSink(str(self.rrd_path)))
        self.stream.set_sinks(*sinks)
        if run_name:
            self.stream.send_recording_name(run_name)
        self.stream.send_blueprint(self.blueprint(), make_active=True, make_default=True)
        self._videos: dict[str, Any] = {}
        self._hand_trail: list[tuple[float, float]] = []
        self._wrist_trail: list[np.ndarray] = []
        self._lane_rows: dict[str, int] = {}
        self._series_keys: dict[str, list[str]] = {}
        self._model_colors: dict[tuple, np.ndarray] = {}
        self._lock = threading.Lock()
        self._closed = False
        self._log_static(ground_truth)

    @property
    def grpc_url(self) -> Optional[str]:
        return None if self.grpc_port is None else f"rerun+http://127.0.0.1:{self.grpc_port}/proxy"

    # -- layout ------------------------------------------------------------------

    def blueprint(self) -> rrb.Blueprint:
        """Camera views with their overlays, the 3D scene (workcell), likelihoods, particles and label lanes."""
        cams = [rrb.Spatial2DView(origin=f"cameras/{_path_part(c.id)}", name=c.id) for c in self.meta.cameras]
        left: list[Any] = []
        if cams:
            left.append(rrb.Grid(*cams, name="cameras"))
        if self.meta.scenario == "workcell":
            left.append(rrb.Spatial3DView(origin="world", name="3D scene: limb, wrist, sites"))
        left.append(rrb.TimeSeriesView(origin="lanes", name="ground truth vs recognised"))
        right: list[Any] = []
        if self.meta.scenario == "tabletop":
            right.append(rrb.TimeSeriesView(origin="likelihood", name="Pend per primitive (Li Eq. 8)"))
            right.append(rrb.BarChartView(origin="particles", name="particles per primitive"))
        else:
            right.append(rrb.TimeSeriesView(origin="likelihood", name="state / action likelihood"))
            right.append(rrb.TimeSeriesView(origin="discriminant", name="discriminant d (Hahn Eq. 3)"))
            right.append(rrb.Horizontal(rrb.BarChartView(origin="particles/states", name="particles over states"), rrb.Spatial2DView(origin="particles/phase", name="particles over phase")))
        right.append(rrb.TextLogView(origin="events", name="events"))
        return rrb.Blueprint(rrb.Horizontal(rrb.Vertical(*left, row_shares=[3] + [2] * (len(left) - 1)), rrb.Vertical(*right), column_shares=[3, 2]), collapse_panels=True)

    # -- static content --------------------------------------------------------------

    def _log_static(self, ground_truth: Optional[Annotations]) -> None:
        s = self.stream
        for cam in self.meta.cameras:
            base = f"cameras/{_path_part(cam.id)}"
            s.log(base, rr.Pinhole(image_from_camera=cam.K, resolution=[cam.width, cam.height]), static=True)
            if cam.R is not None and cam.t is not None:
                R = np.asarray(cam.R, dtype=float)
                t = np.asarray(cam.t, dtype=float)
                # world -> camera is x_c = R x_w + t: the camera's pose in the world is (R^T, -R^T t)
                s.log(f"world/cameras/{_path_part(cam.id)}", rr.Transform3D(mat3x3=R.T, translation=-R.T @ t), static=True)
                s.log(f"world/cameras/{_path_part(cam.id)}", rr.Pinhole(image_from_camera=cam.K, resolution=[cam.width, cam.height], image_plane_distance=0.2), static=True)
        if self.meta.sites:
            names = sorted(self.meta.sites)
            pos = np.array([self.meta.sites[n] for n in names], dtype=float)
            s.log("world/sites", rr.Points3D(pos, radii=0.02, colors=[color_for(n) for n in names], labels=names, show_labels=True), static=True)
        if self.meta.scenario == "workcell":
            s.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        if ground_truth is not None:
            self.log_ground_truth(ground_truth)

    def _lane_value(self, layer: str, label: str) -> float:
        """Each (layer, label) gets its own row; truth sits on the row, recognised 0.35 above it."""
        key = f"{layer}/{label}"
        if key not in self._lane_rows:
            self._lane_rows[key] = len(self._lane_rows)
        return float(self._lane_rows[key])

    def _lane_path(self, series: str, layer: str, label: Optional[str], obj: Optional[str]) -> tuple[str, str]:
        name = label if label is not None else "rejected"
        if obj:
            name = f"{name} {obj}"
        return f"lanes/{series}/{_path_part(layer)}/{_path_part(name)}", name

    def _send_lane(self, series: str, layer: str, label: Optional[str], obj: Optional[str], start: int, end: int) -> None:
        path, name = self._lane_path(series, layer, label, obj)
        row = self._lane_value(layer, name) + (0.35 if series == "recognised" else 0.0)
        frames = np.arange(max(0, start), max(start, end) + 1, dtype=np.int64)
        if frames.size == 0:
            return
        self.stream.log(path, rr.SeriesPoints(names=f"{series}: {layer} {name}", colors=[color_for(name)], marker_sizes=[2.5 if series == "truth" else 1.5], markers=["square" if series == "truth" else "circle"]), static=True)
        self.stream.send_columns(
            path,
            indexes=[rr.TimeColumn("frame", sequence=frames), rr.TimeColumn("time", duration=frames / self.meta.fps)],
            columns=rr.Scalars.columns(scalars=np.full(frames.shape, row)),
        )

    def log_ground_truth(self, ann: Annotations) -> None:
        """Ground-truth lanes: every label as a row of points over its frames (a primitive: its tolerance window)."""
        for lab in ann.labels:
            if lab.layer == "primitive":
                tol = lab.tolerance
                self._send_lane("truth", "primitive", lab.label, lab.object, lab.end_frame - tol, lab.end_frame + tol)
            else:
                self._send_lane("truth", lab.layer, lab.label, lab.object, lab.start_frame, lab.end_frame)

    # -- per frame ---------------------------------------------------------------------

    def _log_series(self, path: str, values: dict[str, float]) -> None:
        """Several named series in one entity (one log call per frame instead of one per series)."""
        keys = self._series_keys.setdefault(path, [])
        grew = False
        for k in values:
            if k not in keys:
                keys.append(k)
                grew = True
        if grew:
            self.stream.log(path, rr.SeriesLines(names=keys, colors=[color_for(k) for k in keys]), static=True)
        vals = np.array([values.get(k, np.nan) for k in keys], dtype=np.float64)
        vals[~np.isfinite(vals)] = np.nan
        self.stream.log(path, rr.Scalars(vals))

    def _set_frame(self, frame: int) -> None:
        self.stream.set_time("frame", sequence=int(frame))
        self.stream.set_time("time", duration=float(frame) / self.meta.fps)

    def log_images_at(self, frame: int) -> None:
        """Every camera's video frame as a JPEG-encoded image (MJPG frames pass through without re-encoding)."""
        for cam in self.meta.cameras:
            if cam.video is None:
                continue
            src = self._videos.get(cam.id)
            if src is None:
                try:
                    src = self._videos[cam.id] = JpegFrames(self.package.root / cam.video, f"{self.meta.id}/{cam.id}")
                except VideoError:
                    self._videos[cam.id] = False
                    continue
            if src is False:
                continue
            data = src.get(frame)
            if data is not None:
                self.stream.log(f"cameras/{_path_part(cam.id)}/image", rr.EncodedImage(contents=data, media_type="image/jpeg"))

    def log_trace(self, trace: FrameTrace) -> None:
        """Everything a trace carries at its frame, then the events that became final there."""
        with self._lock:
            self._set_frame(trace.frame)
            if self.log_images:
                self.log_images_at(trace.frame)
            if isinstance(trace, TabletopTrace):
                self._log_tabletop(trace)
            elif isinstance(trace, WorkcellTrace):
                self._log_workcell(trace)
            for ev in trace.events:
                self.log_event(ev)

    def _log_tabletop(self, tr: TabletopTrace) -> None:
        s = self.stream
        cam = _path_part(tr.camera or self.camera)
        base = f"cameras/{cam}"
        if tr.hand is not None and all(np.isfinite(tr.hand)):
            self._hand_trail.append((float(tr.hand[0]), float(tr.hand[1])))
            s.log(f"{base}/hand", rr.Points2D([tr.hand], radii=4.0, colors=[[255, 220, 0]], labels=["hand"]))
        else:
            s.log(f"{base}/hand", rr.Clear(recursive=False))
        self._hand_trail = self._hand_trail[-HAND_TRAIL_FRAMES:]
        if len(self._hand_trail) >= 2:
            s.log(f"{base}/hand_trail", rr.LineStrips2D([self._hand_trail], radii=1.0, colors=[[255, 220, 0, 160]]))
        if tr.ellipses:
            centers = [[e.cx, e.cy] for e in tr.ellipses]
            half = [[e.a, e.b] for e in tr.ellipses]
            colors = [[255, 60, 60] if e.hand_inside else color_for(e.type) for e in tr.ellipses]
            s.log(f"{base}/vicinity", rr.Ellipses2D(centers=centers, half_sizes=half, colors=colors, line_radii=[2.0 if e.hand_inside else 1.0 for e in tr.ellipses], labels=[e.object for e in tr.ellipses]))
            s.log(
                f"{base}/objects",
                rr.Boxes2D(centers=[[e.box[0], e.box[1]] for e in tr.ellipses], sizes=[[e.box[2], e.box[3]] for e in tr.ellipses], colors=[color_for(e.type) for e in tr.ellipses], labels=[f"{e.type} ({e.object})" for e in tr.ellipses], show_labels=True),
            )
        else:
            s.log(f"{base}/vicinity", rr.Clear(recursive=False))
            s.log(f"{base}/objects", rr.Clear(recursive=False))
        per_object: dict[str, dict[str, float]] = {}
        for key, p in tr.pend.items():
            obj, _, label = key.partition("/")
            per_object.setdefault(obj, {})[label or obj] = float(p)
        for obj, values in per_object.items():
            self._log_series(f"likelihood/pend/{_path_part(obj)}", values)
        for thread, snap in tr.particles.items():
            mass = _mass_per_model(snap.model, snap.weight, len(snap.model_names))
            s.log(f"particles/{_path_part(thread)}", rr.BarChart(mass, abscissa=np.arange(len(mass), dtype=np.float64)))

    def _log_workcell(self, tr: WorkcellTrace) -> None:
        s = self.stream
        joints = [tr.elbow, tr.wrist if tr.wrist is not None else tr.wrist_raw, tr.hand]
        chain = [np.asarray(j, dtype=float) for j in joints if j is not None and np.all(np.isfinite(j))]
        if len(chain) >= 2:
            s.log("world/limb", rr.LineStrips3D([chain], radii=0.025, colors=[[230, 180, 140]], labels=["hand-forearm"]))
            s.log("world/limb/joints", rr.Points3D(chain, radii=0.03, colors=[[200, 120, 80]]))
        if tr.wrist is not None and np.all(np.isfinite(tr.wrist)):
            self._wrist_trail.append(np.asarray(tr.wrist, dtype=float))
            self._wrist_trail = self._wrist_trail[-WRIST_TRAIL_FRAMES:]
            if len(self._wrist_trail) >= 2:
                s.log("world/wrist_trail", rr.LineStrips3D([np.array(self._wrist_trail)], radii=0.006, colors=[[80, 200, 255]]))
        if tr.wrist_raw is not None and np.all(np.isfinite(tr.wrist_raw)):
            s.log("world/wrist_raw", rr.Points3D([tr.wrist_raw], radii=0.012, colors=[[255, 255, 255]]))
        if tr.window is not None and np.size(tr.window):
            w = np.asarray(tr.window, dtype=float)
            w = w[np.all(np.isfinite(w), axis=1)]
            if len(w) >= 2:
                s.log("world/window", rr.LineStrips3D([w], radii=0.01, colors=[[255, 200, 0]], labels=["Z_t window"]))
        if tr.state_likelihood:
            self._log_series("likelihood/state", tr.state_likelihood)
        if tr.action_likelihood:
            self._log_series("likelihood/action", tr.action_likelihood)
        if tr.d_output:
            self._log_series("discriminant", tr.d_output)
        s.log("mode", rr.Scalars([1.0 if tr.mode == "safety" else 0.0]))
        snap = tr.particles
        if snap is not None and len(snap.weight):
            mass = _mass_per_model(snap.model, snap.weight, len(snap.model_names))
            s.log("particles/states", rr.BarChart(mass, abscissa=np.arange(len(mass), dtype=np.float64)))
            if snap.phase is not None:
                w = np.asarray(snap.weight, dtype=float)
                pts = np.stack([100.0 * np.asarray(snap.phase, dtype=float), -20.0 * np.asarray(snap.model, dtype=float)], axis=1)
                radii = 0.5 + 6.0 * np.sqrt(w / max(float(w.max()), 1e-12))
                colors = self._colors_of(snap.model_names)[np.clip(np.asarray(snap.model, dtype=np.int64), 0, len(snap.model_names))]
                s.log("particles/phase", rr.Points2D(pts, radii=radii, colors=colors))

    def _colors_of(self, names: list[str]) -> np.ndarray:
        """(len(names) + 1, 3) colour table: one per model name, grey for an out-of-range index."""
        key = tuple(names)
        if key not in self._model_colors:
            self._model_colors[key] = np.array([color_for(n) for n in names] + [[200, 200, 200]], dtype=np.uint8)
        return self._model_colors[key]

    def log_event(self, ev: Event) -> None:
        """A final event: a recognised lane segment and a line in the event log."""
        if ev.layer == "primitive":
            assert ev.frame is not None
            self._send_lane("recognised", "primitive", ev.label, ev.object, ev.frame, ev.frame)
            text = f"primitive {ev.label} {ev.object or ''} at frame {ev.frame}"
        else:
            self._send_lane("recognised", ev.layer, ev.label, ev.object, int(ev.start_frame or 0), int(ev.end_frame or 0))
            text = f"{ev.layer} {ev.label if ev.label is not None else '(rejected)'} frames {ev.start_frame}-{ev.end_frame}"
        if ev.score is not None:
            text += f" score {ev.score:.3g}"
        self.stream.log("events", rr.TextLog(text, level="INFO" if ev.label is not None else "WARN"))

    # -- lifetime ------------------------------------------------------------------

    def flush(self) -> None:
        self.stream.flush(timeout_sec=30.0)

    def close(self) -> None:
        """Flush and close both sinks (the gRPC server stops; the .rrd is complete)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            for src in self._videos.values():
                if src:
                    src.close()
            self._videos.clear()
        try:
            self.stream.flush(timeout_sec=30.0)
        finally:
            self.stream.disconnect()


def _mass_per_model(model: np.ndarray, weight: np.ndarray, n_models: int) -> np.ndarray:
    """Particle weight summed per model index (vectorised)."""
    model = np.asarray(model, dtype=np.int64)
    weight = np.asarray(weight, dtype=np.float64)
    n = max(n_models, int(model.max()) + 1 if model.size else 0, 1)
    return np.bincount(model, weights=weight, minlength=n).astype(np.float64)


class RunCancelled(Exception):
    """Raised from an ``on_trace`` callback to stop a run."""


def record_run(
    model,
    package: SequencePackage,
    camera: Optional[str],
    params: Optional[dict] = None,
    rrd_path: str | os.PathLike = "run.rrd",
    grpc_port: Optional[int] = None,
    on_trace: Optional[Callable[[FrameTrace], None]] = None,
    ground_truth: Optional[Annotations] = None,
    keep_recorder: Optional[Callable[[RunRecorder], None]] = None,
    log_images: bool = True,
) -> Result:
    """Run ``model`` on ``package`` (one camera for tabletop) and record every trace into Rerun.

    Returns the run's :class:`core.formats.Result` (all traces' events). With
    ``grpc_port`` the recording is also served live on 127.0.0.1. Ground truth
    defaults to the package's own ``annotations.json``. ``keep_recorder``, if
    given, takes over the open recorder after the run (to keep its gRPC server
    up for late viewers) and must close it; otherwise it is closed here.
    """
    gt = ground_truth if ground_truth is not None else package.annotations
    recorder = RunRecorder(package, camera, rrd_path, grpc_port=grpc_port, ground_truth=gt, log_images=log_images, run_name=f"{package.id} {camera or ''}".strip())
    handed_over = False
    try:
        events: list[Event] = []
        for trace in model.run(package, camera, **(params or {})):
            recorder.log_trace(trace)
            events.extend(trace.events)
            if on_trace is not None:
                on_trace(trace)
        recorder.flush()
        result = Result(sequence=package.id, scenario=model.scenario, camera=camera if model.scenario == "tabletop" else None, events=events)
        if keep_recorder is not None:
            keep_recorder(recorder)
            handed_over = True
        return result
    finally:
        if not handed_over:
            recorder.close()


class WebViewer:
    """The web viewer shipped in the rerun-sdk wheel, served on 127.0.0.1 only.

    ``rr.serve_web_viewer`` binds every interface, so the wheel's own CLI is
    started instead with ``--serve-web --bind 127.0.0.1`` and a gRPC URL to
    open (given a URL it hosts only the viewer, no gRPC server of its own).
    The page points the viewer at a run with ``?url=<urlencoded rerun+http URL>``.
    """

    def __init__(self, port: int):
        self.port = int(port)
        self._proc = None
        self._lock = threading.Lock()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def ensure_started(self, timeout: float = 15.0) -> str:
        import shutil
        import socket
        import subprocess
        import sys
        import time

        with self._lock:
            if self._proc is not None and self._proc.poll() is None:
                return self.url
            exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
            env = {**os.environ, "RERUN_ANALYTICS": "false"}
            self._proc = subprocess.Popen(
                [exe, "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(self.port), "rerun+http://127.0.0.1:9/proxy"],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                env=env,
                start_new_session=True,
            )
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                if self._proc.poll() is not None:
                    raise RuntimeError(f"the Rerun web viewer exited with status {self._proc.returncode} (port {self.port} taken?)")
                try:
                    with socket.create_connection(("127.0.0.1", self.port), timeout=0.2):
                        return self.url
                except OSError:
                    time.sleep(0.1)
            raise RuntimeError(f"the Rerun web viewer did not open port {self.port} within {timeout:.0f} s")

    def stop(self) -> None:
        with self._lock:
            if self._proc is not None and self._proc.poll() is None:
                self._proc.terminate()
                try:
                    self._proc.wait(timeout=5)
                except Exception:
                    self._proc.kill()
            self._proc = None
