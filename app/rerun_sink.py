"""Turns a recognition run into a Rerun recording: live over gRPC and into an .rrd file.

One ``rr.RecordingStream`` per run, with two sinks (recipes.md): a gRPC
server on 127.0.0.1 that the page's embedded web viewer reads while the run
goes on, and a :class:`rerun.FileSink` that becomes the run's downloadable
``.rrd``. Times are set on the run's own stream, in the thread that logs
(``set_time`` is thread-local).

Entity tree (what the blueprint opens on)::

    cameras/<cam>/image              EncodedImage of every camera, every frame (tabletop)
    cameras/<cam>/hand, hand_trail   hand position (Points2D) and its last 30 frames (LineStrips2D)  [recognised camera]
    cameras/<cam>/vicinity           object vicinities, Li et al. Eq. 2 (Ellipses2D; red: hand inside)  [recognised camera]
    cameras/<cam>/objects            object boxes labeled with their instance id (Boxes2D)  [recognised camera]
    likelihood/pend/<object>         Pend, Li Eq. 8: one series per primitive, named "<verb> <object>"
    particles/<thread>               particle mass per primitive model of an object thread (Li Sec. II-C)
    world/cameras/<cam>, .../image   workcell camera pose + Pinhole + image: the 3D limb projects into its 2D view
    world/limb, world/limb/joints    hand-forearm chain as capsules (Capsules3D) and joints
    world/wrist_trail, wrist_raw, window, sites   smoothed wrist trajectory, raw wrist, window Z_t (Hahn Eq. 1), sites
    discriminant/unknown, discriminant/classes    d_unknown and the other components of d_output (Hahn Eq. 3, Fig. 4)
    likelihood/state, likelihood/action           particle-filter state / action likelihoods (Hahn Eq. 4)
    particles/phase/particles, .../states         particles over (100 phase, state row), rows labeled
    lanes/<layer>/truth, lanes/<layer>/recognised  StateChange lanes, ground truth against recognised (``_2``... for overlaps)
    lanes/mode/recognised            regular / safety mode (workcell)
    events                           TextLog of every event as it becomes final
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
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

from .colors import hashed_color, label_colors  # noqa: E402

APP_ID = "actrec"
HAND_TRAIL_FRAMES = 30
WRIST_TRAIL_FRAMES = 90
JPEG_QUALITY = 80

HAND_COLOR = [255, 220, 0]
INSIDE_COLOR = [255, 60, 60]
REJECTED_COLOR = [150, 150, 150]  # a task no model accepted
LIMB_COLOR = [230, 180, 140]
WRIST_COLOR = [80, 200, 255]
PHASE_ROW = 12.0  # scene units between state rows in the phase plot (x spans 0..100)
MODE_COLORS = {"regular": [120, 170, 120], "safety": [230, 40, 40]}


def label_colors_for(scenario: str, extra_names=()) -> dict[str, list[int]]:
    """The colour map of a run recorded without the app's store (``actrec recognize --rrd``): paper vocabulary, then ``extra_names``."""
    return label_colors(scenario, extra_names)


