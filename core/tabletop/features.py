"""Object vicinities, pre-segmentation and the interaction features of Li et al. II-A.

For every detected object (one *processing thread* per object instance):

- its vicinity is the ellipse of Li et al. Eq. 2 around the object's image
  centre (:func:`core.geometry.vicinity_ellipses`), with the object radius
  ``r = w / 2`` (see :func:`object_radius`);
- the hand trajectory is pre-segmented by that vicinity
  (:func:`segment_thread`);
- each frame gets the feature vector ``(d, v, gamma)`` of Eq. 3-4
  (:func:`thread_features`): the vicinity-scaled polar distance ``d``, its
  change ``v`` from the previous frame, and the angle ``gamma`` between the
  object-hand line and the hand's motion, quantised into
  ``[0, 60]``, ``(60, 120)``, ``[120, 180]`` degrees.

All functions work on whole arrays over the frames of one camera; every value
at frame t depends only on frames <= t, so precomputing them is the same as
computing them online.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..formats import CameraSpec, ObjectTable, SequencePackage
from ..geometry import vicinity_ellipses

GAMMA_BINS = 3
#: below this hand motion (in vicinity-normalised units per frame) the motion direction is noise:
#: gamma keeps its previous bin
MIN_MOTION_FOR_ANGLE = 0.01


RADIUS_RULES = ("half_width", "half_max", "half_diagonal", "mean_half")


def object_radius(w: np.ndarray, h: np.ndarray, rule: str = "half_width") -> np.ndarray:
    """The object radius r_i of Li et al. Eq. 2 from its image box (w, h).

    The paper calls r_i "the radius of the object in the image" and does not
    say how it is measured.  Rules:

    - ``half_width`` (default): ``r = w / 2``.  The vicinity lies on the
      table plane; an upright object's image width is its footprint diameter
      almost without foreshortening (Eq. 2's ``cos(arctan(o'_x / f))`` does
      the rest), while the image height mixes the footprint's foreshortened
      depth with the object's own height, which says nothing about the
      footprint (a tall plant would otherwise get a vicinity covering a
      third of the image).
    - ``half_max``: ``r = max(w, h) / 2``, the larger image extent.
    - ``half_diagonal``: ``r = sqrt(w^2 + h^2) / 2``, the circle around the box.
    - ``mean_half``: ``r = (w + h) / 4``.
    """
    w = np.asarray(w, dtype=float)
    h = np.asarray(h, dtype=float)
    if rule == "half_width":
        return 0.5 * w
    if rule == "half_max":
        return 0.5 * np.maximum(w, h)
    if rule == "half_diagonal":
        return 0.5 * np.sqrt(w * w + h * h)
    if rule == "mean_half":
        return 0.25 * (w + h)
    raise ValueError(f"unknown radius rule {rule!r} (known: {', '.join(RADIUS_RULES)})")


def quantise_angle(gamma_deg: np.ndarray) -> np.ndarray:
    """Li et al. II-A: gamma in [0, 60] -> 0, (60, 120) -> 1, [120, 180] -> 2."""
    g = np.asarray(gamma_deg, dtype=float)
    return np.where(g <= 60.0, 0, np.where(g < 120.0, 1, 2)).astype(np.int64)


@dataclass
class ObjectTrack:
    """One object instance in one camera, dense over frames.

    ``present[t]`` whether it was detected at t; ``box[t]`` (x, y, w, h) the
    detection at t or, while it is missing, the last detection before
    (forward-filled; NaN before the first detection).
    """

    object: str
    type: str
    present: np.ndarray  # (T,) bool
    box: np.ndarray  # (T, 4)


def object_tracks(objects: Optional[ObjectTable], camera: str, frame_count: int) -> list[ObjectTrack]:
    """Dense per-object tracks of one camera from ``objects.csv`` rows (sorted by object id)."""
    if objects is None:
        return []
    sub = objects.for_camera(camera)
    tracks = []
    for obj in sorted(set(sub.object.tolist())):
        sel = sub.object == obj
        frames = sub.frame[sel].astype(int)
        present = np.zeros(frame_count, dtype=bool)
        present[frames] = True
        raw = np.full((frame_count, 4), np.nan)
        raw[frames] = sub.xywh[sel]
        # forward-fill: a lost object keeps its last vicinity (Li: the segment ends once the hand has left it)
        idx = np.where(present, np.arange(frame_count), -1)
        idx = np.maximum.accumulate(idx)
        box = np.where((idx >= 0)[:, None], raw[np.maximum(idx, 0)], np.nan)
        tracks.append(ObjectTrack(str(obj), str(sub.type[sel][0]), present, box))
    return tracks


@dataclass
class ThreadFeatures:
    """Per-frame vicinity and features of one object thread (arrays over T frames).

    ``a``, ``b`` the ellipse semi-axes (Eq. 2), ``d`` (Eq. 3), ``v``, ``gamma``
    (degrees) and ``gamma_bin`` (Eq. 4), ``inside`` whether the hand is in the
    vicinity (``d <= 1``), ``valid`` whether hand and object position are known.
    """

    track: ObjectTrack
    a: np.ndarray
    b: np.ndarray
    d: np.ndarray
    v: np.ndarray
    gamma: np.ndarray
    gamma_bin: np.ndarray
    inside: np.ndarray
    valid: np.ndarray
    #: (T,) bool, whether another object of the scene is missing at t (the hand carries it); set by package_threads
    carrying: Optional[np.ndarray] = None

    @property
    def continuous(self) -> np.ndarray:
        """(T, 2) the continuous dimensions (d, v)."""
        return np.stack([self.d, self.v], axis=1)


def thread_features(track: ObjectTrack, hand_xy: np.ndarray, cam: CameraSpec, beta: float, radius_rule: str = "half_width",
                    axis_scale: tuple[float, float] = (1.0, 1.0), vertical_floor: float = 0.0) -> ThreadFeatures:
    """Li et al. Eq. 2-4 for one object thread over all frames.

    - Eq. 2: semi-axes ``a, b`` from the object radius, beta, the focal
      length and the camera tilt (:func:`core.geometry.vicinity_ellipses`).
    - Eq. 3: ``d = sqrt(h'_x^2 / a^2 + h'_y^2 / b^2)`` with ``h'`` the hand
      relative to the vicinity centre (the object centre).
    - Eq. 4: ``v_t = d_t - d_{t-1}``; ``gamma`` the angle between the line
      from the hand to the object and the hand's motion ``h_t - h_{t-1}``,
      both measured in the vicinity-normalised frame ``(x / a, y / b)`` so
      that the tilt's foreshortening of the table plane is undone the same
      way as for ``d``.  While the hand barely moves the direction is noise,
      so ``gamma`` keeps its previous value (90 degrees at the start).
      Frames where the hand or the object is unknown get NaN and hold
      ``v`` across the gap (the next ``v`` is the change since the last known ``d``).

    ``axis_scale`` (k_a, k_b) multiplies the semi-axes of Eq. 2; 1 is the
    paper.  The recogniser learns it per object type (docs/tabletop.md).
    ``vertical_floor`` kappa: the vertical semi-axis is at least ``kappa * a``
    (our addition): the image offset of a hand *above* an object scales with
    ``a`` in every view, while Eq. 2's ``b`` shrinks with the tilt, so a floor
    in units of ``a`` learned on one view carries over to the others.
    """
    if beta <= 0:
        raise ValueError(f"beta must be positive, got {beta}")
    T = hand_xy.shape[0]
    centre = track.box[:, :2]
    radius = object_radius(track.box[:, 2], track.box[:, 3], radius_rule)
    ok_obj = np.all(np.isfinite(track.box), axis=1)
    ab = np.full((T, 2), np.nan)
    if ok_obj.any():
        ab[ok_obj] = vicinity_ellipses(centre[ok_obj], radius[ok_obj], beta, cam.focal_px, cam.tilt_deg, cam.principal_point)
    ab = ab * np.asarray(axis_scale, dtype=float)[None, :]
    if vertical_floor > 0:
        ab[:, 1] = np.maximum(ab[:, 1], vertical_floor * ab[:, 0])
    a, b = ab[:, 0], ab[:, 1]
    rel = hand_xy - centre
    norm = rel / ab  # vicinity-normalised hand position
    valid = ok_obj & np.all(np.isfinite(hand_xy), axis=1)
    d = np.where(valid, np.sqrt(np.sum(norm * norm, axis=1)), np.nan)

    # v and gamma need the last *known* previous frame: consecutive entries of the valid frames
    v = np.full(T, np.nan)
    gamma = np.full(T, np.nan)
    known = np.flatnonzero(valid)
    if len(known):
        dk, nk = d[known], norm[known]
        v[known] = np.concatenate(([0.0], dk[1:] - dk[:-1]))
        motion = nk[1:] - nk[:-1]
        to_obj = -nk[1:]
        mlen = np.hypot(motion[:, 0], motion[:, 1])
        olen = np.hypot(to_obj[:, 0], to_obj[:, 1])
        measured = (mlen >= MIN_MOTION_FOR_ANGLE) & (olen > 1e-9)
        with np.errstate(invalid="ignore", divide="ignore"):
            c = (motion[:, 0] * to_obj[:, 0] + motion[:, 1] * to_obj[:, 1]) / (mlen * olen)
        angle = np.concatenate(([90.0], np.degrees(np.arccos(np.clip(np.where(measured, c, 0.0), -1.0, 1.0)))))
        # while the hand barely moves the direction is noise: hold the last measured angle (90 at the start)
        last = np.maximum.accumulate(np.where(np.concatenate(([True], measured)), np.arange(len(known)), 0))
        gamma[known] = angle[last]
    gbin = np.where(np.isfinite(gamma), quantise_angle(np.nan_to_num(gamma, nan=90.0)), -1)
    inside = valid & (d <= 1.0)
    return ThreadFeatures(track, a, b, d, v, gamma, gbin, inside, valid)


def segment_thread(feat: ThreadFeatures, exit_frames: int = 1) -> list[tuple[int, int]]:
    """Li et al. II-A pre-segmentation of one object thread: inclusive ``(start, end)`` frames.

    A segment starts when the hand enters the vicinity of a *detected* object,
    or when the object is newly detected while the hand is already inside it
    (it was put down).  It ends when the hand leaves the vicinity; an object
    lost meanwhile (taken) keeps its last vicinity, so the segment ends once
    the hand has moved away from where it stood.  An object that reappears
    while a segment is open (taken and put down again within the vicinity)
    closes it and starts a new one.  ``exit_frames``: how many
    consecutive frames the hand must be outside before the segment ends (1:
    the paper's rule; more tolerates tracking noise on the border).  Frames
    without a hand position keep the segment as it is.
    """
    if exit_frames < 1:
        raise ValueError(f"exit_frames must be >= 1, got {exit_frames}")
    present = feat.track.present
    inside = feat.inside
    known = feat.valid
    T = len(present)
    segs: list[tuple[int, int]] = []
    open_start = -1
    last_inside = -1
    outside_run = 0
    for t in range(T):
        if open_start < 0:
            # not open means the hand was outside (or the object absent) since the last end:
            # inside a detected object's vicinity now is an entry or a put-down
            if known[t] and inside[t] and present[t]:
                open_start, last_inside, outside_run = t, t, 0
            continue
        if not known[t]:
            continue
        if present[t] and t > 0 and not present[t - 1] and inside[t]:
            # the object was put down while a segment was open: that starts a new segment (Li et al. II-A)
            segs.append((open_start, t - 1))
            open_start, last_inside, outside_run = t, t, 0
            continue
        if inside[t]:
            last_inside, outside_run = t, 0
        else:
            outside_run += 1
            if outside_run >= exit_frames:
                segs.append((open_start, last_inside))
                open_start = -1
    if open_start >= 0:
        segs.append((open_start, last_inside))
    return segs


def segment_start_kind(track: ObjectTrack, start: int) -> str:
    """How a segment began (Li et al. II-A): ``"appear"`` when the object was newly detected with the
    hand already inside (put down), ``"enter"`` when the hand entered the vicinity."""
    return "appear" if start > 0 and not track.present[start - 1] else "enter"


def package_threads(package: SequencePackage, camera: str, beta: float, radius_rule: str | dict[str, str] = "half_width",
                    axis_scale: Optional[dict[str, tuple[float, float]]] = None,
                    vertical_floor: Optional[dict[str, float]] = None) -> tuple[np.ndarray, list[ThreadFeatures]]:
    """Hand positions (T, 2) and one :class:`ThreadFeatures` per object of one camera.

    ``axis_scale`` maps an object type to its learned vicinity scale (missing types: 1, 1),
    ``vertical_floor`` to its learned vertical floor (missing: none).
    ``radius_rule`` one rule for all objects or a rule per object type (missing types: ``half_max``).
    """
    try:
        cam = package.meta.camera(camera)
    except KeyError as e:
        raise ValueError(str(e.args[0])) from None
    T = package.meta.frame_count
    if package.hand is None:
        raise ValueError(f"package {package.id!r} has no hand observations (hand2d.csv); detect them from video first")
    hand = package.hand.xy.get(camera)
    if hand is None:
        hand = np.full((T, 2), np.nan)
    tracks = object_tracks(package.objects, camera, T)
    scale = axis_scale or {}
    floor = vertical_floor or {}
    def rule_of(typ: str) -> str:
        return radius_rule.get(typ, "half_max") if isinstance(radius_rule, dict) else radius_rule

    threads = [thread_features(tr, hand, cam, beta, rule_of(tr.type), scale.get(tr.type, (1.0, 1.0)), floor.get(tr.type, 0.0)) for tr in tracks]
    missing = [carried_objects(tr) for tr in tracks]
    total = np.sum(missing, axis=0) if missing else np.zeros(T, dtype=np.int64)
    for th, own in zip(threads, missing):
        th.carrying = (total - own) > 0
    return hand, threads


def carried_objects(track: ObjectTrack) -> np.ndarray:
    """(T,) int: 1 while the object, once detected, is missing from the detections (taken: the hand carries it).

    Li et al. II-A: pouring happens while the hand holds a second object, which
    then has vanished from the table; this is the run-time observable form of
    that context (our addition, docs/tabletop.md).
    """
    seen = np.isfinite(track.box[:, 0])
    return (seen & ~track.present).astype(np.int64)
