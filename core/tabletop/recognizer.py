"""Li et al.'s view-adaptive recogniser for the tabletop scenario, behind core.recognizer.Recognizer.

Training (:meth:`TabletopRecognizer.fit`), from labeled packages of one camera:

1. per object thread, vicinity features and pre-segments (core.tabletop.features, Eq. 2-4);
2. each ground-truth primitive is matched to the pre-segment of an object of
   its type around its time stamp; the HMM learns the part of that segment
   from the label's start to ``tail_frames`` after its time stamp (the model
   ends just after the manipulation is complete, so the spotter fires there);
3. one semi-continuous left-right HMM per primitive ``"<verb>/<object type>"``
   with a codebook tied across all of them (core.hmm), plus -- our addition,
   see docs/tabletop.md -- a *background* model learned from the
   pre-segment frames that belong to no primitive (the hand passing or
   hovering near an object), which competes in the particle filter but
   never reports;
4. the task layer (Eq. 9-10) from the ground-truth primitive sequences of
   the task labels (:meth:`fit_tasks` replaces it with other sequences,
   e.g. detected ones, as in the paper's protocol).

Recognition (:meth:`TabletopRecognizer.run`) yields one
:class:`core.recognizer.TabletopTrace` per frame: hand, vicinities, the
particle set of each object with an open segment, the end probabilities
(Eq. 8), the features, and the events (a primitive when its end probability
exceeds the threshold, the task at the last frame).

Nothing about the vocabulary is hard-coded: object types, primitives and
tasks come from the training labels.
"""

from __future__ import annotations

import itertools
import math
from collections import Counter
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Iterator, Mapping, Optional

import numpy as np

from ..formats import Annotations, Event, SequencePackage
from ..hmm import TiedMixtureHMMSet
from ..recognizer import Recognizer, TabletopTrace, VicinityEllipse
from ..retime import retime_annotations, retime_package, same_rate, to_source_frame
from .features import GAMMA_BINS, ThreadFeatures, package_threads, segment_start_kind, segment_thread
from .spotting import FilterParams, ParticleFilter, SpotterTables
from .tasks import TaskLayer, measured_channel

MODEL_VERSION = 2
BACKGROUND = "_background"
SEP = "/"
VARIANT = "~"  # "pour/cup~carry": a context variant of a primitive's model, reported as "pour/cup"
CONTEXTS = ("free", "carry")


def primitive_symbol(verb: str, obj_type: str) -> str:
    """The model name of an object-specific primitive, e.g. ``take/cup``."""
    return f"{verb}{SEP}{obj_type}"


def split_symbol(symbol: str) -> tuple[str, str]:
    verb, _, obj = reported_symbol(symbol).partition(SEP)
    return verb, obj


def reported_symbol(name: str) -> str:
    """The primitive a model reports: its name without a context-variant suffix."""
    return name.partition(VARIANT)[0]


@dataclass
class TrainParams:
    """Choices the paper leaves open (defaults and reasons: docs/tabletop.md)."""

    beta: float = 3.0  # Li et al. III-A
    radius_rule: str = "half_max"  # or "learn": per object type, half_width where it covers the training labels as well as half_max
    adapt_vicinity: bool = True
    vicinity_quantile: float = 0.9
    vicinity_target: float = 0.7
    vicinity_max_scale: float = 4.0
    vicinity_min_scale: float = 1.0  # < 1: a vicinity may also shrink (a learned beta per type); 1 (default): Eq. 2's beta is the floor
    vertical_rule: str = "floor"  # "floor": b >= kappa * a (view-invariant); "scale": b * k_b (learned on the training view only)
    start_prior: bool = True
    start_prior_pseudocount: float = 0.0
    start_prior_min_share: float = 0.4
    background_share: float = 0.0  # > 0: the background model's fixed share of the start prior
    background_pool: float = 5.0  # pseudo-segments of the pooled (all object types) background share added to each type's own counts
    presence_symbol: bool = True
    carry_symbol: bool = True
    context_variants: bool = True
    min_variant_examples: int = 3
    n_codebook: int = 16
    codebook_restarts: int = 1  # k-means seedings of the tied codebook; the tightest wins
    mixture_prior: float = 30.0  # pseudo-frames of a Dirichlet prior on each state's weights, centred on its model's pooled weights
    frames_per_state: float = 3.0
    min_states: int = 2
    max_states: int = 8
    max_jump: int = 1
    tail_frames: int = 3
    n_iter: int = 25
    background: bool = True
    background_states: int = 3  # a left-right filler (enter, linger, leave); 1 state was too weak against one-primitive objects
    min_background_frames: int = 3
    exit_frames: int = 3
    calibrate_detection: bool = True
    calibration: str = "held_out"  # "held_out": each training sequence replayed by models trained on the others; "self": by the final models
    fit_floor_quantile: float = 0.05  # a detection's window must fit its model at least as well (per frame) as this quantile of its training segments
    task_smoothing: float = 0.05
    task_threshold_fraction: float = 0.0  # Th_i = 0: a task must explain the sequence better than the random model (0.5 rejected 6 of 108 clean sequences)
    task_threshold_quantile: float = 0.1
    task_insertion: float = 0.1  # the task layer's detection channel (tasks.py): about one detection in ten is spurious ...
    task_deletion: float = 0.1  # ... and one primitive in ten missed (the experiment measures both); both 0: Eq. 9 as printed
    seed: int = 0

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> "TrainParams":
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(params) - set(known))
        if unknown:
            raise ValueError(f"unknown tabletop training parameter(s): {', '.join(unknown)} (known: {', '.join(known)})")
        out = cls()
        for k, v in params.items():
            kind = type(getattr(out, k))
            if kind is bool and isinstance(v, str):
                v = v.lower() in ("1", "true", "yes")
            setattr(out, k, kind(v))
        if out.beta <= 0:
            raise ValueError(f"beta must be positive, got {out.beta}")
        if out.min_states < 1 or out.max_states < out.min_states:
            raise ValueError("need 1 <= min_states <= max_states")
        return out


#: when a primitive's detection is stamped (see TabletopRecognizer._calibrate_detection)
DETECTION_RULES = ("first", "peak", "last", "exit", "mean")
#: the training view replayed as if seen by views that scale (d, v) like the ends of Li et al.'s theta range
CALIBRATION_STRETCH = (0.85, 1.0, 1.15)

RUN_DEFAULTS: dict[str, Any] = {
    "N": 1000,
    "M": 50,
    "threshold": 0.2,
    "theta_low": 0.8,
    "theta_high": 1.2,
    "sigma_theta": 0.1,
    "scaling": True,
    "top_down": True,  # Li et al. Fig. 1a: the task layer's prediction restricts which primitives particles start
    "top_down_skip": 1,  # the top-down prediction tolerates this many missed primitives
    "top_down_repeat": True,  # ... and a premature detection of the last one (it stays possible once more)
    "seed": 0,
    "max_per_segment": 0,  # 0: each primitive at most once per segment, any number of different ones
    "detection": "auto",  # "auto": each primitive's calibrated rule; "peak": at the highest Pend of the segment; "first": at the first crossing; "last": where the Pend run around the peak falls below the threshold; "exit": detected as by "peak", stamped at the hand's exit from the vicinity plus the learned offset
    "nms_frames": 8,
    "start_spread": 0.5,  # > 0: particles of a segment's first frame may start in the first share of a model's states
    "restart_spread": 0.25,  # > 0: restarts later in a segment may also start in the first share of a model's states
    "follow_exit": True,  # the filter also sees the frames while the segment's end is not yet confirmed (hand outside < exit_frames)
    "view_stretch": 1.0,  # calibration only: d and v multiplied as by another view (1: as observed)
    "emission": "mixture",  # the particles' observation model: Eq. 7's per-state Gaussian or the semi-continuous "mixture"
    "fit_check": "background",  # "background": a primitive is reported only if its HMM explains the frames before it at least as well as the filler; "floor": as well as its learned floor; "off"
}


