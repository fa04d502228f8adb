"""`taichi-mas sweep`: the spec, the batches, an engine and the table, in order."""

from __future__ import annotations

import csv
import logging
import os
import sys
import time
from pathlib import Path

from .. import config as cfg, interrupt, metrics
from ..config import ConfigError
from ..runtime import versions
from .batches import Batch, batch_key, make_batches, run_batch
from .engines import local, ray
from .plot import plot
from .progress import SweepProgress
from .spec import METRICS, Member, Plan, SweepError, expand, load_spec
from .table import columns, finished, read_table, table_row, write_sorted


log = logging.getLogger("taichi_mas")


# --- the command --------------------------------------------------------------------

def run_sweep(plan: Plan, out: str | Path, engine: str = "local", address: str | None = None,
              workers: int = 2, resume: bool = False, series: bool = False, batch: int = 256,
              arch: str | None = None, precision: str = "f64", quiet: bool = False) -> dict:
    """Run every member not yet in DIR/sweep.csv; returns a report (also in sweep.json).

    Raises SweepError after writing the other rows when a batch failed.
    """
    if engine not in ("local", "ray"):
        raise ConfigError(f"--engine {engine!r} must be 'local' or 'ray'")
    if batch < 1:
        raise ConfigError(f"--batch {batch} must be >= 1")
    if workers < 1:
        raise ConfigError(f"--workers {workers} must be >= 1")
    if address and engine != "ray":
        raise ConfigError("--address names a Ray cluster; add --engine ray")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "sweep.csv"
    rows = finished(plan, path) if resume and path.exists() else {}
    write_sorted(path, plan, rows)  # a fresh header, or the kept rows without a torn last line
    todo = [m for m in plan.members if m.id not in rows]
    batches = make_batches(todo, batch, min_batches=workers if engine == "ray" else 1)
    progress = SweepProgress(len(plan.members), len(rows), enabled=not quiet and not os.environ.get("CI"))
    seed = plan.members[0].scenario.run.seed
    t0 = time.perf_counter()
    if not batches:
        stream = iter(())
    elif engine == "local":
        stream = local(batches, series, arch, precision, seed, progress)
    else:
        stream = ray(batches, series, arch, precision, seed, address, workers, quiet)
    try:
        infos, failed, ran = [], [], []
        with open(path, "a", newline="") as f:
            w = csv.DictWriter(f, columns(plan))
            for bt, res, info in stream:
                if res is None:
                    failed.append({"batch": bt.index, "members": [m.id for m in bt.members], "error": info})
                    log.warning("sweep batch %d (%s..%s) failed: %s", bt.index, bt.members[0].id,
                                bt.members[-1].id, info)
                    continue
                for m, r in zip(bt.members, res):
                    if series:
                        _write_member(out / "members" / m.id, m, r)
                    row = table_row(m, r)
                    rows[m.id] = row
                    w.writerow(row)
                    ran.append(m.id)
                f.flush()  # a finished batch survives whatever happens next
                infos.append({"batch": bt.index, "first": bt.members[0].id, "last": bt.members[-1].id, **info})
                progress.add(len(bt.members))
    except KeyboardInterrupt:  # every finished batch is in sweep.csv already (flushed)
        progress.show(progress.done, final=True)
        write_sorted(path, plan, rows)
        raise KeyboardInterrupt(f"interrupted ({interrupt.name()}): {len(rows)} of {len(plan.members)} members are "
                                f"in {path}; go on with: taichi-mas sweep {plan.source} --out {out.resolve()} "
                                "--resume (repeating any --set)") from None
    wall = time.perf_counter() - t0
    progress.show(progress.done, final=True)
    write_sorted(path, plan, rows)
    report = {
        "spec": plan.source, "name": plan.name, "keys": list(plan.keys), "members": len(plan.members),
        "ran": ran, "skipped": len(plan.members) - len(todo), "failed": failed, "engine": engine,
        "workers": workers if engine == "ray" else 1, "address": address, "precision": precision,
        "requested_arch": arch, "batches": infos, "wall_time_s": wall,
        "members_per_s": len(ran) / wall if wall > 0 else None, "csv": str(path), "versions": versions(),
    }
    if plan.figure and not failed and len(rows) == len(plan.members):
        report["figure"] = str(plot(out, **plan.figure, title=plan.name))
    metrics.write_json(out / "sweep.json", report)
    if failed:
        lost = sum(len(x["members"]) for x in failed)
        raise SweepError(f"{len(failed)} batch(es) failed ({lost} members), first: {failed[0]['error']}; "
                         f"the other {len(rows)} rows are in {path}; rerun with --resume to run only the rest")
    return report


def _write_member(d: Path, m: Member, r: dict) -> None:
    d.mkdir(parents=True, exist_ok=True)
    metrics.write_series(d / "series.csv", r["rows"], r["n_robots"], r["gabriel"])
    metrics.write_json(d / "config.json", cfg.to_dict(m.scenario))


def main(args, plan: Plan | None = None) -> int:
    """`taichi-mas sweep SPEC --out DIR [...]` (argparse args from cli.py;
    plan: the spec already loaded)."""
    plan = plan or load_spec(args.spec, args.overrides)
    try:
        rep = run_sweep(plan, args.out, engine=args.engine, address=args.address, workers=args.workers,
                        resume=args.resume, series=args.series, batch=args.batch, arch=args.arch,
                        precision=args.precision, quiet=args.quiet)
    except SweepError as e:
        print(f"error: {e}", file=sys.stderr)
        return 3
    if not args.quiet:
        rate = f", {rep['members_per_s']:.2f} members/s" if rep["members_per_s"] else ""
        print(f"{plan.source}: {rep['members']} members ({len(rep['ran'])} run, {rep['skipped']} from before) "
              f"in {len(rep['batches'])} batch(es), {rep['wall_time_s']:.1f} s{rate}, engine {rep['engine']}")
        print(f"wrote {rep['csv']}" + (f", {rep['figure']}" if "figure" in rep else ""))
    return 0


__all__ = ["Plan", "Member", "Batch", "SweepError", "load_spec", "expand", "batch_key", "make_batches",
           "run_batch", "run_sweep", "read_table", "columns", "plot", "main", "METRICS"]
