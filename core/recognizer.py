"""The one interface every recogniser plugs in through.

A recogniser is trained from labeled packages, saves to / loads from a plain
versioned model file (JSON, optionally with an NPZ beside it, never pickle),
and *runs* on a package as a generator of per-frame traces.  Each trace
carries the events that became final at that frame, so a consumer (the CLI,
the web app's job runner, the Rerun sink) sees results live; the result of
a run is the concatenation of all traces' events.

The traces are plain dataclasses of numpy arrays and floats: the core never
imports rerun; ``app/`` turns traces into log calls.
"""

from __future__ import annotations

import json
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Iterator, Optional

import numpy as np

from .formats import Annotations, Event, FormatError, Result, SequencePackage

MODEL_FORMAT = "actrec.model/1"


@dataclass
class ParticleSnapshot:
    """The particle set after a frame's update.

    ``model`` indexes ``model_names`` (tabletop: the primitive of each
    particle; workcell: the HMM state), ``state`` the HMM state inside that
    model (tabletop) or equals ``model`` (workcell), ``weight`` sums to 1.
    ``theta`` (N, D) is Li's scaling vector, ``phase`` (N,) Hahn's phase.
    """

    model_names: list[str]
    model: np.ndarray
    state: np.ndarray
    weight: np.ndarray
    theta: Optional[np.ndarray] = None
    phase: Optional[np.ndarray] = None
    terminal: Optional[np.ndarray] = None


@dataclass
class VicinityEllipse:
    """An object's vicinity in the image (Li Eq. 2): centre, semi-axes in pixels."""

    object: str
    type: str
    cx: float
    cy: float
    a: float
    b: float
    box: tuple[float, float, float, float]  # object x, y, w, h
    hand_inside: bool = False


@dataclass
class FrameTrace:
    """What every trace has: the frame and the events final at it."""

    frame: int
    events: list[Event] = field(default_factory=list)


@dataclass
class TabletopTrace(FrameTrace):
    """Per-frame inner state of Li et al.'s recogniser for one camera."""

    camera: str = ""
    hand: Optional[tuple[float, float]] = None
    ellipses: list[VicinityEllipse] = field(default_factory=list)
    # one particle filter per object thread with an open segment
    particles: dict[str, ParticleSnapshot] = field(default_factory=dict)
    # end probability (Eq. 8) per "<object-id>/<primitive label>" key, e.g. "cup-1/take"
    pend: dict[str, float] = field(default_factory=dict)
    features: dict[str, tuple[float, float, int]] = field(default_factory=dict)  # object -> (d, v, gamma bin)


@dataclass
class WorkcellTrace(FrameTrace):
    """Per-frame inner state of Hahn et al.'s recogniser."""

    wrist_raw: Optional[np.ndarray] = None  # (3,) as tracked, NaN if lost
    wrist: Optional[np.ndarray] = None  # (3,) Kalman-smoothed
    elbow: Optional[np.ndarray] = None
    hand: Optional[np.ndarray] = None
    window: Optional[np.ndarray] = None  # (W, 3) Z_t of Eq. 1
    d_output: dict[str, float] = field(default_factory=dict)  # normalised Eq. 3 vector: unknown, transfer, <sites>
    particles: Optional[ParticleSnapshot] = None
    state_likelihood: dict[str, float] = field(default_factory=dict)  # per HMM state name
    action_likelihood: dict[str, float] = field(default_factory=dict)  # per action class
    mode: str = "regular"  # or "safety"


class Recognizer(ABC):
    """Base class of the scenario recognisers (``core.tabletop``, ``core.workcell``)."""

    scenario: ClassVar[str]

    @classmethod
    @abstractmethod
    def fit(cls, samples: list[tuple[SequencePackage, Annotations]], *, camera: Optional[str] = None, **params: Any) -> "Recognizer":
        """Learn from labeled packages. Raises ValueError naming what is missing."""

    @abstractmethod
    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable model parameters (without the envelope)."""

    @classmethod
    @abstractmethod
    def from_dict(cls, data: dict[str, Any]) -> "Recognizer":
        """Inverse of :meth:`to_dict`; raises ValueError on malformed data."""

    @abstractmethod
    def run(self, package: SequencePackage, camera: Optional[str] = None, **params: Any) -> Iterator[FrameTrace]:
        """Recognise a package frame by frame, yielding one trace per frame."""

    def default_params(self) -> dict[str, Any]:
        return {}

    def recognize(self, package: SequencePackage, camera: Optional[str] = None, **params: Any) -> Result:
        events: list[Event] = []
        for trace in self.run(package, camera, **params):
            events.extend(trace.events)
        return Result(sequence=package.id, scenario=self.scenario, camera=camera if self.scenario == "tabletop" else None, events=events)

    def save(self, path: str | Path) -> None:
        from .formats import _atomic_write_text

        doc = {"format": MODEL_FORMAT, "scenario": self.scenario, "model": self.to_dict()}
        _atomic_write_text(Path(path), json.dumps(doc, indent=1, default=_json_default) + "\n")


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def recognizer_class(scenario: str) -> type[Recognizer]:
    if scenario == "tabletop":
        from .tabletop.recognizer import TabletopRecognizer

        return TabletopRecognizer
    if scenario == "workcell":
        from .workcell.recognizer import WorkcellRecognizer

        return WorkcellRecognizer
    raise ValueError(f"unknown scenario {scenario!r} (expected tabletop or workcell)")


def load_model(path: str | Path) -> Recognizer:
    """Load a model file written by :meth:`Recognizer.save`."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FormatError(str(p), None, "model file not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise FormatError(str(p), None, f"not a JSON model file ({e})") from None
    if not isinstance(doc, dict) or doc.get("format") != MODEL_FORMAT:
        raise FormatError(str(p), "format", f"expected {MODEL_FORMAT!r}")
    scenario = doc.get("scenario")
    if scenario not in ("tabletop", "workcell"):
        raise FormatError(str(p), "scenario", f"unknown scenario {scenario!r}")
    try:
        return recognizer_class(scenario).from_dict(doc.get("model") or {})
    except (KeyError, ValueError, TypeError) as e:
        raise FormatError(str(p), "model", f"malformed model: {e}") from None
