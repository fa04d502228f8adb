"""The `taichi-mas` command line: its parser alone, so that what documents
it (taichi_mas/usage_doc.py) reads every command and flag without importing
what the commands run (Taichi among them)."""

from __future__ import annotations

import argparse
from pathlib import Path

from . import __version__
from .configs import path as config_path


def _paper_config() -> Path:
    return config_path("paper_icma05.toml")


PAPER_CONFIG = _paper_config()


def _common(p: argparse.ArgumentParser, arch=True):
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set grid.nx=61 (repeatable)")
    if arch:
        p.add_argument("--arch", choices=("cpu", "gpu", "cuda", "vulkan"), default=None,
                       help="Taichi backend (default: $TI_ARCH, else cpu); gpu falls back to cpu with a warning")
        p.add_argument("--precision", choices=("f32", "f64"), default="f64",
                       help="floating point type of the field (default f64); reductions are f64 always")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no summary")


def _fast_math(p: argparse.ArgumentParser):
    p.add_argument("--fast-math", action="store_true",
                   help="let LLVM contract and reassociate floating point (faster; the last bits then depend on "
                        "the CPU, see docs/usage.md: Reproducibility)")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="taichi-mas", description="The `taichi-mas` command.")
    ap.add_argument("--version", action="version", version=f"taichi-mas {__version__}",
                    help="print the version and exit")
    sub = ap.add_subparsers(dest="cmd", required=True)

    p = sub.add_parser("run", help="run a scenario config; writes series.csv, summary.json, snapshots, animation, metrics.png")
    p.add_argument("config", nargs="?", help="the scenario (TOML); with --resume, optional: it must be the checkpoint's")
    p.add_argument("--resume", metavar="DIR", default=None,
                   help="go on with the interrupted run whose --out was DIR, from DIR/checkpoint.pkl")
    p.add_argument("--out", default=None, help="output folder (default: out/<config file name without .toml>)")
    p.add_argument("--no-render", action="store_true", help="skip the animation and metrics.png")
    p.add_argument("--discard-checkpoint", action="store_true",
                   help="start again in an --out that holds an unfinished run's checkpoint, deleting it")
    _common(p)
    _fast_math(p)

    p = sub.add_parser("check", help="validate a config without running it; print its memory and work budget")
    p.add_argument("config", help="the scenario (TOML); a sweep spec's members are all validated")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, as for run (repeatable)")
    p.add_argument("--precision", choices=("f32", "f64"), default="f64", help="of the run to budget (default f64)")

    p = sub.add_parser("paper", help="reproduce the paper: four runs (cvt, uniform, uncontrolled, cvt without the obstacle), figures, report.md")
    p.add_argument("--config", default=None, help="the paper config (default: the shipped configs/paper_icma05.toml)")
    p.add_argument("--out", default="renders/paper_icma05", help="output folder for report.md, the runs and figures")
    p.add_argument("--no-render", action="store_true", help="skip the animation and figures")
    p.add_argument("--calibrate", action="store_true",
                   help="only find K_c by bisection so that final/peak of the sum of readings is 34 %% (docs/model.md §7)")
    _common(p)
    _fast_math(p)

    p = sub.add_parser("plot", help="redraw the figures of a run (or of `paper`) folder without rerunning")
    p.add_argument("dir", help="a folder written by taichi-mas run --out or taichi-mas paper --out")

    p = sub.add_parser("compare", help="runs side by side: sensor-sum, safe-share and metrics figures, a table of their numbers")
    p.add_argument("dirs", nargs="+", metavar="RUN_DIR", help="run folders (taichi-mas run --out), the first drawn red")
    p.add_argument("--out", required=True, help="folder for sensor_sum.png, safe.png, metrics.png, compare.md, compare.json")

    p = sub.add_parser("bench", help="performance matrix against NumPy/SciPy baselines (JSON + table)")
    p.add_argument("--quick", action="store_true",
                   help="a smaller matrix: two stencil sizes, two robot counts, two batch sizes, fewer repeats")
    p.add_argument("--out", default=None,
                   help="JSON file (default benchmarks/results.json; with --quick benchmarks/quick.json)")
    p.add_argument("--arch", choices=("cpu", "gpu", "cuda", "vulkan"), default=None,
                   help="the matrix's backend (default cpu; a GPU arch leaves out the CPU drivers' rows); the backend "
                        "rows run on the CPU and on it (default: on every backend found here)")

    p = sub.add_parser("sweep", help="run a sweep spec (base config + [sweep] table) in batches")
    p.add_argument("spec", help="a scenario config with a [sweep] table")
    p.add_argument("--out", required=True, help="output folder for sweep.csv, sweep.json, sweep.png")
    p.add_argument("--engine", choices=("local", "ray"), default="local",
                   help="local: the batches one after another in this process; ray: as Ray tasks")
    p.add_argument("--address", default=None, help="Ray cluster address (default: start a local instance)")
    p.add_argument("--workers", type=int, default=2, help="with --engine ray: CPUs of the local Ray instance")
    p.add_argument("--resume", action="store_true", help="skip members already in DIR")
    p.add_argument("--series", action="store_true", help="also write each member's series.csv")
    p.add_argument("--batch", type=int, default=256, help="most members per batch")
    _common(p)
    return ap
