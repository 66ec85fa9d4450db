"""The task layer of Li et al. II-C (Eq. 9-10).

A task is a first-order Markov process over the primitive symbols
(``"take/cup"``, ``"pour/cup"``, ...): ``Lambda_i = (Pi_i, A_i, E_i, Th_i)``
with the initial, transition and terminal probabilities of the observed
primitive sequences and a threshold.  A *random model* ``Lambda_r`` of the
same form is learned from the sequences of all tasks.  A sequence ``P_o`` is
scored by the log-likelihood ratio (Eq. 9)::

    s(i, P_o) = log p(P_o | Pi_i, A_i, E_i) - log p(P_o | Lambda_r)

and assigned to ``argmax_i s(i, P_o)`` among the tasks whose score exceeds
their threshold, or rejected (``None``) when none does (Eq. 10).

Smoothing: every distribution is the relative frequency interpolated with
a uniform distribution, ``p = (1 - lam) * freq + lam / V`` with the same
``lam`` for all models (Jelinek-Mercer).  With the same floor everywhere a
transition no model has seen contributes nothing to s, and a transition the
random model has seen but task i has not counts against task i, so
sequences that follow no task's pattern (random ones) score below 0.

Detection channel (our extension, ``insertion`` / ``deletion`` > 0): the
sequences scored are the primitive layer's *detections*, and about one
detection in ten is spurious (a pass-by spotted as a take, a pour spotted
twice) and about one primitive in ten is missed.  Eq. 9 with the plain
chain lets one such error veto the right task (a transition the task never
showed).  With the channel every model -- the tasks' and the random one
alike, so s stays a likelihood ratio -- generates the true primitives by
its chain, loses each with probability ``deletion = delta`` and mixes in
spurious ones: each detection is either the chain's next kept primitive
(probability ``1 - eps``) or an insertion (``eps / V``).  Deletions sum in
closed form, ``Pi' = (1 - delta) Pi (I - delta A)^-1``, ``A' = (1 - delta)
(I - delta A)^-1 A``, ``E' = (I - delta A)^-1 E`` (any number of missed
primitives between two detections), insertions by a forward pass over the
last kept primitive (:meth:`MarkovChain.log_prob`).  Both 0 is the paper's
Eq. 9 exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Optional, Sequence

import numpy as np

TASKS_FORMAT = "actrec.tabletop-tasks/1"


@dataclass
class MarkovChain:
    """``startprob`` Pi (V,), ``transmat`` A (V, V), ``endprob`` E (V,) over the symbols;
    ``support`` (V, V) and ``start_support`` (V,) mark what the training data showed."""

    startprob: np.ndarray
    transmat: np.ndarray
    endprob: np.ndarray
    start_support: np.ndarray
    support: np.ndarray
    _missed: dict = field(default_factory=dict, repr=False, compare=False)  # deletion -> (Pi', A', E', p(all missed)), cached

    @classmethod
    def fit(cls, sequences: Sequence[Sequence[int]], n_symbols: int, smoothing: float, backoff: Optional["MarkovChain"] = None) -> "MarkovChain":
        """Counting estimate of (Pi, A, E); A's rows and E normalised jointly (each step continues or ends).

        A symbol this chain never saw has no row of its own: it takes the
        ``backoff`` chain's row (the random model's), so a transition out of
        it says nothing for or against this task; without a backoff, uniform.
        """
        V = n_symbols
        start = np.zeros(V)
        trans = np.zeros((V, V))
        end = np.zeros(V)
        for seq in sequences:
            if len(seq) == 0:
                continue
            start[seq[0]] += 1
            for a, b in zip(seq[:-1], seq[1:]):
                trans[a, b] += 1
            end[seq[-1]] += 1
        lam = smoothing
        pi = (1 - lam) * _freq(start) + lam / V
        out = np.concatenate([trans, end[:, None]], axis=1)  # each row: V successors + the end
        out = (1 - lam) * _freq_rows(out) + lam / (V + 1)
        if backoff is not None:
            unseen = (trans.sum(axis=1) + end) == 0
            out[unseen, :V] = backoff.transmat[unseen]
            out[unseen, V] = backoff.endprob[unseen]
        return cls(pi, out[:, :V], out[:, V], start > 0, trans > 0)

    def with_missed(self, deletion: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """The chain of the primitives that are detected when each is missed with probability ``deletion``:
        ``(Pi', A', E', p(every primitive missed))`` (closed forms in the module docstring)."""
        if deletion not in self._missed:
            V = len(self.startprob)
            through = np.linalg.inv(np.eye(V) - deletion * self.transmat)  # sum_d (delta A)^d: missed primitives in between
            self._missed[deletion] = ((1.0 - deletion) * self.startprob @ through, (1.0 - deletion) * through @ self.transmat,
                                      through @ self.endprob, float(deletion * self.startprob @ through @ self.endprob))
        return self._missed[deletion]

    def log_prob(self, seq: Sequence[int], insertion: float = 0.0, deletion: float = 0.0) -> float:
        """log p(P | Pi, A, E) = log Pi[p1] + sum log A[p_k, p_k+1] + log E[p_n] (the term of Li et al. Eq. 9);
        the empty sequence: log E-free 0.

        Through the detection channel of the module docstring when
        ``insertion`` or ``deletion`` > 0: the chain of detected primitives
        (:meth:`with_missed`), and ``log sum_K p(kept K) (1 - eps)^|K|
        (eps / V)^(n - |K|)`` over the subsets K of detections that chain
        emitted (forward pass over "the last kept primitive"; all detections
        inserted: every primitive missed, or without deletions the chain's
        smallest end probability as a floor).
        """
        if len(seq) == 0:
            return 0.0
        if deletion > 0.0:
            pi, trans, end, none_kept = self.with_missed(deletion)
        else:
            pi, trans, end, none_kept = self.startprob, self.transmat, self.endprob, float(self.endprob.min())
        if insertion <= 0.0:
            lp = math.log(pi[seq[0]])
            for a, b in zip(seq[:-1], seq[1:]):
                lp += math.log(trans[a, b])
            return lp + math.log(end[seq[-1]])
        V = len(pi)
        log_keep, log_insert = math.log1p(-insertion), math.log(insertion / V)
        log_a, log_pi = np.log(trans), np.log(pi)
        alpha = np.full(V + 1, -np.inf)  # log p(detections so far, last kept primitive = v); index V: none kept yet
        alpha[V] = 0.0
        for o in seq:
            kept = np.logaddexp.reduce(np.append(alpha[:V] + log_a[:, o], alpha[V] + log_pi[o])) + log_keep
            alpha = alpha + log_insert
            alpha[o] = np.logaddexp(alpha[o], kept)
        final = np.append(alpha[:V] + np.log(end), alpha[V] + math.log(none_kept))
        return float(np.logaddexp.reduce(final))

    def to_dict(self) -> dict[str, Any]:
        return {"startprob": self.startprob.tolist(), "transmat": self.transmat.tolist(), "endprob": self.endprob.tolist(),
                "start_support": self.start_support.astype(int).tolist(), "support": self.support.astype(int).tolist()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "MarkovChain":
        return cls(np.asarray(d["startprob"], float), np.asarray(d["transmat"], float), np.asarray(d["endprob"], float),
                   np.asarray(d["start_support"], bool), np.asarray(d["support"], bool))


def measured_channel(inserted: int, detected: int, missed: int, labelled: int) -> dict[str, float]:
    """The detection channel's probabilities measured on labelled detections: ``insertion`` = spurious
    detections per detection, ``deletion`` = missed primitives per label, each within [0.01, 0.5]; one whose
    count to divide by is 0 is left out.  (A substitution counts as one of each.)"""
    out = {}
    if detected:
        out["insertion"] = min(max(inserted / detected, 0.01), 0.5)
    if labelled:
        out["deletion"] = min(max(missed / labelled, 0.01), 0.5)
    return out


def _freq(v: np.ndarray) -> np.ndarray:
    s = v.sum()
    return v / s if s > 0 else np.full_like(v, 1.0 / len(v))


def _freq_rows(m: np.ndarray) -> np.ndarray:
    s = m.sum(axis=1, keepdims=True)
    return np.where(s > 0, m / np.where(s > 0, s, 1.0), 1.0 / m.shape[1])


@dataclass
class TaskLayer:
    """Task models Lambda_i, the random model Lambda_r and the thresholds Th_i (Li et al. II-C)."""

    symbols: list[str]
    tasks: list[str]
    models: list[MarkovChain]
    random_model: MarkovChain
    thresholds: np.ndarray
    smoothing: float
    insertion: float = 0.0  # the detection channel's insertion probability (module docstring); 0 and 0: Eq. 9 as printed
    deletion: float = 0.0  # ... and its deletion probability

    @classmethod
    def fit(cls, sequences: Mapping[str, Sequence[Sequence[str]]], *, symbols: Optional[Sequence[str]] = None,
            smoothing: float = 0.05, threshold_fraction: float = 0.5, threshold_quantile: float = 0.1,
            insertion: float = 0.0, deletion: float = 0.0) -> "TaskLayer":
        """Learn one chain per task from its primitive sequences, and the random model from all of them.

        Thresholds Th_i (the paper gives no rule): ``threshold_fraction``
        times the ``threshold_quantile`` of the task's own training scores
        s(i, P), and never below 0 (a task must explain a sequence better
        than the random model).  A sequence is accepted when it carries at
        least that share of the evidence a typical training example of the
        task carries: a random sequence hits a transition the task has seen
        only by chance and scores near 0.
        """
        if not sequences or all(len(v) == 0 for v in sequences.values()):
            raise ValueError("task layer: no task sequences to learn from")
        if not 0 < smoothing < 1:
            raise ValueError(f"task smoothing must be in (0, 1), got {smoothing}")
        if not 0 <= insertion < 1:
            raise ValueError(f"task insertion probability must be in [0, 1), got {insertion}")
        if not 0 <= deletion < 1:
            raise ValueError(f"task deletion probability must be in [0, 1), got {deletion}")
        syms = sorted({s for seqs in sequences.values() for seq in seqs for s in seq} | set(symbols or ()))
        if not syms:
            raise ValueError("task layer: the task sequences hold no primitives")
        index = {s: i for i, s in enumerate(syms)}
        tasks = sorted(t for t, v in sequences.items() if len(v))
        coded = {t: [[index[s] for s in seq] for seq in sequences[t]] for t in tasks}
        rnd = MarkovChain.fit([seq for t in tasks for seq in coded[t]], len(syms), smoothing)
        models = [MarkovChain.fit(coded[t], len(syms), smoothing, backoff=rnd) for t in tasks]
        thresholds = np.zeros(len(tasks))
        for i, t in enumerate(tasks):
            own = [models[i].log_prob(c, insertion, deletion) - rnd.log_prob(c, insertion, deletion) for c in coded[t] if c]
            if own:
                thresholds[i] = max(0.0, threshold_fraction * float(np.quantile(own, threshold_quantile)))
        return cls(syms, tasks, models, rnd, thresholds, smoothing, float(insertion), float(deletion))

    def encode(self, seq: Iterable[str]) -> list[int]:
        """Symbols unknown to the task layer are dropped (no model can say anything about them)."""
        index = {s: i for i, s in enumerate(self.symbols)}
        return [index[s] for s in seq if s in index]

    def scores(self, seq: Sequence[str]) -> np.ndarray:
        """Li et al. Eq. 9 for every task: s(i, P_o) = log p(P_o | Lambda_i) - log p(P_o | Lambda_r)
        (through the detection channel when ``insertion`` or ``deletion`` > 0)."""
        code = self.encode(seq)
        r = self.random_model.log_prob(code, self.insertion, self.deletion)
        return np.array([m.log_prob(code, self.insertion, self.deletion) - r for m in self.models])

    def decide(self, seq: Sequence[str]) -> tuple[Optional[str], float]:
        """Li et al. Eq. 10: the best task above its threshold, or (None, best score) when rejected."""
        if not self.encode(seq):
            return None, 0.0
        s = self.scores(seq)
        ok = s > self.thresholds
        best = int(np.argmax(s))
        if not ok.any():
            return None, float(s[best])
        masked = np.where(ok, s, -np.inf)
        i = int(np.argmax(masked))
        return self.tasks[i], float(s[i])

    def predict_next(self, seq: Sequence[str], skip: int = 1) -> set[str]:
        """The primitives some task's training data showed next (the paper's top-down prediction).

        After an empty sequence: the observed first primitives; after the last
        detected primitive: its observed successors in any task.  ``skip``
        (our addition): also what may follow up to that many primitives the
        detector missed, so that one deletion does not lock the prediction
        onto a primitive that already happened.  Empty set when the data never
        showed anything after it (the caller then allows all).
        """
        if skip < 0:
            raise ValueError(f"skip must be >= 0, got {skip}")
        code = self.encode(seq)
        if not code:
            mask = np.any([m.start_support for m in self.models], axis=0)
        else:
            mask = np.any([m.support[code[-1]] for m in self.models], axis=0)
        step = mask.copy()
        for _ in range(skip):
            step = np.any([m.support[step].any(axis=0) for m in self.models], axis=0) if step.any() else step
            mask = mask | step
        return {self.symbols[i] for i in np.flatnonzero(mask)}

    def to_dict(self) -> dict[str, Any]:
        return {"format": TASKS_FORMAT, "symbols": self.symbols, "tasks": self.tasks, "smoothing": self.smoothing,
                "insertion": self.insertion, "deletion": self.deletion, "thresholds": self.thresholds.tolist(), "models": [m.to_dict() for m in self.models],
                "random_model": self.random_model.to_dict()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "TaskLayer":
        if d.get("format") != TASKS_FORMAT:
            raise ValueError(f"task layer: format must be {TASKS_FORMAT!r}")
        return cls(list(d["symbols"]), list(d["tasks"]), [MarkovChain.from_dict(m) for m in d["models"]],
                   MarkovChain.from_dict(d["random_model"]), np.asarray(d["thresholds"], float), float(d["smoothing"]),
                   float(d.get("insertion", 0.0)), float(d.get("deletion", 0.0)))  # saved before the channel: Eq. 9 as printed
