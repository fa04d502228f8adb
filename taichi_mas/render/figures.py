"""The paper's figures as PNG, redrawn from the files a run writes.

``plot_dir(DIR)`` reads only files, so figures can be redrawn without
rerunning (``taichi-mas plot DIR``):

- a single run (``taichi-mas run``): DIR/series.csv, summary.json (with the
  config), snapshots.npz; the figures that apply to it go into DIR;
- the paper (``taichi-mas paper``): DIR/cvt, DIR/uniform, DIR/uncontrolled,
  each a single run; Figs. 1-10 of the paper go into DIR.

Figs. 2-5 are frames of the animation's renderer (:func:`raster.render_frame`)
drawn from the saved snapshots; the others are matplotlib (Agg canvas, no
display needed).
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import config as cfg, runtime
from ..layouts import group_points, obstacle_positions, sensor_positions, source_positions
from ..metrics import read_series
from . import colormap as cm, raster

PAPER_MODES = ("cvt", "uniform", "uncontrolled")
FRAME_FIGURES = ((2, 1.0), (3, 1.3), (4, 1.8), (5, 3.9))  # paper Figs. 2-5
VORONOI_TIMES = (0.6, 1.8, 3.0, 4.2)  # paper Fig. 9
MODE_STYLE = {"cvt": ("CVT (moving robots)", "#c0392b", "-"),
              "uniform": ("uniform (robots stay)", "#2471a3", "--"),
              "uncontrolled": ("uncontrolled (no release)", "#555555", ":")}
DPI = 110
# the neutral titles of the two figures a run shares with others (plot of one run, compare)
SUM_TITLE, SAFE_TITLE = "Sum of the sensor readings", "Sensors in the safe band"


@dataclass
class RunFiles:
    """What one run folder holds."""

    dir: Path
    series: dict
    summary: dict
    sc: cfg.Scenario
    snaps: dict | None

    @property
    def n_robots(self) -> int:
        return self.sc.n_robots

    def snapshot(self, t: float) -> dict | None:
        """The saved state nearest to t, if one lies within half a step; trails from the series."""
        if self.snaps is None:
            return None
        ts = self.snaps["t"]
        k = int(np.argmin(np.abs(ts - t)))
        if abs(ts[k] - t) > 0.5 * self.sc.time.dt + 1e-12:
            return None
        data = {key: self.snaps[key][k] for key in ("t", "rho", "pos", "obstacles", "sources", "readings",
                                                     "labels", "centroid") if key in self.snaps}
        data["sensors"] = self.snaps["sensor_xy"][k] if "sensor_xy" in self.snaps else self.snaps["sensors"]
        data["trails"] = self.trails(ts[k])
        return data

    def trails(self, t: float) -> list[np.ndarray]:
        s = self.series
        keep = s["t"] <= t + 1e-12
        return [np.column_stack([s[f"x_{i}"][keep], s[f"y_{i}"][keep]]) for i in range(1, self.n_robots + 1)]


def scenario_from_summary(summary: dict, where: Path) -> cfg.Scenario:
    """The run's config as saved in summary.json (config.to_dict writes inf as 'inf')."""
    if "config" not in summary:
        raise ValueError(f"{where}: summary.json has no 'config'; it was not written by taichi-mas run")

    def back(x):
        if isinstance(x, dict):
            return {k: back(v) for k, v in x.items()}
        if isinstance(x, list):
            return [back(v) for v in x]
        if x in ("inf", "+inf"):
            return math.inf
        return x

    data = back(summary["config"])
    data.pop("source_file", None)
    with warnings.catch_warnings():  # a key without effect was reported when the run started
        warnings.simplefilter("ignore", cfg.ConfigWarning)
        return cfg.from_dict(data, source=str(where))


def load_run(d: Path) -> RunFiles:
    d = Path(d)
    for name in ("series.csv", "summary.json"):
        if not (d / name).exists():
            raise FileNotFoundError(f"{d}: no {name}; run `taichi-mas run CONFIG --out {d}` first")
    summary = json.loads((d / "summary.json").read_text())
    sc = scenario_from_summary(summary, d / "summary.json")
    snaps = None
    if (d / "snapshots.npz").exists():
        with np.load(d / "snapshots.npz") as z:
            snaps = {k: z[k] for k in z.files}
    return RunFiles(d, read_series(d / "series.csv"), summary, sc, snaps)


