"""Object recognition on the static scene with SIFT (Li et al. II-A, Lowe [5]), NCC and the calibrated views.

Every object type has a template image: per camera a view template
``templates/<camera>/<type>.png`` (the object cropped once from a frame of
that camera), else the generic ``templates/<type>.png`` (:func:`templates_for_camera`).
Per camera:

1. **Discovery** (:class:`SiftObjectRecognizer`, every ``sift_every`` frames):
   SIFT keypoints of the upsampled frame are matched to each template's
   (Lowe's ratio test); a RANSAC similarity (rotation, uniform scale,
   translation) maps the template into the frame; its inliers give one
   instance.  A view template's instance is placed by the NCC peak near it;
   view templates too small for SIFT keypoints are found by an NCC search
   over the frame at a few scales (with a mean-colour check); the generic
   template of a type with a view template is searched by SIFT as well.
2. **Presence** (:class:`ObjectPresenceTracker`): an object counts as on the
   table once it has been found at the same place on ``confirm_frames``
   discovery frames (a held, moving object is not part of the static scene).
   From then on each frame verifies it by normalised cross-correlation of the
   frame patch with the object's rest patch, on the pixels the hand does not
   cover; while the hand covers most of it the object keeps its state.  A
   failed verification is a disappearance (the object was taken).  A taken
   object is searched for by its own look at rest as well; an arrival is
   dated back through the recent frames whose patch is the resting object's
   (NCC at the level measured at rest), so a put-down is reported at the
   release, not when the held object first nears its place.

Then, over all calibrated cameras (:func:`fuse_camera_views`): each view's
rest placements are lifted onto the table top (z = 0) as upright cylinders;
placements of one type that agree on the table are one object, fitted to all
its boxes; single-view look-alikes of the wrong size or off the region where
the objects stand are dropped; the views vote on when an object stands; and
an object is added, as its projected box, to the views where it is hidden or
was missed.  Last (:func:`scene_objects`): one id per physical object, and an
object that vanished and came back in place while another one was held was
hidden, not taken (one operative hand, :func:`occlusions_while_holding`).

Output rows follow ``objects.csv`` (formats.md §1): ``x, y`` centre and
``w, h`` size in pixels; an object absent from a frame has no row.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterable, Optional

import cv2
import numpy as np

from ..formats import ObjectRow
from . import REFERENCE_WIDTH


@dataclass
class ObjectTemplate:
    """A template image of an object type with its SIFT features at several expected image sizes.

    ``image``/``mask``: the template cropped to the object (BGR, uint8 mask of
    the object's pixels).  ``keypoints`` are in the crop's pixel coordinates,
    pooled over the rescaled copies (each copy's keypoints mapped back), so one
    similarity transform maps the crop into the frame whatever copy matched.
    """

    type: str
    image: np.ndarray
    mask: np.ndarray
    keypoints: np.ndarray  # (n, 2) float32 crop pixel coordinates
    descriptors: np.ndarray  # (n, 128) float32
    view: bool = False  # cropped from a frame of this camera: already at the object's size in the frame
    scaled: tuple = ()  # view templates: (scale, BGR copy resized by scale) for the NCC search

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
    transform: np.ndarray  # 2x3, crop pixels -> frame pixels
    score: float = 0.0  # NCC of the warped template with the frame
    # "sift": found by SIFT (then placed by NCC with a view template); "sift-generic": found by SIFT with the generic
    # template of a type that has a view template, placed by the similarity; "ncc": found by the NCC search
    source: str = "sift"
    alternative: bool = False  # a weaker NCC-only candidate of a type that has a better one in this frame

    @property
    def centre(self) -> np.ndarray:
        return np.array([self.x, self.y])


def _grey(img: np.ndarray) -> np.ndarray:
    if img.ndim == 2:
        return img
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


def _bgr(img: np.ndarray) -> np.ndarray:
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    return img


TEMPLATE_SUFFIXES = (".png", ".jpg", ".jpeg")


def load_templates(folder: Path, upscale_to: int = 0) -> dict[str, np.ndarray]:
    """``<folder>/<type>.png`` (also .jpg) -> {type: image}; raises ValueError naming an unreadable file.

    Sub-folders (the view templates ``<folder>/<camera>/``) are not read here: see :func:`templates_for_camera`.
    """
    out: dict[str, np.ndarray] = {}
    if not folder.is_dir():
        return out
    for p in sorted(folder.iterdir()):
        if not p.is_file() or p.suffix.lower() not in TEMPLATE_SUFFIXES:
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


def templates_for_camera(folder: Path, camera: str) -> tuple[dict[str, np.ndarray], set[str]]:
    """The templates to look for in camera ``camera``'s video: ``({type: image}, view types)``.

    ``<folder>/<camera>/<type>.png`` (view templates: each object cropped
    once from a frame of that camera) are preferred; a type without one there
    falls back to the generic ``<folder>/<type>.png``.  The view types are
    those with a view template.  Raises ValueError naming a file
    that cannot be read.
    """
    folder = Path(folder)
    generic = load_templates(folder)
    own = load_templates(folder / camera) if (folder / camera).is_dir() else {}
    return {**generic, **own}, set(own)


def camera_recognizer(templates: dict[str, np.ndarray], view_types: Iterable[str] = (),
                      generic: Optional[dict[str, np.ndarray]] = None, image_width: int = REFERENCE_WIDTH) -> "SiftObjectRecognizer":
    """The recogniser for one camera: a 320-px-wide frame upsampled 3x when it has view templates (12-40 px crops),
    else 2x, a wider frame (``image_width``) proportionally less (never below 1x), its NCC comparisons at
    the detail of a 320-px-wide frame;
    ``generic``: the generic templates, searched by SIFT as well for the types that have a view template."""
    view_types = set(view_types)
    k = image_width / float(REFERENCE_WIDTH)
    upsample = max(1.0, (3.0 if view_types else 2.0) / k)
    # the NCC thresholds are set at 320 px: a wider frame's NCC sees the detail of a 320-px one
    # (the Gaussian that takes scale 1 to scale k, for pixels already blurred by about half a pixel)
    ncc_sigma = 0.5 * math.sqrt(k * k - 1.0) if k > 1.0 else 0.0
    return SiftObjectRecognizer(templates, view_types=view_types, upsample=upsample, sift_fallbacks=generic, ncc_sigma=ncc_sigma)


def object_region(template: np.ndarray, tolerance: float = 6.0) -> tuple[np.ndarray, np.ndarray]:
    """Crop a template to its object: (BGR crop, uint8 mask of the object's pixels).

    A template whose border is one uniform colour (a photo on a plain ground,
    or the neutral grey a transparent PNG is put on) has its object where the
    pixels differ from that colour; otherwise the whole image is the object.
    """
    img = _bgr(template)
    border = np.concatenate([img[0], img[-1], img[:, 0], img[:, -1]]).astype(np.float32)
    ground = np.median(border, axis=0)
    if float(np.abs(border - ground).max(axis=1).mean()) > tolerance:
        return img, np.full(img.shape[:2], 255, np.uint8)
    obj = np.abs(img.astype(np.float32) - ground).max(axis=2) > tolerance
    if not obj.any():
        return img, np.zeros(img.shape[:2], np.uint8)
    ys, xs = np.nonzero(obj)
    sl = (slice(ys.min(), ys.max() + 1), slice(xs.min(), xs.max() + 1))
    return img[sl].copy(), obj[sl].astype(np.uint8) * 255


def _box_overlap(a: "ObjectDetection2D", b: "ObjectDetection2D") -> float:
    """Intersection of two detections' boxes over the smaller box's area."""
    ix = min(a.x + a.w / 2, b.x + b.w / 2) - max(a.x - a.w / 2, b.x - b.w / 2)
    iy = min(a.y + a.h / 2, b.y + b.h / 2) - max(a.y - a.h / 2, b.y - b.h / 2)
    if ix <= 0 or iy <= 0:
        return 0.0
    return ix * iy / max(min(a.w * a.h, b.w * b.h), 1e-9)


class SiftObjectRecognizer:
    """SIFT recognition of object templates on the static scene (Li et al. II-A; Lowe 2004), with NCC placement.

    Objects in a 320x240 view are 14-40 px tall, so both sides are brought to a
    common scale first: the frame is upsampled ``upsample`` times and each
    template is described at the sizes it may have there: a generic template
    (``templates/<type>.png``, any view) at the heights ``object_heights``
    (px in the frame), a view template (``templates/<camera>/<type>.png``,
    cropped from a frame of this camera) at its own size times
    ``view_scales``.  Per type, SIFT matches pass Lowe's ratio test; a RANSAC
    similarity (rotation, uniform scale, translation) maps the template crop
    into the frame; an instance needs ``min_inliers`` distinct frame
    keypoints, a scale within the described sizes, and is verified by the
    normalised cross-correlation of the warped template with the frame
    (colour, over the template's object mask) of at least ``verify_ncc``.

    View templates are small (12-40 px wide): SIFT finds keypoints on the
    larger, textured ones only.  For them the recogniser also searches the
    whole frame by NCC (``cv2.matchTemplate``, colour, mean-removed) at the
    ``view_scales``; a peak of at least ``search_ncc`` whose window has the
    template's mean colour up to a lighting gain (``gain_range``,
    ``colour_tolerance``; NCC removes the means) is a candidate.  A
    SIFT instance of a view template is placed by the NCC peak within
    ``refine_px`` of it.  Candidates of all types then compete for places:
    the strongest first (SIFT-found before NCC-only), an NCC-only candidate
    overlapping an accepted one, or any candidate overlapping one of its own
    type (intersection over the smaller box above ``overlap``), is dropped
    (SIFT may find an object partly hidden behind another), at most ``max_instances`` per type, a second
    instance only with a score of at least ``second_ratio`` times the first's.

    Parameters:
        templates: {type: BGR or grey image}.
        view_types: the types whose template is a view template.
        ratio: Lowe's ratio test threshold.
        ransac_px: RANSAC reprojection threshold in frame pixels.
        contrast_threshold: SIFT's contrast threshold (lower: more keypoints on small, blurred objects).
        ncc_sigma: the NCC comparisons (placement, search, verification) see frame and templates
            blurred by this Gaussian (px); SIFT sees them sharp.  A larger image's detail lowers the
            NCC of a template cropped in another pose (the thresholds are set at 320 px width).
    """

    def __init__(self, templates: dict[str, np.ndarray], ratio: float = 0.85, min_inliers: int = 3,
                 ransac_px: float = 1.5, max_instances: int = 2, upsample: float = 2.0,
                 object_heights: tuple[float, ...] = (14.0, 20.0, 28.0, 40.0, 56.0), verify_ncc: float = 0.45,
                 contrast_threshold: float = 0.01, view_types: Iterable[str] = (),
                 view_scales: tuple[float, ...] = (0.8, 0.85, 0.9, 0.95, 1.0, 1.06, 1.12, 1.18, 1.25),
                 search_ncc: float = 0.5, refine_px: float = 4.0, overlap: float = 0.4, second_ratio: float = 0.9,
                 gain_range: tuple[float, float] = (0.7, 1.4), colour_tolerance: float = 0.15,
                 sift_fallbacks: Optional[dict[str, np.ndarray]] = None, ncc_sigma: float = 0.0):
        if not templates:
            raise ValueError("SIFT object recognition needs at least one template")
        if upsample < 1.0:
            raise ValueError(f"upsample must be at least 1, got {upsample}")
        if ncc_sigma < 0:
            raise ValueError(f"ncc_sigma must be >= 0, got {ncc_sigma}")
        self.ncc_sigma = float(ncc_sigma)
        if not object_heights or min(object_heights) <= 0:
            raise ValueError(f"object_heights must be positive sizes in pixels, got {object_heights}")
        if not view_scales or min(view_scales) <= 0:
            raise ValueError(f"view_scales must be positive factors, got {view_scales}")
        view_types = set(view_types)
        unknown = view_types - set(templates)
        if unknown:
            raise ValueError(f"view_types {sorted(unknown)} have no template")
        self.sift = cv2.SIFT_create(contrastThreshold=contrast_threshold)
        self.matcher = cv2.BFMatcher(cv2.NORM_L2)
        self.ratio, self.min_inliers, self.ransac_px = ratio, min_inliers, ransac_px
        self.max_instances, self.upsample, self.verify_ncc = max_instances, float(upsample), verify_ncc
        self.object_heights = tuple(float(h) for h in object_heights)
        self.view_scales = tuple(sorted(float(v) for v in view_scales))
        self.search_ncc, self.refine_px, self.overlap, self.second_ratio = search_ncc, refine_px, overlap, second_ratio
        self.gain_range, self.colour_tolerance = (float(gain_range[0]), float(gain_range[1])), float(colour_tolerance)
        self.templates: list[ObjectTemplate] = []
        for typ, img in templates.items():
            view = typ in view_types
            if view:  # a crop from a frame of this camera: all of it is the object's box
                crop, mask = _bgr(img), np.full(img.shape[:2], 255, np.uint8)
                if min(crop.shape[:2]) < 4:
                    raise ValueError(f"view template {typ!r} is {crop.shape[1]}x{crop.shape[0]} px: too small to recognise")
                # SIFT is itself scale-invariant: three sizes suffice (matching cost grows with the pooled keypoints)
                heights = tuple(crop.shape[0] * v for v in (self.view_scales[0], 1.0, self.view_scales[-1]))
            else:
                crop, mask = object_region(img)
                heights = self.object_heights
            pts, descs = [], []
            if mask.any():
                for h in heights:
                    s = h * self.upsample / crop.shape[0]
                    size = (max(1, int(round(crop.shape[1] * s))), max(1, int(round(crop.shape[0] * s))))
                    g = cv2.resize(_grey(crop), size, interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_CUBIC)
                    m = cv2.resize(mask, size, interpolation=cv2.INTER_NEAREST)
                    kps, desc = self.sift.detectAndCompute(g, m)
                    if desc is not None and len(kps):
                        pts.append(np.array([k.pt for k in kps], np.float32).reshape(-1, 2) / np.float32(s))
                        descs.append(desc.astype(np.float32))
            n = sum(len(p) for p in pts)
            if n < self.min_inliers and not view:
                raise ValueError(f"template {typ!r} has too little texture for SIFT ({n} keypoints at the object sizes searched)")
            scaled = ()
            if view:
                scaled = tuple((v, cv2.resize(crop, (max(3, int(round(crop.shape[1] * v))), max(3, int(round(crop.shape[0] * v)))),
                                              interpolation=cv2.INTER_AREA if v < 1 else cv2.INTER_LINEAR)) for v in self.view_scales)
            kp = np.concatenate(pts) if pts else np.zeros((0, 2), np.float32)
            de = np.concatenate(descs) if descs else np.zeros((0, 128), np.float32)
            self.templates.append(ObjectTemplate(typ, crop, mask, kp, de, view, scaled))
        # generic templates of types that have a view template: SIFT only (a frontal view at a higher
        # resolution matches an object turned away from its view template's pose)
        self.fallbacks: list[ObjectTemplate] = []
        for typ, img in (sift_fallbacks or {}).items():
            if typ not in view_types:
                continue
            crop, mask = object_region(img)
            pts, descs = [], []
            for h in self.object_heights:
                s = h * self.upsample / crop.shape[0]
                size = (max(1, int(round(crop.shape[1] * s))), max(1, int(round(crop.shape[0] * s))))
                g = cv2.resize(_grey(crop), size, interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_CUBIC)
                kps, desc = self.sift.detectAndCompute(g, cv2.resize(mask, size, interpolation=cv2.INTER_NEAREST))
                if desc is not None and len(kps):
                    pts.append(np.array([k.pt for k in kps], np.float32).reshape(-1, 2) / np.float32(s))
                    descs.append(desc.astype(np.float32))
            if sum(len(p) for p in pts) >= self.min_inliers:
                self.fallbacks.append(ObjectTemplate(typ, crop, mask, np.concatenate(pts), np.concatenate(descs)))

    def detect(self, frame: np.ndarray, ignore: Optional[np.ndarray] = None, alternatives: int = 0) -> list[ObjectDetection2D]:
        """All template instances in one BGR (or grey) frame; ``ignore``: uint8 mask of pixels to leave out (the hand).

        ``alternatives``: also up to this many further NCC-only candidates per
        type (``alternative=True``), for a caller that knows where objects
        already stand (:class:`ObjectPresenceTracker`).
        """
        colour = self._soft(_bgr(frame))  # what the NCC comparisons see
        candidates: list[ObjectDetection2D] = []
        if self.fallbacks or any(len(t.keypoints) >= self.min_inliers for t in self.templates):
            up = self.upsample
            big = cv2.resize(frame, None, fx=up, fy=up, interpolation=cv2.INTER_CUBIC) if up != 1.0 else frame
            mask = None
            if ignore is not None:
                mask = cv2.resize(cv2.bitwise_not(ignore), (big.shape[1], big.shape[0]), interpolation=cv2.INTER_NEAREST)
            kps, desc = self.sift.detectAndCompute(_grey(big), mask)
            if desc is not None and len(kps) >= 2:
                frame_pts = np.array([k.pt for k in kps], np.float32) / np.float32(up)
                for tpl in self.templates:
                    if len(tpl.keypoints) >= self.min_inliers:
                        for det in self._instances(tpl, frame_pts, desc, colour):
                            if tpl.view:
                                det = self._refine(tpl, det, colour)
                            if det is not None:
                                candidates.append(det)
                view_of = {t.type: t for t in self.templates if t.view}
                for tpl in self.fallbacks:
                    for det in self._instances(tpl, frame_pts, desc, colour):
                        # placed by the view template where it matches there, else by the SIFT similarity
                        candidates.append(self._refine(view_of[tpl.type], det, colour) or replace(det, source="sift-generic"))
        for tpl in self.templates:
            if tpl.view:
                candidates.extend(self._search(tpl, colour))
        return self._compete(candidates, alternatives)

    def appearance_template(self, type_: str, patch: np.ndarray) -> ObjectTemplate:
        """A view template of ``type_`` from a patch of this camera's video (an object's own look at rest)."""
        crop = _bgr(patch)
        scaled = tuple((v, cv2.resize(crop, (max(3, int(round(crop.shape[1] * v))), max(3, int(round(crop.shape[0] * v)))),
                                      interpolation=cv2.INTER_AREA if v < 1 else cv2.INTER_LINEAR)) for v in self.view_scales)
        return ObjectTemplate(type_, crop, np.full(crop.shape[:2], 255, np.uint8), np.zeros((0, 2), np.float32),
                              np.zeros((0, 128), np.float32), True, scaled)

    def search(self, tpl: ObjectTemplate, frame: np.ndarray, n: int = 1) -> list[ObjectDetection2D]:
        """The ``n`` best NCC peaks of a view template in a frame (see :meth:`_search`), best first."""
        found = sorted(self._search(tpl, self._soft(_bgr(frame))), key=lambda d: -d.score)
        out: list[ObjectDetection2D] = []
        for d in found:
            if len(out) < n and not any(_box_overlap(d, o) > self.overlap for o in out):
                out.append(d)
        return out

    def _soft(self, img: np.ndarray) -> np.ndarray:
        return cv2.GaussianBlur(img, (0, 0), self.ncc_sigma) if self.ncc_sigma > 0 else img

    def _ncc_map(self, scaled: np.ndarray, frame: np.ndarray) -> np.ndarray:
        """NCC of a template over a frame already passed through :meth:`_soft` (the template is softened here)."""
        return cv2.matchTemplate(frame, self._soft(scaled), cv2.TM_CCOEFF_NORMED)

    def _peak_detection(self, tpl: ObjectTemplate, v: float, scaled: np.ndarray, r: np.ndarray, y: int, x: int,
                        offset: tuple[int, int], source: str, inliers: int = 0) -> ObjectDetection2D:
        """A detection at the NCC map's peak (y, x), placed to a fraction of a pixel by a parabola through its neighbours."""
        def vertex(m1: float, c: float, p1: float) -> float:
            den = m1 - 2 * c + p1
            return float(np.clip(0.5 * (m1 - p1) / den, -0.5, 0.5)) if den < -1e-9 else 0.0

        c = float(r[y, x])
        dx = vertex(r[y, x - 1], c, r[y, x + 1]) if 0 < x < r.shape[1] - 1 else 0.0
        dy = vertex(r[y - 1, x], c, r[y + 1, x]) if 0 < y < r.shape[0] - 1 else 0.0
        sh, sw = scaled.shape[:2]
        cx, cy = offset[0] + x + dx + sw / 2.0, offset[1] + y + dy + sh / 2.0
        th, tw = tpl.image.shape[:2]
        M = np.array([[sw / tw, 0.0, cx - sw / 2.0], [0.0, sh / th, cy - sh / 2.0]])
        return ObjectDetection2D(tpl.type, cx, cy, float(sw), float(sh), inliers, M, c, source)

    def _search(self, tpl: ObjectTemplate, frame: np.ndarray, per_scale: int = 4) -> list[ObjectDetection2D]:
        """NCC peaks of a view template over the whole frame at each of the view scales."""
        out = []
        for v, scaled in tpl.scaled:
            if scaled.shape[0] > frame.shape[0] or scaled.shape[1] > frame.shape[1]:
                continue
            r = self._ncc_map(scaled, frame)
            k = max(3, (min(scaled.shape[:2]) // 2) | 1)
            peaks = (r >= cv2.dilate(r, np.ones((k, k), np.uint8))) & (r >= self.search_ncc)
            ys, xs = np.nonzero(peaks)
            for i in np.argsort(-r[ys, xs])[:per_scale]:
                y, x = int(ys[i]), int(xs[i])
                if self._same_colour(scaled, frame[y:y + scaled.shape[0], x:x + scaled.shape[1]]):
                    out.append(self._peak_detection(tpl, v, scaled, r, y, x, (0, 0), "ncc"))
        return out

    def _same_colour(self, template: np.ndarray, window: np.ndarray) -> bool:
        """Whether a window has the template's mean colour up to a lighting gain (NCC removes the means).

        The per-channel ratios of the means must agree within ``colour_tolerance``
        (relative) and their mean lie within ``gain_range``.
        """
        t = template.reshape(-1, 3).mean(axis=0) + 1.0
        w = window.reshape(-1, 3).mean(axis=0) + 1.0
        ratio = np.log(w / t)
        gain = float(ratio.mean())
        lo, hi = self.gain_range
        return math.log(lo) <= gain <= math.log(hi) and float(np.abs(ratio - gain).max()) <= self.colour_tolerance

    def _refine(self, tpl: ObjectTemplate, det: ObjectDetection2D, frame: np.ndarray) -> Optional[ObjectDetection2D]:
        """Place a SIFT instance of a view template at the best NCC within ``refine_px`` of it, at the view scale nearest its own."""
        scale = det.h / tpl.image.shape[0] if tpl.view else math.hypot(det.transform[0, 0], det.transform[1, 0])
        best = None
        order = np.argsort([abs(math.log(v / scale)) for v, _ in tpl.scaled])[:3]
        for i in order:
            v, scaled = tpl.scaled[i]
            sh, sw = scaled.shape[:2]
            pad = int(math.ceil(self.refine_px)) + 1
            x0, y0 = int(round(det.x - sw / 2.0)) - pad, int(round(det.y - sh / 2.0)) - pad
            x1, y1 = x0 + sw + 2 * pad, y0 + sh + 2 * pad
            if x0 < 0 or y0 < 0 or x1 > frame.shape[1] or y1 > frame.shape[0]:
                continue
            r = self._ncc_map(scaled, frame[y0:y1, x0:x1])
            y, x = np.unravel_index(int(np.argmax(r)), r.shape)
            if best is None or r[y, x] > best.score:
                best = self._peak_detection(tpl, v, scaled, r, int(y), int(x), (x0, y0), "sift", det.inliers)
        if best is None or best.score < self.verify_ncc:
            return None
        return best

    def _compete(self, candidates: list[ObjectDetection2D], alternatives: int = 0) -> list[ObjectDetection2D]:
        """The candidates that win their place (see the class docstring)."""
        accepted: list[ObjectDetection2D] = []
        first_score: dict[str, float] = {}
        count: dict[str, int] = {}
        extra: dict[str, int] = {}
        rank = {"sift": 0, "sift-generic": 1}
        for det in sorted(candidates, key=lambda d: (rank.get(d.source, 2), -d.score)):
            # SIFT's geometry may put an object behind another (boxes overlap); NCC alone may not claim taken pixels
            if any(_box_overlap(det, other) > self.overlap for other in accepted if det.source == "ncc" or other.type == det.type):
                continue
            n = count.get(det.type, 0)
            # NCC alone cannot tell a second instance from a look-alike patch: further instances need SIFT's geometry
            if n >= self.max_instances or (n and (det.source == "ncc" or det.score < self.second_ratio * first_score[det.type])):
                if n and det.source == "ncc" and extra.get(det.type, 0) < alternatives:
                    extra[det.type] = extra.get(det.type, 0) + 1
                    accepted.append(replace(det, alternative=True))
                continue
            accepted.append(det)
            count[det.type] = n + 1
            first_score.setdefault(det.type, det.score)
        return accepted

    def _verify(self, tpl: ObjectTemplate, M: np.ndarray, frame: np.ndarray) -> float:
        """NCC of the template warped by ``M`` with the frame, over the warped object mask (colour)."""
        H, W = frame.shape[:2]
        mapped = np.array([[0, 0], [tpl.size[0], 0], [tpl.size[0], tpl.size[1]], [0, tpl.size[1]]], np.float32) @ M[:, :2].T + M[:, 2]
        x0, y0 = np.maximum(np.floor(mapped.min(axis=0)).astype(int) - 1, 0)
        x1, y1 = np.minimum(np.ceil(mapped.max(axis=0)).astype(int) + 2, [W, H])
        if x1 - x0 < 3 or y1 - y0 < 3:
            return -1.0
        Ms = M.copy()
        Ms[:, 2] -= (x0, y0)
        warped = self._soft(cv2.warpAffine(tpl.image, Ms, (int(x1 - x0), int(y1 - y0)), flags=cv2.INTER_AREA))
        wm = cv2.warpAffine(tpl.mask, Ms, (int(x1 - x0), int(y1 - y0)), flags=cv2.INTER_NEAREST) > 128
        if wm.sum() < 12:
            return -1.0
        a = warped[wm].astype(np.float64).ravel()
        b = frame[y0:y1, x0:x1][wm].astype(np.float64).ravel()
        a -= a.mean()
        b -= b.mean()
        den = math.sqrt(float(a @ a) * float(b @ b))
        return float(a @ b) / den if den > 1e-9 else -1.0

    def _instances(self, tpl: ObjectTemplate, frame_pts: np.ndarray, frame_desc: np.ndarray,
                   frame: np.ndarray) -> list[ObjectDetection2D]:
        pairs = self.matcher.knnMatch(tpl.descriptors, frame_desc, k=2)
        good = [(m[0].queryIdx, m[0].trainIdx) for m in pairs if len(m) == 2 and m[0].distance < self.ratio * m[1].distance]
        if len(good) < self.min_inliers:
            return []
        src = tpl.keypoints[[q for q, _ in good]]
        dst = frame_pts[[t for _, t in good]]
        tw, th = tpl.size
        if tpl.view:
            s_lo, s_hi = 0.85 * self.view_scales[0], 1.15 * self.view_scales[-1]
        else:
            s_lo, s_hi = 0.7 * min(self.object_heights) / th, 1.4 * max(self.object_heights) / th
        corners = np.array([[0, 0], [tw, 0], [tw, th], [0, th]], np.float32)
        found: list[ObjectDetection2D] = []
        remaining = np.ones(len(good), bool)
        for _ in range(self.max_instances + 2):
            idx = np.nonzero(remaining)[0]
            if len(idx) < self.min_inliers or len(found) >= self.max_instances:
                break
            M, inl = cv2.estimateAffinePartial2D(src[idx], dst[idx], method=cv2.RANSAC, ransacReprojThreshold=self.ransac_px,
                                                 maxIters=1000, confidence=0.995)
            if M is None or inl is None:
                break
            inl = inl.ravel().astype(bool)
            remaining[idx[inl]] = False
            n_in = int(inl.sum())
            if n_in < self.min_inliers:
                break
            scale = math.hypot(M[0, 0], M[1, 0])
            # a frame keypoint may be matched by several template points: count distinct ones
            if not s_lo <= scale <= s_hi or len(np.unique(dst[idx[inl]], axis=0)) < self.min_inliers:
                continue
            score = self._verify(tpl, M, frame)
            if score < self.verify_ncc:
                continue
            mapped = corners @ M[:, :2].T + M[:, 2]
            lo, hi = mapped.min(axis=0), mapped.max(axis=0)
            c = np.array([tw / 2.0, th / 2.0]) @ M[:, :2].T + M[:, 2]
            found.append(ObjectDetection2D(tpl.type, float(c[0]), float(c[1]), float(hi[0] - lo[0]), float(hi[1] - lo[1]), n_in, M, score))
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
    colour: Optional[np.ndarray] = None  # BGR patch at rest, searched for when the object is gone (put back elsewhere)


@dataclass
class _Pending:
    det: ObjectDetection2D
    first_frame: int
    hits: int = 1


def _as_detection(inst: "_Instance") -> ObjectDetection2D:
    x, y, w, h = inst.xywh
    return ObjectDetection2D(inst.type, float(x), float(y), float(w), float(h), 0, np.zeros((2, 3)))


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
                 match_ncc: float = 0.6, max_cover: float = 0.6, backdate_frames: int = 12, sift_every: int = 1,
                 still_ncc: float = 0.97, still_margin: float = 0.02, still_drop: float = 0.1):
        if sift_every < 1:
            raise ValueError(f"sift_every must be at least 1, got {sift_every}")
        self.camera = camera
        self.recognizer = recognizer
        self.confirm_frames = confirm_frames
        self.still_px = still_px
        self.match_ncc = match_ncc
        self.max_cover = max_cover
        self.still_ncc, self.still_margin, self.still_drop = still_ncc, still_margin, still_drop
        self.sift_every = int(sift_every)
        # an arrival is dated back through the frames since the last SIFT run as well
        self.backdate_frames = backdate_frames + self.sift_every
        self.instances: list[_Instance] = []
        self.pending: list[_Pending] = []
        self.history: deque = deque(maxlen=self.backdate_frames)  # (frame, grey, cover mask)
        self.present: dict[int, dict[str, np.ndarray]] = {}  # frame -> {id: xywh}
        self.frame = -1
        self._counts: dict[str, int] = {}

    def _new_id(self, typ: str) -> str:
        self._counts[typ] = self._counts.get(typ, 0) + 1
        return f"{typ}-{self._counts[typ]}"

    @staticmethod
    def _patch_at_rest_place(inst: _Instance, grey: np.ndarray, cover: Optional[np.ndarray]) -> Optional[tuple[np.ndarray, np.ndarray]]:
        """The frame's pixels at the object's resting box and which of them the hand leaves free; None off the frame."""
        sl = _box_slices(inst.xywh, grey.shape)
        if sl is None:
            return None
        patch = grey[sl].astype(np.float32)
        if patch.shape != inst.patch.shape:
            return None
        seen = np.ones(patch.shape, bool) if cover is None else cover[sl] == 0
        return patch, seen

    def _verify(self, inst: _Instance, grey: np.ndarray, cover: Optional[np.ndarray]) -> Optional[bool]:
        """True: the object is still there; False: it is gone; None: covered by the hand, undecided."""
        cut = self._patch_at_rest_place(inst, grey, cover)
        if cut is None:
            return False
        patch, seen = cut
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
        dets = self.recognizer.detect(frame_bgr, cover, alternatives=1)
        # a taken object is searched for by its own look at rest as well (it is put back with that look, maybe elsewhere)
        for inst in self.instances:
            if not inst.present and inst.colour is not None and not any(d.type == inst.type and d.source != "ncc" for d in dets):
                dets.extend(self.recognizer.search(self.recognizer.appearance_template(inst.type, inst.colour), frame_bgr))
        standing = [i for i in self.instances if i.present]
        # where a known object stands no other one can; the rest of the frame is searched for the missing ones
        dets = [d for d in dets if not any(i.type != d.type and _box_overlap(d, _as_detection(i)) > self.recognizer.overlap
                                           for i in standing)]
        ncc_best: dict[str, ObjectDetection2D] = {}
        sift_types = {d.type for d in dets if d.source != "ncc"}
        for d in dets:
            if d.source == "ncc" and d.type not in sift_types and not any(i.type == d.type for i in standing) and self._explained(d) is None:
                if d.type not in ncc_best or d.score > ncc_best[d.type].score:
                    ncc_best[d.type] = d
        pending: list[_Pending] = []
        for det in dets:
            inst = self._explained(det)
            if inst is not None:
                continue
            # NCC alone proposes one new instance per type, only while SIFT finds none and none stands on the table
            if det.source == "ncc" and ncc_best.get(det.type) is not det:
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
                self._confirm(prev.det, prev.first_frame, det, frame_bgr, grey, cover)
            else:
                pending.append(_Pending(det, prev.first_frame, hits))
        self.pending = pending

    def _confirm(self, first: ObjectDetection2D, first_frame: int, det: ObjectDetection2D, frame_bgr: np.ndarray,
                 grey: np.ndarray, cover: Optional[np.ndarray]) -> None:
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
        if valid.all() or inst.colour is None:  # keep its look (best with the hand away) for a later search
            inst.colour = _bgr(frame_bgr)[sl].copy()
        self.present[self.frame][inst.id] = xywh.copy()
        # Date the arrival back through the recent frames in which the patch is the resting object's.  A
        # held object about to be released already stands (nearly) there but moves with the hand by a
        # pixel or so: its NCC with the rest patch is 0.65-0.95 where a resting one's is 0.99 (only
        # noise differs).  The criterion is the object's NCC level at rest less ``still_margin``, at the
        # first discovery -- but where the scene around it changed meanwhile (a neighbour taken away, the
        # withdrawing hand) a level that follows the later frames down by at most ``still_drop`` per frame
        # (a release is a jump, a changing scene a drift) -- and never below the lowest level of the frames
        # between the two discoveries (the first may have caught the object still held at its place).
        rest = {f: self._rest_ncc(inst, g, c) for f, g, c in self.history if f < self.frame}  # once per recent frame, in frame order
        first_level = rest.get(first_frame)
        first_level = self.still_ncc if first_level is None else min(self.still_ncc, first_level - self.still_margin)
        between = [v for f, v in rest.items() if f >= first_frame and v is not None]
        floor = min(self.still_ncc, min(between) - self.still_margin) if between else first_level
        later = 1.0
        for f in sorted(rest, reverse=True):
            ncc = rest[f]
            if ncc is None or ncc < max(self.match_ncc, floor, min(first_level, later - self.still_drop)):
                break
            later = ncc
            self.present[f][inst.id] = xywh.copy()

    def _rest_ncc(self, inst: _Instance, grey: np.ndarray, cover: Optional[np.ndarray]) -> Optional[float]:
        """NCC of a frame's patch at the object's resting box with its rest patch, on the pixels the hand
        leaves free; None where the hand covers too much of it or the box leaves the frame."""
        cut = self._patch_at_rest_place(inst, grey, cover)
        if cut is None:
            return None
        patch, seen = cut
        valid = inst.valid & seen
        if valid.mean() < 1.0 - self.max_cover:
            return None
        ncc = masked_ncc(patch, inst.patch, valid)
        return float(ncc) if math.isfinite(ncc) else None

    def rows(self) -> list[ObjectRow]:
        out = []
        types = {i.id: i.type for i in self.instances}
        for f in sorted(self.present):
            for oid, (x, y, w, h) in sorted(self.present[f].items()):
                out.append(ObjectRow(f, self.camera, oid, types[oid], float(x), float(y), float(w), float(h)))
        return out


# ---------------------------------------------------------------------------
# all cameras together: the objects stand on the table top (z = 0)
# ---------------------------------------------------------------------------

_RING = np.stack([np.cos(np.linspace(0, 2 * np.pi, 16, endpoint=False)), np.sin(np.linspace(0, 2 * np.pi, 16, endpoint=False))], 1)


def upright_box(cam, base_xy: np.ndarray, radius: float, height: float) -> np.ndarray:
    """Image box (x, y, w, h) of an upright cylinder of ``radius`` and ``height`` standing at ``base_xy`` on z = 0.

    The box of the projected base and top outlines: the convention of ``objects.csv`` boxes.
    """
    ring = np.c_[base_xy[0] + radius * _RING[:, 0], base_xy[1] + radius * _RING[:, 1]]
    pts = np.concatenate([np.c_[ring, np.zeros(len(ring))], np.c_[ring, np.full(len(ring), height)]])
    uv = cam.project(pts)
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    return np.r_[(lo + hi) / 2, hi - lo]


def _fit_upright(cams: list, boxes: np.ndarray, init: Optional[np.ndarray] = None) -> tuple[np.ndarray, float]:
    """(base x, base y, radius, height) whose boxes best match ``boxes`` (n, 4) in ``cams``; and the RMS residual in px."""
    from scipy.optimize import least_squares

    if init is None:
        cam, (x, y, w, h) = cams[0], boxes[0]
        foot = cam.backproject_to_plane(np.array([x, y + h / 2]))
        depth = float(cam.depth(foot))
        r = max(w * depth / (2 * cam.K[0, 0]), 0.005)
        away = foot[:2] - cam.centre[:2]
        away /= max(float(np.linalg.norm(away)), 1e-9)
        init = np.r_[foot[:2] + r * away, r, max(h * depth / cam.K[1, 1], 0.01)]
    if not np.all(np.isfinite(init)):  # the box's foot is above the horizon: nothing standing on the table
        return np.full(4, np.nan), math.inf

    def residual(p: np.ndarray) -> np.ndarray:
        out = np.concatenate([upright_box(c, p[:2], p[2], p[3]) - b for c, b in zip(cams, boxes)])
        return np.nan_to_num(out, nan=1e3)

    lo, hi = np.array([-np.inf, -np.inf, 0.003, 0.005]), np.array([np.inf, np.inf, 0.5, 1.5])  # radius, height in metres
    init = np.clip(init, lo + [0, 0, 1e-4, 1e-4], hi - [0, 0, 1e-4, 1e-4])
    sol = least_squares(residual, init, bounds=(lo, hi), x_scale=[0.05, 0.05, 0.02, 0.05])
    return sol.x, float(np.sqrt(np.mean(sol.fun ** 2)))


@dataclass
class _Placement:
    """One camera's object instance at one rest pose: its frames and box, and where it stands on the table."""

    camera: str
    id: str
    type: str
    frames: np.ndarray
    xywh: np.ndarray
    upright: np.ndarray = None  # base x, base y, radius, height (metres), from this view's box alone


def _placements(rows: list[ObjectRow]) -> list[_Placement]:
    by_id: dict[tuple[str, str], list[ObjectRow]] = {}
    for r in rows:
        by_id.setdefault((r.camera, r.object), []).append(r)
    out = []
    for (cam, oid), rs in by_id.items():
        rs.sort(key=lambda r: r.frame)
        start = 0
        for k in range(1, len(rs) + 1):
            if k == len(rs) or rs[k].frame != rs[k - 1].frame + 1 or (rs[k].x, rs[k].y, rs[k].w, rs[k].h) != (rs[start].x, rs[start].y, rs[start].w, rs[start].h):
                r0 = rs[start]
                out.append(_Placement(cam, oid, r0.type, np.array([r.frame for r in rs[start:k]]), np.array([r0.x, r0.y, r0.w, r0.h])))
                start = k
    return out


def fuse_camera_views(rows: list[ObjectRow], cameras: dict, *, max_distance_m: float = 0.05, min_overlap: float = 0.5,
                      max_residual_px: float = 3.0, size_tolerance: float = 0.3, region_margin_m: float = 0.3,
                      first_view_arrivals: bool = True, drop_unconfirmed: bool = True) -> list[ObjectRow]:
    """The cameras' objects corrected across the calibrated views (objects stand on the table top, z = 0).

    Each camera's rest placements (an instance at one pose over a run of
    frames) are lifted to the table: the upright cylinder (base position,
    radius, height) whose projected box matches the placement's box (one
    view determines it: the box's foot lies on the table).

    1. Placements of one type from different cameras whose bases lie within
       ``max_distance_m`` and whose frames overlap by ``min_overlap`` of the
       shorter are one object; its cylinder is fitted to all their boxes
       (kept if the RMS box residual is at most ``max_residual_px``).  These
       objects, seen in two or more views, give each type its size.
    2. A placement seen in one view only whose radius or height differs from
       its type's size by more than ``size_tolerance`` (relative), or whose
       base lies more than ``region_margin_m`` outside the rectangle of the
       bases of the objects seen in several views (where the objects stand;
       with at least two such objects), is a look-alike patch (on the wall,
       beyond the table's edge) and is dropped; so is one that two or more
       other views would see (its cylinder projects into them) but where none
       has its type, while an object of the type stands elsewhere, seen by
       several views (``drop_unconfirmed``; p1 water_plant 5, seed 1: a 'cup'
       found in cam1 only, while the cup hides behind the milk carton there).
    3. An object seen in several views stands there on the frames at least
       half of its views have it, and from the first frame a view saw it
       standing there (an arrival is late in a view where something still
       hides the object; ``first_view_arrivals=False``: the vote alone); its
       placements take those frames.
    4. Every object (seen in two or more views, or in one that passed 2.) is
       added to the views that miss it -- hidden behind another
       object there, or not recognised -- as its projected box on the frames
       at least half of its views have it, unless such a view has a placement
       of the type elsewhere at that time that also has the type's size (then
       the views disagree and each keeps its own).  A single-view placement of
       the type at that time with another size is replaced.

    Without two multi-view objects (no region) single-view placements stay as they are.
    ``cameras``: {camera id: :class:`core.geometry.Camera`} with extrinsics.
    """
    places = _placements(rows)
    for p in places:
        p.upright, _ = _fit_upright([cameras[p.camera]], p.xywh[None])
    groups: list[list[_Placement]] = []
    for p in sorted(places, key=lambda p: -len(p.frames)):
        home = None
        for grp in groups:
            if grp[0].type != p.type or any(q.camera == p.camera for q in grp):
                continue
            base = np.median([q.upright[:2] for q in grp], axis=0)
            common = len(np.intersect1d(p.frames, grp[0].frames))
            if np.linalg.norm(p.upright[:2] - base) <= max_distance_m and common >= min_overlap * min(len(p.frames), len(grp[0].frames)):
                home = grp
                break
        if home is None:
            groups.append([p])
        else:
            home.append(p)
    # the objects seen in several views, fitted to all their boxes; their sizes per type
    fitted: dict[int, np.ndarray] = {}
    for k, grp in enumerate(groups):
        if len(grp) >= 2:
            upright, rms = _fit_upright([cameras[q.camera] for q in grp], np.stack([q.xywh for q in grp]),
                                        np.median([q.upright for q in grp], axis=0))
            if rms <= max_residual_px:
                fitted[k] = upright
    sizes: dict[str, np.ndarray] = {}
    for k, upright in fitted.items():
        sizes.setdefault(groups[k][0].type, []).append(upright[2:])
    sizes = {t: np.median(v, axis=0) for t, v in sizes.items()}

    # where objects stand: the rectangle of the bases seen in several views, widened by region_margin_m
    bases = np.array([u[:2] for u in fitted.values()]).reshape(-1, 2)
    region = (bases.min(axis=0) - region_margin_m, bases.max(axis=0) + region_margin_m) if len(bases) >= 2 else None

    def has_size(p: _Placement) -> bool:
        if region is not None and not bool(np.all((p.upright[:2] >= region[0]) & (p.upright[:2] <= region[1]))):
            return False
        ref = sizes.get(p.type)
        return ref is None or bool(np.all(np.abs(p.upright[2:] / ref - 1.0) <= size_tolerance))

    multi = [k for k in fitted if len(groups[k]) >= 2]

    def unconfirmed(p: _Placement) -> bool:
        """A single-view placement while an object of its type stands elsewhere, seen by several views: a look-alike
        when two or more other views would see it (its cylinder projects into them) and none has its type near it."""
        if not drop_unconfirmed:
            return False
        rivals = [k for k in multi if groups[k][0].type == p.type and len(np.intersect1d(groups[k][0].frames, p.frames))
                  and np.linalg.norm(fitted[k][:2] - p.upright[:2]) > max_distance_m]
        if not rivals:
            return False
        blind = 0
        for cid, cam in cameras.items():
            if cid == p.camera:
                continue
            box = upright_box(cam, p.upright[:2], p.upright[2], p.upright[3])
            if not np.all(np.isfinite(box)) or not cam.in_image(box[:2]):
                continue
            near = any(q.camera == cid and q.type == p.type and np.linalg.norm(q.upright[:2] - p.upright[:2]) <= max_distance_m
                       and len(np.intersect1d(q.frames, p.frames)) for q in places)
            blind += not near
        return blind >= 2

    kept = {id(p) for k, grp in enumerate(groups) for p in grp if len(grp) >= 2 or (has_size(p) and not unconfirmed(p))}
    for k, grp in enumerate(groups):
        if len(grp) == 1 and id(grp[0]) in kept and (grp[0].type in sizes or region is not None):
            fitted[k] = grp[0].upright
    added: list[tuple[str, str, np.ndarray, np.ndarray]] = []  # camera, type, frames, box
    for k, upright in fitted.items():
        grp = groups[k]
        typ = grp[0].type
        count: dict[int, int] = {}
        for q in grp:
            for f in q.frames:
                count[int(f)] = count.get(int(f), 0) + 1
        frames = np.array(sorted(f for f, c in count.items() if 2 * c >= len(grp)))
        if first_view_arrivals and len(grp) >= 2 and len(frames):
            # an arrival is late in a view where something still hides the object: the first view that
            # sees it standing there dates it (the frames before the majority that some view saw)
            first = min(int(q.frames.min()) for q in grp)
            frames = np.union1d(frames, [f for f in range(first, int(frames[0])) if f in count])
        members = {q.camera for q in grp}
        if len(grp) >= 2:  # the views vote on when the object stands there (a view that saw it late is corrected)
            for q in grp:
                q.frames = frames
        for cid, cam in cameras.items():
            if cid in members:
                continue
            box = upright_box(cam, upright[:2], upright[2], upright[3])
            if not np.all(np.isfinite(box)) or not cam.in_image(box[:2]):
                continue
            rivals = [p for p in places if p.camera == cid and p.type == typ and id(p) in kept
                      and len(np.intersect1d(p.frames, frames)) and not any(p is q for q in grp)]
            if rivals:  # this view has the type elsewhere at that time, with the type's size: the views disagree
                continue
            added.append((cid, typ, frames, box))
    out = [r for p in places if id(p) in kept for r in _rows_of(p)]
    for cid, typ, frames, box in added:
        taken = {(r.object, r.frame) for r in out if r.camera == cid}
        k = 1
        while any((f"{typ}-{k}", int(f)) in taken for f in frames):
            k += 1
        out.extend(ObjectRow(int(f), cid, f"{typ}-{k}", typ, *(float(v) for v in box)) for f in frames)
    unique = {}
    for r in out:  # one row per frame, camera and instance (a vote may extend a placement into its neighbour's frames)
        unique.setdefault((r.frame, r.camera, r.object), r)
    return sorted(unique.values(), key=lambda r: (r.frame, r.camera, r.object))


def _rows_of(p: _Placement) -> list[ObjectRow]:
    return [ObjectRow(int(f), p.camera, p.id, p.type, *(float(v) for v in p.xywh)) for f in p.frames]


def persistent_object_ids(rows: list[ObjectRow]) -> list[ObjectRow]:
    """One id per physical object and camera over the whole sequence (object permanence).

    The per-view placements and the fusion name an object anew where it
    is put down at another place or added to a view from the others, so a
    cup taken and put back elsewhere came out as ``cup-1`` then ``cup-2``:
    the taken ``cup-1`` then stays missing for good, and the recogniser
    reads "the hand carries an object" (Li et al.'s object lost after the
    hand moved away) for the rest of the sequence.  Per camera, in frame
    order: an id that appears while an object of its type with an earlier
    id is absent continues that object (the most recently seen one); else
    it is a new object.  Ids are ``<type>-<k>`` numbered per camera.
    """
    by_cam: dict[str, list[ObjectRow]] = {}
    for r in rows:
        by_cam.setdefault(r.camera, []).append(r)
    out: list[ObjectRow] = []
    for cam, rs in sorted(by_cam.items()):
        rs.sort(key=lambda r: (r.frame, r.object))
        alias: dict[str, str] = {}  # id as given -> persistent id
        last_seen: dict[str, int] = {}  # persistent id -> last frame present
        types: dict[str, str] = {}
        counts: dict[str, int] = {}

        def new_id(typ: str) -> str:
            counts[typ] = counts.get(typ, 0) + 1
            types[f"{typ}-{counts[typ]}"] = typ
            return f"{typ}-{counts[typ]}"

        k = 0
        while k < len(rs):
            f = rs[k].frame
            frame_rows = []
            while k < len(rs) and rs[k].frame == f:
                frame_rows.append(rs[k])
                k += 1
            used = {alias[r.object] for r in frame_rows if r.object in alias}
            for r in frame_rows:
                if r.object not in alias:
                    free = [pid for pid, t in types.items() if t == r.type and pid not in used and last_seen[pid] < f]
                    pid = max(free, key=lambda p: last_seen[p]) if free else new_id(r.type)
                    alias[r.object] = pid
                    used.add(pid)
                pid = alias[r.object]
                if last_seen.get(pid) == f:
                    # two given ids of one object in one frame: the second is another object from now on
                    pid = alias[r.object] = new_id(r.type)
                last_seen[pid] = f
                out.append(replace(r, object=pid))
    return sorted(out, key=lambda r: (r.frame, r.camera, r.object))


def occlusions_while_holding(rows: list[ObjectRow], same_place_px: float = 3.0) -> list[ObjectRow]:
    """Absences that cannot be takes are occlusions: the object stood there all along (one operative hand).

    Li et al.'s scene has one operative hand: while it holds an object
    (absent from its place after it vanished there, until it is back on
    the table) it cannot take another.  Per camera, an object that vanishes
    while another one is held, comes back before that one is put down, and at
    the same place (centre
    within ``same_place_px``, or a fifth of its smaller side) was hidden --
    behind the held object, most often, as a carton poured next to a tea can
    hides the can -- and gets its rows back for the frames it was missing.
    Ids must already be persistent (:func:`persistent_object_ids`).
    """
    by_cam: dict[str, list[ObjectRow]] = {}
    for r in rows:
        by_cam.setdefault(r.camera, []).append(r)
    out: list[ObjectRow] = list(rows)
    for cam, rs in sorted(by_cam.items()):
        frames: dict[str, dict[int, ObjectRow]] = {}
        for r in rs:
            frames.setdefault(r.object, {})[r.frame] = r
        # every absence between two frames an object is seen: (vanished at, back at, object)
        gaps: list[tuple[int, int, str]] = []
        for oid, seen in frames.items():
            fs = sorted(seen)
            gaps.extend((a + 1, b, oid) for a, b in zip(fs, fs[1:]) if b > a + 1)
        for start, end, oid in gaps:
            # another object was held the whole time: vanished before, back after
            held_throughout = any(s < start and e > end and o != oid for s, e, o in gaps)
            if not held_throughout:
                continue
            before, after = frames[oid][start - 1], frames[oid][end]
            tol = max(same_place_px, 0.2 * min(before.w, before.h))
            if math.hypot(after.x - before.x, after.y - before.y) > tol:
                continue  # put down elsewhere: a real take
            out.extend(replace(before, frame=f) for f in range(start, end))
    return sorted(out, key=lambda r: (r.frame, r.camera, r.object))


def scene_objects(rows: list[ObjectRow], cameras: Optional[dict] = None) -> list[ObjectRow]:
    """The cameras' presence rows as the package's ``objects.csv``: fused across the calibrated views
    (``cameras``: {id: :class:`core.geometry.Camera`} with extrinsics, two or more; None: each view alone),
    one id per physical object (:func:`persistent_object_ids`), and absences that cannot be takes filled
    (:func:`occlusions_while_holding`)."""
    if cameras is not None and len(cameras) >= 2:
        rows = fuse_camera_views(rows, cameras)
    return occlusions_while_holding(persistent_object_ids(rows))