# ---------------------------------------------------------------------------
# training data from labels
# ---------------------------------------------------------------------------


@dataclass
class TrainingData:
    primitives: dict[str, list[tuple[np.ndarray, np.ndarray]]]
    background: list[tuple[np.ndarray, np.ndarray]]
    unmatched: list[str]  # label ids without a pre-segment near their time stamp
    # (object type, segment start kind) -> model name -> number of training segments
    start_counts: dict[tuple[str, str], dict[str, int]]
    # reported primitive -> (label end frame - last frame of the hand inside its pre-segment) per training label
    exit_offsets: dict[str, list[int]] = field(default_factory=dict)


def learn_radius_rules(samples: list[tuple[SequencePackage, Annotations]], camera: str, tp: TrainParams) -> dict[str, str]:
    """Per object type, the object radius rule of Eq. 2 (our addition, ``radius_rule="learn"``).

    The footprint rule ``half_width`` (the vicinity lies on the table plane)
    is used for a type when its pre-segments contain at least as many of the
    type's labeled time stamps as those of ``half_max`` (the larger image
    extent, which grows with a tall object's height); otherwise ``half_max``.
    A smaller vicinity keeps passing hands out (the plant), but where the
    hand's grasp of a small object lies outside the footprint (putting a
    narrow box down) the larger extent is needed.
    """
    covered: dict[str, dict[str, int]] = {}
    for rule in ("half_width", "half_max"):
        for pkg, ann in samples:
            _hand, threads = package_threads(pkg, camera, tp.beta, rule)
            segs = {i: segment_thread(th, tp.exit_frames) for i, th in enumerate(threads)}
            for lab in ann.layer("primitive"):
                hit = any(s <= lab.end_frame <= e for i, th in enumerate(threads) if th.track.type == lab.object for s, e in segs[i])
                covered.setdefault(lab.object or "", {}).setdefault(rule, 0)
                covered[lab.object or ""][rule] += int(hit)
    return {typ: ("half_width" if c.get("half_width", 0) >= c.get("half_max", 0) else "half_max") for typ, c in sorted(covered.items())}


def learn_vicinity_scale(samples: list[tuple[SequencePackage, Annotations]], camera: str, tp: TrainParams,
                         radius_rules: Optional[dict[str, str]] = None) -> tuple[dict[str, tuple[float, float]], dict[str, float]]:
    """Per object type, how much to widen the Eq. 2 vicinity so the labeled manipulations lie inside it.

    For every primitive label, the hand's closest approach to an object of
    the label's type in the frames ``[end - tol, end]`` is taken in
    vicinity-normalised coordinates ``(|h'_x| / a, |h'_y| / b)``; the scale
    per axis is the ``vicinity_quantile`` of those values over the type's
    labels divided by ``vicinity_target``, clipped to [1, vicinity_max_scale].
    It only ever widens: Eq. 2 with beta stays the floor.  Why: the paper's
    vicinity is a flat table-plane ellipse, while some manipulations happen
    well above an object (pouring into a cup), where Eq. 2 alone never lets
    the segment start.

    Returns ``(axis_scale, vertical_floor)``.  With ``vertical_rule="floor"``
    (default) the vertical widening is a floor ``b >= kappa * a`` with kappa
    the quantile of ``|h'_y| / a`` over ``vicinity_target`` (the height of a
    hand above an object shows in the image in proportion to ``a`` in every
    view, while ``b`` shrinks with the tilt: a factor on ``b`` learned on
    camera 2 under-widens a flatter view); ``"scale"`` multiplies ``b``.
    """
    if tp.vertical_rule not in ("floor", "scale"):
        raise ValueError(f"vertical_rule must be 'floor' or 'scale', got {tp.vertical_rule!r}")
    ratios: dict[str, list[tuple[float, float]]] = {}
    over_a: dict[str, list[float]] = {}
    for pkg, ann in samples:
        hand, threads = package_threads(pkg, camera, tp.beta, radius_rules or tp.radius_rule)
        for lab in ann.layer("primitive"):
            best = None
            for th in threads:
                if th.track.type != lab.object:
                    continue
                lo, hi = max(0, lab.end_frame - lab.tolerance), lab.end_frame + 1
                d = th.d[lo:hi]
                if not np.isfinite(d).any():
                    continue
                k = lo + int(np.nanargmin(d))
                if best is None or th.d[k] < best[0]:
                    rel = hand[k] - th.track.box[k, :2]
                    best = (th.d[k], abs(rel[0]) / th.a[k], abs(rel[1]) / th.b[k], abs(rel[1]) / th.a[k])
            if best is not None:
                ratios.setdefault(lab.object, []).append(best[1:3])
                over_a.setdefault(lab.object, []).append(best[3])
    out, floor = {}, {}
    for typ, r in sorted(ratios.items()):
        q = np.quantile(np.asarray(r), tp.vicinity_quantile, axis=0) / tp.vicinity_target
        if q.max() < 1.0:
            # every manipulation of this type lies deep inside: shrink both axes alike (a smaller beta for
            # this type, e.g. a tall object whose image height inflates r), so passing hands stay outside
            k = np.full(2, max(float(q.max()), tp.vicinity_min_scale))
        else:
            k = np.clip(q, 1.0, tp.vicinity_max_scale)
        if tp.vertical_rule == "floor":
            kappa = float(np.quantile(over_a[typ], tp.vicinity_quantile)) / tp.vicinity_target / k[0]
            out[typ] = (round(float(k[0]), 4), round(float(min(k[1], 1.0)), 4))
            if k[1] > 1.0:  # only where Eq. 2's b was too small on the training view
                floor[typ] = round(float(min(kappa, tp.vicinity_max_scale)), 4)
        else:
            out[typ] = (round(float(k[0]), 4), round(float(k[1]), 4))
    return out, floor


def learn_fit_floors(hmms: TiedMixtureHMMSet, primitives: Mapping[str, list[tuple[np.ndarray, np.ndarray]]], quantile: float) -> tuple[dict[str, float], dict[str, int]]:
    """Per primitive model, the floor of how well it must explain a detection's window (our addition).

    Eq. 6 normalises the particle weights over the models of one object, so
    some model always wins, even when none fits (a hand passing an object
    that training never showed near it).  The check is absolute: the forward
    log-likelihood per frame of the model on its own training segments; the
    floor is its ``quantile``; the window is the median training length.
    Both use :meth:`TiedMixtureHMMSet.window_log_likelihood` (free start
    state, no exit): a run-time window is not aligned with the primitive's start.
    At run time a detection stands only if the last window frames (within
    the pre-segment) score at least the floor.
    """
    if not 0 < quantile < 1:
        raise ValueError(f"fit_floor_quantile must be in (0, 1), got {quantile}")
    floors, windows = {}, {}
    for name, segs in primitives.items():
        per_frame = [hmms.window_log_likelihood(name, x, y) / len(x) for x, y in segs if len(x)]
        per_frame = [v for v in per_frame if math.isfinite(v)]
        if per_frame:
            floors[name] = round(float(np.quantile(per_frame, quantile)), 6)
            windows[name] = int(np.median([len(x) for x, _ in segs]))
    return floors, windows


