"""Action segments (begin/end) from the level-2 state likelihoods (Hahn et al. Sec. 3.2/4, Fig. 4 bottom).

The paper shows the recognised sequence (Fig. 4 bottom) but does not say how
it is read off the likelihoods; this is the rule used here (docs/workcell.md):

- per frame the *candidate* is the action class with the largest likelihood
  (summed over its HMM states), nothing in safety mode;
- a candidate different from the open segment's class is *confirmed* after
  ``confirm_frames`` consecutive frames; the open segment then closes and
  the new one opens;
- the new segment begins at the first frame of that run (the frame its
  class first led); the previous segment ends the frame before (never
  before its own begin).  Optionally (``elapsed`` given, recogniser
  parameter ``backdate=1``) the begin is instead dated back by the phase:
  the particles of the winning class say the action is ``phase * L``
  frames under way (``L`` its mean duration), begin = frame - phase * L.
  On the simulated dataset that overshoots (about -220 ms mean begin
  delay against +130 ms for the first-lead rule), so it is off by default;
- entering safety mode closes the open segment at the frame before the
  safety episode starts.

A segment becomes an ``action`` event when it closes (it is final then);
``score`` is the mean likelihood of its class over its frames.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from core.formats import Event


@dataclass
class _Open:
    label: str
    start: int
    score_sum: float = 0.0
    frames: int = 0


class SegmentExtractor:
    """Turns per-frame class likelihoods into begin/end segments; ``step`` returns the events final at a frame."""

    def __init__(self, confirm_frames: int = 2, min_frames: int = 3, emit: Optional[set[str]] = None):
        if confirm_frames < 1:
            raise ValueError(f"confirm_frames must be >= 1, got {confirm_frames}")
        self.confirm_frames = int(confirm_frames)
        self.min_frames = int(min_frames)
        self.emit = emit  # labels emitted as events (None: all)
        self.open: Optional[_Open] = None
        self._cand: Optional[str] = None
        self._cand_run = 0
        self._last_end = -1

    def _close(self, end: int) -> list[Event]:
        seg = self.open
        self.open = None
        if seg is None:
            return []
        end = max(end, seg.start)
        self._last_end = end
        if end - seg.start + 1 < self.min_frames or (self.emit is not None and seg.label not in self.emit):
            return []
        score = seg.score_sum / max(seg.frames, 1)
        return [Event(layer="action", label=seg.label, start_frame=seg.start, end_frame=end, score=round(float(score), 6))]

    def step(self, frame: int, likelihood: dict[str, float], safety: bool, elapsed: dict[str, float], safety_start: Optional[int] = None) -> list[Event]:
        """One frame: ``likelihood`` per class, ``elapsed`` per class = frames the action is estimated under way."""
        events: list[Event] = []
        if safety or not likelihood:
            if self.open is not None:
                end = (safety_start - 1) if safety_start is not None else frame - 1
                events += self._close(end)
            self._cand, self._cand_run = None, 0
            return events
        cand = max(likelihood, key=likelihood.get)
        if self.open is not None and cand == self.open.label:
            self._cand, self._cand_run = None, 0
        else:
            if cand == self._cand:
                self._cand_run += 1
            else:
                self._cand, self._cand_run = cand, 1
            if self._cand_run >= self.confirm_frames:
                first_lead = frame - self._cand_run + 1
                begin = int(round(frame - elapsed[cand])) if cand in elapsed else first_lead
                lower = (self.open.start + 1) if self.open is not None else self._last_end + 1
                begin = min(max(begin, lower), frame)
                if self.open is not None:
                    events += self._close(begin - 1)
                self.open = _Open(cand, begin)
                self._cand, self._cand_run = None, 0
        if self.open is not None:
            self.open.score_sum += float(likelihood.get(self.open.label, 0.0))
            self.open.frames += 1
        return events

    def finish(self, last_frame: int) -> list[Event]:
        return self._close(last_frame)
