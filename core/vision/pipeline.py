"""The vision front end: from a package's camera videos to the observations the recognisers read.

- tabletop (Li et al. II-A): per camera, skin-colour hand tracking
  (:mod:`core.vision.hand_tracker`), the calibrated views correcting each
  other (:mod:`core.vision.hand_views`) -> ``hand2d.csv``; SIFT object
  recognition from the package's templates, per camera its view templates
  ``templates/<camera>/<type>.png`` or else ``templates/<type>.png``
  (:mod:`core.vision.objects`), corrected across calibrated views
  (:func:`core.vision.objects.scene_objects`) -> ``objects.csv``, unless the package
  brings its own ``objects.csv`` (the paper used labeled objects);
- workcell (Hahn et al. 2): the hand-forearm model fitted to all calibrated
  views at once, two hypotheses, winner-takes-all (:mod:`core.vision.limb3d`)
  -> ``limb3d.csv``.

:func:`detect_observations` fills a loaded package in memory (used by
``actrec recognize`` on a package with video only); :func:`detect_package`
writes a copy of the package with the observation files (``actrec detect``).
Every check on the videos raises :class:`core.formats.FormatError` naming
the camera.
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Optional

import cv2
import numpy as np

from ..formats import FormatError, HandTable, LimbTable, ObjectRow, ObjectTable, SequencePackage, open_package, write_package
from ..geometry import Camera
from ..video import VideoError, VideoSource, open_video
from . import REFERENCE_WIDTH
from .hand_tracker import HandTracker, HandTrackerConfig, scene_sample_frames
from .hand_views import fuse_hand_views
from .objects import ObjectPresenceTracker, camera_recognizer, load_templates, scene_objects, templates_for_camera
from .skin import AdaptiveSkinModel, median_scene

TEMPLATES_DIR = "templates"
#: frames between SIFT runs on the static scene (objects stand still while not held; ~1 s at 15 fps)
OBJECT_SIFT_EVERY = 15
#: the image width the tabletop front end works at: its pixel parameters (blob sizes, gates, motion
#: scales, the objects' SIFT upsampling) are set for Li et al.'s 320x240 cameras, so a larger video
#: is reduced to this width and the results are mapped back to its pixels
WORK_WIDTH = REFERENCE_WIDTH
#: the widest image the objects are recognised at: SIFT and the presence checks gain from the detail of a
#: larger video (its upsampling shrinks to match), up to this width
OBJECT_WIDTH = 640


@dataclass(frozen=True)
class WorkingScale:
    """How one camera's frames are reduced for the tabletop front end, and how its results map back.

    ``sx``, ``sy``: native pixels per working pixel (1: the video is used as it is); ``width``,
    ``height``: the working size.  Pixel centres correspond as in ``cv2.resize``:
    ``x_native = (x_work + 0.5) * sx - 0.5``.
    """

    sx: float
    sy: float
    width: int
    height: int

    @classmethod
    def for_size(cls, width: int, height: int, work_width: Optional[int] = WORK_WIDTH) -> "WorkingScale":
        """Reduce to ``work_width`` when the video is more than a quarter wider; None: always native."""
        if work_width is None or width <= 1.25 * work_width:
            return cls(1.0, 1.0, width, height)
        h = max(1, round(height * work_width / width))
        return cls(width / work_width, height / h, work_width, h)

    @property
    def native(self) -> bool:
        return self.sx == 1.0 and self.sy == 1.0

    def frame(self, img: np.ndarray) -> np.ndarray:
        """A frame (or a view template cropped from one) at the working scale (area averaging)."""
        if self.native:
            return img
        size = (max(1, round(img.shape[1] / self.sx)), max(1, round(img.shape[0] / self.sy)))
        return cv2.resize(img, size, interpolation=cv2.INTER_AREA)

    def camera(self, cam: Camera) -> Camera:
        """The calibrated camera as seen in working pixels (K scaled about the pixel centres)."""
        if self.native:
            return cam
        A = np.array([[1 / self.sx, 0, 0.5 / self.sx - 0.5], [0, 1 / self.sy, 0.5 / self.sy - 0.5], [0, 0, 1]])
        return Camera(A @ cam.K, cam.R, cam.t, self.width, self.height)

    def point_to_native(self, xy: np.ndarray) -> np.ndarray:
        """(..., 2) working-pixel points -> native pixels (NaN stays NaN)."""
        if self.native:
            return xy
        return (np.asarray(xy, dtype=float) + 0.5) * np.array([self.sx, self.sy]) - 0.5

    def row_to_native(self, row: ObjectRow) -> ObjectRow:
        if self.native:
            return row
        x, y = self.point_to_native(np.array([row.x, row.y]))
        return replace(row, x=float(x), y=float(y), w=row.w * self.sx, h=row.h * self.sy)


def open_camera_videos(pkg: SequencePackage) -> dict[str, VideoSource]:
    """Open every camera's video and check it against sequence.json; errors name the camera.

    Raises :class:`FormatError` for a camera listed without its video, a video
    that is missing or unreadable, or one whose resolution or frame count
    differs from what sequence.json says.
    """
    meta_file = str(pkg.root / "sequence.json")
    if not pkg.meta.cameras:
        raise FormatError(meta_file, "cameras", "the package lists no cameras, so there is no video to detect from")
    sources: dict[str, VideoSource] = {}
    try:
        for cam in pkg.meta.cameras:
            field = f"cameras[{cam.id}].video"
            if cam.video is None:
                raise FormatError(meta_file, field, f"camera {cam.id!r} is listed without its video")
            path = pkg.root / cam.video
            if not path.exists():
                raise FormatError(meta_file, field, f"video {cam.video!r} of camera {cam.id!r} not found in the package")
            try:
                src = open_video(path, name=f"camera {cam.id!r} video {cam.video!r}")
            except VideoError as e:
                raise FormatError(str(path), field, f"unreadable video of camera {cam.id!r}: {e}") from None
            sources[cam.id] = src
            if (src.width, src.height) != (cam.width, cam.height):
                raise FormatError(str(path), field, f"camera {cam.id!r}: the video is {src.width}x{src.height}, "
                                                    f"sequence.json says {cam.width}x{cam.height}")
            if src.frame_count != pkg.meta.frame_count:
                raise FormatError(str(path), field, f"camera {cam.id!r}: the video has {src.frame_count} frames, "
                                                    f"sequence.json says frame_count {pkg.meta.frame_count}")
    except BaseException:
        for s in sources.values():
            s.close()
        raise
    return sources


def _read_frame(src: VideoSource, cam_id: str, f: int) -> np.ndarray:
    try:
        return src.read(f)
    except VideoError as e:
        raise FormatError(str(src.path), f"cameras[{cam_id}].video", f"camera {cam_id!r}: {e}") from None


def detect_tabletop(pkg: SequencePackage, sources: dict[str, VideoSource], *, config: Optional[HandTrackerConfig] = None,
                    progress: Optional[Callable[[int], None]] = None, fuse_views: bool = True,
                    work_width: Optional[int] = WORK_WIDTH, object_width: Optional[int] = OBJECT_WIDTH) -> tuple[HandTable, Optional[ObjectTable]]:
    """Hand tracks per camera and, when the package has templates and no objects.csv, SIFT objects.

    With calibrated views (and ``fuse_views``) the cameras' hand tracks are corrected by each other
    (:func:`core.vision.hand_views.fuse_hand_views`): on the frames where three or more views agree on
    one 3D hand point, every view gets that point's projection.

    The hand is tracked at ``work_width`` when a video is more than a quarter wider, the objects
    are recognised at up to ``object_width`` (frames, view templates and calibration scaled alike,
    :class:`WorkingScale`); the hand points and object boxes returned are in the video's own
    pixels.  None: at the video's own size.
    """
    T = pkg.meta.frame_count
    scales = {cam.id: WorkingScale.for_size(cam.width, cam.height, work_width) for cam in pkg.meta.cameras}
    object_scales = {cam.id: WorkingScale.for_size(cam.width, cam.height, object_width) for cam in pkg.meta.cameras}
    recognizers = {}
    if pkg.objects is None:
        # per camera: its view templates templates/<camera>/<type>.png, else the generic templates/<type>.png
        tdir = pkg.root / TEMPLATES_DIR
        for cam in pkg.meta.cameras:
            try:
                templates, view_types = templates_for_camera(tdir, cam.id)
            except ValueError as e:
                raise FormatError(str(tdir), None, str(e)) from None
            if not templates:
                raise FormatError(str(pkg.root / "sequence.json"), "objects",
                                  f"a tabletop package with video needs objects.csv or object templates {TEMPLATES_DIR}/<type>.png"
                                  f" (or {TEMPLATES_DIR}/<camera>/<type>.png); camera {cam.id!r} has none")
            # view templates are crops of this camera's frames: they shrink with them (generic ones are searched at several sizes)
            templates = {t: object_scales[cam.id].frame(img) if t in view_types else img for t, img in templates.items()}
            try:
                recognizers[cam.id] = camera_recognizer(templates, view_types, load_templates(tdir), object_scales[cam.id].width)
            except ValueError as e:
                raise FormatError(str(tdir / cam.id if view_types else tdir), None, str(e)) from None
    hand_xy: dict[str, np.ndarray] = {}
    rows = []
    for cam in pkg.meta.cameras:
        src = sources[cam.id]
        ws, obj_ws = scales[cam.id], object_scales[cam.id]
        # the static scene behind the hand, learnt from frames spread over the whole video
        scene = median_scene([ws.frame(_read_frame(src, cam.id, f)) for f in scene_sample_frames(T)], AdaptiveSkinModel()) if T > 0 else None
        tracker = HandTracker(ws.width, ws.height, config, scene=scene)
        # SIFT on the static scene every OBJECT_SIFT_EVERY frames; presence in between by patch comparison
        presence = ObjectPresenceTracker(cam.id, recognizers[cam.id], sift_every=OBJECT_SIFT_EVERY) if recognizers else None
        xy = np.full((T, 2), np.nan)
        for f in range(T):
            native = _read_frame(src, cam.id, f)
            frame = ws.frame(native)
            obs = tracker.step(frame)
            if obs.xy is not None:
                xy[f] = obs.xy
            if presence is not None:
                mask = tracker.hand_mask()
                if mask is not None and obj_ws != ws:
                    mask = cv2.resize(mask, (obj_ws.width, obj_ws.height), interpolation=cv2.INTER_NEAREST)
                presence.step(frame if obj_ws == ws else obj_ws.frame(native), mask)
            if progress is not None:
                progress(1)
        tracker.finish()
        for f, p in tracker.pop_revisions().items():
            if 0 <= f < T and not np.isfinite(xy[f, 0]):
                xy[f] = p  # found by the backward pass through the frames searched before an acquisition
        joint = tracker.smoothed_track(T)  # offline: the hand chosen jointly over the whole video
        hand_xy[cam.id] = np.where(np.isfinite(joint), joint, xy)
        if presence is not None:
            rows.extend(presence.rows())
    calibrated = len(pkg.meta.cameras) >= 2 and all(c.R is not None and c.t is not None for c in pkg.meta.cameras)
    native_cameras = {c.id: Camera.from_spec(c) for c in pkg.meta.cameras} if calibrated else None
    if fuse_views and native_cameras is not None:
        hand_xy, _ = fuse_hand_views(hand_xy, {cid: scales[cid].camera(c) for cid, c in native_cameras.items()})
    objects = None
    if recognizers:
        # calibrated views: objects found in several views fill the views where they are hidden or missed; an object
        # put down elsewhere keeps its id; one that vanished in place while another was held was hidden, not taken
        cameras = None if native_cameras is None else {cid: object_scales[cid].camera(c) for cid, c in native_cameras.items()}
        objects = ObjectTable.from_rows([object_scales[r.camera].row_to_native(r) for r in scene_objects(rows, cameras)])
    return HandTable({cid: scales[cid].point_to_native(xy) for cid, xy in hand_xy.items()}), objects


def detect_workcell(pkg: SequencePackage, sources: dict[str, VideoSource], *,
                    progress: Optional[Callable[[int], None]] = None) -> LimbTable:
    """The hand-forearm pose per frame from all calibrated views (Hahn et al. 2)."""
    from .limb3d import track_limb

    cams = []
    for spec in pkg.meta.cameras:
        if spec.R is None or spec.t is None:
            raise FormatError(str(pkg.root / "sequence.json"), f"cameras[{spec.id}].R",
                              f"camera {spec.id!r} has no extrinsics R, t: 3D pose fitting needs calibrated views")
        cams.append(Camera.from_spec(spec))
    if len(cams) < 2:
        raise FormatError(str(pkg.root / "sequence.json"), "cameras", "3D pose fitting needs at least two calibrated cameras")
    ids = [c.id for c in pkg.meta.cameras]

    def frames(f: int) -> list[np.ndarray]:
        return [_read_frame(sources[i], i, f) for i in ids]

    sites = np.array(list(pkg.meta.sites.values()), dtype=float) if pkg.meta.sites else None
    try:
        joints = track_limb(frames, cams, pkg.meta.frame_count, sites=sites, progress=progress)
    except ValueError as e:
        raise FormatError(str(pkg.root), "video", f"3D limb tracking could not start: {e}") from None
    return LimbTable(joints)


def detect_observations(pkg: SequencePackage, *, fuse_views: bool = True, work_width: Optional[int] = WORK_WIDTH,
                        object_width: Optional[int] = OBJECT_WIDTH) -> SequencePackage:
    """The package with hand/objects (tabletop) or limb (workcell) detected from its videos.

    The returned package shares ``root`` with the input (the videos stay
    where they are); its ``meta`` names the observation files so that
    :func:`core.formats.write_package` can write them.  ``fuse_views=False``:
    each camera's hand track as its tracker reported it; ``work_width``, ``object_width``: the widths
    a larger tabletop video's hand and objects are processed at (None: its own; see :func:`detect_tabletop`).
    """
    sources = open_camera_videos(pkg)
    try:
        meta = pkg.meta.model_copy(deep=True)
        if pkg.scenario == "tabletop":
            hand, objects = detect_tabletop(pkg, sources, fuse_views=fuse_views, work_width=work_width, object_width=object_width)
            meta.hand = meta.hand or "hand2d.csv"
            if objects is not None:
                meta.objects = meta.objects or "objects.csv"
            return replace(pkg, meta=meta, hand=hand, objects=objects if objects is not None else pkg.objects)
        limb = detect_workcell(pkg, sources)
        meta.limb = meta.limb or "limb3d.csv"
        return replace(pkg, meta=meta, limb=limb)
    finally:
        for s in sources.values():
            s.close()


def detect_package(package_path: Path, out_dir: Path, *, fuse_views: bool = True) -> Path:
    """Detect a package's observations and write a copy of it under ``out_dir/<sequence-id>/``.

    The copy holds the package's files (videos, templates, annotations) plus
    the detected ``hand2d.csv``/``objects.csv`` or ``limb3d.csv`` and a
    ``sequence.json`` naming them.  Returns the copy's directory.
    """
    package_path, out_dir = Path(package_path), Path(out_dir)
    workdir = Path(tempfile.mkdtemp(prefix="actrec-detect-"))
    try:
        pkg = open_package(package_path, workdir)
        target = out_dir / pkg.id
        if target.resolve() == pkg.root.resolve():
            raise FormatError(str(out_dir), None, "the output would overwrite the input package; choose another --out")
        if target.exists() and any(target.iterdir()):
            raise FormatError(str(target), None, "already exists and is not empty")
        detected = detect_observations(pkg, fuse_views=fuse_views)
        tmp = out_dir / f".{pkg.id}.part"
        if tmp.exists():
            shutil.rmtree(tmp)
        shutil.copytree(pkg.root, tmp)
        write_package(tmp, detected.meta, objects=detected.objects, hand=detected.hand, limb=detected.limb)
        if target.exists():
            target.rmdir()
        tmp.rename(target)
        return target
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
