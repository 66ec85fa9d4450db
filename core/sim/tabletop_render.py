"""Video of the tabletop simulator: what the four cameras of Li et al. Table I would record.

The renderer is built for speed (about 2 ms a frame on one core): everything
that does not move is drawn once per camera and object configuration into a
static layer (wall, floor, textured table, the seated person's torso, face
and resting left arm, a wooden board, the standing objects); each frame only
copies that layer and draws what moves (the operative forearm and hand, the
held object), re-pastes standing objects that are nearer the camera than the
hand (occlusion), then applies a lighting change and sensor noise.  MJPG
compression in the writer adds its block artefacts.

Objects are ray-cast (vectorised numpy) from seeded textures, so they show
the same distinctive pattern in every view; ``templates/<type>.png`` is a
frontal view of each object type rendered the same way, for SIFT matching.

Skin-like clutter the hand detector must live with: the person's face and
left hand/forearm, and a wooden board on the table.
"""

from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path
from typing import Iterator, Optional

import cv2
import numpy as np

from ..geometry import Camera, look_rotation
from ..video import FrameWriter
from . import tabletop as tt

#: sensor noise, std in grey levels per channel
SENSOR_NOISE_SIGMA = 3.0
#: amplitude of the global brightness change over a sequence (relative)
LIGHT_CHANGE = 0.12
#: MJPG quality of the written videos
VIDEO_QUALITY = 85

SKIN_BGR = {"p1": (140, 172, 222), "p2": (96, 128, 182)}
SLEEVE = {"p1": ((120, 60, 30), 0.45), "p2": ((40, 40, 150), 0.0)}  # shirt colour, fraction of the forearm covered
SHIRT = {"p1": (120, 60, 30), "p2": (40, 40, 150)}
DEFAULT_SKIN = (120, 150, 200)
UPPER_ARM_M, FOREARM_M = 0.31, 0.30  # shoulder->elbow, elbow->hand centre
LIGHT_DIR = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])


def _rng(seed: int, *keys: object) -> np.random.Generator:
    return tt._rng(seed, "render", *keys)


# ---------------------------------------------------------------------------
# textures
# ---------------------------------------------------------------------------

_PALETTES = {  # base, accents (BGR); no skin tones
    "cup": ((236, 236, 232), [(170, 70, 15), (90, 30, 10), (40, 40, 190)]),
    "tea": ((40, 92, 32), [(40, 180, 225), (30, 30, 170), (230, 230, 230)]),
    "milk": ((245, 232, 215), [(200, 110, 0), (40, 40, 200), (60, 60, 60)]),
    "sugar": ((200, 228, 238), [(140, 40, 120), (160, 90, 20), (40, 40, 40)]),
    "plant": ((55, 95, 175), [(30, 45, 80), (235, 235, 235), (120, 40, 40)]),
}
TOP_COLOUR = {"cup": (30, 50, 80), "tea": (60, 150, 190), "milk": (240, 240, 240), "sugar": (245, 250, 250), "plant": (30, 50, 70)}
TEXTURE_SIZE = (128, 256)  # height (object height), width (once around)


@lru_cache(maxsize=64)
def object_texture(type_: str, seed: int) -> np.ndarray:
    """A seeded, distinctive wrap-around texture for an object type (H x W x 3, BGR), rich in corners for SIFT."""
    base, accents = _PALETTES.get(type_, ((200, 200, 200), [(0, 0, 0), (0, 0, 200), (200, 0, 0)]))
    rng = _rng(seed, "texture", type_)
    h, w = TEXTURE_SIZE
    img = np.empty((h, w, 3), np.uint8)
    img[:] = base
    for _ in range(int(rng.integers(2, 4))):  # bands
        y0 = int(rng.integers(0, h - 12))
        cv2.rectangle(img, (0, y0), (w, y0 + int(rng.integers(5, 14))), accents[int(rng.integers(len(accents)))], -1)
    for _ in range(int(rng.integers(8, 14))):  # shapes
        c = accents[int(rng.integers(len(accents)))]
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        k = rng.integers(3)
        if k == 0:
            cv2.circle(img, (x, y), int(rng.integers(5, 16)), c, -1, cv2.LINE_AA)
        elif k == 1:
            cv2.rectangle(img, (x, y), (x + int(rng.integers(8, 30)), y + int(rng.integers(6, 24))), c, -1)
        else:
            pts = np.array([[x, y], [x + int(rng.integers(-20, 20)), y + int(rng.integers(8, 25))], [x + int(rng.integers(8, 25)), y + int(rng.integers(-5, 10))]], np.int32)
            cv2.fillConvexPoly(img, pts, c, cv2.LINE_AA)
    letters = "ABCDEFGHKMNPRSTWXZ"
    for _ in range(int(rng.integers(2, 4))):  # brand-like lettering
        word = "".join(letters[int(i)] for i in rng.integers(0, len(letters), int(rng.integers(3, 6))))
        cv2.putText(img, word, (int(rng.integers(0, w - 60)), int(rng.integers(25, h - 8))), cv2.FONT_HERSHEY_DUPLEX,
                    float(rng.uniform(0.8, 1.3)), accents[int(rng.integers(len(accents)))], 2, cv2.LINE_AA)
    return img


