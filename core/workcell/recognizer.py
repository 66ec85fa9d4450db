"""WorkcellRecognizer: Hahn et al.'s two-level working-action recogniser behind core.recognizer.Recognizer.

Per frame (one tracked wrist position in, one :class:`WorkcellTrace` out):

1. causal constant-velocity Kalman smoothing of the wrist (:mod:`.smoothing`);
2. level 1 on the sliding window Z_t (Eq. 1): transfer and working-action
   polynomial classifiers, the "known" classifier (default: the wrist's
   distance to the paths the level-2 HMM expects, site of a likely state ->
   next site of the cycle, against position-dependent training statistics)
   and the fused, normalised six-class vector d~_output (Eq. 2-3)
   (:mod:`.classifiers`);
3. level 2: one CONDENSATION step of the phase particle filter on the cyclic
   HMM (Eq. 4), particle weight = best LDT match of the state's reference
   sub-trajectories (Horn-normalised) x d~_output of the state's class
   (:mod:`.particle_filter`, :mod:`.reference`);
4. safety mode from d~_unknown and the level-2 matching quality, with the
   faster return when the window closes in on a site like a transfer
   (:mod:`.safety`, :meth:`WorkcellRecognizer._approach`);
5. action segments from the state likelihoods (:mod:`.segments`).

Everything about the scene -- the site names and positions, the action
vocabulary, the order of the working task -- is learned from the training
packages' ``sites`` and labels; at run time the site positions come from the
package being recognised.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Iterator, Optional

import numpy as np

from core.formats import Annotations, Event, FormatError, SequencePackage
from core.recognizer import ParticleSnapshot, Recognizer, WorkcellTrace

from .classifiers import MahalanobisKnownClassifier, PathKnownClassifier, PolynomialClassifier, fuse_discriminants, normalise_discriminant
from .features import MIN_STEP_FOR_DIRECTION, all_windows, approach_features, segment_distances, site_distances_batch, transfer_features_batch
from .particle_filter import ParticleParams, PhaseParticleFilter
from .reference import DEFAULT_TIME_SCALES, ReferenceBank, ReferenceTrajectory
from .safety import SAFETY, SafetyMonitor, SafetyParams
from .segments import SegmentExtractor
from .smoothing import KalmanParams, WristSmoother, smooth_track
from .task import NON_WORKING, TRANSFER, UNKNOWN, TaskState, build_states, cycle_positions, learn_cycle, site_action_sequence

MODEL_VERSION = "actrec.workcell/2"
NOT_TRANSFER = "no_transfer"


@dataclass(frozen=True)
class WorkcellParams:
    """Every setting of the recogniser (defaults: docs/workcell.md explains each choice).

    ``W``: sliding window (Hahn et al.: 8); ``eps``: LDT match threshold in
    units of the normalised trajectories' RMS radius; ``scale_floor``: the
    smallest RMS radius (m) a window is scaled by; ``match_power``: the LDT
    similarity enters the weight to this power; ``phase_bins``: phase grid
    of the reference bank; ``time_scales``: temporal scalings of the
    references (-20 % .. +20 %); ``known_quantile``: share of the training's
    known motion the Mahalanobis classifier must accept (sets its margin);
    ``known_distance``: the distance it tests, ``path`` (the wrist to the
    nearest path the HMM expects: site of a likely state -> next site of
    the cycle), ``current`` (the wrist to the winner site now),
    ``window_min`` (the window minimum, like the working-action features)
    or ``displacement`` (3D offset from the winner site);
    ``path_lookahead``: the path test measures the wrist extrapolated by this
    share of the window's displacement; ``expected_share``: states whose
    likelihood is at least this share of the largest count as expected;
    ``approach_quantile``: the approach return fires when a window moves
    towards a site at least as much and as straight as this share of the
    training transfers' windows did; ``approach_frames`` such windows in a
    row return (0: off) once the wrist has closed in on the site by
    ``approach_closing`` times that progress since the approach began (a
    worker holding still far away drifts a few centimetres, a return does
    not stop); ``approach_horizontal``: its heading is measured on the floor
    plane; ``approach_latch``: once it fired, the wrist counts as
    approaching while its distance to that site keeps falling;
    ``path_quantile``: share of the training's known windows the path test
    must accept (sets its margin; 1: the largest deviation seen);
    ``weight_floor``: added to every observation probability so no state
    dies out entirely; ``min_discriminant``: particles of a state whose class
    discriminant is below it skip the LDT matching (their weight could not
    exceed it anyway); ``horn_squarings``/``horn_refine``: accuracy of the
    batched Horn eigenvector (all pairs / the ill-conditioned ones); ``backdate``: date segment begins back by the particles'
    phase instead of the first frame their class led; ``confirm_frames``/``min_segment_frames``: segment extraction;
    ``seed``: the particle filter's random generator.
    """

    W: int = 8
    eps: float = 0.5
    scale_floor: float = 0.01
    match_power: float = 1.0
    phase_bins: int = 24
    time_scales: tuple[float, ...] = DEFAULT_TIME_SCALES
    known_quantile: float = 0.99
    known_distance: str = "path"
    path_lookahead: float = 0.0
    expected_share: float = 0.2
    approach_quantile: float = 0.1
    approach_frames: int = 1
    approach_horizontal: int = 1
    approach_latch: int = 1
    approach_closing: float = 2.0
    path_quantile: float = 1.0
    weight_floor: float = 1e-4
    min_discriminant: float = 0.01
    horn_squarings: int = 5
    horn_refine: int = 0
    ridge: float = 1e-6
    confirm_frames: int = 2
    min_segment_frames: int = 3
    seed: int = 0
    # the particle filter's settings, flat for the CLI/web form; defaults from ParticleParams
    N: int = ParticleParams.N
    M: int = ParticleParams.M
    phase_noise: float = ParticleParams.phase_noise
    advance_centre: float = ParticleParams.advance_centre
    advance_width: float = ParticleParams.advance_width
    advance_max: float = ParticleParams.advance_max
    init_phase_max: float = ParticleParams.init_phase_max
    measurement_std: float = 0.012
    accel_std: float = 4.0
    enter_unknown: float = 0.5
    exit_unknown: float = 0.35
    match_floor: float = 0.0
    enter_frames: int = 1
    exit_frames: int = 3
    backdate: int = 0

    def __post_init__(self) -> None:
        if not 3 <= int(self.W) <= 63:
            raise ValueError(f"window size W must be in 3..63 frames, got {self.W}")
        if not self.eps > 0:
            raise ValueError(f"LDT threshold eps must be positive, got {self.eps}")
        if self.known_distance not in ("path", "current", "window_min", "displacement"):
            raise ValueError(f"known_distance must be 'path', 'current', 'window_min' or 'displacement', got {self.known_distance!r}")
        if not 0 < self.expected_share <= 1:
            raise ValueError(f"expected_share must be in (0, 1], got {self.expected_share}")
        if not 0 <= self.path_quantile <= 1:
            raise ValueError(f"path_quantile must be in [0, 1], got {self.path_quantile}")
        if not 0 <= self.approach_quantile <= 1:
            raise ValueError(f"approach_quantile must be in [0, 1], got {self.approach_quantile}")
        if self.approach_frames < 0:
            raise ValueError(f"approach_frames must be >= 0, got {self.approach_frames}")
        if not self.time_scales or any(not s > 0 for s in self.time_scales):
            raise ValueError(f"time_scales must be positive factors, got {self.time_scales}")
        # the sub-parameter objects validate the rest
        self.particle_params()
        self.kalman_params()
        self.safety_params()

    def particle_params(self) -> ParticleParams:
        return ParticleParams(int(self.N), int(self.M), self.phase_noise, self.advance_centre, self.advance_width, self.advance_max, self.init_phase_max)

    def kalman_params(self) -> KalmanParams:
        return KalmanParams(self.measurement_std, self.accel_std, max_gap=int(self.W))

    def safety_params(self) -> SafetyParams:
        return SafetyParams(self.enter_unknown, self.exit_unknown, self.match_floor, int(self.enter_frames), int(self.exit_frames), int(self.approach_frames))

    def updated(self, **overrides: Any) -> "WorkcellParams":
        known = {f.name for f in fields(self)}
        bad = sorted(set(overrides) - known)
        if bad:
            raise ValueError(f"unknown workcell parameter(s) {', '.join(bad)} (known: {', '.join(sorted(known))})")
        conv: dict[str, Any] = {}
        for k, v in overrides.items():
            cur = getattr(self, k)
            if k == "time_scales":
                conv[k] = tuple(float(x) for x in (v.split(",") if isinstance(v, str) else v))
            elif isinstance(cur, str):
                conv[k] = str(v)
            elif isinstance(cur, int) and not isinstance(cur, bool):
                if float(v) != int(float(v)):
                    raise ValueError(f"workcell parameter {k} must be an integer, got {v!r}")
                conv[k] = int(float(v))
            else:
                conv[k] = float(v)
        return replace(self, **conv)


def _frame_labels(ann: Annotations, T: int) -> np.ndarray:
    labels = np.full(T, None, dtype=object)
    for lab in ann.layer("action"):
        labels[lab.start_frame : min(lab.end_frame, T - 1) + 1] = lab.label
    return labels


def _site_array(package: SequencePackage, names: list[str]) -> np.ndarray:
    sites = package.meta.sites or {}
    missing = [n for n in names if n not in sites]
    if missing:
        raise FormatError(
            str(package.root / "sequence.json"),
            "sites",
            f"sequence {package.id!r} lacks site(s) {', '.join(missing)} the model was trained on (it has: {', '.join(sites) or 'none'})",
        )
    return np.array([sites[n] for n in names], dtype=float)


def _wrist(package: SequencePackage) -> np.ndarray:
    if package.limb is None:
        raise FormatError(str(package.root / "sequence.json"), "limb", f"sequence {package.id!r} has no limb3d observations to recognise")
    return package.limb.wrist


def observation_probability(
    bank: ReferenceBank, window: np.ndarray, state: np.ndarray, phase: np.ndarray, d_state: np.ndarray, cfg: WorkcellParams
) -> tuple[np.ndarray, float]:
    """p(o_t | s^(i)) for all particles (Hahn et al. Sec. 3.2, update step) and the best LDT match.

    ``p = (best LDT similarity of the state's references at the particle's
    phase) ** match_power * d~_output[class of the state] + weight_floor``.
    Each occupied (state, phase bin) cell is matched once, found without a
    sort; cells of a state whose class discriminant is below
    ``min_discriminant`` are not matched (their weight cannot exceed it).
    """
    G = bank.G
    n_cells = bank.S * G
    key = state * G + bank.phase_bin(phase)
    occupied = np.zeros(n_cells, dtype=bool)
    occupied[key] = True
    occupied &= np.repeat(d_state >= cfg.min_discriminant, G)
    cells = np.flatnonzero(occupied)
    lookup = np.zeros(n_cells)
    best = 0.0
    if cells.size:
        sims = bank.match_cells(window, cells, cfg.eps)
        lookup[cells] = sims
        best = float(sims.max())
    match = lookup[key]
    if cfg.match_power != 1.0:
        match = match**cfg.match_power
    return match * d_state[state] + cfg.weight_floor, best


def observation_probability_loop(
    bank: ReferenceBank, window: np.ndarray, state: np.ndarray, phase: np.ndarray, d_state: np.ndarray, cfg: WorkcellParams
) -> tuple[np.ndarray, float]:
    """:func:`observation_probability` as a plain loop over particles and references (the benchmark's baseline)."""
    obs = np.empty(len(state))
    best = 0.0
    for i, (s, ph) in enumerate(zip(state, phase)):
        d = float(d_state[s])
        m = bank.match_loop(window, int(s), float(ph), cfg.eps) if d >= cfg.min_discriminant else 0.0
        best = max(best, m)
        obs[i] = m**cfg.match_power * d + cfg.weight_floor
    return obs, best


class WorkcellRecognizer(Recognizer):
    """Hahn et al.'s recogniser.  Learned attributes end in ``_``; ``params`` holds the settings."""

    scenario = "workcell"

    def __init__(self, params: WorkcellParams = WorkcellParams()):
        self.params = params
        self.sites_: list[str] = []
        self.fps_: float = 1.0
        self.transfer_clf_ = PolynomialClassifier()
        self.work_clf_ = PolynomialClassifier()
        self.known_clf_ = MahalanobisKnownClassifier()
        self.path_clf_ = PathKnownClassifier()
        self.approach_progress_: float = math.inf  # metres a window must close in on a site
        self.approach_heading_: float = 1.0  # cosine its displacement must keep towards it
        self.states_: list[TaskState] = []
        self.durations_s_: np.ndarray = np.zeros(0)
        self.references_: list[list[ReferenceTrajectory]] = []

    # ------------------------------------------------------------------ training
    @classmethod
    def fit(cls, samples: list[tuple[SequencePackage, Annotations]], *, camera: Optional[str] = None, **params: Any) -> "WorkcellRecognizer":
        """Learn classifiers, the cyclic task and the reference trajectories from labeled sequences."""
        cfg = WorkcellParams().updated(**params)
        if not samples:
            raise ValueError("workcell training needs at least one labeled sequence")
        W = cfg.W
        self = cls(cfg)
        site_order: list[str] = []
        for pkg, _ in samples:
            if not pkg.meta.sites:
                raise ValueError(f"training sequence {pkg.id!r} has no sites in its sequence.json")
            for n in pkg.meta.sites:
                if n not in site_order:
                    site_order.append(n)
        fps_values = {round(pkg.meta.fps, 6) for pkg, _ in samples}
        if len(fps_values) > 1:
            raise ValueError(f"training sequences must share one frame rate, got {sorted(fps_values)}")
        self.fps_ = float(samples[0][0].meta.fps)
        labelled: set[str] = set()
        per_seq = []
        for pkg, ann in samples:
            T = pkg.meta.frame_count
            labels = _frame_labels(ann, T)
            acts = {l.label for l in ann.layer("action")}
            for a in sorted(acts - set(NON_WORKING)):
                if a not in (pkg.meta.sites or {}):
                    raise ValueError(f"action label {a!r} of training sequence {pkg.id!r} names no site of that package (sites: {', '.join(pkg.meta.sites or {})})")
            labelled |= acts - set(NON_WORKING)
            track = smooth_track(_wrist(pkg), 1.0 / pkg.meta.fps, cfg.kalman_params())
            per_seq.append((pkg, ann, labels, track))
        unlabelled = [s for s in site_order if s not in labelled]
        if unlabelled:
            raise ValueError(f"site(s) {', '.join(unlabelled)} have no action labels in the training sequences; label them or remove them from sites")
        self.sites_ = site_order

        # level 1: windows and their labels (label of the window's last frame)
        Xt, yt, Xw, yw, Dk, Rk = [], [], [], [], [], []
        for pkg, ann, labels, track in per_seq:
            sites = _site_array(pkg, self.sites_)
            wins = all_windows(track, W)
            ok = np.all(np.isfinite(wins), axis=(1, 2))
            lab = labels[W - 1 :]
            tf = transfer_features_batch(wins[ok])
            sd = site_distances_batch(wins[ok], sites)
            lab = lab[ok]
            known = np.array([l is not None and l != UNKNOWN for l in lab], dtype=bool)
            Xt.append(tf[known])
            yt += [TRANSFER if l == TRANSFER else NOT_TRANSFER for l in lab[known]]
            work = np.array([l in self.sites_ for l in lab], dtype=bool)
            Xw.append(sd[work])
            yw += list(lab[work])
            Dk.append(sd[known])
            Rk.append(self._measured_distances(wins[ok], sites, sd, cfg)[known])
        Xt_a, Xw_a, Dk_a, Rk_a = np.concatenate(Xt), np.concatenate(Xw), np.concatenate(Dk), np.concatenate(Rk)
        if TRANSFER not in yt:
            raise ValueError("training labels hold no 'transfer' segments; the transfer classifier needs them")
        self.transfer_clf_ = PolynomialClassifier(cfg.ridge).fit(Xt_a, yt, [TRANSFER, NOT_TRANSFER])
        self.work_clf_ = PolynomialClassifier(cfg.ridge).fit(Xw_a, yw, self.sites_)
        self.known_clf_ = MahalanobisKnownClassifier(cfg.known_quantile).fit(self.work_clf_.predict_normalised(Dk_a), Rk_a)

        # level 2: the cyclic task, its states, durations and references
        label_seqs = [[l.label for l in ann.layer("action")] for _, ann, _, _ in per_seq]
        cycle = learn_cycle(label_seqs)
        seg_lists = []
        transfer_after: set[int] = set()
        for pkg, ann, labels, track in per_seq:
            segs = [l for l in ann.layer("action") if l.label != UNKNOWN]
            site_segs = [l for l in segs if l.label != TRANSFER]
            merged_labels = site_action_sequence([l.label for l in site_segs])
            pos = cycle_positions(merged_labels, cycle) if merged_labels else []
            # cycle position of every site segment (consecutive repeats share one)
            seg_pos: dict[str, int] = {}
            k = -1
            prev = None
            for l in site_segs:
                if l.label != prev:
                    k += 1
                    prev = l.label
                seg_pos[l.id] = pos[k]
            assigned = []
            for l in segs:
                if l.label == TRANSFER:
                    before = [s for s in site_segs if s.end_frame < l.start_frame]
                    after = [s for s in site_segs if s.start_frame > l.end_frame]
                    if before:
                        step = seg_pos[before[-1].id]
                    elif after:
                        step = (seg_pos[after[0].id] - 1) % len(cycle)
                    else:
                        continue
                    transfer_after.add(step)
                    assigned.append((l, TRANSFER, step))
                else:
                    assigned.append((l, l.label, seg_pos[l.id]))
            seg_lists.append((pkg, track, assigned))
        self.states_ = build_states(cycle, transfer_after)
        index = {(s.action, s.step): i for i, s in enumerate(self.states_)}
        refs: list[list[ReferenceTrajectory]] = [[] for _ in self.states_]
        durations: list[list[float]] = [[] for _ in self.states_]
        prefix = int(math.ceil((W - 1) / min(cfg.time_scales))) + 1
        for pkg, track, assigned in seg_lists:
            T = track.shape[0]
            for lab, action, step in assigned:
                s = index[(action, step)]
                durations[s].append((lab.end_frame - lab.start_frame + 1) / pkg.meta.fps)
                lo = lab.start_frame - prefix
                idx = np.clip(np.arange(lo, lab.end_frame + 1), 0, T - 1)
                pts = track[idx]
                if not np.all(np.isfinite(pts)) or lab.end_frame - lab.start_frame + 1 < 2:
                    continue  # lost tracking inside the segment: no reference from it
                refs[s].append(ReferenceTrajectory(pts.copy(), prefix))
        empty = [self.states_[i].name for i, r in enumerate(refs) if not r]
        if empty:
            raise ValueError(f"no usable reference trajectory (fully tracked labeled segment) for state(s) {', '.join(empty)}")
        self.references_ = refs
        self.durations_s_ = np.array([float(np.mean(d)) for d in durations])
        self._fit_path_and_approach(seg_lists, cfg)
        return self

    def _fit_path_and_approach(self, seg_lists: list, cfg: "WorkcellParams") -> None:
        """The path test's statistics and the approach-return thresholds, from the labelled training windows.

        Every window whose last frame is labelled known motion (a working
        action or a transfer of cycle step k) is measured against its
        expected path, the segment from site(k) to site(k + 1); the windows
        at least half inside a transfer give the approach thresholds: the
        ``approach_quantile`` of how much they closed in on the transfer's
        target and of the cosine between their motion and its direction.
        """
        W = cfg.W
        cycle_sites = self._cycle_sites()
        n_steps = len(cycle_sites)
        path_d, path_s, progress, heading = [], [], [], []
        for pkg, track, assigned in seg_lists:
            sites = _site_array(pkg, self.sites_)
            T = track.shape[0]
            step = np.full(T, -1)
            in_transfer = np.zeros(T, dtype=bool)
            for lab, action, k in assigned:
                step[lab.start_frame : min(lab.end_frame, T - 1) + 1] = k
                if action == TRANSFER:
                    in_transfer[lab.start_frame : min(lab.end_frame, T - 1) + 1] = True
            wins = all_windows(track, W)
            ok = np.all(np.isfinite(wins), axis=(1, 2)) & (step[W - 1 :] >= 0)
            k = step[W - 1 :][ok]
            origin = sites[cycle_sites[k]]
            target = sites[cycle_sites[(k + 1) % n_steps]]
            pts = self._path_points(wins[ok], cfg)
            rel = pts - origin
            chord = target - origin
            along = np.clip(np.einsum("nk,nk->n", rel, chord) / np.maximum(np.einsum("nk,nk->n", chord, chord), 1e-12), 0.0, 1.0)
            path_d.append(np.linalg.norm(rel - along[:, None] * chord, axis=1))
            path_s.append(along)
            # transfer windows: at least half the window inside the transfer that ends at the target
            share = np.lib.stride_tricks.sliding_window_view(in_transfer, W).sum(axis=1)[ok]
            tw = in_transfer[W - 1 :][ok] & (share >= W // 2)
            if np.any(tw):
                prog, head = approach_features(wins[ok][tw], sites, bool(cfg.approach_horizontal))
                j = cycle_sites[(k[tw] + 1) % n_steps]
                rows = np.arange(len(j))
                progress.append(prog[rows, j])
                heading.append(head[rows, j])
        self.path_clf_ = PathKnownClassifier(cfg.path_quantile).fit(np.concatenate(path_d), np.concatenate(path_s))
        if progress:
            self.approach_progress_ = float(np.quantile(np.concatenate(progress), cfg.approach_quantile))
            self.approach_heading_ = float(np.quantile(np.concatenate(heading), cfg.approach_quantile))

    def _cycle_sites(self) -> np.ndarray:
        """Index into ``sites_`` of the working action at each cycle step."""
        steps = {s.step: self.sites_.index(s.action) for s in self.states_ if s.action != TRANSFER}
        return np.array([steps[k] for k in range(len(steps))], dtype=np.int64)

    def _state_paths(self) -> tuple[np.ndarray, np.ndarray]:
        """Per HMM state the expected path: indices (into ``sites_``) of its site and of the next site of the cycle."""
        cycle_sites = self._cycle_sites()
        step = np.array([s.step for s in self.states_], dtype=np.int64)
        return cycle_sites[step], cycle_sites[(step + 1) % len(cycle_sites)]

    @staticmethod
    def _path_points(windows: np.ndarray, cfg: "WorkcellParams") -> np.ndarray:
        """The point the path test measures per window: the wrist now, extrapolated by ``path_lookahead`` of the window's motion."""
        last = windows[:, -1, :]
        if cfg.path_lookahead:
            return last + cfg.path_lookahead * (last - windows[:, 0, :])
        return last

    # ------------------------------------------------------------------ persistence
    def to_dict(self) -> dict[str, Any]:
        p = asdict(self.params)
        p["time_scales"] = list(self.params.time_scales)
        return {
            "version": MODEL_VERSION,
            "params": p,
            "sites": self.sites_,
            "fps": self.fps_,
            "transfer_classifier": self.transfer_clf_.to_dict(),
            "work_classifier": self.work_clf_.to_dict(),
            "known_classifier": self.known_clf_.to_dict(),
            "path_classifier": self.path_clf_.to_dict(),
            "approach": {"progress": self.approach_progress_, "heading": self.approach_heading_},
            "states": [
                {
                    "name": s.name,
                    "action": s.action,
                    "step": s.step,
                    "duration_s": float(self.durations_s_[i]),
                    "references": [{"prefix": r.prefix, "points": np.round(r.points, 6).tolist()} for r in self.references_[i]],
                }
                for i, s in enumerate(self.states_)
            ],
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "WorkcellRecognizer":
        if data.get("version") != MODEL_VERSION:
            raise ValueError(f"workcell model version {data.get('version')!r} is not {MODEL_VERSION!r}; retrain it with actrec train workcell")
        params = WorkcellParams().updated(**data.get("params", {}))
        self = cls(params)
        self.sites_ = [str(s) for s in data["sites"]]
        self.fps_ = float(data["fps"])
        self.transfer_clf_ = PolynomialClassifier.from_dict(data["transfer_classifier"])
        self.work_clf_ = PolynomialClassifier.from_dict(data["work_classifier"])
        self.known_clf_ = MahalanobisKnownClassifier.from_dict(data["known_classifier"])
        self.path_clf_ = PathKnownClassifier.from_dict(data["path_classifier"])
        self.approach_progress_ = float(data["approach"]["progress"])
        self.approach_heading_ = float(data["approach"]["heading"])
        if self.work_clf_.classes_ != self.sites_:
            raise ValueError("work classifier classes do not match the model's sites")
        self.states_, self.references_, durations = [], [], []
        for s in data["states"]:
            if s["action"] != TRANSFER and s["action"] not in self.sites_:
                raise ValueError(f"state {s['name']!r} names action {s['action']!r} that is no site of the model")
            self.states_.append(TaskState(str(s["name"]), str(s["action"]), int(s["step"])))
            refs = []
            for r in s["references"]:
                pts = np.asarray(r["points"], dtype=float)
                if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
                    raise ValueError(f"state {s['name']!r}: reference points must be finite (n, 3)")
                refs.append(ReferenceTrajectory(pts, int(r["prefix"])))
            if not refs:
                raise ValueError(f"state {s['name']!r} has no reference trajectory")
            self.references_.append(refs)
            durations.append(float(s["duration_s"]))
        if not self.states_:
            raise ValueError("workcell model has no states")
        self.durations_s_ = np.array(durations)
        return self

    def default_params(self) -> dict[str, Any]:
        return asdict(self.params)

    # ------------------------------------------------------------------ level 1
    @property
    def class_names(self) -> list[str]:
        """The components of d_output (Eq. 3): unknown, transfer, then one per site."""
        return [UNKNOWN, TRANSFER] + self.sites_

    def discriminants(self, windows: np.ndarray, sites: np.ndarray, expected: Optional[np.ndarray] = None) -> np.ndarray:
        """Hahn et al. Eq. 2-3 for n windows (n, W, 3): the normalised d~_output (n, 2 + S).

        ``expected`` (boolean per HMM state) selects the expected paths of
        the path test (default: every state's path).
        """
        tf = transfer_features_batch(windows)
        sd = site_distances_batch(windows, sites)
        d_trans = self.transfer_clf_.predict_normalised(tf)[:, 0]
        d_work = self.work_clf_.predict_normalised(sd)
        if self.params.known_distance == "path":
            origins, targets = self._expected_segments(sites, expected)
            r, along = segment_distances(self._path_points(windows, self.params), origins, targets)
            d_known = self.path_clf_.d_known(r, along).max(axis=1)
        else:
            d_known = self.known_clf_.d_known(d_work, self._measured_distances(windows, sites, sd, self.params))
        return fuse_discriminants(d_trans, d_known, d_work)

    def _expected_segments(self, sites: np.ndarray, expected: Optional[np.ndarray] = None) -> tuple[np.ndarray, np.ndarray]:
        """Start and end points (m, 3) of the expected paths: of the states marked in ``expected`` (all if None), each pair once."""
        origin, target = self._state_paths()
        if expected is not None:
            origin, target = origin[expected], target[expected]
        pairs = np.unique(np.stack([origin, target], axis=1), axis=0)
        return sites[pairs[:, 0]], sites[pairs[:, 1]]

    @staticmethod
    def _measured_distances(windows: np.ndarray, sites: np.ndarray, window_min: np.ndarray, cfg: WorkcellParams) -> np.ndarray:
        """The distances the Mahalanobis classifier tests, (n, S): of the current wrist, or the window minima."""
        if cfg.known_distance == "window_min":
            return window_min
        disp = windows[:, -1, None, :] - sites[None, :, :]
        if cfg.known_distance == "displacement":
            return disp
        return np.linalg.norm(disp, axis=2)

    def discriminants_one(self, window: np.ndarray, sites: np.ndarray, segments: Optional[tuple[np.ndarray, np.ndarray]] = None) -> np.ndarray:
        """:meth:`discriminants` of a single window (W, 3), written for the per-frame path (same numbers).

        ``segments``: start and end points of the expected paths (path test; default all).
        """
        steps = window[1:] - window[:-1]
        lengths = np.sqrt(np.einsum("ij,ij->i", steps, steps))
        a, b, la, lb = steps[:-1], steps[1:], lengths[:-1], lengths[1:]
        cos = np.einsum("ij,ij->i", a, b) / np.maximum(la * lb, 1e-300)
        ok = (la > MIN_STEP_FOR_DIRECTION) & (lb > MIN_STEP_FOR_DIRECTION)
        angle = float(np.max(np.where(ok, np.arccos(np.clip(cos, -1.0, 1.0)), 0.0))) if len(cos) else 0.0
        tf = np.array([lengths.sum(), angle])
        diff = window[:, None, :] - sites[None, :, :]
        sd = np.sqrt(np.einsum("wsk,wsk->ws", diff, diff)).min(axis=0)
        d_trans = self.transfer_clf_.predict_one(tf)[0]
        d_work = self.work_clf_.predict_one(sd)
        k = int(np.argmax(d_work))
        known = self.known_clf_
        mode = self.params.known_distance
        if mode == "path":
            a, b = segments if segments is not None else self._expected_segments(sites)
            point = window[-1] + self.params.path_lookahead * (window[-1] - window[0])
            m = max(0.0, self._path_mahalanobis_one(point.tolist(), a.tolist(), b.tolist()) - self.path_clf_.margin_)
        elif mode == "displacement":
            dx = window[-1] - sites[k] - known.mean_[k]
            m = max(0.0, float(np.sqrt(dx @ known.icov_[k] @ dx)) - known.margin_)
        else:
            r = float(np.sqrt(np.sum((window[-1] - sites[k]) ** 2))) if mode == "current" else sd[k]
            m = max(0.0, (r - known.mean_[k]) / known.std_[k] - known.margin_)
        d_known = math.exp(-0.5 * m * m)
        out = np.empty(2 + len(d_work))
        out[0] = 1.0 - d_known
        out[1] = d_known * d_trans
        out[2:] = (d_known * (1.0 - d_trans)) * d_work
        return normalise_discriminant(out)

    def _path_mahalanobis_one(self, point: list, starts: list, ends: list) -> float:
        """:meth:`PathKnownClassifier.mahalanobis` of one point against a few segments, smallest value (plain floats: m <= 8)."""
        path = self.path_clf_
        m0, m1 = float(path.mean_[0]), float(path.mean_[1])
        s0, s1 = float(path.std_[0]), float(path.std_[1])
        px, py, pz = point
        best = math.inf
        for (ax, ay, az), (bx, by, bz) in zip(starts, ends):
            cx, cy, cz = bx - ax, by - ay, bz - az
            rx, ry, rz = px - ax, py - ay, pz - az
            c2 = cx * cx + cy * cy + cz * cz
            u = min(1.0, max(0.0, (rx * cx + ry * cy + rz * cz) / c2)) if c2 > 1e-12 else 0.0
            ox, oy, oz = rx - u * cx, ry - u * cy, rz - u * cz
            arc = math.sin(math.pi * u)
            m = (math.sqrt(ox * ox + oy * oy + oz * oz) - m0 - m1 * arc) / max(s0 + s1 * arc, path.min_std)
            best = min(best, m)
        return best

    # ------------------------------------------------------------------ recognition
    def _class_of_state(self) -> np.ndarray:
        names = self.class_names
        return np.array([names.index(s.action) for s in self.states_], dtype=np.int64)

    def _next_state(self) -> np.ndarray:
        return (np.arange(len(self.states_)) + 1) % len(self.states_)

    def run(self, package: SequencePackage, camera: Optional[str] = None, **params: Any) -> Iterator[WorkcellTrace]:
        """Recognise a package frame by frame (causal: each trace uses frames up to its own only)."""
        cfg = self.params.updated(**params) if params else self.params
        wrist_raw = _wrist(package)
        sites = _site_array(package, self.sites_)
        fps = float(package.meta.fps)
        limb = package.limb.joints
        W = cfg.W
        bank = ReferenceBank(self.references_, W, cfg.phase_bins, cfg.time_scales, cfg.scale_floor, frame_ratio=fps / self.fps_, horn_squarings=cfg.horn_squarings, horn_refine=cfg.horn_refine)
        durations_frames = self.durations_s_ * fps
        pf = PhaseParticleFilter(self._next_state(), durations_frames, cfg.particle_params(), seed=cfg.seed)
        smoother = WristSmoother(1.0 / fps, cfg.kalman_params())
        safety = SafetyMonitor(cfg.safety_params())
        action_names = [TRANSFER] + self.sites_
        emit = set(action_names)
        segments = SegmentExtractor(cfg.confirm_frames, cfg.min_segment_frames, emit)
        class_of_state = self._class_of_state()
        names = self.class_names
        state_names = [s.name for s in self.states_]
        # action_names index of each state's class (transfer = 0, sites follow)
        action_of_state = class_of_state - 1
        G = bank.G
        path_origin, path_target = self._state_paths()
        path_origin, path_target = sites[path_origin], sites[path_target]
        expected = np.ones(len(self.states_), dtype=bool)  # before any evidence every state is expected
        approach_on = cfg.approach_frames > 0 and math.isfinite(self.approach_progress_)
        latch = (-1, 0.0)  # (site an approach is under way to or -1, its distance when the approach began)
        buf: deque = deque(maxlen=W)
        best_match = [0.0]  # level-2 matching quality of the frame, set by the observation model
        T = package.meta.frame_count
        for t in range(T):
            z = wrist_raw[t]
            p = smoother.step(z)
            buf.append(p)
            lost = p is None and (smoother.gap > smoother.params.max_gap or not smoother.initialised) and t >= W - 1
            window = np.array(buf) if len(buf) == W and all(b is not None for b in buf) else None
            d_out: Optional[np.ndarray] = None
            quality: Optional[float] = None
            approach = returning = False
            if window is not None:
                segs = (path_origin[expected], path_target[expected]) if cfg.known_distance == "path" else None
                d_out = self.discriminants_one(window, sites, segs)
                d_state = d_out[class_of_state]
                if approach_on:
                    approach, returning, latch = self._approach(window, sites, latch, cfg)

                def observation(state: np.ndarray, phase: np.ndarray) -> np.ndarray:
                    obs, best_match[0] = observation_probability(bank, window, state, phase, d_state, cfg)
                    return obs

                pf.step(observation)
                quality = best_match[0]
            else:
                latch = (-1, 0.0)
                pf.step(None, predict_only=True)
            state_lik = pf.state_likelihood()
            expected = state_lik >= cfg.expected_share * state_lik.max()
            action_lik = np.bincount(action_of_state, weights=state_lik, minlength=len(action_names))
            mode, events = safety.step(t, None if d_out is None else float(d_out[0]), quality, lost, approach, returning)
            action_dict = {a: float(action_lik[i]) for i, a in enumerate(action_names)}
            elapsed = self._elapsed(pf, action_of_state, durations_frames, len(action_names), action_names) if cfg.backdate else {}
            events = events + segments.step(t, action_dict if window is not None else {}, mode == SAFETY, elapsed, safety.start_frame)
            if t == T - 1:
                events += segments.finish(t)
                events += safety.finish(t)
            yield WorkcellTrace(
                frame=t,
                events=events,
                wrist_raw=np.asarray(z, dtype=float).copy(),
                wrist=None if p is None else p,
                elbow=limb[t, 0].copy(),
                hand=limb[t, 2].copy(),
                window=window,
                d_output={} if d_out is None else {n: float(v) for n, v in zip(names, d_out)},
                particles=ParticleSnapshot(model_names=state_names, model=pf.state.copy(), state=pf.state.copy(), weight=pf.weight.copy(), phase=pf.phase.copy()),
                state_likelihood={n: float(v) for n, v in zip(state_names, state_lik)},
                action_likelihood=action_dict,
                mode=mode,
            )

    def _approach(self, window: np.ndarray, sites: np.ndarray, latch: tuple[int, float], cfg: "WorkcellParams") -> tuple[bool, bool, tuple[int, float]]:
        """Does the window close in on some site as a transfer does? (the fast return from safety mode)

        *Approaching*: over the window the wrist's distance to a site fell by
        at least ``approach_progress_`` while its displacement kept within
        ``acos(approach_heading_)`` of the direction to that site (both learned
        from the training transfers, :meth:`_fit_path_and_approach`); with
        ``approach_latch`` the approach then lasts while the distance to that
        site keeps falling (the end of a transfer slows down before it
        arrives).  *Returning*: approaching, and closer to the site than when
        the approach began by ``approach_closing x approach_progress_``.
        Returns (approaching, returning, latch = (site or -1, distance to it
        at the first point of the window that began the approach)).
        """
        # approach_features of one window for the per-frame path (same numbers), in plain floats
        fx, fy, fz = window[0].tolist()
        lx, ly, lz = window[-1].tolist()
        dx, dy, dz = lx - fx, ly - fy, lz - fz
        horizontal = bool(cfg.approach_horizontal)
        d_norm = math.sqrt(dx * dx + dy * dy + (0.0 if horizontal else dz * dz))
        r0, progress, best = [], [], -1
        for j, (sx, sy, sz) in enumerate(sites.tolist()):
            tx, ty, tz = sx - fx, sy - fy, sz - fz
            r_first = math.sqrt(tx * tx + ty * ty + tz * tz)
            closing = r_first - math.sqrt((sx - lx) ** 2 + (sy - ly) ** 2 + (sz - lz) ** 2)
            r0.append(r_first)
            progress.append(closing)
            if horizontal:
                heading = (tx * dx + ty * dy) / max(math.sqrt(tx * tx + ty * ty) * d_norm, 1e-12)
            else:
                heading = (tx * dx + ty * dy + tz * dz) / max(r_first * d_norm, 1e-12)
            if closing >= self.approach_progress_ and heading >= self.approach_heading_ and (best < 0 or closing > progress[best]):
                best = j
        site, start = latch
        if best >= 0:
            if best != site:
                site, start = best, r0[best]
        elif not (cfg.approach_latch and site >= 0 and progress[site] > 0):
            return False, False, (-1, 0.0)
        closed = start - (r0[site] - progress[site])
        return True, closed >= cfg.approach_closing * self.approach_progress_, (site, start)

    @staticmethod
    def _elapsed(pf: PhaseParticleFilter, action_of_state: np.ndarray, durations_frames: np.ndarray, n_actions: int, action_names: list[str]) -> dict[str, float]:
        """Frames each action class is estimated to be under way: weighted mean of phase x duration of its particles."""
        a = action_of_state[pf.state]
        w = pf.weight
        num = np.bincount(a, weights=w * pf.phase * durations_frames[pf.state], minlength=n_actions)
        den = np.bincount(a, weights=w, minlength=n_actions)
        return {name: float(num[i] / den[i]) for i, name in enumerate(action_names) if den[i] > 0}
