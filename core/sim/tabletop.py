"""The TABLETOP scene simulator (Li et al. 2007, section III).

A person sits behind a table with a cup, a tea can, a milk carton, a sugar
bowl and a plant on it and performs one of three tasks with the operative
(right) hand:

- ``water_plant``: take cup, water plant, put cup;
- ``prepare_tea``: take cup, put cup, take tea, pour cup, put tea,
  optionally take sugar, pour cup;
- ``prepare_coffee``: take cup, put cup, then take milk, pour cup, put milk,
  or take sugar, pour cup.

Each primitive is a 3D motion relative to its object (approach, grasp, lift,
carry, lower, release, withdraw; ``pour`` tilts the held container above the
cup; ``water`` pours from the cup above the plant).  Between primitives the
hand moves without touching anything, sometimes hovering close to another
object or gesturing in the air.  Four cameras with the positions and view
angles of Li et al. Table I observe the scene at 320x240 and 15 fps.

Ground truth conventions (documented in docs/simulator-tabletop.md):

- A primitive's ``start_frame`` is the frame the hand starts moving towards
  the primitive's target; its ``end_frame`` (the time stamp) is
  ``take``: the lift-off frame, the first frame the object is missing from
  ``objects.csv`` (sugar: the first frame the hand lifts out of the bowl,
  the bowl stays on the table); ``put``: the release frame, the first frame
  the object is back in ``objects.csv``; ``pour``/``water``: the last frame
  of the tilt back.
- ``pour`` is labeled on ``cup`` (the second object defines the context,
  Li et al. II-A), also when sugar is poured; ``water`` on ``plant``.
- The task label spans the first primitive's start to the last primitive's end.

Table II's counts follow per person and 15 repetitions of each task: 12 of
15 ``prepare_tea`` add sugar; 12 of 15 ``prepare_coffee`` use milk and the
other 3 sugar instead.  The first ``CANONICAL_REPETITIONS`` repetitions of
every person and task use the canonical layout (the training place of
Li et al. III-A); the others use random non-overlapping layouts.

Everything is seeded: the same seed gives identical files.
"""

from __future__ import annotations

import json
import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from ..formats import (
    Annotations,
    CameraSpec,
    HandTable,
    Label,
    ObjectRow,
    ObjectTable,
    SequenceMeta,
    write_annotations,
    write_package,
)
from ..geometry import Camera

# ---------------------------------------------------------------------------
# the scene
# ---------------------------------------------------------------------------

FPS = 15.0
IMAGE_WIDTH, IMAGE_HEIGHT = 320, 240
#: focal length in pixels: a 320x240 camera with about 58 degrees horizontal field of view
FOCAL_PX = 290.0
CAMERA_HEIGHT_ABOVE_FLOOR_M = 1.60
TABLE_HEIGHT_M = 0.72
#: table top extent (x across, y away from the cameras); centre at the world origin
TABLE_WIDTH_M, TABLE_DEPTH_M = 1.20, 0.80

#: Li et al. Table I: camera -> (distance to the table [m], pan [deg], tilt [deg])
TABLE_I_VIEWS: dict[str, tuple[float, float, float]] = {
    "cam1": (1.00, 17.3, 21.6),
    "cam2": (1.00, 0.0, 20.5),
    "cam3": (1.50, 0.0, 12.4),
    "cam4": (1.00, 30.4, 22.7),
}
CAMERA_IDS = tuple(TABLE_I_VIEWS)

TASKS = ("water_plant", "prepare_tea", "prepare_coffee")
REPETITIONS = 15
CANONICAL_REPETITIONS = 3
#: Table II per person: prepare_tea repetitions with sugar, prepare_coffee repetitions with milk
TEA_WITH_SUGAR = 12
COFFEE_WITH_MILK = 12

#: hand-position tracking noise in pixels (stationary std of an AR(1) process, per axis)
HAND_NOISE_SIGMA_PX = 1.5
HAND_NOISE_CORRELATION = 0.7
#: per-frame probability that the hand tracker loses the hand for 1-3 frames
HAND_DROPOUT_RATE = 0.004
#: object detection error in pixels (std of the centre, fixed while the object stands still)
OBJECT_NOISE_SIGMA_PX = 0.7
OBJECT_SIZE_NOISE = 0.03


@dataclass(frozen=True)
class ObjectKind:
    """An object type: footprint radius and height in metres, drawn shape."""

    type: str
    radius: float
    height: float
    shape: str  # "cylinder" | "box" | "plant"
    graspable: bool = True


OBJECT_KINDS: dict[str, ObjectKind] = {
    "cup": ObjectKind("cup", 0.040, 0.095, "cylinder"),
    "tea": ObjectKind("tea", 0.038, 0.140, "cylinder"),
    "milk": ObjectKind("milk", 0.036, 0.200, "box"),
    "sugar": ObjectKind("sugar", 0.050, 0.070, "cylinder", graspable=False),  # a bowl: the hand takes sugar out of it
    "plant": ObjectKind("plant", 0.085, 0.280, "plant", graspable=False),
}
OBJECT_TYPES = tuple(OBJECT_KINDS)

#: where objects may stand (x range, y range) in table coordinates, within the person's reach
PLACEMENT_REGION = ((-0.45, 0.42), (-0.22, 0.22))
MIN_GAP_M = 0.03