def plot_dir(d: Path) -> list[Path]:
    """Draw every figure that applies to the run (or paper) folder d; returns the files written."""
    d = Path(d)
    styles = None
    paper = all((d / m / "series.csv").exists() for m in PAPER_MODES)
    if paper:
        runs = {m: load_run(d / m) for m in PAPER_MODES}
        main = runs["cvt"]
    elif (d / "series.csv").exists():
        main = load_run(d)
        runs = {"run": main}
        styles = {"run": (law_label(main.sc), *MODE_STYLE["cvt"][1:])}
    else:
        raise FileNotFoundError(f"{d} holds neither a run (series.csv) nor the paper's {', '.join(PAPER_MODES)} "
                                f"folders; run `taichi-mas run CONFIG --out {d}` or `taichi-mas paper --out {d}`")
    out: list[Path] = []
    for path in (fig_layout(main, d / "fig01_layout.png", paper),
                 *fig_frames(main, d, paper),
                 fig_obstacle_distance(main, d / "fig06_obstacle_distance.png", paper),
                 fig_trajectories(main, d / "fig07_trajectories.png", paper),
                 fig_sensor_sum(runs, d / "fig08_sensor_sum.png", styles,
                                _title(8, "Evolution of the amount of pollutants", paper, SUM_TITLE)),
                 fig_voronoi(main, d / "fig09_voronoi.png", paper),
                 fig_safe(runs, d / "fig10_safe.png", styles,
                          _title(10, "Comparison of two robot deployment methods", paper, SAFE_TITLE)),
                 fig_ledger(main, d / "fig11_ledger.png", paper),
                 fig_metrics(runs, d / "metrics.png", styles,
                             "The paper's three runs over time" if paper else "The run's numbers over time")):
        if path is not None:
            out.append(path)
    return out


# --- helpers ------------------------------------------------------------------------------

def _title(num: int, text: str, paper: bool, neutral: str | None = None) -> str:
    """The paper's "Fig. N  ..." for the paper's folder; for any other run the
    text alone (or a neutral one), since its figures are not the paper's."""
    return f"Fig. {num}  {text}" if paper else (neutral or text)


def law_label(sc) -> str:
    """What a run's curve is called: the built-in law's mode, or the user's class (and its module)."""
    if sc.control.controller:
        module, cls = sc.control.controller.rsplit(":", 1)
        return f"{cls} ({module})"
    return MODE_STYLE.get(sc.control.mode, (sc.control.mode,))[0]


def _figure(w_in: float, h_in: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w_in, h_in), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def _time_plot():
    """A figure with one axes for a quantity over time (Figs. 6, 8, 10)."""
    fig = _figure(6.0, 3.8)
    return fig, fig.add_axes([0.12, 0.14, 0.84, 0.74])


def _finish_time_plot(ax, ylabel: str, title: str, legend_loc: str = "best") -> None:
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=8, loc=legend_loc)
    ax.grid(alpha=0.3)
    ax.set_title(title, fontsize=10)


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    # no "Software: matplotlib x.y" stamp: the same pixels give the same bytes
    fig.savefig(path, dpi=DPI, metadata={"Software": None})
    return path


def _rc(r: int):
    return cm.robot_colour(r) / 255.0


def _domain(ax, sc) -> None:
    ax.set_xlim(0, sc.grid.Lx)
    ax.set_ylim(0, sc.grid.Ly)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")


def _robots(ax, pos, size=11, numbers=True, zorder=6) -> None:
    for r, p in enumerate(np.asarray(pos).reshape(-1, 2)):
        ax.plot(p[0], p[1], "o", ms=size, mfc=_rc(r), mec="k", mew=1.0, zorder=zorder)
        if numbers and len(pos) <= 16:
            ax.text(p[0], p[1], str(r + 1), ha="center", va="center", fontsize=0.62 * size, zorder=zorder + 1)


