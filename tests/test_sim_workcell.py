"""The WORKCELL simulator (Hahn et al. section 4): contract, ground truth vs motion, determinism, rig, video."""

from __future__ import annotations

import json

import numpy as np
import pytest

from core.formats import load_package, read_annotations
from core.sim.workcell import (
    CAMERA_IDS,
    IMAGE_HEIGHT,
    IMAGE_WIDTH,
    RIG_DISTANCE_RANGE,
    covers_cycle,
    dataset_plan,
    rig_centre,
    simulate_sequence,
    workspace_centre,
    write_sequence,
)
from core.sim.workcell_motion import CYCLE, DT, SITES


def _speed(wrist: np.ndarray) -> np.ndarray:
    v = np.linalg.norm(np.diff(wrist, axis=0), axis=1) / DT
    return np.r_[v[0], v]


@pytest.fixture(scope="module")
def disturbed():
    """A slower, less trained person with all three kinds of disturbance."""
    return simulate_sequence(11, "p5", "test", 520, disturbances=["face", "scratch", "reach"], video=False)


@pytest.fixture(scope="module")
def population():
    """One sequence per person, 300 frames each, no disturbances."""
    return [simulate_sequence(20 + i, f"p{i}", "test", 300, video=False) for i in range(1, 9)]


def test_dataset_layout_and_round_trip(workcell_small):
    out, packages = workcell_small
    manifest = json.loads((out / "manifest.json").read_text())
    entries = {e["id"]: e for e in manifest["sequences"]}
    plans = {p["id"]: p for p in dataset_plan(manifest["seed"], small=True)}
    assert len(packages) == 3 and set(entries) == {p.name for p in packages}
    assert sum(e["split"] == "train" for e in entries.values()) == 1
    assert entries["workcell-train-p1"]["teacher"] is True
    assert any(e["disturbances"] for e in entries.values())
    for pkg_dir in packages:
        pkg = load_package(pkg_dir)
        e = entries[pkg.id]
        assert pkg.scenario == "workcell"
        assert pkg.meta.fps == pytest.approx(1 / 0.071)
        assert pkg.meta.frame_count >= 300
        assert [c.id for c in pkg.meta.cameras] == list(CAMERA_IDS)
        assert all(c.video is None for c in pkg.meta.cameras)
        assert set(pkg.meta.sites) == set(CYCLE)
        ann = read_annotations(out / "annotations" / f"{pkg.id}.json", pkg.meta.frame_count)
        # re-simulating from the manifest's seed reproduces the package exactly (no loss in the files)
        plan = plans[pkg.id]
        assert e["frames"] >= plan["frames"]
        sim = simulate_sequence(plan["seed"], plan["person"], plan["split"], e["frames"], sequence_id=pkg.id,
                                disturbances=plan["disturbances"], person_seed=manifest["seed"], video=False)
        assert covers_cycle(sim)
        np.testing.assert_array_equal(np.isnan(pkg.limb.joints), np.isnan(sim.limb.joints))
        np.testing.assert_array_equal(np.nan_to_num(pkg.limb.joints), np.nan_to_num(sim.limb.joints))
        assert ann.model_dump() == sim.annotations.model_dump()
        assert pkg.meta.model_dump() == sim.meta.model_dump()
        assert [list(d) for d in sim.disturbances] == e["disturbances"]


def test_labels_cover_the_sequence(disturbed):
    labels = disturbed.annotations.layer("action")
    assert labels[0].start_frame == 0 and labels[-1].end_frame == disturbed.meta.frame_count - 1
    for a, b in zip(labels, labels[1:]):
        assert b.start_frame == a.end_frame + 1
        assert a.label != b.label
    assert {l.label for l in labels} <= set(CYCLE) | {"transfer", "unknown"}
    # working actions follow the cycle, disturbances or not
    actions = [l.label for l in labels if l.label in CYCLE]
    for a, b in zip(actions, actions[1:]):
        assert CYCLE.index(b) == (CYCLE.index(a) + 1) % len(CYCLE)


def test_wrist_is_at_the_labelled_site(population, disturbed):
    for sim in population + [disturbed]:
        wrist = sim.truth[:, 1]
        for lab in sim.annotations.layer("action"):
            if lab.label not in CYCLE or lab.end_frame - lab.start_frame < 10:
                continue  # a working action cut by the sequence's start or end may still be approaching
            seg = wrist[lab.start_frame : lab.end_frame + 1]
            d = {k: np.linalg.norm(seg - v, axis=1) for k, v in SITES.items()}
            area = 0.02 if lab.label == "clean" else 0.0  # cleaning wipes over an area
            assert d[lab.label].min() < 0.05 + area, (sim.id, lab)  # at the site (a person's offset is < 3.5 cm)
            assert np.median(d[lab.label]) < 0.08 + area, (sim.id, lab)  # approach included
            assert min(d, key=lambda k: np.median(d[k])) == lab.label


