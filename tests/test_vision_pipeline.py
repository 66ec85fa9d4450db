"""The vision pipeline on short rendered packages: validation errors naming the camera, and detection accuracy.

The packages are cut from the simulators' renders (first frames only) so the
tests stay short; the full-length figures are in docs/results/vision.md.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from core.formats import FormatError, load_package, write_package
from core.video import FrameWriter
from core.vision.pipeline import detect_observations, detect_package, open_camera_videos

N_TABLETOP = 75
#: share of the visible frames of the clip tracked within 8 px, measured (docs/results/vision.md)
KEPT_MEASURED = 0.98


def _short_tabletop(root: Path, n: int = N_TABLETOP):
    from core.sim import tabletop as tt
    from core.sim.tabletop_render import render_frames, write_templates

    sim = tt.simulate_sequence(4, "p1", "prepare_tea", 1, video=True)
    meta = sim.meta.model_copy(deep=True)
    meta.frame_count = n
    meta.objects = None
    meta.hand = None
    pkg = root / sim.id
    truth_masks = {}
    for cam in meta.cameras:
        with FrameWriter(pkg / cam.video, meta.fps, cam.width, cam.height, quality=85) as w:
            masks = []
            for f, (frame, mask) in enumerate(render_frames(sim, cam.id, hand_mask=True)):
                if f >= n:
                    break
                w.write(frame)
                masks.append(mask)
        truth_masks[cam.id] = masks
    write_templates(pkg / "templates", sim.texture_seed, sim.cameras, sim.person)  # view templates, as a user crops them
    write_package(pkg, meta)
    return pkg, sim, truth_masks


@pytest.fixture(scope="module")
def short_tabletop(tmp_path_factory):
    return _short_tabletop(tmp_path_factory.mktemp("vision_tabletop"))


def _copy(pkg: Path, tmp: Path) -> Path:
    dst = tmp / "copy"
    shutil.copytree(pkg, dst)
    return dst


def _edit_meta(pkg: Path, fn) -> None:
    meta = json.loads((pkg / "sequence.json").read_text())
    fn(meta)
    (pkg / "sequence.json").write_text(json.dumps(meta))


def test_camera_without_video_is_named(short_tabletop, tmp_path):
    pkg = _copy(short_tabletop[0], tmp_path)
    _edit_meta(pkg, lambda m: m["cameras"][1].pop("video"))
    with pytest.raises(FormatError, match="camera 'cam2' is listed without its video"):
        open_camera_videos(load_package(pkg))


def test_unreadable_video_is_named(short_tabletop, tmp_path):
    pkg = _copy(short_tabletop[0], tmp_path)
    (pkg / "cam3.avi").write_bytes(b"this is not a video")
    with pytest.raises(FormatError, match="unreadable video of camera 'cam3'"):
        open_camera_videos(load_package(pkg))


def test_wrong_resolution_is_named(short_tabletop, tmp_path):
    pkg = _copy(short_tabletop[0], tmp_path)
    with FrameWriter(pkg / "cam1.avi", 15.0, 160, 120) as w:
        for _ in range(N_TABLETOP):
            w.write(np.zeros((120, 160, 3), np.uint8))
    with pytest.raises(FormatError, match=r"camera 'cam1': the video is 160x120, sequence.json says 320x240"):
        open_camera_videos(load_package(pkg))


def test_wrong_frame_count_is_named(short_tabletop, tmp_path):
    pkg = _copy(short_tabletop[0], tmp_path)
    _edit_meta(pkg, lambda m: m.__setitem__("frame_count", N_TABLETOP + 5))
    with pytest.raises(FormatError, match=rf"camera 'cam1': the video has {N_TABLETOP} frames, sequence.json says frame_count {N_TABLETOP + 5}"):
        open_camera_videos(load_package(pkg))


def test_missing_video_file_is_named(short_tabletop, tmp_path):
    pkg = _copy(short_tabletop[0], tmp_path)
    (pkg / "cam4.avi").unlink()
    with pytest.raises(FormatError, match="cam4"):
        open_camera_videos(load_package(pkg, check_videos=False))


@pytest.fixture(scope="module")
def detected_tabletop(short_tabletop, tmp_path_factory):
    pkg_dir, sim, masks = short_tabletop
    out = detect_package(pkg_dir, tmp_path_factory.mktemp("vision_detected"))
    return out, load_package(out), sim, masks


def _hand_figures(pkg, sim, masks):
    """Median error (px) over visible+tracked frames, the tracked share of the visible frames, their number,
    and the share of visible frames tracked within 8 px (the track is "kept")."""
    errs, visible, tracked = [], 0, 0
    yy, xx = np.ogrid[:240, :320]
    for cam in pkg.meta.camera_ids:
        xy = pkg.hand.for_camera(cam)
        truth = sim.hand_uv_true[cam][:N_TABLETOP]
        for f in range(N_TABLETOP):
            u, v = truth[f]
            if ((((xx - u) ** 2 + (yy - v) ** 2) <= 36) & (masks[cam][f] > 0)).sum() < 10:
                continue  # the hand is hidden (by a held object) or out of view
            visible += 1
            if np.all(np.isfinite(xy[f])):
                tracked += 1
                errs.append(float(np.hypot(*(xy[f] - truth[f]))))
    return float(np.median(errs)), tracked / max(visible, 1), visible, float(np.sum(np.array(errs) <= 8.0)) / max(visible, 1)


def test_tabletop_detection_from_video(detected_tabletop):
    """Hand and objects detected from the rendered MJPG video of a short sequence (regression level)."""
    out, pkg, sim, masks = detected_tabletop
    assert pkg.hand is not None and pkg.objects is not None
    assert (out / "hand2d.csv").is_file() and (out / "objects.csv").is_file() and (out / "cam1.avi").exists()
    median, tracked, visible, kept = _hand_figures(pkg, sim, masks)
    assert visible > 200
    # measured on this clip (docs/results/vision.md): a position in every visible frame (the resting hand of
    # the first frames included), median 2.73 px, within 8 px in 98 % of them (3.51 px, 85 % before the
    # calibrated views corrected each other's hand)
    assert tracked >= 0.98
    assert median < 3.0
    assert kept >= KEPT_MEASURED - 0.02


def _object_hits(pkg, sim, frame: int = 10) -> tuple[int, int]:
    """Standing objects found within 5 px of where the simulator puts them, and how many stand there."""
    found = total = 0
    for cam in pkg.meta.camera_ids:
        rows = pkg.objects.for_camera(cam)
        ref = sim.objects.for_camera(cam)
        for typ in sim.object_types:
            sel = (ref.type == typ) & (ref.frame == frame)
            if not sel.any():
                continue
            total += 1
            mine = (rows.type == typ) & (rows.frame == frame)
            if mine.any() and np.linalg.norm(rows.xywh[mine][0, :2] - ref.xywh[sel][0, :2]) <= 5.0:
                found += 1
    return found, total


def test_tabletop_objects_meet_target(detected_tabletop):
    """Issue 5: >= 95 % of the object-frames found within 5 px (view templates, SIFT + NCC, views fused)."""
    _, pkg, sim, _ = detected_tabletop
    found, total = _object_hits(pkg, sim)
    assert total >= 12 and found >= 0.95 * total


def test_tabletop_hand_meets_target(detected_tabletop):
    """Issue 5's hand target on this clip (met with the views correcting each other; not on the longer pool of
    docs/results/vision.md, where p2's bare forearm and the plant hide the hand in several views at once)."""
    _, pkg, sim, masks = detected_tabletop
    median, _, _, kept = _hand_figures(pkg, sim, masks)
    assert median <= 3.0 and kept >= 0.98