def _obstacle_paths(ax, sc, label=True) -> None:
    for k, o in enumerate(sc.obstacles):
        w = np.asarray(o.waypoints).reshape(-1, 2)
        if len(w) > 1:
            ax.plot(w[:, 0], w[:, 1], "--", color="0.45", lw=1.0, zorder=2,
                    label="obstacle path" if label and k == 0 else None)
            ax.annotate("", xy=w[-1], xytext=w[-2], zorder=2,
                        arrowprops=dict(arrowstyle="->", color="0.45", lw=1.0))


def _sources(ax, pts, label=True) -> None:
    pts = np.asarray(pts).reshape(-1, 2)
    if len(pts):
        ax.plot(pts[:, 0], pts[:, 1], "X", ms=11, mfc="#e74c3c", mec="k", zorder=5,
                label="pollution source" if label else None)


def _norm_of(run: RunFiles) -> cm.Norm:
    """The animation's colour range when the run made one, else the snapshots' (same rule)."""
    rd = run.summary.get("render") or {}
    if rd.get("vmax"):
        return cm.Norm(float(rd["vmax"]), float(rd.get("linthresh") or 0.0))
    m = float(np.abs(run.snaps["rho"]).max()) if run.snaps is not None else 0.0
    return cm.choose_norm(run.sc, m)


# --- the figures ----------------------------------------------------------------------------

def fig_layout(run: RunFiles, path: Path, paper: bool = True) -> Path:
    """Fig. 1: initial robots, sensors, source, obstacle start and path."""
    sc = run.sc
    fig = _figure(5.6, 5.4)
    ax = fig.add_axes([0.12, 0.1, 0.84, 0.8])
    q = sensor_positions(sc)
    if len(q):
        ax.plot(q[:, 0], q[:, 1], ".", ms=2.5, color="0.35", zorder=1, label=f"sensors ({len(q)})")
    for g in sc.sensors.groups:  # a moving group: its first sensor's path
        if g.steer == "path" and g.waypoints:
            w = np.vstack([group_points(g)[:1], np.asarray(g.waypoints, dtype=np.float64).reshape(-1, 2)])
            ax.plot(w[:, 0], w[:, 1], ":", color="0.35", lw=1.2, zorder=1)
    _obstacle_paths(ax, sc)
    ob = obstacle_positions(sc, 0.0)
    from matplotlib.patches import Circle

    for k, o in enumerate(ob):
        rad = sc.obstacles[k].radius
        ax.plot(o[0], o[1], "o", ms=8, color="k", zorder=4, label="obstacle at t = 0" if k == 0 else None)
        ax.add_patch(Circle(o, rad + sc.avoidance.rho_0, fill=False, ls=":", color="k", lw=1.0, zorder=4))
    _sources(ax, source_positions(sc, 0.0))
    if sc.n_robots:
        _robots(ax, sc.robot_positions)
        ax.plot([], [], "o", ms=9, mfc=_rc(0), mec="k", label=f"robots ({sc.n_robots})")
    _domain(ax, sc)
    ax.legend(loc="upper left", fontsize=7.5, framealpha=0.9)
    ax.set_title(_title(1, "Initial layout of actuators, sensors and obstacle", paper), fontsize=10)
    return _save(fig, path)


def fig_frames(run: RunFiles, d: Path, paper: bool = True) -> list[Path | None]:
    """Figs. 2-5: the renderer's frame (3D field, robots) at t = 1.0, 1.3, 1.8, 3.9 s."""
    try:
        runtime.current()
    except RuntimeError:  # `taichi-mas plot` needs no simulation, only the renderer: start Taichi here
        runtime.init()
    out = []
    norm = _norm_of(run) if run.snaps is not None else None
    for num, t in FRAME_FIGURES:
        data = run.snapshot(t)
        if data is None:
            out.append(None)
            continue
        img = raster.render_frame(data, run.sc, norm=norm)
        H, W = img.shape[:2]
        top = 34
        fig = _figure(W / DPI, (H + top) / DPI)
        ax = fig.add_axes([0, 0, 1, H / (H + top)])
        ax.imshow(img, interpolation="nearest")
        ax.set_axis_off()
        fig.text(0.5, 1 - 0.5 * top / (H + top),
                 _title(num, f"Evolution of the diffusion process at t = {t:g} s", paper, f"The field at t = {t:g} s"),
                 ha="center", va="center", fontsize=11)
        out.append(_save(fig, d / f"fig{num:02d}_frame_t{t:.1f}s.png"))
    return out


