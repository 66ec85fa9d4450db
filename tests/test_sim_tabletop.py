"""The tabletop simulator (Li et al. III): packages, ground truth vs. motion, determinism, Table I cameras."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from core.formats import load_package, read_annotations
from core.geometry import vicinity_ellipse
from core.sim import tabletop as tt


@pytest.fixture(scope="module")
def tea_sim():
    return tt.simulate_sequence(7, "p1", "prepare_tea", 4, video=False)


def _package_tables_equal(sim, pkg):
    assert pkg.meta == sim.meta.model_copy(update={})
    a, b = sim.objects, pkg.objects
    assert len(a) == len(b)
    assert np.array_equal(a.frame, b.frame)
    assert list(a.camera) == list(b.camera) and list(a.object) == list(b.object) and list(a.type) == list(b.type)
    assert np.allclose(a.xywh, b.xywh, atol=1e-6)
    for cam in sim.hand.xy:
        assert np.allclose(sim.hand.xy[cam], pkg.hand.xy[cam], equal_nan=True, atol=1e-6)


def test_round_trip_without_loss(tmp_path, tea_sim):
    root = tt.write_sequence(tea_sim, tmp_path, video=False)
    pkg = load_package(root)
    _package_tables_equal(tea_sim, pkg)
    assert pkg.meta.frame_count == tea_sim.hand_xyz.shape[0]


def test_small_dataset_layout(tabletop_small):
    out, roots = tabletop_small
    manifest = json.loads((out / "manifest.json").read_text())
    entries = {e["id"]: e for e in manifest["sequences"]}
    assert len(roots) == len(entries) == 6
    assert {e["person"] for e in entries.values()} == {"p1", "p2"}
    assert {e["task"] for e in entries.values()} == set(tt.TASKS)
    assert any(e["canonical_layout"] for e in entries.values()) and not all(e["canonical_layout"] for e in entries.values())
    for root in roots:
        pkg = load_package(root)
        e = entries[pkg.id]
        assert e["cameras"] == ["cam1", "cam2", "cam3", "cam4"]
        ann = read_annotations(out / "annotations" / f"{pkg.id}.json", pkg.meta.frame_count)
        tasks = ann.layer("task")
        assert len(tasks) == 1 and tasks[0].label == e["task"]
        prims = ann.layer("primitive")
        assert tasks[0].start_frame == prims[0].start_frame and tasks[0].end_frame == max(p.end_frame for p in prims)
        assert pkg.id == f"tabletop-{e['person']}-{e['task']}-{e['repetition']:02d}"


def _rows(sim, cam, type_):
    m = (sim.objects.camera == cam) & (sim.objects.type == type_)
    return sim.objects.frame[m], sim.objects.xywh[m]


def test_take_ends_at_lift_off_and_put_at_release(tea_sim):
    sim = tea_sim
    prims = sim.annotations.layer("primitive")
    checked = 0
    for cam in tt.CAMERA_IDS:
        for lab in prims:
            if lab.label not in ("take", "put") or lab.object == "sugar":
                continue
            frames, _ = _rows(sim, cam, lab.object)
            present = np.zeros(sim.frame_count, bool)
            present[frames] = True
            i = sim.object_index(lab.object)
            if not np.all(present[~sim.object_held[:, i]]):
                continue  # out of this camera's view at some point
            e = lab.end_frame
            if lab.label == "take":
                assert present[e - 1] and not present[e], (cam, lab)
            else:
                assert not present[e - 1] and present[e], (cam, lab)
            checked += 1
    assert checked >= 8


def test_sugar_bowl_stays_and_pour_is_on_the_cup():
    sim = tt.simulate_sequence(2, "p2", "prepare_tea", 1, video=False)
    seq = [(l.label, l.object) for l in sim.annotations.layer("primitive")]
    assert seq[:5] == [("take", "cup"), ("put", "cup"), ("take", "tea"), ("pour", "cup"), ("put", "tea")]
    i = sim.object_index("sugar")
    assert not sim.object_held[:, i].any()
    for verb, obj in seq:
        if verb == "pour":
            assert obj == "cup"
        if verb == "water":
            assert obj == "plant"


def test_held_object_moves_with_the_hand(tea_sim):
    sim = tea_sim
    for type_ in ("cup", "tea"):
        i = sim.object_index(type_)
        held = sim.object_held[:, i]
        assert held.sum() > 10
        offset = sim.hand_xyz[held] - sim.object_base[held, i]
        assert np.allclose(offset, offset[0], atol=1e-9)
        travelled = np.linalg.norm(sim.object_base[held, i][-1] - sim.object_base[held, i][0])
        assert travelled > 0.02
        # standing still while not held
        free = ~held
        for run in np.split(np.nonzero(free)[0], np.nonzero(np.diff(np.nonzero(free)[0]) > 1)[0] + 1):
            assert np.allclose(sim.object_base[run, i], sim.object_base[run[0], i])


def test_hand_inside_vicinity_when_taking(tea_sim):
    """At lift-off the projected hand lies in the object's vicinity ellipse (Li et al. Eq. 2, beta = 3)."""
    sim = tea_sim
    for lab in sim.annotations.layer("primitive"):
        if lab.label != "take":
            continue
        for cam_id, cam in sim.cameras.items():
            frames, boxes = _rows(sim, cam_id, lab.object)
            k = np.nonzero(frames == lab.end_frame - 1)[0]
            if not len(k):
                continue
            x, y, w, h = boxes[k[0]]
            spec = sim.meta.camera(cam_id)
            a, b = vicinity_ellipse((x, y), max(w, h) / 2, 3.0, spec.focal_px, spec.tilt_deg, spec.principal_point)
            hx, hy = sim.hand_uv_true[cam_id][lab.end_frame - 1]
            assert ((hx - x) / a) ** 2 + ((hy - y) / b) ** 2 <= 1.0, (cam_id, lab)
        d0 = np.linalg.norm(sim.hand_xyz[lab.start_frame, :2] - sim.object_base[lab.start_frame, sim.object_index(lab.object), :2])
        d1 = np.linalg.norm(sim.hand_xyz[lab.end_frame - 1, :2] - sim.object_base[lab.end_frame - 1, sim.object_index(lab.object), :2])
        assert d1 < 0.12 and d1 < d0


