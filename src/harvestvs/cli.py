"""The ``harvestvs`` command line: one thin function per command over a testable library call.

harvestvs scene      --seed N --out DIR [--export-xml PATH]
harvestvs run        [CONFIG] [--set key=value ...] [--controller --motion --seed --duration] --out DIR [--video]
harvestvs plot       RUN_DIR | REPRODUCE_DIR
harvestvs reproduce  [CONFIG] --out DIR [--seeds N] [--duration S] [--workers W]
harvestvs sweep      CONFIG --out DIR (--grid key=v1,v2 ... | --random N --param key=lo:hi ...) [--backend local|ray]
harvestvs view       [CONFIG]
harvestvs dataset    --split train|test|orchard --scenes N --seed S --out DIR
harvestvs eval-detector --detector classical|yolo --split test|orchard --scenes N --seed S --out DIR
harvestvs train-detector --data DIR --out DIR [--epochs N --imgsz S]   (needs the train extra)
harvestvs config     [CONFIG] [--set key=value ...] [--harvest] [--dump] [--grep TEXT]
harvestvs report     [MANIFEST] [--run] [--only NAME]
harvestvs drive      [CONFIG] --arm sim|ur:ADDRESS [--mode torque|velocity] --camera sim|realsense[:S1,S2]|file:REC.db3
                     [--dry-run] [--record REC.db3] [--rerun FILE.rrd] [--inject FAULT@T] --out DIR
harvestvs rerun      RUN_DIR [--out FILE.rrd]
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

import harvestvs

log = logging.getLogger("harvestvs")

EXIT_FAILED_RUNS = 1
"""Some runs of a batch failed (each has ``error.txt``); the others finished and are summarized."""
EXIT_USAGE = 2
"""Bad input: a config key, a flag, a path. One line on stderr."""
EXIT_RENDER = 3
"""No rendering backend or no display."""
EXIT_HARDWARE = 4
"""A device that does not answer (no UR controller, no camera, not a recording). One line on stderr."""
EXIT_INTERNAL = 70
"""A bug: one line on stderr, the traceback with -v."""
EXIT_INTERRUPTED = 130


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``harvestvs run: error: argument --seed: ...``) and exit code 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _number(kind: type, lo: float | None = None, hi: float | None = None, lo_open: bool = False) -> Any:
    """argparse ``type=`` for a finite int/float flag in a range."""

    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"must be {'an integer' if kind is int else 'a number'}, got {text!r}"
            ) from None
        bounds: dict[str, Any] = {"gt" if lo_open else "ge": lo, "le": hi}
        from harvestvs.validation import Bounds

        reason = Bounds(**bounds).check(value, shown=repr(text))
        if reason:
            raise argparse.ArgumentTypeError(reason)
        return value

    parse.__name__ = kind.__name__  # argparse names the type in its messages
    return parse


def cmd_scene(args: argparse.Namespace) -> int:
    """Build the orchard and write a PNG per camera (plus depth) and optionally the compiled XML."""
    import numpy as np

    from harvestvs.batches.rundir import RunDirError
    from harvestvs.io import atomic_write_bytes, write_png
    from harvestvs.sim.config import SceneConfig
    from harvestvs.sim.render import Renderer
    from harvestvs.sim.scene import build_orchard

    cfg = SceneConfig(seed=args.seed, apples_per_tree=args.apples_per_tree)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise RunDirError(f"{out}: exists and is not a directory")
    xml = Path(args.export_xml) if args.export_xml else None
    if xml is not None and (xml.is_dir() or str(args.export_xml).endswith(("/", "\\"))):
        raise RunDirError(f"--export-xml {xml}: is a directory; give a file name (e.g. {xml / 'orchard.xml'})")
    orchard = build_orchard(cfg)
    data = orchard.make_data()
    if args.settle > 0:
        from harvestvs.sim.holding import hold_arms

        hold_arms(orchard, data, duration=args.settle)
    out.mkdir(parents=True, exist_ok=True)
    if xml is not None:
        # the model comes from MjSpec, not an XML file, so mj_saveLastXML has nothing to save: the
        # spec writes the same compiled model (meshes inline) and it reloads with MjModel.from_xml_path
        atomic_write_bytes(xml, orchard.spec.to_xml().encode())
        print(f"wrote {xml}")
    with Renderer(orchard.model) as renderer:
        for name in orchard.cameras:
            frame = renderer.render(data, name, depth=True)
            write_png(out / f"{name}.png", frame.rgb)
            if name != "overview":
                d = frame.depth
                lo, hi = float(d.min()), 3.0  # near = white, 3 m and beyond = black
                img = (255 * (1.0 - np.clip((d - lo) / max(hi - lo, 1e-6), 0, 1))).astype(np.uint8)
                write_png(out / f"{name}_depth.png", img)
                np.save(out / f"{name}_depth.npy", frame.depth)
    print(f"wrote {len(orchard.cameras)} camera views of seed {cfg.layout_seed} to {out}")
    return 0


def _base_dict(config: str | None) -> tuple[dict[str, Any], str]:
    from harvestvs.config import read_toml

    if config is None:
        return {}, "<defaults>"
    return read_toml(config), str(config)


def _split_tables(data: dict[str, Any], where: str) -> tuple[dict[str, Any], dict[str, Any], Any]:
    """A config file is a run template plus optional ``[reproduce]`` and ``[sweep]`` tables: split them,
    checking the extra tables' keys (so ``[reproduce] sedes = 3`` in any file is an error, not ignored)."""
    from harvestvs.config import ConfigError, from_dict
    from harvestvs.studies.reproduce import ReproduceConfig
    from harvestvs.studies.sweep import spec_from_table

    data = dict(data)
    rep = data.pop("reproduce", {})
    if not isinstance(rep, dict):
        raise ConfigError(f"{where}: 'reproduce' must be a table, got {rep!r}")
    if "run" in rep:
        raise ConfigError(
            f"{where}: unknown key 'reproduce.run' (the run template is the file's top-level keys and tables)"
        )
    from_dict(ReproduceConfig, rep, where, prefix="reproduce.")
    sweep = data.pop("sweep", None)
    spec = spec_from_table(sweep, where) if sweep is not None else None
    return data, rep, spec