def fig_obstacle_distance(run: RunFiles, path: Path, paper: bool = True) -> Path | None:
    """Fig. 6: distance from the obstacle to the two robots that come nearest (robots 3 and 4 in the paper)."""
    sc, s = run.sc, run.series
    if not sc.obstacles or not sc.n_robots:
        return None
    d = {i: s[f"d_obs_{i}"] for i in range(1, sc.n_robots + 1)}
    closest = sorted(sorted(d, key=lambda i: np.nanmin(d[i]))[:2])
    fig, ax = _time_plot()
    for i in closest:
        ax.plot(s["t"], d[i], color=_rc(i - 1), lw=1.8,
                label=f"robot {i} (min {np.nanmin(d[i]):.4f} at t = {s['t'][np.nanargmin(d[i])]:.2f} s)")
    ax.axhline(sc.avoidance.rho_0, color="k", ls="--", lw=1.0, label=f"$\\rho_0$ = {sc.avoidance.rho_0:g}")
    ax.set_xlim(0, sc.time.T)
    ax.set_ylim(0, max(0.3, 1.1 * sc.avoidance.rho_0))
    _finish_time_plot(ax, "distance to the obstacle", _title(6, "Distance between the obstacle and the robots", paper))
    return _save(fig, path)


def fig_trajectories(run: RunFiles, path: Path, paper: bool = True) -> Path | None:
    """Fig. 7: robot trajectories over the whole run."""
    sc, s = run.sc, run.series
    if not sc.n_robots:
        return None
    fig = _figure(5.6, 5.4)
    ax = fig.add_axes([0.12, 0.1, 0.84, 0.8])
    _obstacle_paths(ax, sc)
    _sources(ax, source_positions(sc, 0.0))
    for i in range(1, sc.n_robots + 1):
        x, y = s[f"x_{i}"], s[f"y_{i}"]
        ax.plot(x, y, color=_rc(i - 1), lw=1.8, zorder=3)
        ax.plot(x[0], y[0], "o", ms=5, mfc="white", mec=_rc(i - 1), zorder=4)
    _robots(ax, np.column_stack([[s[f"x_{i}"][-1] for i in range(1, sc.n_robots + 1)],
                                 [s[f"y_{i}"][-1] for i in range(1, sc.n_robots + 1)]]), size=10)
    ax.plot([], [], "o", ms=5, mfc="white", mec="k", label="start")
    ax.plot([], [], "o", ms=8, mfc="0.7", mec="k", label=f"end (t = {s['t'][-1]:g} s)")
    _domain(ax, sc)
    ax.legend(loc="upper left", fontsize=7.5, framealpha=0.9)
    ax.set_title(_title(7, f"Robot trajectories, t \u2264 {s['t'][-1]:g} s", paper), fontsize=10)
    return _save(fig, path)


def _style(key: str, styles: dict | None) -> tuple[str, str, str]:
    """(label, colour, line style) of a curve: the paper's mode styles, or those given."""
    return (styles or MODE_STYLE).get(key, (key, "k", "-"))


