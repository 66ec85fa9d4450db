"""WorkcellRecognizer end to end on the small simulated dataset (Hahn et al. Sec. 3-4)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from core.evaluation import score_actions
from core.formats import FormatError, load_package, read_annotations, write_package
from core.recognizer import WorkcellTrace, load_model
from core.workcell.recognizer import WorkcellParams, WorkcellRecognizer


def _samples(dataset):
    out, packages = dataset
    samples = []
    for p in packages:
        pkg = load_package(p)
        samples.append((pkg, read_annotations(out / "annotations" / f"{pkg.id}.json", pkg.meta.frame_count)))
    return samples


@pytest.fixture(scope="module")
def trained(workcell_small):
    samples = _samples(workcell_small)
    train = [s for s in samples if "-train-" in s[0].id]
    test = [s for s in samples if "-train-" not in s[0].id]
    model = WorkcellRecognizer.fit(train, N=300, M=60)
    return model, train, test


@pytest.fixture(scope="module")
def runs(trained):
    model, _, test = trained
    return {pkg.id: list(model.run(pkg)) for pkg, _ in test}


def test_learns_task_and_sites_from_labels(trained):
    model, train, _ = trained
    assert model.sites_ == list(train[0][0].meta.sites)
    actions = [s.action for s in model.states_]
    assert [a for a in actions if a != "transfer"] == ["screw1", "screw2", "clean", "plug"]
    assert all(len(r) >= 1 for r in model.references_)


def test_traces_carry_the_inner_state(trained, runs):
    model, _, test = trained
    traces = runs[test[0][0].id]
    assert len(traces) == test[0][0].meta.frame_count
    tr = traces[50]
    assert isinstance(tr, WorkcellTrace)
    assert set(tr.d_output) == {"unknown", "transfer", *model.sites_}
    assert sum(tr.d_output.values()) == pytest.approx(1.0)
    assert tr.window.shape == (model.params.W, 3)
    assert tr.particles.phase.shape == (300,) and tr.particles.weight.sum() == pytest.approx(1.0)
    assert sum(tr.state_likelihood.values()) == pytest.approx(1.0)
    assert set(tr.action_likelihood) == {"transfer", *model.sites_}
    assert tr.mode in ("regular", "safety")


def test_recognises_the_working_actions(trained, runs):
    _, _, test = trained
    from core.formats import Event, Result

    pairs = []
    for pkg, ann in test:
        events = [e for tr in runs[pkg.id] for e in tr.events]
        pairs.append((Result(sequence=pkg.id, scenario="workcell", events=events), ann, pkg.meta.fps))
    report = score_actions(pairs)["overall"]
    assert report["total"] >= 6
    assert report["recognition_rate"] >= 80.0  # percent
    assert report["word_error_rate"] <= 30.0
    assert abs(report["delay_begin_mean_ms"]) < 700


def test_disturbance_enters_and_leaves_safety_mode(workcell_small, trained, runs):
    out, _ = workcell_small
    manifest = json.loads((out / "manifest.json").read_text())
    disturbed = [s for s in manifest["sequences"] if s["disturbances"]]
    assert disturbed, "the small dataset is expected to hold a disturbance"
    for entry in disturbed:
        traces = runs[entry["id"]]
        modes = [tr.mode for tr in traces]
        episodes = [(e.start_frame, e.end_frame) for tr in traces for e in tr.events if e.layer == "mode"]
        for a, b in entry["disturbances"]:
            inside = [m for m in modes[a : b + 1]]
            assert "safety" in inside, f"{entry['id']}: no safety mode during disturbance {a}-{b}"
            hit = [ep for ep in episodes if ep[0] <= b and ep[1] >= a]
            assert hit and hit[0][0] - a <= 12  # entered within ~0.85 s (a reach: it leaves like a transfer)
            assert b <= hit[-1][1] <= b + 14  # kept until the disturbance ended, left within 1 s after
        assert modes[-1] == "regular"


@pytest.fixture(scope="module")
def teachers_model(tmp_path_factory):
    """A model trained on two simulated teacher sequences (as the experiment trains), N = 300."""
    from core.sim.workcell import simulate_sequence, write_sequence

    root = tmp_path_factory.mktemp("workcell_teachers")
    train = []
    for seed, person in ((11, "p1"), (12, "p2")):
        sim = simulate_sequence(seed, person, "train", 400, sequence_id=f"train-{person}", gaps=False)
        train.append((load_package(write_sequence(sim, root / sim.id, video=False)), sim.annotations))
    return WorkcellRecognizer.fit(train, N=300, M=60), root


@pytest.mark.parametrize("kind, person", [("face", "p4"), ("scratch", "p5")])
def test_disturbance_enters_within_half_a_second_and_returns_within_one(teachers_model, kind, person):
    """Hahn et al. Sec. 4: safety mode on a disturbance, regular mode "as soon as the working actions are continued".

    The targets: enter within 0.5 s of the disturbance's first frame, return
    within 1 s of its last (the worker turns back to the cycle there), no
    other safety episode.  (Not every disturbance meets them: a reach that
    first heads along the expected transfer is seen later, docs/results/workcell.md.)
    """
    from core.sim.workcell import simulate_sequence, write_sequence
    from core.workcell.experiment import live_episodes

    model, root = teachers_model
    sim = simulate_sequence(22, person, "test", 260, sequence_id=f"disturbed-{kind}", disturbances=[kind], gaps=False)
    pkg = load_package(write_sequence(sim, root / sim.id, video=False))
    episodes = live_episodes([tr.mode for tr in model.run(pkg)])
    ((a, b),) = sim.disturbances
    hit = [(s, e) for s, e in episodes if s <= b and e >= a]
    assert len(hit) == 1 and len(episodes) == 1, f"episodes {episodes} for the disturbance {a}-{b}"
    start, end = hit[0]
    fps = pkg.meta.fps
    assert 0 <= (start - a) / fps <= 0.5
    assert end >= b and (end - b) / fps <= 1.0  # safety until the disturbance ends, regular within 1 s after


def test_model_round_trip_gives_identical_results(trained, tmp_path):
    model, _, test = trained
    path = tmp_path / "m.json"
    model.save(path)
    again = load_model(path)
    assert isinstance(again, WorkcellRecognizer)
    pkg = test[1][0]
    a = model.recognize(pkg)
    b = again.recognize(pkg)
    assert a.model_dump() == b.model_dump()
    assert json.loads(path.read_text())["model"]["version"] == "actrec.workcell/2"


def test_bad_input(trained, tmp_path):
    model, train, test = trained
    pkg, ann = train[0]
    # a run-time package without one of the model's sites
    meta = pkg.meta.model_copy(deep=True)
    meta.sites = {k: v for k, v in meta.sites.items() if k != "plug"}
    root = write_package(tmp_path / "nosite", meta, limb=pkg.limb)
    with pytest.raises(FormatError, match="plug"):
        model.recognize(load_package(root))
    # a site of the training package that no label uses
    meta2 = pkg.meta.model_copy(deep=True)
    meta2.sites = dict(meta2.sites, drill=[0.0, 0.0, 1.0])
    root2 = write_package(tmp_path / "extrasite", meta2, limb=pkg.limb)
    with pytest.raises(ValueError, match="drill"):
        WorkcellRecognizer.fit([(load_package(root2), ann)])
    # a label that names no site
    bad = ann.model_copy(deep=True)
    bad.labels[1].label = "weld"
    with pytest.raises(ValueError, match="weld"):
        WorkcellRecognizer.fit([(pkg, bad)])
    with pytest.raises(ValueError, match="unknown workcell parameter"):
        WorkcellRecognizer.fit(train, bogus=1)
    with pytest.raises(ValueError, match="window size"):
        WorkcellParams(W=2)
    with pytest.raises(ValueError, match="at least one"):
        WorkcellRecognizer.fit([])


def test_tracking_lost_longer_than_the_window_is_safety(trained, tmp_path):
    model, _, test = trained
    pkg = test[1][0]
    joints = pkg.limb.joints.copy()
    joints[120:150] = np.nan  # 30 frames, far longer than W
    from core.formats import LimbTable

    root = write_package(tmp_path / "lost", pkg.meta, limb=LimbTable(joints))
    traces = list(model.run(load_package(root)))
    W = model.params.W
    assert all(tr.mode == "safety" for tr in traces[120 + W + 2 : 150])
    assert all(tr.d_output == {} for tr in traces[121 + W : 150])
    episodes = [(e.start_frame, e.end_frame) for tr in traces for e in tr.events if e.layer == "mode"]
    assert any(s <= 120 + W + 1 and e >= 149 for s, e in episodes)
    assert traces[-1].mode == "regular"


def test_experiment_quick_writes_report(workcell_small, tmp_path):
    from core.workcell.experiment import run_experiment

    out, _ = workcell_small
    report = run_experiment(tmp_path, seed=2, data=out, quick=True)
    text = (tmp_path / "workcell.md").read_text()
    assert "Table 1" in text and "paper" in text and "safety mode" in text
    assert (tmp_path / "workcell_fig4.png").stat().st_size > 10_000
    assert report["table"]["overall"]["total"] >= 6
    assert report["disturbances"]["disturbances"], "the small dataset holds a disturbance"
