"""Video I/O for sequence packages: a file OpenCV reads, or a folder of numbered PNG/JPEG frames.

Writing uses Motion-JPEG in an AVI container by default: every frame is a key
frame, so frame-exact seeking works (recipes.md), and OpenCV's bundled FFmpeg
reads it everywhere.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Iterator, Optional

import cv2
import numpy as np

FRAME_EXTENSIONS = (".png", ".jpg", ".jpeg")


class VideoError(ValueError):
    """A camera's video is unreadable or does not match its calibration."""


def _frame_files(folder: Path) -> list[Path]:
    files = [p for p in folder.iterdir() if p.suffix.lower() in FRAME_EXTENSIONS and p.is_file()]

    def key(p: Path):
        m = re.findall(r"\d+", p.stem)
        return (int(m[-1]) if m else -1, p.name)

    return sorted(files, key=key)


class VideoSource:
    """Random and sequential access to the frames of one camera (BGR uint8)."""

    def __init__(self, path: str | os.PathLike, name: Optional[str] = None):
        self.path = Path(path)
        self.name = name or str(self.path)
        self._cap: Optional[cv2.VideoCapture] = None
        self._next = 0
        if self.path.is_dir():
            self._files = _frame_files(self.path)
            if not self._files:
                raise VideoError(f"{self.name}: the frame folder holds no PNG/JPEG frames")
            first = cv2.imread(str(self._files[0]), cv2.IMREAD_COLOR)
            if first is None:
                raise VideoError(f"{self.name}: cannot decode frame {self._files[0].name}")
            self.height, self.width = first.shape[:2]
            self.frame_count = len(self._files)
            self.fps: Optional[float] = None
        elif self.path.is_file():
            self._files = []
            cap = cv2.VideoCapture(str(self.path))
            if not cap.isOpened():
                raise VideoError(f"{self.name}: not a video OpenCV can read")
            ok, first = cap.read()
            if not ok or first is None:
                cap.release()
                raise VideoError(f"{self.name}: the video has no decodable frame")
            self.height, self.width = first.shape[:2]
            n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
            self.fps = float(cap.get(cv2.CAP_PROP_FPS)) or None
            if n <= 0:  # some containers do not store it: count by decoding
                n = 1
                while cap.grab():
                    n += 1
            self.frame_count = n
            cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            self._cap = cap
        else:
            raise VideoError(f"{self.name}: video not found")

    def read(self, index: int) -> np.ndarray:
        """Frame ``index`` (0-based) as a BGR image."""
        if not 0 <= index < self.frame_count:
            raise IndexError(f"{self.name}: frame {index} outside 0..{self.frame_count - 1}")
        if self._files:
            img = cv2.imread(str(self._files[index]), cv2.IMREAD_COLOR)
            if img is None:
                raise VideoError(f"{self.name}: cannot decode frame {self._files[index].name}")
            return img
        assert self._cap is not None
        if index != self._next:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, index)
        ok, img = self._cap.read()
        if not ok or img is None:
            raise VideoError(f"{self.name}: cannot decode frame {index}")
        self._next = index + 1
        return img

    def __iter__(self) -> Iterator[np.ndarray]:
        for i in range(self.frame_count):
            yield self.read(i)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def __enter__(self) -> "VideoSource":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_video(path: str | os.PathLike, name: Optional[str] = None) -> VideoSource:
    return VideoSource(path, name)


class FrameWriter:
    """Writes BGR frames to ``path``: ``.avi`` (MJPG), ``.mp4`` (mp4v), or a folder (PNG frames).

    Frames go to a temporary name that is renamed on :meth:`close`, so an
    interrupted write leaves nothing half-written under the final name.
    """

    def __init__(self, path: str | os.PathLike, fps: float, width: int, height: int, quality: int = 90):
        self.path = Path(path)
        self.width, self.height = int(width), int(height)
        self.count = 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        suffix = self.path.suffix.lower()
        self._tmp = self.path.with_name(f".{self.path.name}.part{suffix}")
        self._writer: Optional[cv2.VideoWriter] = None
        self._folder = suffix == ""
        if self._folder:
            self._tmp.mkdir(parents=True, exist_ok=True)
        else:
            fourcc = {".avi": "MJPG", ".mp4": "mp4v"}.get(suffix)
            if fourcc is None:
                raise ValueError(f"{self.path}: unsupported video extension {suffix!r} (use .avi, .mp4 or a folder)")
            self._writer = cv2.VideoWriter(str(self._tmp), cv2.VideoWriter_fourcc(*fourcc), float(fps), (self.width, self.height))
            if fourcc == "MJPG":
                self._writer.set(cv2.VIDEOWRITER_PROP_QUALITY, quality)
            if not self._writer.isOpened():
                raise VideoError(f"{self.path}: OpenCV cannot open a {fourcc} writer")

    def write(self, frame: np.ndarray) -> None:
        if frame.shape[:2] != (self.height, self.width):
            raise ValueError(f"{self.path}: frame of size {frame.shape[1]}x{frame.shape[0]}, writer is {self.width}x{self.height}")
        if self._folder:
            cv2.imwrite(str(self._tmp / f"{self.count:06d}.png"), frame)
        else:
            assert self._writer is not None
            self._writer.write(np.ascontiguousarray(frame))
        self.count += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        if self._tmp.exists():
            if self._folder and self.path.exists():
                import shutil

                shutil.rmtree(self.path)
            os.replace(self._tmp, self.path)

    def abort(self) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        if self._tmp.is_dir():
            import shutil

            shutil.rmtree(self._tmp, ignore_errors=True)
        else:
            self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> "FrameWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
