"""Speed of the workcell recogniser (Hahn et al.): frames per second at N = 500, W = 8 on one core.

    nice python bench/bench_workcell.py [--seed 1] [--repeats 3] [--loop-frames 15]

1. Simulates the default workcell dataset (no video), trains on the teacher
   sequences and recognises one test sequence ``--repeats`` times; prints the
   best frames/s (process CPU time and wall time; BLAS limited to one thread).
2. Times the level-2 update (the particle weights: Horn normalisation + LDT
   against every reference of each particle's state) for the particle sets
   and windows of ``--loop-frames`` recorded frames, once vectorised
   (:meth:`ReferenceBank.match_cells` over the occupied cells) and once as a
   plain per-particle Python loop (:meth:`ReferenceBank.match_loop`: Horn via
   core.geometry.absolute_orientation, the LDT dynamic programme), and prints
   the ratio -- both for the update alone and for a whole frame.

The paper's Matlab implementation ran about 1 frame/s on a Core 2 Duo.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.formats import load_package, read_annotations  # noqa: E402
from core.sim.workcell import simulate_dataset  # noqa: E402
from core.workcell.recognizer import WorkcellRecognizer, observation_probability, observation_probability_loop  # noqa: E402
from core.workcell.reference import ReferenceBank  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--loop-frames", type=int, default=15)
    ap.add_argument("--sequence", default=None, help="test sequence id (default: the first test sequence)")
    ap.add_argument("--param", action="append", default=[], help="recogniser parameter NAME=VALUE, e.g. horn_squarings=7")
    args = ap.parse_args()

    data = Path(tempfile.mkdtemp(prefix="bench-workcell-"))
    simulate_dataset(data, seed=args.seed, video=False)
    manifest = json.loads((data / "manifest.json").read_text())
    ids = {s["split"]: [] for s in manifest["sequences"]}
    for s in manifest["sequences"]:
        ids[s["split"]].append(s["id"])

    def sample(i: str):
        pkg = load_package(data / i)
        return pkg, read_annotations(data / "annotations" / f"{i}.json", pkg.meta.frame_count)

    model = WorkcellRecognizer.fit([sample(i) for i in ids["train"]], **dict(p.split("=", 1) for p in args.param))
    pkg, _ = sample(args.sequence or ids["test"][0])
    params = model.params
    print(f"workcell bench: sequence {pkg.id}, {pkg.meta.frame_count} frames, N={params.N}, M={params.M}, W={params.W}, "
          f"{len(model.states_)} states x {sum(len(r) for r in model.references_) // len(model.states_)} references x {len(params.time_scales)} time scales")

    # 1. whole recognition, vectorised
    list(model.run(pkg))  # warm-up: LDT tables, caches
    best_cpu = best_wall = 0.0
    traces = None
    for _ in range(args.repeats):
        t_wall, t_cpu = time.perf_counter(), time.process_time()
        traces = list(model.run(pkg))
        cpu, wall = time.process_time() - t_cpu, time.perf_counter() - t_wall
        best_cpu = max(best_cpu, len(traces) / cpu)
        best_wall = max(best_wall, len(traces) / wall)
    frame_cpu_s = 1.0 / best_cpu
    print(f"recognition: {best_cpu:.0f} frames/s (CPU time), {best_wall:.0f} frames/s (wall), best of {args.repeats}; target >= 1400")

    # 2. level-2 update: vectorised vs per-particle loop on the same recorded particle sets
    bank = ReferenceBank(model.references_, params.W, params.phase_bins, params.time_scales, params.scale_floor,
                         frame_ratio=pkg.meta.fps / model.fps_, horn_squarings=params.horn_squarings, horn_refine=params.horn_refine)
    frames = [tr for tr in traces if tr.window is not None][:: max(1, len(traces) // max(1, args.loop_frames))][: args.loop_frames]
    class_of_state = model._class_of_state()
    t_vec = t_loop = 0.0
    worst = mean_diff = 0.0
    for tr in frames:
        state, phase, window = tr.particles.state, tr.particles.phase, tr.window
        d_state = np.array([tr.d_output[c] for c in model.class_names])[class_of_state]
        t0 = time.process_time()
        for _ in range(20):
            vec, _ = observation_probability(bank, window, state, phase, d_state, params)
        t_vec += (time.process_time() - t0) / 20
        t0 = time.process_time()
        loop, _ = observation_probability_loop(bank, window, state, phase, d_state, params)
        t_loop += time.process_time() - t0
        differs = np.abs(loop - vec) > 1e-9
        worst = max(worst, float(np.mean(differs)))
        mean_diff += float(np.mean(differs)) / len(frames)
    n = len(frames)
    t_vec, t_loop = t_vec / n, t_loop / n
    loop_frame_s = frame_cpu_s - t_vec + t_loop
    print(f"level-2 update per frame: vectorised {t_vec * 1e3:.3f} ms, per-particle loop {t_loop * 1e3:.1f} ms -> ratio {t_loop / t_vec:.0f}x "
          f"(over {n} frames)")
    print(f"agreement: {100 * (1 - mean_diff):.1f} % of particle weights identical on average (worst frame {100 * (1 - worst):.1f} %); "
          f"the rest differ by LDT steps where the batched Horn eigenvector (repeated squaring) and eigh pick different rotations")
    print(f"whole frame: vectorised {frame_cpu_s * 1e3:.3f} ms ({best_cpu:.0f} frames/s), with the loop {loop_frame_s * 1e3:.1f} ms "
          f"({1.0 / loop_frame_s:.1f} frames/s) -> ratio {loop_frame_s / frame_cpu_s:.0f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