def test_hand_noise_is_small_and_truth_kept(tea_sim):
    for cam, uv in tea_sim.hand_uv_true.items():
        noisy = tea_sim.hand.xy[cam]
        ok = np.all(np.isfinite(noisy), axis=1)
        assert ok.mean() > 0.95
        err = noisy[ok] - uv[ok]
        assert 0.5 * tt.HAND_NOISE_SIGMA_PX < err.std() < 2 * tt.HAND_NOISE_SIGMA_PX


def test_deterministic_files(tmp_path):
    a = tt.write_sequence(tt.simulate_sequence(5, "p2", "prepare_coffee", 6, video=False), tmp_path / "a", video=False)
    b = tt.write_sequence(tt.simulate_sequence(5, "p2", "prepare_coffee", 6, video=False), tmp_path / "b", video=False)
    c = tt.write_sequence(tt.simulate_sequence(6, "p2", "prepare_coffee", 6, video=False), tmp_path / "c", video=False)
    for name in ("sequence.json", "objects.csv", "hand2d.csv"):
        assert (a / name).read_bytes() == (b / name).read_bytes()
    assert (a / "hand2d.csv").read_bytes() != (c / "hand2d.csv").read_bytes()


def test_table_i_cameras(tea_sim):
    table_height = tt.TABLE_HEIGHT_M
    for spec in tea_sim.meta.cameras:
        dist, pan, tilt = tt.TABLE_I_VIEWS[spec.id]
        assert spec.tilt_deg == tilt and spec.pan_deg == pan
        assert (spec.width, spec.height) == (320, 240)
        R, t = np.asarray(spec.R), np.asarray(spec.t)
        centre = -R.T @ t
        assert centre[2] + table_height == pytest.approx(1.60)
        forward = R[2]
        assert math.degrees(math.asin(-forward[2])) == pytest.approx(tilt, abs=1e-6)
        assert math.degrees(math.atan2(forward[0], forward[1])) == pytest.approx(pan, abs=1e-6)
        # horizontal distance to the table's near edge along the view
        near_edge_y = -tt.TABLE_DEPTH_M / 2
        along = (near_edge_y - centre[1]) / math.cos(math.radians(pan))
        assert along == pytest.approx(dist, abs=1e-6)
    assert tea_sim.meta.fps == 15.0


