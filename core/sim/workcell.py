"""The WORKCELL scene simulator (Hahn et al. section 4): an engine, a trinocular rig, eight workers.

A worker at an engine performs the cyclic working sequence ``screw1 ->
screw2 -> clean -> plug`` with the right hand, with transfer motions in
between and sometimes a disturbance; a calibrated small-baseline trinocular
camera rig 2.2-3.3 m away watches (viewpoint varied per sequence).  The
simulator writes what the paper's 3D tracker would deliver (``limb3d.csv``:
elbow, wrist, hand with tracking noise and short lost-tracking gaps), the
ground truth of formats.md §2 (layer ``action``), and unless ``video=False``
rendered video of the three cameras (:mod:`core.sim.workcell_render`).

Dataset defaults follow the paper: ``dt = 71 ms``; 2 training sequences of
400 frames, one per teacher; 20 test sequences of at least 300 frames by 8
persons from different viewpoints, disturbances in part of them.

Motion model: :mod:`core.sim.workcell_motion`; the rig and the noise: here.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from core.formats import Annotations, CameraSpec, Label, LimbTable, SequenceMeta, _atomic_write_text, write_annotations, write_package
from core.geometry import Camera, intrinsics
from core.progress import Progress
from core.sim.workcell_motion import (
    CYCLE,
    DISTURBANCE_KINDS,
    DT,
    FPS,
    PERSONS,
    SITES,
    TEACHERS,
    PersonStyle,
    Segment,
    arm_chain,
    build_timeline,
    person_style,
    shoulder_track,
)

# The rig (documented in docs/simulator-workcell.md): three parallel cameras on
# an equilateral triangle of side BASELINE_M, 640x480 px, f = 800 px
# (horizontal field of view 43.6 deg).  At 2.75 m one pixel is 3.4 mm and a
# 0.8 px matching error moves the triangulated depth by Z^2 * 0.8 / (f * B) ~ 1.9 cm.
IMAGE_WIDTH = 640
IMAGE_HEIGHT = 480
FOCAL_PX = 760.0
BASELINE_M = 0.40
CAMERA_IDS = ("cam1", "cam2", "cam3")
RIG_DISTANCE_RANGE = (2.2, 3.3)  # m, rig centre to the workspace centre (centroid of the sites)
TRACKER_PIXEL_SIGMA = 0.8  # px, contour-fit error the limb noise is derived from
AIM_OFFSET = np.array([0.0, 0.10, 0.15])  # m, where the rig aims relative to the workspace centre

TRAIN_FRAMES = 400
TEST_FRAMES_RANGE = (300, 420)
N_TEST = 20
DISTURBED_FRACTION = 0.4
MAX_FRAMES_PER_SEQUENCE = 700  # a test sequence grows in steps of 30 frames until it holds every working action


@dataclass
class Viewpoint:
    """Where the rig stands: ``distance_m`` from the workspace centre, ``azimuth_deg`` about z
    (0: straight across the engine from the worker, at -y), ``tilt_deg`` downward look angle,
    ``roll_deg`` about the optical axis, ``look_offset`` (m) a jitter of the aim point
    (:data:`AIM_OFFSET` from the workspace centre); ``tilt_deg`` is the elevation of the rig
    seen from the workspace centre (the optical axis differs by the aim)."""

    distance_m: float
    azimuth_deg: float
    tilt_deg: float
    roll_deg: float
    look_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def to_dict(self) -> dict:
        return {
            "distance_m": round(self.distance_m, 4),
            "azimuth_deg": round(self.azimuth_deg, 3),
            "tilt_deg": round(self.tilt_deg, 3),
            "roll_deg": round(self.roll_deg, 3),
            "look_offset": [round(v, 4) for v in self.look_offset],
        }

    def validate(self) -> None:
        lo, hi = RIG_DISTANCE_RANGE
        if not (math.isfinite(self.distance_m) and 1.0 <= self.distance_m <= 10.0):
            raise ValueError(f"viewpoint.distance_m={self.distance_m} must lie in 1..10 m (the paper's rig stands {lo}-{hi} m away)")
        if not -80.0 <= self.azimuth_deg <= 80.0:
            raise ValueError(f"viewpoint.azimuth_deg={self.azimuth_deg} must lie in -80..80 (the rig faces the worker)")
        if not 5.0 <= self.tilt_deg <= 80.0:
            raise ValueError(f"viewpoint.tilt_deg={self.tilt_deg} must lie in 5..80")
        if not -30.0 <= self.roll_deg <= 30.0:
            raise ValueError(f"viewpoint.roll_deg={self.roll_deg} must lie in -30..30")


def workspace_centre() -> np.ndarray:
    return np.mean(np.stack(list(SITES.values())), axis=0)


def random_viewpoint(rng: np.random.Generator) -> Viewpoint:
    lo, hi = RIG_DISTANCE_RANGE
    return Viewpoint(
        distance_m=float(rng.uniform(lo, hi)),
        azimuth_deg=float(rng.uniform(-40.0, 40.0)),
        tilt_deg=float(rng.uniform(24.0, 42.0)),
        roll_deg=float(rng.uniform(-3.0, 3.0)),
        look_offset=tuple(float(v) for v in rng.uniform(-0.06, 0.06, 3)),
    )


def rig_cameras(view: Viewpoint) -> list[Camera]:
    """The three cameras of the trinocular rig seen from ``view`` (world -> camera R, t).

    All three share one orientation; their centres sit on an equilateral
    triangle of side :data:`BASELINE_M` in the rig plane (cam1 left, cam2
    right, cam3 above), centred on the rig centre.
    """
    view.validate()
    # the rig stands distance_m from the workspace centre, looking from -y (az = 0) across the
    # engine towards the worker at +y; it aims a little above and behind the sites so that
    # the raised forearm and the worker's face stay in view
    az, tilt = math.radians(view.azimuth_deg), math.radians(view.tilt_deg)
    horizontal = np.array([math.sin(az), -math.cos(az), 0.0])
    centre = workspace_centre() + view.distance_m * (math.cos(tilt) * horizontal + np.array([0.0, 0.0, math.sin(tilt)]))
    target = workspace_centre() + AIM_OFFSET + np.asarray(view.look_offset, dtype=float)
    forward = target - centre
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.array([0.0, 0.0, 1.0]))
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    roll = math.radians(view.roll_deg)
    right, down = math.cos(roll) * right + math.sin(roll) * down, -math.sin(roll) * right + math.cos(roll) * down
    R = np.vstack([right, down, forward])
    b = BASELINE_M
    offsets = [(-b / 2, b / (2 * math.sqrt(3))), (b / 2, b / (2 * math.sqrt(3))), (0.0, -b / math.sqrt(3))]  # (right, down)
    K = intrinsics(FOCAL_PX, IMAGE_WIDTH, IMAGE_HEIGHT)
    cams = []
    for dx, dy in offsets:
        c = centre + dx * right + dy * down
        cams.append(Camera(K, R.copy(), -R @ c, IMAGE_WIDTH, IMAGE_HEIGHT))
    return cams


def rig_centre(cameras: list[Camera]) -> np.ndarray:
    return np.mean([c.centre for c in cameras], axis=0)


def camera_angles(cam: Camera) -> tuple[float, float]:
    """(tilt_deg, pan_deg) of a camera in the convention of core.geometry.look_rotation."""
    f = cam.R[2]
    tilt = math.degrees(math.asin(float(np.clip(-f[2], -1.0, 1.0))))
    pan = math.degrees(math.atan2(float(f[0]), float(f[1])))
    return tilt, pan


@dataclass
class SimulatedSequence:
    """One simulated sequence.

    ``meta``: the package's sequence.json; ``limb``: the noisy tracker output
    (NaN in lost-tracking gaps); ``annotations``: ground truth (layer
    ``action``); ``truth``: noise-free (T, 3 joints [elbow, wrist, hand], 3)
    world metres; ``cameras``: the rig; ``disturbances``: [start, end] frame
    pairs of the ``unknown`` segments; ``shoulder``: (T, 3) right shoulder
    (for rendering the body); ``style``: the person's traits.
    """

    meta: SequenceMeta
    limb: LimbTable
    annotations: Annotations
    truth: np.ndarray
    cameras: list[Camera]
    disturbances: list[list[int]]
    person: str
    teacher: bool
    split: str
    viewpoint: Viewpoint
    seed: int
    shoulder: np.ndarray
    style: PersonStyle
    disturbance_kinds: list[str] = field(default_factory=list)
    gaps: list[list[int]] = field(default_factory=list)

    @property
    def id(self) -> str:
        return self.meta.id

    def manifest_entry(self) -> dict:
        return {
            "id": self.meta.id,
            "person": self.person,
            "teacher": self.teacher,
            "split": self.split,
            "frames": self.meta.frame_count,
            "seed": self.seed,
            "viewpoint": self.viewpoint.to_dict(),
            "rig_distance_m": round(float(np.linalg.norm(rig_centre(self.cameras) - workspace_centre())), 4),
            "disturbances": [list(d) for d in self.disturbances],
            "disturbance_kinds": list(self.disturbance_kinds),
            "tracking_gaps": [list(g) for g in self.gaps],
        }


def _segments_to_labels(seq_id: str, segments: list[Segment], crop: int, n_frames: int) -> tuple[list[Label], list[list[int]], list[str]]:
    labels: list[Label] = []
    disturbances: list[list[int]] = []
    kinds: list[str] = []
    start = -crop
    for seg in segments:
        end = start + seg.frames - 1
        s, e = max(start, 0), min(end, n_frames - 1)
        if e >= s and e >= 0 and s < n_frames:
            labels.append(Label(id=f"{seq_id}-{len(labels):03d}", layer="action", label=seg.label, start_frame=s, end_frame=e))
            if seg.label == "unknown":
                disturbances.append([s, e])
                kinds.append(seg.kind)
        start = end + 1
    return labels, disturbances, kinds


def tracking_noise(truth: np.ndarray, cameras: list[Camera], rng: np.random.Generator, outlier_rate: float = 0.006) -> np.ndarray:
    """Errors of a stereo limb tracker, added to ``truth`` (T, 3, 3).

    Per joint, temporally correlated (AR(1), rho 0.7) Gaussian errors in the
    rig frame: sideways sigma = Z * s / f, along the viewing ray
    sigma = Z^2 * s / (f * B) (stereo depth error) with s =
    :data:`TRACKER_PIXEL_SIGMA`; elbow 1.6x and hand 1.2x the wrist's (their
    contours are less defined).  Rarely the tracker snaps to a wrong edge: an
    outlier jump of 4-10 cm that decays over a few frames.
    """
    T = truth.shape[0]
    rc = rig_centre(cameras)
    R = cameras[0].R
    depth = np.linalg.norm(truth[:, 1] - rc, axis=1)
    sig_lat = depth * TRACKER_PIXEL_SIGMA / FOCAL_PX
    sig_dep = depth**2 * TRACKER_PIXEL_SIGMA / (FOCAL_PX * BASELINE_M)
    rho = 0.7
    noise = np.zeros_like(truth)
    for j, scale in enumerate((1.6, 1.0, 1.2)):
        white = rng.normal(0.0, 1.0, (T, 3))
        ar = np.empty_like(white)
        ar[0] = white[0]
        k = math.sqrt(1 - rho * rho)
        for t in range(1, T):
            ar[t] = rho * ar[t - 1] + k * white[t]
        cam_err = ar * np.stack([sig_lat, sig_lat, sig_dep], axis=1) * scale
        noise[:, j] = cam_err @ R  # rig frame -> world
    n_out = rng.binomial(T, outlier_rate)
    for _ in range(n_out):
        t0 = int(rng.integers(T))
        jump = rng.normal(0.0, 1.0, 3)
        jump *= rng.uniform(0.04, 0.10) / np.linalg.norm(jump)
        decay = np.exp(-np.arange(T - t0) / rng.uniform(1.0, 3.0))
        noise[t0:] += decay[:, None, None] * jump[None, None, :] * np.array([0.7, 1.0, 1.0])[None, :, None]
    return truth + noise


def lost_tracking_gaps(T: int, rng: np.random.Generator, mean_gaps: float = 0.8) -> list[list[int]]:
    """Short gaps [start, end] (2-6 frames) where the tracker lost the limb."""
    gaps = []
    for _ in range(rng.poisson(mean_gaps)):
        n = int(rng.integers(2, 7))
        s = int(rng.integers(5, max(6, T - n - 5)))
        gaps.append([s, min(T - 1, s + n - 1)])
    gaps.sort()
    merged: list[list[int]] = []
    for g in gaps:
        if merged and g[0] <= merged[-1][1] + 1:
            merged[-1][1] = max(merged[-1][1], g[1])
        else:
            merged.append(g)
    return merged


def _round6(a: np.ndarray) -> np.ndarray:
    """Round like the CSV writer (Python round to 6 decimals) so a write/read round trip is exact."""
    flat = [round(float(v), 6) if math.isfinite(v) else math.nan for v in a.reshape(-1)]
    return np.asarray(flat, dtype=float).reshape(a.shape)


def simulate_sequence(
    seed: int,
    person: str,
    split: str,
    n_frames: int,
    *,
    sequence_id: Optional[str] = None,
    viewpoint: Optional[Viewpoint] = None,
    disturbances: Optional[list[str]] = None,
    first_site: Optional[str] = None,
    crop_start: Optional[int] = None,
    person_seed: int = 0,
    gaps: bool = True,
    video: bool = True,
) -> SimulatedSequence:
    """Simulate one sequence of ``n_frames`` frames (dt = 71 ms) of ``person`` ('p1'..'p8'; p1, p2 are teachers).

    ``split`` is 'train' or 'test'.  ``viewpoint`` defaults to a random one
    (rig 2.2-3.3 m away); ``disturbances`` lists disturbance kinds to insert
    (``face``, ``scratch``, ``reach``), default none; ``first_site`` the
    first working action (default: random for test, ``screw1`` for train);
    ``crop_start`` frames cut from the start so a test sequence begins in the
    middle of the work (default: random 0-39 for test, 0 for train).
    ``person_seed`` selects the population of persons (traits are per person,
    not per sequence).  ``video`` only decides whether the cameras name video
    files; :func:`write_sequence` renders them.
    """
    if split not in ("train", "test"):
        raise ValueError(f"split must be 'train' or 'test', got {split!r}")
    if not isinstance(n_frames, (int, np.integer)) or n_frames < 20 or n_frames > 100_000:
        raise ValueError(f"n_frames must be an integer in 20..100000, got {n_frames!r}")
    for kind in disturbances or []:
        if kind not in DISTURBANCE_KINDS:
            raise ValueError(f"disturbance kind {kind!r} is not one of {', '.join(DISTURBANCE_KINDS)}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 7]))
    style = person_style(person, person_seed)
    seq_id = sequence_id or f"workcell-{split}-s{seed}-{person}"
    view = viewpoint or random_viewpoint(rng)
    cameras = rig_cameras(view)
    if first_site is None:
        first_site = "screw1" if split == "train" else CYCLE[int(rng.integers(len(CYCLE)))]
    if crop_start is None:
        crop_start = 0 if split == "train" else int(rng.integers(0, 40))
    # disturbances start spread over the sequence, each in its own share of the first ~60 %
    requested = list(disturbances or [])
    share = 0.6 * n_frames / max(1, len(requested))
    planned = [(k, crop_start + int((i + rng.uniform(0.1, 0.7)) * share)) for i, k in enumerate(requested)]
    segments = build_timeline(style, rng, crop_start + n_frames + 10, first_site, planned)
    total = sum(s.frames for s in segments)
    if total - crop_start < n_frames:
        raise ValueError(f"crop_start={crop_start} leaves fewer than n_frames={n_frames} frames")
    wrist = np.concatenate([s.wrist for s in segments])
    flexion = np.concatenate([s.flexion for s in segments])
    roll = np.concatenate([s.roll for s in segments])
    truth_all = arm_chain(wrist, flexion, roll, style)
    shoulder = shoulder_track(wrist, style)[crop_start : crop_start + n_frames]
    truth = truth_all[crop_start : crop_start + n_frames]
    labels, dist_frames, kinds = _segments_to_labels(seq_id, segments, crop_start, n_frames)
    noisy = tracking_noise(truth, cameras, rng)
    gap_list = lost_tracking_gaps(n_frames, rng) if gaps else []
    for s, e in gap_list:
        noisy[s : e + 1] = np.nan
    limb = LimbTable(_round6(noisy))
    cam_specs = []
    for cid, cam in zip(CAMERA_IDS, cameras):
        tilt, pan = camera_angles(cam)
        cam_specs.append(
            CameraSpec(
                id=cid, video=f"{cid}.avi" if video else None, width=cam.width, height=cam.height,
                K=cam.K.tolist(), tilt_deg=round(tilt, 6), pan_deg=round(pan, 6), R=cam.R.tolist(), t=cam.t.tolist(),
            )
        )
    meta = SequenceMeta(
        format="actrec.sequence/1", id=seq_id, scenario="workcell", fps=FPS, frame_count=n_frames, cameras=cam_specs,
        limb="limb3d.csv", sites={k: [float(x) for x in v] for k, v in SITES.items()},
    )
    ann = Annotations(sequence=seq_id, revision=0, labels=labels)
    return SimulatedSequence(
        meta=meta, limb=limb, annotations=ann, truth=truth, cameras=cameras, disturbances=dist_frames,
        person=person, teacher=style.teacher, split=split, viewpoint=view, seed=int(seed), shoulder=shoulder,
        style=style, disturbance_kinds=kinds, gaps=gap_list,
    )


def write_sequence(sim: SimulatedSequence, out: Path, video: bool = True, progress: Optional[Progress] = None) -> Path:
    """Write ``sim`` as the package ``out`` (sequence.json, limb3d.csv, and cam1..cam3.avi when ``video``)."""
    out = Path(out)
    meta = sim.meta.model_copy(deep=True)
    for cam in meta.cameras:
        cam.video = f"{cam.id}.avi" if video else None
    if video:
        from core.sim.workcell_render import render_sequence_videos

        render_sequence_videos(sim, out, progress=progress)
    write_package(out, meta, limb=sim.limb)
    return out


def dataset_plan(seed: int, small: bool) -> list[dict]:
    """Which sequences a dataset holds: id, person, split, frames, disturbances, seed."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 1]))
    plan: list[dict] = []
    if small:
        plan.append(dict(id="workcell-train-p1", person="p1", split="train", frames=300, disturbances=[]))
        plan.append(dict(id="workcell-test-01-p3", person="p3", split="test", frames=300, disturbances=[str(rng.choice(DISTURBANCE_KINDS))]))
        plan.append(dict(id="workcell-test-02-p2", person="p2", split="test", frames=300, disturbances=[]))
    else:
        for teacher in TEACHERS:
            plan.append(dict(id=f"workcell-train-{teacher}", person=teacher, split="train", frames=TRAIN_FRAMES, disturbances=[]))
        disturbed = set(rng.choice(N_TEST, size=int(round(DISTURBED_FRACTION * N_TEST)), replace=False).tolist())
        for i in range(N_TEST):
            person = PERSONS[i % len(PERSONS)]
            kinds: list[str] = []
            if i in disturbed:
                kinds = [str(k) for k in rng.choice(DISTURBANCE_KINDS, size=1 + int(rng.random() < 0.25), replace=False)]
            frames = int(rng.integers(TEST_FRAMES_RANGE[0], TEST_FRAMES_RANGE[1] + 1))
            plan.append(dict(id=f"workcell-test-{i + 1:02d}-{person}", person=person, split="test", frames=frames, disturbances=kinds))
    for k, entry in enumerate(plan):
        entry["seed"] = int(np.random.SeedSequence([int(seed), 100 + k]).generate_state(1)[0])
    return plan