def observation_symbols(th: ThreadFeatures, presence: bool, carry: bool = False) -> np.ndarray:
    """The discrete observation per frame: the gamma bin (Li et al. Eq. 4), and with ``presence``
    also whether the object is detected in that frame (``bin + 3 * present``; our addition), and with
    ``carry`` whether another object is missing, i.e. carried by the hand (``+ 6 * carrying``; our addition)."""
    y = th.gamma_bin.copy()
    if presence:
        y = np.where(y >= 0, y + GAMMA_BINS * th.track.present.astype(np.int64), -1)
    if carry:
        if th.carrying is None:
            raise ValueError(f"thread {th.track.object!r} has no carrying flags (build it with package_threads)")
        y = np.where(y >= 0, y + GAMMA_BINS * (2 if presence else 1) * th.carrying.astype(np.int64), -1)
    return y


def n_observation_symbols(presence: bool, carry: bool = False) -> int:
    return GAMMA_BINS * (2 if presence else 1) * (2 if carry else 1)


def _window_obs(th: ThreadFeatures, f0: int, f1: int, presence: bool, carry: bool = False) -> tuple[np.ndarray, np.ndarray]:
    sl = slice(f0, f1 + 1)
    ok = th.valid[sl]
    x = th.continuous[sl][ok]
    y = observation_symbols(th, presence, carry)[sl][ok]
    return x, y


def extract_training_data(samples: list[tuple[SequencePackage, Annotations]], camera: str, tp: TrainParams,
                          axis_scale: Optional[dict[str, tuple[float, float]]] = None, vertical_floor: Optional[dict[str, float]] = None,
                          radius_rules: Optional[dict[str, str]] = None) -> TrainingData:
    """Cut the labeled primitives (and the background between them) out of the pre-segments of one camera."""
    prims: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    background: list[tuple[np.ndarray, np.ndarray]] = []
    unmatched: list[str] = []
    start_counts: dict[tuple[str, str], dict[str, int]] = {}
    seg_lists: list[tuple[tuple[str, str], set[str]]] = []
    exit_offsets: dict[str, list[int]] = {}
    for pkg, ann in samples:
        _hand, threads = package_threads(pkg, camera, tp.beta, radius_rules or tp.radius_rule, axis_scale, vertical_floor)
        segs = [segment_thread(th, tp.exit_frames) for th in threads]
        used: list[list[tuple[int, int]]] = [[] for _ in threads]
        seg_models: dict[tuple[int, int], set[str]] = {}
        for lab in ann.layer("primitive"):
            best = None
            for i, th in enumerate(threads):
                if th.track.type != lab.object:
                    continue
                for s, e in segs[i]:
                    end = lab.end_frame
                    if s <= end <= e:
                        dist = 0
                    elif end < s <= end + lab.tolerance:
                        dist = s - end
                    elif end - lab.tolerance <= e < end:
                        dist = end - e
                    else:
                        continue
                    if best is None or dist < best[0]:
                        best = (dist, i, s, e)
            if best is None:
                unmatched.append(lab.id)
                continue
            _, i, s, e = best
            f0 = max(s, lab.start_frame)
            f1 = min(e, max(lab.end_frame, s) + tp.tail_frames)
            if f1 < f0:
                unmatched.append(lab.id)
                continue
            x, y = _window_obs(threads[i], f0, f1, tp.presence_symbol, tp.carry_symbol)
            if len(x) == 0:
                unmatched.append(lab.id)
                continue
            name = primitive_symbol(lab.label, lab.object)
            exit_offsets.setdefault(name, []).append(int(lab.end_frame - e))
            carrying = threads[i].carrying
            ctx = CONTEXTS[int(carrying is not None and bool(carrying[min(lab.end_frame, len(carrying) - 1)]))]
            prims.setdefault(name + VARIANT + ctx, []).append((x, y))
            used[i].append((f0, f1))
            seg_models.setdefault((i, s), set()).add(name + VARIANT + ctx)
        # the rest of every pre-segment is background: motion near an object that is no primitive
        for i, th in enumerate(threads):
            for s, e in segs[i]:
                seg_lists.append(((th.track.type, segment_start_kind(th.track, s)), seg_models.get((i, s), {BACKGROUND})))
                covered = np.zeros(e - s + 1, dtype=bool)
                for f0, f1 in used[i]:
                    lo, hi = max(f0, s), min(f1, e)
                    if lo <= hi:
                        covered[lo - s : hi - s + 1] = True
                start = None
                for k in range(len(covered) + 1):
                    free = k < len(covered) and not covered[k]
                    if free and start is None:
                        start = k
                    elif not free and start is not None:
                        if k - start >= tp.min_background_frames:
                            x, y = _window_obs(th, s + start, s + k - 1, tp.presence_symbol, tp.carry_symbol)
                            if len(x) >= tp.min_background_frames:
                                background.append((x, y))
                        start = None
    # context variants (our addition): a primitive seen in both contexts (the hand carrying another object
    # or not, at the label's time stamp) with enough examples in each gets one model per context
    rename: dict[str, str] = {}
    for base in sorted({reported_symbol(n) for n in prims}):
        variants = [n for n in prims if reported_symbol(n) == base]
        split = tp.context_variants and len(variants) > 1 and all(len(prims[n]) >= tp.min_variant_examples for n in variants)
        for n in variants:
            rename[n] = n if split else base
    merged: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for n, segs_ in prims.items():
        merged.setdefault(rename[n], []).extend(segs_)
    for key, names in seg_lists:
        counts = start_counts.setdefault(key, {})
        for name in {rename.get(n, n) for n in names}:
            counts[name] = counts.get(name, 0) + 1
    return TrainingData(dict(sorted(merged.items())), background, unmatched, start_counts, exit_offsets)


def _task_sequences(samples: list[tuple[SequencePackage, Annotations]]) -> dict[str, list[list[str]]]:
    """The ground-truth primitive sequence inside every task label, ordered by time stamp."""
    out: dict[str, list[list[str]]] = {}
    for _pkg, ann in samples:
        prims = ann.layer("primitive")
        for task in ann.layer("task"):
            seq = sorted((p for p in prims if task.start_frame <= p.end_frame <= task.end_frame), key=lambda p: p.end_frame)
            out.setdefault(task.label, []).append([primitive_symbol(p.label, p.object or "") for p in seq])
    return out


# ---------------------------------------------------------------------------
# the recogniser
# ---------------------------------------------------------------------------


