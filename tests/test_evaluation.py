"""Scoring rules of formats.md §4, checked on hand-made cases."""

from __future__ import annotations

import json

import pytest

from app.cli import main
from core.evaluation import evaluate_paths, format_report, match_primitives, score_actions, score_primitives, score_tasks
from core.formats import Annotations, Event, Label, Result, write_annotations, write_result


def _prim(i, label, obj, end, tol=None):
    return Label(id=f"g{i}", layer="primitive", label=label, object=obj, start_frame=max(0, end - 10), end_frame=end, tolerance_frames=tol)


def _det(label, obj, frame):
    return Event(layer="primitive", label=label, object=obj, frame=frame, score=0.5)


def test_primitive_window_rules():
    truth = [_prim(0, "take", "cup", 50), _prim(1, "pour", "cup", 100), _prim(2, "put", "cup", 150), _prim(3, "take", "tea", 200)]
    dets = [
        _det("take", "cup", 55),  # correct (within 8)
        _det("take", "cup", 57),  # extra inside the window -> insertion
        _det("put", "cup", 99),  # wrong label in pour's window -> substitution
        _det("take", "tea", 230),  # outside every window -> insertion; take tea is deleted
    ]  # put cup at 150: empty window -> deletion
    m = match_primitives(truth, dets)
    assert [l.id for l, _ in m.correct] == ["g0"]
    assert [l.id for l, _ in m.substitution] == ["g1"]
    assert sorted(l.id for l in m.deletion) == ["g2", "g3"]
    assert sorted(e.frame for e in m.insertion) == [57, 230]


def test_substitution_cannot_steal_a_correct_match():
    # the 'take cup' detection lies in both windows; it must make g1 correct rather than substitute g0
    truth = [_prim(0, "put", "tea", 100), _prim(1, "take", "cup", 108)]
    m = match_primitives(truth, [_det("take", "cup", 104)])
    assert [l.id for l, _ in m.correct] == ["g1"] and [l.id for l in m.deletion] == ["g0"]


def test_tolerance_from_label():
    truth = [_prim(0, "take", "cup", 50, tol=2)]
    assert len(match_primitives(truth, [_det("take", "cup", 53)]).deletion) == 1
    assert len(match_primitives(truth, [_det("take", "cup", 52)]).correct) == 1


def _ann(seq, labels):
    return Annotations(sequence=seq, labels=labels)


def test_score_primitives_per_camera_and_type():
    ann = _ann("s1", [_prim(0, "take", "cup", 50), _prim(1, "put", "cup", 150)])
    r1 = Result(sequence="s1", scenario="tabletop", camera="cam1", events=[_det("take", "cup", 50), _det("put", "cup", 151)])
    r2 = Result(sequence="s1", scenario="tabletop", camera="cam2", events=[_det("take", "cup", 50), _det("take", "cup", 300)])
    s = score_primitives([(r1, ann), (r2, ann)])
    assert s["overall"]["truth"] == 4 and s["overall"]["per"] == pytest.approx(50.0)  # 1 D + 1 I over 4
    assert s["per_camera"]["cam1"]["per"] == 0.0 and s["per_camera"]["cam2"]["per"] == 100.0
    assert s["per_primitive"]["take cup"]["insertion"] == 1 and s["per_primitive"]["put cup"]["deletion"] == 1
    assert s["per_type"]["deletion"]["count"] == 1 and s["per_type"]["insertion"]["rate"] == pytest.approx(25.0)


def test_score_tasks_rejection_counts_wrong():
    ann = _ann("s1", [Label(id="t", layer="task", label="prepare_tea", start_frame=0, end_frame=99)])
    ok = Result(sequence="s1", scenario="tabletop", camera="c", events=[Event(layer="task", label="prepare_tea", start_frame=0, end_frame=99, score=2.0)])
    rej = Result(sequence="s1", scenario="tabletop", camera="c", events=[Event(layer="task", label=None, start_frame=0, end_frame=99)])
    wrong = Result(sequence="s1", scenario="tabletop", camera="c", events=[Event(layer="task", label="water_plant", start_frame=0, end_frame=99, score=1.0)])
    t = score_tasks([(ok, ann), (rej, ann), (wrong, ann)])
    c = t["per_task"]["prepare_tea"]
    assert c["num"] == 3 and c["errors"] == 2 and c["rejected"] == 1 and c["er"] == pytest.approx(200 / 3)


def _act(i, label, s, e):
    return Label(id=f"a{i}", layer="action", label=label, start_frame=s, end_frame=e)


def _seg(label, s, e):
    return Event(layer="action", label=label, start_frame=s, end_frame=e, score=1.0)


def test_score_actions_table1_rules():
    ann = _ann("w", [_act(0, "screw1", 10, 30), _act(1, "transfer", 31, 40), _act(2, "screw2", 41, 60), _act(3, "clean", 70, 90), _act(4, "plug", 100, 120)])
    res = Result(sequence="w", scenario="workcell", events=[
        _seg("screw1", 12, 20), _seg("screw1", 22, 33),  # correct + duplicate
        _seg("clean", 45, 55),  # screw2 overlapped only by clean -> substitution (not an insertion)
        _seg("transfer", 70, 90),  # unscored label: clean becomes a deletion, not a substitution
        _seg("plug", 130, 140),  # overlaps no plug -> insertion; plug deleted
    ])
    s = score_actions([(res, ann, 10.0)])
    a = s["per_action"]
    assert a["screw1"]["correct"] == 1 and a["screw1"]["duplicate"] == 1
    assert a["screw1"]["delay_begin_mean_ms"] == pytest.approx(200.0) and a["screw1"]["delay_end_mean_ms"] == pytest.approx(-1000.0)
    assert a["screw2"]["substitution"] == 1 and a["clean"]["insertion"] == 0
    assert a["clean"]["deletion"] == 1
    assert a["plug"]["deletion"] == 1 and a["plug"]["insertion"] == 1 and a["plug"]["word_error_rate"] == pytest.approx(200.0)
    assert "transfer" not in a
    assert s["overall"]["total"] == 4 and s["overall"]["recognition_rate"] == pytest.approx(25.0)


def test_evaluate_cli_json_and_text(tmp_path, capsys):
    ann = _ann("s1", [_prim(0, "take", "cup", 50), Label(id="t", layer="task", label="water_plant", start_frame=0, end_frame=99)])
    write_annotations(tmp_path / "ann" / "s1.json", ann)
    res = Result(sequence="s1", scenario="tabletop", camera="cam2", events=[_det("take", "cup", 49), Event(layer="task", label="water_plant", start_frame=0, end_frame=99, score=1.0)])
    write_result(tmp_path / "res" / "s1.cam2.json", res)
    assert main(["evaluate", "--results", str(tmp_path / "res"), "--annotations", str(tmp_path / "ann"), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["primitives"]["overall"]["per"] == 0.0 and rep["tasks"]["per_task"]["water_plant"]["er"] == 0.0
    assert "take cup" in format_report(evaluate_paths([tmp_path / "res"], tmp_path / "ann"))
    assert main(["evaluate", "--results", str(tmp_path / "res"), "--annotations", str(tmp_path / "nowhere")]) == 2
    assert "no ground truth for sequence 's1'" in capsys.readouterr().err