@dataclass(frozen=True)
class Person:
    """How one person moves: speed, path shape, amplitude and their spread between repetitions.

    Lengths in metres, times in seconds; ``speed`` > 1 is faster.
    """

    name: str
    speed: float
    arc_height: float  # peak rise of transport paths above the straight line
    lateral_bulge: float  # signed sideways curvature of transport paths
    velocity_skew: float  # >1: long deceleration (time warp exponent of the minimum-jerk profile)
    grasp_dwell_s: float
    approach_angle_deg: float  # approach direction relative to object->shoulder
    lift_height: float
    pour_side_deg: float  # where the container is held when pouring: 0 between cup and body, 90 to the person's right
    pour_hold_s: float
    tremor_m: float  # physiological jitter amplitude
    variability: float  # relative repetition-to-repetition spread
    distractor_rate: float  # probability of a non-touching detour between primitives
    shoulder: tuple[float, float, float]
    rest: tuple[float, float, float]


PERSONS: dict[str, Person] = {
    "p1": Person(
        "p1", speed=1.0, arc_height=0.11, lateral_bulge=0.04, velocity_skew=1.15, grasp_dwell_s=0.40,
        approach_angle_deg=10.0, lift_height=0.10, pour_side_deg=55.0, pour_hold_s=1.4, tremor_m=0.0025, variability=0.12,
        distractor_rate=0.35, shoulder=(-0.20, 0.62, 0.44), rest=(-0.16, 0.32, 0.03),
    ),
    "p2": Person(
        "p2", speed=1.30, arc_height=0.06, lateral_bulge=-0.06, velocity_skew=0.9, grasp_dwell_s=0.22,
        approach_angle_deg=-25.0, lift_height=0.14, pour_side_deg=25.0, pour_hold_s=1.0, tremor_m=0.0040, variability=0.18,
        distractor_rate=0.5, shoulder=(-0.14, 0.58, 0.40), rest=(-0.05, 0.28, 0.06),
    ),
}


@dataclass
class Layout:
    """Where the objects stand at the start (x, y of their base centres on the table top)
    and where the cup is put for preparing a drink."""

    name: str
    positions: dict[str, tuple[float, float]]
    work_spot: tuple[float, float]
    canonical: bool = False

    def to_dict(self) -> dict:
        return {"name": self.name, "canonical": self.canonical,
                "positions": {k: [round(v[0], 4), round(v[1], 4)] for k, v in self.positions.items()},
                "work_spot": [round(self.work_spot[0], 4), round(self.work_spot[1], 4)]}


#: the canonical (training) layout; the milk carton stands close to the tea can as in Li et al. Fig. 5
CANONICAL_LAYOUT = Layout(
    "canonical",
    {"cup": (-0.05, -0.02), "tea": (0.18, 0.06), "milk": (0.31, 0.09), "sugar": (-0.28, 0.00), "plant": (0.34, -0.12)},
    work_spot=(-0.12, 0.14),
    canonical=True,
)


def table_i_cameras(focal_px: Optional[float] = None, image_size: tuple[int, int] = (IMAGE_WIDTH, IMAGE_HEIGHT)) -> dict[str, Camera]:
    """The four cameras of Li et al. Table I, 160 cm above the floor.

    ``image_size`` (width, height): Li et al.'s 320x240 by default; another size keeps the field of
    view (the focal length scales with the width unless ``focal_px`` is given).

    "Distance to table" is read as the horizontal distance from the camera to
    the table's near edge along its viewing direction; every camera looks at
    the table centre (the world origin) with its pan and downward tilt.
    """
    width, height_px = check_image_size(image_size)
    if focal_px is None:
        focal_px = FOCAL_PX * width / IMAGE_WIDTH
    height = CAMERA_HEIGHT_ABOVE_FLOOR_M - TABLE_HEIGHT_M
    cams = {}
    for cid, (dist, pan, tilt) in TABLE_I_VIEWS.items():
        to_centre = dist + (TABLE_DEPTH_M / 2.0) / math.cos(math.radians(pan))
        cams[cid] = Camera.from_view(distance_m=to_centre, height_m=height, pan_deg=pan, tilt_deg=tilt,
                                     focal_px=focal_px, width=width, height=height_px)
    return cams


def parse_image_size(text: str) -> tuple[int, int]:
    """``"640x480"`` -> ``(640, 480)``, checked by :func:`check_image_size`; ValueError naming the problem."""
    w, sep, h = str(text).strip().lower().partition("x")
    try:
        size = (int(w), int(h))
    except ValueError:
        raise ValueError(f"image size must be WIDTHxHEIGHT, e.g. 640x480, got {text!r}") from None
    if not sep:
        raise ValueError(f"image size must be WIDTHxHEIGHT, e.g. 640x480, got {text!r}")
    return check_image_size(size)


def check_image_size(image_size: Sequence[int]) -> tuple[int, int]:
    """``(width, height)`` as ints; ValueError unless at least 64x48 and 4:3 (the cameras keep Table I's field of view)."""
    try:
        w, h = (int(v) for v in image_size)
    except (TypeError, ValueError):
        raise ValueError(f"image_size must be (width, height), got {image_size!r}") from None
    if w < 64 or h < 48 or w * 3 != h * 4:
        raise ValueError(f"image_size must be at least 64x48 with the 4:3 aspect of Li et al.'s cameras, got {w}x{h}")
    return w, h


# ---------------------------------------------------------------------------
# seeding
# ---------------------------------------------------------------------------


