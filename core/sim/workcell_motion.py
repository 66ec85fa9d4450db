"""Motion model of the WORKCELL simulator (Hahn et al. section 4): persons, working actions, transfers, disturbances.

The right hand-forearm chain of a worker at an engine performs the cyclic
working sequence ``screw1 -> screw2 -> clean -> plug -> screw1 ...`` with
transfer motions in between, and is sometimes interrupted by a disturbance
(hand to the face, scratching, reaching elsewhere).  Everything here is in
world metres (z up) and seconds; the timeline is sampled at the rig's frame
interval ``dt = 71 ms``.

What a site position means: ``SITES[name]`` is where the *wrist* works at
that site (the point the paper's recogniser measures distances to); the
physical feature (screw head, plug socket, the area to clean) lies a hand
length further along the hand.  See :data:`SITE_FEATURES`.

Persons differ (Hahn et al.: two well-trained teachers, six less trained
persons who "were shown the actions by the teachers only once"): working
speed, spatial offset at each site, amplitude of the working motion, path
shape of transfers, dwell times and their regularity are person traits.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field

import numpy as np

DT = 0.071  # s between image triples (Hahn et al. section 4)
FPS = 1.0 / DT

CYCLE = ("screw1", "screw2", "clean", "plug")
TEACHERS = ("p1", "p2")
PERSONS = tuple(f"p{i}" for i in range(1, 9))

# Wrist working positions, world metres.  The engine block spans
# x [-0.32, 0.32], y [-0.22, 0.22], z [0.55, 0.95]; the worker stands at +y
# facing -y, so his right hand side is -x.  Sites are 0.2-0.38 m apart.
SITES: dict[str, np.ndarray] = {
    "screw1": np.array([-0.12, 0.10, 1.04]),
    "screw2": np.array([0.10, 0.12, 1.04]),
    "clean": np.array([-0.05, -0.08, 1.01]),
    "plug": np.array([0.22, -0.04, 1.11]),
}
# Physical features the hand touches (for rendering): screw heads, the middle
# of the area to be cleaned, the plug socket (on a raised housing).
SITE_FEATURES: dict[str, np.ndarray] = {
    "screw1": np.array([-0.12, 0.06, 0.955]),
    "screw2": np.array([0.10, 0.08, 0.955]),
    "clean": np.array([-0.05, -0.12, 0.952]),
    "plug": np.array([0.22, -0.09, 1.03]),
}
# Direction of the work at each site: the screw axis, the wiping axis, the insertion axis.
SCREW_AXIS = np.array([0.0, 0.0, -1.0])
WIPE_AXIS = np.array([1.0, 0.0, 0.0])
PLUG_AXIS = np.array([0.0, -0.35, -1.0]) / math.hypot(0.35, 1.0)

# Places a disturbance takes the hand to (all > 0.25 m from every site).
DISTURBANCE_KINDS = ("face", "scratch", "reach")
FACE_POINT = np.array([-0.06, 0.38, 1.53])  # the wrist; the hand reaches up to the face
SCRATCH_POINT = np.array([0.08, 0.46, 1.42])  # the left upper arm / shoulder
REACH_POINTS = (np.array([-0.50, 0.24, 0.98]), np.array([0.48, 0.30, 1.26]), np.array([-0.32, 0.52, 0.86]))

# Nominal right shoulder (world) of a standing worker and the direction an elbow prefers.
SHOULDER = np.array([-0.18, 0.40, 1.42])
ELBOW_PREFERENCE = np.array([-0.55, 0.25, -1.0])


@dataclass
class PersonStyle:
    """How one person works.  Lengths in metres, times in seconds, factors unitless.

    ``speed``: working speed factor (durations are divided by it);
    ``site_offset``: per-site systematic offset of the wrist working position;
    ``amplitude``: scale of the working motion (screw circle, wipe stroke, plug push);
    ``transfer_lift``/``transfer_bulge``: mean arc height and sideways bulge of transfers,
    ``path_spread``: their per-transfer spread; ``duration_cv``: per-repetition
    coefficient of variation of durations (dwell-time irregularity);
    ``pause_prob``/``pause_s``: chance and mean length of a hesitation at a site;
    ``position_jitter``: per-repetition spread of the working position;
    ``forearm``/``hand``/``upper_arm``: limb lengths; ``thickness``: the limb's radii over the
    renderer's anthropometric cone radii (people's builds differ; the tracker does not know it).
    """

    person: str
    teacher: bool
    speed: float
    site_offset: dict[str, np.ndarray]
    amplitude: float
    transfer_lift: float
    transfer_bulge: float
    path_spread: float
    duration_cv: float
    pause_prob: float
    pause_s: float
    position_jitter: float
    velocity_skew: float
    upper_arm: float
    forearm: float
    hand: float
    wipe_rate_hz: float
    screw_rate_hz: float
    thickness: float = 1.0


def _stable_hash(text: str) -> int:
    return zlib.crc32(text.encode("utf-8"))


def person_style(person: str, person_seed: int = 0) -> PersonStyle:
    """The traits of ``person``; the same (person, person_seed) always gives the same person.

    Teachers (``p1``, ``p2``) work regularly at nominal speed close to the
    sites; the others are slower on average and less regular (Hahn et al.
    section 4: "less well trained").
    """
    if not isinstance(person, str) or not person:
        raise ValueError(f"person must be a non-empty id like 'p3', got {person!r}")
    rng = np.random.default_rng(np.random.SeedSequence([int(person_seed), _stable_hash(person)]))
    teacher = person in TEACHERS
    offsets = {}
    for site in CYCLE:
        if teacher:
            off = rng.normal(0.0, 0.006, 3)
        else:
            off = rng.normal(0.0, 0.018, 3)
            n = np.linalg.norm(off)
            if n > 0.035:  # they still do the job at the site
                off *= 0.035 / n
        offsets[site] = off
    # drawn from a stream of its own, so adding it changed none of the traits drawn before it
    build = np.random.default_rng(np.random.SeedSequence([int(person_seed), _stable_hash(person), 2]))
    thickness = float(np.clip(np.exp(build.normal(0.0, 0.08)), 0.85, 1.2))
    if teacher:
        return PersonStyle(
            person=person, teacher=True, thickness=thickness, speed=float(rng.uniform(0.95, 1.1)), site_offset=offsets,
            amplitude=float(rng.uniform(0.95, 1.05)), transfer_lift=float(rng.uniform(0.05, 0.07)),
            transfer_bulge=float(rng.normal(0.0, 0.01)), path_spread=0.008, duration_cv=0.08,
            pause_prob=0.05, pause_s=0.25, position_jitter=0.004, velocity_skew=float(rng.uniform(-0.05, 0.05)),
            upper_arm=float(rng.uniform(0.29, 0.32)), forearm=float(rng.uniform(0.25, 0.28)), hand=float(rng.uniform(0.085, 0.095)),
            wipe_rate_hz=float(rng.uniform(1.0, 1.2)), screw_rate_hz=float(rng.uniform(1.4, 1.7)),
        )
    return PersonStyle(
        person=person, teacher=False, thickness=thickness, speed=float(rng.uniform(0.7, 1.05)), site_offset=offsets,
        amplitude=float(rng.uniform(0.65, 1.45)), transfer_lift=float(rng.uniform(0.02, 0.12)),
        transfer_bulge=float(rng.normal(0.0, 0.035)), path_spread=0.025, duration_cv=float(rng.uniform(0.18, 0.32)),
        pause_prob=float(rng.uniform(0.2, 0.5)), pause_s=float(rng.uniform(0.3, 0.9)), position_jitter=0.01,
        velocity_skew=float(rng.uniform(-0.25, 0.25)),
        upper_arm=float(rng.uniform(0.28, 0.34)), forearm=float(rng.uniform(0.24, 0.29)), hand=float(rng.uniform(0.08, 0.10)),
        wipe_rate_hz=float(rng.uniform(0.8, 1.4)), screw_rate_hz=float(rng.uniform(1.0, 1.9)),
    )


@dataclass
class Segment:
    """One labelled piece of the timeline: ``label`` over ``frames`` frames.

    ``wrist`` (n, 3) world metres; ``flexion`` (n,) wrist flexion (rad,
    hand bent towards the work); ``roll`` (n,) forearm pronation (rad).
    """

    label: str
    wrist: np.ndarray
    flexion: np.ndarray
    roll: np.ndarray
    kind: str = ""  # disturbance kind, or '' for regular segments

    @property
    def frames(self) -> int:
        return int(self.wrist.shape[0])


def minimum_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk position profile 10 s^3 - 15 s^4 + 6 s^5 on s in [0, 1] (Flash & Hogan 1985)."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s * s)


def _n_frames(seconds: float) -> int:
    return max(2, int(round(seconds / DT)))


def _local_s(n: int) -> np.ndarray:
    """Frame k of an n-frame segment sits at s = (k+1)/n: the previous frame ends at s = 0."""
    return (np.arange(n) + 1.0) / n


def _perpendicular_pair(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = direction / max(np.linalg.norm(direction), 1e-12)
    helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    a = np.cross(d, helper)
    a /= np.linalg.norm(a)
    return a, np.cross(d, a)


class MotionBuilder:
    """Builds the wrist timeline of one sequence segment by segment for one person."""

    def __init__(self, style: PersonStyle, rng: np.random.Generator):
        self.style = style
        self.rng = rng
        self.segments: list[Segment] = []
        self.position = SITES["plug"] + style.site_offset["plug"] + np.array([0.0, 0.04, 0.04])
        self.flexion = 0.5
        self.roll = 0.0

    # -- helpers -----------------------------------------------------------
    def _duration(self, nominal_s: float) -> float:
        st = self.style
        factor = float(np.clip(self.rng.normal(1.0, st.duration_cv), 0.55, 1.8))
        return nominal_s * factor / st.speed

    def _push(self, label: str, wrist: np.ndarray, flexion: np.ndarray, roll: np.ndarray, kind: str = "") -> None:
        self.segments.append(Segment(label, wrist, flexion, roll, kind))
        self.position = wrist[-1].copy()
        self.flexion = float(flexion[-1])
        self.roll = float(roll[-1])

    def _move(self, start: np.ndarray, end: np.ndarray, n: int, lift: float, bulge: float, skew: float) -> np.ndarray:
        """A curved point-to-point reach: minimum-jerk along the chord, an arc up and sideways."""
        s = _local_s(n)
        warped = s ** math.exp(skew)  # skew > 0: slow start, fast end
        p = minimum_jerk(warped)
        chord = end - start
        length = float(np.linalg.norm(chord))
        up = np.array([0.0, 0.0, 1.0])
        side = np.cross(chord, up)
        side = side / np.linalg.norm(side) if np.linalg.norm(side) > 1e-9 else np.array([1.0, 0.0, 0.0])
        arc = np.sin(np.pi * p)
        scale = min(1.0, length / 0.2)  # short moves arc less
        return start + p[:, None] * chord + (lift * scale * arc)[:, None] * up + (bulge * scale * arc)[:, None] * side

    def _blend(self, start: float, end: float, n: int) -> np.ndarray:
        return start + (end - start) * minimum_jerk(_local_s(n))

    def working_position(self, site: str) -> np.ndarray:
        st = self.style
        return SITES[site] + st.site_offset[site] + self.rng.normal(0.0, st.position_jitter, 3)

    # -- segments ----------------------------------------------------------
    def transfer(self, target: np.ndarray, label: str = "transfer", flexion_end: float = 0.6) -> None:
        """A transfer: a faster curved reach from the current position to ``target``."""
        st = self.style
        dist = float(np.linalg.norm(target - self.position))
        n = _n_frames(self._duration(0.42 + 1.5 * dist))
        lift = max(0.0, st.transfer_lift + self.rng.normal(0.0, st.path_spread))
        bulge = st.transfer_bulge + self.rng.normal(0.0, st.path_spread)
        skew = st.velocity_skew + self.rng.normal(0.0, 0.05 if st.teacher else 0.15)
        wrist = self._move(self.position, target, n, lift, bulge, skew)
        if not st.teacher and self.rng.random() < 0.35:
            # an imprecise arrival corrected by a small second sub-movement
            miss = self.rng.normal(0.0, 0.02, 3)
            k = max(2, n // 4)
            wrist[:-k] += miss * minimum_jerk(_local_s(n - k))[:, None]
            wrist[-k:] += miss * (1.0 - minimum_jerk(_local_s(k)))[:, None]
        self._push(label, wrist, self._blend(self.flexion, flexion_end, n), self._blend(self.roll, 0.0, n))

    def _pause(self, n_extra: int) -> tuple[np.ndarray, np.ndarray]:
        """A hesitation at the site: the hand hovers with a slight drift."""
        drift = self.rng.normal(0.0, 0.003, 3)
        wob = np.sin(np.linspace(0, np.pi, n_extra))[:, None] * drift
        return self.position + wob, np.full(n_extra, self.flexion)

    def hover_point(self, site: str, work: np.ndarray) -> np.ndarray:
        """Where a transfer to ``site`` ends: before the working position, along the approach."""
        if site.startswith("screw"):
            return work + np.array([0.0, 0.015, 0.045])
        if site == "plug":
            return work - PLUG_AXIS * 0.05
        return work + np.array([0.0, 0.02, 0.035])

    def action(self, site: str, work: np.ndarray) -> None:
        """The working action at ``site`` (hand already at the hover point)."""
        st = self.style
        rng = self.rng
        parts: list[np.ndarray] = []
        flex: list[np.ndarray] = []
        roll: list[np.ndarray] = []
        start = self.position.copy()
        if rng.random() < st.pause_prob:
            n = _n_frames(rng.exponential(st.pause_s) + 0.15)
            w, f = self._pause(n)
            parts.append(w)
            flex.append(f)
            roll.append(np.full(n, self.roll))
        if site.startswith("screw"):
            # approach, small rotary wrist motion (tightening), lift off
            n_app = _n_frames(self._duration(0.45))
            parts.append(self._move(start, work, n_app, 0.0, 0.0, 0.0))
            flex.append(self._blend(self.flexion, 1.0, n_app))
            roll.append(self._blend(self.roll, 0.0, n_app))
            dur = self._duration(2.4)
            n_rot = _n_frames(dur)
            t = np.arange(1, n_rot + 1) * DT
            rate = st.screw_rate_hz * rng.uniform(0.85, 1.15)
            radius = 0.012 * st.amplitude * rng.uniform(0.8, 1.2)
            ramp = np.minimum(1.0, np.minimum(t, t[-1] + DT - t) / 0.3)
            phase = 2 * np.pi * rate * t
            circle = np.stack([np.cos(phase), np.sin(phase), np.zeros_like(t)], axis=1) * (radius * ramp)[:, None]
            sink = (0.008 * t / t[-1])[:, None] * SCREW_AXIS  # the screw goes in
            parts.append(work + circle + sink)
            flex.append(np.full(n_rot, 1.0))
            roll.append(0.8 * st.amplitude * np.sin(phase) * ramp)
            n_ret = _n_frames(self._duration(0.3))
            end = work + sink[-1] + np.array([0.0, 0.01, 0.03])
            parts.append(self._move(parts[-1][-1], end, n_ret, 0.0, 0.0, 0.0))
            flex.append(self._blend(1.0, 0.8, n_ret))
            roll.append(self._blend(float(roll[-1][-1]), 0.0, n_ret))
        elif site == "clean":
            # wiping back and forth over the area in two or three bouts, each over another part
            # of it; a quick straight repositioning move between bouts looks like a transfer
            # (Hahn et al.: duplicates for cleaning "as a result of fast motion")
            stroke = 0.045 * st.amplitude * rng.uniform(0.85, 1.15)
            across = np.cross(np.array([0.0, 0.0, 1.0]), WIPE_AXIS)
            n_bouts = int(rng.integers(2, 4))
            total_s = self._duration(3.3)
            rate0 = st.wipe_rate_hz * rng.uniform(0.85, 1.15)
            pos = start
            flex_now, roll_now = self.flexion, self.roll
            for bout in range(n_bouts):
                centre = work + (rng.uniform(-0.045, 0.045) * st.amplitude) * across + rng.uniform(-0.02, 0.02) * WIPE_AXIS
                first = centre - WIPE_AXIS * stroke
                quick = bout > 0
                n_mv = _n_frames(rng.uniform(0.25, 0.4) / st.speed if quick else self._duration(0.3))
                parts.append(self._move(pos, first, n_mv, 0.0 if quick else 0.0, 0.0, 0.0))
                flex.append(self._blend(flex_now, 0.9, n_mv))
                roll.append(self._blend(roll_now, 0.0, n_mv))
                n_w = _n_frames(total_s / n_bouts * rng.uniform(0.7, 1.3))
                t = np.arange(1, n_w + 1) * DT
                rate = rate0 * (1.0 + 0.25 * np.sin(2 * np.pi * t / max(t[-1], DT) + rng.uniform(0, 6.3)))
                phase = np.cumsum(2 * np.pi * rate * DT)
                along = -stroke * np.cos(phase)
                drift = rng.normal(0.0, 0.01) * (t / t[-1])
                press = -0.006 * np.abs(np.sin(phase))
                wipe = centre + along[:, None] * WIPE_AXIS + drift[:, None] * across + press[:, None] * np.array([0.0, 0.0, 1.0])
                parts.append(wipe)
                flex.append(0.9 + 0.1 * np.sin(phase))
                roll.append(0.15 * np.sin(phase))
                pos, flex_now, roll_now = wipe[-1], float(flex[-1][-1]), float(roll[-1][-1])
            n_ret = _n_frames(self._duration(0.25))
            parts.append(self._move(pos, pos + np.array([0.0, 0.01, 0.025]), n_ret, 0.0, 0.0, 0.0))
            flex.append(self._blend(flex_now, 0.7, n_ret))
            roll.append(self._blend(roll_now, 0.0, n_ret))
        elif site == "plug":
            # approach the socket, push the plug in, hold, retract
            push = 0.03 * (0.5 + 0.5 * st.amplitude) * rng.uniform(0.85, 1.15)  # bounded by the plug's travel
            pre = work - PLUG_AXIS * push
            n_app = _n_frames(self._duration(0.7))
            parts.append(self._move(start, pre, n_app, 0.0, 0.0, 0.0))
            flex.append(self._blend(self.flexion, 0.4, n_app))
            roll.append(self._blend(self.roll, -0.3, n_app))
            n_push = _n_frames(self._duration(0.3))
            parts.append(self._move(pre, work, n_push, 0.0, 0.0, 0.0))
            flex.append(np.full(n_push, 0.4))
            roll.append(np.full(n_push, -0.3))
            n_hold = _n_frames(self._duration(0.5))
            jitter = rng.normal(0.0, 0.002, (n_hold, 3)).cumsum(axis=0) * 0.3
            parts.append(work + jitter)
            flex.append(np.full(n_hold, 0.4))
            roll.append(np.full(n_hold, -0.3))
            n_ret = _n_frames(self._duration(0.5))
            parts.append(self._move(parts[-1][-1], work - PLUG_AXIS * (push + 0.02), n_ret, 0.0, 0.0, 0.0))
            flex.append(self._blend(0.4, 0.6, n_ret))
            roll.append(self._blend(-0.3, 0.0, n_ret))
        else:
            raise ValueError(f"unknown working action {site!r}; the cycle is {', '.join(CYCLE)}")
        self._push(site, np.concatenate(parts), np.concatenate(flex), np.concatenate(roll))

    def disturbance(self, kind: str) -> None:
        """An interruption of the working sequence (label ``unknown``): out, something else, and stop there."""
        rng = self.rng
        st = self.style
        if kind == "face":
            target = FACE_POINT + rng.normal(0.0, 0.02, 3)
            osc_amp, osc_hz, hold_s, flex_t = 0.012, rng.uniform(1.5, 3.0), rng.uniform(1.2, 2.5), 0.2
        elif kind == "scratch":
            target = SCRATCH_POINT + rng.normal(0.0, 0.02, 3)
            osc_amp, osc_hz, hold_s, flex_t = 0.02, rng.uniform(3.0, 4.5), rng.uniform(1.0, 2.2), 1.0
        elif kind == "reach":
            target = REACH_POINTS[int(rng.integers(len(REACH_POINTS)))] + rng.normal(0.0, 0.03, 3)
            osc_amp, osc_hz, hold_s, flex_t = 0.008, rng.uniform(0.5, 1.2), rng.uniform(0.6, 1.6), 0.3
        else:
            raise ValueError(f"unknown disturbance kind {kind!r}; choose from {', '.join(DISTURBANCE_KINDS)}")
        dist = float(np.linalg.norm(target - self.position))
        n_out = _n_frames((0.5 + 1.3 * dist) / st.speed * rng.uniform(0.9, 1.2))
        out = self._move(self.position, target, n_out, rng.uniform(0.0, 0.06), rng.normal(0.0, 0.03), rng.normal(0.0, 0.1))
        n_hold = _n_frames(hold_s)
        t = np.arange(1, n_hold + 1) * DT
        a, b = _perpendicular_pair(rng.normal(0.0, 1.0, 3))
        ph = 2 * np.pi * osc_hz * t
        hold = target + osc_amp * (np.sin(ph)[:, None] * a + 0.5 * np.sin(0.5 * ph + 1.0)[:, None] * b)
        wrist = np.concatenate([out, hold])
        flexion = np.concatenate([self._blend(self.flexion, flex_t, n_out), np.full(n_hold, flex_t)])
        roll = np.concatenate([self._blend(self.roll, 0.0, n_out), 0.2 * np.sin(ph)])
        self._push("unknown", wrist, flexion, roll, kind)


def build_timeline(
    style: PersonStyle,
    rng: np.random.Generator,
    min_frames: int,
    first_site: str = "screw1",
    disturbances: list[tuple[str, int]] | None = None,
) -> list[Segment]:
    """Segments of the cyclic working sequence until at least ``min_frames`` frames are covered.

    The timeline starts with the transfer into ``first_site`` from the end of
    the previous action of the cycle.  ``disturbances`` are (kind, frame)
    pairs: each is inserted after the first working action that ends at or
    after that frame of the timeline (so never before the first action);
    the cycle then resumes with the next site.
    """
    if first_site not in CYCLE:
        raise ValueError(f"first_site {first_site!r} is not one of {', '.join(CYCLE)}")
    builder = MotionBuilder(style, rng)
    prev = CYCLE[(CYCLE.index(first_site) - 1) % len(CYCLE)]
    builder.position = builder.working_position(prev) + np.array([0.0, 0.01, 0.03])
    pending = sorted(disturbances or [], key=lambda kf: kf[1])
    index = CYCLE.index(first_site)
    total = 0
    while total < min_frames or pending:
        site = CYCLE[index % len(CYCLE)]
        work = builder.working_position(site)
        builder.transfer(builder.hover_point(site, work))
        builder.action(site, work)
        index += 1
        total = sum(s.frames for s in builder.segments)
        if pending and total >= pending[0][1]:
            builder.disturbance(pending.pop(0)[0])
            total = sum(s.frames for s in builder.segments)
    return builder.segments


def arm_chain(wrist: np.ndarray, flexion: np.ndarray, roll: np.ndarray, style: PersonStyle) -> np.ndarray:
    """Elbow, wrist and hand centre (T, 3, 3) of the right arm for a wrist trajectory.

    The elbow follows from two-link inverse kinematics between a shoulder that
    leans towards far targets and the wrist, on the side of the circle of
    possible elbows closest to :data:`ELBOW_PREFERENCE` (down and outwards).
    The hand centre lies ``style.hand`` from the wrist, along the forearm
    bent by ``flexion`` towards the work surface (down) and turned about the
    forearm by ``roll``.
    """
    wrist = np.asarray(wrist, dtype=float)
    a, b = style.upper_arm, style.forearm
    reach = a + b
    shoulder = shoulder_track(wrist, style)
    d_vec = wrist - shoulder
    d = np.linalg.norm(d_vec, axis=1)
    u = d_vec / d[:, None]
    dc = np.clip(d, abs(a - b) + 1e-3, reach - 1e-3)
    x = (a * a - b * b + dc * dc) / (2 * dc)
    r = np.sqrt(np.maximum(a * a - x * x, 0.0))
    pref = ELBOW_PREFERENCE / np.linalg.norm(ELBOW_PREFERENCE)
    e = pref[None, :] - (u @ pref)[:, None] * u
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    # with the distance clipped the elbow stays on the line to the wrist: keep the forearm length exact
    centre = shoulder + x[:, None] * u
    elbow0 = centre + r[:, None] * e
    fdir = wrist - elbow0
    fdir /= np.linalg.norm(fdir, axis=1, keepdims=True)
    elbow = wrist - b * fdir
    down = np.array([0.0, 0.0, -1.0])
    n1 = down[None, :] - (fdir @ down)[:, None] * fdir
    n1_norm = np.linalg.norm(n1, axis=1, keepdims=True)
    n1 = np.where(n1_norm > 1e-6, n1 / np.maximum(n1_norm, 1e-12), e)
    n2 = np.cross(fdir, n1)
    bend = np.cos(roll)[:, None] * n1 + np.sin(roll)[:, None] * n2
    hand_dir = np.cos(flexion)[:, None] * fdir + np.sin(flexion)[:, None] * bend
    hand = wrist + style.hand * hand_dir
    return np.stack([elbow, wrist, hand], axis=1)


def shoulder_track(wrist: np.ndarray, style: PersonStyle) -> np.ndarray:
    """Right-shoulder positions: the torso leans towards targets beyond a comfortable reach."""
    reach = style.upper_arm + style.forearm
    d_vec = wrist - SHOULDER
    d = np.linalg.norm(d_vec, axis=1)
    comfort = 0.88 * reach
    excess = np.logaddexp(0.0, (d - comfort) / 0.02) * 0.02  # smooth max(0, d - comfort)
    direction = d_vec / d[:, None]
    lean = direction * excess[:, None]
    lean[:, 2] *= 0.3  # leaning moves the shoulder mostly horizontally
    return SHOULDER + lean
