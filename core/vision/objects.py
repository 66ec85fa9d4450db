"""Object recognition on the static scene with SIFT (Li et al. II-A, Lowe [5]).

Every object type has a template image (``templates/<type>.png`` in a
package).  Per frame:

1. **Discovery** (:class:`SiftObjectRecognizer`): SIFT keypoints of the frame
   are matched to each template's (Lowe's ratio test); a RANSAC similarity
   transform (rotation, uniform scale, translation) maps the template into
   the frame; its inliers give one instance, and the search repeats on the
   remaining matches for further instances of the same type.  The instance's
   position is the mapped template centre, its size the mapped template's
   bounding box.
2. **Presence** (:class:`ObjectPresenceTracker`): an object counts as on the
   table once it has been found at the same place on ``confirm_frames``
   frames (a held, moving object is not part of the static scene).  From then
   on each frame verifies it cheaply by normalised cross-correlation of the
   frame patch with the object's reference patch, on the pixels the hand
   does not cover; while the hand covers most of it the object keeps its
   state.  A failed verification is a disappearance (the object was taken).
   A newly confirmed object is dated back to the first of the recent frames
   in which its patch already matched, so a put-down is reported at the
   frame the object arrived, not when SIFT first saw it clearly.

Output rows follow ``objects.csv`` (formats.md §1): ``x, y`` centre and
``w, h`` size in pixels; an object absent from a frame has no row.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import cv2
import numpy as np

from ..formats import ObjectRow


@dataclass
class ObjectTemplate:
    """A template image of an object type with its SIFT features."""

    type: str
    image: np.ndarray  # grey uint8
    keypoints: np.ndarray  # (n, 2) float32 template pixel coordinates
    descriptors: np.ndarray  # (n, 128) float32

    @property
    def size(self) -> tuple[int, int]:
        return self.image.shape[1], self.image.shape[0]


@dataclass
class ObjectDetection2D:
    """One instance of a type found in one frame: centre, size (px), the template->frame similarity."""

    type: str
    x: float
    y: float
    w: float
    h: float
    inliers: int
    transform: np.ndarray  # 2x3

    @property
    def centre(self) -> np.ndarray:
        return np.array([self.x, self.y])


def _grey(img: np.ndarray) -> np.ndarray:
    if img.ndim == 2:
        return img
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


def load_templates(folder: Path, upscale_to: int = 0) -> dict[str, np.ndarray]:
    """``<folder>/<type>.png`` (also .jpg) -> {type: image}; raises ValueError naming an unreadable file."""
    out: dict[str, np.ndarray] = {}
    if not folder.is_dir():
        return out
    for p in sorted(folder.iterdir()):
        if p.suffix.lower() not in (".png", ".jpg", ".jpeg"):
            continue
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise ValueError(f"{p}: cannot read the template image")
        if img.ndim == 3 and img.shape[2] == 4:
            # transparent pixels are not part of the object: put them on neutral grey
            alpha = img[:, :, 3:4].astype(np.float32) / 255.0
            img = (img[:, :, :3].astype(np.float32) * alpha + 128.0 * (1 - alpha)).astype(np.uint8)
        out[p.stem] = img
    return out


class SiftObjectRecognizer:
    """SIFT matching of object templates in a frame (Li et al. II-A; Lowe 2004).

    Parameters:
        templates: {type: BGR or grey image}.
        ratio: Lowe's ratio test threshold.
        min_inliers: RANSAC inliers needed to accept an instance.
        ransac_px: RANSAC reprojection threshold in frame pixels.
        max_instances: instances of one type searched per frame.
        scale_range: accepted template->frame scales.
    """

    def __init__(self, templates: dict[str, np.ndarray], ratio: float = 0.8, min_inliers: int = 5,
                 ransac_px: float = 3.0, max_instances: int = 3, scale_range: tuple[float, float] = (0.05, 20.0),
                 contrast_threshold: float = 0.02):
        if not templates:
            raise ValueError("SIFT object recognition needs at least one template")
        self.sift = cv2.SIFT_create(contrastThreshold=contrast_threshold)
        self.matcher = cv2.BFMatcher(cv2.NORM_L2)
        self.ratio, self.min_inliers, self.ransac_px = ratio, min_inliers, ransac_px
        self.max_instances, self.scale_range = max_instances, scale_range
        self.templates: list[ObjectTemplate] = []
        for typ, img in templates.items():
            g = _grey(img)
            kps, desc = self.sift.detectAndCompute(g, None)
            if desc is None or len(kps) < self.min_inliers:
                raise ValueError(f"template {typ!r} has too little texture for SIFT ({0 if desc is None else len(kps)} keypoints)")
            self.templates.append(ObjectTemplate(typ, g, np.array([k.pt for k in kps], np.float32), desc.astype(np.float32)))

    def detect(self, frame: np.ndarray) -> list[ObjectDetection2D]:
        """All template instances in one frame (BGR or grey)."""
        g = _grey(frame)
        kps, desc = self.sift.detectAndCompute(g, None)
        if desc is None or len(kps) < 2:
            return []
        frame_pts = np.array([k.pt for k in kps], np.float32)
        out: list[ObjectDetection2D] = []
        for tpl in self.templates:
            out.extend(self._instances(tpl, frame_pts, desc))
        return out

    def _instances(self, tpl: ObjectTemplate, frame_pts: np.ndarray, frame_desc: np.ndarray) -> list[ObjectDetection2D]:
        pairs = self.matcher.knnMatch(tpl.descriptors, frame_desc, k=2)
        good = [(m[0].queryIdx, m[0].trainIdx) for m in pairs if len(m) == 2 and m[0].distance < self.ratio * m[1].distance]
        if len(good) < self.min_inliers:
            return []
        src = tpl.keypoints[[q for q, _ in good]]
        dst = frame_pts[[t for _, t in good]]
        found: list[ObjectDetection2D] = []
        remaining = np.ones(len(good), bool)
        tw, th = tpl.size
        corners = np.array([[0, 0], [tw, 0], [tw, th], [0, th]], np.float32)
        for _ in range(self.max_instances):
            idx = np.nonzero(remaining)[0]
            if len(idx) < self.min_inliers:
                break
            M, inl = cv2.estimateAffinePartial2D(src[idx], dst[idx], method=cv2.RANSAC, ransacReprojThreshold=self.ransac_px,
                                                 maxIters=500, confidence=0.995)
            if M is None or inl is None:
                break
            inl = inl.ravel().astype(bool)
            n_in = int(inl.sum())
            if n_in < self.min_inliers:
                break
            remaining[idx[inl]] = False
            scale = math.hypot(M[0, 0], M[1, 0])
            if not self.scale_range[0] <= scale <= self.scale_range[1]:
                continue
            # a frame keypoint may be matched by several template points: count distinct ones
            if len(np.unique(dst[idx[inl]], axis=0)) < self.min_inliers:
                continue
            mapped = corners @ M[:, :2].T + M[:, 2]
            lo, hi = mapped.min(axis=0), mapped.max(axis=0)
            c = np.array([tw / 2.0, th / 2.0]) @ M[:, :2].T + M[:, 2]
            found.append(ObjectDetection2D(tpl.type, float(c[0]), float(c[1]), float(hi[0] - lo[0]), float(hi[1] - lo[1]), n_in, M))
        return found


@dataclass
class _Instance:
    """One object on the table as seen by one camera."""

    id: str
    type: str
    xywh: np.ndarray  # rest pose
    patch: np.ndarray  # grey reference patch at the rest pose (float32)
    valid: np.ndarray  # bool, reference pixels that were not covered by the hand
    present: bool = True


@dataclass
class _Pending:
    det: ObjectDetection2D
    first_frame: int
    hits: int = 1


def _box_slices(xywh: np.ndarray, shape: tuple[int, int]) -> Optional[tuple[slice, slice]]:
    x, y, w, h = xywh
    x0, x1 = int(round(x - w / 2)), int(round(x + w / 2))
    y0, y1 = int(round(y - h / 2)), int(round(y + h / 2))
    x0, y0 = max(x0, 0), max(y0, 0)
    x1, y1 = min(x1, shape[1]), min(y1, shape[0])
    if x1 - x0 < 3 or y1 - y0 < 3:
        return None
    return slice(y0, y1), slice(x0, x1)


def masked_ncc(a: np.ndarray, b: np.ndarray, valid: np.ndarray) -> float:
    """Normalised cross-correlation of two equally sized patches over the ``valid`` pixels."""
    if valid.sum() < 9:
        return math.nan
    x = a[valid].astype(np.float64)
    y = b[valid].astype(np.float64)
    x -= x.mean()
    y -= y.mean()
    den = math.sqrt(float(x @ x) * float(y @ y))
    if den < 1e-6:
        return 1.0 if float(np.abs(a[valid] - b[valid]).mean()) < 4.0 else 0.0
    return float(x @ y) / den


class ObjectPresenceTracker:
    """Which objects stand on the table in one camera, frame by frame (see module docstring).

    Feed frames with :meth:`step` (BGR frame, the hand's skin mask or None);
    :meth:`rows` gives the ``objects.csv`` rows of this camera.
    """

    def __init__(self, camera: str, recognizer: SiftObjectRecognizer, *, confirm_frames: int = 2, still_px: float = 2.0,
                 match_ncc: float = 0.6, max_cover: float = 0.6, backdate_frames: int = 12, sift_every: int = 1):
        self.camera = camera
        self.recognizer = recognizer
        self.confirm_frames = confirm_frames
        self.still_px = still_px
        self.match_ncc = match_ncc
        self.max_cover = max_cover
        self.backdate_frames = backdate_frames
        self.sift_every = max(1, int(sift_every))
        self.instances: list[_Instance] = []
        self.pending: list[_Pending] = []
        self.history: deque = deque(maxlen=backdate_frames)  # (frame, grey, cover mask)
        self.present: dict[int, dict[str, np.ndarray]] = {}  # frame -> {id: xywh}
        self.frame = -1
        self._counts: dict[str, int] = {}

    def _new_id(self, typ: str) -> str:
        self._counts[typ] = self._counts.get(typ, 0) + 1
        return f"{typ}-{self._counts[typ]}"

    def _verify(self, inst: _Instance, grey: np.ndarray, cover: Optional[np.ndarray]) -> Optional[bool]:
        """True: the object is still there; False: it is gone; None: covered by the hand, undecided."""
        sl = _box_slices(inst.xywh, grey.shape)
        if sl is None:
            return False
        patch = grey[sl].astype(np.float32)
        if patch.shape != inst.patch.shape:
            return False
        seen = np.ones(patch.shape, bool) if cover is None else cover[sl] == 0
        valid = seen & inst.valid
        if valid.mean() < 1.0 - self.max_cover:
            return None
        ncc = masked_ncc(patch, inst.patch, valid)
        if math.isnan(ncc):
            return None
        if ncc >= self.match_ncc and seen.all() and ncc < 0.98:
            # refresh the reference where it is fully visible: follows slow lighting drift
            inst.patch = 0.8 * inst.patch + 0.2 * patch
            inst.valid = inst.valid | seen
        return ncc >= self.match_ncc

    def step(self, frame_bgr: np.ndarray, hand_mask: Optional[np.ndarray] = None) -> dict[str, np.ndarray]:
        """Process the next frame; returns {object id: xywh} of the objects present in it."""
        self.frame += 1
        f = self.frame
        grey = _grey(frame_bgr)
        cover = None
        if hand_mask is not None:
            cover = cv2.dilate(hand_mask, cv2.getStructuringElement(cv2.MORPH_RECT, (5, 5)))
        self.present[f] = {}
        for inst in self.instances:
            if not inst.present:
                continue
            ok = self._verify(inst, grey, cover)
            if ok is False:
                inst.present = False
            else:
                self.present[f][inst.id] = inst.xywh.copy()
        if f % self.sift_every == 0:
            self._discover(frame_bgr, grey, cover)
        self.history.append((f, grey, cover))
        return self.present[f]

    def _explained(self, det: ObjectDetection2D) -> Optional[_Instance]:
        for inst in self.instances:
            if inst.present and inst.type == det.type:
                if np.linalg.norm(inst.xywh[:2] - det.centre) <= max(3.0, 0.35 * min(inst.xywh[2], inst.xywh[3])):
                    return inst
        return None

    def _discover(self, frame_bgr: np.ndarray, grey: np.ndarray, cover: Optional[np.ndarray]) -> None:
        f = self.frame
        dets = self.recognizer.detect(frame_bgr)
        pending: list[_Pending] = []
        for det in dets:
            inst = self._explained(det)
            if inst is not None:
                continue
            prev = None
            for p in self.pending:
                if p.det.type == det.type and np.linalg.norm(p.det.centre - det.centre) <= self.still_px:
                    prev = p
                    break
            if prev is None:
                pending.append(_Pending(det, f))
                continue
            hits = prev.hits + 1
            if hits >= self.confirm_frames:
                self._confirm(prev.det, det, grey, cover)
            else:
                pending.append(_Pending(det, prev.first_frame, hits))
        self.pending = pending

    def _confirm(self, first: ObjectDetection2D, det: ObjectDetection2D, grey: np.ndarray, cover: Optional[np.ndarray]) -> None:
        xywh = np.array([(first.x + det.x) / 2, (first.y + det.y) / 2, (first.w + det.w) / 2, (first.h + det.h) / 2])
        sl = _box_slices(xywh, grey.shape)
        if sl is None:
            return
        # an absent instance of the same type comes back under its old id (the object was put down)
        inst = next((i for i in self.instances if not i.present and i.type == det.type), None)
        valid = np.ones(grey[sl].shape, bool) if cover is None else cover[sl] == 0
        if inst is None:
            inst = _Instance(self._new_id(det.type), det.type, xywh, grey[sl].astype(np.float32), valid)
            self.instances.append(inst)
        else:
            inst.xywh, inst.patch, inst.valid, inst.present = xywh, grey[sl].astype(np.float32), valid, True
        self.present[self.frame][inst.id] = xywh.copy()
        # date the arrival back to the first recent frame whose patch already matched
        for f, g, c in reversed(self.history):
            if self._verify(inst, g, c) is False:
                break
            self.present[f][inst.id] = xywh.copy()

    def rows(self) -> list[ObjectRow]:
        out = []
        types = {i.id: i.type for i in self.instances}
        for f in sorted(self.present):
            for oid, (x, y, w, h) in sorted(self.present[f].items()):
                out.append(ObjectRow(f, self.camera, oid, types[oid], float(x), float(y), float(w), float(h)))
        return out