def _rng(seed: int, *keys: object) -> np.random.Generator:
    """A generator seeded from ``seed`` and stable keys (never Python's salted hash)."""
    words = [int(seed) & 0xFFFFFFFF] + [zlib.crc32(str(k).encode()) for k in keys]
    return np.random.default_rng(np.random.SeedSequence(words))


def sequence_id(person: str, task: str, repetition: int) -> str:
    return f"tabletop-{person}-{task}-{repetition:02d}"


def task_variant(seed: int, person: str, task: str, repetition: int, repetitions: int = REPETITIONS) -> dict[str, bool]:
    """Which optional parts a repetition has, so that a person's 15 repetitions give Table II's counts.

    ``prepare_tea``: ``TEA_WITH_SUGAR`` of 15 add sugar; ``prepare_coffee``:
    ``COFFEE_WITH_MILK`` of 15 use milk, the others sugar instead.
    """
    if not 1 <= repetition:
        raise ValueError(f"repetition must be >= 1, got {repetition}")
    order = _rng(seed, "variant", person, task).permutation(max(repetitions, repetition))
    rank = int(np.nonzero(order == repetition - 1)[0][0])  # position of this repetition in the shuffled list
    scale = repetitions / REPETITIONS
    if task == "prepare_tea":
        return {"milk": False, "sugar": rank < round(TEA_WITH_SUGAR * scale)}
    if task == "prepare_coffee":
        milk = rank < round(COFFEE_WITH_MILK * scale)
        return {"milk": milk, "sugar": not milk}
    if task == "water_plant":
        return {"milk": False, "sugar": False}
    raise ValueError(f"unknown task {task!r} (known: {', '.join(TASKS)})")


def _free(pos: tuple[float, float], radius: float, others: dict[str, tuple[float, float]], skip: Sequence[str] = ()) -> bool:
    for t, q in others.items():
        if t in skip:
            continue
        if math.hypot(pos[0] - q[0], pos[1] - q[1]) < radius + OBJECT_KINDS[t].radius + MIN_GAP_M:
            return False
    return True


def _in_region(p: tuple[float, float], margin: float = 0.0) -> bool:
    (x0, x1), (y0, y1) = PLACEMENT_REGION
    return x0 + margin <= p[0] <= x1 - margin and y0 + margin <= p[1] <= y1 - margin


def random_layout(rng: np.random.Generator, name: str) -> Layout:
    """A random non-overlapping layout; in half of them the milk carton stands next to the tea can."""
    (x0, x1), (y0, y1) = PLACEMENT_REGION
    for _attempt in range(1000):
        pos: dict[str, tuple[float, float]] = {}
        order = list(OBJECT_TYPES)
        rng.shuffle(order)
        milk_near_tea = rng.random() < 0.5
        ok = True
        for t in order:
            r = OBJECT_KINDS[t].radius
            for _try in range(200):
                if t == "milk" and milk_near_tea and "tea" in pos:
                    ang = rng.uniform(0, 2 * math.pi)
                    d = OBJECT_KINDS["tea"].radius + r + rng.uniform(0.04, 0.09)
                    p = (pos["tea"][0] + d * math.cos(ang), pos["tea"][1] + d * math.sin(ang))
                else:
                    p = (rng.uniform(x0 + r, x1 - r), rng.uniform(y0 + r, y1 - r))
                if _in_region(p, r) and _free(p, r, pos):
                    pos[t] = p
                    break
            else:
                ok = False
                break
        if not ok:
            continue
        for _try in range(200):
            w = (rng.uniform(-0.30, 0.10), rng.uniform(0.05, 0.20))
            if _free(w, OBJECT_KINDS["cup"].radius, pos, skip=("cup",)):
                return Layout(name, {t: pos[t] for t in OBJECT_TYPES}, w)
    raise RuntimeError("could not place the objects without overlap")  # pragma: no cover - region is ample


# ---------------------------------------------------------------------------
# motion: a timeline of per-frame hand positions
# ---------------------------------------------------------------------------


def _min_jerk(tau: np.ndarray) -> np.ndarray:
    """Minimum-jerk position profile s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 (Flash & Hogan 1985)."""
    return tau**3 * (10 - 15 * tau + 6 * tau**2)


@dataclass
class _PrimitiveRecord:
    verb: str
    type: str
    start: int
    end: int


