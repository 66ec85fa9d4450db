"""Small sequence packages written on the fly for the web-app tests (real files: MJPG video, CSV, JSON)."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np

from core.formats import Annotations, CameraSpec, HandTable, Label, SequenceMeta, write_package
from core.video import FrameWriter

K = [[60.0, 0.0, 32.0], [0.0, 60.0, 24.0], [0.0, 0.0, 1.0]]
W, H = 64, 48


def frame_image(frame: int, cam_index: int, background=(40, 40, 40)) -> np.ndarray:
    """A frame whose content encodes its index: a bright column at x = frame mod W, row band per camera."""
    img = np.empty((H, W, 3), np.uint8)
    img[:] = background
    img[:, frame % W] = 255
    img[cam_index * 8:(cam_index + 1) * 8, :, 2] = 200
    return img


def write_video(path: Path, frames: int, cam_index: int = 0, fps: float = 15.0, size=(W, H), background=(40, 40, 40)) -> Path:
    with FrameWriter(path, fps, size[0], size[1]) as w:
        for f in range(frames):
            img = frame_image(f, cam_index, background)
            if (img.shape[1], img.shape[0]) != size:
                import cv2

                img = cv2.resize(img, size)
            w.write(img)
    return path


def tabletop_package(root: Path, seq_id: str = "tt-1", frames: int = 30, cameras=("cam1", "cam2"), video: bool = True, labels: bool = True, background=(40, 40, 40)) -> Path:
    """A tabletop package: cameras with MJPG video, a hand track, and (optionally) annotations.json."""
    root = Path(root)
    cams = [CameraSpec(id=c, video=f"{c}.avi" if video else None, width=W, height=H, K=K, tilt_deg=20.0, pan_deg=10.0 * i) for i, c in enumerate(cameras)]
    meta = SequenceMeta(format="actrec.sequence/1", id=seq_id, scenario="tabletop", fps=15.0, frame_count=frames, cameras=cams, hand="hand2d.csv")
    if video:
        for i, c in enumerate(cams):
            write_video(root / c.video, frames, i, background=background)
    xy = {c: np.stack([np.linspace(5, 55, frames), np.full(frames, 20.0)], axis=1) for c in cameras}
    ann = None
    if labels:
        ann = Annotations(sequence=seq_id, revision=0, labels=[
            Label(id="p1", layer="primitive", label="take", object="cup", start_frame=3, end_frame=10),
            Label(id="t1", layer="task", label="prepare_tea", start_frame=0, end_frame=frames - 1),
        ])
    write_package(root, meta, hand=HandTable(xy), annotations=ann)
    return root


def zip_dir(folder: Path, prefix: str = "", extra: dict | None = None, skip: set | None = None) -> bytes:
    """Zip a package folder (optionally under ``prefix/``), adding ``extra`` {name: bytes} and leaving out ``skip``."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for p in sorted(Path(folder).rglob("*")):
            rel = p.relative_to(folder).as_posix()
            if p.is_file() and rel not in (skip or set()):
                zf.write(p, prefix + rel)
        for name, data in (extra or {}).items():
            zf.writestr(name, data)
    return buf.getvalue()


def meta_json(folder: Path) -> dict:
    return json.loads((Path(folder) / "sequence.json").read_text())


class RunningServer:
    """A real uvicorn server for an app on a free loopback port, in a background thread."""

    def __init__(self, app):
        import socket
        import threading

        import uvicorn

        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self.url = f"http://127.0.0.1:{self.port}"
        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="warning", lifespan="on"))
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> "RunningServer":
        import time

        self.thread.start()
        deadline = time.monotonic() + 15
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("the test server did not start")
            time.sleep(0.05)
        return self

    def __exit__(self, *exc) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=15)


def video_only_package(src: Path, out: Path, seq_id: str | None = None, cameras: tuple = ("cam2",), templates: bool = True) -> Path:
    """A copy of a simulated package with video only: no hand2d.csv/objects.csv (the app must detect them), fewer cameras."""
    import shutil

    out = Path(out)
    shutil.copytree(src, out, ignore=shutil.ignore_patterns("hand2d.csv", "objects.csv", *(() if templates else ("templates",))))
    meta = meta_json(out)
    meta.pop("hand", None)
    meta.pop("objects", None)
    meta["cameras"] = [c for c in meta["cameras"] if c["id"] in cameras]
    for c in list(Path(out).glob("*.avi")):
        if c.stem not in cameras:
            c.unlink()
    if seq_id:
        meta["id"] = seq_id
    (out / "sequence.json").write_text(json.dumps(meta, indent=1))
    return out


def recording_tree(rrd: Path) -> dict[str, set[str]]:
    """{entity path: archetypes logged there} of an .rrd, read with the wheel's ``rerun rrd print``."""
    import re
    import subprocess

    text = subprocess.run(["rerun", "rrd", "print", str(rrd)], capture_output=True, text=True, check=True).stdout
    tree: dict[str, set[str]] = {}
    for m in re.finditer(r"^Chunk\(\S+\) with \d+ rows \([^)]*\) - (\S+) - data columns: \[([^\]]*)\]", text, re.M):
        tree.setdefault(m.group(1), set()).update(col.split(":")[0] for col in m.group(2).split())
    return tree


def fit_tabletop_model(dataset: Path, packages: list, path: Path, camera: str = "cam2") -> Path:
    """Fit the tabletop recogniser on a simulated set (observations, no video) and save the model file."""
    from core.formats import load_package, read_annotations
    from core.recognizer import recognizer_class

    samples = [(load_package(p), read_annotations(Path(dataset) / "annotations" / f"{Path(p).name}.json")) for p in packages]
    recognizer_class("tabletop").fit(samples, camera=camera).save(path)
    return path
