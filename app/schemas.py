"""Request and response models of the HTTP API (what /docs shows)."""

from __future__ import annotations

from typing import Any, Literal, Optional

from pydantic import BaseModel, ConfigDict, Field

from core.formats import Event, Label


class Problem(BaseModel):
    """Every error: a sentence for a person, and (409) the current state."""

    detail: str
    current: Optional[Any] = None


class CameraInfo(BaseModel):
    id: str
    width: int
    height: int
    has_video: bool
    tilt_deg: float
    pan_deg: float


class SequenceSummary(BaseModel):
    id: str
    scenario: Literal["tabletop", "workcell"]
    fps: float
    frame_count: int
    cameras: list[CameraInfo]
    has_video: bool
    has_observations: bool
    sites: Optional[dict[str, list[float]]] = None
    labels: int
    revision: int


class UploadResult(BaseModel):
    sequence: SequenceSummary
    annotations: str = Field(description="what happened to the package's own annotations.json")


class AnnotationsOut(BaseModel):
    format: str = "actrec.annotations/1"
    sequence: str
    revision: int
    labels: list[Label]


class AnnotationsPut(BaseModel):
    model_config = ConfigDict(extra="forbid")
    revision: int = Field(ge=0, description="the revision this write is based on (the one you read)")
    labels: list[dict]


class LabelIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    id: Optional[str] = None
    layer: Literal["primitive", "task", "action"]
    label: str
    object: Optional[str] = None
    start_frame: int
    end_frame: int
    tolerance_frames: Optional[int] = None


class LabelAdd(BaseModel):
    model_config = ConfigDict(extra="forbid")
    revision: int = Field(ge=0)
    label: LabelIn


class LabelChange(BaseModel):
    model_config = ConfigDict(extra="forbid")
    revision: int = Field(ge=0)
    layer: Optional[Literal["primitive", "task", "action"]] = None
    label: Optional[str] = None
    object: Optional[str] = None
    start_frame: Optional[int] = None
    end_frame: Optional[int] = None
    tolerance_frames: Optional[int] = None


class LabelWrite(BaseModel):
    annotations: AnnotationsOut
    label: Label


class RevisionInfo(BaseModel):
    revision: int
    saved_at: float


class Vocabulary(BaseModel):
    scenario: str
    source: Optional[str]
    layers: dict[str, list[dict[str, str]]]
    colors: dict[str, str] = {}  # label name ("take cup") -> "#rrggbb", the same in the Rerun viewer


class ModelInfo(BaseModel):
    model_config = ConfigDict(extra="allow")
    name: str
    scenario: Optional[str] = None
    size_bytes: int
    saved_at: float
    default_params: dict[str, Any] = {}
    vocabulary: Optional[dict] = None
    trained_on: Optional[list[str]] = None


class TrainRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
    scenario: Literal["tabletop", "workcell"]
    sequences: Optional[list[str]] = Field(default=None, description="default: every sequence of the scenario with ground truth")
    camera: Optional[str] = Field(default=None, description="tabletop: the camera to learn from")
    params: dict[str, Any] = {}


class JobInfo(BaseModel):
    model_config = ConfigDict(extra="allow")
    id: str
    kind: str
    status: str
    progress: float
    message: str
    error: Optional[str] = None


class RunRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    sequence: str
    model: str
    camera: Optional[str] = Field(default=None, description="tabletop: the view to recognise (default: the first camera)")
    params: dict[str, Any] = Field(default_factory=dict, description="recogniser parameters, e.g. N, M, threshold, scaling")


class RunInfo(BaseModel):
    model_config = ConfigDict(extra="allow")
    id: str
    sequence: str
    scenario: str
    model: str
    camera: Optional[str]
    params: dict[str, Any]
    status: str
    created: float
    frame_count: int
    grpc_url: Optional[str] = None
    live: bool = False
    viewer_url: Optional[str] = None
    rrd_url: Optional[str] = None


class ResultOut(BaseModel):
    format: str
    sequence: str
    scenario: str
    camera: Optional[str]
    events: list[Event]


class EvaluationRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    runs: Optional[list[str]] = Field(default=None, description="run ids; default: the latest finished run of every sequence (and camera)")
    sequences: Optional[list[str]] = Field(default=None, description="restrict to these sequences")