def _plane_texture(rng: np.random.Generator, size: tuple[int, int], base: tuple[int, int, int], spread: float, grain: float = 0.0) -> np.ndarray:
    h, w = size
    noise = rng.normal(0, 1, (h // 4 + 1, w // 4 + 1)).astype(np.float32)
    noise = cv2.resize(cv2.GaussianBlur(noise, (0, 0), 1.2), (w, h), interpolation=cv2.INTER_LINEAR)
    if grain:
        x = np.linspace(0, 60, w, dtype=np.float32)[None, :]
        noise = noise + grain * np.sin(x + 3 * noise)
    img = np.asarray(base, np.float32)[None, None, :] * (1 + spread * noise[..., None])
    return np.clip(img, 0, 255).astype(np.uint8)


# ---------------------------------------------------------------------------
# ray casting of objects
# ---------------------------------------------------------------------------


def _tilt_rotation(tilt: float, direction: np.ndarray) -> np.ndarray:
    """Rotation that leans an upright object's top by ``tilt`` radians towards horizontal ``direction``."""
    if abs(tilt) < 1e-9:
        return np.eye(3)
    d = np.array([direction[0], direction[1], 0.0])
    d /= max(np.linalg.norm(d), 1e-9)
    axis = np.cross([0.0, 0.0, 1.0], d)
    axis /= max(np.linalg.norm(axis), 1e-9)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(tilt) * K + (1 - math.cos(tilt)) * (K @ K)


def _yaw_rotation(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _local_corners(kind: tt.ObjectKind) -> np.ndarray:
    r = kind.radius * (1.0 if kind.shape != "box" else math.sqrt(2))
    if kind.shape == "plant":
        r = kind.radius * 1.15
    return np.array([[x, y, z] for x in (-r, r) for y in (-r, r) for z in (0.0, kind.height)])


def raycast_object(cam: Camera, kind: tt.ObjectKind, base: np.ndarray, rot: np.ndarray, texture: np.ndarray,
                   ambient: float = 0.5) -> Optional[tuple[tuple[int, int, int, int], np.ndarray, np.ndarray, float]]:
    """Render one object: returns (x0, y0, x1, y1) ROI, its BGR pixels, its mask, and its camera depth.

    The object stands at ``base`` with orientation ``rot`` (local -> world,
    local z up). Cylinders (cup, tea can, sugar bowl, plant pot) and boxes
    (milk carton) are intersected exactly with the pixel rays.
    """
    corners = base + _local_corners(kind) @ rot.T
    uv = cam.project(corners)
    if not np.all(np.isfinite(uv)):
        return None
    x0, y0 = np.floor(uv.min(0)).astype(int) - 1
    x1, y1 = np.ceil(uv.max(0)).astype(int) + 2
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, cam.width), min(y1, cam.height)
    if x1 <= x0 or y1 <= y0:
        return None
    us, vs = np.meshgrid(np.arange(x0, x1, dtype=float) + 0.5, np.arange(y0, y1, dtype=float) + 0.5)
    pix = np.stack([us, vs, np.ones_like(us)], -1)
    d_world = pix @ np.linalg.inv(cam.K).T @ cam.R  # R^T K^-1 p
    o = rot.T @ (cam.centre - base)
    d = d_world @ rot  # into the object frame
    h = kind.height if kind.shape != "plant" else kind.height * 0.43  # the pot; leaves are drawn separately
    inf = np.inf
    if kind.shape == "box":
        r = kind.radius
        lo, hi = np.array([-r, -r, 0.0]), np.array([r, r, h])
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (lo - o) / d
            t2 = (hi - o) / d
        tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
        hit = (tmax >= tmin) & (tmin > 0)
        s = np.where(hit, tmin, inf)
        p = o + d * np.where(hit, tmin, 0.0)[..., None]
        axis = np.argmax(np.abs(np.where(hit[..., None], p - (lo + hi) / 2, 0)) / np.array([r, r, h / 2]), axis=-1)
        normal = np.zeros_like(p)
        idx = np.indices(axis.shape)
        normal[idx[0], idx[1], axis] = np.sign((p - (lo + hi) / 2)[idx[0], idx[1], axis])
        top = axis == 2
        # texture around the four sides: faces -y, +x, +y, -x
        face = np.where(axis == 0, np.where(normal[..., 0] > 0, 1, 3), np.where(normal[..., 1] > 0, 2, 0))
        along = np.select([face == 0, face == 1, face == 2], [p[..., 0], p[..., 1], -p[..., 0]], -p[..., 1])
        u_frac = ((face + (along + r) / (2 * r)) / 4.0 + 0.375) % 1.0  # face 0 (-y) centred on the texture
    else:
        r = kind.radius
        a = d[..., 0] ** 2 + d[..., 1] ** 2
        b = o[0] * d[..., 0] + o[1] * d[..., 1]
        c = o[0] ** 2 + o[1] ** 2 - r * r
        disc = b * b - a * c
        with np.errstate(invalid="ignore", divide="ignore"):
            s_side = (-b - np.sqrt(disc)) / a
        z_side = o[2] + s_side * d[..., 2]
        side_ok = (disc >= 0) & (s_side > 0) & (z_side >= 0) & (z_side <= h)
        with np.errstate(invalid="ignore", divide="ignore"):
            s_top = (h - o[2]) / d[..., 2]
        p_top = o + d * s_top[..., None]
        top_ok = (s_top > 0) & (p_top[..., 0] ** 2 + p_top[..., 1] ** 2 <= r * r)
        s = np.minimum(np.where(side_ok, s_side, inf), np.where(top_ok, s_top, inf))
        hit = np.isfinite(s)
        top = top_ok & (s_top <= np.where(side_ok, s_side, inf))
        p = o + d * np.where(hit, s, 0)[..., None]
        normal = np.where(top[..., None], np.array([0, 0, 1.0]), np.stack([p[..., 0] / r, p[..., 1] / r, np.zeros_like(s)], -1))
        phi = np.arctan2(p[..., 1], p[..., 0])
        u_frac = ((phi + math.pi / 2) / (2 * math.pi) + 0.5) % 1.0  # local -y faces the texture centre
    if not hit.any():
        return None
    th, tw = texture.shape[:2]
    map_x = (u_frac * tw).astype(np.float32)
    map_y = ((1.0 - np.clip(p[..., 2] / h, 0, 1)) * (th - 1)).astype(np.float32)
    colour = cv2.remap(texture, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP).astype(np.float32)
    top_c = np.asarray(TOP_COLOUR.get(kind.type, (200, 200, 200)), np.float32)
    if kind.type in ("cup", "sugar", "plant"):  # open containers: rim ring, content inside
        rr = np.sqrt(p[..., 0] ** 2 + p[..., 1] ** 2) / kind.radius
        rim = np.asarray(_PALETTES[kind.type][0], np.float32)
        top_c = np.where((rr > 0.82)[..., None], rim, top_c)
    colour = np.where(top[..., None], top_c, colour)
    n_world = normal @ rot.T
    shade = ambient + (1 - ambient) * np.clip(n_world @ LIGHT_DIR, 0, 1)
    colour = np.clip(colour * shade[..., None], 0, 255).astype(np.uint8)
    mask = hit.astype(np.uint8)
    depth = float(cam.depth(base + rot @ np.array([0, 0, kind.height / 2])))
    return (x0, y0, x1, y1), colour, mask, depth


def _plant_leaves(seed: int) -> list[tuple[np.ndarray, float, tuple[int, int, int]]]:
    """Seeded leaves of the plant: (local centre, radius m, colour)."""
    rng = _rng(seed, "leaves")
    kind = tt.OBJECT_KINDS["plant"]
    leaves = []
    for _ in range(26):
        ang = rng.uniform(0, 2 * math.pi)
        rad = kind.radius * math.sqrt(rng.uniform(0.05, 1.0))
        z = rng.uniform(kind.height * 0.45, kind.height)
        g = int(rng.integers(90, 170))
        leaves.append((np.array([rad * math.cos(ang), rad * math.sin(ang), z]), float(rng.uniform(0.022, 0.036)), (int(rng.integers(20, 60)), g, int(rng.integers(20, 70)))))
    return leaves


def _draw_plant(canvas: np.ndarray, mask: Optional[np.ndarray], cam: Camera, base: np.ndarray, seed: int, offset=(0, 0)) -> None:
    leaves = _plant_leaves(seed)
    pts = np.array([base + c for c, _, _ in leaves])
    uv = cam.project(pts)
    depth = cam.depth(pts)
    f = cam.K[0, 0]
    stem_top = cam.project(base + np.array([0, 0, tt.OBJECT_KINDS["plant"].height * 0.8]))
    stem_bot = cam.project(base + np.array([0, 0, tt.OBJECT_KINDS["plant"].height * 0.4]))
    ox, oy = offset
    if np.all(np.isfinite(stem_top)) and np.all(np.isfinite(stem_bot)):
        p0 = (int(round(stem_bot[0] - ox)), int(round(stem_bot[1] - oy)))
        p1 = (int(round(stem_top[0] - ox)), int(round(stem_top[1] - oy)))
        cv2.line(canvas, p0, p1, (30, 80, 40), 2, cv2.LINE_AA)
        if mask is not None:
            cv2.line(mask, p0, p1, 1, 2)
    for k in np.argsort(-depth):
        if not np.all(np.isfinite(uv[k])):
            continue
        c, r, col = leaves[k]
        rp = max(1.0, f * r / depth[k])
        ang = math.degrees(math.atan2(c[1], c[0])) * 0.7
        centre = (int(round(uv[k][0] - ox)), int(round(uv[k][1] - oy)))
        axes = (max(1, int(round(rp))), max(1, int(round(rp * 0.45))))
        cv2.ellipse(canvas, centre, axes, ang, 0, 360, col, -1, cv2.LINE_AA)
        cv2.ellipse(canvas, centre, axes, ang, 0, 360, (20, 50, 20), 1, cv2.LINE_AA)
        if mask is not None:
            cv2.ellipse(mask, centre, axes, ang, 0, 360, 1, -1)


def render_object(cam: Camera, type_: str, base: np.ndarray, rot: np.ndarray, seed: int, ambient: float = 0.5):
    """ROI, pixels, mask and depth of one object (with the plant's leaves)."""
    kind = tt.OBJECT_KINDS[type_]
    res = raycast_object(cam, kind, base, rot, object_texture(type_, seed), ambient)
    if type_ != "plant":
        return res
    # leaves reach beyond the pot: render into a larger ROI
    corners = base + _local_corners(kind) @ rot.T
    uv = cam.project(corners)
    if not np.all(np.isfinite(uv)):
        return res
    x0, y0 = np.maximum(np.floor(uv.min(0)).astype(int) - 6, 0)
    x1, y1 = np.minimum(np.ceil(uv.max(0)).astype(int) + 6, [cam.width, cam.height])
    if x1 <= x0 or y1 <= y0:
        return res
    canvas = np.zeros((y1 - y0, x1 - x0, 3), np.uint8)
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    depth = float(cam.depth(base + np.array([0, 0, kind.height / 2])))
    if res is not None:
        (a0, b0, a1, b1), col, m, depth = res
        sub = (slice(b0 - y0, b1 - y0), slice(a0 - x0, a1 - x0))
        canvas[sub][m > 0] = col[m > 0]
        mask[sub] |= m
    _draw_plant(canvas, mask, cam, base, seed, offset=(x0, y0))
    return (x0, y0, x1, y1), canvas, mask, depth


def _paste(frame: np.ndarray, res) -> None:
    (x0, y0, x1, y1), colour, mask, _ = res
    roi = frame[y0:y1, x0:x1]
    np.copyto(roi, colour, where=mask[..., None].astype(bool))


# ---------------------------------------------------------------------------
# templates
# ---------------------------------------------------------------------------


def template_image(type_: str, seed: int, height_px: int = 160) -> np.ndarray:
    """A frontal view of one object type (what SIFT object recognition is given), on a neutral grey ground."""
    kind = tt.OBJECT_KINDS[type_]
    dist = 0.8
    f = height_px * dist / kind.height
    w = int(2 * kind.radius * (1.5 if kind.shape != "box" else 1.2) * f / dist) + 16
    h = height_px + 16
    R = look_rotation(0.0, 0.0)
    centre = np.array([0.0, -dist, kind.height / 2])
    cam = Camera(np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]]), R, -R @ centre, w, h)
    img = np.full((h, w, 3), 128, np.uint8)
    res = render_object(cam, type_, np.zeros(3), np.eye(3), seed, ambient=0.85)
    if res is not None:
        _paste(img, res)
    return img


