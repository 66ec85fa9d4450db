"""Accuracy of the vision front end against the simulators' noise-free truth.

    python -m core.vision.accuracy hand  PERSON TASK REPETITION [--frames N] [--seed 4] [--no-fuse]
    python -m core.vision.accuracy hand-pool PERSON:TASK:REPETITION... [--seed 4] [--no-fuse]
    python -m core.vision.accuracy objects PERSON TASK REPETITION [--frames N] [--seed 4] [--sift-every 15] [--generic] [--no-fuse]
    python -m core.vision.accuracy objects-pool PERSON:TASK:REPETITION... [--seed 4] [--no-fuse]
    python -m core.vision.accuracy resolution PERSON TASK REPETITION --size WxH [--frames N] [--seed 4] [--native]
    python -m core.vision.accuracy hand-dataset --detected DETECTED [--seed 1]
    python -m core.vision.accuracy limb  PERSON [--frames N] [--seed 5] [--from-truth] [--distance M]
    python -m core.vision.accuracy limb-dataset --data DATA --detected DETECTED

``hand``: renders the tabletop sequence (frames pass through JPEG at the
videos' quality, as the MJPG files do), tracks the hand per camera as the
pipeline does (static scene from the first frames, causal tracker, backward
pass, joint path over the clip; then, unless ``--no-fuse``, the views
correct each other, :mod:`core.vision.hand_views`) and reports, over the frames where the hand
is visible (at least 10 pixels of the renderer's noise-free hand mask within
6 px of the true centre), the median and 90th-percentile error, the share
of visible frames tracked within 8 px ("kept"), and the frames more than
20 px off (on another blob); the same over the frames where it is *clearly*
visible (at least 60 of the ~113 pixels within 6 px: not mostly hidden
behind what it holds or stands behind).

``resolution``: the whole tabletop front end (:func:`core.vision.pipeline.detect_observations`)
on a package rendered at another image size (MJPG videos and view templates, as a user uploads
them): hand and object figures as above, with every pixel threshold and error given in pixels of
a 320-px-wide image (so the figures compare across sizes), and the detection's wall time; with
``--native`` the videos are processed at their own size instead of the front end's working width.

``hand-dataset``: the ``hand2d.csv`` of detected tabletop packages (e.g.
``video_recognition``'s ``DIR/detected``) against the true hand centre of
the simulated sequence (simulated again from its id, the seed and the
package's image size), over all frames, hidden hands included: median error
and share within 8 px, per sequence and pooled, in pixels of a
320-px-wide image.

``limb``: renders the workcell sequence's three views, tracks the limb from
the coarse initialisation (or, with ``--from-truth``, from the true first
pose, which isolates the tracker from the initialisation) and reports the
RMSE of elbow, wrist and hand and the fitting rate.  ``limb-dataset``: the
test sequences of a simulated workcell dataset after ``actrec detect``,
against the truth simulated again from the manifest, beside the
simulator's own ``limb3d.csv``.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Optional

import cv2
import numpy as np


def _jpeg(img: np.ndarray, quality: int) -> np.ndarray:
    _, enc = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return cv2.imdecode(enc, cv2.IMREAD_COLOR)


def _hand_pixels_near(mask: np.ndarray, uv: np.ndarray, xx: np.ndarray, yy: np.ndarray, radius: float) -> int:
    """Pixels of the renderer's noise-free hand mask within ``radius`` of the true centre (0 where it is unknown):
    the visibility rule of the module docstring (``xx``, ``yy``: the image's ``np.ogrid``)."""
    u, v = uv
    if not np.isfinite(u):
        return 0
    return int(((((xx - u) ** 2 + (yy - v) ** 2) <= radius * radius) & (mask > 0)).sum())


def hand_accuracy(person: str, task: str, repetition: int, seed: int = 4, frames: int = 10**9,
                  smooth: bool = True, fuse: bool = True) -> dict[str, dict[str, float]]:
    """Per camera: the tracked hand against the renderer's truth (see the module docstring).

    ``fuse``: the cameras' tracks corrected across the calibrated views
    (:func:`core.vision.hand_views.fuse_hand_views`), as the pipeline does.
    """
    from ..sim import tabletop as tt
    from ..sim.tabletop_render import VIDEO_QUALITY, render_frames
    from .hand_tracker import HandTracker, scene_sample_frames
    from .hand_views import fuse_hand_views
    from .skin import AdaptiveSkinModel, median_scene

    sim = tt.simulate_sequence(seed, person, task, repetition, video=True)
    yy, xx = np.ogrid[:tt.IMAGE_HEIGHT, :tt.IMAGE_WIDTH]
    n = min(frames, sim.frame_count)
    tracks: dict[str, np.ndarray] = {}
    visible: dict[str, np.ndarray] = {}
    clear: dict[str, np.ndarray] = {}
    for cam in sim.cameras:
        truth = sim.hand_uv_true[cam]
        clip = []
        for f, (frame, mask) in enumerate(render_frames(sim, cam, hand_mask=True)):
            if f >= n:
                break
            clip.append((_jpeg(frame, VIDEO_QUALITY), mask))
        tracker = HandTracker(tt.IMAGE_WIDTH, tt.IMAGE_HEIGHT, scene=median_scene([clip[i][0] for i in scene_sample_frames(n)], AdaptiveSkinModel()))
        est = np.full((n, 2), np.nan)
        visible[cam], clear[cam] = np.zeros(n, bool), np.zeros(n, bool)
        for f, (frame, mask) in enumerate(clip):
            obs = tracker.step(frame)
            if obs.xy is not None:
                est[f] = obs.xy
            seen = _hand_pixels_near(mask, truth[f], xx, yy, 6.0)
            visible[cam][f], clear[cam][f] = seen >= 10, seen >= 60
        tracker.finish()
        for f, xy in tracker.pop_revisions().items():
            if f < n and not np.isfinite(est[f, 0]):
                est[f] = xy
        if smooth:
            joint = tracker.smoothed_track(n)
            est = np.where(np.isfinite(joint), joint, est)
        tracks[cam] = est
    if fuse:
        tracks, _ = fuse_hand_views(tracks, sim.cameras)
    out = {}
    for cam, est in tracks.items():
        err = np.hypot(*(est - sim.hand_uv_true[cam][:n]).T)
        errs = err[visible[cam] & np.isfinite(err)]
        n_vis = int(visible[cam].sum())
        errs_clear = err[clear[cam] & np.isfinite(err)]
        out[cam] = {"visible": n_vis, "median_px": float(np.median(errs)) if len(errs) else float("nan"),
                    "p90_px": float(np.percentile(errs, 90)) if len(errs) else float("nan"),
                    "kept": float((errs <= 8.0).sum()) / max(n_vis, 1), "far_frames": int((errs > 20.0).sum()),
                    "clear": int(clear[cam].sum()), "median_clear_px": float(np.median(errs_clear)) if len(errs_clear) else float("nan"),
                    "kept_clear": float((errs_clear <= 8.0).sum()) / max(int(clear[cam].sum()), 1),
                    "errors": err, "visible_mask": visible[cam], "track": est}
    return out


def _transitions(present: np.ndarray) -> list[tuple[int, bool]]:
    """(frame, appeared?) of each change of a presence sequence."""
    d = np.diff(present.astype(int))
    return [(int(f) + 1, bool(d[f] > 0)) for f in np.nonzero(d)[0]]


def object_accuracy(person: str, task: str, repetition: int, seed: int = 4, frames: int = 10**9,
                    sift_every: int = 15, generic: bool = False, fuse: bool = True) -> dict[str, dict[str, float]]:
    """Objects from templates (SIFT on the static scene + presence tracking) against the simulator's objects.csv.

    Per camera: the share of object-frames (rows of the sim's objects.csv)
    with a detection of the same type within 5 px, the detections that match
    no row (false), and the appear/disappear events of the truth matched by a
    detected event of the same type and direction within 2 frames.  The
    templates are the view templates the simulator writes
    (``templates/<camera>/<type>.png``, cropped from a calibration frame of
    each camera), with ``generic`` the frontal renders ``templates/<type>.png``.
    With ``fuse`` the cameras' objects are corrected across the calibrated
    views as the pipeline does (:func:`core.vision.objects.fuse_camera_views`).
    """
    from ..sim import tabletop as tt
    from ..sim.tabletop_render import VIDEO_QUALITY, render_frames, template_image, view_templates
    from .hand_tracker import HandTracker, scene_sample_frames
    from .objects import ObjectPresenceTracker, camera_recognizer, scene_objects
    from .skin import AdaptiveSkinModel, median_scene

    sim = tt.simulate_sequence(seed, person, task, repetition, video=True)
    views = None if generic else view_templates(sim.texture_seed, sim.cameras, sim.person)
    out = {}
    all_rows, speed = [], {}
    n = min(frames, sim.frame_count)
    for cam in sim.cameras:
        if views is None:
            rec = camera_recognizer({t: template_image(t, sim.texture_seed) for t in sim.object_types})
        else:
            rec = camera_recognizer(views[cam], views[cam], {t: template_image(t, sim.texture_seed) for t in sim.object_types})
        n = min(frames, sim.frame_count)
        clip = [_jpeg(fr, VIDEO_QUALITY) for f, fr in zip(range(n), render_frames(sim, cam))]
        tracker = HandTracker(tt.IMAGE_WIDTH, tt.IMAGE_HEIGHT, scene=median_scene([clip[i] for i in scene_sample_frames(n)], AdaptiveSkinModel()))
        presence = ObjectPresenceTracker(cam, rec, sift_every=sift_every)
        t_objects = 0.0
        for fr in clip:
            tracker.step(fr)
            t0 = time.perf_counter()
            presence.step(fr, tracker.hand_mask())
            t_objects += time.perf_counter() - t0
        all_rows.extend(presence.rows())
        speed[cam] = n / max(t_objects, 1e-9)
    all_rows = scene_objects(all_rows, sim.cameras if fuse else None)  # as the pipeline writes objects.csv
    for cam in sim.cameras:
        rows = [r for r in all_rows if r.camera == cam]
        truth = sim.objects.for_camera(cam)
        keep = truth.frame < n
        t_frame, t_type, t_xy = truth.frame[keep], truth.type[keep], truth.xywh[keep, :2]
        d_frame = np.array([r.frame for r in rows], int)
        d_type = np.array([r.type for r in rows], object)
        d_xy = np.array([[r.x, r.y] for r in rows], float).reshape(-1, 2)
        found = 0
        used = np.zeros(len(rows), bool)
        for f, typ, xy in zip(t_frame, t_type, t_xy):
            cand = np.nonzero((d_frame == f) & (d_type == typ))[0]
            if len(cand) and np.min(np.linalg.norm(d_xy[cand] - xy, axis=1)) <= 5.0:
                found += 1
                used[cand[np.argmin(np.linalg.norm(d_xy[cand] - xy, axis=1))]] = True
        events = on_time = 0
        misses = []
        for typ in sim.object_types:
            p_true = np.zeros(n, bool)
            p_true[t_frame[t_type == typ]] = True
            p_det = np.zeros(n, bool)
            p_det[d_frame[d_type == typ]] = True
            det_events = _transitions(p_det)
            for f, up in _transitions(p_true):
                events += 1
                hit = any(df_ == up and abs(g - f) <= 2 for g, df_ in det_events)
                on_time += hit
                if not hit:  # the nearest detected event of that direction, for the report
                    near = [g - f for g, df_ in det_events if df_ == up]
                    misses.append(f"{typ} {'put' if up else 'take'}@{f}: "
                                  + (f"{min(near, key=abs):+d}" if near else "none"))
        out[cam] = {"object_frames": int(keep.sum()), "found": found, "found_share": found / max(int(keep.sum()), 1),
                    "false_rows": int((~used).sum()), "events": events, "events_on_time": on_time, "event_misses": misses,
                    "objects_frames_per_s": speed[cam]}
    return out


def limb_accuracy(person: str, seed: int = 5, frames: int = 80, from_truth: bool = False,
                  distance: float | None = None) -> dict[str, float]:
    """Track a rendered workcell sequence's limb (frames JPEG-encoded in memory, decoded on demand as a video
    is read) and compare with the simulator's noise-free joints; the background is learnt from the whole clip."""
    from ..sim import workcell as wc
    from ..sim.workcell_render import JPEG_QUALITY, CameraRenderer, lighting_gain
    from . import limb3d as L

    viewpoint = None
    if distance is not None:  # the sequence's random viewpoint, at the given rig distance
        viewpoint = wc.random_viewpoint(np.random.default_rng(seed))
        viewpoint.distance_m = float(distance)
    sim = wc.simulate_sequence(seed, person, "test", max(frames, 20), video=True, viewpoint=viewpoint)
    gain = lighting_gain(frames, np.random.default_rng(np.random.SeedSequence([sim.seed, 31])))
    rends = [CameraRenderer(c, 11 + k, sim.style.thickness) for k, c in enumerate(sim.cameras)]
    encoded = [[cv2.imencode(".jpg", r.frame(sim.truth[t], sim.shoulder[t], float(gain[t])), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])[1]
                for r in rends] for t in range(frames)]

    def source(f: int) -> list[np.ndarray]:
        return [cv2.imdecode(e, cv2.IMREAD_COLOR) for e in encoded[f]]

    T = sim.truth[:frames]
    cfg = L.LimbFitConfig()
    t0 = time.perf_counter()
    evidence = L.LimbEvidence.learn(source, frames, cfg)
    t_background = time.perf_counter() - t0
    t0 = time.perf_counter()
    redetections = 0
    if from_truth:
        model = L.LimbModel(float(np.linalg.norm(T[0, 1] - T[0, 0])), float(np.linalg.norm(T[0, 2] - T[0, 1])))
        evidence.skin = L.learn_limb_colour(source(0), sim.cameras, T[0], model, evidence.skin, cfg.min_skin_sum)
        tracker = L.LimbTracker(sim.cameras, model, T[0], evidence, cfg)
        est = np.stack([tracker.step(source(f)) for f in range(frames)])
        redetections = tracker.redetections
    else:
        est = L.track_limb(source, sim.cameras, frames, config=cfg, evidence=evidence)
    dt = time.perf_counter() - t0
    err = np.linalg.norm(est - T, axis=2)
    rmse = np.sqrt(np.nanmean(err**2, axis=0))
    return {"elbow_rmse_cm": 100 * rmse[0], "wrist_rmse_cm": 100 * rmse[1], "hand_rmse_cm": 100 * rmse[2],
            "wrist_median_cm": 100 * float(np.nanmedian(err[:, 1])), "wrist_max_cm": 100 * float(np.nanmax(err[:, 1])),
            "elbow_max_cm": 100 * float(np.nanmax(err[:, 0])),
            "frames_over_5cm": float(np.sum(err[:, 1] > 0.05)), "redetections": float(redetections),
            "frames_per_s_incl_decode": frames / dt, "background_s": t_background,
            "rig_distance_m": float(np.linalg.norm(wc.rig_centre(sim.cameras) - wc.workspace_centre()))}