def test_table_ii_counts_per_person():
    counts: dict[tuple[str, str], int] = {}
    for task in tt.TASKS:
        for rep in range(1, tt.REPETITIONS + 1):
            v = tt.task_variant(1, "p1", task, rep)
            if task == "prepare_tea":
                counts[("sugar", "tea")] = counts.get(("sugar", "tea"), 0) + v["sugar"]
            if task == "prepare_coffee":
                counts[("milk", "coffee")] = counts.get(("milk", "coffee"), 0) + v["milk"]
                counts[("sugar", "coffee")] = counts.get(("sugar", "coffee"), 0) + v["sugar"]
                assert v["milk"] != v["sugar"]
    # take sugar 15, take milk 12, pour on cup 15 + 12 + 15 = 42 (Table II)
    assert counts[("milk", "coffee")] == 12
    assert counts[("sugar", "tea")] + counts[("sugar", "coffee")] == 15


def test_persons_differ():
    """Two persons differ in speed and path shape; repetitions of one person differ too (canonical layout)."""
    def takes(person):
        sims = [tt.simulate_sequence(1, person, "prepare_coffee", r, video=False) for r in (1, 2, 3)]
        labs = [(s, l) for s in sims for l in s.annotations.layer("primitive") if l.label == "take"]
        durations = [l.end_frame - l.start_frame for _, l in labs]
        rise = [s.hand_xyz[l.start_frame : l.end_frame, 2].max() - s.hand_xyz[l.end_frame - 1, 2] for s, l in labs]
        return np.mean(durations), np.mean(rise), sims

    d1, rise1, sims1 = takes("p1")
    d2, rise2, _ = takes("p2")
    assert d1 > 1.15 * d2  # p2 is faster
    assert rise1 > rise2 + 0.02  # p1 lifts the hand higher on the way
    assert sims1[0].frame_count != sims1[1].frame_count or not np.allclose(sims1[0].hand_xyz, sims1[1].hand_xyz)


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="person"):
        tt.simulate_sequence(1, "p9", "prepare_tea", 1)
    with pytest.raises(ValueError, match="task"):
        tt.simulate_sequence(1, "p1", "make_soup", 1)
    with pytest.raises(ValueError, match="repetition"):
        tt.simulate_sequence(1, "p1", "prepare_tea", 0)


# ---------------------------------------------------------------------------
# rendered video
# ---------------------------------------------------------------------------


def test_video_frames_match_the_package(tabletop_small_video):
    import cv2

    from core.video import open_video

    out, roots = tabletop_small_video
    for root in roots:
        pkg = load_package(root)
        assert [c.video for c in pkg.meta.cameras] == ["cam1.avi", "cam2.avi", "cam3.avi", "cam4.avi"]
        for cam in pkg.meta.cameras:
            with open_video(pkg.video_path(cam.id)) as v:
                assert (v.frame_count, v.width, v.height) == (pkg.meta.frame_count, 320, 240)
        for t in tt.OBJECT_TYPES:
            img = cv2.imread(str(root / "templates" / f"{t}.png"))
            assert img is not None and img.shape[0] > 100