def fig_sensor_sum(runs: dict, path: Path, styles: dict | None = None,
                   title: str = "Fig. 8  Evolution of the amount of pollutants") -> Path:
    """Fig. 8: the sum of the sensor readings over time, one curve per mode
    (or per run, with styles: key -> (label, colour, line style))."""
    fig, ax = _time_plot()
    for mode, run in runs.items():
        s = run.series
        label, colour, ls = _style(mode, styles)
        y = s["sensor_sum"]
        k = int(np.argmax(y))
        if mode != "uncontrolled" and y[k] > 0:
            label += f": final {100 * y[-1] / y[k]:.0f} % of peak"
        ax.plot(s["t"], y, color=colour, ls=ls, lw=1.8, label=label)
    ax.set_xlim(0, max(r.sc.time.T for r in runs.values()))
    ax.set_ylim(bottom=min(0.0, min(float(np.min(r.series["sensor_sum"])) for r in runs.values())))
    _finish_time_plot(ax, "sum of sensor measurements", title)
    return _save(fig, path)


def voronoi_cells(points: np.ndarray, Lx: float, Ly: float) -> list[np.ndarray]:
    """Exact Voronoi cells of points in [0, Lx] x [0, Ly]: the box clipped by each bisector half-plane.

    Cell i = {q : 2 (p_j - p_i) . q <= |p_j|^2 - |p_i|^2 for all j} (Sutherland-Hodgman clipping).
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    cells = []
    box = np.array([[0, 0], [Lx, 0], [Lx, Ly], [0, Ly]], dtype=np.float64)
    for i, p in enumerate(pts):
        poly = box
        for j, q in enumerate(pts):
            if j == i or np.allclose(p, q) or len(poly) == 0:
                continue
            n = 2 * (q - p)
            c = q @ q - p @ p
            side = poly @ n - c  # <= 0 inside
            out = []
            for k in range(len(poly)):
                a, b = poly[k], poly[(k + 1) % len(poly)]
                sa, sb = side[k], side[(k + 1) % len(poly)]
                if sa <= 0:
                    out.append(a)
                if (sa < 0 < sb) or (sb < 0 < sa):
                    out.append(a + (b - a) * (sa / (sa - sb)))
            poly = np.array(out).reshape(-1, 2)
        cells.append(poly)
    return cells


def fig_voronoi(run: RunFiles, path: Path, paper: bool = True) -> Path | None:
    """Fig. 9: Voronoi cells at t = 0.6, 1.8, 3.0, 4.2 s: exact cells of the robots, and the
    sensors coloured by the cell the controller used (snapshot labels)."""
    sc = run.sc
    if not sc.n_robots or run.snaps is None:
        return None
    shots = [(t, run.snapshot(t)) for t in VORONOI_TIMES]
    shots = [(t, s) for t, s in shots if s is not None]
    if not shots:
        return None
    fig = _figure(7.6, 7.6)
    light = np.vstack([0.55 + 0.45 * (cm.robot_colour(r) / 255.0) for r in range(sc.n_robots)])
    for k, (t, s) in enumerate(shots):
        ax = fig.add_subplot(2, 2, k + 1)
        lab = np.asarray(s["labels"]).reshape(-1)
        q = s["sensors"]  # where they were at t (moving sensors: their cells are the last update's)
        if len(q) and len(lab) == len(q):
            ok = (lab >= 0) & (lab < sc.n_robots)
            ax.scatter(q[ok, 0], q[ok, 1], s=3.5, c=light[lab[ok]], linewidths=0, zorder=1)
        if sc.n_robots <= 256:
            for cell in voronoi_cells(s["pos"], sc.grid.Lx, sc.grid.Ly):
                if len(cell):
                    cc = np.vstack([cell, cell[:1]])
                    ax.plot(cc[:, 0], cc[:, 1], color="k", lw=1.0, zorder=2)
        if "centroid" in s:
            c = np.asarray(s["centroid"]).reshape(-1, 2)
            ax.plot(c[:, 0], c[:, 1], "+", color="k", ms=7, mew=1.2, zorder=3)
        _robots(ax, s["pos"], size=9)
        _domain(ax, sc)
        ax.set_title(f"t = {t:g} s", fontsize=9)
        ax.tick_params(labelsize=7)
    fig.suptitle(_title(9, "Evolution of Voronoi diagrams (+: cell centroids)", paper,
                        "Voronoi cells (+: cell centroids)"), fontsize=10)
    fig.subplots_adjust(left=0.08, right=0.97, bottom=0.07, top=0.91, wspace=0.25, hspace=0.3)
    return _save(fig, path)


def fig_safe(runs: dict, path: Path, styles: dict | None = None,
             title: str = "Fig. 10  Comparison of two robot deployment methods") -> Path:
    """Fig. 10: the share of sensors in the safe band over time (CVT vs uniform in the paper)."""
    fig, ax = _time_plot()
    shown = {m: r for m, r in runs.items() if m != "uncontrolled"} or runs
    for mode, run in shown.items():
        s = run.series
        label, colour, ls = _style(mode, styles)
        ax.plot(s["t"], 100 * s["safe_fraction"], color=colour, ls=ls, lw=1.8, label=label)
    sc = next(iter(shown.values())).sc
    ax.set_xlim(0, sc.time.T)
    ax.set_ylim(0, 102)
    _finish_time_plot(ax, f"safe sensors [%]  ({sc.sensors.safe_min:g} \u2264 \u03c1 \u2264 {sc.sensors.safe_max:g})",
                      title, legend_loc="lower right")
    return _save(fig, path)


def fig_ledger(run: RunFiles, path: Path, paper: bool = True) -> Path | None:
    """Where the mass went (docs/model.md §13): the field's mass and the
    ledger's three cumulative terms over time; mass(0) + source_in -
    released - boundary_out is the mass again, to round-off (the largest
    residual in the title). None for a series written before the ledger."""
    s = run.series
    if "source_in" not in s:
        return None
    fig, ax = _time_plot()
    res = s["mass"] - s["mass"][0] - s["source_in"] + s["released"] + s["boundary_out"]
    ax.plot(s["t"], s["mass"], color="k", lw=2.0, label="mass of the field")
    ax.plot(s["t"], s["source_in"], color="tab:red", lw=1.6, label="in from the sources (source_in)")
    ax.plot(s["t"], s["released"], color="tab:blue", lw=1.6, label="neutraliser released (released)")
    ax.plot(s["t"], s["boundary_out"], color="tab:green", lw=1.6, ls="--",
            label="out through the boundary (boundary_out)")
    ax.set_xlim(0, run.sc.time.T)
    _finish_time_plot(ax, "mass", _title(11, f"Where the mass went (largest residual {np.max(np.abs(res)):.1g})", paper),
                      legend_loc="upper left")
    return _save(fig, path)


# --- metrics.png: every run's numbers over time -------------------------------------------

MANY_ROBOTS = 16  # more robots than this: metrics.png draws their mean release rate and its range, not each
LEDGER_TERMS = (("source_in", "in from the sources", "tab:red", "-"),
                ("released", "neutraliser released", "tab:blue", "--"),
                ("boundary_out", "out through the boundary", "tab:green", ":"))


def robot_release(series: dict) -> np.ndarray:
    """(rows, robots) each robot's release rate u_i [mass/s] from the series' u_1, u_2, ... columns."""
    cols = sorted((int(k[2:]), k) for k in series if k.startswith("u_") and k[2:].isdigit())
    if not cols:
        return np.zeros((len(series["t"]), 0))
    return np.stack([series[k] for _, k in cols], axis=1)


def metrics_figure(runs: dict, styles: dict | None = None, title: str = "The run's numbers over time"):
    """The figure of metrics.png (not saved): against time, for every run,
    the sensor sum, the field's mass, the safe and overdosed shares, the
    ledger's cumulative terms and the robots' release rates, each panel with
    its unit; a dotted line at each run's reaction time (robots.t_react)."""
    fig = _figure(11.0, 8.0)
    fig.suptitle(title, fontsize=11)
    grid = fig.add_gridspec(3, 2, left=0.08, right=0.98, bottom=0.07, top=0.92, hspace=0.45, wspace=0.22)
    ax_sum, ax_mass, ax_safe, ax_ledger, ax_u = (fig.add_subplot(grid[r, c]) for r, c in
                                                  ((0, 0), (0, 1), (1, 0), (1, 1), (2, 0)))
    several = len(runs) > 1
    for key, run in runs.items():
        s = run.series
        label, colour, ls = _style(key, styles)
        t = s["t"]
        ax_sum.plot(t, s["sensor_sum"], color=colour, ls=ls, lw=1.5, label=label)
        ax_mass.plot(t, s["mass"], color=colour, ls=ls, lw=1.5, label=label)
        ax_safe.plot(t, 100 * s["safe_fraction"], color=colour, ls=ls, lw=1.5, label=label)
        if "overdose_fraction" in s:  # thin, in the run's colour
            ax_safe.plot(t, 100 * s["overdose_fraction"], color=colour, ls=ls, lw=0.7, alpha=0.8)
        if "source_in" in s:
            for col, what, c, tls in LEDGER_TERMS:
                # one run: a colour per term; several: a colour per run, a line style per term
                ax_ledger.plot(t, s[col], color=colour if several else c, ls=tls, lw=1.4,
                               label=(label if col == "source_in" else None) if several else what)
        u = robot_release(s)
        if u.shape[1] and u.shape[1] <= MANY_ROBOTS and not several:
            for i in range(u.shape[1]):
                ax_u.plot(t, u[:, i], color=_rc(i), lw=1.1, label=f"robot {i + 1}")
        elif u.shape[1]:
            ax_u.plot(t, u.mean(axis=1), color=colour, ls=ls, lw=1.5, label=f"{label}: mean of {u.shape[1]}")
            ax_u.fill_between(t, u.min(axis=1), u.max(axis=1), color=colour, alpha=0.18, lw=0,
                              label=f"{label}: least to largest")
        t_react = run.sc.robots.t_react
        for ax in (ax_sum, ax_mass, ax_safe, ax_ledger, ax_u):
            ax.axvline(t_react, color=colour if several else "0.35", ls=":", lw=1.0,
                       label=("robots react" if ax is ax_sum and not several else None))
    if several:  # the line styles of the ledger's terms
        for _, what, _, tls in LEDGER_TERMS:
            ax_ledger.plot([], [], color="0.3", ls=tls, lw=1.4, label=what)
    T = max(r.sc.time.T for r in runs.values())
    panels = ((ax_sum, "Sum of the sensor readings", "Σ readings [mass/area]"),
              (ax_mass, "Mass of the field", "mass"),
              (ax_safe, "Sensors in the safe band (thick) and overdosed (thin)", "sensors [%]"),
              (ax_ledger, "Where the mass went (cumulative)", "mass"),
              (ax_u, "Release rate of the robots", "u [mass/s]"))
    for ax, name, unit in panels:
        ax.set_xlim(0, T)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("t [s]", fontsize=8)
        ax.set_ylabel(unit, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6, loc="best")
    ax_safe.set_ylim(-2, 102)
    notes = fig.add_subplot(grid[2, 1])
    notes.axis("off")
    lines = []
    for key, run in runs.items():
        sm = run.summary
        label = _style(key, styles)[0]
        if "final_over_peak" in sm:
            fop = sm["final_over_peak"]
            ok = fop is not None and math.isfinite(fop)
            lines += [label, f"    sensor sum at the end: {f'{100 * fop:.1f} %' if ok else '-'} of its peak",
                      f"    safe sensors at the end: {100 * sm['final_safe_fraction']:.1f} %"]
    lines = lines[:12]  # four runs' numbers fit; compare.md holds every run's
    lines.append("dotted vertical line: the robots' reaction time (robots.t_react)")
    notes.text(0.0, 1.0, "\n".join(lines), fontsize=8, va="top")
    return fig


def fig_metrics(runs: dict, path: Path, styles: dict | None = None,
                title: str = "The run's numbers over time") -> Path:
    """metrics.png: :func:`metrics_figure`, saved."""
    return _save(metrics_figure(runs, styles, title), path)


__all__ = ["plot_dir", "load_run", "RunFiles", "scenario_from_summary", "voronoi_cells", "fig_layout",
           "fig_frames", "fig_obstacle_distance", "fig_trajectories", "fig_sensor_sum", "fig_voronoi",
           "fig_safe", "fig_ledger", "fig_metrics", "metrics_figure", "PAPER_MODES"]