def test_the_views_correct_each_others_hand_and_the_cli_can_keep_them_apart(short_tabletop, detected_tabletop, tmp_path):
    """``actrec detect --no-fuse-views`` keeps each camera's track as tracked: on this clip those are kept in
    fewer frames than the tracks the calibrated views corrected (85 % against 98 %, docs/results/vision.md)."""
    from app.cli import main

    pkg_dir, sim, masks = short_tabletop
    assert main(["detect", str(pkg_dir), "--out", str(tmp_path), "--no-fuse-views"]) == 0
    apart = load_package(tmp_path / sim.id)
    _, fused, sim, masks = detected_tabletop
    m_apart, _, _, kept_apart = _hand_figures(apart, sim, masks)
    m_fused, _, _, kept_fused = _hand_figures(fused, sim, masks)
    assert kept_apart < kept_fused - 0.05 and m_apart > m_fused
    assert not all(np.allclose(apart.hand.for_camera(c), fused.hand.for_camera(c), equal_nan=True) for c in fused.meta.camera_ids)


def test_detect_observations_keeps_the_package_objects_csv(short_tabletop, tmp_path):
    """With the package's own objects.csv, only the hand is detected; objects stay as given."""
    pkg_dir, sim, _ = short_tabletop
    pkg = _copy(pkg_dir, tmp_path)
    shutil.rmtree(pkg / "templates")
    meta = load_package(pkg).meta
    meta.objects = "objects.csv"
    rows = sim.objects
    keep = rows.frame < N_TABLETOP
    from core.formats import ObjectTable

    table = ObjectTable(rows.frame[keep], rows.camera[keep], rows.object[keep], rows.type[keep], rows.xywh[keep])
    write_package(pkg, meta, objects=table)
    det = detect_observations(load_package(pkg))
    assert det.hand is not None
    assert len(det.objects) == len(table)


