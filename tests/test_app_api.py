"""API tests of the web app (FastAPI TestClient and a real uvicorn server): every route, bad uploads, concurrency."""

from __future__ import annotations

import io
import json
import shutil
import subprocess
import threading
import zipfile
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient

from _app_packages import H, K, W, RunningServer, meta_json, tabletop_package, write_video, zip_dir
from app.server import create_app, is_loopback, serve


@pytest.fixture()
def data_dir(tmp_path):
    return tmp_path / "data"


@pytest.fixture()
def client(data_dir):
    app = create_app(data_dir, viewer_port=0)
    with TestClient(app) as c:
        yield c


@pytest.fixture(scope="module")
def pkg_dir(tmp_path_factory):
    return tabletop_package(tmp_path_factory.mktemp("pkg") / "tt-1")


@pytest.fixture(scope="module")
def pkg_zip(pkg_dir):
    return zip_dir(pkg_dir, prefix="tt-1/")


def upload(client, data: bytes, name: str = "pkg.zip", **params):
    q = {"filename": name, **params}
    return client.post("/api/sequences", params=q, content=data, headers={"content-type": "application/zip"})


def nothing_stored(client, data_dir: Path) -> bool:
    return client.get("/api/sequences").json() == [] and list((data_dir / "tmp").iterdir()) == [] and list((data_dir / "sequences").iterdir()) == []


# ---------------------------------------------------------------------------- sequences


def test_upload_zip_lists_frames_meta_and_delete(client, pkg_zip, data_dir):
    r = upload(client, pkg_zip)
    assert r.status_code == 201, r.text
    body = r.json()
    assert body["sequence"]["id"] == "tt-1" and body["sequence"]["frame_count"] == 30
    assert "2 labels imported" in body["annotations"]
    assert [s["id"] for s in client.get("/api/sequences").json()] == ["tt-1"]
    assert client.get("/api/sequences/tt-1").json()["labels"] == 2
    assert client.get("/api/sequences/tt-1/meta").json()["cameras"][0]["K"] == K
    # frame-exact: frame f has its bright column at x = f
    import cv2
    import numpy as np

    for f in (0, 7, 29):
        r = client.get(f"/api/sequences/tt-1/frames/cam2/{f}.jpg")
        assert r.status_code == 200 and r.headers["content-type"] == "image/jpeg"
        img = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_GRAYSCALE)
        assert img.shape == (H, W) and int(np.argmax(img[40])) == f
    assert client.get("/api/sequences/tt-1/frames/cam2/30.jpg").status_code == 404
    assert "no camera" in client.get("/api/sequences/tt-1/frames/camX/0.jpg").json()["detail"]
    obs = client.get("/api/sequences/tt-1/observations").json()
    assert len(obs["hand"]["cam1"]) == 30
    assert upload(client, pkg_zip).status_code == 409
    assert upload(client, pkg_zip, replace="true").status_code == 201
    assert client.delete("/api/sequences/tt-1").status_code == 204
    assert client.get("/api/sequences/tt-1").status_code == 404
    assert (data_dir / "annotations" / "tt-1.json").is_file()  # ground truth outlives the package


def _member_zip(pkg_dir: Path, change: dict | None = None, skip: set | None = None, prefix: str = "") -> bytes:
    return zip_dir(pkg_dir, prefix=prefix, extra=change, skip=(skip or set()) | set(change or {}))


def _meta_with(pkg_dir: Path, **fields) -> bytes:
    m = meta_json(pkg_dir)
    m.update(fields)
    return json.dumps(m).encode()


def _bomb() -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("sequence.json", "{}")
        zf.writestr("cam1.avi", b"\0" * (4 * 1024 * 1024))
    return buf.getvalue()


def _symlink_zip() -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        info = zipfile.ZipInfo("sequence.json")
        info.external_attr = (0o120777 << 16)
        zf.writestr(info, "/etc/passwd")
    return buf.getvalue()