def _boxes_overlap(a: np.ndarray, b: np.ndarray, gap: float) -> bool:
    return abs(a[0] - b[0]) * 2 < a[2] + b[2] + 2 * gap and abs(a[1] - b[1]) * 2 < a[3] + b[3] + 2 * gap


def calibration_layout(seed: int, cameras: dict[str, Camera], gap_px: Optional[float] = None) -> "tt.Layout":
    """Where the objects stand when the user records the frame the view templates are cropped from.

    A seeded random layout of its own (neither the canonical one nor a
    sequence's), drawn again until no object's box touches another's in any
    view and every box lies inside every image, the way a user would spread
    the objects out to crop each one cleanly.  ``gap_px``: the least gap
    between boxes (default 3 px at 320 px width, scaled with the image).
    """
    if gap_px is None:
        gap_px = 3.0 * next(iter(cameras.values())).width / tt.IMAGE_WIDTH
    rng = _rng(seed, "calibration-layout")
    for _attempt in range(500):
        layout = tt.random_layout(rng, "calibration")
        boxes = {cid: [tt._object_boxes(cam, tt.OBJECT_KINDS[t], np.array([[*layout.positions[t], 0.0]]))[0]
                       for t in tt.OBJECT_TYPES] for cid, cam in cameras.items()}
        ok = True
        for cid, bs in boxes.items():
            W, H = cameras[cid].width, cameras[cid].height
            for i, b in enumerate(bs):
                if not np.all(np.isfinite(b)) or b[0] - b[2] / 2 < 1 or b[1] - b[3] / 2 < 1 or b[0] + b[2] / 2 > W - 1 or b[1] + b[3] / 2 > H - 1:
                    ok = False
                if any(_boxes_overlap(b, c, gap_px) for c in bs[i + 1:]):
                    ok = False
        if ok:
            return layout
    raise RuntimeError("no calibration layout keeps the objects apart in every view")  # pragma: no cover


