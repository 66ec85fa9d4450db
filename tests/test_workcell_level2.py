"""Cyclic task, phase particle filter (Eq. 4), safety mode and segment extraction (Hahn et al. Sec. 3.2)."""

from __future__ import annotations

import numpy as np
import pytest

from core.workcell.particle_filter import ParticleParams, PhaseParticleFilter, advance_probability, systematic_resample
from core.workcell.safety import SafetyMonitor, SafetyParams
from core.workcell.segments import SegmentExtractor
from core.workcell.task import build_states, learn_cycle, minimal_period


def test_learn_cycle_from_label_order():
    a = ["transfer", "s1", "transfer", "s2", "transfer", "c", "unknown", "transfer", "p", "transfer", "s1", "transfer", "s2"]
    b = ["c", "transfer", "p", "transfer", "s1"]  # another sequence, starting elsewhere in the cycle
    assert learn_cycle([a, b]) == ["s1", "s2", "c", "p"]
    assert minimal_period(["x", "y", "x", "y", "x"]) == 2
    with pytest.raises(ValueError, match="cyclic working task"):
        learn_cycle([a, ["s2", "s1"]])
    with pytest.raises(ValueError, match="no working actions"):
        learn_cycle([["transfer", "unknown"]])
    states = build_states(["s1", "s2", "c"], transfer_after={0, 2})
    assert [s.name for s in states] == ["s1", "transfer:s1>s2", "s2", "c", "transfer:c>s1"]
    assert [s.action for s in states] == ["s1", "transfer", "s2", "c", "transfer"]


def test_systematic_resample_follows_weights():
    rng = np.random.default_rng(0)
    w = np.array([0.0, 0.7, 0.1, 0.2])
    idx = systematic_resample(w, 1000, rng)
    counts = np.bincount(idx, minlength=4)
    assert counts[0] == 0
    np.testing.assert_allclose(counts / 1000, w, atol=0.002)


def test_advance_probability_grows_with_phase():
    p = ParticleParams()
    probs = advance_probability(np.array([0.0, 0.5, 0.9, 1.0]), p)
    assert np.all(np.diff(probs) > 0)
    assert probs[0] < 1e-6 and probs[-1] > 0.8 * p.advance_max