def _bad_cases(pkg_dir: Path, tmp: Path) -> list[tuple[str, bytes, int, str]]:
    video = (pkg_dir / "cam1.avi").read_bytes()
    other = write_video(tmp / "wide.avi", 30, size=(80, 48)).read_bytes()
    short = write_video(tmp / "short.avi", 20).read_bytes()
    ann = json.loads((pkg_dir / "annotations.json").read_text())
    ann_out = dict(ann, labels=[dict(ann["labels"][0], end_frame=99)])
    ann_other = dict(ann, sequence="someone-else")
    meta = meta_json(pkg_dir)
    workcell = dict(meta, scenario="workcell")
    workcell.pop("hand")
    return [
        ("not a zip", b"this is not a zip file at all", 422, "not a readable zip"),
        ("entry escapes with ..", zip_dir(pkg_dir, extra={"../evil.txt": b"x"}), 422, "escapes the package folder"),
        ("absolute entry", zip_dir(pkg_dir, extra={"/etc/evil": b"x"}), 422, "escapes the package folder"),
        ("zip bomb", _bomb(), 422, "zip bomb"),
        ("symlink entry", _symlink_zip(), 422, "symbolic link"),
        ("no sequence.json", zip_dir(pkg_dir, skip={"sequence.json"}), 422, "no sequence.json"),
        ("bad JSON", _member_zip(pkg_dir, {"sequence.json": b'{"format": "actrec.sequence/1", '}), 422, "invalid JSON"),
        ("missing field", _member_zip(pkg_dir, {"sequence.json": json.dumps({k: v for k, v in meta.items() if k != "fps"}).encode()}), 422, "fps"),
        ("bad sequence id", _member_zip(pkg_dir, {"sequence.json": _meta_with(pkg_dir, id="../x")}), 422, "must match"),
        ("missing camera video", zip_dir(pkg_dir, skip={"cam2.avi"}), 422, "video 'cam2.avi' of camera 'cam2' not found"),
        ("corrupt video", _member_zip(pkg_dir, {"cam1.avi": b"\x00garbage" * 500}), 422, "corrupt or not a video"),
        ("truncated video", _member_zip(pkg_dir, {"cam1.avi": video[: len(video) // 2]}), 422, "truncated or corrupt"),
        ("wrong frame count", _member_zip(pkg_dir, {"cam1.avi": short}), 422, "holds 20 frames, sequence.json says frame_count 30"),
        ("wrong resolution", _member_zip(pkg_dir, {"cam2.avi": other}), 422, "frames are 80x48, sequence.json says 64x48"),
        ("label outside the sequence", _member_zip(pkg_dir, {"annotations.json": json.dumps(ann_out).encode()}), 422, "outside the sequence"),
        ("annotations of another sequence", _member_zip(pkg_dir, {"annotations.json": json.dumps(ann_other).encode()}), 422, "names sequence 'someone-else'"),
        ("bad CSV header", _member_zip(pkg_dir, {"hand2d.csv": b"frame,cam,x,y\n0,cam1,1,2\n"}), 422, "expected columns frame,camera,x,y"),
        ("CSV unknown camera", _member_zip(pkg_dir, {"hand2d.csv": b"frame,camera,x,y\n0,cam9,1,2\n"}), 422, "unknown camera 'cam9'"),
        ("workcell without sites", _member_zip(pkg_dir, {"sequence.json": json.dumps(workcell).encode()}, skip={"annotations.json", "hand2d.csv"}), 422, "needs the 3D sites"),
        ("empty body", b"", 422, "upload is empty"),
    ]


def test_bad_upload_corpus(client, pkg_dir, data_dir, tmp_path):
    cases = _bad_cases(pkg_dir, tmp_path)
    assert len(cases) >= 15
    for name, data, status, message in cases:
        r = upload(client, data, name=f"{name}.zip")
        assert r.status_code == status, f"{name}: {r.status_code} {r.text}"
        assert message in r.json()["detail"], f"{name}: {r.json()['detail']!r}"
        assert nothing_stored(client, data_dir), f"{name}: something was left behind"
        assert str(data_dir) not in r.json()["detail"], f"{name}: the message shows a server path"


def test_upload_limits_and_wrong_content_type(data_dir, pkg_zip):
    app = create_app(data_dir, viewer_port=0, max_upload_bytes=1000)
    with TestClient(app) as c:
        r = upload(c, pkg_zip)
        assert r.status_code == 413 and "limit of 1000 bytes" in r.json()["detail"]
        r = c.post("/api/sequences", files={"f": ("a.zip", b"x")})
        assert r.status_code == 415 and "from-videos" in r.json()["detail"]
        assert nothing_stored(c, data_dir)


def _calibration(ids=("cam1", "cam2"), **extra) -> str:
    cams = [{"id": c, "fx": 60, "fy": 60, "cx": 32, "cy": 24, "pan_deg": 5, "tilt_deg": 20} for c in ids]
    return json.dumps({"id": "vid-1", "scenario": "tabletop", "fps": 15, "cameras": cams, **extra})


def test_upload_videos_with_calibration_form(client, pkg_dir, tmp_path, data_dir):
    v1 = (pkg_dir / "cam1.avi").read_bytes()
    v2 = (pkg_dir / "cam2.avi").read_bytes()
    short = write_video(tmp_path / "short.avi", 20).read_bytes()
    bad_forms = [
        ({"sequence": "{not json"}, {"video:cam1": ("a.avi", v1)}, "not valid JSON"),
        ({"sequence": _calibration()}, {"video:cam1": ("a.avi", v1)}, "camera 'cam2' has no video"),
        ({"sequence": _calibration()}, {"video:cam1": ("a.avi", v1), "video:cam2": ("b.avi", b"garbage" * 100)}, "corrupt or not a video"),
        ({"sequence": _calibration()}, {"video:cam1": ("a.avi", v1), "video:cam2": ("b.avi", short)}, "differ in length"),
        ({"sequence": _calibration()}, {"video:cam1": ("a.avi", v1), "video:cam2": ("b.txt", v2)}, "unsupported file type"),
        ({"sequence": json.dumps({"id": "v", "scenario": "tabletop", "fps": 15, "cameras": [{"id": "cam1"}]})}, {"video:cam1": ("a.avi", v1)}, "give K or all of fx, fy, cx, cy"),
        ({"sequence": _calibration(ids=("cam1",))}, {"video:cam1": ("a.avi", v1), "video:camZ": ("z.avi", v1)}, "belongs to no camera"),
        ({"sequence": _calibration(ids=("cam1",), fps=-3)}, {"video:cam1": ("a.avi", v1)}, "fps"),
    ]
    for fields, files, message in bad_forms:
        r = client.post("/api/sequences/from-videos", data=fields, files=files)
        assert r.status_code == 422, r.text
        assert message in r.json()["detail"], r.json()["detail"]
        assert nothing_stored(client, data_dir)
    ann = json.dumps({"format": "actrec.annotations/1", "sequence": "vid-1", "labels": [{"id": "a", "layer": "task", "label": "prepare_tea", "start_frame": 0, "end_frame": 29}]})
    r = client.post("/api/sequences/from-videos", data={"sequence": _calibration()}, files={"video:cam1": ("a.avi", v1), "video:cam2": ("b.avi", v2), "annotations": ("annotations.json", ann.encode())})
    assert r.status_code == 201, r.text
    assert r.json()["sequence"]["frame_count"] == 30 and "1 labels imported" in r.json()["annotations"]
    meta = client.get("/api/sequences/vid-1/meta").json()
    assert meta["cameras"][1]["K"] == [[60.0, 0.0, 32.0], [0.0, 60.0, 24.0], [0.0, 0.0, 1.0]]
    assert (meta["cameras"][0]["width"], meta["cameras"][0]["height"], meta["cameras"][0]["pan_deg"]) == (W, H, 5.0)
    assert client.get("/api/sequences/vid-1/frames/cam1/3.jpg").status_code == 200


# ---------------------------------------------------------------------------- annotations


def test_annotation_writes_revisions_and_validation(client, pkg_zip):
    assert upload(client, pkg_zip).status_code == 201
    base = "/api/sequences/tt-1"
    ann = client.get(f"{base}/annotations").json()
    assert ann["revision"] == 0 and len(ann["labels"]) == 2
    r = client.post(f"{base}/labels", json={"revision": 0, "label": {"layer": "primitive", "label": "put", "object": "cup", "start_frame": 12, "end_frame": 20}})
    assert r.status_code == 201
    new_id = r.json()["label"]["id"]
    assert r.json()["annotations"]["revision"] == 1
    stale = client.post(f"{base}/labels", json={"revision": 0, "label": {"layer": "task", "label": "x", "start_frame": 0, "end_frame": 1}})
    assert stale.status_code == 409 and "you read revision 0, it is now 1" in stale.json()["detail"]
    assert stale.json()["current"]["revision"] == 1 and len(stale.json()["current"]["labels"]) == 3
    r = client.patch(f"{base}/labels/{new_id}", json={"revision": 1, "end_frame": 22})
    assert r.status_code == 200 and r.json()["label"]["end_frame"] == 22 and r.json()["label"]["object"] == "cup"
    assert client.patch(f"{base}/labels/nope", json={"revision": 2, "end_frame": 3}).status_code == 404
    r = client.delete(f"{base}/labels/{new_id}", params={"revision": 2})
    assert r.status_code == 200 and r.json()["revision"] == 3 and len(r.json()["labels"]) == 2
    for label, message in (
        ({"layer": "task", "label": "x", "start_frame": 5, "end_frame": 2}, "is after end_frame"),
        ({"layer": "task", "label": "x", "start_frame": 5, "end_frame": 30}, "outside the sequence (0..29)"),
        ({"layer": "action", "label": "screw1", "start_frame": 0, "end_frame": 2}, "does not belong to a tabletop sequence"),
        ({"layer": "primitive", "label": "take", "start_frame": 0, "end_frame": 2}, "needs the object type"),
    ):
        r = client.put(f"{base}/annotations", json={"revision": 3, "labels": [dict(label, id="z")]})
        assert r.status_code == 422 and message in r.json()["detail"], r.text
    r = client.put(f"{base}/annotations", json={"revision": 3, "labels": []})
    assert r.status_code == 200 and r.json()["revision"] == 4
    hist = client.get(f"{base}/annotations/history").json()
    assert [h["revision"] for h in hist] == [0, 1, 2, 3]
    assert len(client.get(f"{base}/annotations", params={"revision": 1}).json()["labels"]) == 3
    assert client.get(f"{base}/annotations", params={"revision": 17}).status_code == 404
    assert client.get("/api/sequences/nope/annotations").status_code == 404


def test_csv_and_eaf_round_trip(client, pkg_zip):
    assert upload(client, pkg_zip).status_code == 201
    base = "/api/sequences/tt-1"
    labels = [
        {"id": "a1", "layer": "primitive", "label": "take", "object": "cup", "start_frame": 3, "end_frame": 10, "tolerance_frames": 5},
        {"id": "a2", "layer": "primitive", "label": "put", "object": "cup", "start_frame": 11, "end_frame": 11},
        {"id": "t1", "layer": "task", "label": "prepare_tea", "start_frame": 0, "end_frame": 29},
    ]
    assert client.put(f"{base}/annotations", json={"revision": 0, "labels": labels}).status_code == 200
    csv_text = client.get(f"{base}/annotations.csv").text
    assert csv_text.splitlines()[0] == "id,layer,label,object,start_frame,end_frame,tolerance_frames"
    eaf = client.get(f"{base}/annotations.eaf").text
    assert 'TIER_ID="primitive"' in eaf and 'TIME_UNITS="milliseconds"' in eaf and "take(cup)" in eaf
    assert 'TIME_VALUE="200"' in eaf and 'TIME_VALUE="733"' in eaf  # frame 3 at 15 fps; end of frame 10
    assert client.put(f"{base}/annotations", json={"revision": 1, "labels": []}).status_code == 200
    r = client.post(f"{base}/annotations/import", params={"format": "eaf", "revision": 2}, content=eaf.encode())
    assert r.status_code == 200, r.text
    got = {l["id"]: (l["layer"], l["label"], l.get("object"), l["start_frame"], l["end_frame"]) for l in r.json()["labels"]}
    assert got == {l["id"]: (l["layer"], l["label"], l.get("object"), l["start_frame"], l["end_frame"]) for l in labels}
    r = client.post(f"{base}/annotations/import", params={"format": "csv", "revision": 3}, content=csv_text.encode())
    assert r.status_code == 200
    assert {l["id"]: l.get("tolerance_frames") for l in r.json()["labels"]} == {"a1": 5, "a2": None, "t1": None}
    for fmt, text, message in (
        ("csv", "id,layer,label\n", "header must name at least"),
        ("csv", "layer,label,start_frame,end_frame\ntask,x,zero,3\n", "line 2, column start_frame: 'zero' is not an integer"),
        ("csv", "layer,label,start_frame,end_frame\ntask,x,0,300\n", "outside the sequence"),
        ("eaf", "<ANNOTATION_DOCUMENT><TIER", "not well-formed XML"),
        ("eaf", "<html/>", "expected <ANNOTATION_DOCUMENT>"),
        ("eaf", '<!DOCTYPE x [<!ENTITY a "b">]><ANNOTATION_DOCUMENT/>', "document type declarations"),
        ("eaf", "<ANNOTATION_DOCUMENT><TIER TIER_ID='words'/></ANNOTATION_DOCUMENT>", "no tier named primitive, task or action"),
    ):
        r = client.post(f"{base}/annotations/import", params={"format": fmt, "revision": 4}, content=text.encode())
        assert r.status_code == 422 and message in r.json()["detail"], r.text
    assert client.post(f"{base}/annotations/import", params={"format": "csv", "revision": 0}, content=csv_text.encode()).status_code == 409


def test_concurrent_label_writes_land_or_conflict(data_dir, pkg_zip):
    """Several clients add labels at once: each write lands or gets 409; no accepted write is lost."""
    app = create_app(data_dir, viewer_port=0)
    with RunningServer(app) as srv:
        with httpx.Client(base_url=srv.url) as c:
            assert upload(c, pkg_zip).status_code == 201
        landed: list[str] = []
        conflicts = [0]
        errors: list[str] = []
        lock = threading.Lock()

        def writer(k: int) -> None:
            with httpx.Client(base_url=srv.url, timeout=30) as c:
                for i in range(6):
                    lab_id = f"w{k}-{i}"
                    for _attempt in range(50):
                        rev = c.get("/api/sequences/tt-1/annotations").json()["revision"]
                        r = c.post("/api/sequences/tt-1/labels", json={"revision": rev, "label": {"id": lab_id, "layer": "task", "label": f"t{k}", "start_frame": i, "end_frame": i + 1}})
                        if r.status_code == 201:
                            with lock:
                                landed.append(lab_id)
                            break
                        if r.status_code == 409:
                            with lock:
                                conflicts[0] += 1
                            continue
                        errors.append(f"{r.status_code} {r.text}")
                        return

        threads = [threading.Thread(target=writer, args=(k,)) for k in range(6)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        with httpx.Client(base_url=srv.url) as c:
            final = c.get("/api/sequences/tt-1/annotations").json()
    assert errors == []
    assert len(landed) == 36
    ids = {l["id"] for l in final["labels"]}
    assert set(landed) <= ids and len(ids) == 36 + 2
    assert final["revision"] == 36  # one revision per accepted write, none lost or doubled
    assert conflicts[0] > 0  # the writers did collide


# ---------------------------------------------------------------------------- security


def test_token_and_origin_guard(data_dir, pkg_zip):
    app = create_app(data_dir, token="s3cret", viewer_port=0)
    with TestClient(app) as c:
        assert c.get("/api/health").json()["token_required"] is True
        r = upload(c, pkg_zip)
        assert r.status_code == 401 and "access token" in r.json()["detail"]
        assert c.get("/api/sequences").status_code == 200
        r = c.post("/api/sequences", params={"filename": "p.zip"}, content=pkg_zip, headers={"content-type": "application/zip", "X-Actrec-Token": "wrong"})
        assert r.status_code == 401
        r = c.post("/api/sequences", params={"filename": "p.zip"}, content=pkg_zip, headers={"content-type": "application/zip", "X-Actrec-Token": "s3cret"})
        assert r.status_code == 201
        c.cookies.set("actrec_token", "s3cret")
        assert c.put("/api/sequences/tt-1/annotations", json={"revision": 0, "labels": []}).status_code == 200
        r = c.put("/api/sequences/tt-1/annotations", json={"revision": 1, "labels": []}, headers={"origin": "http://evil.example"})
        assert r.status_code == 403 and "cross-site" in r.json()["detail"]


def test_non_loopback_host_needs_token(monkeypatch, tmp_path):
    monkeypatch.delenv("ACTREC_TOKEN", raising=False)
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost") and not is_loopback("0.0.0.0")
    with pytest.raises(SystemExit, match="give --token"):
        serve(host="0.0.0.0", port=1, data_dir=tmp_path)


def test_pages_docs_and_vocabulary(client):
    assert "actrec" in client.get("/").text
    assert "label.js" in client.get("/label/any").text
    assert "evaluation.js" in client.get("/evaluation").text
    assert client.get("/static/label.js").status_code == 200
    assert client.get("/docs").status_code == 200
    paths = client.get("/openapi.json").json()["paths"]
    assert "/api/sequences/{sequence_id}/annotations" in paths and "/api/runs" in paths
    v = client.get("/api/vocabulary/workcell").json()
    assert v["source"].startswith("paper vocabulary") and {"label": "screw1"} in v["layers"]["action"]
    assert client.get("/api/vocabulary/kitchen").status_code == 404
    assert client.get("/api/viewer").json() == {"url": None, "available": False}


# ---------------------------------------------------------------------------- models, runs, evaluation


def _import_dataset(client, dataset: Path) -> list[str]:
    ids = []
    for pkg in sorted(p for p in dataset.iterdir() if (p / "sequence.json").is_file()):
        extra = {}
        ann = dataset / "annotations" / f"{pkg.name}.json"
        if ann.is_file():
            extra["annotations.json"] = ann.read_bytes()
        r = upload(client, zip_dir(pkg, extra=extra, skip={"annotations.json"}))
        assert r.status_code == 201, r.text
        ids.append(r.json()["sequence"]["id"])
    return ids


def _wait(client, job_id: str, timeout: float = 60.0) -> dict:
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = client.get(f"/api/jobs/{job_id}").json()
        if job["status"] in ("done", "failed", "cancelled"):
            return job
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} did not finish")


def test_models_runs_rrd_and_evaluation_tabletop(client, tabletop_small, tmp_path):
    dataset, _ = tabletop_small
    ids = _import_dataset(client, dataset)
    r = client.post("/api/models/train", json={"name": "tt", "scenario": "tabletop", "camera": "cam2"})
    assert r.status_code == 202, r.text
    job = _wait(client, r.json()["id"])
    assert job["status"] == "done", job
    info = client.get("/api/models/tt").json()
    assert info["scenario"] == "tabletop" and "N" in info["default_params"] and info["vocabulary"]["primitive"]
    assert client.get("/api/vocabulary/tabletop").json()["source"] == "model tt"
    # the model file round-trips through upload
    model_bytes = client.get("/api/models/tt/file").content
    assert client.post("/api/models", params={"name": "tt-copy"}, content=model_bytes).status_code == 201
    bad = client.post("/api/models", params={"name": "bad"}, content=b'{"format": "nope"}')
    assert bad.status_code == 422 and "actrec.model/1" in bad.json()["detail"]
    assert client.post("/api/models", params={"name": "tt"}, content=model_bytes).status_code == 409
    assert {m["name"] for m in client.get("/api/models").json()} == {"tt", "tt-copy"}
    assert client.delete("/api/models/tt-copy").status_code == 204

    seq = ids[0]
    for body, message in (
        ({"sequence": seq, "model": "nope"}, "no model"),
        ({"sequence": seq, "model": "tt", "camera": "cam9"}, "no camera 'cam9'"),
        ({"sequence": seq, "model": "tt", "camera": "cam1", "params": {"bogus": 1}}, "unknown parameter"),
        ({"sequence": seq, "model": "tt", "camera": "cam1", "params": {"N": "many"}}, "not a int"),
    ):
        r = client.post("/api/runs", json=body)
        assert r.status_code in (404, 422) and message in r.json()["detail"], r.text
    r = client.post("/api/runs", json={"sequence": seq, "model": "tt", "camera": "cam2", "params": {"N": 300, "scaling": False}})
    assert r.status_code == 202, r.text
    run = r.json()
    assert run["grpc_url"].startswith("rerun+http://127.0.0.1:") and run["params"] == {"N": 300, "scaling": False}
    with client.stream("GET", f"/api/runs/{run['id']}/events") as stream:
        text = "".join(stream.iter_text())
    assert "event: progress" in text and "event: end" in text and '"status": "done"' in text
    rec = client.get(f"/api/runs/{run['id']}").json()
    assert rec["status"] == "done" and rec["seconds"] > 0
    result = client.get(f"/api/runs/{run['id']}/result").json()
    assert result["sequence"] == seq and result["camera"] == "cam2"
    assert any(e["layer"] == "task" for e in result["events"])
    rrd = client.get(f"/api/runs/{run['id']}/recording.rrd")
    assert rrd.status_code == 200 and len(rrd.content) > 1000
    (tmp_path / "run.rrd").write_bytes(rrd.content)
    verify = subprocess.run(["rerun", "rrd", "verify", str(tmp_path / "run.rrd")], capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr
    from _app_packages import recording_tree

    tree = recording_tree(tmp_path / "run.rrd")  # entity paths read like a tree; every series is named
    for path, kinds in (("/cameras/cam2/hand", "Points2D"), ("/cameras/cam2/objects", "Boxes2D"), ("/cameras/cam2/vicinity", "Ellipses2D"), ("/lanes/primitive/truth", "StateConfiguration"), ("/lanes/primitive/recognised", "StateChange"), ("/events", "TextLog")):
        assert kinds in tree.get(path, set()), (path, sorted(tree))
    assert all("SeriesLines" in kinds for p, kinds in tree.items() if "Scalars" in kinds), "a series without names"
    assert any(p.startswith("/likelihood/pend/") for p in tree) and any(p.startswith("/particles/") for p in tree)
    assert not any(p.startswith("/cameras/cam1/") and p != "/cameras/cam1/image" for p in tree)  # overlays only on the recognised camera
    assert [x["id"] for x in client.get("/api/runs", params={"sequence": seq}).json()] == [run["id"]]

    # a second run on another camera, then the evaluation of both
    r2 = client.post("/api/runs", json={"sequence": ids[1], "model": "tt", "camera": "cam1"}).json()
    assert _wait(client, r2["id"])["status"] == "done"
    doc = client.post("/api/evaluation", json={}).json()
    assert {x["id"] for x in doc["runs"]} == {run["id"], r2["id"]}
    tables = {t["id"]: t for t in doc["tables"]}
    assert {"primitives", "primitives_per_camera", "primitives_per_type", "tasks"} <= set(tables)
    assert "paper PER %" in tables["primitives"]["columns"]
    overall = [row for row in tables["primitives"]["rows"] if row[0] == "overall"][0]
    assert overall[-2:] == [21.0, 27.8]  # Li et al.'s weighted means beside ours
    assert set(x[0] for x in tables["primitives_per_camera"]["rows"]) == {"cam1", "cam2"}
    csv_text = client.get("/api/evaluation.csv", params={"runs": run["id"]}).text
    assert "# Primitives (Li et al. Table II)" in csv_text and "paper ER %" in csv_text
    js = json.loads(client.get("/api/evaluation.json", params={"runs": run["id"]}).text)
    assert js["report"]["primitives"]["results"] == 1
    assert client.post("/api/evaluation", json={"runs": ["run-nope"]}).status_code == 404
    assert client.delete(f"/api/runs/{r2['id']}").status_code == 204
    assert client.get(f"/api/runs/{r2['id']}").status_code == 404


def test_workcell_run_cancel_and_rrd(client, workcell_small, tmp_path):
    dataset, _ = workcell_small
    ids = _import_dataset(client, dataset)
    job = _wait(client, client.post("/api/models/train", json={"name": "wc", "scenario": "workcell", "sequences": [i for i in ids if "train" in i] or ids[:1]}).json()["id"])
    assert job["status"] == "done", job
    test_seq = [i for i in ids if "test" in i][0]
    run = client.post("/api/runs", json={"sequence": test_seq, "model": "wc"}).json()
    assert run["camera"] is None
    assert _wait(client, run["id"])["status"] == "done"
    events = client.get(f"/api/runs/{run['id']}/result").json()["events"]
    assert any(e["layer"] == "action" for e in events)
    path = tmp_path / "wc.rrd"
    path.write_bytes(client.get(f"/api/runs/{run['id']}/recording.rrd").content)
    assert subprocess.run(["rerun", "rrd", "verify", str(path)], capture_output=True).returncode == 0
    doc = client.post("/api/evaluation", json={"runs": [run["id"]]}).json()
    actions = [t for t in doc["tables"] if t["id"] == "actions"][0]
    assert actions["rows"][0][0] == "total" and "screw1 (paper)" in actions["columns"]
    # cancel: a run cancelled before it starts ends as cancelled, without a result
    blocker = client.post("/api/runs", json={"sequence": test_seq, "model": "wc"}).json()
    victim = client.post("/api/runs", json={"sequence": test_seq, "model": "wc"}).json()
    assert client.post(f"/api/runs/{victim['id']}/cancel").status_code == 200
    assert _wait(client, victim["id"])["status"] == "cancelled"
    assert _wait(client, blocker["id"])["status"] == "done"
    assert client.get(f"/api/runs/{victim['id']}/result").status_code == 404
    assert client.post("/api/runs", json={"sequence": test_seq, "model": "wc", "camera": "cam1"}).json()["camera"] is None


def test_demo_prepares_store_from_simulated_sets(tmp_path, tabletop_small, workcell_small):
    from app.demo import prepare_demo
    from app.store import DataStore

    lines: list[str] = []
    made = prepare_demo(tmp_path / "demo", tabletop_dataset=tabletop_small[0], workcell_dataset=workcell_small[0], video=False, log=lines.append)
    store = DataStore(tmp_path / "demo")
    assert set(made["models"]) == {"tabletop-demo", "workcell-demo"} == set(store.model_names())
    assert set(made["sequences"]) == set(store.sequence_ids()) and len(made["sequences"]) >= 4
    assert all(store.annotations(s).labels for s in made["sequences"])
    assert store.model_info("tabletop-demo")["vocabulary"]["task"]
    assert any("model workcell-demo: trained on" in line for line in lines)
    # a second start reuses the folder, and refits a model whose file no longer loads (the recogniser's format moved on)
    model_file = tmp_path / "demo" / "models" / "workcell-demo.json"
    model_file.write_text(json.dumps({**json.loads(model_file.read_text()), "model": {}}))
    lines.clear()
    assert prepare_demo(tmp_path / "demo", video=False, log=lines.append) == made
    assert lines[0].startswith("actrec demo: reusing") and any("model workcell-demo no longer loads" in line for line in lines), lines
    assert not any("tabletop-demo no longer loads" in line for line in lines)
    assert DataStore(tmp_path / "demo").model("workcell-demo").scenario == "workcell"
    assert DataStore(tmp_path / "demo").model_info("workcell-demo")["trained_on"] == store.model_info("workcell-demo")["trained_on"]


def test_cli_recognize_records_rrd(tabletop_small, tabletop_model_file, tmp_path):
    """``actrec recognize --rrd`` goes through app.rerun_sink.record_run; the file passes ``rerun rrd verify``."""
    from app.cli import main
    from core.formats import read_result

    _, packages = tabletop_small
    model_path = tabletop_model_file
    out, rrd = tmp_path / "r.json", tmp_path / "r.rrd"
    assert main(["recognize", str(packages[0]), "--model", str(model_path), "--camera", "cam1", "--out", str(out), "--rrd", str(rrd), "--param", "N=200"]) == 0
    assert read_result(out).camera == "cam1"
    verify = subprocess.run(["rerun", "rrd", "verify", str(rrd)], capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr
    stats = subprocess.run(["rerun", "rrd", "stats", str(rrd)], capture_output=True, text=True).stdout
    assert "Recording" in stats and "Blueprint" in stats


# ---------------------------------------------------------------------------- video-only packages


def _sse_events(text: str) -> list[tuple[str, dict]]:
    out = []
    for block in text.split("\n\n"):
        kind = next((l[7:] for l in block.splitlines() if l.startswith("event: ")), None)
        data = "".join(l[6:] for l in block.splitlines() if l.startswith("data: "))
        if kind and data:
            out.append((kind, json.loads(data)))
    return out


@pytest.fixture(scope="module")
def tabletop_model_file(tabletop_small, tmp_path_factory):
    """A tabletop model fitted on cam2 of the small simulated set (no video), saved as a model file."""
    from _app_packages import fit_tabletop_model

    return fit_tabletop_model(*tabletop_small, tmp_path_factory.mktemp("model") / "tt.json")


def test_video_only_package_detects_then_recognises_with_progress(client, tabletop_small_video, tabletop_model_file, tmp_path):
    """A package with video and no observations: the run detects the hand and objects first (core.vision), reporting progress for both stages."""
    from _app_packages import recording_tree, video_only_package

    dataset, packages = tabletop_small_video
    src = min(packages, key=lambda p: meta_json(p)["frame_count"])
    pkg = video_only_package(src, tmp_path / "vo", seq_id="tt-video-only")
    frames = meta_json(pkg)["frame_count"]
    extra = {"annotations.json": json.dumps({**json.loads((dataset / "annotations" / f"{Path(src).name}.json").read_text()), "sequence": "tt-video-only"}).encode()}
    r = upload(client, zip_dir(pkg, extra=extra))
    assert r.status_code == 201, r.text
    seq = r.json()["sequence"]
    assert seq["has_video"] and not seq["has_observations"]
    assert client.post("/api/models", params={"name": "tt"}, content=tabletop_model_file.read_bytes()).status_code == 201

    run = client.post("/api/runs", json={"sequence": "tt-video-only", "model": "tt", "camera": "cam2"}).json()
    with client.stream("GET", f"/api/runs/{run['id']}/events") as stream:
        events = _sse_events("".join(stream.iter_text()))
    progress = [d for k, d in events if k == "progress"]
    detect = [p for p in progress if p.get("stage") == "detect"]
    recognise = [p for p in progress if p.get("stage") == "recognise"]
    assert detect and recognise, progress
    assert detect[0]["frame"] == 0 and detect[-1]["frame"] == detect[-1]["total"] == frames  # one camera: one unit per frame
    assert "detecting the hand and the objects" in detect[-1]["message"]
    assert progress.index(detect[-1]) < progress.index(recognise[0])  # detection first
    assert recognise[-1]["frame"] == frames
    assert events[-1] == ("end", {"status": "done"}), events[-3:]
    result = client.get(f"/api/runs/{run['id']}/result").json()
    assert result["sequence"] == "tt-video-only" and result["camera"] == "cam2"
    assert any(e["layer"] == "task" for e in result["events"])

    # the recording: the video frames, the detected hand on the recognised camera, truth and result lanes
    rrd = tmp_path / "vo.rrd"
    rrd.write_bytes(client.get(f"/api/runs/{run['id']}/recording.rrd").content)
    tree = recording_tree(rrd)
    assert "EncodedImage" in tree["/cameras/cam2/image"] and "Points2D" in tree["/cameras/cam2/hand"] and "LineStrips2D" in tree["/cameras/cam2/hand_trail"]
    assert {"StateChange", "StateConfiguration"} <= tree["/lanes/task/truth"] and "StateChange" in tree["/lanes/task/recognised"]
    assert "TextLog" in tree["/events"]


def test_detection_error_reaches_the_run_as_a_clear_message(client, tabletop_small_video, tabletop_model_file, tmp_path):
    """No objects.csv and no templates to find objects with: the run fails with a message naming what is missing, not a trace or a server path."""
    from _app_packages import video_only_package

    _, packages = tabletop_small_video
    pkg = video_only_package(packages[0], tmp_path / "bad", seq_id="tt-no-templates", templates=False)
    assert upload(client, zip_dir(pkg)).status_code == 201
    assert client.post("/api/models", params={"name": "tt"}, content=tabletop_model_file.read_bytes()).status_code == 201
    run = client.post("/api/runs", json={"sequence": "tt-no-templates", "model": "tt", "camera": "cam2"}).json()
    job = _wait(client, run["id"])
    assert job["status"] == "failed"
    rec = client.get(f"/api/runs/{run['id']}").json()
    assert rec["status"] == "failed" and rec["error"].startswith("detection in the video failed:")
    assert "objects.csv or object templates templates/<type>.png" in rec["error"], rec["error"]
    assert str(client.app.state.ctx.store.root) not in rec["error"] and "trace" not in rec
    assert client.get(f"/api/runs/{run['id']}/result").status_code == 404


def _group_members(pgid: int) -> list[int]:
    """Live (non-zombie) processes of a process group, read from /proc."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[0] != "Z" and int(fields[2]) == pgid:
            out.append(int(stat.parent.name))
    return out


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_the_web_viewer_stops_with_everything_it_started():
    """The rerun entry point runs the viewer binary as a child: stopping must not leave it serving."""
    from app.jobs import free_port
    from app.rerun_sink import WebViewer

    viewer = WebViewer(free_port())
    viewer.ensure_started()
    pgid = viewer._proc.pid
    assert _group_members(pgid)
    viewer.stop()
    assert _group_members(pgid) == []
    viewer.stop()  # a second stop is harmless