def color_for(name: str) -> list[int]:
    """The fallback colour of a name (a hash into the shared palette)."""
    return hashed_color(name)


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
    """Logs one run (package + camera) into a per-run recording stream with a gRPC server and a file sink.

    ``label_colors`` maps label names (``take cup``, ``screw1``) to RGB, the
    same map the labeling page uses (:func:`app.colors.label_colors`); names
    it lacks get :func:`app.colors.hashed_color`.
    """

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
        label_colors: Optional[dict[str, list[int]]] = None,
    ):
        self.package = package
        self.meta = package.meta
        self.camera = camera
        self.rrd_path = Path(rrd_path)
        self.rrd_path.parent.mkdir(parents=True, exist_ok=True)
        self.grpc_port = grpc_port
        self.log_images = log_images
        extra = [_lane_name(l.label, l.object) for l in ground_truth.labels] if ground_truth is not None else []
        self.label_colors = dict(label_colors) if label_colors is not None else label_colors_for(self.meta.scenario, extra)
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
        self._lanes: dict[str, list[list[tuple[int, int]]]] = {}  # lane -> sub-lanes -> intervals
        self._lane_names: dict[str, list[str]] = {}  # lane entity -> state names configured
        self._series_keys: dict[str, list[str]] = {}
        self._touched: set[str] = set()
        self._gapped: set[str] = set()
        self._phase_rows: Optional[tuple] = None
        self._mode: Optional[str] = None
        self._lock = threading.Lock()
        self._closed = False
        self._log_static(ground_truth)

    @property
    def grpc_url(self) -> Optional[str]:
        return None if self.grpc_port is None else f"rerun+http://127.0.0.1:{self.grpc_port}/proxy"

    def color(self, name: str) -> list[int]:
        """A label's colour; a workcell HMM state ``transfer:a>b`` takes its action class's colour."""
        if name == "rejected":
            return list(REJECTED_COLOR)
        c = self.label_colors.get(name)
        if c is None and ":" in name:
            c = self.label_colors.get(name.split(":", 1)[0])
        return list(c) if c is not None else hashed_color(name)

    def _image_entity(self, cam) -> str:
        """Workcell cameras with extrinsics sit under ``world/`` so the 3D limb and sites project into their views."""
        if self.meta.scenario == "workcell" and cam.R is not None and cam.t is not None:
            return f"world/cameras/{_path_part(cam.id)}"
        return f"cameras/{_path_part(cam.id)}"

    # -- layout ------------------------------------------------------------------

    def blueprint(self) -> rrb.Blueprint:
        """Opens on what a person checks first: the recognised camera with its overlays, the lanes, the likelihoods."""
        lanes = rrb.StateTimelineView(origin="lanes", name="ground truth vs recognised")
        events = rrb.TextLogView(origin="events", name="events")
        if self.meta.scenario == "tabletop":
            main = [c for c in self.meta.cameras if c.id == self.camera]
            others = [c for c in self.meta.cameras if c.id != self.camera]
            left: list[Any] = []
            shares: list[float] = []
            if main:
                left.append(rrb.Spatial2DView(origin=self._image_entity(main[0]), name=f"{main[0].id} (recognised): hand, vicinities, objects"))
                shares.append(5)
            if others:
                left.append(rrb.Horizontal(*[rrb.Spatial2DView(origin=self._image_entity(c), name=c.id) for c in others], name="other cameras"))
                shares.append(2 if main else 5)
            left.append(lanes)
            shares.append(3)
            right = rrb.Vertical(
                rrb.TimeSeriesView(origin="likelihood/pend", name="Pend: end probability per primitive (Li Eq. 8)", axis_y=rrb.ScalarAxis(range=[0.0, 1.0])),
                rrb.TimeSeriesView(origin="particles", name="particle mass per primitive", axis_y=rrb.ScalarAxis(range=[0.0, 1.0])),
                events,
                row_shares=[3, 3, 2],
            )
            return rrb.Blueprint(rrb.Horizontal(rrb.Vertical(*left, row_shares=shares), right, column_shares=[3, 2]), collapse_panels=True)
        # workcell: the paper's Fig. 4 (d_unknown, d_output, result vs ground truth) beside the cameras and the 3D scene
        cam_views = []
        for c in self.meta.cameras:
            origin = self._image_entity(c)
            contents = ["$origin/**"]
            if origin.startswith("world/"):
                contents += ["world/limb/**", "world/wrist_trail", "world/sites"]
            cam_views.append(rrb.Spatial2DView(origin=origin, contents=contents, name=f"{c.id}: limb projected"))
        scene = rrb.Spatial3DView(
            origin="world",
            contents=["$origin/**", "- world/cameras/*/image"],
            name="3D: limb, wrist trajectory, window Z_t, sites",
            eye_controls=self._eye(),
        )
        left = rrb.Vertical(rrb.Horizontal(*cam_views, name="cameras"), scene, lanes, row_shares=[2, 3, 2])
        phase_bounds = rrb.VisualBounds2D(x_range=[-80.0, 105.0], y_range=[-PHASE_ROW, PHASE_ROW * self._n_states_hint()])
        right = rrb.Vertical(
            rrb.TimeSeriesView(origin="discriminant/unknown", name="d_unknown (Hahn Fig. 4 top)", axis_y=rrb.ScalarAxis(range=[0.0, 1.0])),
            rrb.TimeSeriesView(origin="discriminant/classes", name="discriminant d_output (Hahn Eq. 3, Fig. 4 middle)", axis_y=rrb.ScalarAxis(range=[0.0, 1.0])),
            rrb.Horizontal(
                rrb.TimeSeriesView(origin="likelihood/state", name="state likelihood (HMM states)", axis_y=rrb.ScalarAxis(range=[0.0, 1.0])),
                rrb.TimeSeriesView(origin="likelihood/action", name="action likelihood", axis_y=rrb.ScalarAxis(range=[0.0, 1.0])),
            ),
            rrb.Spatial2DView(origin="particles/phase", name="particles over phase (x: 100·phase, rows: states)", visual_bounds=phase_bounds),
            events,
            row_shares=[2, 2, 2, 3, 2],
        )
        return rrb.Blueprint(rrb.Horizontal(left, right, column_shares=[3, 2]), collapse_panels=True)

    def _n_states_hint(self) -> int:
        return max(2, len(self.meta.sites or {}) * 2)

    def _eye(self) -> Optional[rrb.EyeControls3D]:
        """Look at the sites from the cameras' side, close enough that the limb fills the view."""
        if not self.meta.sites:
            return None
        target = np.mean(np.array(list(self.meta.sites.values()), dtype=float), axis=0)
        centres = [-(np.asarray(c.R, float).T @ np.asarray(c.t, float)) for c in self.meta.cameras if c.R is not None and c.t is not None]
        direction = (np.mean(centres, axis=0) - target) if centres else np.array([0.0, -1.0, 0.6])
        norm = float(np.linalg.norm(direction))
        direction = direction / norm if norm > 1e-9 else np.array([0.0, -0.85, 0.5])
        position = target + 0.9 * direction
        return rrb.EyeControls3D(position=position.tolist(), look_target=target.tolist(), eye_up=[0.0, 0.0, 1.0])

    # -- static content --------------------------------------------------------------

    def _log_static(self, ground_truth: Optional[Annotations]) -> None:
        s = self.stream
        if self.meta.scenario == "workcell":
            s.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for cam in self.meta.cameras:
            base = self._image_entity(cam)
            if base.startswith("world/"):
                R = np.asarray(cam.R, dtype=float)
                t = np.asarray(cam.t, dtype=float)
                # world -> camera is x_c = R x_w + t: the camera's pose in the world is (R^T, -R^T t)
                s.log(base, rr.Transform3D(mat3x3=R.T, translation=-R.T @ t), static=True)
                s.log(base, rr.Pinhole(image_from_camera=cam.K, resolution=[cam.width, cam.height], image_plane_distance=0.25), static=True)
            else:
                s.log(base, rr.Pinhole(image_from_camera=cam.K, resolution=[cam.width, cam.height]), static=True)
        if self.meta.sites:
            names = sorted(self.meta.sites)
            pos = np.array([self.meta.sites[n] for n in names], dtype=float)
            s.log("world/sites", rr.Points3D(pos, radii=0.018, colors=[self.color(n) for n in names], labels=names, show_labels=True), static=True)
        if ground_truth is not None:
            self.log_ground_truth(ground_truth)

    # -- lanes (StateChange rows in a state timeline view) ---------------------------------------

    def _lane_entity(self, layer: str, series: str, start: int, end: int) -> str:
        """``lanes/<layer>/<series>``, or ``.../<series>_2`` ... where a segment would overlap one already on the row."""
        key = f"{_path_part(layer)}/{series}"
        rows = self._lanes.setdefault(key, [])
        for i, row in enumerate(rows):
            if all(end < a or start > b for a, b in row):
                row.append((start, end))
                return f"lanes/{key}" + ("" if i == 0 else f"_{i + 1}")
        rows.append([(start, end)])
        return f"lanes/{key}" + ("" if len(rows) == 1 else f"_{len(rows)}")

    def _send_lane(self, series: str, layer: str, label: Optional[str], obj: Optional[str], start: int, end: int) -> None:
        """One segment as a state from ``start`` to ``end`` inclusive (a reset at ``end + 1``)."""
        start = max(0, int(start))
        end = max(start, int(end))
        name = _lane_name(label, obj)
        path = self._lane_entity(layer, series, start, end)
        known = self._lane_names.setdefault(path, [])
        if name not in known:
            known.append(name)
            self.stream.log(path, rr.StateConfiguration(values=known, labels=known, colors=[self.color(n) for n in known]), static=True)
        frames = np.array([start, end + 1], dtype=np.int64)
        self.stream.send_columns(
            path,
            indexes=[rr.TimeColumn("frame", sequence=frames), rr.TimeColumn("time", duration=frames / self.meta.fps)],
            columns=rr.StateChange.columns(state=[name, ""]),
        )

    def log_ground_truth(self, ann: Annotations) -> None:
        """Ground-truth lanes: every label over its frames, sorted so that overlapping ones stack on extra rows."""
        for lab in sorted(ann.labels, key=lambda l: (l.layer, l.start_frame, l.end_frame)):
            self._send_lane("truth", lab.layer, lab.label, lab.object, lab.start_frame, lab.end_frame)

    # -- per frame ---------------------------------------------------------------------

    def _log_series(self, path: str, values: dict[str, float], names: Optional[dict[str, str]] = None, colors: Optional[dict[str, list[int]]] = None) -> None:
        """Several named series in one entity (one log call per frame instead of one per series)."""
        keys = self._series_keys.setdefault(path, [])
        grew = False
        for k in values:
            if k not in keys:
                keys.append(k)
                grew = True
        if grew:
            shown = [(names or {}).get(k, k) for k in keys]
            self.stream.log(path, rr.SeriesLines(names=shown, colors=[(colors or {}).get(k) or self.color(n) for k, n in zip(keys, shown)]), static=True)
        vals = np.array([values.get(k, np.nan) for k in keys], dtype=np.float64)
        vals[~np.isfinite(vals)] = np.nan
        self.stream.log(path, rr.Scalars(vals))
        self._touched.add(path)
        self._gapped.discard(path)

    def _break_idle_series(self) -> None:
        """A series not logged this frame (its object thread closed) gets one NaN so its line breaks instead of bridging the gap."""
        for path, keys in self._series_keys.items():
            if path not in self._touched and path not in self._gapped:
                self.stream.log(path, rr.Scalars(np.full(len(keys), np.nan)))
                self._gapped.add(path)
        self._touched.clear()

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
                self.stream.log(f"{self._image_entity(cam)}/image", rr.EncodedImage(contents=data, media_type="image/jpeg", draw_order=0.0))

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
            self._break_idle_series()
            for ev in trace.events:
                self.log_event(ev)

    def _log_tabletop(self, tr: TabletopTrace) -> None:
        s = self.stream
        cam = next((c for c in self.meta.cameras if c.id == (tr.camera or self.camera)), None)
        base = self._image_entity(cam) if cam is not None else f"cameras/{_path_part(tr.camera or self.camera)}"
        if tr.hand is not None and all(np.isfinite(tr.hand)):
            self._hand_trail.append((float(tr.hand[0]), float(tr.hand[1])))
            s.log(f"{base}/hand", rr.Points2D([tr.hand], radii=-5.0, colors=[HAND_COLOR], draw_order=30.0))
        else:
            self._hand_trail.append((np.nan, np.nan))  # a lost hand breaks the trail
            s.log(f"{base}/hand", rr.Clear(recursive=False))
        self._hand_trail = self._hand_trail[-HAND_TRAIL_FRAMES:]
        pieces = _finite_runs(np.array(self._hand_trail, dtype=float))
        if pieces:
            s.log(f"{base}/hand_trail", rr.LineStrips2D(pieces, radii=-1.5, colors=[HAND_COLOR + [170]], draw_order=25.0))
        else:
            s.log(f"{base}/hand_trail", rr.Clear(recursive=False))
        type_of = {e.object: e.type for e in tr.ellipses}
        if tr.ellipses:
            centers = [[e.cx, e.cy] for e in tr.ellipses]
            half = [[e.a, e.b] for e in tr.ellipses]
            colors = [INSIDE_COLOR if e.hand_inside else self.color(e.type) for e in tr.ellipses]
            s.log(f"{base}/vicinity", rr.Ellipses2D(centers=centers, half_sizes=half, colors=colors, line_radii=[-2.0 if e.hand_inside else -1.0 for e in tr.ellipses], draw_order=20.0))
            s.log(
                f"{base}/objects",
                rr.Boxes2D(centers=[[e.box[0], e.box[1]] for e in tr.ellipses], sizes=[[e.box[2], e.box[3]] for e in tr.ellipses], colors=[self.color(e.type) for e in tr.ellipses], labels=[e.object for e in tr.ellipses], show_labels=True, draw_order=15.0),
            )
        else:
            s.log(f"{base}/vicinity", rr.Clear(recursive=False))
            s.log(f"{base}/objects", rr.Clear(recursive=False))
        per_object: dict[str, dict[str, float]] = {}
        for key, p in tr.pend.items():
            obj, _, label = key.partition("/")
            per_object.setdefault(obj, {})[label or obj] = float(p)
        for obj, values in per_object.items():
            kind = type_of.get(obj, obj.rsplit("-", 1)[0])
            self._log_series(
                f"likelihood/pend/{_path_part(obj)}",
                values,
                names={lab: f"{lab} {obj}" for lab in values},
                colors={lab: self.color(f"{lab} {kind}") for lab in values},
            )
        for thread, snap in tr.particles.items():
            mass = _mass_per_model(snap.model, snap.weight, len(snap.model_names))
            shown = [_model_display(n) for n in snap.model_names] + [f"model {i}" for i in range(len(snap.model_names), len(mass))]
            self._log_series(
                f"particles/{_path_part(thread)}",
                {n: float(m) for n, m in zip(shown, mass)},
                names={n: f"{thread}: {n}" for n in shown},
                colors={n: self.color(n) for n in shown},
            )

    def _log_workcell(self, tr: WorkcellTrace) -> None:
        s = self.stream
        wrist = tr.wrist if tr.wrist is not None and np.all(np.isfinite(tr.wrist)) else tr.wrist_raw
        joints = [_finite_or_none(j) for j in (tr.elbow, wrist, tr.hand)]
        segs = [(a, b, name) for a, b, name in ((joints[0], joints[1], "forearm"), (joints[1], joints[2], "hand")) if a is not None and b is not None]
        if segs:
            starts = np.array([a for a, _, _ in segs])
            vec = np.array([b for _, b, _ in segs]) - starts
            lengths = np.linalg.norm(vec, axis=1)
            s.log(
                "world/limb",
                rr.Capsules3D(lengths=lengths, radii=[0.035 if n == "forearm" else 0.028 for _, _, n in segs], translations=starts, quaternions=_quat_z_to(vec), colors=[LIMB_COLOR] * len(segs)),
            )
        else:
            s.log("world/limb", rr.Clear(recursive=False))
        pts = [j for j in joints if j is not None]
        if pts:
            s.log("world/limb/joints", rr.Points3D(pts, radii=0.012, colors=[[200, 120, 80]]))
        else:
            s.log("world/limb/joints", rr.Clear(recursive=False))
        if tr.wrist is not None and np.all(np.isfinite(tr.wrist)):
            self._wrist_trail.append(np.asarray(tr.wrist, dtype=float))
            self._wrist_trail = self._wrist_trail[-WRIST_TRAIL_FRAMES:]
            if len(self._wrist_trail) >= 2:
                s.log("world/wrist_trail", rr.LineStrips3D([np.array(self._wrist_trail)], radii=0.004, colors=[WRIST_COLOR]))
        raw = _finite_or_none(tr.wrist_raw)
        if raw is not None:
            s.log("world/wrist_raw", rr.Points3D([raw], radii=0.008, colors=[[255, 255, 255]]))
        if tr.window is not None and np.size(tr.window):
            w = np.asarray(tr.window, dtype=float)
            w = w[np.all(np.isfinite(w), axis=1)]
            if len(w) >= 2:
                s.log("world/window", rr.LineStrips3D([w], radii=0.006, colors=[[255, 200, 0]]))
        if tr.state_likelihood:
            self._log_series("likelihood/state", tr.state_likelihood)
        if tr.action_likelihood:
            self._log_series("likelihood/action", tr.action_likelihood)
        if tr.d_output:
            d = dict(tr.d_output)
            if "unknown" in d:
                self._log_series("discriminant/unknown", {"unknown": d.pop("unknown")}, names={"unknown": "d_unknown"})
            self._log_series("discriminant/classes", d, names={k: f"d_{k}" for k in d}, colors={k: self.color(k) for k in d})
        if tr.mode != self._mode:
            self._log_mode(tr.frame, tr.mode)
        snap = tr.particles
        if snap is not None and len(snap.weight):
            if snap.phase is not None:
                self._log_phase(snap)

    def _log_mode(self, frame: int, mode: str) -> None:
        """The recogniser's mode as a lane (safety vs regular, Hahn Fig. 2), changed only when it changes."""
        self._mode = mode
        path = "lanes/mode/recognised"
        known = self._lane_names.setdefault(path, [])
        if mode not in known:
            known.append(mode)
            self.stream.log(path, rr.StateConfiguration(values=known, labels=known, colors=[MODE_COLORS.get(m) or self.color(m) for m in known]), static=True)
        self.stream.log(path, rr.StateChange(state=mode))

    def _log_phase(self, snap) -> None:
        """Particles at (100·phase, state row), sized by weight; the rows are labeled with the state names once."""
        names = list(snap.model_names)
        if self._phase_rows != tuple(names):
            self._phase_rows = tuple(names)
            rows = np.arange(len(names), dtype=float)
            self.stream.log(
                "particles/phase/states",
                rr.Points2D(np.stack([np.full(len(names), -38.0), PHASE_ROW * rows], axis=1), radii=-1.0, colors=[self.color(n) for n in names], labels=names, show_labels=True),
                static=True,
            )
        w = np.asarray(snap.weight, dtype=float)
        model = np.clip(np.asarray(snap.model, dtype=np.int64), 0, len(names))
        pts = np.stack([100.0 * np.asarray(snap.phase, dtype=float), PHASE_ROW * model.astype(float)], axis=1)
        radii = -(1.0 + 5.0 * np.sqrt(w / max(float(w.max()), 1e-12)))  # negative: UI points, readable at any zoom
        table = np.array([self.color(n) for n in names] + [[200, 200, 200]], dtype=np.uint8)
        self.stream.log("particles/phase/particles", rr.Points2D(pts, radii=radii, colors=table[model]))

    def log_event(self, ev: Event) -> None:
        """A final event: a recognised lane segment (primitives: one frame) and a line in the event log."""
        if ev.layer == "primitive":
            assert ev.frame is not None
            self._send_lane("recognised", "primitive", ev.label, ev.object, ev.frame, ev.frame)
            text = f"primitive {_lane_name(ev.label, ev.object)} at frame {ev.frame}"
        else:
            if ev.layer != "mode":  # the mode lane follows the trace frame by frame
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