def limb_dataset_accuracy(data: str, detected: str) -> list[dict]:
    """Per test sequence of a simulated workcell dataset (``actrec simulate workcell --out DATA``), the RMSE
    of the joints detected from its video (``actrec detect DATA/<id> --out DETECTED``) and of the
    simulator's own ``limb3d.csv`` (the modelled tracker noise), both against the noise-free joints,
    which are simulated again from the dataset's manifest (seed, plan)."""
    import json
    from pathlib import Path

    from ..formats import load_package
    from ..sim import workcell as wc

    data_dir, det_dir = Path(data), Path(detected)
    manifest_path = data_dir / "manifest.json"
    if not manifest_path.exists():
        raise SystemExit(f"{manifest_path}: not found (limb-dataset needs a simulated workcell dataset)")
    man = json.loads(manifest_path.read_text())
    if man.get("scenario") != "workcell":
        raise SystemExit(f"{manifest_path}: scenario {man.get('scenario')!r}, expected 'workcell'")
    frames_of = {s["id"]: s for s in man["sequences"]}
    rows = []
    for entry in wc.dataset_plan(int(man["seed"]), bool(man.get("small", False))):
        sid = entry["id"]
        if entry["split"] != "test" or not (det_dir / sid / "limb3d.csv").exists():
            continue
        sim = wc.simulate_sequence(entry["seed"], entry["person"], entry["split"], frames_of[sid]["frames"], sequence_id=sid,
                                   disturbances=entry["disturbances"], person_seed=int(man["seed"]), video=False)
        row = {"id": sid, "rig_distance_m": float(np.linalg.norm(wc.rig_centre(sim.cameras) - wc.workspace_centre())),
               "disturbances": frames_of[sid].get("disturbance_kinds", [])}
        for name, joints in (("video", load_package(det_dir / sid).limb.joints), ("simulator", sim.limb.joints)):
            err = np.linalg.norm(joints - sim.truth, axis=2)
            rmse = 100 * np.sqrt(np.nanmean(err**2, axis=0))
            row[name] = {"elbow_rmse_cm": rmse[0], "wrist_rmse_cm": rmse[1], "hand_rmse_cm": rmse[2],
                         "wrist_median_cm": 100 * float(np.nanmedian(err[:, 1])), "wrist_max_cm": 100 * float(np.nanmax(err[:, 1]))}
        rows.append(row)
    return rows


