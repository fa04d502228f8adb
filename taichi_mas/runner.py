"""Run one scenario end to end: simulate, track, write series/summary/snapshots."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import checkpoint as ckpt, config as cfg, interrupt, metrics
from .controllers import keep_source
from .layouts import sensor_positions, source_positions
from .render.animation import FrameRecorder
from .render.figures import MODE_STYLE, RunFiles, fig_metrics, law_label
from .runtime import current, versions
from .simulation import Simulation
from .trackers import Progress, Snapshots, default_trackers, update_count


@dataclass
class Result:
    scenario: cfg.Scenario
    rows: np.ndarray  # engine rows of the member, (T/dt + 1, columns)
    summary: dict  # what the model computed: the same on every machine (summary.json)
    snapshots: dict = field(default_factory=dict)
    out: Path | None = None
    run_info: dict = field(default_factory=dict)  # where and how fast it ran (run_info.json)
    files: list = field(default_factory=list)  # the files written into out


def summary_of(sim: Simulation, b: int, rows: np.ndarray) -> dict:
    """The numbers of member b's run and its config: nothing in it depends on
    the machine, so a rerun anywhere writes the same file."""
    sc = sim.scenarios[b]
    rt = current()
    s = {
        "name": sc.name,
        "substeps": sim.shape.substeps,
        "dt_substep": sc.time.dt / sim.shape.substeps,
        "steps": sim.n_total,
        "rows": int(rows.shape[0]),
        "nodes": sc.grid.nx * sc.grid.ny,
        "n_sensors": sim.shape.n_sensors,
        "n_robots": sim.shape.n_robots,
        "engine": sim.engine,
        "batch_size": sim.shape.B,
        "requested_arch": rt.requested_arch,
        "precision": rt.precision,
        "fast_math": rt.fast_math,  # on, the last bits depend on the CPU
    }
    s.update(metrics.summarize(rows, sc))
    s["config"] = cfg.to_dict(sc)
    s["config"]["source_file"] = shown_path(sc.source_file)
    return s


def run_info_of(sim: Simulation) -> dict:
    """Where and how fast the run went: the backend, the device, the versions
    and the timings, which differ from machine to machine (run_info.json)."""
    rt = current()
    return {"arch": rt.arch, "requested_arch": rt.requested_arch, "device": rt.device, "precision": rt.precision,
            "fast_math": rt.fast_math, "wall_time_s": sim.wall_time_s, "compile_time_s": sim.compile_time_s,
            "versions": versions()}


# FrameRecorder's timings: the view's kernels, the frame's kernels and text, the copies of both to the host, the GIF
RENDER_PARTS = ("capture", "draw", "read_back", "encode")


def render_shares(timing: dict, stepping_s: float) -> dict:
    """The animation's parts as shares of the stepping time (run_info.json's
    render.share_of_stepping): capture (the field resampled or aggregated to
    the view), draw (the frame's kernels and text), read_back (the copies of
    the view and of the frame to the host, timed after their kernels have
    finished), encode (the GIF or mp4), and their total; empty when no step
    took time. Fixing the colour range and the GIF palette, once a run, is
    in none of them."""
    if stepping_s <= 0:
        return {}
    shares = {k: timing[f"{k}_time_s"] / stepping_s for k in RENDER_PARTS}
    return {**shares, "total": timing["render_time_s"] / stepping_s}


def shown_path(p: str | Path) -> str:
    """p relative to the working directory when it lies inside it (files
    written into the repository name no one's home directory)."""
    if not str(p) or str(p).startswith("<"):  # no file: "", "<dict>"
        return str(p)
    try:
        return str(Path(p).resolve().relative_to(Path.cwd().resolve()))
    except (ValueError, OSError):
        return str(p)


def save_snapshots(path: Path, sim: Simulation, snaps: dict) -> None:
    sc = sim.scenarios[0]
    keys = sorted(snaps)
    if not keys:
        return
    st = [snaps[k] for k in keys]
    np.savez_compressed(
        path,
        t=np.array([s["t"] for s in st]),
        rho=np.stack([s["rho"] for s in st]),
        pos=np.stack([s["pos"] for s in st]),
        vel=np.stack([s["vel"] for s in st]),
        centroid=np.stack([s["centroid"] for s in st]),
        release=np.stack([s["release"] for s in st]),
        labels=np.stack([s["labels"] for s in st]),
        readings=np.stack([s["readings"] for s in st]),
        obstacles=np.stack([s["obstacles"] for s in st]),
        sources=np.stack([source_positions(sc, s["t"]) for s in st]),
        sensors=sensor_positions(sc),  # at t = 0; with moving sensors, sensor_xy at each snapshot
        **({"sensor_xy": np.stack([s["sensor_xy"] for s in st])} if "sensor_xy" in st[0] else {}),
        hx=sc.hx, hy=sc.hy,
    )


def _set_up(sc, out, quiet, render, extra_trackers, label, checkpoint, resume):
    """The Simulation of run_scenario and its trackers, the Checkpointer last."""
    sim = Simulation(sc)
    if out is not None:
        keep_source(sc, Path(out))  # plot, compare and --resume of out need nothing outside it
    trackers = default_trackers(sim, quiet=quiet, label=label or sc.name)
    # the listed times and t = 0 (the layout figure); render.snapshots = [] keeps none
    snaps = Snapshots(sc.render.snapshots + (0.0,) if sc.render.snapshots else (), sc.time.dt)
    trackers.append(snaps)
    render = sc.render.enabled if render is None else render
    frames = None
    if render and out is not None:
        bar = next(t for t in trackers if isinstance(t, Progress))
        frames = FrameRecorder(sc, Path(out), quiet=quiet, progress=bar)
        trackers.append(frames)
    trackers.extend(extra_trackers)
    ck = None
    if (checkpoint or resume is not None) and out is not None:
        config = cfg.to_dict(sc)
        extra = {"config": config, "config_sha256": ckpt.config_digest(config), "source_file": sc.source_file,
                 "precision": current().precision, "arch": current().requested_arch, "ran_on": current().arch,
                 "fast_math": current().fast_math, "engine": sim.engine}
        extra["render"] = frames is not None

        ck = ckpt.Checkpointer(Path(out), sc.run.checkpoint_every, list(trackers), extra, n_updates=update_count(sim),
                               saved_n=None if resume is None else resume["n"])
        trackers.append(ck)  # last: the others have handled a stop before it is saved
    return sim, trackers, snaps, frames, ck


def run_scenario(sc: cfg.Scenario, out: str | Path | None = None, quiet: bool = False,
                 render: bool | None = None, extra_trackers=(), label: str | None = None,
                 checkpoint: bool = False, resume: dict | None = None) -> Result:
    """Simulate sc; with `out`, write series.csv, summary.json, snapshots.npz
    (and the animation when render is on). checkpoint: save the run's state
    to out every run.checkpoint_every seconds and on SIGINT or SIGTERM
    (taichi_mas/checkpoint.py); resume: a checkpoint's payload to go on from."""
    left = "nothing was saved"
    if resume is not None and out is not None:
        left = (f"{ckpt.path_in(Path(out))} holds the run at step {resume['n']:,}; resume with: "
                f"taichi-mas run --resume {Path(out).resolve()}")
    try:
        sim, trackers, snaps, frames, ck = _set_up(sc, out, quiet, render, extra_trackers, label, checkpoint, resume)
        interrupt.check("before the first step; " + left)  # one that came during the set-up, even if swallowed
    except KeyboardInterrupt as e:
        raise KeyboardInterrupt(str(e) or f"interrupted ({interrupt.name()}) before the first step; {left}") from None
    t0 = time.perf_counter()
    def load_checkpoint():
        ckpt.restore(sim, trackers, resume)
    try:
        sim.run(trackers, restore=load_checkpoint if resume is not None else None)
    except BaseException as e:  # KeyboardInterrupt too
        next(t for t in trackers if isinstance(t, Progress)).end()  # the bar's line ends before the message
        if isinstance(e, KeyboardInterrupt) and not str(e):  # before the Checkpointer took the signals, or none
            raise KeyboardInterrupt(f"interrupted ({interrupt.name()}) at step {sim.n:,} of {sim.n_total:,}; "
                                    + (ck.what_is_saved() if ck is not None else left)) from None
        raise
    finally:
        if ck is not None:
            ck.release()
    try:  # the steps are done; a signal now stops the writing
        total = time.perf_counter() - t0
        rows = sim.series(0)
        summary = summary_of(sim, 0, rows)
        info = run_info_of(sim)
        info["total_time_s"] = total
        if ck is not None:
            info["checkpoints"] = {"saved": len(ck.saves), "seconds_each": ck.saves}
            if resume is not None:
                info["resumed_at_step"] = resume["n"]
        if frames is not None:
            summary["render"], info["render"] = frames.report()
            info["render"]["share_of_stepping"] = render_shares(info["render"], sim.wall_time_s)
        res = Result(sc, rows, summary, snaps.saved, Path(out) if out else None, info)
        if out is not None:
            out = Path(out)
            out.mkdir(parents=True, exist_ok=True)
            metrics.write_series(out / "series.csv", rows, sim.shape.n_robots, sim.shape.gabriel)
            if snaps.saved:
                save_snapshots(out / "snapshots.npz", sim, snaps.saved)
            else:  # render.snapshots = []: none, and none of an earlier run left to be read with this one
                (out / "snapshots.npz").unlink(missing_ok=True)
            res.files = ["series.csv", "summary.json", "run_info.json"] + (["snapshots.npz"] if snaps.saved else [])
            metrics.write_json(out / "summary.json", summary)
            if frames is not None:  # render on: the animation, and the numbers over time as a picture
                write_metrics_png(out / "metrics.png", sc, rows, sim.shape, summary)
                res.files.append("metrics.png")
            metrics.write_json(out / "run_info.json", info)
            if ck is not None:
                ck.done()  # only now: a failure while writing leaves the checkpoint to resume from
        return res
    except KeyboardInterrupt:
        raise KeyboardInterrupt(f"interrupted ({interrupt.name()}) while the results were written"
                                + (f" to {out}" if out is not None else "") + "; "
                                + (ck.what_is_saved() if ck is not None else "nothing was saved")) from None


def write_metrics_png(path: Path, sc, rows, shape, summary: dict) -> Path:
    """metrics.png of a run from its rows in memory (render.figures.fig_metrics)."""
    names = metrics.column_names(shape.n_robots, shape.gabriel)
    data = metrics.select_columns(rows, shape.n_robots, shape.gabriel)
    series = {n: data[:, k] for k, n in enumerate(names)}
    run = RunFiles(path.parent, series, summary, sc, None)
    return fig_metrics({"run": run}, path, {"run": (law_label(sc), *MODE_STYLE["cvt"][1:])})


def _finite(x) -> bool:
    return x is not None and math.isfinite(x)


MAX_LISTED_ROBOTS = 8  # more robots than this: one_screen names only the closest to an obstacle


def one_screen(summary: dict, info: dict, out: Path | None = None, files: list | None = None) -> str:
    """The summary a person reads after `taichi-mas run` (summary.json and run_info.json)."""
    s = summary
    lines = [
        f"scenario        {s['name']}",
        f"grid            {s['config']['grid']['nx']} x {s['config']['grid']['ny']} nodes, "
        f"{s['n_sensors']} sensors, {s['n_robots']} robots",
        f"time            {s['steps']} steps of {s['config']['time']['dt']} s, {s['substeps']} substep(s) each "
        f"(dt_s = {s['dt_substep']:.4g} s)",
        f"arch            {info['arch']} ({s['precision']}{', fast-math' if s.get('fast_math') else ''}), "
        f"engine {s['engine']}, {info['device']}",
        f"compile         {info['compile_time_s']:.2f} s;  stepping {info['wall_time_s'] * 1e3:.1f} ms",
        f"sensor sum      peak {s['peak_sensor_sum']:.4g} at t = {s['t_peak']:.3f} s, final "
        f"{s['final_sensor_sum']:.4g} ("
        + (f"{100 * s['final_over_peak']:.1f} % of peak" if _finite(s["final_over_peak"]) else "no peak: the sum stays 0")
        + f"), monotone after peak: {s['monotone_after_peak']}",
        f"final mass      {s['final_mass']:.6g}",
        "ledger          " + metrics.ledger_line(s["ledger"]).removeprefix("ledger: "),
        "safe sensors    " + (", ".join(f"t={k}s {100 * v:.1f}%" for k, v in s["safe_fraction_at"].items())
                              or f"{100 * s['final_safe_fraction']:.1f}% at the end (T is under the first 1 s sample)"),
    ]
    d = [(i, x) for i, x in enumerate(s["min_obstacle_distance"]) if x is not None]
    if d:
        tail = f"; unavoidable-collision steps: {s['unavoidable_collision_steps']}"
        if len(d) <= MAX_LISTED_ROBOTS:
            lines.append("min obstacle d  " + ", ".join(f"r{i + 1} {x:.4f}" for i, x in d) + tail)
        else:  # a swarm: the worst robots and how many came inside an obstacle (per robot: summary.json)
            worst = sorted(d, key=lambda ix: ix[1])[:3]
            inside = sum(1 for _, x in d if x < 0)
            lines.append("min obstacle d  " + ", ".join(f"r{i + 1} {x:.4f}" for i, x in worst)
                         + f" (the 3 closest of {len(d)} robots; {inside} went inside an obstacle, d < 0)" + tail)
    if "render" in s:
        r = s["render"]
        sh = info["render"].get("share_of_stepping") or {}
        shares = (f"; {100 * sh['total']:.0f} % of the stepping time: "
                  + ", ".join(f"{k.replace('_', '-')} {100 * sh[k]:.0f} %" for k in RENDER_PARTS) if sh else "")
        warm = info["render"].get("warm_up_s")
        view = f"{r['view']} view, " if r.get("view") else ""
        lines.append(f"animation       {r['path']} ({view}{r['frames']} frames, {r['bytes'] / 1e6:.2f} MB, "
                     f"{info['render']['ms_per_frame']:.1f} ms/frame{shares}"
                     + (f"; compiling its kernels before the run {warm:.2f} s" if warm else "") + ")")
    if out is not None:
        lines.append(f"wrote           {out}/" + ", ".join(files or ["series.csv", "summary.json", "run_info.json"]))
    return "\n".join(lines)