class _Choreography:
    """Builds the hand trajectory frame by frame and records what happens to the objects.

    ``pos[f]`` is the hand centre at frame f; every motion appends frames.
    """

    def __init__(self, rng: np.random.Generator, person: Person, start: np.ndarray, objects: dict[str, np.ndarray]):
        self.rng = rng
        self.person = person
        self.pos: list[np.ndarray] = [np.asarray(start, float)]
        self.tilt: list[float] = [0.0]  # wrist roll of the hand (radians), tilts a held container
        self.tilt_dir = np.array([0.0, -1.0])  # horizontal direction the container's top leans to
        self.tilt_dirs: list[np.ndarray] = [self.tilt_dir]
        self.sugar_flags: list[bool] = [False]
        self.objects = {k: np.asarray(v, float) for k, v in objects.items()}  # current base positions
        self.held: Optional[str] = None
        self.held_offset = np.zeros(3)
        self.held_since = 0
        self.events: list[tuple[int, str, str, Optional[np.ndarray]]] = []  # (frame, "detach"/"attach", type, base)
        self.primitives: list[_PrimitiveRecord] = []
        self.carrying_sugar = False

    # -- helpers ------------------------------------------------------------
    @property
    def frame(self) -> int:
        return len(self.pos) - 1

    @property
    def here(self) -> np.ndarray:
        return self.pos[-1]

    def _append(self, pos: np.ndarray, tilt: float) -> None:
        self.pos.append(pos)
        self.tilt.append(tilt)
        self.tilt_dirs.append(self.tilt_dir)
        self.sugar_flags.append(self.carrying_sugar)

    def vary(self, value: float, spread: float = 1.0) -> float:
        """``value`` with the person's repetition-to-repetition variation."""
        return float(value * math.exp(self.rng.normal(0.0, self.person.variability * spread)))

    def frames(self, seconds: float) -> int:
        return max(2, int(round(seconds * FPS / self.person.speed)))

    def shoulder_dir(self, p: np.ndarray, angle_deg: float = 0.0) -> np.ndarray:
        """Horizontal unit vector from ``p`` towards the person's shoulder, turned by ``angle_deg``."""
        d = np.asarray(self.person.shoulder[:2]) - p[:2]
        d /= max(np.linalg.norm(d), 1e-9)
        a = math.radians(angle_deg)
        c, s = math.cos(a), math.sin(a)
        return np.array([c * d[0] - s * d[1], s * d[0] + c * d[1], 0.0])

    # -- motions ------------------------------------------------------------
    def move(self, target: np.ndarray, seconds: Optional[float] = None, arc: Optional[float] = None,
             bulge: Optional[float] = None, tilt_to: Optional[float] = None) -> None:
        """A minimum-jerk reach to ``target`` along a curved path (rise ``arc``, sideways ``bulge``)."""
        target = np.asarray(target, float)
        start = self.here
        dist = float(np.linalg.norm(target - start))
        if seconds is None:
            seconds = 0.6 + 1.3 * dist  # Fitts-like: longer moves take longer
        n = self.frames(self.vary(seconds, 0.8))
        arc = self.vary(self.person.arc_height) * min(1.0, dist / 0.3) if arc is None else arc
        bulge = self.vary(abs(self.person.lateral_bulge)) * math.copysign(1, self.person.lateral_bulge) * min(1.0, dist / 0.3) if bulge is None else bulge
        tau = np.arange(1, n + 1) / n
        s = _min_jerk(tau ** self.vary(self.person.velocity_skew, 0.3))
        horiz = target[:2] - start[:2]
        side = np.array([-horiz[1], horiz[0], 0.0]) / max(np.linalg.norm(horiz), 1e-9)
        shape = np.sin(np.pi * s)[:, None]
        path = start + (target - start) * s[:, None] + shape * (arc * np.array([0, 0, 1.0]) + bulge * side)
        t0 = self.tilt[-1]
        t1 = t0 if tilt_to is None else tilt_to
        for k in range(n):
            self._append(path[k], t0 + (t1 - t0) * s[k])

    def dwell(self, seconds: float, drift: float = 0.004) -> None:
        n = self.frames(self.vary(seconds, 0.8))
        base = self.here
        walk = np.cumsum(self.rng.normal(0, drift / math.sqrt(n), size=(n, 3)), axis=0)
        walk -= np.linspace(0, 1, n)[:, None] * walk[-1]  # come back to the start point
        for k in range(n):
            self._append(base + walk[k], self.tilt[-1])

    def detach(self, obj: str) -> None:
        """The object leaves the table from the next frame on and moves with the hand."""
        self.held = obj
        self.held_offset = self.here - self.objects[obj]
        self.held_since = self.frame + 1
        self.events.append((self.frame + 1, "detach", obj, None))

    def attach(self) -> None:
        """Release the held object where it stands now; it is on the table from the next frame."""
        assert self.held is not None
        base = self.here - self.held_offset
        base[2] = 0.0
        self.objects[self.held] = base
        self.events.append((self.frame + 1, "attach", self.held, base.copy()))
        self.held = None

    # -- primitives ---------------------------------------------------------
    def take(self, obj: str) -> None:
        """Approach, grasp, lift. Ends at lift-off (the first frame the object is gone)."""
        kind = OBJECT_KINDS[obj]
        start = self.frame
        base = self.objects[obj]
        d = self.shoulder_dir(base, self.rng.normal(self.person.approach_angle_deg, 12.0))
        if obj == "sugar":  # into the bowl, pick sugar out
            grasp = base + d * kind.radius * 0.3 + np.array([0, 0, kind.height + 0.02])
            pre = grasp + np.array([0, 0, self.vary(0.07)]) + d * 0.03
        else:
            grasp = base + d * (kind.radius + 0.035) + np.array([0, 0, min(0.55 * kind.height, 0.09)])
            pre = grasp + d * self.vary(0.06) + np.array([0, 0, self.vary(0.03)])
        self.move(pre)
        self.move(grasp, seconds=0.35, arc=0.0, bulge=0.0)
        self.dwell(self.person.grasp_dwell_s)
        end = self.frame + 1  # lift-off
        if obj == "sugar":
            self.carrying_sugar = True
        else:
            self.detach(obj)
        self.primitives.append(_PrimitiveRecord("take", obj, start, end))
        self.move(self.here + np.array([0, 0, self.vary(self.person.lift_height)]) + d * 0.03, seconds=0.45, arc=0.0, bulge=0.0)

    def put(self, spot: tuple[float, float]) -> None:
        """Carry the held object to ``spot``, lower, release. Ends at release (the first frame it is back)."""
        assert self.held is not None
        start = self.frame
        base = np.array([spot[0], spot[1], 0.0])
        place = base + self.held_offset
        pre = place + np.array([0, 0, self.vary(0.07)])
        self.move(pre, tilt_to=0.0)
        self.move(place, seconds=0.45, arc=0.0, bulge=0.0)
        self.dwell(0.2, drift=0.002)
        end = self.frame + 1
        obj = self.held
        self.attach()
        self.primitives.append(_PrimitiveRecord("put", obj, start, end))
        # withdraw: back off towards the body and up
        d = self.shoulder_dir(self.here)
        self.move(self.here + d * self.vary(0.08) + np.array([0, 0, self.vary(0.05)]), seconds=0.4, arc=0.0, bulge=0.0)

    def pour(self, target: str, container: str) -> None:
        """Bring the held container above ``target``, tilt, hold while pouring, tilt back.

        Ends with the tilt back. ``container`` is what is poured from (tea, milk, sugar, cup).
        """
        start = self.frame
        tb = self.objects[target]
        tk = OBJECT_KINDS[target]
        # a right hand pours from the right of the cup (pronating the wrist tilts the container leftwards)
        d = self.shoulder_dir(tb, self.rng.normal(self.person.pour_side_deg, 15.0))
        if container == "sugar":  # a spoon of sugar: short turn-over right above the cup
            pose = tb + d * 0.03 + np.array([0, 0, tk.height + self.vary(0.06)])
            max_tilt, hold = math.radians(self.rng.uniform(100, 130)), self.vary(0.5)
        elif target == "plant":  # water the soil at the plant's foot, around the stem
            pose = tb + d * (tk.radius + 0.05) + np.array([0, 0, self.vary(0.19)])
            max_tilt, hold = math.radians(self.rng.uniform(75, 100)), self.vary(self.person.pour_hold_s * 1.6)
        else:
            # held at grasp height g, the container's mouth is (height - g) from the hand; tilted, it
            # reaches over the cup: stand off by that much, just above the rim
            hk = OBJECT_KINDS[container]
            mouth = hk.height - float(self.held_offset[2])
            max_tilt, hold = math.radians(self.rng.uniform(80, 110)), self.vary(self.person.pour_hold_s)
            reach = tk.radius * 0.5 + mouth * math.sin(max_tilt) + 0.025
            pose = tb + d * reach + np.array([0, 0, tk.height + hk.radius + self.vary(0.03)])
        self.move(pose)
        self.tilt_dir = -d[:2]
        # tilting swings the hand centre towards the target and a little down
        tilted = self.here - d * 0.025 + np.array([0, 0, -0.02])
        self.move(tilted, seconds=0.5, arc=0.0, bulge=0.0, tilt_to=max_tilt)
        n = self.frames(hold)
        base = self.here
        phase = self.rng.uniform(0, 2 * math.pi)
        sway = 0.02 if target == "plant" else (0.008 if container == "sugar" else 0.004)
        freq = 4.0 if container == "sugar" else 0.8
        for k in range(1, n + 1):
            w = 2 * math.pi * freq * k / FPS + phase
            env = math.sin(math.pi * k / n)
            self._append(base + env * sway * np.array([math.cos(w), math.sin(w), 0.5 * math.sin(2 * w)]), max_tilt)
        self.move(pose + np.array([0, 0, 0.01]), seconds=0.5, arc=0.0, bulge=0.0, tilt_to=0.0)
        end = self.frame
        self.primitives.append(_PrimitiveRecord("water" if target == "plant" else "pour", target, start, end))
        if container == "sugar":
            self.carrying_sugar = False

    # -- motion that touches nothing -------------------------------------
    def detour(self, avoid: Sequence[str]) -> None:
        """With the person's rate: hover near an uninvolved object, or gesture in the air."""
        if self.rng.random() >= self.person.distractor_rate:
            return
        others = [t for t in self.objects if t not in avoid and t != self.held]
        if others and self.rng.random() < 0.6:
            t = others[int(self.rng.integers(len(others)))]
            kind = OBJECT_KINDS[t]
            d = self.shoulder_dir(self.objects[t], self.rng.normal(0, 35))
            # inside its vicinity (beta ~ 3 radii) but not touching
            near = self.objects[t] + d * (kind.radius + self.rng.uniform(0.04, 0.10)) + np.array([0, 0, kind.height * self.rng.uniform(0.4, 1.0) + self.rng.uniform(0.02, 0.08)])
            self.move(near)
            self.dwell(self.rng.uniform(0.2, 0.7))
        else:
            sh = np.asarray(self.person.shoulder)
            air = np.array([sh[0] + self.rng.uniform(-0.05, 0.2), sh[1] - self.rng.uniform(0.2, 0.4), self.rng.uniform(0.18, 0.35)])
            self.move(air)
            self.dwell(self.rng.uniform(0.3, 0.9))

    def rest(self, seconds: float) -> None:
        rest = np.asarray(self.person.rest) + self.rng.normal(0, 0.015, 3) * np.array([1, 1, 0.3])
        if np.linalg.norm(rest - self.here) > 0.01:
            self.move(rest)
        self.dwell(seconds)


