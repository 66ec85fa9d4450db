"""Safety mode (Hahn et al. Sec. 3.2, Fig. 2 level 1).

"The decision whether the system is in safety mode or in regular mode is
made based on the first discriminant value d~_unknown of the normalised
output discriminant vector d~_output and the matching accuracy of the
particle weights in system level 2."

A frame is *evidence of unknown motion* when ``d~_unknown >= enter_unknown``,
or when the best LDT match of any particle falls below ``match_floor``
(no working action of the task looks like the observed motion), or when the
hand is lost for longer than the Kalman filter bridges.  ``enter_frames``
consecutive evidence frames enter safety mode (its start is the first of
them); ``exit_frames`` consecutive clear frames (``d~_unknown < exit_unknown``
and the match above the floor) return to the regular mode.  The hysteresis
keeps single noisy frames from toggling the mode.  Each safety episode is
emitted as a ``mode`` event (formats.md §3) when it ends.

Faster return: "it returns to the regular mode as soon as the working
actions are continued."  A worker going back to work heads for a site, so
a window that closes in on a site as the training transfers do (the
recogniser's *approach* test) is known motion already, before the wrist is
back inside the envelope the Mahalanobis test knows: ``approach_frames``
frames in a row that are *returning* (approaching, and come far enough
that way) return (0: off), and an approaching window is no evidence of
unknown motion in regular mode either.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from core.formats import Event

SAFETY = "safety"
REGULAR = "regular"


@dataclass(frozen=True)
class SafetyParams:
    enter_unknown: float = 0.5
    exit_unknown: float = 0.35
    match_floor: float = 0.0
    enter_frames: int = 2
    exit_frames: int = 3
    approach_frames: int = 0

    def __post_init__(self) -> None:
        if not 0 <= self.exit_unknown <= self.enter_unknown <= 1:
            raise ValueError(f"need 0 <= exit_unknown <= enter_unknown <= 1, got {self.exit_unknown}, {self.enter_unknown}")
        if self.enter_frames < 1 or self.exit_frames < 1:
            raise ValueError("enter_frames and exit_frames must be >= 1")
        if self.approach_frames < 0:
            raise ValueError(f"approach_frames must be >= 0, got {self.approach_frames}")


class SafetyMonitor:
    """Hysteresis switch between regular and safety mode; ``step`` returns the mode and any finished episode."""

    def __init__(self, params: SafetyParams = SafetyParams()):
        self.params = params
        self.mode = REGULAR
        self._run = 0  # consecutive frames arguing for the other mode
        self._run_start = 0
        self._approach_run = 0
        self.start_frame: Optional[int] = None

    def step(
        self,
        frame: int,
        d_unknown: Optional[float],
        match_quality: Optional[float],
        lost: bool = False,
        approach: bool = False,
        returning: Optional[bool] = None,
    ) -> tuple[str, list[Event]]:
        """One frame's decision.

        ``approach``: the window heads for a site like a transfer (no evidence
        of unknown motion); ``returning``: it has come back far enough that
        way to return from safety mode (default: ``approach``).
        """
        p = self.params
        events: list[Event] = []
        approach = bool(approach) and p.approach_frames > 0 and not lost
        returning = approach if returning is None else (bool(returning) and approach)
        if d_unknown is None:  # no window yet (start of the sequence): only a lost hand is evidence
            evidence = lost
            clear = False
        else:
            bad_match = match_quality is not None and match_quality < p.match_floor
            evidence = lost or ((d_unknown >= p.enter_unknown or bad_match) and not approach)
            clear = (not lost) and d_unknown < p.exit_unknown and not bad_match
        if self.mode == REGULAR:
            if evidence:
                if self._run == 0:
                    self._run_start = frame
                self._run += 1
                if self._run >= p.enter_frames:
                    self.mode = SAFETY
                    self.start_frame = self._run_start
                    self._run = 0
            else:
                self._run = 0
        else:
            if clear:
                if self._run == 0:
                    self._run_start = frame
                self._run += 1
            else:
                self._run = 0
            self._approach_run = self._approach_run + 1 if returning else 0
            back = None
            if self._run >= p.exit_frames:
                back = self._run_start
            if p.approach_frames and self._approach_run >= p.approach_frames:
                back = min(back if back is not None else frame, frame - self._approach_run + 1)
            if back is not None:
                events.append(Event(layer="mode", label=SAFETY, start_frame=self.start_frame, end_frame=max(self.start_frame, back - 1)))
                self.mode = REGULAR
                self.start_frame = None
                self._run = 0
                self._approach_run = 0
        return self.mode, events

    def finish(self, last_frame: int) -> list[Event]:
        """Close an episode still open at the end of the sequence."""
        if self.mode == SAFETY and self.start_frame is not None:
            ev = Event(layer="mode", label=SAFETY, start_frame=self.start_frame, end_frame=max(self.start_frame, last_frame))
            self.start_frame = None
            self.mode = REGULAR
            return [ev]
        return []
