"""Speed of this checkout against an earlier revision, side by side on the same machine.

    python bench/compare_revisions.py tabletop --old c0cba4e [--rounds 4]
    python bench/compare_revisions.py hand --old c0cba4e [--rounds 4]

A shared machine's speed moves by tens of percent within minutes, so one
benchmark run of each code says little.  This checks the earlier revision
out into a temporary git worktree and runs the same benchmark in both trees
alternately, each in a fresh process, ``--rounds`` times:

- ``tabletop``: ``bench/bench_tabletop.py``, its recognition frames/s;
- ``hand``: ``bench/bench_vision.py``'s hand part (``bench_hand(300)``), the
  tracking frames/s (step + backward pass + joint path).

It prints every run, the best of each tree and their ratio (the best run
is the one least slowed by the machine's other load).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

BENCHES = {
    "tabletop": ([sys.executable, "bench/bench_tabletop.py"], re.compile(r"recognition: .*?([\d,]+) frames/s")),
    "hand": ([sys.executable, "-c", "import sys; sys.path.insert(0, 'bench'); import bench_vision; bench_vision.bench_hand(300)"],
             re.compile(r"measured  step \+ backward pass \+ joint path .*?([\d,]+) frames/s")),
}


def run_once(tree: Path, what: str) -> float:
    """One run of the benchmark ``what`` in ``tree``: its frames/s."""
    cmd, pattern = BENCHES[what]
    env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1"}
    out = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    m = pattern.search(out.stdout)
    if out.returncode or m is None:
        raise RuntimeError(f"{what} benchmark failed in {tree} (exit {out.returncode}):\n{out.stdout[-2000:]}{out.stderr[-2000:]}")
    return float(m.group(1).replace(",", ""))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=sorted(BENCHES))
    ap.add_argument("--old", required=True, help="the git revision to compare with (e.g. a commit id)")
    ap.add_argument("--rounds", type=int, default=4)
    args = ap.parse_args()
    if args.rounds < 1:
        ap.error("--rounds must be at least 1")
    with tempfile.TemporaryDirectory(prefix="actrec-old-") as tmp:
        old = Path(tmp) / "tree"
        made = subprocess.run(["git", "worktree", "add", "--detach", str(old), args.old], cwd=ROOT, capture_output=True, text=True)
        if made.returncode:
            print(f"cannot check out --old {args.old!r}: {made.stderr.strip()}", file=sys.stderr)
            return 2
        try:
            runs: dict[str, list[float]] = {"new": [], "old": []}
            for r in range(args.rounds):
                for name, tree in (("new", ROOT), ("old", old)):
                    runs[name].append(run_once(tree, args.what))
                print(f"round {r + 1}: this checkout {runs['new'][-1]:,.0f}  {args.old} {runs['old'][-1]:,.0f} frames/s", flush=True)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(old)], cwd=ROOT, capture_output=True)
    best_new, best_old = max(runs["new"]), max(runs["old"])
    print(f"{args.what}: best of {args.rounds}: this checkout {best_new:,.0f}, {args.old} {best_old:,.0f} frames/s -> {best_new / best_old:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