class TabletopRecognizer(Recognizer):
    """Li et al. 2007: vicinity features, semi-continuous HMMs, particle-filter spotting with view scaling, task layer.

    Learned attributes: ``hmms_`` (the tied HMM set), ``object_primitives_``
    (object type -> primitive symbols), ``camera_`` (the training view),
    ``tasks_`` (the :class:`TaskLayer` or None), ``train_params_``.
    """

    scenario = "tabletop"

    def __init__(self, hmms: TiedMixtureHMMSet, object_primitives: dict[str, list[str]], camera: str, train_params: TrainParams,
                 tasks: Optional[TaskLayer] = None, has_background: bool = False, info: Optional[dict[str, Any]] = None,
                 axis_scale: Optional[dict[str, tuple[float, float]]] = None, start_prior: Optional[dict[str, dict[str, dict[str, int]]]] = None):
        self.hmms_ = hmms
        self.object_primitives_ = {k: list(v) for k, v in object_primitives.items()}
        self.camera_ = camera
        self.train_params_ = train_params
        self.tasks_ = tasks
        self.has_background_ = has_background
        self.info_ = dict(info or {})
        self.axis_scale_ = {k: (float(v[0]), float(v[1])) for k, v in (axis_scale or {}).items()}
        self.start_prior_ = {t: {k: dict(c) for k, c in kinds.items()} for t, kinds in (start_prior or {}).items()}
        self.detection_rule_: dict[str, str] = {}
        # reported primitive -> frames from the hand's last frame inside the pre-segment to the label (median over training)
        self.exit_offset_: dict[str, int] = {}
        self.radius_rules_: dict[str, str] = {}  # object type -> radius rule (radius_rule="learn")
        self.fit_floor_: dict[str, float] = {}  # model -> floor of the per-frame log-likelihood (learn_fit_floors)
        self.fit_window_: dict[str, int] = {}  # model -> frames of the window checked (median training length)
        self.vertical_floor_: dict[str, float] = {}
        self.fps_: Optional[float] = None  # the training packages' frame rate (None: a model saved before it was recorded)
        for t, names in self.object_primitives_.items():
            for n in names:
                if n not in hmms.models_:
                    raise ValueError(f"object type {t!r} names primitive {n!r} that has no HMM")
        self._tables: dict[str, SpotterTables] = {}

    # -- training -------------------------------------------------------------

    @classmethod
    def fit(cls, samples: list[tuple[SequencePackage, Annotations]], *, camera: Optional[str] = None, **params: Any) -> "TabletopRecognizer":
        """Learn the primitive HMMs and the task layer from labeled packages seen by ONE camera."""
        tp = TrainParams.from_params(params)
        if not samples:
            raise ValueError("no labeled tabletop packages to train on")
        for pkg, _ann in samples:
            if pkg.scenario != "tabletop":
                raise ValueError(f"package {pkg.id!r} is a {pkg.scenario} sequence, not tabletop")
        if camera is None:
            common = set(samples[0][0].meta.camera_ids)
            for pkg, _ in samples[1:]:
                common &= set(pkg.meta.camera_ids)
            if len(common) != 1:
                raise ValueError(f"the training camera is required (--camera): the packages have cameras {', '.join(sorted(common)) or 'none in common'}")
            camera = next(iter(common))
        for pkg, _ in samples:
            if camera not in pkg.meta.camera_ids:
                raise ValueError(f"unknown camera {camera!r} for package {pkg.id!r} (cameras: {', '.join(pkg.meta.camera_ids)})")
            if pkg.hand is None:
                raise ValueError(f"package {pkg.id!r} has no hand observations (hand2d.csv); run detection first")
        if not any(ann.layer("primitive") for _, ann in samples):
            raise ValueError("the annotations hold no primitive labels to train on")
        # the features are per frame: every training package at one rate, the most common one
        rates = [float(pkg.meta.fps) for pkg, _ in samples]
        fps = max(rates, key=lambda r: (sum(same_rate(r, q) for q in rates), -rates.index(r)))
        samples = [(pkg, ann) if same_rate(float(pkg.meta.fps), fps) else
                   (retime_package(pkg, fps), retime_annotations(ann, float(pkg.meta.fps), fps, pkg.meta.frame_count)) for pkg, ann in samples]
        radius_rules = learn_radius_rules(samples, camera, tp) if tp.radius_rule == "learn" else {}
        axis_scale, vertical_floor = learn_vicinity_scale(samples, camera, tp, radius_rules) if tp.adapt_vicinity else ({}, {})
        data = extract_training_data(samples, camera, tp, axis_scale, vertical_floor, radius_rules)
        if not data.primitives:
            raise ValueError(f"no labeled primitive lies in an object vicinity of camera {camera!r}: nothing to train on")
        sequences: dict[str, list[tuple[np.ndarray, np.ndarray]]] = dict(sorted(data.primitives.items()))
        n_states: dict[str, int] = {}
        for name, segs in sequences.items():
            lengths = [len(x) for x, _ in segs]
            want = int(np.clip(round(float(np.median(lengths)) / tp.frames_per_state), tp.min_states, tp.max_states))
            # a strict left-right model needs one frame per state: fit the shorter examples (the rare
            # shortest ones below the 25% quantile are skipped by Baum-Welch rather than shrink the model)
            short = int(np.floor(np.quantile(lengths, 0.25)))
            n_states[name] = max(1, min(want, short + (tp.max_jump - 1) * (short - 1)))
        background = tp.background and len(data.background) > 0
        if background:
            sequences[BACKGROUND] = data.background
            n_states[BACKGROUND] = tp.background_states
        hmms, report = TiedMixtureHMMSet.fit(sequences, n_states=n_states, n_codebook=tp.n_codebook, n_symbols=n_observation_symbols(tp.presence_symbol, tp.carry_symbol),
                                            max_jump=tp.max_jump, n_iter=tp.n_iter, mixture_prior=tp.mixture_prior, seed=tp.seed,
                                            codebook_restarts=tp.codebook_restarts)
        object_primitives: dict[str, list[str]] = {}
        for name in data.primitives:
            object_primitives.setdefault(split_symbol(name)[1], []).append(name)
        object_primitives = {k: sorted(v) for k, v in sorted(object_primitives.items())}
        task_seqs = _task_sequences(samples)
        tasks = None
        if task_seqs:
            tasks = TaskLayer.fit(task_seqs, symbols=sorted({reported_symbol(n) for n in data.primitives}), smoothing=tp.task_smoothing,
                                  threshold_fraction=tp.task_threshold_fraction, threshold_quantile=tp.task_threshold_quantile,
                                  insertion=tp.task_insertion, deletion=tp.task_deletion)
        start_prior: dict[str, dict[str, dict[str, int]]] = {}
        if tp.start_prior:
            for (typ, kind), counts in sorted(data.start_counts.items()):
                if typ in object_primitives:
                    start_prior.setdefault(typ, {})[kind] = dict(sorted(counts.items()))
        info = {
            "n_sequences": len(samples),
            "n_segments": {k: len(v) for k, v in sequences.items()},
            "n_states": n_states,
            "unmatched_labels": len(data.unmatched),
            "em_iterations": report.n_iter,
            "em_log_likelihood": report.log_likelihood[-1] if report.log_likelihood else None,
        }
        rec = cls(hmms, object_primitives, camera, tp, tasks, background, info, axis_scale, start_prior)
        rec.fps_ = fps
        rec.vertical_floor_ = dict(vertical_floor)
        rec.radius_rules_ = dict(radius_rules)
        rec.fit_floor_, rec.fit_window_ = learn_fit_floors(hmms, data.primitives, tp.fit_floor_quantile)
        rec.exit_offset_ = {k: int(round(float(np.median(v)))) for k, v in sorted(data.exit_offsets.items()) if v}
        if tp.calibrate_detection:
            rec.detection_rule_, channel = rec._calibrate_detection(samples, camera)
            rec.info_["detection_rule"] = dict(rec.detection_rule_)
            if task_seqs and channel:
                # the task layer's detection channel as the held-out replays measured it (else the parameters')
                rec.fit_tasks(task_seqs, **channel)
                rec.info_["task_channel"] = {k: round(v, 4) for k, v in channel.items()}
        return rec

    def _calibrate_detection(self, samples: list[tuple[SequencePackage, Annotations]], camera: str) -> tuple[dict[str, str], dict[str, float]]:
        """Per primitive, the detection rule with the lowest PER on the training view; and the error rates of
        the chosen rules (the task layer's detection channel, :mod:`core.tabletop.tasks`).

        "first" crossing, segment "peak", "last" frame of the peak's run,
        "exit": the primitive is detected as by "peak", but its time stamp is
        the hand's last frame inside the vicinity plus the median offset of
        the training labels to it, or "mean": the Pend-weighted mean frame of
        the peak's run (Pend read as the posterior that the primitive ends
        there: its expected end, steadier than the peak on a long plateau).  A short model (a put) completes as soon
        as it starts and its Pend keeps rising while the hand withdraws: its
        first crossing is the better time stamp; a long one (a pour) crosses
        early while its particles race ahead, and the hand hovers above the
        cup with no observable sign of the tilting wrist until it leaves.
        The rule is chosen on the training view replayed three times: as
        seen, and with every hand-object offset stretched by 0.85 and 1.15
        (how another view distorts (d, v), the range the paper's theta
        absorbs), since the test views are not the training view.
        Among rules with equally many errors the one whose correct time
        stamps lie nearest the labels wins: its margin to the tolerance
        window is what carries over to the other views.  The replays with
        each primitive's chosen rule also give ``{"insertion": insertions
        per detection, "deletion": misses per label}`` (each within [0.01,
        0.5]; empty without detections or labels).
        """
        from ..evaluation import match_primitives, primitive_name

        cost: dict[str, dict[str, int]] = {r: {} for r in DETECTION_RULES}
        offsets: dict[str, dict[str, list[int]]] = {r: {} for r in DETECTION_RULES}
        counts: dict[str, dict[str, Counter]] = {r: {} for r in DETECTION_RULES}  # rule -> primitive -> inserted / detected / missed / labelled
        replays = self._calibration_replays(samples, camera)
        for rule, stretch in itertools.product(DETECTION_RULES, CALIBRATION_STRETCH):
            for model, (pkg, ann) in replays:
                res = model.recognize(pkg, camera, detection=rule, seed=self.train_params_.seed, view_stretch=stretch)
                m = match_primitives(ann.layer("primitive"), res.layer("primitive"))
                for lab, ev in m.correct:
                    offsets[rule].setdefault(primitive_name(lab.label, lab.object), []).append(abs(int(ev.frame) - lab.end_frame))
                for key in ([primitive_name(l.label, l.object) for l in m.deletion] + [primitive_name(l.label, l.object) for l, _ in m.substitution]
                            + [primitive_name(e.label, e.object) for e in m.insertion]):
                    cost[rule][key] = cost[rule].get(key, 0) + 1
                # a substitution is a missed primitive and a spurious detection in the channel's terms
                for what, items in (("inserted", [(e.label, e.object) for e in m.insertion] + [(e.label, e.object) for _, e in m.substitution]),
                                    ("detected", [(e.label, e.object) for e in res.layer("primitive")]),
                                    ("missed", [(l.label, l.object) for l in m.deletion] + [(l.label, l.object) for l, _ in m.substitution]),
                                    ("labelled", [(l.label, l.object) for l in ann.layer("primitive")])):
                    for label, obj in items:
                        counts[rule].setdefault(primitive_name(label, obj), Counter())[what] += 1
        out = {}
        for names in self.object_primitives_.values():
            for name in names:
                key = primitive_name(*split_symbol(name))  # all variants of a primitive share its rule

                def rank(r: str) -> tuple[int, float]:
                    # fewest errors; among equals the time stamps nearest the labels (margin for other views)
                    off = offsets[r].get(key, [])
                    return cost[r].get(key, 0), float(np.mean(off)) if off else math.inf

                out[name] = min(DETECTION_RULES, key=rank)  # full ties: the paper's first crossing
        chosen = Counter()
        for key, rule in {primitive_name(*split_symbol(n)): r for n, r in out.items()}.items():
            chosen.update(counts[rule].get(key, Counter()))
        return out, measured_channel(chosen["inserted"], chosen["detected"], chosen["missed"], chosen["labelled"])

    def _calibration_replays(self, samples: list[tuple[SequencePackage, Annotations]], camera: str) -> list[tuple["TabletopRecognizer", tuple[SequencePackage, Annotations]]]:
        """Which model replays which training sequence for the rule calibration.

        ``calibration="held_out"`` (default): each sequence is replayed by
        models trained on all the others (leave one out), so the rule is
        chosen on sequences its models have not seen, as the test sequences
        will be; the final models reproduce their own training sequences
        far better than any other layout or view.  A sequence whose removal
        leaves none of its primitives' examples is replayed by the final
        models.  ``"self"``: every sequence by the final models.
        """
        mode = self.train_params_.calibration
        if mode not in ("held_out", "self"):
            raise ValueError(f"calibration must be 'held_out' or 'self', got {mode!r}")
        if mode == "self" or len(samples) < 2:
            return [(self, s) for s in samples]
        params = {**asdict(self.train_params_), "calibrate_detection": False}
        out = []
        for k, sample in enumerate(samples):
            own = {primitive_symbol(l.label, l.object) for l in sample[1].layer("primitive")}
            rest = samples[:k] + samples[k + 1 :]
            seen = {primitive_symbol(l.label, l.object) for _, a in rest for l in a.layer("primitive")}
            model = self
            if own <= seen:
                try:
                    model = TabletopRecognizer.fit(rest, camera=camera, **params)
                except ValueError:
                    model = self
            out.append((model, sample))
        return out

    def fit_tasks(self, sequences: Mapping[str, list[list[str]]], insertion: Optional[float] = None, deletion: Optional[float] = None) -> None:
        """Replace the task layer by one learned from these primitive sequences (task -> list of symbol lists).

        ``insertion``, ``deletion``: the detection channel's probabilities (e.g. measured
        on labelled detections); None: the training parameters ``task_insertion``, ``task_deletion``.
        """
        tp = self.train_params_
        self.tasks_ = TaskLayer.fit(sequences, symbols=sorted({reported_symbol(n) for v in self.object_primitives_.values() for n in v}),
                                    smoothing=tp.task_smoothing, threshold_fraction=tp.task_threshold_fraction,
                                    threshold_quantile=tp.task_threshold_quantile,
                                    insertion=tp.task_insertion if insertion is None else float(insertion),
                                    deletion=tp.task_deletion if deletion is None else float(deletion))

    # -- persistence ------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        return {
            "version": MODEL_VERSION,
            "camera": self.camera_,
            "train_params": asdict(self.train_params_),
            "object_primitives": self.object_primitives_,
            "background": self.has_background_,
            "hmms": self.hmms_.to_dict(),
            "tasks": None if self.tasks_ is None else self.tasks_.to_dict(),
            "axis_scale": {k: list(v) for k, v in self.axis_scale_.items()},
            "start_prior": self.start_prior_,
            "detection_rule": self.detection_rule_,
            "exit_offset": self.exit_offset_,
            "vertical_floor": self.vertical_floor_,
            "fit_floor": self.fit_floor_,
            "radius_rules": self.radius_rules_,
            "fit_window": self.fit_window_,
            "fps": self.fps_,
            "info": self.info_,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "TabletopRecognizer":
        if not isinstance(data, dict):
            raise ValueError("tabletop model must be a JSON object")
        if data.get("version") != MODEL_VERSION:
            raise ValueError(f"tabletop model version {data.get('version')!r} is not supported (expected {MODEL_VERSION})")
        for key in ("camera", "train_params", "object_primitives", "hmms"):
            if key not in data:
                raise ValueError(f"tabletop model lacks field {key!r}")
        tp = TrainParams.from_params(data["train_params"])
        hmms = TiedMixtureHMMSet.from_dict(data["hmms"])
        tasks = TaskLayer.from_dict(data["tasks"]) if data.get("tasks") else None
        rec = cls(hmms, dict(data["object_primitives"]), str(data["camera"]), tp, tasks, bool(data.get("background", False)), data.get("info"),
                  {k: tuple(v) for k, v in dict(data.get("axis_scale") or {}).items()}, data.get("start_prior"))
        rule = dict(data.get("detection_rule") or {})
        if any(v not in DETECTION_RULES for v in rule.values()):
            raise ValueError(f"detection_rule values must be one of {', '.join(DETECTION_RULES)}")
        rec.detection_rule_ = rule
        rec.exit_offset_ = {str(k): int(v) for k, v in dict(data.get("exit_offset") or {}).items()}
        rec.vertical_floor_ = {str(k): float(v) for k, v in dict(data.get("vertical_floor") or {}).items()}
        rec.radius_rules_ = {str(k): str(v) for k, v in dict(data.get("radius_rules") or {}).items()}
        rec.fit_floor_ = {str(k): float(v) for k, v in dict(data.get("fit_floor") or {}).items()}
        rec.fit_window_ = {str(k): int(v) for k, v in dict(data.get("fit_window") or {}).items()}
        fps = data.get("fps")
        if fps is not None and not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
            raise ValueError(f"tabletop model field 'fps' must be a positive number, got {fps!r}")
        rec.fps_ = None if fps is None else float(fps)
        return rec

    def threads(self, package: SequencePackage, camera: str):
        """Hand and per-object thread features of one camera with this model's learned vicinities."""
        return package_threads(package, camera, self.train_params_.beta, self.radius_rules_ or self.train_params_.radius_rule, self.axis_scale_, self.vertical_floor_)

    # -- recognition ------------------------------------------------------------

    def default_params(self) -> dict[str, Any]:
        return dict(RUN_DEFAULTS)

    def tables(self, obj_type: str) -> SpotterTables:
        """The stacked HMMs the particle filter of an object of this type runs on (cached)."""
        if obj_type not in self._tables:
            names = list(self.object_primitives_[obj_type])
            reports = [True] * len(names)
            if self.has_background_:
                names.append(BACKGROUND)
                reports.append(False)
            self._tables[obj_type] = SpotterTables.build(self.hmms_, names, reports)
        return self._tables[obj_type]

    def _run_params(self, params: Mapping[str, Any]) -> tuple[FilterParams, dict[str, Any]]:
        unknown = sorted(set(params) - set(RUN_DEFAULTS))
        if unknown:
            raise ValueError(f"unknown tabletop parameter(s): {', '.join(unknown)} (known: {', '.join(RUN_DEFAULTS)})")
        p = {**RUN_DEFAULTS, **params}
        for k in ("scaling", "top_down", "top_down_repeat", "follow_exit"):
            if isinstance(p[k], str):
                p[k] = p[k].lower() in ("1", "true", "yes")
        fp = FilterParams(n_particles=int(p["N"]), n_fresh=int(p["M"]), threshold=float(p["threshold"]), theta_low=float(p["theta_low"]),
                          theta_high=float(p["theta_high"]), sigma_theta=float(p["sigma_theta"]), scaling=bool(p["scaling"]),
                          start_spread=float(p["start_spread"]), restart_spread=float(p["restart_spread"]), emission=str(p["emission"]))
        fp.validate()
        return fp, p

    def segment_prior(self, obj_type: str, kind: str, detected: list[str], top_down: bool, top_down_skip: int = 1,
                      top_down_repeat: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """The probabilities with which particles start each model of an object's filter in a new segment:
        ``(first frame, later restarts)``.

        - Learned start prior (our addition, ``start_prior``): how often each
          model began a training segment that started the same way
          (``"enter"`` or ``"appear"``, Li et al. II-A's two start rules),
          plus a pseudo-count; a primitive counts as never seen in a kind when
          fewer than ``start_prior_min_share`` of its own training segments
          started that way (a stray match); the same prior serves the segment's first
          frame and the later restarts (the M fresh particles per frame).
          (Drawing later restarts uniformly among the allowed models was
          tried: more insertions.)  Uniform without training counts.
        - Top-down path (Li et al. Fig. 1a, ``top_down=True``): primitives the
          task layer does not predict next get probability 0 (the prediction
          tolerates ``top_down_skip`` missed primitives and, with
          ``top_down_repeat``, a premature detection of the last one); when it predicts
          none of this object's primitives, only the filler model starts
          (without one, all stay possible).
        """
        names = self.tables(obj_type).names
        is_bg = np.array(names) == BACKGROUND
        counts = self.start_prior_.get(obj_type, {}).get(kind)
        if counts:
            raw = np.array([counts.get(n, 0) for n in names], dtype=float)
            # a primitive whose training segments rarely started this way (a stray match) is not possible here
            kinds = self.start_prior_.get(obj_type, {})
            own_total = np.array([sum(c.get(n, 0) for c in kinds.values()) for n in names], dtype=float)
            rare = (raw < self.train_params_.start_prior_min_share * own_total) & ~is_bg
            raw[rare] = 0.0
            prior = raw + self.train_params_.start_prior_pseudocount
            if prior.sum() <= 0:
                prior = np.ones(len(names))
            share = self.train_params_.background_share
            if share <= 0 and is_bg.any() and self.train_params_.background_pool > 0:
                share = self._pooled_background_share(obj_type, kind, float(prior[~is_bg].sum()))
            if share > 0 and is_bg.any() and prior[~is_bg].sum() > 0:
                # how often the hand passed an object in the training layouts says little about other layouts
                prior = np.where(is_bg, share, (1.0 - share) * prior / prior[~is_bg].sum())
        else:
            prior = np.ones(len(names))
        if top_down and self.tasks_ is not None:
            predicted = self.tasks_.predict_next(detected, skip=int(top_down_skip))
            if top_down_repeat and detected:
                # the last detection may have come too early (an approach that left and re-entered the
                # vicinity): it stays possible once more, as skip tolerates a missed one
                predicted = predicted | {detected[-1]}
            if predicted and (is_bg.any() or any(reported_symbol(n) in predicted for n in names if n != BACKGROUND)):
                # nothing of this object predicted: with a filler model only the filler may start (a pass-by)
                mask = np.array([n == BACKGROUND or reported_symbol(n) in predicted for n in names], dtype=float)
                # the learned start prior and the prediction may disagree: then the prediction alone decides
                prior = prior * mask if np.sum(prior * mask) > 0 else mask
        prior = prior / prior.sum()
        return prior, prior

    def _pooled_background_share(self, obj_type: str, kind: str, primitive_count: float) -> float:
        """The background's share of a type's start prior, shrunk towards the share pooled over all object types.

        ``(n_bg + k * pooled) / (n_bg + n_prim + k)`` with ``k = background_pool``
        pseudo-segments: how often a hand merely passes an object depends on
        the layout, not on the object, and an object the training layout
        never put in the hand's way (0 background segments) would otherwise
        let a primitive explain every pass-by (our addition, docs/tabletop.md).
        """
        k = self.train_params_.background_pool
        bg_all = sum(kinds.get(kind, {}).get(BACKGROUND, 0) for kinds in self.start_prior_.values())
        all_all = sum(sum(kinds.get(kind, {}).values()) for kinds in self.start_prior_.values())
        if all_all <= 0:
            return 0.0
        pooled = bg_all / all_all
        own_bg = float(self.start_prior_.get(obj_type, {}).get(kind, {}).get(BACKGROUND, 0))
        return float((own_bg + k * pooled) / (own_bg + primitive_count + k))

    def run(self, package: SequencePackage, camera: Optional[str] = None, **params: Any) -> Iterator[TabletopTrace]:
        """Recognise one camera of a package frame by frame (Li et al. II, Fig. 1a).

        A package recorded at another frame rate than the training packages is
        resampled to the model's rate first (:mod:`core.retime`); the traces
        and events then carry the package's own frame numbers (at a lower
        package rate a frame may appear in two traces, at a higher one some
        frames have none).
        """
        if package.scenario != self.scenario:
            raise ValueError(f"package {package.id!r} is a {package.scenario} sequence; this is a tabletop model")
        src_fps = float(package.meta.fps)
        if self.fps_ is None or same_rate(src_fps, self.fps_):
            yield from self._run_at_model_rate(package, camera, **params)
            return
        T = package.meta.frame_count

        def back(f: Optional[int]) -> Optional[int]:
            return None if f is None else to_source_frame(int(f), src_fps, self.fps_, T)

        for tr in self._run_at_model_rate(retime_package(package, self.fps_), camera, **params):
            tr.frame = back(tr.frame)
            tr.events = [ev.model_copy(update={"frame": back(ev.frame), "start_frame": back(ev.start_frame), "end_frame": back(ev.end_frame)})
                         for ev in tr.events]
            yield tr

    def _run_at_model_rate(self, package: SequencePackage, camera: Optional[str] = None, **params: Any) -> Iterator[TabletopTrace]:
        fp, p = self._run_params(params)
        if camera is None:
            camera = self.camera_ if self.camera_ in package.meta.camera_ids else (package.meta.camera_ids[0] if package.meta.camera_ids else None)
        if camera is None or camera not in package.meta.camera_ids:
            raise ValueError(f"unknown camera {camera!r} for package {package.id!r} (cameras: {', '.join(package.meta.camera_ids)})")
        rng = np.random.default_rng(int(p["seed"]))
        max_per_segment = int(p["max_per_segment"])
        follow_exit = bool(p["follow_exit"])
        hand, threads = self.threads(package, camera)
        stretch = float(p["view_stretch"])
        if not 0.5 <= stretch <= 2.0:
            raise ValueError(f"view_stretch must be in [0.5, 2], got {stretch}")
        if stretch != 1.0:
            for th in threads:
                # as if the view showed every hand-object offset `stretch` times larger relative to the vicinity
                th.d, th.v = th.d * stretch, th.v * stretch
                th.inside = th.valid & (th.d <= 1.0)
        T = package.meta.frame_count
        symbols = [observation_symbols(th, self.train_params_.presence_symbol, self.train_params_.carry_symbol) for th in threads]
        continuous = [th.continuous for th in threads]  # (T, 2) once: the property stacks d and v anew on every access
        seg_of, seg_start, seg_last_inside = [], [], []
        for th in threads:
            lab = np.full(T, -1, dtype=np.int64)
            first = np.full(T, -1, dtype=np.int64)
            last_in = np.full(T, -1, dtype=np.int64)
            segs = segment_thread(th, self.train_params_.exit_frames)
            for k, (s, e) in enumerate(segs):
                last = e  # the hand's last frame inside, before the unconfirmed exit is added
                if follow_exit:
                    # until the hand has been outside for exit_frames frames the segment is not known to have ended
                    nxt = segs[k + 1][0] if k + 1 < len(segs) else T
                    e = min(e + self.train_params_.exit_frames - 1, nxt - 1, T - 1)
                lab[s : e + 1] = k
                first[s : e + 1] = s
                last_in[s : e + 1] = last
            seg_of.append(lab)
            seg_start.append(first)
            seg_last_inside.append(last_in)
        filters: dict[int, ParticleFilter] = {}
        reporting: dict[int, list[tuple[int, str, str, str, str]]] = {}
        fired: dict[int, set[str]] = {}
        peaks: dict[int, dict[str, tuple[float, int]]] = {}  # thread -> model -> (best Pend, frame) in the open segment
        peak_runs: dict[int, dict[str, tuple[float, int, int]]] = {}  # thread -> model -> (best Pend, its frame, end of its run)
        mean_runs: dict[int, dict[str, tuple[int, float, float, float]]] = {}  # thread -> model -> open run: (last frame, sum Pend, sum Pend*t, max Pend)
        prior_seen: dict[int, int] = {}  # thread -> how many detections its current start prior has seen
        exit_rule: dict[int, set[str]] = {}  # thread -> primitives of the open segment stamped at the hand's exit
        pending: dict[int, list[Event]] = {}  # frame at which they become final -> events
        detected: list[str] = []
        mode = str(p["detection"])
        if mode not in ("auto",) + DETECTION_RULES:
            raise ValueError(f"detection must be 'auto' or one of {', '.join(DETECTION_RULES)}, got {mode!r}")

        def rule_of(name: str) -> str:
            return self.detection_rule_.get(name, "peak") if mode == "auto" else mode

        nms = int(p["nms_frames"])
        exit_lag = self.train_params_.exit_frames
        check = str(p["fit_check"])
        if check not in ("background", "floor", "off"):
            raise ValueError(f"fit_check must be 'background', 'floor' or 'off', got {check!r}")
        if check == "background" and not self.has_background_ or check == "floor" and not self.fit_floor_:
            check = "off"
        variants_of: dict[str, list[str]] = {}
        for names_ in self.object_primitives_.values():
            for n in names_:
                variants_of.setdefault(reported_symbol(n), []).append(n)

        def fits(reported: str, i: int, frame: int) -> bool:
            """Whether some model of this primitive explains the frames up to ``frame`` at least as well as its floor."""
            if check == "off":
                return True
            th = threads[i]
            lo = int(seg_start[i][frame])
            for n in variants_of.get(reported, [reported]):
                if n not in self.fit_window_:
                    return True
                sl = slice(max(lo, frame - self.fit_window_[n] + 1), frame + 1)
                ok = th.valid[sl]
                if not ok.any():
                    continue
                x, y = continuous[i][sl][ok], symbols[i][sl][ok]
                ll = self.hmms_.window_log_likelihood(n, x, y)
                ref = self.hmms_.window_log_likelihood(BACKGROUND, x, y) if check == "background" else self.fit_floor_[n] * int(ok.sum())
                if ll >= ref:
                    return True
            return False
        # per-frame values as Python lists once: numpy scalar access and np.all per frame cost more than the filter's bookkeeping
        hand_rows = [tuple(r) if ok else None for r, ok in zip(np.asarray(hand, dtype=float).tolist(), np.isfinite(hand).all(axis=1).tolist())]
        frame_lists = []
        for i, th in enumerate(threads):
            box = np.asarray(th.track.box, dtype=float)
            frame_lists.append((box.tolist(), np.isfinite(box).all(axis=1).tolist(), th.a.tolist(), th.b.tolist(), th.inside.tolist(),
                                th.valid.tolist(), th.d.tolist(), th.v.tolist(), th.gamma_bin.tolist(), seg_of[i].tolist(), list(continuous[i]),
                                symbols[i].tolist()))
        for t in range(T):
            trace = TabletopTrace(frame=t, camera=camera)
            trace.hand = hand_rows[t]
            for i, th in enumerate(threads):
                obj, typ = th.track.object, th.track.type
                boxes, box_ok, a_, b_, inside_, valid_, d_, v_, g_, seg_list, x_list, y_list = frame_lists[i]
                if box_ok[t]:
                    box = boxes[t]
                    trace.ellipses.append(VicinityEllipse(object=obj, type=typ, cx=box[0], cy=box[1], a=a_[t], b=b_[t],
                                                          box=(box[0], box[1], box[2], box[3]), hand_inside=bool(inside_[t])))
                valid = valid_[t]
                if valid:
                    trace.features[obj] = (d_[t], v_[t], int(g_[t]))
                seg = seg_list[t]
                if seg < 0 or typ not in self.object_primitives_:
                    continue
                new_segment = t == 0 or seg_list[t - 1] != seg
                if i not in filters:
                    filters[i] = ParticleFilter(self.tables(typ), fp, rng)
                pf = filters[i]
                if new_segment:
                    pf.reset(*self.segment_prior(typ, segment_start_kind(th.track, t), detected, bool(p["top_down"]), int(p["top_down_skip"]),
                                                 bool(p["top_down_repeat"])))
                    prior_seen[i] = len(detected)
                    fired[i] = set()
                    peaks[i] = {}
                    peak_runs[i] = {}
                    mean_runs[i] = {}
                    exit_rule[i] = set()
                elif p["top_down"] and prior_seen.get(i) != len(detected):
                    # the task layer's prediction moved on during this segment: later restarts follow it
                    pf.set_restart_prior(self.segment_prior(typ, segment_start_kind(th.track, int(seg_start[i][t])), detected, True, int(p["top_down_skip"]),
                                                           bool(p["top_down_repeat"]))[1])
                    prior_seen[i] = len(detected)
                segment_ends = t == T - 1 or seg_list[t + 1] != seg
                if valid:
                    pend = pf.step(x_list[t], y_list[t]).tolist()
                    trace.particles[obj] = pf.snapshot()
                    names = pf.tables.names
                    if i not in reporting:  # per model: its Pend key, reported symbol and detection rule (fixed for the run)
                        reporting[i] = [(k, name, f"{obj}/{split_symbol(name)[0]}", reported_symbol(name), rule_of(name))
                                        for k, name in enumerate(names) if pf.tables.reports[k]]
                    best_k, best_v = -1, fp.threshold
                    for k, name, key, rep, rule in reporting[i]:
                        trace.pend[key] = max(trace.pend.get(key, 0.0), pend[k])  # variants: the best one
                        if rule in ("peak", "last", "exit") and pend[k] > fp.threshold:
                            v0, f0, run_end = peak_runs[i].get(rep, (0.0, -1, -1))
                            if pend[k] > v0:
                                v0, f0 = float(pend[k]), t
                            if f0 == t or (run_end == t - 1 and run_end >= f0):
                                run_end = t  # still in the run of frames above the threshold that holds the peak
                            peak_runs[i][rep] = (v0, f0, run_end)
                            peaks[i][rep] = (v0, run_end if rule == "last" else f0)
                            if rule == "exit":
                                exit_rule[i].add(rep)
                        elif rule == "mean" and pend[k] > fp.threshold:
                            last_t, sw, swt, vmax = mean_runs[i].get(name, (-2, 0.0, 0.0, 0.0))
                            if last_t != t - 1:
                                sw, swt, vmax = 0.0, 0.0, 0.0  # a new run of frames above the threshold
                            sw, swt, vmax = sw + float(pend[k]), swt + float(pend[k]) * t, max(vmax, float(pend[k]))
                            mean_runs[i][name] = (t, sw, swt, vmax)  # per model: a primitive's variants run apart
                            if vmax >= peaks[i].get(rep, (0.0, -1))[0]:
                                peaks[i][rep] = (vmax, int(round(swt / sw)))  # the run holding the peak: its expected end frame
                        elif pend[k] > best_v and rep not in fired[i] and fits(rep, i, t):
                            best_k, best_v = k, float(pend[k])
                    if best_k >= 0 and (max_per_segment <= 0 or len(fired[i]) < max_per_segment):
                        name = reported_symbol(names[best_k])
                        fired[i].add(name)
                        pending.setdefault(t, []).append(self._event(name, t, best_v))
                if segment_ends and peaks[i]:
                    # the segment is known to have ended once the hand has been outside for exit_frames frames
                    final = min(T - 1, t + exit_lag)
                    confirmed = {n: vf for n, vf in peaks[i].items() if fits(n, i, vf[1])}
                    for n in exit_rule[i] & set(confirmed):
                        stamp = int(seg_last_inside[i][t]) + self.exit_offset_.get(n, 0)
                        confirmed[n] = (confirmed[n][0], int(np.clip(stamp, seg_start[i][t], T - 1)))
                    for n, (v, f) in self._suppress(confirmed, nms, max_per_segment):
                        pending.setdefault(max(final, f), []).append(self._event(n, f, v))
            for ev in sorted(pending.pop(t, []), key=lambda e: e.frame or 0):
                trace.events.append(ev)
                detected.append(primitive_symbol(ev.label or "", ev.object or ""))
            if t == T - 1 and self.tasks_ is not None:
                label, score = self.tasks_.decide(detected)
                trace.events.append(Event(layer="task", label=label, start_frame=0, end_frame=T - 1, score=round(score, 6) if math.isfinite(score) else None))
            yield trace

    @staticmethod
    def _event(name: str, frame: int, score: float) -> Event:
        verb, otype = split_symbol(name)
        return Event(layer="primitive", label=verb, object=otype, frame=int(frame), score=round(float(score), 6))

    @staticmethod
    def _suppress(peaks: Mapping[str, tuple[float, int]], nms_frames: int, max_count: int) -> list[tuple[str, tuple[float, int]]]:
        """Duplicate suppression in one segment: each primitive once, at its highest end probability;
        of several primitives whose peaks lie within ``nms_frames`` of each other only the strongest."""
        kept: list[tuple[str, tuple[float, int]]] = []
        for name, (v, f) in sorted(peaks.items(), key=lambda kv: -kv[1][0]):
            if any(abs(f - kf) <= nms_frames for _, (_, kf) in kept):
                continue
            if max_count > 0 and len(kept) >= max_count:
                break
            kept.append((name, (v, f)))
        return kept

    def detected_sequence(self, package: SequencePackage, camera: Optional[str] = None, **params: Any) -> list[str]:
        """The primitive symbols a run detects, in order (the task layer's input)."""
        out = []
        for tr in self.run(package, camera, **params):
            out.extend(primitive_symbol(e.label, e.object or "") for e in tr.events if e.layer == "primitive")
        return out