def _run_config(args: argparse.Namespace) -> Any:
    from harvestvs.config import ConfigError, apply_overrides, from_dict, toml_value
    from harvestvs.trials.closed_loop import RunConfig
    from harvestvs.trials.harvest import is_harvest

    base, where = _base_dict(args.config)
    if is_harvest(base):
        raise ConfigError(
            f"{where}: a harvest config (it has a [pick] table or stops): run it with `harvestvs harvest {where}`"
        )
    base, _, _ = _split_tables(base, where)  # a reproduce or sweep file is also a valid run template
    sets = []
    for flag, key in (
        ("controller", "controller"),
        ("seed", "seed"),
        ("duration", "duration"),
        ("trajectory", "trajectory"),
    ):
        if getattr(args, flag, None) is not None:
            sets.append(f"{key}={toml_value(getattr(args, flag))}")
    if getattr(args, "motion", None) is not None:
        sets.append(f"motion.kind={toml_value(args.motion)}")
    data = apply_overrides(base, sets + list(args.set or []), where)
    return from_dict(RunConfig, data, where)


def cmd_run(args: argparse.Namespace) -> int:
    """One closed-loop run: DIR/config.json and config.toml first, then trajectory.npz, figures, metrics.json last."""
    from tqdm import tqdm

    from harvestvs.batches.rundir import locked, prepare, write_config, write_metrics, write_series
    from harvestvs.trials.closed_loop import run_closed_loop
    from harvestvs.trials.plots import run_figures
    from harvestvs.trials.results import HEADLINE_METRICS

    cfg = _run_config(args)
    _announce_compile()
    with locked(Path(args.out)) as out:
        prepare(out)
        write_config(out, cfg, {"source": args.config})
        label = f"{cfg.controller}/{cfg.motion.kind}/seed {cfg.seed}"
        with tqdm(
            total=100, desc=label, unit="%", disable=args.quiet, bar_format="{l_bar}{bar}| {elapsed}<{remaining}"
        ) as bar:

            def progress(frac: float) -> None:
                bar.update(round(100 * frac) - bar.n)

            grab = _ImageGrab(cfg) if args.rerun else None
            result = run_closed_loop(
                cfg, progress, video=out / "run.mp4" if args.video else None, video_fps=args.video_fps,
                hook=grab,
            )  # fmt: skip
        write_series(out, result)
        if grab is not None:
            from harvestvs.cli_drive import log_run_series

            grab.close()
            t0 = time.perf_counter()
            log_run_series(cfg, result.series, Path(args.rerun), grab.images)
            spent = grab.seconds + time.perf_counter() - t0
            size = Path(args.rerun).stat().st_size / 1e6
            print(
                f"wrote {args.rerun} ({size:.1f} MB; logging added {spent:.1f} s to a {result.metrics['wall_time_s']:.1f} s run)"
            )
        run_figures(result.series, out / "figures", f"{cfg.controller}, {cfg.motion.kind}")
        write_metrics(out, result)
    print(json.dumps({k: result.metrics[k] for k in HEADLINE_METRICS}, indent=1))
    print(
        f"wrote {out}/ (config.json, config.toml, trajectory.npz, figures/, metrics.json{', run.mp4' if args.video else ''})"
    )
    return 0


