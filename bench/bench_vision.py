"""Vision front-end speed on simulator renders, decoding timed separately.

    python bench/bench_vision.py [--frames 300] [--limb-frames 60]

1. Hand detection + tracking (core.vision.hand_tracker) per camera frame at
   320x240, on one core, over frames already decoded into memory: the causal
   tracker (HandTracker.step), its backward pass and the joint path over the
   clip (smoothed_track), as the pipeline runs them; once per video the
   static scene is learnt (median_scene), reported separately and amortised.
   Beside it the baseline of MJPG decoding the same frames (what reading the
   video costs) and the bare full-frame skin mask (lookup table + morphology
   + connected components).  Target: >= 1,000 frames/s.  The ratio of the
   tracking rate to the decode rate is printed too: it stays put when the
   machine is faster or slower (0.31-0.47x over eight sessions).
   The same sequence rendered at 640x480: tracked at the front end's
   working width (each frame reduced to 320x240 first, the reduction
   timed with it; core.vision.pipeline.WorkingScale) against tracked at its
   own size.
2. Object recognition per full-search frame: generic templates (reference) and the view templates the pipeline uses (no target).
3. 3D limb pose fitting (core.vision.limb3d), both hypotheses, three
   640x480 views per frame, frames in memory; beside it the decoding of the
   three views.  Target: >= 14 frames/s.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

cv2.setNumThreads(1)  # per-core figures


def _rate(n: int, seconds: float) -> float:
    return n / seconds if seconds > 0 else float("inf")


def _best_tracking_time(frames: list, scene: np.ndarray, width: int, height: int, repeat: int, prepare=None) -> float:
    """Best of ``repeat`` runs of what the pipeline does per video: causal steps, backward pass, joint path
    (``prepare``: applied to each frame inside the timing, e.g. the reduction to the working width)."""
    from core.vision.hand_tracker import HandTracker

    best = None
    for _ in range(repeat):
        tracker = HandTracker(width, height, scene=scene)
        t0 = time.perf_counter()
        for fr in frames:
            tracker.step(fr if prepare is None else prepare(fr))
        tracker.finish()
        tracker.smoothed_track(len(frames))
        dt = time.perf_counter() - t0
        best = dt if best is None else min(best, dt)
    return best


def bench_hand(frames_n: int) -> None:
    from core.sim import tabletop as tt
    from core.sim.tabletop_render import VIDEO_QUALITY, render_frames
    from core.vision.hand_tracker import scene_sample_frames
    from core.vision.objects import SiftObjectRecognizer, camera_recognizer
    from core.vision.skin import AdaptiveSkinModel, clean_mask, find_blobs, median_scene
    from core.sim.tabletop_render import template_image, view_templates

    sim = tt.simulate_sequence(4, "p1", "prepare_tea", 1, video=True)
    encoded, frames = [], []
    for f, fr in enumerate(render_frames(sim, "cam2")):
        if f >= frames_n:
            break
        ok, enc = cv2.imencode(".jpg", fr, [cv2.IMWRITE_JPEG_QUALITY, VIDEO_QUALITY])
        encoded.append(enc)
    t0 = time.perf_counter()
    for enc in encoded:
        frames.append(cv2.imdecode(enc, cv2.IMREAD_COLOR))
    t_decode = time.perf_counter() - t0
    n = len(frames)

    model = AdaptiveSkinModel()
    model.lookup_table()
    t0 = time.perf_counter()
    for fr in frames:
        find_blobs(clean_mask(model.mask(fr)), 23)
    t_mask = time.perf_counter() - t0

    t0 = time.perf_counter()
    scene = median_scene([frames[i] for i in scene_sample_frames(n)], AdaptiveSkinModel())
    t_scene = time.perf_counter() - t0

    best = _best_tracking_time(frames, scene, 320, 240, repeat=3)

    # the views correcting each other's hand, on the simulator's four tracks (the cost does not depend on the pixels)
    from core.vision.hand_views import fuse_hand_views
    tracks = {c: sim.hand_uv_true[c][:n] + 3.0 for c in sim.cameras}
    t0 = time.perf_counter()
    for _ in range(10):
        fuse_hand_views(tracks, sim.cameras)
    t_fuse = (time.perf_counter() - t0) / 10

    generic = {t: template_image(t, sim.texture_seed) for t in sim.object_types}
    rec = SiftObjectRecognizer(generic)
    k = min(n, 10)
    t0 = time.perf_counter()
    for fr in frames[:k]:
        rec.detect(fr)
    t_sift = time.perf_counter() - t0
    # what the pipeline runs on a full-search frame: the camera's view templates (SIFT 3x + NCC), generic ones as fallback
    views = view_templates(sim.texture_seed, sim.cameras, sim.person)["cam2"]
    view_rec = camera_recognizer({**generic, **views}, views.keys(), generic)
    t0 = time.perf_counter()
    for fr in frames[:k]:
        view_rec.detect(fr)
    t_view = time.perf_counter() - t0

    print(f"hand tracking, 320x240, {n} frames, 1 thread:")
    print(f"  baseline  MJPG-quality JPEG decode      {_rate(n, t_decode):8.0f} frames/s")
    print(f"  baseline  skin mask + morphology + CC   {_rate(n, t_mask):8.0f} frames/s")
    print(f"  once      static scene (median of {len(scene_sample_frames(n))} frames) {1000 * t_scene:8.1f} ms per video")
    print(f"  measured  step + backward pass + joint path (best of 3) {_rate(n, best):8.0f} frames/s   target >= 1000")
    print(f"  ratio     tracking / JPEG decode (how the machine's speed cancels out) {t_decode / best:8.2f}x")
    print(f"  measured  the same with the scene learning of this video {_rate(n, best + t_scene):8.0f} frames/s")
    print(f"  measured  the {len(tracks)} views' tracks corrected by each other (hand_views) {_rate(n, t_fuse):8.0f} frames/s of all views")
    print(f"  reference SIFT objects, generic templates (2x)      {_rate(k, t_sift):8.1f} frames/s")
    print(f"  measured  objects full search, view templates (SIFT 3x + NCC) {_rate(k, t_view):8.2f} frames/s "
          f"(the pipeline runs it every 15th frame; presence checks between cost ~1 ms)")


def bench_hand_640(frames_n: int) -> None:
    """Hand tracking of a 640x480 video: reduced to the working width first vs at its own size."""
    from core.sim import tabletop as tt
    from core.sim.tabletop_render import VIDEO_QUALITY, render_frames
    from core.vision.hand_tracker import scene_sample_frames
    from core.vision.pipeline import WorkingScale
    from core.vision.skin import AdaptiveSkinModel, median_scene

    sim = tt.simulate_sequence(4, "p1", "prepare_tea", 1, video=True, image_size=(640, 480))
    frames = []
    for f, fr in enumerate(render_frames(sim, "cam2")):
        if f >= frames_n:
            break
        frames.append(cv2.imdecode(cv2.imencode(".jpg", fr, [cv2.IMWRITE_JPEG_QUALITY, VIDEO_QUALITY])[1], cv2.IMREAD_COLOR))
    n = len(frames)
    rates = {}
    for name, ws in (("reduced to 320x240", WorkingScale.for_size(640, 480)), ("at its own size", WorkingScale.for_size(640, 480, None))):
        scene = median_scene([ws.frame(frames[i]) for i in scene_sample_frames(n)], AdaptiveSkinModel())
        rates[name] = _rate(n, _best_tracking_time(frames, scene, ws.width, ws.height, repeat=2, prepare=ws.frame))
    print(f"hand tracking, 640x480 video, {n} frames, 1 thread (step + backward pass + joint path, best of 2):")
    for name, r in rates.items():
        print(f"  measured  {name:<22} {r:8.0f} frames/s")
    print(f"  ratio     reduced / own size          {rates['reduced to 320x240'] / rates['at its own size']:8.2f}x")


def bench_limb(frames_n: int) -> None:
    from core.sim import workcell as wc
    from core.sim.workcell_render import JPEG_QUALITY, CameraRenderer, lighting_gain
    from core.vision import limb3d as L

    sim = wc.simulate_sequence(5, "p3", "test", max(frames_n, 20), video=True)
    gain = lighting_gain(frames_n, np.random.default_rng(np.random.SeedSequence([sim.seed, 31])))
    rends = [CameraRenderer(c, 11 + k, sim.style.thickness) for k, c in enumerate(sim.cameras)]
    encoded = []
    for t in range(frames_n):
        encoded.append([cv2.imencode(".jpg", r.frame(sim.truth[t], sim.shoulder[t], float(gain[t])), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])[1]
                        for r in rends])
    t0 = time.perf_counter()
    frames = [[cv2.imdecode(e, cv2.IMREAD_COLOR) for e in views] for views in encoded]
    t_decode = time.perf_counter() - t0
    T = sim.truth
    cfg = L.LimbFitConfig()
    t0 = time.perf_counter()
    evidence = L.LimbEvidence.learn(lambda f: frames[f], frames_n, cfg)
    t_background = time.perf_counter() - t0
    model = L.LimbModel(float(np.linalg.norm(T[0, 1] - T[0, 0])), float(np.linalg.norm(T[0, 2] - T[0, 1])))
    best = None
    for _ in range(2):
        tracker = L.LimbTracker(sim.cameras, model, T[0], evidence, cfg)
        t0 = time.perf_counter()
        for views in frames:
            tracker.step(views)
        dt = time.perf_counter() - t0
        best = dt if best is None else min(best, dt)
    t0 = time.perf_counter()
    ev = evidence.frame(frames[0], L.limb_roi(sim.cameras, [T[0]], cfg.roi_margin_px))
    for views in frames:
        ev = evidence.frame(views, L.limb_roi(sim.cameras, [T[0]], cfg.roi_margin_px))
    t_evidence = time.perf_counter() - t0
    print(f"3D limb pose, 3 views 640x480, {frames_n} frames, 2 hypotheses, 1 thread:")
    print(f"  baseline  JPEG decode of the 3 views    {_rate(frames_n, t_decode):8.1f} frames/s")
    print(f"  part      limb probability (ROI) alone  {_rate(frames_n, t_evidence):8.1f} frames/s")
    print(f"  measured  evidence + fit + WTA (best 2) {_rate(frames_n, best):8.1f} frames/s   target >= 14")
    print(f"  ratio     fit / JPEG decode of the 3 views   {t_decode / best:8.3f}x")
    print(f"  once      background from {cfg.background_frames} frames      {t_background:8.2f} s")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--limb-frames", type=int, default=60)
    args = ap.parse_args()
    bench_hand(args.frames)
    bench_hand_640(args.frames)
    bench_limb(args.limb_frames)
    return 0


if __name__ == "__main__":
    sys.exit(main())