def test_transfers_are_faster_than_actions(population):
    pooled: dict[str, list[float]] = {}
    for sim in population:
        v = _speed(sim.truth[:, 1])
        for lab in sim.annotations.layer("action"):
            pooled.setdefault(lab.label, []).extend(v[lab.start_frame : lab.end_frame + 1])
    transfer = np.median(pooled["transfer"])
    for site in CYCLE:
        assert transfer > 1.5 * np.median(pooled[site]), site
    # ... yet cleaning holds fast moments as fast as a typical transfer (the paper's duplicates)
    assert np.percentile(pooled["clean"], 95) > 0.8 * transfer


def test_disturbances_are_unknown_and_away_from_the_sites(disturbed):
    assert len(disturbed.disturbances) == 3
    assert sorted(disturbed.disturbance_kinds) == ["face", "reach", "scratch"]
    labels = {(l.start_frame, l.end_frame): l.label for l in disturbed.annotations.labels}
    sites = np.stack(list(SITES.values()))
    for s, e in disturbed.disturbances:
        assert labels[(s, e)] == "unknown"
        d = np.linalg.norm(disturbed.truth[s : e + 1, 1][:, None, :] - sites[None], axis=2).min(axis=1)
        assert np.mean(d > 0.15) > 0.6  # it starts where the last action ended, then leaves
        assert np.all(d[-len(d) // 3 :] > 0.2)


def test_persons_differ_and_teachers_are_regular(population):
    def action_durations(sim):
        return [l.end_frame - l.start_frame + 1 for l in sim.annotations.layer("action")[1:-1] if l.label in CYCLE]

    teachers = [s for s in population if s.teacher]
    others = [s for s in population if not s.teacher]
    assert [s.person for s in teachers] == ["p1", "p2"]
    assert np.mean([np.mean(action_durations(s)) for s in others]) > np.mean([np.mean(action_durations(s)) for s in teachers])
    offsets_t = [np.linalg.norm(s.style.site_offset["screw1"]) for s in teachers]
    offsets_o = [np.linalg.norm(s.style.site_offset["screw1"]) for s in others]
    assert np.mean(offsets_o) > np.mean(offsets_t)


def test_persons_differ_in_build_and_the_render_shows_it():
    """Each person's limb thickness is theirs (repeatable, 0.85-1.2, not the same for all); a limb 15 % thicker is
    rendered 8-25 % wider across the forearm (the antialiased rim adds the same to both)."""
    from core.sim.workcell_motion import person_style
    from core.sim.workcell_render import CameraRenderer

    k = [person_style(f"p{i}", 1).thickness for i in range(1, 9)]
    assert all(0.85 <= v <= 1.2 for v in k) and np.ptp(k) > 0.1
    assert person_style("p3", 1).thickness == person_style("p3", 1).thickness
    sim = simulate_sequence(1, "p3", "test", 20, video=False)
    cam = sim.cameras[0]
    joints = sim.truth[10]
    widths = {}
    mid = 0.5 * (joints[0] + joints[1])
    a = cam.project(joints[1]) - cam.project(joints[0])
    across = cam.project(mid) + (np.arange(-60, 61) * 0.25)[:, None] * np.array([-a[1], a[0]]) / np.linalg.norm(a)
    for thickness in (1.0, 1.15):
        img = CameraRenderer(cam, 3, thickness).frame(joints, sim.shoulder[10], 1.0).astype(float)
        b, g, r = (np.array([img[int(round(y)), int(round(x)), c] for x, y in across]) for c in range(3))
        widths[thickness] = 0.25 * np.sum((r > g + 10) & (g + 10 > b + 20))  # skin-coloured pixels across the forearm
    assert 1.08 < widths[1.15] / widths[1.0] < 1.25


def test_tracking_noise_and_gaps():
    sim = simulate_sequence(5, "p3", "test", 400, video=False)
    err = np.linalg.norm(sim.limb.wrist - sim.truth[:, 1], axis=1)
    ok = np.isfinite(err)
    assert 0.005 < np.median(err[ok]) < 0.03  # ~2 cm class accuracy
    lost = ~np.all(np.isfinite(sim.limb.joints.reshape(len(err), -1)), axis=1)
    expect = np.zeros(len(err), bool)
    for s, e in sim.gaps:
        expect[s : e + 1] = True
    np.testing.assert_array_equal(lost, expect)
    assert np.all(np.isnan(sim.limb.joints[lost]))
    assert any(simulate_sequence(k, "p3", "test", 300, video=False).gaps for k in range(6))


def test_determinism():
    a = simulate_sequence(3, "p4", "test", 300, disturbances=["face"], video=False)
    b = simulate_sequence(3, "p4", "test", 300, disturbances=["face"], video=False)
    c = simulate_sequence(4, "p4", "test", 300, disturbances=["face"], video=False)
    np.testing.assert_array_equal(a.truth, b.truth)
    np.testing.assert_array_equal(np.nan_to_num(a.limb.joints), np.nan_to_num(b.limb.joints))
    assert a.annotations == b.annotations and a.meta == b.meta
    assert not np.allclose(a.truth, c.truth)
    assert a.meta.cameras[0].t != c.meta.cameras[0].t


def test_rig_geometry(population):
    for sim in population:
        d = np.linalg.norm(rig_centre(sim.cameras) - workspace_centre())
        assert RIG_DISTANCE_RANGE[0] <= d <= RIG_DISTANCE_RANGE[1]
        centres = np.stack([c.centre for c in sim.cameras])
        baselines = np.linalg.norm(centres[:, None] - centres[None], axis=2)[np.triu_indices(3, 1)]
        assert np.all((0.3 <= baselines) & (baselines <= 0.5))
        for cam in sim.cameras:
            assert (cam.width, cam.height) == (IMAGE_WIDTH, IMAGE_HEIGHT)
            uv = cam.project(sim.truth.reshape(-1, 3))
            assert np.all(cam.in_image(uv)), sim.id  # the whole arm stays in view
            assert np.all(cam.depth(sim.truth.reshape(-1, 3)) > 1.5)
    assert len({round(s.viewpoint.azimuth_deg, 3) for s in population}) == len(population)


def test_bad_parameters_are_named():
    with pytest.raises(ValueError, match="split"):
        simulate_sequence(1, "p1", "val", 300, video=False)
    with pytest.raises(ValueError, match="n_frames"):
        simulate_sequence(1, "p1", "test", 5, video=False)
    with pytest.raises(ValueError, match="disturbance"):
        simulate_sequence(1, "p1", "test", 300, disturbances=["sneeze"], video=False)


def test_video_frames_match_the_package(workcell_small_video):
    from core.video import open_video

    out, packages = workcell_small_video
    for pkg_dir in packages:
        pkg = load_package(pkg_dir)  # checks every camera's video exists
        for cam in pkg.meta.cameras:
            assert cam.video == f"{cam.id}.avi"
            with open_video(pkg.video_path(cam.id)) as video:
                assert video.frame_count == pkg.meta.frame_count
                assert (video.width, video.height) == (cam.width, cam.height) == (IMAGE_WIDTH, IMAGE_HEIGHT)


def test_video_shows_the_limb_where_the_cameras_project_it(workcell_small_video):
    """The rendered hand sits at the calibrated projection of the true hand point, skin-coloured,
    in all three views; lighting changes and noise are present."""
    from core.geometry import Camera
    from core.sim.workcell_render import static_layers
    from core.video import open_video

    out, packages = workcell_small_video
    manifest = {e["id"]: e for e in json.loads((out / "manifest.json").read_text())["sequences"]}
    pkg = load_package(packages[1])
    plan = {p["id"]: p for p in dataset_plan(4, small=True)}[pkg.id]
    sim = simulate_sequence(plan["seed"], plan["person"], plan["split"], pkg.meta.frame_count, sequence_id=pkg.id,
                            disturbances=plan["disturbances"], person_seed=4)
    assert manifest[pkg.id]["disturbances"] == sim.disturbances
    frames = range(5, pkg.meta.frame_count, 12)
    for spec in pkg.meta.cameras:
        cam = Camera.from_spec(spec)
        background = static_layers(cam)[0].astype(float)
        hits = 0
        means = []
        with open_video(pkg.video_path(spec.id)) as video:
            for f in frames:
                img = video.read(f).astype(float)
                means.append(img.mean())
                u, v = np.round(cam.project(sim.truth[f, 2])).astype(int)
                patch = img[v - 1 : v + 2, u - 1 : u + 2].reshape(-1, 3).mean(axis=0)
                b, g, r = patch
                changed = np.abs(patch - background[v, u]).sum() > 40
                hits += bool(r > g + 10 > b + 20 and changed)
            first, second = video.read(0).astype(float), video.read(1).astype(float)
        assert hits >= 0.8 * len(frames), spec.id
        assert max(means) - min(means) > 3.0  # lighting changes over the sequence
        corner = (slice(0, 40), slice(0, 40))  # static background: only noise (and lighting) differ
        assert 1.0 < np.std(first[corner] - second[corner]) < 10.0


def test_rig_resolves_the_wrist_to_about_2cm():
    """0.8 px contour error -> ~2 cm triangulated wrist at the far end (3.3 m), and the limb3d
    noise model agrees with what the rig's triangulation gives."""
    from core.geometry import triangulate
    from core.sim.workcell import TRACKER_PIXEL_SIGMA, Viewpoint

    rng = np.random.default_rng(0)
    for distance in (2.2, 3.3):
        sim = simulate_sequence(3, "p3", "test", 300, viewpoint=Viewpoint(distance, 10.0, 33.0, 0.0), gaps=False, video=False)
        wrist = sim.truth[::3, 1]
        err = []
        for w in wrist:
            uv = np.stack([c.project(w) for c in sim.cameras]) + rng.normal(0.0, TRACKER_PIXEL_SIGMA, (3, 2))
            err.append(np.linalg.norm(triangulate(sim.cameras, uv) - w))
        tri = np.median(err)
        limb = np.median(np.linalg.norm(sim.limb.wrist[::3] - wrist, axis=1))
        assert tri < 0.025
        assert 0.6 < limb / tri < 1.8