def _spot_near(rng: np.random.Generator, ch: _Choreography, obj: str, around: tuple[float, float], spread: float) -> tuple[float, float]:
    """A free spot for ``obj`` near ``around`` (where it is put back)."""
    others = {t: (float(p[0]), float(p[1])) for t, p in ch.objects.items() if t != obj}
    r = OBJECT_KINDS[obj].radius
    for k in range(400):
        s = spread * (1 + k / 50)
        p = (around[0] + rng.normal(0, s), around[1] + rng.normal(0, s))
        if _in_region(p, r) and _free(p, r, others):
            return p
    raise RuntimeError(f"no free spot for {obj} near {around}")  # pragma: no cover


def _choreograph(rng: np.random.Generator, person: Person, task: str, layout: Layout, variant: dict[str, bool]) -> _Choreography:
    objs = {t: np.array([p[0], p[1], 0.0]) for t, p in layout.positions.items()}
    start = np.asarray(person.rest) + rng.normal(0, 0.01, 3) * np.array([1, 1, 0.3])
    ch = _Choreography(rng, person, start, objs)
    ch.dwell(rng.uniform(0.6, 1.4))
    cup_home = layout.positions["cup"]

    if task == "water_plant":
        ch.take("cup")
        ch.detour(("cup", "plant"))
        ch.pour("plant", "cup")
        ch.put(_spot_near(rng, ch, "cup", cup_home, 0.04))
    else:
        ch.take("cup")
        ch.put(_spot_near(rng, ch, "cup", layout.work_spot, 0.015))
        ch.detour(("cup",))
        containers = (["tea"] if task == "prepare_tea" else (["milk"] if variant["milk"] else []))
        for c in containers:
            home = (float(ch.objects[c][0]), float(ch.objects[c][1]))
            ch.take(c)
            ch.pour("cup", c)
            ch.put(_spot_near(rng, ch, c, home, 0.03))
            ch.detour((c, "cup"))
        if variant["sugar"]:
            ch.take("sugar")
            ch.pour("cup", "sugar")
    ch.rest(rng.uniform(0.8, 1.6))
    return ch