def calibration_frame(camera_id: str, cam: Camera, seed: int, person: "tt.Person", layout: "tt.Layout") -> np.ndarray:
    """One frame of camera ``camera_id`` with the objects standing at ``layout`` and the hand out of view.

    Rendered like the videos: a yaw of each object of its own, a random
    lighting level within the videos' range, sensor noise and MJPG-quality
    JPEG compression.
    """
    rng = _rng(seed, "calibration-frame", camera_id)
    frame = _room_layer(camera_id, person.name, seed, (cam.width, cam.height)).copy()
    _wooden_board(frame, cam, seed, layout.name)
    _left_arm(frame, cam, person)
    yaws = rng.normal(0, math.radians(20), size=len(tt.OBJECT_TYPES))
    standing = []
    for typ, yaw in zip(tt.OBJECT_TYPES, yaws):
        res = render_object(cam, typ, np.array([*layout.positions[typ], 0.0]), _yaw_rotation(float(yaw)), seed)
        if res is not None:
            standing.append(res)
    for res in sorted(standing, key=lambda r: -r[3]):
        _paste(frame, res)
    gain = 1 + rng.uniform(-LIGHT_CHANGE, LIGHT_CHANGE)
    frame = cv2.multiply(frame, (gain, gain, gain, 0.0))
    noise = np.round(rng.normal(0, SENSOR_NOISE_SIGMA, frame.shape)).astype(np.int16)
    frame = cv2.add(frame, noise, dtype=cv2.CV_8U)
    _, enc = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, VIDEO_QUALITY])
    return cv2.imdecode(enc, cv2.IMREAD_COLOR)


