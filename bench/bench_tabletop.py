"""Speed of the tabletop recogniser (Li et al.), one core.

1. Recognition frames per second for one camera of a simulated sequence with
   5 objects at N = 1000 particles (target >= 1,500 frames/s), and the
   particle filter alone: the vectorised filter against a plain per-particle
   Python loop of the same filter on the same segment frames (ratio printed).
2. Baum-Welch training time of our semi-continuous HMMs against hmmlearn's
   GaussianHMM (``pip install hmmlearn``, the bench extra) on the same
   training segments, same number of states and iterations (ratio printed).

    OMP_NUM_THREADS=1 python bench/bench_tabletop.py [--seed 1] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import json  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--fit-check", default="background", help="the recogniser's fit_check run parameter (off: without the detection check)")
    ap.add_argument("--loop-frames", type=int, default=60, help="segment frames the per-particle loop baseline runs")
    args = ap.parse_args()

    from core.formats import load_package, read_annotations
    from core.hmm import TiedMixtureHMMSet
    from core.sim.tabletop import simulate_dataset
    from core.tabletop.features import package_threads, segment_thread
    from core.tabletop.recognizer import TabletopRecognizer, extract_training_data
    from core.tabletop.spotting import FilterParams, LoopParticleFilter, ParticleFilter

    data = Path(tempfile.mkdtemp(prefix="bench-tabletop-"))
    simulate_dataset(data, seed=args.seed, video=False, small=True)
    man = json.loads((data / "manifest.json").read_text())
    samples = []
    for e in man["sequences"]:
        pkg = load_package(data / e["id"])
        samples.append((pkg, read_annotations(data / "annotations" / f"{e['id']}.json")))
    model = TabletopRecognizer.fit(samples, camera="cam2", seed=args.seed)
    pkg = max((p for p, _ in samples), key=lambda p: p.meta.frame_count)
    n_objects = len({str(o) for o in pkg.objects.for_camera("cam1").object})

    # -- 1. whole recogniser --------------------------------------------------
    times = []
    for r in range(args.repeat):
        t0 = time.perf_counter()
        for _ in model.run(pkg, "cam1", N=1000, seed=r, fit_check=args.fit_check):
            pass
        times.append(time.perf_counter() - t0)
    T = pkg.meta.frame_count
    best = min(times)
    _hand, threads = model.threads(pkg, "cam1")
    seg_frames = sum(e - s + 1 for th in threads if th.track.type in model.object_primitives_ for s, e in segment_thread(th, model.train_params_.exit_frames))
    print(f"recognition: {T} frames, {n_objects} objects, N=1000, one camera: {T / best:,.0f} frames/s "
          f"(best of {args.repeat}; {seg_frames} particle-filter steps = {seg_frames / T:.2f} per frame)")

    # -- particle filter alone: vectorised vs per-particle loop ----------------
    th = max((t for t in threads if t.track.type in model.object_primitives_), key=lambda t: int(t.valid.sum()))
    frames = np.flatnonzero(th.valid)[: args.loop_frames]
    from core.tabletop.recognizer import observation_symbols

    ys = observation_symbols(th, model.train_params_.presence_symbol, model.train_params_.carry_symbol)
    tables = model.tables(th.track.type)
    params = FilterParams()
    pf = ParticleFilter(tables, params, np.random.default_rng(0))
    pf.reset()
    t0 = time.perf_counter()
    for f in frames:
        pf.step(th.continuous[f], int(ys[f]))
    t_vec = (time.perf_counter() - t0) / len(frames)
    loop = LoopParticleFilter(tables, params, seed=0)
    t0 = time.perf_counter()
    for f in frames:
        loop.step([float(v) for v in th.continuous[f]], int(ys[f]))
    t_loop = (time.perf_counter() - t0) / len(frames)
    print(f"particle filter step (N=1000, {tables.n_models} models): vectorised {t_vec * 1e3:.3f} ms, "
          f"per-particle Python loop {t_loop * 1e3:.2f} ms -> {t_loop / t_vec:.1f}x faster")

    # -- 2. Baum-Welch against hmmlearn ---------------------------------------
    td = extract_training_data(samples, "cam2", model.train_params_, model.axis_scale_, model.vertical_floor_, model.radius_rules_)
    seqs = dict(sorted(td.primitives.items()))
    n_states = {k: model.hmms_.models_[k].n_states for k in seqs}
    n_iter = 10
    t0 = time.perf_counter()
    TiedMixtureHMMSet.fit(seqs, n_states=n_states, n_codebook=model.train_params_.n_codebook, n_symbols=model.hmms_.n_symbols,
                          max_jump=model.train_params_.max_jump, n_iter=n_iter, tol=0.0, seed=0)
    t_ours = time.perf_counter() - t0
    n_frames = sum(len(x) for v in seqs.values() for x, _ in v)
    print(f"Baum-Welch (ours, tied codebook K={model.train_params_.n_codebook}, {len(seqs)} models, {n_frames} frames, {n_iter} iterations): {t_ours:.3f} s")
    try:
        from hmmlearn.hmm import GaussianHMM
    except ImportError:
        print("hmmlearn not installed (pip install hmmlearn): no comparison")
        return
    import warnings

    warnings.filterwarnings("ignore")
    t0 = time.perf_counter()
    for name, segs in seqs.items():
        X = np.concatenate([x for x, _ in segs])
        lengths = [len(x) for x, _ in segs]
        S = n_states[name]
        hmm = GaussianHMM(n_components=S, covariance_type="diag", n_iter=n_iter, tol=0.0, init_params="mc", params="stmc", random_state=0)
        A = np.triu(np.tril(np.ones((S, S)), 1))  # same left-right structure
        hmm.transmat_ = A / A.sum(axis=1, keepdims=True)
        hmm.startprob_ = np.eye(S)[0]
        hmm.fit(X, lengths)
    t_hl = time.perf_counter() - t0
    print(f"Baum-Welch (hmmlearn GaussianHMM, diag, same models/states/iterations): {t_hl:.3f} s -> ours/hmmlearn time ratio {t_ours / t_hl:.2f}")


if __name__ == "__main__":
    main()
