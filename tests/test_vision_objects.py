"""SIFT object recognition and presence tracking (Li et al. II-A) on synthetic frames drawn here."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from core.vision.objects import ObjectPresenceTracker, SiftObjectRecognizer, camera_recognizer, masked_ncc, templates_for_camera

W, H = 320, 240


def label_texture(seed: int, w: int, h: int) -> np.ndarray:
    """A printed-label-like pattern: blocks, stripes and text-like marks (SIFT needs texture)."""
    rng = np.random.default_rng(seed)
    img = np.full((h, w, 3), rng.integers(60, 200, 3), np.uint8)
    for _ in range(14):
        x0, y0 = rng.integers(0, w - 4), rng.integers(0, h - 4)
        x1, y1 = x0 + rng.integers(3, w // 2), y0 + rng.integers(3, h // 2)
        cv2.rectangle(img, (int(x0), int(y0)), (int(x1), int(y1)), tuple(int(v) for v in rng.integers(0, 255, 3)), -1)
    for _ in range(6):
        c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        cv2.circle(img, c, int(rng.integers(2, max(3, w // 5))), tuple(int(v) for v in rng.integers(0, 255, 3)), -1)
    return img


def background(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    luma = cv2.resize(rng.uniform(-1, 1, (6, 8)).astype(np.float32), (W, H), interpolation=cv2.INTER_CUBIC)
    return np.clip(np.array([120, 130, 110], np.float32) + 30 * luma[..., None], 0, 255).astype(np.uint8)


TEMPLATES = {"cup": label_texture(1, 60, 72), "tea": label_texture(2, 56, 90)}
# where each object stands in the frame (centre) and its scale from the template
PLACES = {"cup": ((90.0, 150.0), 0.55), "tea": ((220.0, 120.0), 0.5)}


def paste(img, tpl, centre, scale):
    h, w = tpl.shape[:2]
    small = cv2.resize(tpl, (int(round(w * scale)), int(round(h * scale))), interpolation=cv2.INTER_AREA)
    sh, sw = small.shape[:2]
    x0, y0 = int(round(centre[0] - sw / 2)), int(round(centre[1] - sh / 2))
    img[y0:y0 + sh, x0:x0 + sw] = small
    return (x0 + sw / 2, y0 + sh / 2, sw, sh)


def scene(present: dict[str, bool], seed: int, gain: float = 1.0):
    img = background(0)
    truth = {}
    for typ, ok in present.items():
        if ok:
            c, s = PLACES[typ]
            truth[typ] = paste(img, TEMPLATES[typ], c, s)
    rng = np.random.default_rng(seed)
    img = np.clip(img.astype(np.float32) * gain + rng.normal(0, 2.5, img.shape), 0, 255).astype(np.uint8)
    return img, truth


def test_sift_finds_both_objects_with_position_and_size():
    rec = SiftObjectRecognizer(TEMPLATES)
    img, truth = scene({"cup": True, "tea": True}, 0)
    dets = {d.type: d for d in rec.detect(img)}
    assert set(dets) == {"cup", "tea"}
    for typ, (x, y, w, h) in truth.items():
        d = dets[typ]
        assert abs(d.x - x) < 2.0 and abs(d.y - y) < 2.0, (typ, d, truth[typ])
        assert abs(d.w - w) < 0.1 * w and abs(d.h - h) < 0.1 * h


def test_presence_tracker_reports_take_and_put_on_time():
    """The cup is taken at frame 10 and put back at frame 22; the lighting dims over time."""
    rec = SiftObjectRecognizer(TEMPLATES)
    tr = ObjectPresenceTracker("cam1", rec)
    n = 30
    for f in range(n):
        cup = not (10 <= f < 22)
        img, _ = scene({"cup": cup, "tea": True}, f, gain=1.0 - 0.01 * f)
        tr.step(img)
    rows = tr.rows()
    cup_frames = sorted({r.frame for r in rows if r.type == "cup"})
    tea_frames = sorted({r.frame for r in rows if r.type == "tea"})
    assert tea_frames == list(range(n))
    assert cup_frames == list(range(10)) + list(range(22, n))
    assert {r.object for r in rows if r.type == "cup"} == {"cup-1"}  # the same cup comes back


def test_hand_covering_an_object_does_not_remove_it():
    rec = SiftObjectRecognizer(TEMPLATES)
    tr = ObjectPresenceTracker("cam1", rec)
    for f in range(12):
        img, truth = scene({"cup": True, "tea": True}, f)
        mask = np.zeros((H, W), np.uint8)
        if 4 <= f < 8:  # a hand over most of the cup
            x, y, w, h = truth["cup"]
            cv2.rectangle(img, (int(x - w / 2) - 2, int(y - h / 2) - 2), (int(x + w / 2) + 2, int(y + h / 4)), (120, 150, 205), -1)
            cv2.rectangle(mask, (int(x - w / 2) - 2, int(y - h / 2) - 2), (int(x + w / 2) + 2, int(y + h / 4)), 255, -1)
        tr.step(img, mask)
    cup_frames = sorted({r.frame for r in tr.rows() if r.type == "cup"})
    assert cup_frames == list(range(12))


def test_masked_ncc_and_template_errors():
    a = np.arange(100, dtype=np.float32).reshape(10, 10)
    assert masked_ncc(a, 2 * a + 5, np.ones_like(a, bool)) == pytest.approx(1.0)
    assert masked_ncc(a, -a, np.ones_like(a, bool)) == pytest.approx(-1.0)
    with pytest.raises(ValueError, match="at least one template"):
        SiftObjectRecognizer({})
    with pytest.raises(ValueError, match="'blank'"):
        SiftObjectRecognizer({"blank": np.full((40, 40), 128, np.uint8)})


# --- view templates (templates/<camera>/<type>.png) on the tabletop simulator's renders -----------------

@pytest.fixture(scope="module")
def tea_views(tmp_path_factory):
    """p1 prepare_tea 1 (cup taken at frame 40, put back elsewhere at 69), its templates written as a package does."""
    from core.sim import tabletop as tt
    from core.sim.tabletop_render import VIDEO_QUALITY, render_frames, write_templates

    sim = tt.simulate_sequence(4, "p1", "prepare_tea", 1, video=True)
    folder = tmp_path_factory.mktemp("templates") / "templates"
    write_templates(folder, sim.texture_seed, {"cam1": sim.cameras["cam1"]}, sim.person)
    frames, masks = [], []
    for f, (fr, m) in enumerate(render_frames(sim, "cam1", hand_mask=True)):
        if f >= 92:
            break
        _, enc = cv2.imencode(".jpg", fr, [cv2.IMWRITE_JPEG_QUALITY, VIDEO_QUALITY])
        frames.append(cv2.imdecode(enc, cv2.IMREAD_COLOR))
        masks.append((m > 0).astype(np.uint8) * 255)
    return sim, folder, frames, masks


def test_view_templates_are_preferred_and_find_every_object(tea_views):
    """The view templates (cropped from a calibration frame at another layout) find all five objects within 5 px."""
    sim, folder, frames, _ = tea_views
    assert (folder / "cam1" / "cup.png").is_file() and (folder / "cup.png").is_file()
    templates, view_types = templates_for_camera(folder, "cam1")
    assert view_types == set(sim.object_types) and set(templates) == set(sim.object_types)
    assert max(t.shape[1] for t in templates.values()) < 40  # crops at the scene's scale, not frontal renders
    _, generic_only = templates_for_camera(folder, "cam2")  # no folder for cam2: the generic templates
    assert generic_only == set()
    dets = camera_recognizer(templates, view_types).detect(frames[0])
    truth = sim.objects.for_camera("cam1")
    for typ in sim.object_types:
        x, y = truth.xywh[(truth.frame == 0) & (truth.type == typ)][0, :2]
        mine = [d for d in dets if d.type == typ]
        assert len(mine) == 1 and math.hypot(mine[0].x - x, mine[0].y - y) <= 5.0, (typ, mine, (x, y))


def test_view_templates_take_and_put_back_elsewhere_on_time(tea_views):
    """The cup leaves the table at frame 40 and is put down at another place at 69; the events come within 2 frames
    (SIFT every 15 frames as in the pipeline; the hand masked out; the tea can stays throughout)."""
    sim, folder, frames, masks = tea_views
    templates, view_types = templates_for_camera(folder, "cam1")
    tr = ObjectPresenceTracker("cam1", camera_recognizer(templates, view_types), sift_every=15)
    for fr, m in zip(frames, masks):
        tr.step(fr, m)
    rows = tr.rows()
    cup = sorted({r.frame for r in rows if r.type == "cup"})
    gone = [f for f in range(1, len(frames)) if (f in cup) != (f - 1 in cup)]
    assert len(gone) == 2 and abs(gone[0] - 40) <= 2 and abs(gone[1] - 69) <= 2, gone
    assert {r.object for r in rows if r.type == "cup"} == {"cup-1"}  # the same cup, found again at its new place
    after = [r for r in rows if r.type == "cup" and r.frame == len(frames) - 1][0]
    truth = sim.objects.for_camera("cam1")
    x, y = truth.xywh[(truth.frame == len(frames) - 1) & (truth.type == "cup")][0, :2]
    assert math.hypot(after.x - x, after.y - y) <= 5.0
    assert sorted({r.frame for r in rows if r.type == "tea"}) == list(range(len(frames)))


def test_bad_view_template_is_an_error_naming_the_file(tmp_path):
    (tmp_path / "cam1").mkdir()
    cv2.imwrite(str(tmp_path / "cup.png"), TEMPLATES["cup"])
    (tmp_path / "cam1" / "cup.png").write_bytes(b"not an image")
    with pytest.raises(ValueError, match=r"cam1[/\\]cup\.png: cannot read"):
        templates_for_camera(tmp_path, "cam1")
    with pytest.raises(ValueError, match="'cup'.*too small"):
        SiftObjectRecognizer({"cup": np.zeros((3, 8, 3), np.uint8)}, view_types={"cup"})
    with pytest.raises(ValueError, match="view_types"):
        SiftObjectRecognizer(TEMPLATES, view_types={"milk"})


def test_fusion_fills_a_hidden_view_and_drops_a_look_alike():
    """Across the four calibrated views: the cup's rows removed from cam3 (hidden there) come back at its place, on
    its frames; single-view look-alikes on the wall (a 'tea' while the tea can is elsewhere, a 'cup') are dropped (Li et al. cameras)."""
    from core.formats import ObjectRow
    from core.sim import tabletop as tt
    from core.vision.objects import fuse_camera_views

    sim = tt.simulate_sequence(4, "p1", "prepare_tea", 1, video=False)
    t = sim.objects
    rows = [ObjectRow(int(f), str(c), str(o), str(ty), *map(float, b)) for f, c, o, ty, b in zip(t.frame, t.camera, t.object, t.type, t.xywh)]
    cup3 = {(r.frame, r.x, r.y) for r in rows if r.camera == "cam3" and r.type == "cup"}
    given = [r for r in rows if not (r.camera == "cam3" and r.type == "cup")]
    given += [ObjectRow(f, "cam2", "tea-9", "tea", 160.0, 33.0, 13.0, 24.0) for f in range(120, 300)]
    given += [ObjectRow(f, "cam1", "cup-7", "cup", 100.0, 5.0, 10.0, 8.0) for f in range(0, 30)]  # far up the wall
    # the detector gives an object one box per rest pose: take the first row's box of each placement
    fused = fuse_camera_views(_one_box_per_placement(given), sim.cameras)
    got = {r.frame: r for r in fused if r.camera == "cam3" and r.type == "cup"}
    assert set(got) == {f for f, _, _ in cup3}
    assert max(math.hypot(got[f].x - x, got[f].y - y) for f, x, y in cup3) <= 3.0
    assert not any(r.object in ("tea-9", "cup-7") for r in fused)
    kept = {(r.frame, r.camera, r.object) for r in fused}
    assert all((r.frame, r.camera, r.object) in kept for r in _one_box_per_placement(given) if r.object not in ("tea-9", "cup-7"))


def _one_box_per_placement(rows):
    out, first = [], {}
    for r in sorted(rows, key=lambda r: (r.camera, r.object, r.frame)):
        key = (r.camera, r.object)
        prev = first.get(key)
        if prev is None or r.frame != prev[1] + 1 or math.hypot(r.x - prev[0].x, r.y - prev[0].y) > 2.0:
            prev = (r, r.frame)
        first[key] = (prev[0], r.frame)
        b = prev[0]
        out.append(type(r)(r.frame, r.camera, r.object, r.type, b.x, b.y, b.w, b.h))
    return out


def test_an_object_put_back_elsewhere_keeps_its_id():
    """Object permanence: a cup taken and put down at another place (a new placement id) is the same cup;
    a second cup standing at the same time is another object."""
    from core.formats import ObjectRow
    from core.vision.objects import persistent_object_ids

    rows = ([ObjectRow(f, "cam1", "cup-1", "cup", 10, 10, 8, 8) for f in range(0, 5)]
            + [ObjectRow(f, "cam1", "cup-2", "cup", 40, 30, 8, 8) for f in range(8, 12)]
            + [ObjectRow(f, "cam1", "cup-3", "cup", 70, 30, 8, 8) for f in range(10, 12)]
            + [ObjectRow(f, "cam1", "tea-1", "tea", 20, 20, 8, 8) for f in range(0, 12)]
            + [ObjectRow(f, "cam2", "cup-7", "cup", 12, 11, 8, 8) for f in range(0, 3)])
    out = persistent_object_ids(rows)
    ids = {(r.camera, r.frame, r.x): r.object for r in out}
    assert {ids[("cam1", f, 10)] for f in range(5)} == {ids[("cam1", f, 40)] for f in range(8, 12)} == {"cup-1"}
    assert {ids[("cam1", f, 70)] for f in (10, 11)} == {"cup-2"}
    assert {r.object for r in out if r.type == "tea"} == {"tea-1"}
    assert {r.object for r in out if r.camera == "cam2"} == {"cup-1"}
    assert len(out) == len(rows)


def test_an_arrival_is_dated_back_through_frames_the_hand_half_covers():
    """Put back at frame 22; the withdrawing hand half covers the cup at 22-23 and again at 26, between the
    two discoveries (25, 30) that confirm it.  The hand's soft edge is outside its mask, so those frames
    match the rest patch less well than the uncovered frame 25 does: the level at rest is the lowest of the
    frames between the discoveries, and the arrival is dated to the release, not to frame 24."""
    rec = SiftObjectRecognizer(TEMPLATES)
    tr = ObjectPresenceTracker("cam1", rec, sift_every=5)
    n = 36
    for f in range(n):
        img, truth = scene({"cup": not (10 <= f < 22), "tea": True}, f)
        mask = np.zeros((H, W), np.uint8)
        if f in (22, 23, 26):
            x, y, w, h = truth["cup"]
            x0, y0, x1, y1 = int(x - w / 2) - 2, int(y - h / 2) - 2, int(x + w / 2) + 2, int(y - h / 2 + 0.45 * h)
            cv2.rectangle(img, (x0, y0), (x1, y1 + 3), (120, 150, 205), -1)  # the hand, with a soft edge below its mask
            cv2.rectangle(mask, (x0, y0), (x1, y1), 255, -1)
        tr.step(img, mask)
    cup_frames = sorted({r.frame for r in tr.rows() if r.type == "cup"})
    assert cup_frames == list(range(10)) + list(range(22, n))


def test_an_object_hidden_while_another_is_held_was_not_taken():
    """One operative hand: the tea can vanishing in place while the milk is held was hidden, not taken;
    the cup vanishing while nothing is held, or put back elsewhere, was taken."""
    from core.formats import ObjectRow
    from core.vision.objects import occlusions_while_holding

    rows = []
    for f in range(40):
        if not 5 <= f < 30:  # the milk is held 5-29
            rows.append(ObjectRow(f, "cam1", "milk-1", "milk", 50.0, 50.0, 10.0, 30.0))
        if not 12 <= f < 20:  # the tea can is hidden 12-19 behind the poured carton
            rows.append(ObjectRow(f, "cam1", "tea-1", "tea", 80.0, 52.0, 12.0, 20.0))
        if not 8 <= f < 25:  # the cup is moved 8-24 while the milk is held: it comes back elsewhere
            rows.append(ObjectRow(f, "cam1", "cup-1", "cup", 120.0 if f < 8 else 150.0, 60.0, 10.0, 14.0))
        if not 32 <= f < 36:  # the sugar vanishes while nothing is held
            rows.append(ObjectRow(f, "cam2", "sugar-1", "sugar", 30.0, 70.0, 14.0, 10.0))
    out = occlusions_while_holding(rows)
    frames = {o: sorted({r.frame for r in out if r.object == o}) for o in ("milk-1", "tea-1", "cup-1", "sugar-1")}
    assert frames["tea-1"] == list(range(40))
    assert all(r.x == 80.0 for r in out if r.object == "tea-1")
    assert frames["milk-1"] == list(range(5)) + list(range(30, 40))
    assert frames["cup-1"] == list(range(8)) + list(range(25, 40))
    assert frames["sugar-1"] == list(range(32)) + list(range(36, 40))


def test_fusion_dates_an_arrival_by_the_first_view_that_sees_it():
    """The cup is put down at frame 69 of p1 prepare_tea 1 (the simulator's truth); in cam1 and cam3 something
    still hides it until frame 85 (their rows start late), cam2 and cam4 see it on time: all four views get it
    from 69.  The views still vote on a take: a single view that loses it early does not end it."""
    from core.formats import ObjectRow
    from core.sim import tabletop as tt
    from core.vision.objects import fuse_camera_views

    sim = tt.simulate_sequence(4, "p1", "prepare_tea", 1, video=False)
    t = sim.objects
    rows = [ObjectRow(int(f), str(c), str(o), str(ty), *map(float, b)) for f, c, o, ty, b in zip(t.frame, t.camera, t.object, t.type, t.xywh)]
    cup = sorted({r.frame for r in rows if r.camera == "cam2" and r.type == "cup"})
    gaps = [b for a, b in zip(cup, cup[1:]) if b > a + 1]
    assert gaps, "the sequence puts the cup down after a take"
    put = gaps[0]
    given = [r for r in rows if not (r.type == "cup" and r.camera in ("cam1", "cam3") and put <= r.frame < put + 16)]
    given = [r for r in given if not (r.type == "cup" and r.camera == "cam4" and put + 30 <= r.frame < put + 40)]
    fused = fuse_camera_views(_one_box_per_placement(given), sim.cameras)
    for cam in ("cam1", "cam2", "cam3", "cam4"):
        got = {r.frame for r in fused if r.camera == cam and r.type == "cup"}
        truth = {r.frame for r in rows if r.camera == cam and r.type == "cup"}
        assert got == truth, cam


def test_fusion_drops_a_single_view_look_alike_the_other_views_would_see():
    """A 'cup' found in cam1 only, on the table 15 cm from the real cup (which cam2-cam4 see): the other views
    look at that spot and find no cup there, so it is a look-alike; the real objects are untouched."""
    from core.formats import ObjectRow
    from core.sim import tabletop as tt
    from core.vision.objects import fuse_camera_views, upright_box

    sim = tt.simulate_sequence(4, "p1", "prepare_tea", 1, video=False)
    t = sim.objects
    rows = [ObjectRow(int(f), str(c), str(o), str(ty), *map(float, b)) for f, c, o, ty, b in zip(t.frame, t.camera, t.object, t.type, t.xywh)]
    given = [r for r in rows if not (r.camera == "cam1" and r.type == "cup")]  # the real cup hidden in cam1
    kind = tt.OBJECT_KINDS["cup"]
    base = np.asarray(sim.object_base[0, sim.object_types.index("cup"), :2]) + np.array([0.0, 0.15])
    box = upright_box(sim.cameras["cam1"], base, kind.radius, kind.height)
    assert sim.cameras["cam1"].in_image(box[:2])
    given += [ObjectRow(f, "cam1", "cup-9", "cup", *map(float, box)) for f in range(0, 60)]
    fused = fuse_camera_views(_one_box_per_placement(given), sim.cameras)
    assert not any(r.object == "cup-9" for r in fused)
    near = [r for r in fused if r.camera == "cam1" and r.type == "cup" and math.hypot(r.x - box[0], r.y - box[1]) < 3.0]
    assert not near
    kept = {(r.frame, r.camera, r.object) for r in fused}
    assert all((r.frame, r.camera, r.object) in kept for r in _one_box_per_placement(given) if r.object != "cup-9")
    with_it = fuse_camera_views(_one_box_per_placement(given), sim.cameras, drop_unconfirmed=False)
    assert any(r.object == "cup-9" for r in with_it)


def test_a_wider_frame_is_upsampled_less_and_compared_at_320_px_detail():
    """camera_recognizer for a 640-px-wide frame: SIFT upsampled 1.5x (3x at 320), NCC on frames softened to
    the detail of a 320-px one; an NCC placement is unchanged by the softening, a bad sigma is an error."""
    rng = np.random.default_rng(3)
    tpl = cv2.resize(rng.integers(0, 255, (8, 6, 3), dtype=np.uint8), (24, 32), interpolation=cv2.INTER_CUBIC)
    small, wide = camera_recognizer({"box": tpl}, {"box"}), camera_recognizer({"box": tpl}, {"box"}, image_width=640)
    assert (small.upsample, small.ncc_sigma) == (3.0, 0.0)
    assert wide.upsample == 1.5 and wide.ncc_sigma == pytest.approx(0.5 * math.sqrt(3.0))
    frame = np.full((120, 160, 3), 128, np.uint8)
    frame[40:72, 90:114] = tpl
    for rec in (small, wide):
        best = rec.search(rec.templates[0], frame)[0]
        assert abs(best.x - 102.0) < 0.6 and abs(best.y - 56.0) < 0.6 and best.score > 0.95
    with pytest.raises(ValueError, match="ncc_sigma"):
        SiftObjectRecognizer({"box": tpl}, ncc_sigma=-1.0)
