"""The `taichi-mas` command."""

from __future__ import annotations

import logging
import os
import sys
import warnings
from pathlib import Path

# Taichi prints a banner when it is first imported (below, through the
# modules this one imports): --quiet means the command prints its result
# only, and --version and --help print theirs alone
if {"--quiet", "--version", "-h", "--help"} & set(sys.argv[1:]):
    os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "False")

from . import checkpoint as ckpt, config as cfg, interrupt, runtime
from .bench import main as bench_main
from .budget import combine, estimate
from .checkpoint import Interrupted
from .controllers import kept_source
from .errors import CheckpointError, SimulationError
from .parser import PAPER_CONFIG, build_parser
from .paper import calibrate, check_paper_config, reproduce, variants
from .render.compare import compare, load_runs
from .render.figures import plot_dir, scenario_from_summary
from .runner import one_screen, run_scenario, shown_path
from .simulation import check_run
from .sweep import load_spec, main as sweep_main, make_batches
from .sweep.batches import check_members
from .trackers import Diverged




class OutputError(ValueError):
    """An output path that cannot be written; the message names it and the fix."""


def prepare_out(path: str | Path, flag: str = "--out", is_file: bool = False) -> Path:
    """Create the output folder (or a file's folder) and prove it writable,
    before any work: a run must not compute for minutes and then fail on its
    first write."""
    path = Path(path)
    folder = path.parent if is_file else path
    if is_file and path.is_dir():
        raise OutputError(f"{flag} {path}: is a folder; name a file, e.g. {flag} {path / 'results.json'}")
    for p in [folder, *folder.parents]:
        if p.exists() and not p.is_dir():
            if is_file:
                raise OutputError(f"{flag} {path}: lies inside {p}, which is a file; name a file in a folder")
            what = "is a file" if p == folder else f"lies inside {p}, which is a file"
            raise OutputError(f"{flag} {path}: {what}; name a folder, e.g. {flag} {p.parent / (p.name + '_out')}")
        if p.exists():
            break
    try:
        _CREATED.extend(p for p in [folder, *folder.parents] if not p.exists())
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".taichi-mas-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise OutputError(f"{flag} {path}: cannot write there ({e.strerror}); choose a writable folder") from None
    return path


_CREATED: list[Path] = []  # folders prepare_out made; removed again if a refused run leaves them empty


def _remove_empty_created() -> None:
    for p in sorted(set(_CREATED), key=lambda q: len(q.parts), reverse=True):
        try:
            p.rmdir()  # only succeeds while empty
        except OSError:
            pass


def main(argv=None) -> int:
    rc = _main(argv)
    if rc:
        _remove_empty_created()
    return rc