def resolution_accuracy(person: str, task: str, repetition: int, size: tuple[int, int], seed: int = 4, frames: int = 75,
                        native: bool = False, object_width: Optional[int] = None) -> dict[str, float]:
    """Hand and objects from a package rendered at ``size`` through the pipeline (see the module docstring).

    Errors are in units of a 320-px-wide image's pixels (native error x 320 / width); visible, kept
    and found use :func:`hand_accuracy`'s and :func:`object_accuracy`'s thresholds in those units.
    ``native``: hand and objects at the video's own size; ``object_width``: the objects at up to this
    width (default: the pipeline's).
    """
    import shutil
    import tempfile
    from pathlib import Path

    from ..formats import load_package, write_package
    from ..sim import tabletop as tt
    from ..sim.tabletop_render import VIDEO_QUALITY, render_frames, write_templates
    from ..video import FrameWriter
    from .pipeline import OBJECT_WIDTH, WORK_WIDTH, detect_observations

    sim = tt.simulate_sequence(seed, person, task, repetition, video=True, image_size=size)
    n = min(frames, sim.frame_count)
    unit = size[0] / tt.IMAGE_WIDTH  # native pixels per 320-px-wide pixel
    meta = sim.meta.model_copy(deep=True)
    meta.frame_count, meta.objects, meta.hand = n, None, None
    tmp = Path(tempfile.mkdtemp(prefix="actrec-resolution-"))
    try:
        pkg = tmp / sim.id
        visible: dict[str, np.ndarray] = {}
        yy, xx = np.ogrid[:size[1], :size[0]]
        for cam in meta.cameras:
            visible[cam.id] = np.zeros(n, bool)
            truth = sim.hand_uv_true[cam.id]
            with FrameWriter(pkg / cam.video, meta.fps, cam.width, cam.height, quality=VIDEO_QUALITY) as w:
                for f, (frame, mask) in zip(range(n), render_frames(sim, cam.id, hand_mask=True)):
                    w.write(frame)
                    visible[cam.id][f] = _hand_pixels_near(mask, truth[f], xx, yy, 6.0 * unit) >= 10 * unit * unit
        write_templates(pkg / "templates", sim.texture_seed, sim.cameras, sim.person)
        write_package(pkg, meta)
        t0 = time.perf_counter()
        det = detect_observations(load_package(pkg), work_width=None if native else WORK_WIDTH,
                                  object_width=None if native else (object_width or OBJECT_WIDTH))
        seconds = time.perf_counter() - t0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    errs, found, total = [], 0, 0
    for cam in meta.cameras:
        err = np.hypot(*(det.hand.for_camera(cam.id)[:n] - sim.hand_uv_true[cam.id][:n]).T) / unit
        errs.append(np.where(np.isfinite(err), err, np.inf)[visible[cam.id]])
        truth_rows = sim.objects.per_frame(cam.id, sim.frame_count)[:n]
        detected = det.objects.per_frame(cam.id, n)
        for f in range(n):
            for t in truth_rows[f]:
                total += 1
                d = [np.hypot(o.x - t.x, o.y - t.y) / unit for o in detected[f] if o.type == t.type]
                found += bool(d) and min(d) <= 5.0
    e = np.concatenate(errs)
    return {"width": size[0], "height": size[1], "frames": n, "visible": int(len(e)), "median_px": float(np.median(e)),
            "kept": float(np.mean(e <= 8.0)), "object_frames": total, "objects_found": found / max(total, 1),
            "detect_s": seconds, "frames_per_s": 4 * n / seconds}