class _ImageGrab:
    """``run --rerun``: both cameras' frames at ``hz`` while the run goes (the run's hook), for the recording."""

    def __init__(self, cfg: Any, hz: float = 5.0) -> None:
        self.cfg, self.period, self.next = cfg, 1.0 / hz, 0.0
        self.images: list[tuple[float, str, Any, Any]] = []
        self.renderers: list[Any] = []
        self.seconds = 0.0

    def __call__(self, orchard: Any, data: Any, t: float, y_d: Any) -> None:
        if t + 1e-9 < self.next:
            return
        t0 = time.perf_counter()
        self.next += self.period
        if not self.renderers:
            from harvestvs.sim.config import eih_cam
            from harvestvs.sim.render import SensorRenderer

            self.renderers = [
                SensorRenderer(orchard.model, eih_cam(self.cfg.scene.target_arm)),
                SensorRenderer(orchard.model, "fixed_cam"),
            ]
        for cam, r in zip(("eih", "fixed"), self.renderers, strict=True):
            self.images.append((t, cam, r.render(data).rgb, None))
        self.seconds += time.perf_counter() - t0

    def close(self) -> None:
        for r in self.renderers:
            r.close()
        self.renderers.clear()


def _harvest_config(args: argparse.Namespace) -> Any:
    from harvestvs.config import apply_overrides, from_dict, toml_value
    from harvestvs.trials.harvest import HarvestConfig

    base, where = _base_dict(args.config)
    sets = [
        f"{k}={toml_value(getattr(args, k))}" for k in ("controller", "seed", "stops") if getattr(args, k) is not None
    ]
    return from_dict(HarvestConfig, apply_overrides(base, sets + list(args.set or []), where), where)


def cmd_config(args: argparse.Namespace) -> int:
    """Every key of a run (or, with ``--harvest`` or a harvest file, a harvest): default, range, unit, meaning; or
    with ``--dump`` the complete TOML of the config given (defaults, file and ``--set`` applied)."""
    from harvestvs import keys
    from harvestvs.trials.harvest import is_harvest

    base, _ = _base_dict(args.config)
    harvest = args.harvest or is_harvest(base)
    if harvest:
        for flag in ("controller", "seed", "stops"):
            setattr(args, flag, None)
        cfg = _harvest_config(args)
    else:
        for flag in ("controller", "seed", "duration", "trajectory", "motion"):
            setattr(args, flag, None)
        cfg = _run_config(args)
    if args.dump:
        print(keys.commented_toml(cfg), end="")
        return 0
    items = keys.leaves(type(cfg), cfg)
    if args.grep:
        items = [leaf for leaf in items if args.grep in leaf.key]
    print(keys.table(items), end="")
    print(f"\n{len(items)} keys ({'harvest' if harvest else 'run'}); `--dump` writes them as a TOML file")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    """The docs' measured tables from run directories (``--run``: run the studies that have not finished first)."""
    from harvestvs.studies import report

    m = report.load_manifest(args.manifest)
    if args.only is not None and args.only not in {s.name for s in m.studies}:
        raise ValueError(f"{args.manifest}: no study named {args.only!r} ({', '.join(s.name for s in m.studies)})")
    if args.run:
        failed = report.run_missing(m, main, args.only)
        if failed:
            print(f"harvestvs report: studies that did not finish: {', '.join(failed)}", file=sys.stderr)
    page, n = report.write_page(m)
    print(
        f"wrote {page} ({n} of {len(m.studies)} studies measured)"
        + (f" and the headline of {m.readme}" if m.readme else "")
    )
    return 0 if n == len(m.studies) or not args.run else EXIT_FAILED_RUNS


