"""The known cyclic working task and the HMM states derived from it (Hahn et al. Sec. 3.2, Fig. 2).

"The HMM of system level 2 is derived from the known cyclic working task."
The task is learned from the order of the action labels of the training
sequences: the site actions, in order, form a cycle (its minimal period);
every pair of consecutive actions that training shows separated by
``transfer`` motion gets a transfer state between them.  ``unknown``
segments (disturbances) interrupt the sequence without changing the cycle.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

TRANSFER = "transfer"
UNKNOWN = "unknown"
NON_WORKING = (TRANSFER, UNKNOWN)


@dataclass(frozen=True)
class TaskState:
    """One hidden state q of the HMM: its name, its action class, and the cycle position it belongs to."""

    name: str
    action: str  # a site name or "transfer"
    step: int  # index of the working action in the cycle (a transfer state: the action it follows)


def site_action_sequence(labels: Sequence[str]) -> list[str]:
    """The working actions in order, repeats of one action merged, transfers and disturbances dropped."""
    out: list[str] = []
    for lab in labels:
        if lab in NON_WORKING:
            continue
        if not out or out[-1] != lab:
            out.append(lab)
    return out


def minimal_period(seq: Sequence[str]) -> int:
    """Smallest p with seq[i] == seq[i + p] for all valid i (len(seq) when nothing repeats)."""
    n = len(seq)
    for p in range(1, n + 1):
        if all(seq[i] == seq[i + p] for i in range(n - p)):
            return p
    return n


def learn_cycle(sequences: Sequence[Sequence[str]]) -> list[str]:
    """The cyclic order of working actions shared by all training label sequences.

    ``sequences`` are the per-sequence action labels in time order.  Raises
    ValueError when they do not describe one cycle.
    """
    acts = [site_action_sequence(s) for s in sequences]
    acts = [a for a in acts if a]
    if not acts:
        raise ValueError("training labels hold no working actions (only transfer/unknown)")
    longest = max(acts, key=len)
    p = minimal_period(longest)
    cycle = longest[:p]
    for a in acts:
        if not _fits_cycle(a, cycle):
            raise ValueError(
                f"training labels do not follow one cyclic working task: {' > '.join(a)} is not a run of the cycle {' > '.join(cycle)}"
            )
    return cycle


def _fits_cycle(seq: Sequence[str], cycle: Sequence[str]) -> bool:
    p = len(cycle)
    return any(all(seq[i] == cycle[(off + i) % p] for i in range(len(seq))) for off in range(p))


def cycle_positions(seq: Sequence[str], cycle: Sequence[str]) -> list[int]:
    """Cycle index of each element of a site-action sequence (the first consistent rotation)."""
    p = len(cycle)
    for off in range(p):
        if all(seq[i] == cycle[(off + i) % p] for i in range(len(seq))):
            return [(off + i) % p for i in range(len(seq))]
    raise ValueError(f"{' > '.join(seq)} is not a run of the cycle {' > '.join(cycle)}")


def build_states(cycle: Sequence[str], transfer_after: set[int]) -> list[TaskState]:
    """HMM states in cyclic order: each working action, then its transfer state where training has one."""
    states: list[TaskState] = []
    counts: dict[str, int] = {}
    for k, action in enumerate(cycle):
        counts[action] = counts.get(action, 0) + 1
        name = action if counts[action] == 1 else f"{action}#{counts[action]}"
        states.append(TaskState(name, action, k))
        if k in transfer_after:
            nxt = cycle[(k + 1) % len(cycle)]
            states.append(TaskState(f"{TRANSFER}:{name}>{nxt}", TRANSFER, k))
    return states