def test_video_shows_the_hand_where_the_truth_says(tea_sim):
    """The skin mask of the operative hand covers its noise-free projection; the light changes."""
    frames, masks = zip(*tt_render_frames(tea_sim, "cam2", hand_mask=True))
    uv = tea_sim.hand_uv_true["cam2"]
    objects = tea_sim.objects.for_camera("cam2")
    shown = 0
    for f in range(tea_sim.frame_count):
        x, y = uv[f]
        if masks[f][int(y), int(x)] > 0:
            shown += 1
            continue
        # hidden: only behind a standing object or the object in the hand
        boxes = objects.xywh[objects.frame == f]
        behind = np.any((np.abs(boxes[:, 0] - x) <= boxes[:, 2] / 2 + 2) & (np.abs(boxes[:, 1] - y) <= boxes[:, 3] / 2 + 2))
        assert behind or tea_sim.object_held[f].any(), f
    assert shown > 0.5 * tea_sim.frame_count
    skin = np.asarray(frames[0], float)[np.asarray(masks[0]) > 0].mean(axis=0)
    b, g, r = skin
    assert r > g > b  # skin tone
    # lighting changes over the sequence
    means = np.array([f.mean() for f in frames])
    assert means.max() / means.min() > 1.05


def test_rendering_is_deterministic_and_textured(tea_sim):
    a = [f.copy() for f, _ in zip(tt_render_frames(tea_sim, "cam4"), range(5))]
    b = [f.copy() for f, _ in zip(tt_render_frames(tea_sim, "cam4"), range(5))]
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    from core.sim.tabletop_render import object_texture, template_image

    textures = [object_texture(t, 1) for t in tt.OBJECT_TYPES]
    for i in range(len(textures)):
        for j in range(i + 1, len(textures)):
            assert np.abs(textures[i].astype(int) - textures[j].astype(int)).mean() > 20
    assert not np.array_equal(object_texture("cup", 1), object_texture("cup", 2))
    assert template_image("cup", 1).std() > 20


def tt_render_frames(sim, camera, hand_mask=False):
    from core.sim.tabletop_render import render_frames

    return render_frames(sim, camera, hand_mask=hand_mask)


def test_another_image_size_keeps_the_view_and_scales_the_noise():
    """A 640x480 simulation sees the same scene: every projection twice as far from the corner, same motion and labels."""
    small = tt.simulate_sequence(4, "p1", "water_plant", 2, video=False)
    large = tt.simulate_sequence(4, "p1", "water_plant", 2, video=False, image_size=(640, 480))
    assert [(c.width, c.height) for c in large.meta.cameras] == [(640, 480)] * 4
    assert large.annotations == small.annotations
    for cam in small.cameras:
        np.testing.assert_allclose(large.hand_uv_true[cam], 2 * small.hand_uv_true[cam], atol=1e-6)
        # the exact observations' tracker noise is defined at 320x240 and scales with the image
        err_s = np.nanstd(small.hand.for_camera(cam) - small.hand_uv_true[cam])
        err_l = np.nanstd(large.hand.for_camera(cam) - large.hand_uv_true[cam])
        assert err_l == pytest.approx(2 * err_s, rel=0.05)
    with pytest.raises(ValueError, match="4:3"):
        tt.simulate_sequence(4, "p1", "water_plant", 2, video=False, image_size=(640, 360))


def test_cli_image_size_errors_name_the_option(tmp_path, capsys):
    from app.cli import main

    assert main(["simulate", "tabletop", "--out", str(tmp_path / "a"), "--no-video", "--small", "--image-size", "640x360"]) == 2
    assert "--image-size '640x360'" in capsys.readouterr().err
    assert main(["simulate", "workcell", "--out", str(tmp_path / "b"), "--no-video", "--small", "--image-size", "640x480"]) == 2
    assert "only the tabletop" in capsys.readouterr().err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