def cmd_harvest(args: argparse.Namespace) -> int:
    """A harvest episode with both arms: DIR/config first, then series, tables, figures, metrics.json last."""
    from tqdm import tqdm

    from harvestvs.batches.harvest_dir import finished_with, write_config, write_result
    from harvestvs.batches.rundir import locked, prepare
    from harvestvs.trials.harvest import run_harvest

    cfg = _harvest_config(args)
    with locked(Path(args.out)) as out:
        if not args.force and finished_with(out, cfg):
            print(f"{out}/ already holds this finished episode (metrics.json); --force runs it again")
            return 0
        prepare(out)
        write_config(out, cfg, args.config)
        _announce_compile()
        label = f"harvest {cfg.controller}/{cfg.sensor.source}/seed {cfg.seed}"
        with tqdm(total=100, desc=label, unit="%", disable=args.quiet,
                  bar_format="{l_bar}{bar}| {elapsed}<{remaining}") as bar:  # fmt: skip

            def progress(frac: float) -> None:
                bar.update(round(100 * frac) - bar.n)

            result = run_harvest(cfg, progress, video=out / "harvest.mp4" if args.video else None,
                                 video_fps=args.video_fps)  # fmt: skip
        write_result(out, result)
    m = result.metrics
    keys = ("apples_in_reach", "apples_attempted", "apples_harvested", "success_rate", "success_of_in_reach",
            "cycle_time_s_mean", "failures", "collisions_total", "dropped_outside_bin", "episode_sim_s", "wall_time_s",
            "realtime_factor")  # fmt: skip
    print(json.dumps({k: m[k] for k in keys}, indent=1))
    print(f"wrote {out}/ (config, trajectory.npz, events.csv, timeline.csv, collisions.csv, figures/, metrics.json"
          f"{', harvest.mp4' if args.video else ''})")  # fmt: skip
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    """Redraw figures from saved data (a run directory or a reproduce directory)."""
    from harvestvs.batches.rundir import RunDirError, load_config, load_series
    from harvestvs.trials.plots import comparison_figures, run_figures

    root = Path(args.run_dir)
    if not root.is_dir():
        raise RunDirError(f"{root}: not a directory")
    if (root / "trajectory.npz").exists():
        run = load_config(root).get("run", {})
        motion = run.get("motion", {})
        label = f"{run.get('controller', '')}, {motion.get('kind', '') if isinstance(motion, dict) else ''}".strip(", ")
        paths = run_figures(load_series(root), root / "figures", label)
    elif (root / "results.csv").is_file() and (root / "sweep.json").is_file():
        paths = [_sweep_figure(root)]
    elif (root / "runs").is_dir():
        paths = []
        for motion in ("circle", "rectangle", "static"):
            hy = sorted((root / "runs").glob(f"{motion}_hybrid_s*"))
            re = sorted((root / "runs").glob(f"{motion}_reference_s*"))
            if hy and re:
                paths += comparison_figures(load_series(hy[0]), load_series(re[0]), motion, root / "figures")
        if not paths:
            raise RunDirError(f"{root}/runs: no finished hybrid and reference runs of one motion to compare")
    else:
        raise RunDirError(f"{root}: neither a run directory (trajectory.npz) nor a reproduce directory (runs/)")
    for p in paths:
        print(p)
    return 0