# ---------------------------------------------------------------------------
# the simulated sequence
# ---------------------------------------------------------------------------


@dataclass
class SimulatedSequence:
    """One simulated recording with its observations, ground truth and the 3D truth behind them.

    ``hand_xyz`` (T, 3) is the hand centre in world metres; ``object_base``
    (T, n, 3) each object's base centre (it moves with the hand while held),
    ``object_held`` (T, n) whether it is in the hand (then it has no rows in
    objects.csv), ``hand_tilt`` (T,) the wrist roll in radians that tilts a
    held container; ``hand_uv_true`` the noise-free projected hand per camera.
    """

    meta: SequenceMeta
    objects: ObjectTable
    hand: HandTable
    annotations: Annotations
    person: Person
    task: str
    repetition: int
    layout: Layout
    variant: dict[str, bool]
    seed: int
    cameras: dict[str, Camera]
    object_ids: list[str]
    object_types: list[str]
    hand_xyz: np.ndarray
    hand_tilt: np.ndarray
    object_base: np.ndarray
    object_held: np.ndarray
    hand_uv_true: dict[str, np.ndarray]
    hand_tilt_dir: np.ndarray
    hand_holds_sugar: np.ndarray
    texture_seed: int = 1
    manifest_extra: dict = field(default_factory=dict)

    @property
    def id(self) -> str:
        return self.meta.id

    @property
    def frame_count(self) -> int:
        return self.meta.frame_count

    def object_index(self, type_: str) -> int:
        return self.object_types.index(type_)

    def manifest_entry(self) -> dict:
        return {
            "id": self.id, "person": self.person.name, "task": self.task, "repetition": self.repetition,
            "layout": self.layout.name, "canonical_layout": self.layout.canonical,
            "uses_sugar": self.variant["sugar"], "uses_milk": self.variant["milk"],
            "cameras": list(self.cameras), "frame_count": self.frame_count,
            "object_positions": self.layout.to_dict()["positions"],
        }

    def render(self, camera: str):
        """Iterate the rendered BGR frames of one camera (core/sim/tabletop_render.py)."""
        from .tabletop_render import render_frames

        return render_frames(self, camera)


def _object_boxes(cam: Camera, kind: ObjectKind, base: np.ndarray) -> np.ndarray:
    """Image bounding boxes (x, y, w, h) of an upright object at bases (T, 3); NaN if out of view."""
    ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    if kind.shape == "box":
        ang = np.array([0.25, 0.75, 1.25, 1.75]) * np.pi
        ring = np.stack([np.cos(ang), np.sin(ang)], 1) * kind.radius * math.sqrt(2)
    else:
        ring = np.stack([np.cos(ang), np.sin(ang)], 1) * kind.radius
    pts = np.concatenate([np.c_[ring, np.zeros(len(ring))], np.c_[ring, np.full(len(ring), kind.height)]])
    world = base[:, None, :] + pts[None]
    uv = cam.project(world)
    lo, hi = np.nanmin(uv, axis=1), np.nanmax(uv, axis=1)
    box = np.c_[(lo + hi) / 2, hi - lo]
    centre_in = cam.in_image(box[:, :2])
    box[~centre_in] = np.nan
    return box


def _hand_noise(rng: np.random.Generator, n: int) -> np.ndarray:
    """AR(1) tracking error, stationary std ``HAND_NOISE_SIGMA_PX`` per axis."""
    rho = HAND_NOISE_CORRELATION
    e = rng.normal(0, HAND_NOISE_SIGMA_PX * math.sqrt(1 - rho**2), size=(n, 2))
    out = np.empty_like(e)
    out[0] = rng.normal(0, HAND_NOISE_SIGMA_PX, 2)
    for k in range(1, n):
        out[k] = rho * out[k - 1] + e[k]
    return out