def hand_dataset_accuracy(detected: str, seed: int = 1) -> list[dict]:
    """Per detected tabletop package under ``detected``: the hand against the simulator's truth (module docstring)."""
    from pathlib import Path

    from ..formats import load_package
    from ..sim import tabletop as tt

    rows = []
    for d in sorted(Path(detected).glob("tabletop-*")):
        if not (d / "sequence.json").exists():
            continue
        try:
            _, person, task, rep = d.name.split("-")
            rep_n = int(rep)
        except ValueError:
            continue  # not a simulator sequence id
        pkg = load_package(d, check_videos=False)
        if pkg.hand is None or not pkg.meta.cameras:
            continue
        size = (pkg.meta.cameras[0].width, pkg.meta.cameras[0].height)
        sim = tt.simulate_sequence(seed, person, task, rep_n, video=False, image_size=size)
        unit = size[0] / tt.IMAGE_WIDTH
        errs = []
        for cam in pkg.meta.camera_ids:
            e = np.hypot(*(pkg.hand.for_camera(cam) - sim.hand_uv_true[cam]).T) / unit
            errs.append(np.where(np.isfinite(e), e, np.inf))
        e = np.concatenate(errs)
        rows.append({"id": d.name, "frames": int(len(e)), "median_px": float(np.median(e)), "within_8px": float(np.mean(e <= 8.0)), "errors": e})
    return rows


