"""TabletopRecognizer end to end on the small simulated dataset (Li et al. II-III)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from core.formats import load_package, read_annotations
from core.retime import retime_annotations
from core.recognizer import TabletopTrace, load_model
from core.tabletop.recognizer import BACKGROUND, TabletopRecognizer, reported_symbol, split_symbol


@pytest.fixture(scope="module")
def samples(tabletop_small):
    root, packages = tabletop_small
    out = []
    for p in packages:
        pkg = load_package(p)
        out.append((pkg, read_annotations(root / "annotations" / f"{pkg.id}.json", pkg.meta.frame_count)))
    return out


@pytest.fixture(scope="module")
def model(samples):
    return TabletopRecognizer.fit(samples, camera="cam2", seed=0)


def test_vocabulary_comes_from_the_labels(model, samples):
    labels = {(l.label, l.object) for _, ann in samples for l in ann.layer("primitive")}
    learned = {split_symbol(n) for names in model.object_primitives_.values() for n in names}
    assert learned <= labels and len(learned) >= len(labels) - 1
    assert model.tasks_ is not None
    assert set(model.tasks_.tasks) == {l.label for _, ann in samples for l in ann.layer("task")}
    assert BACKGROUND in model.hmms_.models_


def test_task_channel_is_learned_from_the_held_out_replays(model):
    # the task layer's insertion / deletion probabilities come from the calibration replays, not a constant
    channel = model.info_["task_channel"]
    assert set(channel) == {"insertion", "deletion"} and all(0.01 <= v <= 0.5 for v in channel.values())
    assert model.tasks_.insertion == pytest.approx(channel["insertion"], abs=1e-4)
    assert model.tasks_.deletion == pytest.approx(channel["deletion"], abs=1e-4)
    back = TabletopRecognizer.from_dict(json.loads(json.dumps(model.to_dict())))
    assert back.tasks_.insertion == model.tasks_.insertion and back.tasks_.deletion == model.tasks_.deletion


def test_traces_carry_the_inner_state(model, samples):
    pkg, _ann = samples[0]
    traces = list(model.run(pkg, "cam1", N=300))
    assert len(traces) == pkg.meta.frame_count
    assert all(isinstance(t, TabletopTrace) and t.camera == "cam1" for t in traces)
    with_particles = [t for t in traces if t.particles]
    assert with_particles, "no vicinity segment in a whole sequence"
    snap = next(iter(with_particles[0].particles.values()))
    assert snap.weight.shape == (300,) and snap.weight.sum() == pytest.approx(1.0)
    assert snap.theta.shape == (300, 2) and np.all((snap.theta >= 0.8) & (snap.theta <= 1.2))
    assert any(t.pend for t in traces) and all(0.0 <= v <= 1.0 + 1e-9 for t in traces for v in t.pend.values())
    assert any(t.ellipses for t in traces) and any(t.features for t in traces)
    task_events = [e for e in traces[-1].events if e.layer == "task"]
    assert len(task_events) == 1 and task_events[0].end_frame == pkg.meta.frame_count - 1
    assert all(e.layer == "primitive" for t in traces[:-1] for e in t.events)


def test_recognises_the_training_view(model, samples):
    """On its own training sequences and view most primitives are found (a sanity check, not the experiment)."""
    from core.evaluation import score_primitives

    pairs = [(model.recognize(pkg, "cam2"), ann) for pkg, ann in samples]
    rep = score_primitives(pairs)
    assert rep["overall"]["correct"] >= 0.6 * rep["overall"]["truth"]


def test_seeded_and_scaling_switch(model, samples):
    pkg, _ = samples[1]
    a = model.recognize(pkg, "cam3", seed=5)
    b = model.recognize(pkg, "cam3", seed=5)
    assert a.events == b.events
    off = list(model.run(pkg, "cam3", scaling=False, N=200))
    assert all(np.all(s.theta == 1.0) for t in off for s in t.particles.values())


def test_save_load_round_trip(model, samples, tmp_path):
    path = tmp_path / "m.json"
    model.save(path)
    doc = json.loads(path.read_text())
    assert doc["scenario"] == "tabletop" and doc["model"]["version"] == 2
    back = load_model(path)
    pkg, _ = samples[2]
    assert back.recognize(pkg, "cam4").events == model.recognize(pkg, "cam4").events


def test_bad_input_is_rejected_clearly(model, samples, workcell_small):
    with pytest.raises(ValueError, match="unknown camera 'cam9'"):
        TabletopRecognizer.fit(samples, camera="cam9")
    with pytest.raises(ValueError, match="no primitive labels"):
        TabletopRecognizer.fit([(pkg, ann.model_copy(update={"labels": []})) for pkg, ann in samples], camera="cam2")
    with pytest.raises(ValueError, match="no labeled"):
        TabletopRecognizer.fit([], camera="cam2")
    with pytest.raises(ValueError, match="camera is required"):
        TabletopRecognizer.fit(samples)
    with pytest.raises(ValueError, match="unknown camera"):
        list(model.run(samples[0][0], "cam9"))
    with pytest.raises(ValueError, match="unknown tabletop parameter"):
        list(model.run(samples[0][0], "cam2", particles=5))
    with pytest.raises(ValueError, match="unknown tabletop training parameter"):
        TabletopRecognizer.fit(samples, camera="cam2", bogus=1)
    wroot, wpackages = workcell_small
    with pytest.raises(ValueError, match="workcell"):
        list(model.run(load_package(wpackages[0]), None))
    with pytest.raises(ValueError, match="version"):
        TabletopRecognizer.from_dict({"version": 99})


def test_small_experiment_end_to_end(tabletop_small, tmp_path):
    from core.tabletop.experiment import run_experiment

    root, _ = tabletop_small
    out = run_experiment(tmp_path, seed=1, data=root, quick=True)
    md = (tmp_path / "tabletop.md").read_text()
    assert "Table II" in md and "Table III" in md and "41.6" in md  # ours beside the paper's numbers
    assert (tmp_path / "tabletop_error_types.png").stat().st_size > 1000
    assert (tmp_path / "tabletop_per_camera.png").stat().st_size > 1000
    per = out["reports"]["scaling"]["primitives"]["overall"]
    assert per["truth"] > 0 and per["per"] is not None
    # every Table III decision is there to inspect, and the counts agree with the table's
    tasks, rows = out["reports"]["scaling"]["tasks"], out["reports"]["scaling"]["task_decisions"]
    assert len(rows) == sum(t["num"] for t in tasks["per_task"].values())
    assert sum(r["decided"] != r["truth"] for r in rows) == sum(t["errors"] for t in tasks["per_task"].values())
    assert all(r["camera"] != "cam2" and r["detected"] is not None and "decided_plain_eq9" in r for r in rows)
    assert "plain Eq. 9" in md and "detection channel" in md


def test_context_variants_report_their_primitive(model, samples):
    """Variant models ("pour/cup~carry") are an internal split: events and the task layer see the primitive."""
    assert reported_symbol("pour/cup~carry") == "pour/cup" and split_symbol("pour/cup~free") == ("pour", "cup")
    assert all("~" not in s for s in model.tasks_.symbols)
    pkg, _ann = samples[0]
    events = model.recognize(pkg, "cam2").layer("primitive")
    assert events and all("~" not in (e.object or "") for e in events)


def test_carry_symbol_is_learned_per_state(model):
    """Six gamma x presence symbols times the carrying flag; a take never starts while another object is carried."""
    assert model.hmms_.n_symbols == 12
    takes = [n for n in model.hmms_.models_ if n.startswith("take/")]
    assert takes
    for n in takes:
        first = model.hmms_.models_[n].discrete_[0].reshape(2, 6).sum(axis=1)  # (free, carrying)
        assert first[0] > first[1]


def test_background_prior_is_pooled_and_fit_check_switches(model, samples):
    """Every type's filler share is shrunk towards the share pooled over all types; fit_check is a validated switch."""
    kinds = model.start_prior_
    for typ in kinds:
        if "enter" in kinds[typ] and BACKGROUND in model.tables(typ).names:
            prior, _ = model.segment_prior(typ, "enter", [], False)
            assert prior[model.tables(typ).names.index(BACKGROUND)] > 0  # a pass-by is always possible
    pkg, _ = samples[0]
    off = model.recognize(pkg, "cam2", fit_check="off")
    on = model.recognize(pkg, "cam2", fit_check="background")
    assert len(on.events) <= len(off.events) + 1  # the check only removes detections (one may move)
    with pytest.raises(ValueError, match="fit_check"):
        model.recognize(pkg, "cam2", fit_check="maybe")