def test_particle_filter_steps_are_seeded_and_follow_the_cycle():
    next_state = np.array([1, 2, 0])
    durations = np.array([10.0, 5.0, 20.0])

    def run(seed):
        pf = PhaseParticleFilter(next_state, durations, ParticleParams(N=300, M=60), seed=seed)
        likes = []
        for t in range(60):
            # the observation favours state (t // 12) % 3: the filter must follow it around the cycle
            target = (t // 12) % 3
            pf.step(lambda s, ph: np.where(s == target, 1.0, 0.05))
            likes.append(pf.state_likelihood())
            assert pf.state.shape == (300,) and np.all((pf.phase >= 0) & (pf.phase <= 1))
            assert pf.weight.sum() == pytest.approx(1.0)
        return np.array(likes)

    a, b = run(3), run(3)
    np.testing.assert_array_equal(a, b)
    for t in (8, 20, 32, 44):
        assert np.argmax(a[t]) == (t // 12) % 3


def test_select_spreads_new_particles_over_other_states():
    pf = PhaseParticleFilter(np.array([1, 2, 3, 0]), np.full(4, 10.0), ParticleParams(N=100, M=30), seed=1)
    pf.state[:] = 2
    pf.weight[:] = 1.0 / 100
    pf.select()
    assert np.sum(pf.state == 2) == 70
    assert set(pf.state[70:].tolist()) <= {0, 1, 3}


def test_predict_advances_phase_and_state():
    pf = PhaseParticleFilter(np.array([1, 2, 2]), np.array([4.0, 4.0, 4.0]), ParticleParams(N=200, M=0, phase_noise=0.0), seed=2)
    pf.state[:] = 0
    pf.phase[:] = 0.0
    pf.predict()
    np.testing.assert_allclose(pf.phase, 0.25)
    for _ in range(10):
        pf.predict()
    # phase 1 after 4 frames, then the phase-dependent transition moves (nearly) all on
    assert np.mean(pf.state >= 1) > 0.9
    assert np.all(pf.phase[pf.state == 0] == 1.0)


def test_particle_params_validate():
    with pytest.raises(ValueError, match="M must be"):
        ParticleParams(N=10, M=10)


def test_safety_monitor_hysteresis():
    mon = SafetyMonitor(SafetyParams(enter_unknown=0.5, exit_unknown=0.3, enter_frames=2, exit_frames=3))
    seq = [0.1, 0.9, 0.1, 0.8, 0.9, 0.9, 0.4, 0.2, 0.2, 0.9, 0.2, 0.2, 0.2, 0.1]
    modes, events = [], []
    for t, d in enumerate(seq):
        m, ev = mon.step(t, d, 1.0)
        modes.append(m)
        events += ev
    # one noisy frame (1) does not switch; 3-4 do; 0.4 is not clear enough; 7-8 clear but interrupted by 9
    assert modes[:4] == ["regular"] * 4
    assert modes[4] == "safety"
    assert modes[11] == "safety" and modes[12] == "regular"
    assert [(e.start_frame, e.end_frame, e.label) for e in events] == [(3, 9, "safety")]
    assert mon.finish(13) == []


def test_safety_monitor_lost_tracking_and_finish():
    mon = SafetyMonitor(SafetyParams(enter_frames=2))
    mon.step(0, 0.0, 1.0)
    mon.step(1, None, None, lost=True)
    mode, _ = mon.step(2, None, None, lost=True)
    assert mode == "safety"
    ev = mon.finish(5)
    assert [(e.start_frame, e.end_frame) for e in ev] == [(1, 5)]


def test_segment_extractor():
    seg = SegmentExtractor(confirm_frames=2, min_frames=3)
    labels = ["t"] * 4 + ["a"] * 6 + ["t", "a"] + ["t"] * 3 + ["b"] * 5
    events = []
    for f, lab in enumerate(labels):
        events += seg.step(f, {lab: 0.8, "x": 0.1}, False, {})
    events += seg.finish(len(labels) - 1)
    got = [(e.label, e.start_frame, e.end_frame) for e in events]
    # a single-frame flicker (frame 10) does not split "a"; begins are the first frame a class led
    assert got == [("t", 0, 3), ("a", 4, 11), ("t", 12, 14), ("b", 15, 19)]
    # safety closes the open segment before the episode
    seg = SegmentExtractor(confirm_frames=1, min_frames=1)
    ev = seg.step(0, {"a": 1.0}, False, {}) + seg.step(1, {"a": 1.0}, False, {}) + seg.step(2, {}, True, {}, safety_start=2)
    assert [(e.label, e.start_frame, e.end_frame) for e in ev] == [("a", 0, 1)]


def test_safety_monitor_approach_return():
    mon = SafetyMonitor(SafetyParams(enter_unknown=0.5, exit_unknown=0.35, enter_frames=1, exit_frames=3, approach_frames=1))
    modes = []
    # 0: known; 1-3: unknown; 4: approaching but not yet back far enough; 5: returning; 6: still far outside, approaching
    steps = [(0.0, False, False), (0.9, False, False), (1.0, False, False), (1.0, False, False), (1.0, True, False), (1.0, True, True), (0.9, True, False)]
    events = []
    for t, (d, approach, returning) in enumerate(steps):
        m, ev = mon.step(t, d, 1.0, approach=approach, returning=returning)
        modes.append(m)
        events += ev
    assert modes == ["regular", "safety", "safety", "safety", "safety", "regular", "regular"]
    assert [(e.start_frame, e.end_frame) for e in events] == [(1, 4)]
    # an approaching window is no evidence of unknown motion; without approach_frames the approach is ignored
    assert mon.step(7, 0.9, 1.0, approach=True)[0] == "regular"
    off = SafetyMonitor(SafetyParams(enter_frames=1, approach_frames=0))
    assert off.step(0, 0.9, 1.0, approach=True, returning=True)[0] == "safety"
    assert off.step(1, 0.9, 1.0, approach=True, returning=True)[0] == "safety"
    with pytest.raises(ValueError, match="approach_frames"):
        SafetyParams(approach_frames=-1)
