"""The data contract: round trips and the rejection of malformed input (formats.md)."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from core.formats import (
    Annotations,
    Event,
    FormatError,
    HandTable,
    Label,
    LimbTable,
    ObjectRow,
    ObjectTable,
    Result,
    SequenceMeta,
    extract_package_zip,
    load_package,
    open_package,
    read_annotations,
    read_result,
    write_annotations,
    write_package,
    write_result,
)

K = [[300.0, 0, 160.0], [0, 300.0, 120.0], [0, 0, 1]]


def _meta(**over) -> dict:
    d = {
        "format": "actrec.sequence/1",
        "id": "seq-1",
        "scenario": "tabletop",
        "fps": 15.0,
        "frame_count": 10,
        "cameras": [{"id": "cam1", "width": 320, "height": 240, "K": K, "tilt_deg": 20.5, "pan_deg": 0.0}],
        "objects": "objects.csv",
        "hand": "hand2d.csv",
    }
    d.update(over)
    return d


def _write(root: Path, meta: dict, objects: str | None = None, hand: str | None = None, limb: str | None = None) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    (root / "sequence.json").write_text(json.dumps(meta))
    (root / "objects.csv").write_text(objects if objects is not None else "frame,camera,object,type,x,y,w,h\n0,cam1,cup-1,cup,100,150,20,24\n1,cam1,cup-1,cup,100,150,20,24\n")
    (root / "hand2d.csv").write_text(hand if hand is not None else "frame,camera,x,y\n0,cam1,50,60\n1,cam1,,\n2,cam1,52.5,61\n")
    if limb is not None:
        (root / "limb3d.csv").write_text(limb)
    return root


def test_valid_package_loads(tmp_path):
    pkg = load_package(_write(tmp_path / "p", _meta()))
    assert pkg.id == "seq-1" and pkg.meta.camera("cam1").focal_px == 300.0
    assert len(pkg.objects) == 2
    xy = pkg.hand.for_camera("cam1")
    assert xy.shape == (10, 2) and np.isnan(xy[1]).all() and xy[2, 0] == 52.5


def test_round_trip_write_then_read(tmp_path):
    meta = SequenceMeta.model_validate(_meta(limb=None))
    rows = [ObjectRow(f, "cam1", "cup-1", "cup", 100 + f, 150.25, 20, 24) for f in range(0, 10, 2)]
    objects = ObjectTable.from_rows(rows)
    hand_xy = np.full((10, 2), np.nan)
    hand_xy[3:7] = np.arange(8, dtype=float).reshape(4, 2) + 0.125
    ann = Annotations(sequence="seq-1", labels=[Label(id="a", layer="primitive", label="take", object="cup", start_frame=2, end_frame=5)])
    write_package(tmp_path / "p", meta, objects=objects, hand=HandTable({"cam1": hand_xy}), annotations=ann)
    pkg = load_package(tmp_path / "p")
    assert pkg.meta == meta
    np.testing.assert_array_equal(pkg.objects.frame, objects.frame)
    np.testing.assert_allclose(pkg.objects.xywh, objects.xywh)
    np.testing.assert_allclose(pkg.hand.for_camera("cam1"), hand_xy, equal_nan=True)
    assert pkg.annotations == ann


def test_limb_round_trip(tmp_path):
    meta = SequenceMeta.model_validate(_meta(scenario="workcell", objects=None, hand=None, limb="limb3d.csv", sites={"screw1": [0.1, 0.4, 0.9]}))
    joints = np.random.default_rng(0).normal(size=(10, 3, 3))
    joints[4] = np.nan
    write_package(tmp_path / "w", meta, limb=LimbTable(joints))
    pkg = load_package(tmp_path / "w")
    np.testing.assert_allclose(pkg.limb.joints, np.round(joints, 6), equal_nan=True)
    np.testing.assert_allclose(pkg.limb.wrist, pkg.limb.joints[:, 1], equal_nan=True)


def _zip_dir(src: Path, dest: Path, wrap: str | None = None) -> Path:
    with zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zf:
        for f in sorted(src.rglob("*")):
            if f.is_file():
                arc = f.relative_to(src).as_posix()
                zf.write(f, f"{wrap}/{arc}" if wrap else arc)
    return dest


@pytest.mark.parametrize("wrap", [None, "top"])
def test_zip_package_opens(tmp_path, wrap):
    src = _write(tmp_path / "p", _meta())
    z = _zip_dir(src, tmp_path / "p.zip", wrap)
    pkg = open_package(z, tmp_path / "work")
    assert pkg.id == "seq-1" and len(pkg.objects) == 2


# --- malformed input: each case asserts the message names the file/field and the reason -------------

BAD_META = [
    ({"format": "actrec.sequence/2"}, "format", "actrec.sequence/1"),
    ({"id": "../evil"}, "id", "must match"),
    ({"scenario": "kitchen"}, "scenario", "tabletop"),
    ({"fps": 0}, "fps", "greater than 0"),
    ({"frame_count": -3}, "frame_count", "greater than 0"),
    ({"cameras": [{"id": "cam1", "width": 320, "height": 240, "K": [[1, 0], [0, 1]]}]}, "cameras[0].K", "3x3"),
    ({"cameras": [{"id": "cam1", "width": 320, "height": 240, "K": K}, {"id": "cam1", "width": 320, "height": 240, "K": K}]}, None, "duplicate camera id 'cam1'"),
    ({"cameras": [{"id": "cam1", "width": 320, "height": 240, "K": K, "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}]}, "cameras[0]", "R and t must be given together"),
    ({"cameras": [{"id": "cam1", "width": 320, "height": 240, "K": K, "R": [[2, 0, 0], [0, 1, 0], [0, 0, 1]], "t": [0, 0, 0]}]}, "cameras[0].R", "rotation matrix"),
    ({"cameras": [{"id": "cam1", "width": 0, "height": 240, "K": K}]}, "cameras[0].width", "greater than 0"),
    ({"cameras": [{"id": "cam1", "width": 320, "height": 240, "K": K, "video": "../../etc/passwd"}]}, "cameras[0].video", "inside the package"),
    ({"hand": "/abs/hand.csv"}, "hand", "relative"),
    ({"colour": "red"}, "colour", "Extra inputs are not permitted"),
    ({"scenario": "workcell", "sites": {"screw1": [0.1, 0.2]}}, "sites", "3 finite coordinates"),
]


@pytest.mark.parametrize("over,field,reason", BAD_META)
def test_bad_sequence_json(tmp_path, over, field, reason):
    root = _write(tmp_path / "p", _meta(**over))
    with pytest.raises(FormatError) as ei:
        load_package(root)
    msg = str(ei.value)
    assert "sequence.json" in msg and reason in msg
    if field:
        assert field in msg


def test_sequence_json_not_json(tmp_path):
    root = _write(tmp_path / "p", _meta())
    (root / "sequence.json").write_text("{not json")
    with pytest.raises(FormatError, match=r"sequence\.json: line 1 column 2: invalid JSON"):
        load_package(root)


def test_workcell_without_sites(tmp_path):
    root = _write(tmp_path / "p", _meta(scenario="workcell", objects=None, hand=None, limb="limb3d.csv"), limb="frame," + ",".join(f"{j}_{a}" for j in ("elbow", "wrist", "hand") for a in "xyz") + "\n")
    with pytest.raises(FormatError, match=r"sequence\.json: sites: a workcell sequence needs"):
        load_package(root)


BAD_CSV = [
    ("objects", "frame,camera,object,type,x,y\n", "objects.csv: header: expected columns frame,camera,object,type,x,y,w,h"),
    ("objects", "frame,camera,object,type,x,y,w,h\n0,cam9,cup-1,cup,1,2,3,4\n", "objects.csv: line 2, column camera: unknown camera 'cam9'"),
    ("objects", "frame,camera,object,type,x,y,w,h\n10,cam1,cup-1,cup,1,2,3,4\n", "objects.csv: line 2, column frame: frame 10 is outside the sequence (0..9)"),
    ("objects", "frame,camera,object,type,x,y,w,h\n0,cam1,cup-1,cup,1,2,3,4\n0,cam1,cup-1,cup,1,2,3,4\n", "objects.csv: line 3: duplicate object 'cup-1' in frame 0 of camera 'cam1' (first on line 2)"),
    ("objects", "frame,camera,object,type,x,y,w,h\n0,cam1,cup-1,cup,abc,2,3,4\n", "objects.csv: line 2, column x: 'abc' is not a number"),
    ("objects", "frame,camera,object,type,x,y,w,h\n0,cam1,cup-1,cup,1,2,-3,4\n", "objects.csv: line 2, columns w,h: object size must be positive"),
    ("objects", "frame,camera,object,type,x,y,w,h\n0,cam1,cup-1,cup,1,2,3,4\n1,cam1,cup-1,tea,1,2,3,4\n", "objects.csv: line 3, column type: object 'cup-1' was type 'cup', now 'tea'"),
    ("objects", "frame,camera,object,type,x,y,w,h\n0,cam1,cup-1,cup,1,2,3\n", "objects.csv: line 2: expected 8 fields, got 7"),
    ("objects", "frame,camera,object,type,x,y,w,h\n1.5,cam1,cup-1,cup,1,2,3,4\n", "objects.csv: line 2, column frame: '1.5' is not an integer frame"),
    ("objects", "frame,camera,object,type,x,y,w,h\n0,cam1,cup-1,cup,inf,2,3,4\n", "objects.csv: line 2, column x: 'inf' is not a finite number"),
    ("hand", "frame,camera,x,y\n0,cam1,5,\n", "hand2d.csv: line 2: x and y must both be given or both be empty"),
    ("hand", "frame,camera,x,y\n0,cam1,5,6\n0,cam1,5,6\n", "hand2d.csv: line 3: duplicate row for frame 0 of camera 'cam1'"),
    ("hand", "", "hand2d.csv: header: file is empty"),
]


@pytest.mark.parametrize("which,text,message", BAD_CSV)
def test_bad_csv(tmp_path, which, text, message):
    root = _write(tmp_path / "p", _meta(), **{which: text})
    with pytest.raises(FormatError) as ei:
        load_package(root)
    assert message in str(ei.value)


def test_missing_named_file(tmp_path):
    root = _write(tmp_path / "p", _meta())
    (root / "hand2d.csv").unlink()
    with pytest.raises(FormatError, match=r"hand2d\.csv: file not found"):
        load_package(root)


def test_missing_video(tmp_path):
    cams = [{"id": "cam1", "width": 320, "height": 240, "K": K, "video": "cam1.avi"}]
    root = _write(tmp_path / "p", _meta(cameras=cams))
    with pytest.raises(FormatError, match=r"video 'cam1.avi' of camera 'cam1' not found"):
        load_package(root)


def test_limb_duplicate_frame(tmp_path):
    header = "frame," + ",".join(f"{j}_{a}" for j in ("elbow", "wrist", "hand") for a in "xyz")
    limb = header + "\n3,1,2,3,4,5,6,7,8,9\n3,1,2,3,4,5,6,7,8,9\n"
    root = _write(tmp_path / "p", _meta(scenario="workcell", objects=None, hand=None, limb="limb3d.csv", sites={"plug": [0, 0, 1]}), limb=limb)
    with pytest.raises(FormatError, match=r"limb3d\.csv: line 3: duplicate row for frame 3"):
        load_package(root)


# --- zips ------------------------------------------------------------------------------------------


def _raw_zip(path: Path, members: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return path


def test_zip_escape_rejected_and_nothing_left(tmp_path):
    z = _raw_zip(tmp_path / "bad.zip", {"sequence.json": b"{}", "../evil.txt": b"x"})
    with pytest.raises(FormatError, match=r"\.\./evil\.txt: zip entry escapes the package folder"):
        extract_package_zip(z, tmp_path / "out")
    assert not (tmp_path / "out").exists() and not (tmp_path / "evil.txt").exists()


def test_zip_absolute_path_rejected(tmp_path):
    z = _raw_zip(tmp_path / "bad.zip", {"/etc/x": b"x", "sequence.json": b"{}"})
    with pytest.raises(FormatError, match="escapes the package folder"):
        extract_package_zip(z, tmp_path / "out")


def test_zip_bomb_rejected(tmp_path):
    z = _raw_zip(tmp_path / "bomb.zip", {"sequence.json": b"{}", "big.bin": b"\0" * (50 * 1024 * 1024)})
    with pytest.raises(FormatError, match="looks like a zip bomb"):
        extract_package_zip(z, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_zip_without_sequence_json(tmp_path):
    z = _raw_zip(tmp_path / "x.zip", {"a/readme.txt": b"x", "b/other.txt": b"y"})
    with pytest.raises(FormatError, match="no sequence.json at the top of the zip"):
        extract_package_zip(z, tmp_path / "out")


def test_not_a_zip(tmp_path):
    f = tmp_path / "x.zip"
    f.write_bytes(b"this is not a zip")
    with pytest.raises(FormatError, match="not a readable zip file"):
        extract_package_zip(f, tmp_path / "out")


def test_bad_package_in_zip_leaves_nothing(tmp_path):
    src = _write(tmp_path / "p", _meta(fps=-1))
    z = _zip_dir(src, tmp_path / "p.zip")
    with pytest.raises(FormatError, match="fps"):
        open_package(z, tmp_path / "work")
    assert list((tmp_path / "work").iterdir()) == []


# --- annotations and results -------------------------------------------------------------------------


def _ann(**over) -> dict:
    d = {"format": "actrec.annotations/1", "sequence": "seq-1", "revision": 3, "labels": [
        {"id": "a", "layer": "primitive", "label": "take", "object": "cup", "start_frame": 1, "end_frame": 4},
        {"id": "b", "layer": "task", "label": "prepare_tea", "start_frame": 0, "end_frame": 9},
    ]}
    d.update(over)
    return d


BAD_ANN = [
    ({"labels": [{"id": "a", "layer": "gesture", "label": "x", "start_frame": 0, "end_frame": 1}]}, "labels[0].layer", "primitive"),
    ({"labels": [{"id": "a", "layer": "task", "label": "x", "start_frame": 5, "end_frame": 1}]}, "labels[0]", "start_frame 5 is after end_frame 1"),
    ({"labels": [{"id": "a", "layer": "task", "label": "x", "start_frame": 0, "end_frame": 1}, {"id": "a", "layer": "task", "label": "y", "start_frame": 0, "end_frame": 1}]}, None, "duplicate label id 'a'"),
    ({"labels": [{"id": "a", "layer": "primitive", "label": "take", "start_frame": 0, "end_frame": 1}]}, "labels[0]", "needs the object type"),
    ({"labels": [{"id": "a", "layer": "task", "label": "x", "start_frame": 0, "end_frame": 12}]}, "labels[0].end_frame", "frame 12 is outside the sequence (0..9)"),
    ({"revision": -1}, "revision", "greater than or equal to 0"),
]


@pytest.mark.parametrize("over,field,reason", BAD_ANN)
def test_bad_annotations(tmp_path, over, field, reason):
    f = tmp_path / "seq-1.json"
    f.write_text(json.dumps(_ann(**over)))
    with pytest.raises(FormatError) as ei:
        read_annotations(f, frame_count=10)
    msg = str(ei.value)
    assert str(f) in msg and reason in msg
    if field:
        assert field in msg


def test_annotations_round_trip(tmp_path):
    ann = Annotations.model_validate(_ann())
    write_annotations(tmp_path / "a.json", ann)
    assert read_annotations(tmp_path / "a.json", 10) == ann
    assert ann.labels[0].tolerance == 8
    assert [p.name for p in tmp_path.iterdir()] == ["a.json"]  # no temp file left


def test_result_round_trip_and_rejections(tmp_path):
    res = Result(sequence="seq-1", scenario="tabletop", camera="cam1", events=[
        Event(layer="primitive", label="take", object="cup", frame=4, score=0.4),
        Event(layer="task", label=None, start_frame=0, end_frame=9),
        Event(layer="mode", label="safety", start_frame=2, end_frame=5),
    ])
    write_result(tmp_path / "r.json", res)
    assert read_result(tmp_path / "r.json") == res
    bad = res.model_dump()
    bad["events"] = [{"layer": "primitive", "label": "take"}]
    (tmp_path / "b.json").write_text(json.dumps(bad))
    with pytest.raises(FormatError, match=r"b\.json: events\[0\]: a primitive event needs frame"):
        read_result(tmp_path / "b.json")
    bad["events"] = [{"layer": "action", "label": None, "start_frame": 0, "end_frame": 2}]
    (tmp_path / "c.json").write_text(json.dumps(bad))
    with pytest.raises(FormatError, match="needs a label"):
        read_result(tmp_path / "c.json")