def test_filter_follows_the_unconfirmed_exit(model, samples):
    """With follow_exit the filter also runs while the hand is outside for fewer than exit_frames frames."""
    pkg, _ = samples[0]
    frames = {flag: sum(len(t.particles) for t in model.run(pkg, "cam2", N=100, follow_exit=flag)) for flag in (False, True)}
    assert frames[True] > frames[False]


def test_exit_rule_stamps_at_the_hands_exit(model, samples):
    """detection="exit": the time stamp is the hand's last frame in the vicinity plus the offset learned from the labels."""
    from core.tabletop.features import segment_thread

    assert model.exit_offset_ and all(isinstance(v, int) for v in model.exit_offset_.values())
    pkg, _ = samples[0]
    _hand, threads = model.threads(pkg, "cam2")
    ends = {th.track.type: {e for _s, e in segment_thread(th, model.train_params_.exit_frames)} for th in threads}
    res = model.recognize(pkg, "cam2", detection="exit", seed=0)
    prims = res.layer("primitive")
    assert prims
    T = pkg.meta.frame_count
    for ev in prims:
        off = model.exit_offset_.get(f"{ev.label}/{ev.object}", 0)
        assert any(ev.frame == min(max(e + off, 0), T - 1) or ev.frame == T - 1 for e in ends[ev.object]), ev
    with pytest.raises(ValueError, match="detection"):
        model.recognize(pkg, "cam2", detection="sometime")