def covers_cycle(sim: SimulatedSequence) -> bool:
    """Whether every working action of the cycle occurs at least once, not cut by the sequence's ends."""
    last = sim.meta.frame_count - 1
    whole = {l.label for l in sim.annotations.layer("action") if l.start_frame > 0 and l.end_frame < last}
    return set(CYCLE) <= whole


def simulate_dataset(out: Path, seed: int = 1, video: bool = True, small: bool = False) -> list[Path]:
    """Write a WORKCELL dataset to ``out`` and return the package directories.

    ``out/<sequence-id>/`` packages (sequence.json with 3 cameras incl. K, R,
    t, tilt/pan and the ``sites``; limb3d.csv; cam1..cam3.avi unless
    ``video=False``), ``out/annotations/<sequence-id>.json`` and
    ``out/manifest.json`` (per sequence: id, person, teacher, split,
    viewpoint, disturbances).  Default: 2 training sequences (one per
    teacher, 400 frames) + 20 test sequences (at least 300-420 frames, 8
    persons; a sequence is lengthened in steps of 30 frames until it holds
    every working action whole, as the paper's did);
    ``small=True``: 1 training + 2 test sequences of 300 frames.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plan = dataset_plan(seed, small)
    work = sum(p["frames"] for p in plan) if video else len(plan)
    bar = Progress(work, desc="simulate workcell")
    written: list[Path] = []
    manifest = []
    try:
        for entry in plan:
            frames = entry["frames"]
            while True:
                sim = simulate_sequence(
                    entry["seed"], entry["person"], entry["split"], frames, sequence_id=entry["id"],
                    disturbances=entry["disturbances"], person_seed=int(seed), video=video,
                )
                # Hahn et al.: "each sequence contains the working actions listed in Table 1"
                if covers_cycle(sim) or frames >= MAX_FRAMES_PER_SEQUENCE:
                    break
                frames += 30
            pkg = write_sequence(sim, out / sim.id, video=video, progress=bar if video else None)
            write_annotations(out / "annotations" / f"{sim.id}.json", sim.annotations)
            manifest.append(sim.manifest_entry())
            written.append(pkg)
            if not video:
                bar.advance()
    finally:
        bar.close()
    doc = {
        "format": "actrec.sim-manifest/1",
        "scenario": "workcell",
        "seed": int(seed),
        "small": bool(small),
        "video": bool(video),
        "dt_s": DT,
        "rig": {"cameras": list(CAMERA_IDS), "width": IMAGE_WIDTH, "height": IMAGE_HEIGHT, "focal_px": FOCAL_PX, "baseline_m": BASELINE_M},
        "sites": {k: [float(x) for x in v] for k, v in SITES.items()},
        "teachers": list(TEACHERS),
        "sequences": manifest,
    }
    _atomic_write_text(out / "manifest.json", json.dumps(doc, indent=1) + "\n")
    return written