def view_templates(seed: int, cameras: dict[str, Camera], person: "tt.Person") -> dict[str, dict[str, np.ndarray]]:
    """{camera: {type: crop}}: each object cropped from one calibration frame of each camera, as a user would.

    The crop is the object's image box in that frame (the box convention of
    ``objects.csv``: the projected base and top outline), rounded outwards
    to whole pixels; it keeps the table and wall pixels inside the box.
    """
    layout = calibration_layout(seed, cameras)
    out: dict[str, dict[str, np.ndarray]] = {}
    for cid, cam in cameras.items():
        frame = calibration_frame(cid, cam, seed, person, layout)
        crops = {}
        for typ in tt.OBJECT_TYPES:
            x, y, w, h = tt._object_boxes(cam, tt.OBJECT_KINDS[typ], np.array([[*layout.positions[typ], 0.0]]))[0]
            x0, y0 = int(math.floor(x - w / 2)), int(math.floor(y - h / 2))
            x1, y1 = int(math.ceil(x + w / 2)), int(math.ceil(y + h / 2))
            crops[typ] = frame[y0:y1, x0:x1].copy()
        out[cid] = crops
    return out


def _write_png(path: Path, img: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", img)
    if not ok:  # pragma: no cover
        raise RuntimeError(f"cannot encode template {path}")
    if not path.exists() or path.read_bytes() != buf.tobytes():
        tmp = path.parent / f".{path.name}.part"
        tmp.write_bytes(buf.tobytes())
        tmp.replace(path)


def write_templates(folder: Path, seed: int, cameras: Optional[dict[str, Camera]] = None, person: Optional["tt.Person"] = None) -> None:
    """``folder/<type>.png`` (the generic frontal renders) and, given the cameras and the person,
    ``folder/<camera>/<type>.png`` cropped from a calibration frame of each camera (:func:`view_templates`)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for t in tt.OBJECT_TYPES:
        _write_png(folder / f"{t}.png", template_image(t, seed))
    if cameras is not None:
        if person is None:
            raise ValueError("view templates need the person seated at the table (person=...)")
        for cid, crops in view_templates(seed, cameras, person).items():
            (folder / cid).mkdir(exist_ok=True)
            for t, img in crops.items():
                _write_png(folder / cid / f"{t}.png", img)


# ---------------------------------------------------------------------------
# the static scene
# ---------------------------------------------------------------------------


def _plane_homography(cam: Camera, origin: np.ndarray, ex: np.ndarray, ey: np.ndarray, px_per_m: float) -> np.ndarray:
    """Homography from texture pixels of a world plane (origin + u/px ex + v/px ey) to image pixels."""
    M = np.c_[ex / px_per_m, ey / px_per_m, origin]
    return cam.K @ (cam.R @ M + np.c_[np.zeros((3, 2)), cam.t])


def _warp_plane(frame: np.ndarray, cam: Camera, texture: np.ndarray, origin, ex, ey, px_per_m: float) -> None:
    H = _plane_homography(cam, np.asarray(origin, float), np.asarray(ex, float), np.asarray(ey, float), px_per_m)
    h, w = texture.shape[:2]
    # only the part in front of the camera: check the texture corners' depths
    corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], float)
    world = np.asarray(origin) + corners[:, :1] / px_per_m * np.asarray(ex) + corners[:, 1:] / px_per_m * np.asarray(ey)
    if np.any(cam.depth(world) <= 0.05):
        raise ValueError("plane reaches behind the camera; shrink it")
    mask = cv2.warpPerspective(np.full((h, w), 255, np.uint8), H, (frame.shape[1], frame.shape[0]), flags=cv2.INTER_NEAREST)
    warped = cv2.warpPerspective(texture, H, (frame.shape[1], frame.shape[0]), flags=cv2.INTER_LINEAR)
    np.copyto(frame, warped, where=(mask > 0)[..., None])


def _fill_poly3d(frame: np.ndarray, cam: Camera, pts: np.ndarray, colour) -> None:
    uv = cam.project(np.asarray(pts, float))
    if np.all(np.isfinite(uv)):
        cv2.fillPoly(frame, [np.round(uv * 16).astype(np.int32)], colour, cv2.LINE_AA, shift=4)


def _ellipse3d(frame: np.ndarray, cam: Camera, centre: np.ndarray, rx: float, ry: float, colour, angle: float = 0.0) -> None:
    uv = cam.project(np.asarray(centre, float))
    if not np.all(np.isfinite(uv)):
        return
    f = cam.K[0, 0] / cam.depth(np.asarray(centre, float))
    cv2.ellipse(frame, (int(round(uv[0] * 16)), int(round(uv[1] * 16))), (max(1, int(rx * f * 16)), max(1, int(ry * f * 16))),
                angle, 0, 360, colour, -1, cv2.LINE_AA, shift=4)


def _body_x(person: tt.Person) -> float:
    return person.shoulder[0] + 0.19


def _skin(person: tt.Person) -> tuple[int, int, int]:
    return SKIN_BGR.get(person.name, DEFAULT_SKIN)


@lru_cache(maxsize=32)
def _room_layer(camera_id: str, person_name: str, seed: int, image_size: tuple[int, int] = (tt.IMAGE_WIDTH, tt.IMAGE_HEIGHT)) -> np.ndarray:
    """Wall, floor, table top, and the seated person's torso and head, for one camera."""
    cam = tt.table_i_cameras(image_size=image_size)[camera_id]
    person = tt.PERSONS[person_name]
    rng = _rng(seed, "room")
    W, H = cam.width, cam.height
    frame = np.empty((H, W, 3), np.uint8)
    frame[:] = (70, 75, 80)
    zf = -tt.TABLE_HEIGHT_M
    floor = _plane_texture(rng, (230, 450), (85, 88, 95), 0.12)
    _warp_plane(frame, cam, floor, origin=(-2.0, 1.6, zf), ex=(1, 0, 0), ey=(0, -1, 0), px_per_m=100)
    wall = _plane_texture(rng, (300, 600), (186, 196, 192), 0.05)
    for _ in range(5):  # posters, a shelf: structure behind the person
        x, y = int(rng.integers(0, 560)), int(rng.integers(20, 200))
        col = tuple(int(c) for c in rng.integers(40, 220, 3))
        cv2.rectangle(wall, (x, y), (x + int(rng.integers(30, 90)), y + int(rng.integers(30, 80))), col, -1)
    _warp_plane(frame, cam, wall, origin=(-3.0, 1.6, 2.3), ex=(1, 0, 0), ey=(0, 0, -1), px_per_m=100)
    # table top, its front edge and legs
    tw, td = tt.TABLE_WIDTH_M, tt.TABLE_DEPTH_M
    for lx in (-tw / 2 + 0.04, tw / 2 - 0.07):
        for ly in (td / 2 - 0.07, -td / 2 + 0.04):
            _fill_poly3d(frame, cam, [(lx, ly, 0), (lx + 0.03, ly, 0), (lx + 0.03, ly, zf), (lx, ly, zf)], (50, 55, 60))
    _fill_poly3d(frame, cam, [(-tw / 2, -td / 2, 0), (tw / 2, -td / 2, 0), (tw / 2, -td / 2, -0.04), (-tw / 2, -td / 2, -0.04)], (95, 100, 105))
    table = _plane_texture(rng, (320, 480), (170, 176, 182), 0.05, grain=0.25)
    _warp_plane(frame, cam, table, origin=(-tw / 2, td / 2, 0.0), ex=(1, 0, 0), ey=(0, -1, 0), px_per_m=400)
    # the person behind the table (torso clipped at the table-top plane)
    bx = _body_x(person)
    sh_z = person.shoulder[2]
    _fill_poly3d(frame, cam, [(bx - 0.2, 0.66, 0.0), (bx + 0.2, 0.66, 0.0), (bx + 0.21, 0.64, sh_z), (bx - 0.21, 0.64, sh_z)], SHIRT.get(person.name, (90, 90, 90)))
    skin = _skin(person)
    _ellipse3d(frame, cam, np.array([bx, 0.68, sh_z + 0.08]), 0.045, 0.06, tuple(int(c * 0.85) for c in skin))  # neck
    _ellipse3d(frame, cam, np.array([bx, 0.70, sh_z + 0.22]), 0.085, 0.11, skin)  # face
    _ellipse3d(frame, cam, np.array([bx, 0.73, sh_z + 0.29]), 0.09, 0.06, (35, 40, 50))  # hair
    return frame


def _left_arm(frame: np.ndarray, cam: Camera, person: tt.Person) -> None:
    """The resting non-operative arm: sleeve and a skin-coloured forearm and hand on the table."""
    bx = _body_x(person)
    shoulder = np.array([bx + 0.19, 0.62, person.shoulder[2]])
    elbow = np.array([bx + 0.26, 0.50, 0.05])
    hand = np.array([bx + 0.14, 0.30, 0.025])
    sleeve_col, cover = SLEEVE.get(person.name, ((90, 90, 90), 0.3))
    _capsule(frame, None, cam, shoulder, elbow, 0.05, 0.045, sleeve_col)
    _capsule(frame, None, cam, elbow, hand, 0.04, 0.03, _skin(person))
    if cover > 0:
        _capsule(frame, None, cam, elbow, elbow + cover * (hand - elbow), 0.045, 0.042, sleeve_col)
    _ellipse3d(frame, cam, hand + np.array([0, -0.03, 0]), 0.04, 0.03, _skin(person))


def _wooden_board(frame: np.ndarray, cam: Camera, seed: int, layout_name: str) -> None:
    """A skin-toned wooden board near the person: clutter for skin-colour hand detection."""
    rng = _rng(seed, "board", layout_name)
    cx, cy = rng.uniform(-0.35, 0.4), rng.uniform(0.28, 0.33)
    w, d = 0.22, 0.10
    tex = _plane_texture(rng, (int(d * 400), int(w * 400)), (95, 150, 200), 0.08, grain=0.5)
    _warp_plane(frame, cam, tex, origin=(cx - w / 2, cy + d / 2, 0.002), ex=(1, 0, 0), ey=(0, -1, 0), px_per_m=400)


# ---------------------------------------------------------------------------
# the moving arm
# ---------------------------------------------------------------------------


def arm_chain(person: tt.Person, hand: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shoulder, elbow and wrist (T, 3) for hand centres (T, 3): two-link inverse kinematics.

    The elbow hangs outwards and down; for far reaches the shoulder leans
    towards the hand (the person bends forward).
    """
    hand = np.asarray(hand, float)
    S = np.broadcast_to(np.asarray(person.shoulder, float), hand.shape).copy()
    v = hand - S
    d = np.linalg.norm(v, axis=1, keepdims=True)
    reach = 0.97 * (UPPER_ARM_M + FOREARM_M)
    lean = np.maximum(d - reach, 0)
    S += v / np.maximum(d, 1e-9) * lean
    v = hand - S
    d = np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 0.05)
    u = v / d
    a = (UPPER_ARM_M**2 - FOREARM_M**2 + d**2) / (2 * d)
    rad = np.sqrt(np.maximum(UPPER_ARM_M**2 - a**2, 0))
    pref = np.array([-0.5, 0.1, -1.0])
    perp = pref - (u @ pref)[:, None] * u
    perp /= np.maximum(np.linalg.norm(perp, axis=1, keepdims=True), 1e-9)
    E = S + u * a + perp * rad
    fd = hand - E
    fd /= np.maximum(np.linalg.norm(fd, axis=1, keepdims=True), 1e-9)
    Wr = hand - 0.07 * fd
    return S, E, Wr


def _capsule(frame: np.ndarray, mask: Optional[np.ndarray], cam: Camera, p0: np.ndarray, p1: np.ndarray, r0: float, r1: float, colour) -> None:
    """A projected tapered limb segment."""
    uv = cam.project(np.stack([p0, p1]))
    if not np.all(np.isfinite(uv)):
        return
    dep = cam.depth(np.stack([p0, p1]))
    f = cam.K[0, 0]
    q0, q1 = f * r0 / dep[0], f * r1 / dep[1]
    axis = uv[1] - uv[0]
    n = np.array([-axis[1], axis[0]])
    n /= max(np.linalg.norm(n), 1e-9)
    poly = np.array([uv[0] + n * q0, uv[1] + n * q1, uv[1] - n * q1, uv[0] - n * q0])
    pts = np.round(poly * 16).astype(np.int32)
    cv2.fillConvexPoly(frame, pts, colour, cv2.LINE_AA, shift=4)
    for c, q in ((uv[0], q0), (uv[1], q1)):
        cv2.circle(frame, (int(round(c[0] * 16)), int(round(c[1] * 16))), max(1, int(q * 16)), colour, -1, cv2.LINE_AA, shift=4)
    if mask is not None:
        cv2.fillConvexPoly(mask, pts, 1, shift=4)
        for c, q in ((uv[0], q0), (uv[1], q1)):
            cv2.circle(mask, (int(round(c[0] * 16)), int(round(c[1] * 16))), max(1, int(q * 16)), 1, -1, shift=4)


def _hand_blob(frame: np.ndarray, mask: Optional[np.ndarray], cam: Camera, wrist: np.ndarray, hand: np.ndarray, tilt: float, skin) -> Optional[tuple[int, int, int, int]]:
    uv = cam.project(np.stack([wrist, hand]))
    if not np.all(np.isfinite(uv)):
        return None
    dep = float(cam.depth(hand))
    f = cam.K[0, 0] / dep
    axis = uv[1] - uv[0]
    ang = math.degrees(math.atan2(axis[1], axis[0]))
    # foreshortening of the hand along the forearm direction
    length = max(0.045 * f * min(1.0, np.linalg.norm(axis) / max(0.07 * f, 1e-6)) , 0.03 * f)
    width = 0.04 * f * (0.75 + 0.25 * abs(math.cos(tilt)))
    c = (int(round(uv[1][0] * 16)), int(round(uv[1][1] * 16)))
    axes = (max(1, int(length * 16)), max(1, int(width * 16)))
    dark = tuple(int(v * 0.8) for v in skin)
    cv2.ellipse(frame, c, axes, ang, 0, 360, skin, -1, cv2.LINE_AA, shift=4)
    cv2.ellipse(frame, c, axes, ang, 0, 360, dark, 1, cv2.LINE_AA, shift=4)
    # thumb
    t_ang = math.radians(ang + 70)
    tc = (int(round((uv[1][0] + 0.7 * width * math.cos(t_ang)) * 16)), int(round((uv[1][1] + 0.7 * width * math.sin(t_ang)) * 16)))
    t_axes = (max(1, int(0.5 * length * 16)), max(1, int(0.35 * width * 16)))
    cv2.ellipse(frame, tc, t_axes, ang + 30, 0, 360, skin, -1, cv2.LINE_AA, shift=4)
    if mask is not None:
        cv2.ellipse(mask, c, axes, ang, 0, 360, 1, -1, shift=4)
        cv2.ellipse(mask, tc, t_axes, ang + 30, 0, 360, 1, -1, shift=4)
    r = int(math.ceil(length + width)) + 2
    return int(uv[1][0]) - r, int(uv[1][1]) - r, int(uv[1][0]) + r, int(uv[1][1]) + r


# ---------------------------------------------------------------------------
# frames
# ---------------------------------------------------------------------------


def _object_yaws(seed: int, sim: "tt.SimulatedSequence") -> np.ndarray:
    """A small random turn of each object about its vertical axis (its texture's front mostly faces the cameras)."""
    rng = _rng(seed, "yaw", sim.id)
    return rng.normal(0, math.radians(20), size=len(sim.object_types))


def _configurations(sim: "tt.SimulatedSequence") -> list[tuple[int, int]]:
    """Frame ranges [a, b) over which the standing objects do not change."""
    changes = np.nonzero(np.any(np.diff(sim.object_held.astype(int), axis=0) != 0, axis=1))[0] + 1
    bounds = [0, *changes.tolist(), sim.frame_count]
    return [(a, b) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


def render_frames(sim: "tt.SimulatedSequence", camera: str, hand_mask: bool = False) -> Iterator[np.ndarray] | Iterator[tuple[np.ndarray, np.ndarray]]:
    """Yield the BGR frames of one camera; with ``hand_mask`` also the noise-free mask of visible skin of the operative arm."""
    if camera not in sim.cameras:
        raise ValueError(f"camera {camera!r} is not one of {', '.join(sim.cameras)}")
    cam = sim.cameras[camera]
    seed = sim.texture_seed
    person = sim.person
    skin = _skin(person)
    sleeve_col, cover = SLEEVE.get(person.name, ((90, 90, 90), 0.3))
    rng = _rng(sim.seed, "frames", sim.id, camera)
    T = sim.frame_count
    H, W = cam.height, cam.width

    room = _room_layer(camera, person.name, seed, (W, H)).copy()
    _wooden_board(room, cam, seed, sim.layout.name)
    _left_arm(room, cam, person)

    # lighting: slow global brightness and colour drift, a moving side gradient
    t = np.arange(T) / tt.FPS
    period = rng.uniform(8, 20)
    phase = rng.uniform(0, 2 * math.pi)
    gain = 1 + LIGHT_CHANGE * np.sin(2 * math.pi * t / period + phase) + rng.normal(0, 0.004, T).cumsum() * 0.2
    tint = rng.normal(0, 0.025, 3)
    tint_t = np.sin(2 * math.pi * t / (period * 1.7) + phase)[:, None] * tint[None]
    gains = gain[:, None] * (1 + tint_t)
    ramp = np.linspace(-1, 1, W, dtype=np.float32)[None, :, None] * np.linspace(0.6, 1.0, H, dtype=np.float32)[:, None, None]
    grad_levels = [np.repeat((ramp * k).astype(np.int16), 3, axis=2) for k in np.linspace(-14, 14, 15)]
    grad_t = np.clip(np.round(7 + 7 * np.sin(2 * math.pi * t / (period * 0.8) + 1.3 * phase)), 0, 14).astype(int)
    noise_bank = np.round(rng.normal(0, SENSOR_NOISE_SIGMA, (2 * H, 2 * W, 3))).astype(np.int16)

    shoulder, elbow, wrist = arm_chain(person, sim.hand_xyz)
    yaws = _object_yaws(seed, sim)
    types = sim.object_types

    for a, b in _configurations(sim):
        static = room.copy()
        standing = []
        for i, typ in enumerate(types):
            if sim.object_held[a, i]:
                continue
            rot = _yaw_rotation(yaws[i])
            res = render_object(cam, typ, sim.object_base[a, i], rot, seed)
            if res is not None:
                standing.append(res)
        standing.sort(key=lambda r: -r[3])
        for res in standing:
            _paste(static, res)
        for f in range(a, b):
            frame = static.copy()
            mask = np.zeros((H, W), np.uint8) if hand_mask else None
            hand_depth = float(cam.depth(sim.hand_xyz[f]))
            parts = []
            held_idx = np.nonzero(sim.object_held[f])[0]
            for i in held_idx:
                typ = types[i]
                tilt_rot = _tilt_rotation(float(sim.hand_tilt[f]), sim.hand_tilt_dir[f])
                rot = tilt_rot @ _yaw_rotation(yaws[i])
                pivot = sim.hand_xyz[f]
                base = pivot + tilt_rot @ (sim.object_base[f, i] - pivot)
                res = render_object(cam, typ, base, rot, seed)
                if res is not None:
                    parts.append(("object", res[3], res))
            parts.append(("arm", hand_depth, None))
            parts.sort(key=lambda p: -p[1])
            box = None
            for kind, _, res in parts:
                if kind == "object":
                    _paste(frame, res)
                    if mask is not None:  # the held object hides the hand behind it
                        (x0, y0, x1, y1), _, m, _ = res
                        mask[y0:y1, x0:x1][m > 0] = 0
                else:
                    _capsule(frame, None, cam, shoulder[f], elbow[f], 0.05, 0.045, sleeve_col)
                    _capsule(frame, mask, cam, elbow[f], wrist[f], 0.038, 0.028, skin)
                    if cover > 0:
                        sleeve_end = elbow[f] + cover * (wrist[f] - elbow[f])
                        _capsule(frame, None, cam, elbow[f], sleeve_end, 0.044, 0.040, sleeve_col)
                        if mask is not None:
                            tmp = np.zeros_like(mask)
                            _capsule(tmp, tmp, cam, elbow[f], sleeve_end, 0.044, 0.040, 1)
                            mask[tmp > 0] = 0
                    box = _hand_blob(frame, mask, cam, wrist[f], sim.hand_xyz[f], float(sim.hand_tilt[f]), skin)
                    if sim.hand_holds_sugar[f]:
                        _ellipse3d(frame, cam, sim.hand_xyz[f] + np.array([0, -0.02, 0.0]), 0.012, 0.01, (245, 250, 250))
            # standing objects nearer to the camera than the hand hide it
            if box is not None:
                x0, y0, x1, y1 = box
                for res in standing:
                    (a0, b0, a1, b1), _, m, dep = res
                    if dep < hand_depth and a0 < x1 and x0 < a1 and b0 < y1 and y0 < b1:
                        _paste(frame, res)
                        if mask is not None:
                            mask[b0:b1, a0:a1][m > 0] = 0
            g = gains[f]
            frame = cv2.multiply(frame, (float(g[0]), float(g[1]), float(g[2]), 0.0))
            oy, ox = int(rng.integers(0, H)), int(rng.integers(0, W))
            offset = cv2.add(noise_bank[oy : oy + H, ox : ox + W], grad_levels[grad_t[f]])
            frame = cv2.add(frame, offset, dtype=cv2.CV_8U)
            yield (frame, mask) if hand_mask else frame


def write_videos(sim: "tt.SimulatedSequence", root: Path) -> list[Path]:
    """Render every camera of ``sim`` to ``root/<camera>.avi`` (MJPG, frame-exact)."""
    root = Path(root)
    written = []
    for cid, cam in sim.cameras.items():
        path = root / f"{cid}.avi"
        with FrameWriter(path, tt.FPS, cam.width, cam.height, quality=VIDEO_QUALITY) as writer:
            for frame in render_frames(sim, cid):
                writer.write(frame)
        written.append(path)
    return written