def _dropouts(rng: np.random.Generator, n: int) -> np.ndarray:
    lost = np.zeros(n, bool)
    starts = np.nonzero(rng.random(n) < HAND_DROPOUT_RATE)[0]
    for s in starts:
        lost[s : s + int(rng.integers(1, 4))] = True
    return lost


def simulate_sequence(
    seed: int,
    person: str,
    task: str,
    repetition: int,
    layout: Layout | str | None = None,
    video: bool = True,
    repetitions: int = REPETITIONS,
    image_size: tuple[int, int] = (IMAGE_WIDTH, IMAGE_HEIGHT),
) -> SimulatedSequence:
    """Simulate one sequence.

    ``image_size`` (width, height) of the four cameras (Li et al.: 320x240); the scene, the motion
    and the seeds do not depend on it.

    ``layout``: a :class:`Layout`, ``"canonical"``, ``"random"`` or None (the
    first ``CANONICAL_REPETITIONS`` repetitions canonical, the rest random).
    ``video`` only decides whether ``meta`` names per-camera video files;
    frames are rendered on demand (:meth:`SimulatedSequence.render`,
    :func:`write_sequence`).
    """
    if person not in PERSONS:
        raise ValueError(f"unknown person {person!r} (known: {', '.join(PERSONS)})")
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r} (known: {', '.join(TASKS)})")
    if not isinstance(repetition, int) or repetition < 1:
        raise ValueError(f"repetition must be a positive integer, got {repetition!r}")
    p = PERSONS[person]
    sid = sequence_id(person, task, repetition)
    if layout is None:
        layout = "canonical" if repetition <= CANONICAL_REPETITIONS else "random"
    if layout == "canonical":
        layout = CANONICAL_LAYOUT
    elif layout == "random":
        layout = random_layout(_rng(seed, "layout", person, task, repetition), f"random-{person}-{task}-{repetition:02d}")
    elif not isinstance(layout, Layout):
        raise ValueError(f"layout must be a Layout, 'canonical', 'random' or None, got {layout!r}")
    variant = task_variant(seed, person, task, repetition, max(repetitions, repetition))
    rng = _rng(seed, "motion", person, task, repetition)
    ch = _choreograph(rng, p, task, layout, variant)

    T = len(ch.pos)
    # physiological tremor: low-pass filtered noise on top of the planned path
    tremor = rng.normal(0, 1, size=(T + 8, 3))
    kernel = np.hanning(9)
    kernel /= np.sqrt(np.sum(kernel**2))
    tremor = np.stack([np.convolve(tremor[:, k], kernel, mode="valid") for k in range(3)], 1)[:T] * p.tremor_m
    hand = np.asarray(ch.pos) + tremor
    tilt = np.asarray(ch.tilt)

    types = list(OBJECT_TYPES)
    ids = [f"{t}-1" for t in types]
    base = np.zeros((T, len(types), 3))
    held = np.zeros((T, len(types)), bool)
    for i, t in enumerate(types):
        base[:, i] = [layout.positions[t][0], layout.positions[t][1], 0.0]
    # replay the detach/attach events: a held object follows the hand
    holding: dict[int, tuple[int, np.ndarray]] = {}
    for frame, what, t, where in ch.events:
        i = types.index(t)
        if what == "detach":
            offset = ch.pos[frame - 1] - base[frame - 1, i]
            holding[i] = (frame, offset)
        else:
            f0, offset = holding.pop(i)
            held[f0:frame, i] = True
            base[f0:frame, i] = hand[f0:frame] - offset
            base[frame:, i] = where
    for i, (f0, offset) in holding.items():  # pragma: no cover - every task puts what it takes
        held[f0:, i] = True
        base[f0:, i] = hand[f0:] - offset

    cams = table_i_cameras(image_size=image_size)
    px = cams[next(iter(cams))].width / IMAGE_WIDTH  # the observation noise is defined at 320x240
    obs_rng = _rng(seed, "observe", person, task, repetition)
    rows: list[ObjectRow] = []
    uv_true: dict[str, np.ndarray] = {}
    hand_xy: dict[str, np.ndarray] = {}
    for cid, cam in cams.items():
        for i, t in enumerate(types):
            boxes = _object_boxes(cam, OBJECT_KINDS[t], base[:, i])
            # a fixed detection error per placement (the detector sees a static object the same way)
            changed = np.any(np.diff(base[:, i], axis=0) != 0, axis=1) | (np.diff(held[:, i].astype(int)) != 0)
            placement = np.cumsum(np.r_[False, changed])
            n_place = int(placement[-1]) + 1
            err_c = obs_rng.normal(0, OBJECT_NOISE_SIGMA_PX * px, size=(n_place, 2))
            err_s = np.exp(obs_rng.normal(0, OBJECT_SIZE_NOISE, size=(n_place, 2)))
            boxes[:, :2] += err_c[placement]
            boxes[:, 2:] *= err_s[placement]
            for f in np.nonzero(~held[:, i] & np.all(np.isfinite(boxes), axis=1))[0]:
                x, y, w, h = (round(float(v), 2) for v in boxes[f])
                rows.append(ObjectRow(int(f), cid, ids[i], t, x, y, w, h))
        uv = cam.project(hand)
        uv_true[cid] = uv
        noisy = uv + px * _hand_noise(obs_rng, T)
        noisy[_dropouts(obs_rng, T)] = np.nan
        noisy[~cam.in_image(uv)] = np.nan
        hand_xy[cid] = np.round(noisy, 2)

    camera_specs = [
        CameraSpec(id=cid, video=f"{cid}.avi" if video else None, width=cam.width, height=cam.height,
                   K=cam.K.tolist(), tilt_deg=TABLE_I_VIEWS[cid][2], pan_deg=TABLE_I_VIEWS[cid][1],
                   R=cam.R.tolist(), t=cam.t.tolist())
        for cid, cam in cams.items()
    ]
    meta = SequenceMeta(format="actrec.sequence/1", id=sid, scenario="tabletop", fps=FPS, frame_count=T,
                        cameras=camera_specs, objects="objects.csv", hand="hand2d.csv")
    labels = [Label(id=f"{sid}-p{k:02d}", layer="primitive", label=r.verb, object=r.type, start_frame=r.start, end_frame=r.end)
              for k, r in enumerate(ch.primitives)]
    labels.append(Label(id=f"{sid}-task", layer="task", label=task, start_frame=ch.primitives[0].start, end_frame=ch.primitives[-1].end))
    ann = Annotations(sequence=sid, labels=labels)
    return SimulatedSequence(
        meta=meta, objects=ObjectTable.from_rows(rows), hand=HandTable(hand_xy), annotations=ann, person=p, task=task,
        repetition=repetition, layout=layout, variant=variant, seed=seed, cameras=cams, object_ids=ids, object_types=types,
        hand_xyz=hand, hand_tilt=tilt, object_base=base, object_held=held, hand_uv_true=uv_true,
        hand_tilt_dir=np.asarray(ch.tilt_dirs), hand_holds_sugar=np.asarray(ch.sugar_flags), texture_seed=seed,
    )