def _sweep_figure(root: Path) -> Path:
    """The robustness figure of a one-at-a-time sweep, from its results.csv (no re-simulation)."""
    import csv

    from harvestvs.batches.rundir import RunDirError
    from harvestvs.trials.plots import line_keys, robustness

    try:
        spec = json.loads((root / "sweep.json").read_text())
        with open(root / "results.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, csv.Error) as err:
        raise RunDirError(f"{root}: unreadable sweep results ({err})") from err
    oat = spec.get("oat") if isinstance(spec, dict) else None
    if not oat:
        raise RunDirError(f"{root}/sweep.json: not a one-at-a-time sweep (no 'oat' axes) - nothing to draw")
    grid = spec.get("grid")
    return robustness(
        rows, oat, root / "figures" / "robustness.png", lines=line_keys(grid if isinstance(grid, dict) else {})
    )


def _interrupted(what: str, done: int, out: Path) -> int:
    print(
        f"harvestvs {what}: interrupted; {done} finished runs kept, partial summary in {out}/; "
        "the same command resumes",
        file=sys.stderr,
    )
    return EXIT_INTERRUPTED


def _failed(what: str, err: Any) -> int:
    """A batch whose runs partly failed: one line per failed run (at most 10), then where the rest is."""
    lines = [f"harvestvs {what}: {len(err.failures)} of {len(err.results) + len(err.failures)} runs failed:"]
    items = sorted(err.failures.items())
    lines += [f"  {name}: {why}" for name, why in items[:10]]
    if len(items) > 10:
        lines.append(f"  ... and {len(items) - 10} more")
    lines.append(
        f"  reasons and tracebacks in {err.root}/NAME/error.txt; the finished runs are summarized; "
        "the same command retries the failed ones"
    )
    print("\n".join(lines), file=sys.stderr)
    return EXIT_FAILED_RUNS


def cmd_reproduce(args: argparse.Namespace) -> int:
    """Both motions x both controllers x N seeds, figures, summary.json and summary.md."""
    import dataclasses

    from tqdm import tqdm

    from harvestvs.batches.batch import BatchFailed, BatchInterrupted
    from harvestvs.config import ConfigError, apply_overrides, from_dict
    from harvestvs.studies.reproduce import ReproduceConfig, markdown_table, reproduce
    from harvestvs.trials.closed_loop import RunConfig
    from harvestvs.validation import FieldError

    base, where = _base_dict(args.config)
    base, rep, _ = _split_tables(base, where)
    rep_sets = [s.removeprefix("reproduce.") for s in args.set or [] if s.startswith("reproduce.")]
    sets = [s for s in args.set or [] if not s.startswith("reproduce.")]
    rep = apply_overrides(rep, rep_sets, where)
    if args.duration is not None:
        sets.append(f"duration={args.duration!r}")
    run = from_dict(RunConfig, apply_overrides(base, sets, where), where)
    rep_cfg = from_dict(ReproduceConfig, rep, where, prefix="reproduce.")
    changes: dict[str, Any] = {"run": run}
    if args.seeds is not None:
        changes["seeds"] = args.seeds
    if args.workers is not None:
        changes["workers"] = args.workers
    try:
        rep_cfg = dataclasses.replace(rep_cfg, **changes)
    except FieldError as err:
        raise ConfigError(f"reproduce: --{err.key.replace('_', '-')} {err.reason}") from err
    out = Path(args.out)
    jobs = rep_cfg.jobs()
    _announce_compile()
    with tqdm(total=len(jobs), desc="reproduce", unit="run", disable=args.quiet) as bar:

        def done(name: str, m: dict[str, Any]) -> None:
            rms = m.get("steady_rms_px")
            bar.set_postfix_str(f"{name}: {rms:.2f} px" if isinstance(rms, float) else name)
            bar.update(1)

        try:
            rows = reproduce(rep_cfg, out, on_done=done, on_failed=lambda name, why: bar.update(1))
        except BatchInterrupted as stop:
            bar.close()
            return _interrupted("reproduce", len(stop.results), out)
        except BatchFailed as err:
            bar.close()
            print((out / "summary.md").read_text())
            return _failed("reproduce", err)
    print(markdown_table(rows))
    print(f"wrote {out}/summary.json, summary.md, figures/ and runs/")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from harvestvs.batches.batch import BatchFailed, BatchInterrupted
    from harvestvs.config import ConfigError, read_toml
    from harvestvs.studies.sweep import SweepSpec, parse_grid, parse_ranges, run_sweep

    where = str(args.config)
    base, _, spec = _split_tables(read_toml(args.config), where)
    if args.grid and args.random:
        raise ConfigError("--grid and --random exclude each other: a sweep is a grid or a Monte-Carlo study")
    if args.param and not args.random:
        raise ConfigError("--param goes with --random N")
    if args.grid:
        spec = SweepSpec(grid=parse_grid(args.grid))
    if args.random:
        if not args.param:
            raise ConfigError("--random N needs at least one --param key=lo:hi")
        spec = SweepSpec(random=parse_ranges(args.param), n=args.random, seed=args.random_seed)
    if spec is None:
        raise ConfigError(f"{where}: no [sweep] table, and neither --grid nor --random given")
    trials = spec.trials()
    _announce_compile()
    with tqdm(total=len(trials), desc="sweep", unit="trial", disable=args.quiet) as bar:
        try:
            rows = run_sweep(base, spec, Path(args.out), where, args.backend, args.address, args.workers,
                             on_done=lambda n, m: bar.update(1), on_failed=lambda n, why: bar.update(1))  # fmt: skip
        except BatchInterrupted as stop:
            bar.close()
            return _interrupted("sweep", len(stop.results), Path(args.out))
        except BatchFailed as err:
            bar.close()
            print(f"{len(err.results)} finished and {len(err.failures)} failed trials in {args.out}/results.csv")
            return _failed("sweep", err)
    print(f"{len(rows)} trials in {args.out}/results.csv")
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    from harvestvs.trials.view import view

    cfg = _run_config(args)
    _announce_compile()
    view(cfg)
    return 0


def cmd_dataset(args: argparse.Namespace) -> int:
    """Render a labelled, domain-randomized dataset (YOLO layout, plus depth and 3-D truth)."""
    from tqdm import tqdm

    from harvestvs.studies.detector_eval import export_dataset

    out = Path(args.out)
    with tqdm(total=3 * args.scenes, desc=f"dataset {args.split}", unit="image", disable=args.quiet) as bar:
        n = export_dataset(
            out, args.split, args.scenes, args.seed, lambda k: bar.update(k - bar.n), orchard_look=args.orchard_look
        )
    print(f"wrote {n} {args.split} images to {out}/ (images/, labels/, depth/, truth/, dataset.yaml)")
    return 0


def cmd_eval_detector(args: argparse.Namespace) -> int:
    """Evaluate a detector on held-out rendered scenes: DIR/metrics.json, pr_curve.png, examples.png."""
    from tqdm import tqdm

    from harvestvs.studies.detector_eval import evaluate_detector

    out = Path(args.out)
    with tqdm(total=3 * args.scenes, desc=f"eval {args.detector}", unit="image", disable=args.quiet) as bar:
        res = evaluate_detector(
            args.detector, out, args.scenes, args.seed, lambda k: bar.update(k - bar.n), split=args.split
        )
    keys = ("map50", "map50_95", "precision", "recall", "iou_mean", "centre_error_mm_median", "fps", "n_truths")
    print(json.dumps({k: res[k] for k in keys}, indent=1))
    print(f"wrote {out}/ (metrics.json, pr_curve.png, examples.png)")
    return 0


def cmd_train_detector(args: argparse.Namespace) -> int:
    """Train YOLOv8n from scratch on a rendered dataset and export ONNX (the ``train`` extra)."""
    from harvestvs.studies.train_detector import train_detector

    onnx = train_detector(Path(args.data), Path(args.out), args.epochs, args.imgsz, args.batch, args.seed)
    print(f"wrote {onnx} (copy it to src/harvestvs/perception/models/ to make it the default)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="harvestvs", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"harvestvs {harvestvs.__version__}")
    p.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("scene", help="render the orchard digital twin from every camera")
    s.add_argument(
        "--seed", type=_number(int, 0, 2**31 - 1), default=0, help="scene seed (layout, apple shapes and colours)"
    )
    s.add_argument("--out", default="out/scene", help="output folder for the PNGs")
    s.add_argument("--export-xml", default=None, metavar="PATH", help="also write the compiled model as MJCF")
    s.add_argument("--apples-per-tree", type=_number(int, 0, 50), default=5)
    s.add_argument(
        "--settle", type=_number(float, 0, 60), default=0.5, help="seconds of simulation (arms held) before rendering"
    )
    s.set_defaults(func=cmd_scene)

    def run_flags(r: argparse.ArgumentParser) -> None:
        r.add_argument("config", nargs="?", default=None, help="experiment TOML (configs/*.toml); defaults if omitted")
        r.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config key (repeatable)")
        r.add_argument("--controller", choices=["hybrid", "paper", "reference", "oracle"], default=None)
        r.add_argument("--motion", choices=["circle", "rectangle", "static"], default=None)
        r.add_argument(
            "--trajectory", choices=["spiral", "static"], default=None, help="desired image (default: spiral)"
        )
        r.add_argument("--seed", type=_number(int, 0, 2**31 - 1), default=None, help="scene and initial-estimate seed")
        r.add_argument(
            "--duration", type=_number(float, 0.01, 3600), default=None, help="simulated seconds (default 20)"
        )

    r = sub.add_parser("run", help="one closed-loop visual-servoing run in the orchard")
    run_flags(r)
    r.add_argument("--out", default="runs/run", help="run directory")
    r.add_argument("--video", action="store_true", help="also write run.mp4 (overview + camera views)")
    r.add_argument("--video-fps", type=_number(float, 0, 120, lo_open=True), default=10.0)
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--rerun", default=None, metavar="FILE.rrd", help="also write a rerun recording (the viz extra)")
    r.set_defaults(func=cmd_run)

    hv = sub.add_parser("harvest", help="a harvest episode along the row with both arms (metrics, events, video)")
    hv.add_argument(
        "config", nargs="?", default=None, help="harvest TOML (configs/harvest_row.toml); defaults if omitted"
    )
    hv.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config key (repeatable)")
    hv.add_argument("--controller", choices=["hybrid", "reference", "look_and_move", "oracle"], default=None)
    hv.add_argument("--seed", type=_number(int, 0, 2**31 - 1), default=None, help="row layout and estimate seed")
    hv.add_argument("--stops", type=_number(int, 1, 100), default=None, help="base stops along the row (default 5)")
    hv.add_argument("--out", default="runs/harvest", help="run directory")
    hv.add_argument("--video", action="store_true", help="also write harvest.mp4 (chase camera + arm cameras)")
    hv.add_argument("--video-fps", type=_number(float, 0, 120, lo_open=True), default=10.0)
    hv.add_argument("--force", action="store_true", help="run again even if DIR holds this finished episode")
    hv.add_argument("--quiet", action="store_true", help="no progress bar")
    hv.set_defaults(func=cmd_harvest)

    pl = sub.add_parser("plot", help="redraw figures from a saved run (no re-simulation)")
    pl.add_argument("run_dir")
    pl.set_defaults(func=cmd_plot)

    rp = sub.add_parser("reproduce", help="the paper: both motions x both controllers x N seeds, figures, summary")
    rp.add_argument("config", nargs="?", default=None, help="TOML with a [reproduce] table and the run template")
    rp.add_argument("--out", default="runs/reproduce")
    rp.add_argument(
        "--seeds", type=_number(int, 1, 10_000), default=None, help="seeds per (motion, controller) (default 10)"
    )
    rp.add_argument(
        "--duration", type=_number(float, 0.01, 3600), default=None, help="simulated seconds per run (default 20)"
    )
    rp.add_argument("--workers", type=_number(int, 0, 1024), default=None, help="processes (default 0: every core)")
    rp.add_argument(
        "--set", action="append", metavar="KEY=VALUE",
        help="override a run-template key, or a reproduce.* key (reproduce.controllers=[\"hybrid\"])",
    )  # fmt: skip
    rp.add_argument("--quiet", action="store_true")
    rp.set_defaults(func=cmd_reproduce)

    sw = sub.add_parser("sweep", help="grid or Monte-Carlo study over run parameters (resumable)")
    sw.add_argument("config", help="TOML: the base run plus an optional [sweep] table")
    sw.add_argument("--out", default="runs/sweep")
    sw.add_argument("--grid", action="append", metavar="KEY=V1,V2", help="grid axis (repeatable)")
    sw.add_argument("--random", type=_number(int, 1, 20_000), default=0, metavar="N", help="N Monte-Carlo trials")
    sw.add_argument("--param", action="append", metavar="KEY=LO:HI", help="random range (repeatable)")
    sw.add_argument("--random-seed", type=_number(int, 0, 2**63 - 1), default=0)
    sw.add_argument("--backend", choices=["local", "ray"], default="local")
    sw.add_argument("--address", default=None, help="Ray cluster address (default: start a local Ray)")
    sw.add_argument(
        "--workers", type=_number(int, 0, 1024), default=None, help="local processes (default 0: every core)"
    )
    sw.add_argument("--quiet", action="store_true")
    sw.set_defaults(func=cmd_sweep)

    ds = sub.add_parser("dataset", help="render a labelled apple dataset (YOLO layout) from randomized scenes")
    ds.add_argument(
        "--split",
        choices=["train", "test", "orchard"],
        default="train",
        help="test: the held-out scenes; orchard: the same with a real row's look (bicolour, wet, blur, backlight)",
    )
    ds.add_argument(
        "--scenes",
        type=_number(int, 1, 10_000),
        default=100,
        help="scenes (3 images each; seed S uses scene seeds S*10000+k)",
    )
    ds.add_argument("--seed", type=_number(int, 0, 99), default=0, help="data seed")
    ds.add_argument(
        "--orchard-look",
        action="store_true",
        help="training images look like a real row too (bicolour and green skins, wet highlights, blur, backlight)",
    )
    ds.add_argument("--out", default="data/apples")
    ds.add_argument("--quiet", action="store_true")
    ds.set_defaults(func=cmd_dataset)

    ev = sub.add_parser("eval-detector", help="detector metrics on held-out rendered scenes (metrics.json)")
    ev.add_argument("--detector", choices=["classical", "yolo"], default="classical")
    ev.add_argument("--scenes", type=_number(int, 1, 10_000), default=40, help="held-out scenes (3 images each)")
    ev.add_argument(
        "--split",
        choices=["test", "orchard"],
        default="test",
        help="orchard: the held-out scenes with a real row's look",
    )
    ev.add_argument("--seed", type=_number(int, 0, 99), default=0, help="data seed of the held-out set")
    ev.add_argument("--out", default="runs/detector")
    ev.add_argument("--quiet", action="store_true")
    ev.set_defaults(func=cmd_eval_detector)

    tr = sub.add_parser("train-detector", help="train the YOLO apple detector from scratch (the train extra)")
    tr.add_argument(
        "--data",
        default="data/apples",
        help="a `harvestvs dataset` folder, or a lab's photos in the YOLO layout (images/train, labels/train; "
        "images/val, labels/val optional; one line per apple: 0 cx cy w h, normalized)",
    )
    tr.add_argument("--out", default="runs/train-detector")
    tr.add_argument("--epochs", type=_number(int, 1, 10_000), default=60)
    tr.add_argument("--imgsz", type=_number(int, 32, 1280), default=320, help="network input size [px]")
    tr.add_argument("--batch", type=_number(int, 1, 1024), default=16)
    tr.add_argument("--seed", type=_number(int, 0, 2**31 - 1), default=0, help="training seed")
    tr.set_defaults(func=cmd_train_detector)

    cf = sub.add_parser("config", help="every config key with its default, range, unit and meaning (--dump: TOML)")
    cf.add_argument("config", nargs="?", default=None, help="a TOML whose values to show (defaults if omitted)")
    cf.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config key (repeatable)")
    cf.add_argument("--harvest", action="store_true", help="the keys of a harvest episode instead of a run")
    cf.add_argument("--dump", action="store_true", help="print the complete config as TOML (replayable)")
    cf.add_argument("--grep", default=None, metavar="TEXT", help="only the keys containing TEXT")
    cf.set_defaults(func=cmd_config)

    rpt = sub.add_parser("report", help="regenerate the docs' measured tables from run directories")
    rpt.add_argument("manifest", nargs="?", default="docs/results.toml", help="the studies (default docs/results.toml)")
    rpt.add_argument("--run", action="store_true", help="run (or resume) the studies that have not finished first")
    rpt.add_argument("--only", default=None, metavar="NAME", help="with --run: only this study")
    rpt.set_defaults(func=cmd_report)

    from harvestvs import cli_drive

    cli_drive.add_parsers(sub, _number)

    v = sub.add_parser("view", help="watch a run live in MuJoCo's viewer (needs a display)")
    run_flags(v)
    v.set_defaults(func=cmd_view)
    return p


def _interrupted_inside(err: BaseException) -> bool:
    """Whether ``err`` is a KeyboardInterrupt in disguise: a compiled function interrupted by Ctrl-C returns with the
    interrupt set, which CPython reports as ``SystemError: ... returned a result with an exception set`` whose cause
    (or context) is the KeyboardInterrupt."""
    seen: set[int] = set()
    e: BaseException | None = err
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


def _announce_compile() -> None:
    """Say in one line that the kernels are about to compile (the first run after an install; about a minute), once
    the command's input is known to be good (a bad key stays a one-line error)."""
    from harvestvs import _numba_cache

    _numba_cache.announce()


def main(argv: Sequence[str] | None = None) -> int:
    from harvestvs._gl import RenderBackendError
    from harvestvs.hardware.interfaces import HardwareError
    from harvestvs.trials.view import NoDisplayError

    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )

    def fail(code: int, msg: object) -> int:
        text = " ".join(str(msg).split())  # one line, whatever the message
        print(f"harvestvs {args.command}: error: {text}", file=sys.stderr)
        return code

    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        print(f"harvestvs {args.command}: interrupted; finished runs are kept and a rerun resumes", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (RenderBackendError, NoDisplayError) as err:
        return fail(EXIT_RENDER, err)
    except HardwareError as err:
        return fail(EXIT_HARDWARE, err)
    except OSError as err:
        where = f"{err.filename}: " if err.filename else ""
        return fail(EXIT_USAGE, f"{where}{err.strerror or err}")
    except (ValueError, KeyError) as err:
        return fail(EXIT_USAGE, err.args[0] if isinstance(err, KeyError) and err.args else err)
    except ImportError as err:
        return fail(EXIT_USAGE, err)
    except Exception as err:
        if _interrupted_inside(err):  # Ctrl-C that landed inside a compiled (numba) call surfaces as SystemError
            print(f"harvestvs {args.command}: interrupted; finished runs are kept and a rerun resumes", file=sys.stderr)
            return EXIT_INTERRUPTED
        if args.verbose:
            raise
        return fail(EXIT_INTERNAL, f"internal error ({type(err).__name__}: {err}); rerun with -v for the traceback")


if __name__ == "__main__":
    raise SystemExit(main())