def test_mean_rule_stamps_the_expected_end_of_the_peak_run(model, samples):
    """detection="mean": the stamp is the Pend-weighted mean frame of a run of frames above the threshold."""
    pkg, _ = samples[0]
    traces = list(model.run(pkg, "cam2", detection="mean", seed=0))
    thr = model.default_params()["threshold"]
    events = [ev for tr in traces for ev in tr.events if ev.layer == "primitive"]
    assert events
    with_variants = {reported_symbol(n) for names in model.object_primitives_.values() for n in names if n != reported_symbol(n)}
    checked = 0
    for ev in events:
        if f"{ev.label}/{ev.object}" in with_variants:
            continue  # the trace shows the best variant's Pend, the rule follows each variant's own run
        keys = [k for k in traces[ev.frame].pend if k.endswith("/" + ev.label) and k.split("-")[0] == ev.object]
        runs = []
        for key in keys:
            pend = np.array([tr.pend.get(key, 0.0) for tr in traces])
            above = np.flatnonzero(pend > thr)
            for run in np.split(above, np.flatnonzero(np.diff(above) > 1) + 1):
                if run.size:
                    runs.append(int(round(float((pend[run] * run).sum() / pend[run].sum()))))
        assert ev.frame in runs, (ev, runs)
        checked += 1
    assert checked


def test_top_down_start_prior_allows_only_predicted_primitives(model):
    """Li et al. Fig. 1a: an object none of whose primitives the task layer predicts starts only the filler model."""
    for typ in model.object_primitives_:
        names = model.tables(typ).names
        if BACKGROUND not in names:
            continue
        predicted = model.tasks_.predict_next([], skip=1)
        prior, _ = model.segment_prior(typ, "enter", [], True, 1)
        for n, p in zip(names, prior):
            if n != BACKGROUND and reported_symbol(n) not in predicted:
                assert p == 0.0
        assert prior.sum() == pytest.approx(1.0)


def test_top_down_repeat_keeps_the_last_detection_possible(model):
    """A premature detection must not block the real one: with top_down_repeat the last primitive may start once more."""
    for typ, names in model.object_primitives_.items():
        for name in names:
            sym = reported_symbol(name)
            if sym in model.tasks_.predict_next([sym], skip=1):
                continue  # the task data already allow a repeat here
            kinds = [k for k in ("enter", "appear") if model.segment_prior(typ, k, [], False)[0][model.tables(typ).names.index(name)] > 0]
            if not kinds:
                continue
            i = model.tables(typ).names.index(name)
            assert model.segment_prior(typ, kinds[0], [sym], True, 1, True)[0][i] > 0
            assert model.segment_prior(typ, kinds[0], [sym], True, 1, False)[0][i] == 0
            return
    pytest.skip("no primitive whose repeat the task data exclude")