def _parse_spec(ap: argparse.ArgumentParser, command: str, spec: str) -> tuple[str, str, int]:
    """``PERSON:TASK:REPETITION`` of the pooled commands."""
    try:
        person, task, rep = spec.split(":")
        return person, task, int(rep)
    except ValueError:
        ap.error(f"{command}: {spec!r} is not PERSON:TASK:REPETITION")
        raise  # ap.error exits; this keeps the type checker content


def _add_sequence_args(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """PERSON TASK REPETITION [--seed] [--frames] of the single-sequence commands."""
    p.add_argument("person")
    p.add_argument("task")
    p.add_argument("repetition", type=int)
    p.add_argument("--seed", type=int, default=4)
    p.add_argument("--frames", type=int, default=10**9)
    return p


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="vision accuracy against simulator truth")
    sub = ap.add_subparsers(dest="what", required=True)
    h = _add_sequence_args(sub.add_parser("hand"))
    h.add_argument("--no-fuse", action="store_true", help="each camera's track on its own (no correction across the calibrated views)")
    hp = sub.add_parser("hand-pool", help="hand figures pooled over several sequences, given as PERSON:TASK:REPETITION")
    hp.add_argument("specs", nargs="+")
    hp.add_argument("--seed", type=int, default=4)
    hp.add_argument("--no-fuse", action="store_true")
    o = _add_sequence_args(sub.add_parser("objects"))
    o.add_argument("--sift-every", type=int, default=15)
    o.add_argument("--generic", action="store_true", help="the generic frontal templates instead of the view templates")
    o.add_argument("--no-fuse", action="store_true", help="each camera on its own (no correction across the calibrated views)")
    op = sub.add_parser("objects-pool", help="object figures pooled over several sequences, given as PERSON:TASK:REPETITION")
    op.add_argument("specs", nargs="+")
    op.add_argument("--seed", type=int, default=4)
    op.add_argument("--no-fuse", action="store_true")
    rz = _add_sequence_args(sub.add_parser("resolution", help="the tabletop pipeline on a package rendered at another image size"))
    rz.add_argument("--size", required=True, metavar="WxH", help="e.g. 640x480 (4:3)")
    rz.add_argument("--native", action="store_true", help="process the videos at their own size, not the front end's working width")
    rz.add_argument("--object-width", type=int, default=None, help="recognise the objects at up to this width (default: the pipeline's)")
    rz.set_defaults(frames=75)
    hd = sub.add_parser("hand-dataset", help="detected tabletop packages' hand2d.csv against the simulator's true hand")
    hd.add_argument("--detected", required=True, help="a folder of detected packages (e.g. video_recognition's DIR/detected)")
    hd.add_argument("--seed", type=int, default=1, help="the seed the sequences were simulated with")
    l = sub.add_parser("limb")
    l.add_argument("person")
    l.add_argument("--seed", type=int, default=5)
    l.add_argument("--frames", type=int, default=80)
    l.add_argument("--from-truth", action="store_true")
    l.add_argument("--distance", type=float, default=None, help="rig distance in metres (default: the sequence's random viewpoint)")
    ld = sub.add_parser("limb-dataset", help="detected limb3d.csv of a simulated workcell dataset's test sequences against the truth")
    ld.add_argument("--data", required=True, help="the simulated dataset (with manifest.json)")
    ld.add_argument("--detected", required=True, help="where `actrec detect` wrote the packages")
    a = ap.parse_args(argv)
    if a.what == "hand":
        res = hand_accuracy(a.person, a.task, a.repetition, a.seed, a.frames, fuse=not a.no_fuse)
        for cam, r in res.items():
            print(f"{cam}: visible {r['visible']}  median {r['median_px']:.2f} px  p90 {r['p90_px']:.2f} px  "
                  f"kept {100 * r['kept']:.1f} %  >20 px {r['far_frames']}  |  clearly visible {r['clear']}: "
                  f"median {r['median_clear_px']:.2f} px  kept {100 * r['kept_clear']:.1f} %")
        print(f"mean over cameras: median {np.mean([r['median_px'] for r in res.values()]):.2f} px, "
              f"kept {100 * np.mean([r['kept'] for r in res.values()]):.1f} %")
    elif a.what == "hand-pool":
        errs = []
        for spec in a.specs:
            person, task, rep = _parse_spec(ap, "hand-pool", spec)
            for cam, r in hand_accuracy(person, task, rep, a.seed, fuse=not a.no_fuse).items():
                e = r["errors"][r["visible_mask"]]
                errs.append(np.where(np.isfinite(e), e, np.inf))
                print(f"{spec} {cam}: median {r['median_px']:.2f} px  kept {100 * r['kept']:.1f} %", flush=True)
        e = np.concatenate(errs)
        print(f"pooled over {len(e)} visible frames: median {np.median(e):.2f} px  within 3 px {100 * np.mean(e <= 3):.1f} %  "
              f"kept {100 * np.mean(e <= 8):.1f} %  > 20 px {100 * np.mean(np.isfinite(e) & (e > 20)):.1f} %  "
              f"untracked {100 * np.mean(~np.isfinite(e)):.1f} %")
    elif a.what == "objects":
        res = object_accuracy(a.person, a.task, a.repetition, a.seed, a.frames, a.sift_every, a.generic, not a.no_fuse)
        for cam, r in res.items():
            print(f"{cam}: object-frames {r['object_frames']}  found within 5 px {r['found']} ({100 * r['found_share']:.1f} %)  "
                  f"false rows {r['false_rows']}  events on time {r['events_on_time']}/{r['events']}  "
                  f"{r['objects_frames_per_s']:.0f} frames/s" + (f"  missed: {', '.join(r['event_misses'])}" if r["event_misses"] else ""))
        tot = sum(r["object_frames"] for r in res.values())
        print(f"all cameras: found {100 * sum(r['found'] for r in res.values()) / max(tot, 1):.1f} % of {tot} object-frames, "
              f"events on time {sum(r['events_on_time'] for r in res.values())}/{sum(r['events'] for r in res.values())}")
    elif a.what == "objects-pool":
        tot = found = false = events = on_time = 0
        for spec in a.specs:
            person, task, rep = _parse_spec(ap, "objects-pool", spec)
            res = object_accuracy(person, task, rep, a.seed, fuse=not a.no_fuse)
            for cam, r in res.items():
                tot, found, false = tot + r["object_frames"], found + r["found"], false + r["false_rows"]
                events, on_time = events + r["events"], on_time + r["events_on_time"]
                print(f"{spec} {cam}: found {100 * r['found_share']:.1f} % of {r['object_frames']}  false rows {r['false_rows']}  "
                      f"events on time {r['events_on_time']}/{r['events']}" + (f"  missed: {', '.join(r['event_misses'])}" if r["event_misses"] else ""),
                      flush=True)
        print(f"pooled: found {100 * found / max(tot, 1):.1f} % of {tot} object-frames, false rows {false}, events on time {on_time}/{events}")
    elif a.what == "resolution":
        from ..sim.tabletop import parse_image_size

        try:
            size = parse_image_size(a.size)
        except ValueError as e:
            ap.error(f"--size: {e}")
        r = resolution_accuracy(a.person, a.task, a.repetition, size, a.seed, a.frames, a.native, a.object_width)
        how = " (native size)" if a.native else (f" (objects at up to {a.object_width} px)" if a.object_width else "")
        print(f"{r['width']}x{r['height']}, {r['frames']} frames x 4 cameras{how}: "
              f"hand median {r['median_px']:.2f} px, kept {100 * r['kept']:.1f} % of {r['visible']} visible "
              f"(pixels of a 320-px-wide image); objects found within 5 px {100 * r['objects_found']:.1f} % of {r['object_frames']}; "
              f"detection {r['detect_s']:.1f} s ({r['frames_per_s']:.1f} camera-frames/s)")
    elif a.what == "hand-dataset":
        rows = hand_dataset_accuracy(a.detected, a.seed)
        if not rows:
            raise SystemExit(f"{a.detected}: no detected tabletop package with a hand2d.csv")
        for r in rows:
            print(f"{r['id']}: {r['frames']} camera-frames, median {r['median_px']:.2f} px, within 8 px {100 * r['within_8px']:.1f} %")
        e = np.concatenate([r["errors"] for r in rows])
        print(f"pooled over {len(rows)} packages, {len(e)} camera-frames: median {np.median(e):.2f} px, within 8 px {100 * np.mean(e <= 8):.1f} %")
    elif a.what == "limb-dataset":
        rows = limb_dataset_accuracy(a.data, a.detected)
        if not rows:
            raise SystemExit(f"{a.detected}: no detected test packages of {a.data}")
        for r in rows:
            v, s = r["video"], r["simulator"]
            print(f"{r['id']} {r['rig_distance_m']:.2f} m {','.join(r['disturbances']) or '-'}: video elbow {v['elbow_rmse_cm']:.2f} "
                  f"wrist {v['wrist_rmse_cm']:.2f} (median {v['wrist_median_cm']:.2f}, max {v['wrist_max_cm']:.1f}) hand {v['hand_rmse_cm']:.2f} cm"
                  f" | simulator limb3d.csv elbow {s['elbow_rmse_cm']:.2f} wrist {s['wrist_rmse_cm']:.2f} cm", flush=True)
        for name in ("video", "simulator"):
            w = np.array([r[name]["wrist_rmse_cm"] for r in rows])
            e = np.array([r[name]["elbow_rmse_cm"] for r in rows])
            print(f"{name}: {len(rows)} sequences, wrist RMSE median {np.median(w):.2f} cm (<= 2 cm in {int(np.sum(w <= 2))}), "
                  f"elbow RMSE median {np.median(e):.2f} cm (<= 3 cm in {int(np.sum(e <= 3))}), both in {int(np.sum((w <= 2) & (e <= 3)))}")
    else:
        r = limb_accuracy(a.person, a.seed, a.frames, a.from_truth, a.distance)
        print("  ".join(f"{k} {v:.2f}" for k, v in r.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