def _main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s: %(message)s")

    warnings.formatwarning = lambda msg, cat, *a, **k: f"warning: {msg}\n"  # one line, no source echo
    try:
        return _dispatch(args)
    except cfg.ConfigError as e:
        print(f"config error: {e}", file=sys.stderr)
        return 2
    except (runtime.ArchError, OutputError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:  # what was saved, if anything, is in the message of whoever knew
        print(str(e) or f"interrupted ({interrupt.name()})", file=sys.stderr)
        return interrupt.exit_code()
    except Exception as e:  # the run's own errors carry their fix; show them plainly
        if isinstance(e, Interrupted):  # saved; the message names the command that goes on
            print(str(e), file=sys.stderr)
            return 128 + e.signum
        if isinstance(e, CheckpointError):
            print(f"error: {e}", file=sys.stderr)
            return 2
        if isinstance(e, (SimulationError, Diverged)):
            print(f"error: {e}", file=sys.stderr)
            return 3
        raise


def _resume(args) -> int:
    """`taichi-mas run --resume DIR`: the run of DIR/checkpoint.pkl, from where it stopped."""
    d = Path(args.resume)
    path = ckpt.path_in(d)
    payload = ckpt.read(path)
    payload["path"] = str(path)
    sc = scenario_from_summary({"config": payload["config"]}, Path(payload["source_file"] or path))
    if ckpt.config_digest(cfg.to_dict(sc)) != payload["config_sha256"]:
        raise ckpt.CheckpointError(f"{path}: its config does not read back the same here (another taichi-mas "
                                   "version?); run the config again with --discard-checkpoint instead of --resume")
    if args.config is not None:
        mine = cfg.load(args.config, args.overrides)
        if ckpt.config_digest(cfg.to_dict(mine)) != payload["config_sha256"]:
            given = f"{args.config}" + (" with these --set values" if args.overrides else "")
            raise ckpt.CheckpointError(f"{path} was written by another config than {given}; resume it alone "
                                       f"(taichi-mas run --resume {d}), or run {args.config} into another --out")
    elif args.overrides:
        raise ckpt.CheckpointError(f"--set does not apply to --resume: {path} holds its run's config; "
                                   f"resume it as it was (taichi-mas run --resume {d})")
    # the run's own precision, fast-math, arch and rendering go on; a flag that asks for others is refused
    asked = [("--precision f32", args.precision == "f32" and payload["precision"] != "f32"),
             ("--fast-math", args.fast_math and not payload["fast_math"]),
             (f"--arch {args.arch}", args.arch is not None and args.arch != payload["arch"]),
             ("--no-render", args.no_render and payload["render"]),
             (f"--out {args.out}", args.out is not None and Path(args.out).resolve() != d.resolve())]
    for flag, differs in asked:
        if differs:
            raise ckpt.CheckpointError(f"{flag} does not apply to --resume: {path} goes on as its run was "
                                       f"(precision {payload['precision']}, arch {payload['arch']}"
                                       f"{', fast-math' if payload['fast_math'] else ''}"
                                       f"{'' if payload['render'] else ', no render'}); resume without it")
    with interrupt.labelled(f"while starting; the checkpoint in {d} is kept: taichi-mas run --resume {d} goes on"):
        _budget([[sc]], payload["precision"], render=payload["render"], checkpoint=True)
        runtime.init(payload["arch"], payload["precision"], seed=sc.run.seed, fast_math=payload["fast_math"])
    res = run_scenario(sc, d, quiet=args.quiet, render=payload["render"], resume=payload)
    if not args.quiet:
        print(one_screen(res.summary, res.run_info, d, res.files))
    return 0


def check(config: str, overrides=(), precision: str = "f64") -> str:
    """What `taichi-mas check` prints; raises ConfigError (BudgetError) for a
    config that cannot run, or cannot fit."""
    sc = cfg.load(config, overrides)
    runtime.arch_choice()  # a bad TI_ARCH would stop `run`: say so here too
    plan = None
    if sc.sweep:
        plan = load_spec(config, overrides)  # every member built and validated
        check_members(plan)  # and what a run of each would refuse before its first step
    check_run(sc, whole=True)  # the driver's refusals, the controller, the initial field, as a run meets them
    bud = estimate(sc, precision, checkpoint=True).refuse_if_too_big()  # what `taichi-mas run` would need
    lines = [f"{config}: ok — {sc.grid.nx} x {sc.grid.ny} nodes, {sc.n_steps} steps of {sc.time.dt} s, "
             f"{sc.substeps} substep(s) each (stable bound: {sc.stable_substeps()}), "
             f"{_n(sc.n_robots, 'robot')}, {_n(len(sc.obstacles), 'obstacle')}, {_n(len(sc.sources), 'source')}"]
    lines += ["  " + x for x in bud.describe().splitlines()]
    if plan is not None:
        lines.append(f"{config}: [sweep] ok — {len(plan.members)} members over {', '.join(plan.keys)}")
    return "\n".join(lines)


def _n(k: int, what: str) -> str:
    return f"{k} {what}" + ("" if k == 1 else "s")


def _budget(batches, precision: str, render: bool, checkpoint: bool = False) -> None:
    """Refuse runs that cannot fit in memory, warn about very long ones, before
    any allocation: batches, each a list of scenarios, run one after another
    in this process (budget.combine); checkpoint: `run --out` saves them."""
    bud = combine([estimate(b, precision, render=render, checkpoint=checkpoint) for b in batches]).refuse_if_too_big()
    if bud.warning():
        warnings.warn(bud.warning())


def _dispatch(args) -> int:
    interrupt.check("while starting; nothing was saved")  # one during the imports, even if Taichi swallowed it
    if args.cmd == "check":
        print(check(args.config, args.overrides, args.precision))
        return 0
    if args.cmd == "run" and args.resume is not None:
        with kept_source(args.resume):  # a controller file: the copy the run kept
            return _resume(args)
    if args.cmd == "run":
        if args.config is None:
            print("error: taichi-mas run needs a CONFIG (a scenario TOML), or --resume DIR to go on with an "
                  "interrupted run", file=sys.stderr)
            return 2
        # before the run's own handling starts (Taichi's start-up takes a second): nothing is saved yet
        with interrupt.labelled("while starting; nothing was saved"):
            sc = cfg.load(args.config, args.overrides)
            check_run(sc)
            if sc.sweep:
                warnings.warn(f"{args.config} has a [sweep] table, which `taichi-mas run` ignores: running its "
                              f"base scenario only (`taichi-mas sweep {args.config} --out DIR` runs the members)")
            _budget([[sc]], args.precision, render=not args.no_render and sc.render.enabled, checkpoint=True)
            out = Path(args.out or Path("out") / Path(args.config).stem)
            if not args.discard_checkpoint:
                ckpt.refuse_unfinished(out)
            out = prepare_out(out)
            runtime.init(args.arch, args.precision, seed=sc.run.seed, fast_math=args.fast_math)

        res = run_scenario(sc, out, quiet=args.quiet, render=False if args.no_render else None, checkpoint=True)
        if not args.quiet:
            print(one_screen(res.summary, res.run_info, out, res.files))
        return 0
    if args.cmd == "paper":
        if args.config is None:
            args.config = shown_path(PAPER_CONFIG)
        with interrupt.labelled("while starting; nothing was saved"):
            sc = cfg.load(args.config, args.overrides)
            check_paper_config(sc, args.overrides)
            _budget([[v] for v in variants(sc).values()], args.precision, render=not args.no_render)
            if not args.calibrate:  # which writes nothing
                prepare_out(args.out)
            runtime.init(args.arch, args.precision, seed=sc.run.seed, fast_math=args.fast_math)
        if args.calibrate:
            K, trail = calibrate(sc)
            for k, r in trail:
                print(f"K_c = {k:.6f}  final/peak = {100 * r:.3f} %")
            print(f"calibrated K_c = {K}  (set control.K_c in {args.config})")
            return 0
        reproduce(sc, Path(args.out), quiet=args.quiet, render=not args.no_render)
        return 0
    if args.cmd == "plot":
        runtime.init("cpu", "f64")  # the frame figures are drawn by the Taichi renderer
        try:
            paths = plot_dir(Path(args.dir))
        except (FileNotFoundError, ValueError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        for p in paths:
            print(p)
        return 0
    if args.cmd == "compare":
        try:
            runs = load_runs([Path(d) for d in args.dirs])
        except (FileNotFoundError, ValueError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        paths = compare(runs, prepare_out(args.out))  # the folder checked (OutputError: one line) once the runs are
        for p in paths:
            print(p)
        print((Path(args.out) / "compare.md").read_text(), end="")
        return 0
    if args.cmd == "bench":
        # a quick run must not overwrite the committed full matrix
        out = args.out or ("benchmarks/quick.json" if args.quick else "benchmarks/results.json")
        return bench_main(quick=args.quick, out=prepare_out(out, is_file=True), arch=args.arch)
    if args.cmd == "sweep":
        plan = load_spec(args.spec, args.overrides)  # a bad spec is named before the folder is made
        check_members(plan)
        _budget([[m.scenario for m in bt.members] for bt in make_batches(plan.members, args.batch)],
                args.precision, render=False)
        prepare_out(args.out)
        return sweep_main(args, plan)
    raise AssertionError(args.cmd)


if __name__ == "__main__":
    sys.exit(main())
