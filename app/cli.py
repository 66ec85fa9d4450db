"""The ``actrec`` command line (shared/spec/formats.md §5).

Every command prints one clear line and exits non-zero on bad input.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path
from typing import Optional, Sequence

os.environ.setdefault("RERUN_ANALYTICS", "false")

from core.formats import FormatError, Result, find_packages, open_package, read_annotations, write_result  # noqa: E402
from core.progress import progress  # noqa: E402


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


def _load_labeled(data: Path, annotations: Path, scenario: str, workdir: Path, include: Optional[list[str]] = None):
    """Labeled packages of one scenario; zipped ones are extracted under ``workdir``."""
    import fnmatch

    samples = []
    for p in find_packages(data):
        pkg = open_package(p, workdir)
        if pkg.scenario != scenario or (include and not any(fnmatch.fnmatch(pkg.id, pat) for pat in include)):
            continue
        ann_file = annotations / f"{pkg.id}.json"
        if ann_file.is_file():
            ann = read_annotations(ann_file, pkg.meta.frame_count)
        elif pkg.annotations is not None:
            ann = pkg.annotations
        else:
            continue
        samples.append((pkg, ann))
    if not samples:
        only = f" among sequences matching {', '.join(include)}" if include else ""
        raise CliError(f"no {scenario} package under {data} has ground truth in {annotations}{only}")
    return samples


def cmd_simulate(args: argparse.Namespace) -> int:
    if args.scenario == "tabletop":
        from core.sim.tabletop import simulate_dataset
    else:
        from core.sim.workcell import simulate_dataset
    out = Path(args.out)
    extra: dict = {"small": True} if args.small else {}
    if args.image_size is not None:
        if args.scenario != "tabletop":
            raise CliError("--image-size: only the tabletop cameras can be rendered at another size (the workcell rig is 640x480)")
        from core.sim.tabletop import parse_image_size

        try:
            extra["image_size"] = parse_image_size(args.image_size)
        except ValueError as e:
            raise CliError(f"--image-size {args.image_size!r}: {e}") from None
    written = simulate_dataset(out, seed=args.seed, video=not args.no_video, **extra)
    print(f"wrote {len(written)} {args.scenario} packages to {out} (ground truth in {out / 'annotations'})")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from core.recognizer import recognizer_class

    cls = recognizer_class(args.scenario)
    with tempfile.TemporaryDirectory(prefix="actrec-train-") as workdir:
        samples = _load_labeled(Path(args.data), Path(args.annotations), args.scenario, Path(workdir), args.include)
        try:
            model = cls.fit(samples, camera=args.camera)
        except ValueError as e:
            raise CliError(str(e)) from None
    model.save(args.out)
    print(f"trained {args.scenario} model on {len(samples)} sequences -> {args.out}")
    return 0


def _parse_params(items: Optional[list[str]]) -> dict:
    params: dict = {}
    for item in items or []:
        if "=" not in item:
            raise CliError(f"--param {item!r}: expected NAME=VALUE")
        k, v = item.split("=", 1)
        for conv in (int, float):
            try:
                params[k] = conv(v)
                break
            except ValueError:
                continue
        else:
            params[k] = {"true": True, "false": False}.get(v.lower(), v)
    return params


def cmd_recognize(args: argparse.Namespace) -> int:
    from core.recognizer import load_model

    model = load_model(args.model)
    params = _parse_params(args.param)
    paths = [q for p in args.packages for q in find_packages(p)]
    with tempfile.TemporaryDirectory(prefix="actrec-rec-") as workdir:
        return _recognize_paths(model, params, paths, Path(workdir), args)


def _recognize_paths(model, params: dict, paths: list[Path], workdir: Path, args: argparse.Namespace) -> int:
    jobs: list[tuple] = []
    for p in paths:
        pkg = open_package(p, workdir)
        if pkg.scenario != model.scenario:
            raise CliError(f"{p}: a {pkg.scenario} package cannot be recognised with a {model.scenario} model")
        if not pkg.has_observations:
            from core.vision.pipeline import detect_observations

            pkg = detect_observations(pkg)
        if model.scenario == "tabletop":
            cams = pkg.meta.camera_ids if args.camera in (None, "all") else [args.camera]
            for c in cams:
                if c not in pkg.meta.camera_ids:
                    raise CliError(f"{p}: unknown camera {c!r} (cameras: {', '.join(pkg.meta.camera_ids)})")
                jobs.append((pkg, c))
        else:
            jobs.append((pkg, None))
    single = len(jobs) == 1 and not (model.scenario == "tabletop" and args.camera == "all")
    out = Path(args.out)
    if args.rrd and not single:
        raise CliError("--rrd needs exactly one package and one camera")
    for pkg, cam in progress(jobs, desc="recognize"):
        if args.rrd:
            from app.rerun_sink import record_run

            result = record_run(model, pkg, cam, params, rrd_path=Path(args.rrd))
        else:
            result = model.recognize(pkg, cam, **params)
        target = out if single else out / (f"{pkg.id}.{cam}.json" if cam else f"{pkg.id}.json")
        write_result(target, result)
    print(f"wrote {len(jobs)} result{'s' if len(jobs) != 1 else ''} to {out}")
    return 0


class _FixedFps(dict):
    """One frame rate for every sequence (``evaluate --fps``)."""

    def __init__(self, fps: float):
        super().__init__()
        self.fps = fps

    def get(self, key, default=None):
        return self.fps


def cmd_evaluate(args: argparse.Namespace) -> int:
    from core.evaluation import evaluate_paths, format_report

    fps: dict[str, float] = {}
    if args.data:
        from core.formats import read_sequence_meta

        for pkg in find_packages(Path(args.data)):
            if (pkg / "sequence.json").is_file():
                meta = read_sequence_meta(pkg / "sequence.json")
                fps[meta.id] = meta.fps
    if args.fps:
        fps = _FixedFps(args.fps)
    report = evaluate_paths([Path(p) for p in args.results], Path(args.annotations), fps)
    if args.json:
        import json

        print(json.dumps(report, indent=1))
    else:
        print(format_report(report))
    return 0


def cmd_experiment(args: argparse.Namespace) -> int:
    if args.scenario == "tabletop":
        from core.tabletop.experiment import run_experiment
    else:
        from core.workcell.experiment import run_experiment
    run_experiment(out_dir=Path(args.out), seed=args.seed, data=Path(args.data) if args.data else None, quick=args.quick)
    return 0


def cmd_detect(args: argparse.Namespace) -> int:
    from core.vision.pipeline import detect_package

    out = detect_package(Path(args.package), Path(args.out), fuse_views=not args.no_fuse_views)
    print(f"wrote observations to {out}")
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    from app.server import serve

    serve(host=args.host, port=args.port, data_dir=Path(args.data) if args.data else None, token=args.token)
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from app.demo import run_demo

    run_demo(host=args.host, port=args.port, data_dir=Path(args.data) if args.data else None, seed=args.seed)
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="actrec", description="Manipulative action recognition from hand trajectories (Li et al.; Hahn et al.).")
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("simulate", help="write a simulated dataset of sequence packages with ground truth")
    p.add_argument("scenario", choices=["tabletop", "workcell"])
    p.add_argument("--out", required=True)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--no-video", action="store_true", help="observations only, no rendered video")
    p.add_argument("--small", action="store_true", help="a few sequences instead of the paper-sized dataset")
    p.add_argument("--image-size", default=None, metavar="WxH",
                   help="tabletop: the cameras' image size (default 320x240, Li et al.'s; 4:3, same field of view)")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("train", help="learn a model from labeled packages")
    p.add_argument("scenario", choices=["tabletop", "workcell"])
    p.add_argument("--data", required=True)
    p.add_argument("--annotations", required=True)
    p.add_argument("--camera", default=None, help="tabletop: the camera to learn from")
    p.add_argument("--include", action="append", metavar="PATTERN", help="train only on sequence ids matching this glob (repeatable), e.g. 'workcell-train-*'")
    p.add_argument("--out", required=True)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("recognize", help="recognise packages and write result JSON")
    p.add_argument("packages", nargs="+")
    p.add_argument("--model", required=True)
    p.add_argument("--camera", default=None, help="tabletop: a camera id or 'all' (default)")
    p.add_argument("--out", required=True)
    p.add_argument("--rrd", default=None, help="also record the run into this .rrd file")
    p.add_argument("--param", action="append", help="recogniser parameter NAME=VALUE (e.g. N=1000, scaling=false)")
    p.set_defaults(func=cmd_recognize)

    p = sub.add_parser("evaluate", help="score results against ground truth (formats.md §4)")
    p.add_argument("--results", nargs="+", required=True)
    p.add_argument("--annotations", required=True)
    p.add_argument("--json", action="store_true")
    p.add_argument("--data", default=None, help="the packages, to read each sequence's fps for delays in ms")
    p.add_argument("--fps", type=float, default=None, help="frame rate for delays in ms (default: from --data, else the paper's)")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("experiment", help="reproduce a paper's experiment and write docs/results/<scenario>.md")
    p.add_argument("scenario", choices=["tabletop", "workcell"])
    p.add_argument("--out", default="docs/results")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--data", default=None, help="use this simulated dataset instead of simulating one")
    p.add_argument("--quick", action="store_true", help="a small version for tests")
    p.set_defaults(func=cmd_experiment)

    p = sub.add_parser("detect", help="run the vision front end on a package's video and write its observations")
    p.add_argument("package")
    p.add_argument("--out", required=True)
    p.add_argument("--no-fuse-views", action="store_true",
                   help="tabletop: keep each camera's hand track as tracked (by default calibrated views correct each other's)")
    p.set_defaults(func=cmd_detect)

    for name, func, hlp in (("serve", cmd_serve, "the web app"), ("demo", cmd_demo, "simulate a demo set, train, and serve it")):
        p = sub.add_parser(name, help=hlp)
        p.add_argument("--host", default="127.0.0.1")
        p.add_argument("--port", type=int, default=8000)
        p.add_argument("--data", default=None, help="data directory")
        if name == "serve":
            p.add_argument("--token", default=None, help="write token (required for a non-loopback --host)")
        else:
            p.add_argument("--seed", type=int, default=1)
        p.set_defaults(func=func)
    return ap


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (CliError, FormatError, KeyError) as e:
        msg = e.args[0] if isinstance(e, KeyError) and e.args else str(e)
        print(f"actrec {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