def _lane_name(label: Optional[str], obj: Optional[str]) -> str:
    """How a label reads in a lane, the same as on the labeling page: ``take cup``, ``screw1``, ``rejected``."""
    name = label if label is not None else "rejected"
    return f"{name} {obj}" if obj and obj != name else name


def _model_display(model_name: str) -> str:
    """A tabletop particle model name (``take/cup``) as its lane name (``take cup``)."""
    return model_name.replace("/", " ").strip("_") or model_name


def _finite_or_none(v) -> Optional[np.ndarray]:
    if v is None:
        return None
    a = np.asarray(v, dtype=float)
    return a if a.shape == (3,) and np.all(np.isfinite(a)) else None


def _finite_runs(xy: np.ndarray) -> list[np.ndarray]:
    """Split a trail at lost frames (NaN rows) into strips of at least two points."""
    if xy.size == 0:
        return []
    ok = np.all(np.isfinite(xy), axis=1)
    out, start = [], None
    for i, good in enumerate(np.append(ok, False)):
        if good and start is None:
            start = i
        elif not good and start is not None:
            if i - start >= 2:
                out.append(xy[start:i])
            start = None
    return out


def _quat_z_to(vec: np.ndarray) -> np.ndarray:
    """(N, 4) xyzw quaternions rotating +z onto each row of ``vec`` (capsules extend along +z)."""
    v = np.asarray(vec, dtype=float)
    n = np.linalg.norm(v, axis=1, keepdims=True)
    u = np.divide(v, n, out=np.tile([0.0, 0.0, 1.0], (len(v), 1)), where=n > 1e-12)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(np.broadcast_to(z, u.shape), u)
    w = 1.0 + u[:, 2]
    q = np.concatenate([axis, w[:, None]], axis=1)
    opposite = w < 1e-9  # pointing down -z: rotate half a turn about x
    q[opposite] = [1.0, 0.0, 0.0, 0.0]
    return q / np.linalg.norm(q, axis=1, keepdims=True)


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
    label_colors: Optional[dict[str, list[int]]] = None,
) -> Result:
    """Run ``model`` on ``package`` (one camera for tabletop) and record every trace into Rerun.

    Returns the run's :class:`core.formats.Result` (all traces' events). With
    ``grpc_port`` the recording is also served live on 127.0.0.1. Ground truth
    defaults to the package's own ``annotations.json``. ``keep_recorder``, if
    given, takes over the open recorder after the run (to keep its gRPC server
    up for late viewers) and must close it; otherwise it is closed here.
    """
    gt = ground_truth if ground_truth is not None else package.annotations
    recorder = RunRecorder(package, camera, rrd_path, grpc_port=grpc_port, ground_truth=gt, log_images=log_images, run_name=f"{package.id} {camera or ''}".strip(), label_colors=label_colors)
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


def _group_alive(pgid: int) -> bool:
    """Whether any process of the process group ``pgid`` is still running."""
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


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
        import sys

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
        """Stop the viewer and everything it started.

        The ``rerun`` on PATH is a Python entry point that runs the viewer
        binary as its child, so the whole process group (its own session) is
        signalled: terminating the wrapper alone left the binary serving.
        """
        with self._lock:
            proc, self._proc = self._proc, None
            if proc is None:
                return
            try:
                os.killpg(proc.pid, signal.SIGTERM)
            except ProcessLookupError:
                proc.poll()
                return
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass
            deadline = time.monotonic() + 2.0  # the binary got the signal too: a moment to exit on its own
            while time.monotonic() < deadline and _group_alive(proc.pid):
                time.sleep(0.05)
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait()
