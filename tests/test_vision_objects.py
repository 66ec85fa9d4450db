"""SIFT object recognition and presence tracking (Li et al. II-A) on synthetic frames drawn here."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from core.vision.objects import ObjectPresenceTracker, SiftObjectRecognizer, masked_ncc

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
