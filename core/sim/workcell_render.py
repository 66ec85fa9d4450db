"""Rendered trinocular video for the WORKCELL simulator (Hahn et al. section 4).

What the three cameras of the rig see: a cluttered industrial background
(textured wall and floor, cabinets, shelves, a pillar: grey-value structure
everywhere), the engine on its stand, the worker's body, and the right
hand-forearm limb as the paper's cone model (forearm: two truncated cones;
hand: three truncated cones and one complete cone, Hahn et al. section 2),
projected with each camera's calibration.  Lighting changes slowly and
sometimes steps (a lamp, a passing shadow); every frame carries sensor noise.

Everything that does not move is drawn once per camera and sequence: the
background, and the engine as a separate layer pasted over the body.
Per frame only the body and the arm (convex silhouettes, ``cv2.fillConvexPoly``)
are drawn, the lighting gain applied and noise added.  Textures live in world
coordinates (planes warped by their homographies), so the three views agree
geometrically.

Occlusion: painter's order (background, body, engine, left arm, right-arm
cones far to near).  The rig looks down across the engine at the worker, so
the engine can hide the body but not the working hand, which is above it.
"""

from __future__ import annotations

import functools
import math
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import cv2
import numpy as np

from core.geometry import Camera
from core.progress import Progress
from core.sim.workcell_motion import SITE_FEATURES
from core.video import FrameWriter

# Colours (BGR, 0-255) before lighting.
SKIN_HAND = np.array([112.0, 150.0, 206.0])
SKIN_FOREARM = np.array([100.0, 136.0, 190.0])
SLEEVE = np.array([92.0, 58.0, 38.0])
JACKET = np.array([84.0, 54.0, 36.0])
HAIR = np.array([40.0, 42.0, 48.0])
LIGHT_DIR = np.array([0.35, -0.45, 0.82]) / np.linalg.norm([0.35, -0.45, 0.82])  # towards the main lamp
SHIFT = 4  # sub-pixel bits for cv2 drawing
SCENE_SEED = 20090  # one workcell: the same room in every sequence
NOISE_SIGMA = 3.0  # grey values
JPEG_QUALITY = 85  # MJPG: sharp edges for the contour tracker, ~25 kB per noisy frame
RIM_POINTS = 14
_RIM_COS = np.cos(np.linspace(0, 2 * np.pi, RIM_POINTS, endpoint=False))[:, None]
_RIM_SIN = np.sin(np.linspace(0, 2 * np.pi, RIM_POINTS, endpoint=False))[:, None]


# ---------------------------------------------------------------------------
# textures and planes
# ---------------------------------------------------------------------------


def _value_noise(rng: np.random.Generator, h: int, w: int, scale: float) -> np.ndarray:
    """Smooth random field in [-1, 1] of size (h, w) with features of about ``scale`` pixels."""
    small = rng.normal(0.0, 1.0, (max(2, int(h / scale) + 2), max(2, int(w / scale) + 2))).astype(np.float32)
    big = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    return np.clip(big / 2.0, -1.0, 1.0)


def _grain(rng: np.random.Generator, h: int, w: int, base: np.ndarray, contrast: float) -> np.ndarray:
    field = 0.6 * _value_noise(rng, h, w, 60) + 0.3 * _value_noise(rng, h, w, 12) + 0.1 * rng.normal(0, 1, (h, w)).astype(np.float32)
    img = np.clip(base[None, None, :] * (1.0 + contrast * field[..., None]), 0, 255)
    return img.astype(np.uint8)


