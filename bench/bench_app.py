"""Web-app speed: upload-to-result of a demo sequence, and frame requests, each beside a baseline run side by side.

    python bench/bench_app.py [--data DIR] [--camera cam2] [--repeat 3]

``--data``: a tabletop dataset written by ``actrec simulate tabletop --small``
(default: simulate the demo's set with video into a temporary folder). The
sequence benchmarked is the demo's four-camera sequence nearest to 300
frames; the model is trained on the other sequences (not timed).

Upload-to-result = HTTP upload of the package zip (streamed, extracted,
validated, every video decode-checked) + the recognition run as a
background job recorded into Rerun (gRPC server + .rrd) + fetching the
result. Baseline: ``Recognizer.recognize`` on the same package in-process
(no upload, no Rerun). Frame request warm: the JPEG from the server's LRU
cache over HTTP; baseline: decoding the frame with OpenCV and encoding it
as JPEG in-process. Targets (2-core machine): upload-to-result <= 10 s,
warm frame request <= 20 ms.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("RERUN_ANALYTICS", "false")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=None, help="a simulated tabletop dataset (default: simulate the demo set)")
    ap.add_argument("--camera", default="cam2")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--sequence", default=None, help="benchmark this sequence id (default: the four-camera one nearest to 300 frames)")
    args = ap.parse_args()

    import cv2
    import httpx

    from _app_packages import RunningServer, zip_dir
    from app.server import create_app
    from core.formats import load_package, read_annotations
    from core.recognizer import recognizer_class

    work = Path(tempfile.mkdtemp(prefix="bench-app-"))
    dataset = Path(args.data) if args.data else work / "tabletop"
    if not args.data:
        from core.sim.tabletop import simulate_dataset

        print("simulating the tabletop demo set (seed %d) ..." % args.seed, flush=True)
        simulate_dataset(dataset, seed=args.seed, video=True, small=True)
    pkgs = sorted(p for p in dataset.iterdir() if (p / "sequence.json").is_file())
    loaded = {p: load_package(p) for p in pkgs}
    if args.sequence:
        match = [p for p in pkgs if loaded[p].meta.id == args.sequence]
        if not match:
            ap.error(f"--sequence {args.sequence}: not in {dataset} (sequences: {', '.join(loaded[p].meta.id for p in pkgs)})")
        target = match[0]
    else:
        target = min(pkgs, key=lambda p: (len(loaded[p].meta.cameras) != 4, abs(loaded[p].meta.frame_count - 300)))
    meta = loaded[target].meta
    train = [(loaded[p], read_annotations(dataset / "annotations" / f"{p.name}.json")) for p in pkgs if p != target]
    model = recognizer_class("tabletop").fit(train, camera=args.camera)
    model_path = work / "model.json"
    model.save(model_path)
    gt = dataset / "annotations" / f"{target.name}.json"
    blob = zip_dir(target, extra={"annotations.json": gt.read_bytes()} if gt.is_file() else {}, skip={"annotations.json"})
    print(f"sequence {meta.id}: {meta.frame_count} frames, {len(meta.cameras)} cameras {meta.cameras[0].width}x{meta.cameras[0].height}; zip {len(blob) / 1e6:.1f} MB")

    # baseline: the recogniser alone, in-process
    base = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        model.recognize(loaded[target], args.camera)
        base.append(time.perf_counter() - t0)

    totals, uploads, runs = [], [], []
    frame_warm, frame_cold = [], []
    for i in range(args.repeat):
        data_dir = work / f"data{i}"
        with RunningServer(create_app(data_dir, viewer_port=0)) as srv, httpx.Client(base_url=srv.url, timeout=120) as c:
            assert c.post("/api/models", params={"name": "bench"}, content=model_path.read_bytes()).status_code == 201
            t0 = time.perf_counter()
            r = c.post("/api/sequences", params={"filename": target.name + ".zip"}, content=blob, headers={"content-type": "application/zip"})
            assert r.status_code == 201, r.text
            t1 = time.perf_counter()
            run = c.post("/api/runs", json={"sequence": meta.id, "model": "bench", "camera": args.camera}).json()
            while c.get(f"/api/runs/{run['id']}").json()["status"] in ("queued", "running"):
                time.sleep(0.02)
            res = c.get(f"/api/runs/{run['id']}/result")
            assert res.status_code == 200, res.text
            t2 = time.perf_counter()
            uploads.append(t1 - t0)
            runs.append(t2 - t1)
            totals.append(t2 - t0)
            if i == 0:
                cam = meta.cameras[0].id
                for f in range(0, meta.frame_count, max(1, meta.frame_count // 40)):
                    t = time.perf_counter()
                    assert c.get(f"/api/sequences/{meta.id}/frames/{cam}/{f}.jpg").status_code == 200
                    frame_cold.append(time.perf_counter() - t)
                    for _ in range(5):
                        t = time.perf_counter()
                        assert c.get(f"/api/sequences/{meta.id}/frames/{cam}/{f}.jpg").status_code == 200
                        frame_warm.append(time.perf_counter() - t)

    from core.video import open_video

    frame_base = []
    with open_video(target / meta.cameras[0].video) as src:
        for f in range(0, meta.frame_count, max(1, meta.frame_count // 40)):
            t = time.perf_counter()
            cv2.imencode(".jpg", src.read(f), [cv2.IMWRITE_JPEG_QUALITY, 85])
            frame_base.append(time.perf_counter() - t)

    med = statistics.median
    p95 = lambda xs: sorted(xs)[int(0.95 * (len(xs) - 1))]  # noqa: E731
    print(f"upload-to-result       median {med(totals):6.2f} s  (upload+validate {med(uploads):.2f} s, run+result {med(runs):.2f} s)   target <= 10 s")
    print(f"  baseline recognize   median {med(base):6.2f} s  -> app/baseline ratio {med(totals) / med(base):.1f}x")
    print(f"frame request warm     median {1000 * med(frame_warm):6.2f} ms  p95 {1000 * p95(frame_warm):.2f} ms   target <= 20 ms")
    print(f"frame request cold     median {1000 * med(frame_cold):6.2f} ms")
    print(f"  baseline decode+JPEG median {1000 * med(frame_base):6.2f} ms  -> warm/baseline ratio {med(frame_warm) / med(frame_base):.2f}x")
    ok = med(totals) <= 10.0 and med(frame_warm) <= 0.020
    print("PASS" if ok else "FAIL")
    import shutil

    shutil.rmtree(work, ignore_errors=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