def write_sequence(sim: SimulatedSequence, out: Path, video: bool = True) -> Path:
    """Write ``out/<sequence-id>/`` (sequence.json, objects.csv, hand2d.csv, templates/, videos) and return it.

    With ``video`` the four cameras are rendered (core/sim/tabletop_render.py)
    and every package carries ``templates/<type>.png`` and the view templates ``templates/<camera>/<type>.png``.
    """
    root = Path(out) / sim.id
    meta = sim.meta
    if video != any(c.video for c in meta.cameras):
        meta = meta.model_copy(deep=True)
        for c in meta.cameras:
            c.video = f"{c.id}.avi" if video else None
    if video:
        from .tabletop_render import write_templates, write_videos

        write_videos(sim, root)
        write_templates(root / "templates", sim.texture_seed, sim.cameras, sim.person)
    write_package(root, meta, objects=sim.objects, hand=sim.hand)
    return root


def _dataset_plan(small: bool) -> list[tuple[str, str, int]]:
    if small:
        # one canonical and one random layout per task, split over the two persons
        return [("p1", "water_plant", 1), ("p2", "water_plant", 4), ("p1", "prepare_tea", 4), ("p2", "prepare_tea", 1),
                ("p1", "prepare_coffee", 1), ("p2", "prepare_coffee", 5)]
    return [(p, t, r) for p in PERSONS for t in TASKS for r in range(1, REPETITIONS + 1)]


def _simulate_and_write(args: tuple) -> tuple[Path, dict, Annotations]:
    seed, person, task, rep, out, video, image_size = args
    sim = simulate_sequence(seed, person, task, rep, video=video, image_size=image_size)
    root = write_sequence(sim, out, video=video)
    return root, sim.manifest_entry(), sim.annotations


def simulate_dataset(out: Path, seed: int = 1, video: bool = True, small: bool = False, workers: Optional[int] = None,
                     image_size: tuple[int, int] = (IMAGE_WIDTH, IMAGE_HEIGHT)) -> list[Path]:
    """Write ``out/<sequence-id>/`` packages, ``out/annotations/<sequence-id>.json`` and ``out/manifest.json``.

    The default dataset follows Li et al. III: each task 15 times by 2
    persons (90 sequences, 4 cameras each).  ``small``: 6 sequences (2
    persons x 3 tasks, canonical and random layouts) for tests.  With video,
    sequences render in ``workers`` processes (default: up to 2).
    ``image_size``: the cameras' (width, height), Li et al.'s 320x240 by default.
    """
    image_size = check_image_size(image_size)
    from ..progress import Progress

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plan = _dataset_plan(small)
    jobs = [(seed, p, t, r, out, video, image_size) for p, t, r in plan]
    bar = Progress(len(jobs), desc="simulate tabletop")
    results: list[tuple[Path, dict, Annotations]] = []
    if workers is None:
        import os

        workers = min(2, os.cpu_count() or 1) if video and len(jobs) > 2 else 1
    try:
        if workers > 1:
            import multiprocessing as mp

            with mp.get_context("spawn").Pool(workers) as pool:
                for res in pool.imap(_simulate_and_write, jobs):
                    results.append(res)
                    bar.advance()
        else:
            for job in jobs:
                results.append(_simulate_and_write(job))
                bar.advance()
    finally:
        bar.close()
    manifest = {"format": "actrec.tabletop-manifest/1", "seed": seed, "video": video, "small": small, "image_size": list(image_size),
                "canonical_layout": CANONICAL_LAYOUT.to_dict(), "sequences": []}
    for root, entry, ann in results:
        write_annotations(out / "annotations" / f"{entry['id']}.json", ann)
        manifest["sequences"].append(entry)
    tmp = out / ".manifest.json.part"
    tmp.write_text(json.dumps(manifest, indent=1) + "\n")
    tmp.replace(out / "manifest.json")
    return [r[0] for r in results]