def test_tabletop_without_objects_or_templates_is_an_error(short_tabletop, tmp_path):
    pkg = _copy(short_tabletop[0], tmp_path)
    shutil.rmtree(pkg / "templates")
    with pytest.raises(FormatError, match="templates"):
        detect_observations(load_package(pkg))


def test_video_recognition_strips_observations_and_checks_repetitions(short_tabletop, tmp_path):
    """The video-vs-exact experiment recognises what a user uploads: videos and templates, no observations."""
    from core.vision.video_recognition import _without_observations, run

    pkg_dir, _sim, _ = short_tabletop
    bare = _without_observations(pkg_dir, tmp_path / "bare")
    pkg = load_package(bare)
    assert pkg.hand is None and pkg.objects is None
    assert (bare / "templates").is_dir() and all((bare / c.video).exists() for c in pkg.meta.cameras)
    with pytest.raises(ValueError, match="canonical-layout training repetitions"):
        run(tmp_path / "out", reps=(1, 4))


def test_video_recognition_can_detect_the_views_apart(short_tabletop, tmp_path, monkeypatch):
    """``--no-fuse-views`` reaches the detection (the before/after of docs/results/vision.md, hand round 6)."""
    import core.vision.video_recognition as vr

    seen = {}

    class Detected(Exception):
        pass

    def fake_detect(path, out, **kw):
        seen.update(kw)
        raise Detected

    monkeypatch.setattr(vr, "detect_package", fake_detect)
    pkg_dir, _sim, _ = short_tabletop
    for flag in (False, True):
        with pytest.raises(Detected):
            vr._variants(pkg_dir.parent, tmp_path / f"det{flag}", tmp_path / f"bare{flag}", pkg_dir, fuse_views=flag)
        assert seen == {"fuse_views": flag}


def test_video_recognition_will_not_mix_image_sizes(tmp_path):
    """A working folder simulated at one image size is not reused for another (its detections would be stale)."""
    from core.vision.video_recognition import _simulated

    d = _simulated(1, "p1", "water_plant", 4, tmp_path, video=False, image_size=(640, 480))
    assert load_package(d, check_videos=False).meta.cameras[0].width == 640
    assert _simulated(1, "p1", "water_plant", 4, tmp_path, video=False, image_size=(640, 480)) == d
    with pytest.raises(ValueError, match="simulated at 640x480, not 320x240"):
        _simulated(1, "p1", "water_plant", 4, tmp_path, video=False)


def test_working_scale_maps_pixels_and_calibration_consistently():
    from core.sim.tabletop import table_i_cameras
    from core.vision.pipeline import WorkingScale

    assert WorkingScale.for_size(320, 240).native and WorkingScale.for_size(400, 300).native
    assert WorkingScale.for_size(640, 480, work_width=None).native
    ws = WorkingScale.for_size(1280, 720)  # 16:9 keeps its aspect
    assert (ws.width, ws.height, ws.sx, ws.sy) == (320, 180, 4.0, 4.0)
    ws = WorkingScale.for_size(640, 480)
    assert ws.frame(np.zeros((480, 640, 3), np.uint8)).shape == (240, 320, 3)
    # a point projected by the working camera and mapped back is the native camera's projection
    cam = table_i_cameras(image_size=(640, 480))["cam1"]
    pts = np.array([[0.1, 0.05, 0.0], [-0.3, 0.2, 0.15]])
    np.testing.assert_allclose(ws.point_to_native(ws.camera(cam).project(pts)), cam.project(pts), atol=1e-9)
    # an image feature at native pixel x lands at the working pixel cv2.resize puts it on
    img = np.zeros((480, 640), np.float32)
    img[100:102, 300:302] = 1.0
    small = ws.frame(img)
    y, x = np.unravel_index(np.argmax(small), small.shape)
    np.testing.assert_allclose(ws.point_to_native(np.array([x, y], float)), [300.5, 100.5])


def test_a_640x480_package_is_detected_at_the_working_width_in_its_own_pixels():
    """The tabletop front end on a 640x480 render meets the 320x240 hand and object targets, in native pixels."""
    from core.vision.accuracy import resolution_accuracy

    r = resolution_accuracy("p1", "prepare_tea", 1, (640, 480), frames=40)
    # errors are in pixels of a 320-px-wide image: the output would be 2x off if it were left in working pixels
    assert r["median_px"] <= 3.0 and r["kept"] >= 0.98
    assert r["objects_found"] >= 0.95