def test_ablation_command_scores_one_setting(tabletop_small, tmp_path):
    from core.tabletop.ablation import run_ablation

    data, _ = tabletop_small
    out = run_ablation(data, ["cam1"], ["p1"], {"mixture_prior": 0.0}, {"N": 200}, seed=1)
    assert out["persons"] == ["p1"] and out["truth"] > 0
    assert out["per"] == pytest.approx(round(100.0 * (out["S"] + out["I"] + out["D"]) / out["truth"], 1))
    with pytest.raises(ValueError, match="--cameras: cam9"):
        run_ablation(data, ["cam9"], ["p1"], {}, {})
    with pytest.raises(ValueError, match="manifest.json"):
        run_ablation(tmp_path, None, None, {}, {})
    from core.tabletop.ablation import main

    with pytest.raises(SystemExit) as stop:  # the command line: a one-line error, exit status 2
        main([str(tmp_path)])
    assert stop.value.code == 2


def test_ablation_rule_overrides_replace_the_calibrated_rule(model):
    """--rule [PERSON:]PRIMITIVE=RULE sets every variant of that primitive, for that person only; bad items name themselves."""
    import copy

    from core.tabletop.ablation import override_rules, parse_rule_overrides

    assert parse_rule_overrides(["p1:pour/cup=exit", "water/plant=mean"]) == [("p1", "pour/cup", "exit"), (None, "water/plant", "mean")]
    for bad, why in (("pour/cup", "expected"), ("pour/cup=sometimes", "rule must be one of"), ("p1:cup=exit", "expected")):
        with pytest.raises(ValueError, match=why):
            parse_rule_overrides([bad])
    m = copy.deepcopy(model)
    before = dict(m.detection_rule_)
    pours = [n for n in before if reported_symbol(n) == "pour/cup"]
    assert pours
    override_rules(m, "p2", parse_rule_overrides(["p1:pour/cup=last"]))
    assert m.detection_rule_ == before  # another person's override
    override_rules(m, "p1", parse_rule_overrides(["p1:pour/cup=last"]))
    assert all(m.detection_rule_[n] == "last" for n in pours)
    assert all(m.detection_rule_[n] == r for n, r in before.items() if n not in pours)
    with pytest.raises(ValueError, match="no calibrated primitive 'fly/kite'"):
        override_rules(m, "p1", parse_rule_overrides(["fly/kite=peak"]))


def test_ablation_over_several_seeds_reports_mean_and_range():
    from core.tabletop.ablation import summarise_seeds

    runs = [{"seed": s, "per": per, "S": 0, "I": i, "D": d, "per_primitive": {"take cup": tc, "water plant": wp}}
            for s, per, i, d, tc, wp in ((1, 16.2, 90, 132, 0.3, 70.8), (2, 17.2, 107, 123, 0.3, 77.1), (3, 15.0, 80, 125, 1.0, 60.0))]
    out = summarise_seeds(runs)
    assert out["seeds"] == [1, 2, 3]
    assert out["per"] == {"mean": pytest.approx(16.13, abs=0.01), "min": 15.0, "max": 17.2}
    assert out["I"]["min"] == 80 and out["D"]["max"] == 132
    assert out["per_primitive"]["water plant"]["max"] == 77.1


def test_a_package_at_another_frame_rate_is_resampled_to_the_models(model, samples, tmp_path):
    """A 30 fps recording read by a 15 fps model: resampled to 15 fps, detections stamped in its own frames."""
    from core.retime import retime_package

    pkg, ann = samples[0]
    assert model.fps_ == pkg.meta.fps == 15.0
    fast = retime_package(pkg, 30.0)
    native = model.recognize(pkg, "cam1", seed=3)
    traces = list(model.run(fast, "cam1", seed=3))
    assert [t.frame for t in traces] == [min(2 * k, fast.meta.frame_count - 1) for k in range(pkg.meta.frame_count)]
    got = [e for t in traces for e in t.events]
    assert [(e.label, e.object, e.frame) for e in got if e.layer == "primitive"] == \
        [(e.label, e.object, 2 * e.frame) for e in native.events if e.layer == "primitive"]
    task = [e for e in got if e.layer == "task"]
    assert len(task) == 1 and task[0].end_frame == fast.meta.frame_count - 1
    # the rate is part of the saved model; training packages of mixed rates are brought to the most common one
    path = tmp_path / "m.json"
    model.save(path)
    assert load_model(path).fps_ == 15.0
    mixed = TabletopRecognizer.fit([(fast, retime_annotations(ann, 15.0, 30.0, pkg.meta.frame_count))] + samples[1:3], camera="cam2", seed=0,
                                   calibrate_detection=False, n_iter=3)
    assert mixed.fps_ == 15.0