def _wall_texture(rng: np.random.Generator) -> np.ndarray:
    """Back wall of the hall, 8 m x 3.2 m at 4 mm/px: concrete, panels, pipes, cabinets, signs, shelves."""
    h, w = 800, 2000
    img = _grain(rng, h, w, np.array([150.0, 152.0, 150.0]), 0.25)
    for x in range(0, w, 300):  # panel seams
        cv2.line(img, (x, 0), (x, h), (95, 95, 95), 3)
    for _ in range(int(rng.integers(3, 6))):  # horizontal pipes with a highlight
        y = int(rng.integers(40, 260))
        thick = int(rng.integers(10, 28))
        col = np.array(rng.choice([[60, 60, 60], [40, 90, 170], [170, 170, 165], [40, 40, 140]]), float)
        cv2.rectangle(img, (0, y), (w, y + thick), col.tolist(), -1)
        cv2.line(img, (0, y + thick // 3), (w, y + thick // 3), np.clip(col + 70, 0, 255).tolist(), 2)
    for _ in range(int(rng.integers(7, 11))):  # cabinets and boards
        x0, y0 = int(rng.integers(0, w - 200)), int(rng.integers(200, 600))
        bw, bh = int(rng.integers(80, 260)), int(rng.integers(80, 260))
        col = np.array(rng.choice([[120, 120, 118], [70, 74, 78], [150, 160, 165], [60, 110, 60], [200, 200, 195]]), float)
        cv2.rectangle(img, (x0, y0), (x0 + bw, y0 + bh), col.tolist(), -1)
        cv2.rectangle(img, (x0, y0), (x0 + bw, y0 + bh), (35, 35, 35), 2)
        for _ in range(int(rng.integers(0, 6))):
            cx, cy = x0 + int(rng.integers(8, max(9, bw - 8))), y0 + int(rng.integers(8, max(9, bh - 8)))
            cv2.circle(img, (cx, cy), int(rng.integers(3, 9)), (int(rng.integers(20, 230)),) * 3, -1)
    for _ in range(int(rng.integers(2, 5))):  # warning signs, yellow/black
        x0, y0 = int(rng.integers(0, w - 120)), int(rng.integers(150, 450))
        cv2.rectangle(img, (x0, y0), (x0 + 90, y0 + 60), (20, 200, 230), -1)
        for k in range(0, 90, 18):
            cv2.line(img, (x0 + k, y0 + 60), (x0 + k + 15, y0), (20, 20, 20), 5)
    for _ in range(2):  # shelves holding boxes
        x0, y0 = int(rng.integers(0, w - 500)), int(rng.integers(300, 520))
        for level in range(3):
            yy = y0 + level * 95
            cv2.rectangle(img, (x0, yy), (x0 + 480, yy + 8), (30, 80, 160), -1)
            x = x0 + 5
            while x < x0 + 460:
                bw = int(rng.integers(30, 90))
                bh = int(rng.integers(30, 85))
                g = int(rng.integers(60, 210))
                cv2.rectangle(img, (x, yy - bh), (x + bw, yy), (g - 20, g, g + 15), -1)
                cv2.rectangle(img, (x, yy - bh), (x + bw, yy), (g // 2,) * 3, 1)
                x += bw + int(rng.integers(3, 20))
    img = cv2.GaussianBlur(img, (3, 3), 0)
    return img


def _floor_texture(rng: np.random.Generator) -> np.ndarray:
    """Hall floor, 6 m x 4 m at 5 mm/px: concrete with stains, yellow walkway lines."""
    h, w = 800, 1200
    img = _grain(rng, h, w, np.array([118.0, 120.0, 122.0]), 0.3)
    for _ in range(25):
        c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        ax = (int(rng.integers(10, 60)), int(rng.integers(8, 40)))
        g = int(rng.integers(70, 105))
        cv2.ellipse(img, c, ax, float(rng.uniform(0, 180)), 0, 360, (g, g, g + 3), -1)
    for x in (180, 1020):  # walkway markings along y
        cv2.rectangle(img, (x, 0), (x + 20, h), (30, 190, 215), -1)
    img = cv2.GaussianBlur(img, (3, 3), 0)
    return img


def _face_texture(rng: np.random.Generator, base: np.ndarray, size: tuple[int, int] = (96, 96), contrast: float = 0.18) -> np.ndarray:
    img = _grain(rng, size[0], size[1], base, contrast)
    for _ in range(int(rng.integers(0, 4))):  # seams, ribs, labels
        if rng.random() < 0.5:
            y = int(rng.integers(0, size[0]))
            cv2.line(img, (0, y), (size[1], y), np.clip(base * 0.6, 0, 255).tolist(), 1)
        else:
            x = int(rng.integers(0, size[1]))
            cv2.line(img, (x, 0), (x, size[0]), np.clip(base * 1.25, 0, 255).tolist(), 1)
    return img


def _clip_polygon_near(Xc: np.ndarray, near: float = 0.05) -> np.ndarray:
    """Sutherland-Hodgman clip of a camera-frame polygon (n, 3) to z >= near."""
    out = []
    n = len(Xc)
    for i in range(n):
        a, b = Xc[i], Xc[(i + 1) % n]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            s = (near - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.asarray(out).reshape(-1, 3)


@dataclass
class Quad:
    """A planar textured rectangle: ``origin`` + u * ``axis_u`` + v * ``axis_v``, u, v in [0, 1] (metres in the axes)."""

    origin: np.ndarray
    axis_u: np.ndarray
    axis_v: np.ndarray
    texture: np.ndarray
    shade: float = 1.0

    @property
    def corners(self) -> np.ndarray:
        o, u, v = self.origin, self.axis_u, self.axis_v
        return np.stack([o, o + u, o + u + v, o + v])

    @property
    def normal(self) -> np.ndarray:
        n = np.cross(self.axis_u, self.axis_v)
        return n / np.linalg.norm(n)

    @property
    def centre(self) -> np.ndarray:
        return self.origin + 0.5 * (self.axis_u + self.axis_v)


def _draw_quad(img: np.ndarray, mask: Optional[np.ndarray], cam: Camera, quad: Quad, double_sided: bool = False) -> None:
    """Warp the quad's texture into ``img`` by the plane homography; mark ``mask``."""
    n = quad.normal
    to_cam = cam.centre - quad.centre
    if not double_sided and float(n @ to_cam) <= 0:
        return  # back face
    Xc = cam.to_camera(quad.corners)
    poly = _clip_polygon_near(Xc)
    if len(poly) < 3:
        return
    th, tw = quad.texture.shape[:2]
    # plane (texture px) -> camera: X = o + (x / tw) u + (y / th) v
    A = np.column_stack([cam.R @ quad.axis_u / tw, cam.R @ quad.axis_v / th, cam.R @ quad.origin + cam.t])
    H = cam.K @ A
    warped = cv2.warpPerspective(quad.texture, H, (cam.width, cam.height), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    uv = (poly @ cam.K.T)[:, :2] / poly[:, 2:3]
    region = np.zeros((cam.height, cam.width), np.uint8)
    pts = np.round(np.clip(uv, -1e5, 1e5) * (1 << SHIFT)).astype(np.int32)
    cv2.fillPoly(region, [pts], 255, lineType=cv2.LINE_8, shift=SHIFT)
    if quad.shade != 1.0:
        warped = cv2.convertScaleAbs(warped, alpha=quad.shade)
    cv2.copyTo(warped, region, img)
    if mask is not None:
        mask |= region


def _box_quads(rng: np.random.Generator, lo, hi, base, contrast: float = 0.18, shade_by_light: bool = True) -> list[Quad]:
    """The six faces of an axis-aligned box [lo, hi], outward normals, Lambert-shaded."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    dx, dy, dz = hi - lo
    ex, ey, ez = np.array([dx, 0, 0]), np.array([0, dy, 0]), np.array([0, 0, dz])
    faces = [
        (lo, ey, ex),  # bottom (-z)
        (lo + ez, ex, ey),  # top (+z)
        (lo, ex, ez),  # front (-y)
        (lo + ey, ez, ex),  # back (+y)
        (lo, ez, ey),  # -x
        (lo + ex, ey, ez),  # +x
    ]
    quads = []
    base = np.asarray(base, float)
    for o, u, v in faces:
        q = Quad(np.asarray(o, float), np.asarray(u, float), np.asarray(v, float), _face_texture(rng, base, contrast=contrast))
        if shade_by_light:
            q.shade = 0.55 + 0.55 * max(0.0, float(q.normal @ LIGHT_DIR))
        quads.append(q)
    return quads


@functools.lru_cache(maxsize=1)
def _scene() -> tuple[list[list[Quad]], list[list[Quad]], list[tuple[np.ndarray, float, np.ndarray]]]:
    """The static room (groups of quads drawn far to near), the engine (groups), and its round parts.

    Round parts are (centre, radius, BGR) discs on the engine top: screw heads.
    """
    rng = np.random.default_rng(SCENE_SEED)
    room: list[list[Quad]] = []
    # texture rows run top-down; both planes face the rig (normals -y and +z)
    wall = Quad(np.array([4.0, 1.75, 3.2]), np.array([-8.0, 0.0, 0.0]), np.array([0.0, 0.0, -3.2]), _wall_texture(rng))
    floor = Quad(np.array([-3.0, -2.25, 0.0]), np.array([6.0, 0.0, 0.0]), np.array([0.0, 4.0, 0.0]), _floor_texture(rng))
    room.append([wall])
    room.append([floor])
    # clutter behind the worker (y > 0.9) and beside him: cabinets, a pillar, a pallet with crates
    clutter = [
        ((-2.2, 1.2, 0.0), (-1.5, 1.75, 1.9), (110, 115, 120)),
        ((1.4, 1.25, 0.0), (2.3, 1.75, 1.4), (60, 120, 190)),
        ((-1.2, 1.35, 0.0), (-0.7, 1.75, 0.9), (80, 82, 85)),
        ((0.8, 1.0, 0.0), (1.2, 1.4, 0.5), (50, 110, 160)),
        ((0.85, 1.05, 0.5), (1.15, 1.35, 0.75), (70, 150, 200)),
        ((-0.45, 1.55, 0.0), (-0.15, 1.75, 2.8), (165, 165, 160)),  # pillar
        ((1.6, 0.9, 0.0), (2.1, 1.2, 0.12), (60, 110, 150)),  # pallet
        ((1.65, 0.95, 0.12), (2.0, 1.15, 0.5), (90, 160, 200)),
    ]
    groups = []
    for lo, hi, col in clutter:
        groups.append(_box_quads(rng, lo, hi, col, contrast=0.22))
    room.extend(groups)
    # the engine on its stand
    engine: list[list[Quad]] = []
    engine.append(_box_quads(rng, (-0.30, -0.20, 0.0), (0.30, 0.20, 0.52), (95, 100, 105), contrast=0.15))  # stand
    engine.append(_box_quads(rng, (-0.34, -0.24, 0.52), (0.34, 0.24, 0.55), (60, 62, 66), contrast=0.1))  # pallet plate
    engine.append(_box_quads(rng, (-0.32, -0.22, 0.55), (0.32, 0.22, 0.95), (70, 72, 76), contrast=0.2))  # engine block
    engine.append(_box_quads(rng, (-0.39, -0.16, 0.60), (-0.32, 0.16, 0.86), (40, 80, 140), contrast=0.2))  # intake, on the side
    engine.append(_box_quads(rng, (0.14, -0.16, 0.95), (0.30, -0.02, 1.02), (50, 52, 56), contrast=0.2))  # plug housing
    # the area to be cleaned and the plug socket as thin plates (drawn after the block)
    clean = Quad(np.array([-0.16, -0.19, 0.952]), np.array([0.22, 0.0, 0.0]), np.array([0.0, 0.13, 0.0]),
                 _face_texture(rng, np.array([150.0, 155.0, 160.0]), contrast=0.35))
    clean.shade = 0.55 + 0.55 * float(clean.normal @ LIGHT_DIR)
    socket = Quad(np.array([0.19, -0.14, 1.022]), np.array([0.06, 0.0, 0.0]), np.array([0.0, 0.07, 0.0]),
                  _face_texture(rng, np.array([25.0, 25.0, 28.0]), contrast=0.1))
    engine.append([clean, socket])
    screws = [(SITE_FEATURES[k] + np.array([0.0, 0.0, 0.001]), 0.014, np.array([190.0, 195.0, 200.0])) for k in ("screw1", "screw2")]
    return room, engine, screws


def _group_depth(cam: Camera, group: list[Quad]) -> float:
    return float(np.mean([np.linalg.norm(q.centre - cam.centre) for q in group]))


def _draw_disc(img: np.ndarray, mask: Optional[np.ndarray], cam: Camera, centre: np.ndarray, radius: float, colour: np.ndarray, normal=(0, 0, 1)) -> None:
    a = np.cross(normal, [1.0, 0.0, 0.0])
    if np.linalg.norm(a) < 1e-6:
        a = np.cross(normal, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    ang = np.linspace(0, 2 * np.pi, 20, endpoint=False)
    pts3 = centre + radius * (np.cos(ang)[:, None] * a + np.sin(ang)[:, None] * b)
    uv = cam.project(pts3)
    if not np.all(np.isfinite(uv)):
        return
    pts = np.round(uv * (1 << SHIFT)).astype(np.int32)
    cv2.fillConvexPoly(img, pts, colour.tolist(), lineType=cv2.LINE_AA, shift=SHIFT)
    cv2.polylines(img, [pts], True, (60, 60, 60), 1, lineType=cv2.LINE_AA, shift=SHIFT)
    if mask is not None:
        cv2.fillConvexPoly(mask, pts, 255, shift=SHIFT)


def static_layers(cam: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(background, engine image, engine mask) of one camera: the room, and the engine to paste over the body."""
    room, engine, screws = _scene()
    bg = np.zeros((cam.height, cam.width, 3), np.uint8)
    # wall, floor, then the clutter far to near
    for group in room[:2] + sorted(room[2:], key=lambda g: -_group_depth(cam, g)):
        for q in group:
            _draw_quad(bg, None, cam, q)
    # soft vignetting of the lens
    yy, xx = np.mgrid[0 : cam.height, 0 : cam.width].astype(np.float32)
    r2 = ((xx - cam.width / 2) ** 2 + (yy - cam.height / 2) ** 2) / (cam.width / 2) ** 2
    vignette = (1.0 - 0.18 * r2)[..., None]
    eng = np.zeros_like(bg)
    mask = np.zeros((cam.height, cam.width), np.uint8)
    # stand and plate below, block and side intake far to near, then what sits on top
    stand, plate, block, intake, housing, plates = engine
    for group in [stand, plate] + sorted([block, intake], key=lambda g: -_group_depth(cam, g)) + [housing, plates]:
        for q in group:
            _draw_quad(eng, mask, cam, q)
    for centre, radius, colour in screws:
        _draw_disc(eng, mask, cam, centre, radius, colour)
    bg = np.clip(bg * vignette, 0, 255).astype(np.uint8)
    eng = np.clip(eng * vignette, 0, 255).astype(np.uint8)
    return bg, eng, mask


# ---------------------------------------------------------------------------
# the cone model of the limb and the body
# ---------------------------------------------------------------------------


def cone_silhouette(cam: Camera, a: np.ndarray, b: np.ndarray, ra: float, rb: float) -> Optional[np.ndarray]:
    """Image outline (convex hull, pixels) of a truncated cone from ``a`` (radius ``ra``) to ``b`` (``rb``).

    The perspective image of a truncated cone is the convex hull of the
    images of its two rim circles; ``rb = 0`` gives a complete cone.
    """
    axis = b - a
    length = float(np.linalg.norm(axis))
    if length < 1e-6:
        return None
    e1, e2 = _perp(axis / length)
    ring = _RIM_COS * e1 + _RIM_SIN * e2
    pts3 = np.concatenate([a + ra * ring, b + max(rb, 1e-4) * ring])
    uv = cam.project(pts3)
    if not np.all(np.isfinite(uv)):
        return None
    return cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross costs ~40 us per call; this is a hot loop)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _perp(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors perpendicular to the unit vector ``d`` and to each other."""
    if abs(d[2]) < 0.9:
        e1 = np.array([d[1], -d[0], 0.0])  # d x z
    else:
        e1 = np.array([0.0, d[2], -d[1]])  # d x x
    e1 /= math.sqrt(float(e1 @ e1))
    return e1, _cross(d, e1)


def _fill(img: np.ndarray, outline: np.ndarray, colour) -> None:
    pts = np.round(outline * (1 << SHIFT)).astype(np.int32)
    cv2.fillConvexPoly(img, pts, [float(c) for c in colour], lineType=cv2.LINE_AA, shift=SHIFT)


def draw_cone(img: np.ndarray, cam: Camera, a: np.ndarray, b: np.ndarray, ra: float, rb: float, colour: np.ndarray) -> None:
    """A shaded truncated cone: the silhouette in its Lambert shade, a highlight towards the lamp."""
    outline = cone_silhouette(cam, a, b, ra, rb)
    if outline is None:
        return
    axis = (b - a) / max(np.linalg.norm(b - a), 1e-9)
    lit = math.sqrt(max(0.0, 1.0 - float(axis @ LIGHT_DIR) ** 2))  # a cylinder's lit fraction
    _fill(img, outline, np.clip(colour * (0.55 + 0.35 * lit), 0, 255))
    # highlight: a thinner cone shifted towards the light, perpendicular to the axis
    towards = LIGHT_DIR - float(axis @ LIGHT_DIR) * axis
    nt = np.linalg.norm(towards)
    if nt > 1e-6:
        off = towards / nt
        hi = cone_silhouette(cam, a + 0.35 * ra * off, b + 0.35 * rb * off, 0.5 * ra, 0.5 * rb)
        if hi is not None:
            _fill(img, hi, np.clip(colour * (0.8 + 0.35 * lit), 0, 255))


def limb_cones(elbow: np.ndarray, wrist: np.ndarray, hand: np.ndarray,
               thickness: float = 1.0) -> list[tuple[np.ndarray, np.ndarray, float, float, np.ndarray]]:
    """Hahn et al.'s hand-forearm model: forearm as two truncated cones, the hand as three
    truncated cones and a complete cone (fingertips), from the elbow-wrist-hand chain;
    ``thickness`` scales every radius (the person's build)."""
    fdir = wrist - elbow
    mid = elbow + 0.5 * fdir
    hvec = hand - wrist
    hlen = float(np.linalg.norm(hvec))
    hdir = hvec / max(hlen, 1e-9)
    palm = wrist + 0.45 * hlen * hdir
    knuckles = wrist + 1.15 * hlen * hdir
    fingers = wrist + 1.55 * hlen * hdir
    tip = wrist + 2.0 * hlen * hdir
    k = float(thickness)
    return [
        (elbow, mid, 0.043 * k, 0.037 * k, SKIN_FOREARM),
        (mid, wrist, 0.037 * k, 0.027 * k, SKIN_FOREARM),
        (wrist, palm, 0.027 * k, 0.040 * k, SKIN_HAND),
        (palm, knuckles, 0.040 * k, 0.035 * k, SKIN_HAND),
        (knuckles, fingers, 0.033 * k, 0.024 * k, SKIN_HAND),
        (fingers, tip, 0.024 * k, 0.0, SKIN_HAND),
    ]


HIP = np.array([-0.02, 0.62, 0.98])
SHOULDER_WIDTH = 0.38


def draw_body(img: np.ndarray, cam: Camera, shoulder: np.ndarray) -> None:
    """Torso (a box between hip and shoulders, leaning with the right shoulder) and head."""
    right = shoulder
    left = shoulder + np.array([SHOULDER_WIDTH, 0.05, 0.0])
    neck = 0.5 * (right + left) + np.array([0.0, 0.0, 0.04])
    up = neck - HIP
    up /= np.linalg.norm(up)
    side = left - right
    side -= (side @ up) * up
    side /= np.linalg.norm(side)
    depth = np.cross(side, up)
    half_w, half_d = 0.21, 0.12
    corners = []
    for base, w in ((HIP, 0.18), (neck - 0.02 * up, half_w)):
        for sx in (-1, 1):
            for sy in (-1, 1):
                corners.append(base + sx * w * side + sy * half_d * depth)
    uv = cam.project(np.asarray(corners))
    if np.all(np.isfinite(uv)):
        _fill(img, cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2), JACKET)
    # neck and head (a sphere's image is close to a circle at this distance)
    head = neck + 0.16 * up + np.array([0.0, -0.02, 0.0])
    outline = cone_silhouette(cam, neck - 0.03 * up, head - 0.06 * up, 0.055, 0.05)
    if outline is not None:
        _fill(img, outline, SKIN_HAND * 0.8)
    c = cam.project(head)
    z = float(cam.depth(head))
    if np.all(np.isfinite(c)) and z > 0:
        r = cam.K[0, 0] * 0.105 / z
        cv2.circle(img, tuple(int(v) for v in np.round(c * (1 << SHIFT))), int(r * (1 << SHIFT)), SKIN_HAND.tolist(), -1, cv2.LINE_AA, SHIFT)
        top = cam.project(head + np.array([0.0, 0.03, 0.035]))
        cv2.circle(img, tuple(int(v) for v in np.round(top * (1 << SHIFT))), int(0.85 * r * (1 << SHIFT)), HAIR.tolist(), -1, cv2.LINE_AA, SHIFT)
    # the left arm rests on the engine
    l_elbow = left + np.array([0.06, -0.12, -0.26])
    l_hand = np.array([0.30, 0.19, 0.985])  # on the corner of the engine, away from the sites
    for a, b, ra, rb, col in ((left, l_elbow, 0.055, 0.045, SLEEVE), (l_elbow, l_hand, 0.042, 0.03, SKIN_FOREARM)):
        draw_cone(img, cam, a, b, ra, rb, col)


def lighting_gain(n_frames: int, rng: np.random.Generator) -> np.ndarray:
    """Per-frame global brightness factor: a slow drift, one or two soft steps (a lamp, a passing shadow), flicker."""
    t = np.arange(n_frames) * 0.071
    g = 1.0 + 0.08 * np.sin(2 * np.pi * t / rng.uniform(8.0, 20.0) + rng.uniform(0, 2 * np.pi))
    for _ in range(int(rng.integers(1, 3))):
        t0, width, step = rng.uniform(0, t[-1]), rng.uniform(0.3, 1.5), rng.uniform(-0.2, 0.15)
        g += step / (1.0 + np.exp(-(t - t0) / (width / 4)))
    g += rng.normal(0.0, 0.008, n_frames)
    return np.clip(g, 0.5, 1.5)


class CameraRenderer:
    """Renders the frames of one camera of a simulated sequence."""

    def __init__(self, cam: Camera, seed: int, thickness: float = 1.0):
        self.cam = cam
        self.thickness = float(thickness)  # the person's build: every limb radius scaled
        self.bg, self.engine, self.engine_mask = static_layers(cam)
        rng = np.random.default_rng(seed)
        self.rng = rng
        # sensor noise: a bank larger than the image, cropped at a random offset per frame; kept as
        # its positive and negative parts in uint8 so two saturating cv2 ops apply it
        bank = np.round(rng.normal(0.0, NOISE_SIGMA, (cam.height + 64, cam.width + 64, 3)))
        self.noise_up = np.clip(bank, 0, 255).astype(np.uint8)
        self.noise_down = np.clip(-bank, 0, 255).astype(np.uint8)
        self.exposure = float(rng.uniform(0.94, 1.06))

    def frame(self, joints: np.ndarray, shoulder: np.ndarray, gain: float) -> np.ndarray:
        """One image: ``joints`` (3, 3) elbow, wrist, hand; ``shoulder`` (3,); global lighting ``gain``."""
        cam = self.cam
        img = self.bg.copy()
        draw_body(img, cam, shoulder)
        cv2.copyTo(self.engine, self.engine_mask, img)
        elbow, wrist, hand = joints
        k = self.thickness
        cones = [(shoulder, elbow, 0.058 * k, 0.047 * k, SLEEVE)] + limb_cones(elbow, wrist, hand, k)
        order = sorted(range(len(cones)), key=lambda i: -float(cam.depth(0.5 * (cones[i][0] + cones[i][1]))))
        for i in order:
            a, b, ra, rb, col = cones[i]
            draw_cone(img, cam, a, b, ra, rb, col)
        img = cv2.convertScaleAbs(img, alpha=gain * self.exposure)
        dy, dx = (int(v) for v in self.rng.integers(0, 64, 2))
        h, w = cam.height, cam.width
        img = cv2.add(img, self.noise_up[dy : dy + h, dx : dx + w])
        return cv2.subtract(img, self.noise_down[dy : dy + h, dx : dx + w])


def render_sequence_videos(sim, out: Path, progress: Optional[Progress] = None, threads: bool = True) -> list[Path]:
    """Render cam1..cam3 of ``sim`` (a :class:`core.sim.workcell.SimulatedSequence`) to ``out/<cam>.avi`` (MJPG).

    The cameras are rendered in parallel threads (OpenCV releases the GIL);
    ``progress`` advances by one per frame of the sequence.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    T = sim.truth.shape[0]
    gain = lighting_gain(T, np.random.default_rng(np.random.SeedSequence([sim.seed, 31])))
    paths = [out / f"{spec.id}.avi" for spec in sim.meta.cameras]
    done = [0] * len(sim.cameras)
    lock = threading.Lock()
    errors: list[BaseException] = []

    def work(k: int) -> None:
        try:
            cam = sim.cameras[k]
            renderer = CameraRenderer(cam, int(np.random.SeedSequence([sim.seed, 41, k]).generate_state(1)[0]), sim.style.thickness)
            with FrameWriter(paths[k], sim.meta.fps, cam.width, cam.height, quality=JPEG_QUALITY) as writer:
                for t in range(T):
                    writer.write(renderer.frame(sim.truth[t], sim.shoulder[t], float(gain[t])))
                    if progress is not None and k == 0:
                        with lock:
                            done[k] += 1
                            progress.advance()
        except BaseException as e:  # re-raised in the caller's thread
            errors.append(e)

    if threads:
        workers = [threading.Thread(target=work, args=(k,), daemon=True) for k in range(len(sim.cameras))]
        for w in workers:
            w.start()
        for w in workers:
            w.join()
    else:
        for k in range(len(sim.cameras)):
            work(k)
    if errors:
        raise errors[0]
    return paths
