"""The animation: a tracker that captures frames during a run and writes a GIF (or MP4).

Every ``render.stride`` steps (and at t = T) :class:`FrameRecorder` resamples
member 0's field onto the view with a kernel, straight from the Taichi field,
and takes the header numbers (the sum of the readings, the safe share) from
the series row of that step, as series.csv has them (noise included). The row
of step n is recorded when the run goes on past n, so a frame waits for its row
before it is drawn.

Two views (render.view, config.render_view): the paper's (raster.Renderer)
and the field view (fieldview.FieldRenderer), whose captured "view" is the
map's aggregated pixels rather than a resampled field.

The colour range is fixed for the run (so frames are comparable):
``render.vmax`` when it is > 0, else, rounded up to a readable number, max
|rho| over all frames (the paper's view, :func:`colormap.choose_norm`) or a
percentile of the polluted pixels of all frames (the field view,
:func:`colormap.percentile_norm`). To know it, the views (f32: at most
``max_view`` nodes a side, or the map's pixels) are kept until the run ends
and drawn then; should they outgrow ``BUFFER_BYTES``, the range is fixed from
the frames kept so far and every later frame is drawn at once. Before the
first step the kernels of a capture and of a frame are compiled (one frame
drawn unseen), timed as ``warm_up_s`` apart from the frames' own times. One palette
serves the whole GIF: a median cut of a few sample frames plus every overlay
colour, so colours do not flicker between frames, and Pillow stores each frame
as the pixels that changed (the rest transparent).
"""

import sys
import time
from pathlib import Path

import numpy as np
import taichi as ti

from .. import engine, fields, mobile
from ..config import render_view
from ..errors import CheckpointError, ConfigError
from ..layouts import obstacle_positions, source_positions
from ..trackers import Tracker
from . import colormap as cm
from . import fieldview, raster, shading
from . import text as tx

BUFFER_BYTES = 256 * 2 ** 20  # views kept before the colour range must be fixed
PALETTE_SAMPLES = 6  # frames the palette is built from
TRAIL_POINTS_PER_FRAME = 8  # trail samples between two frames (smooth curves, bounded memory)


def check_format(sc) -> None:
    """mp4 needs imageio-ffmpeg; say so before the run rather than after it."""
    if sc.render.format == "mp4":
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            raise ConfigError(f"{sc.source_file or sc.name}: render.format = 'mp4' needs imageio-ffmpeg, which "
                              "is not installed: pip install 'taichi-mas[mp4]', or set render.format = 'gif'") from None


def unique_rows(a: np.ndarray) -> np.ndarray:
    """Distinct rows in their first order (Pillow's palette remap needs distinct colours)."""
    _, first = np.unique(a, axis=0, return_index=True)
    return a[np.sort(first)]


def build_palette(images, n_colours: int, reserved) -> np.ndarray:
    """(k, 3) uint8, k <= n_colours - 1: the reserved colours, then a median cut of the images.

    One index stays free, for Pillow to mark unchanged pixels transparent.
    """
    from PIL import Image

    res = unique_rows(np.asarray(reserved, dtype=np.uint8).reshape(-1, 3))[:n_colours - 2]
    free = n_colours - 1 - len(res)
    mosaic = np.concatenate([np.asarray(im)[::2, ::2] for im in images], axis=0)
    q = Image.fromarray(np.ascontiguousarray(mosaic)).quantize(colors=free, method=Image.Quantize.MEDIANCUT)
    cut = np.asarray(q.getpalette()[:3 * free], dtype=np.uint8).reshape(-1, 3)
    used = np.unique(np.asarray(q))
    cut = cut[used[used < len(cut)]]
    return unique_rows(np.concatenate([res, cut], axis=0))[:n_colours - 1]


def palette_image(pal: np.ndarray):
    from PIL import Image

    im = Image.new("P", (1, 1))
    flat = np.zeros((256, 3), dtype=np.uint8)
    flat[:len(pal)] = pal
    # unused entries repeat the first colour, so nearest-colour mapping never picks them
    flat[len(pal):] = pal[0]
    im.putpalette(flat.ravel().tolist())
    return im


def reserved_field_colours(n_colours: int, signed: bool) -> np.ndarray:
    """The field view's reserved colours: its overlays and text, greys, the
    release ramp, then evenly spaced entries of its colour table (flat: no
    shading) up to 80 % of the palette (build_palette keeps the first
    n_colours - 2 of them where the fixed ones alone are more)."""
    cols = list(cm.INK.values()) + list(cm.FIELD_INK.values()) + [tx.TEXT, tx.MUTED, tuple(255 * v for v in shading.BG)]
    cols = np.vstack([np.asarray(cols, dtype=np.float64), cm.release_ramp(), np.linspace(40, 250, 8)[:, None].repeat(3, 1)])
    budget = int(0.8 * (n_colours - 1)) - len(cols)
    table = cm.diverging(cm.N_LUT) if signed else cm.sequential(cm.N_LUT)
    parts = [cols]
    if budget >= 3:
        parts.append(table[np.unique(np.linspace(0, cm.N_LUT - 1, budget).round().astype(int))])
    return np.clip(np.rint(np.vstack(parts)), 0, 255).astype(np.uint8)


def reserved_colours(n_robots: int, n_colours: int) -> np.ndarray:
    """Colours the renderer makes whatever the field, most important first: the overlays and
    text, greys (backdrop, text edges), evenly spaced colour-table entries (top view, colour
    bar) and the same at four darker shades (the lit 3D surface is table colour x shade);
    together at most 80 % of the palette, the rest is left to the median cut.

    A median cut of a few sample frames alone misses what those frames lack (the
    blue half of the table early in a run) and maps it to far colours.
    """
    cols = [cm.robot_colour(r) for r in range(min(n_robots, len(cm.ROBOT_COLOURS)))]
    cols += list(cm.INK.values()) + [tx.TEXT, tx.MUTED, tuple(255 * v for v in shading.BG)]
    cols = np.vstack([np.asarray(cols, dtype=np.float64), np.linspace(40, 250, 8)[:, None].repeat(3, 1)])
    budget = int(0.8 * (n_colours - 1)) - len(cols)
    table = cm.diverging(cm.N_LUT)
    parts = [cols]
    if budget >= 8:
        flat = table[np.unique(np.linspace(0, cm.N_LUT - 1, max(3, int(0.3 * budget))).round().astype(int))]
        k = max(2, int(0.7 * budget / 4))
        rows = table[np.unique(np.linspace(0, cm.N_LUT - 1, k).round().astype(int))]
        parts += [flat] + [rows * f for f in (0.85, 0.7, 0.55, 0.4)]
    return np.clip(np.rint(np.vstack(parts)), 0, 255).astype(np.uint8)


class FrameRecorder(Tracker):
    """Captures member 0 every ``render.stride`` steps and at the end; writes ``<name>.gif`` (or .mp4)."""

    def __init__(self, sc, out_dir: Path, quiet: bool = False, progress=None):
        """progress: a trackers.Progress, told how the drawing after the run goes."""
        check_format(sc)
        self.progress = progress
        rd = sc.render
        self.sc = sc
        self.out_dir = Path(out_dir)
        self.quiet = quiet
        self.interval = rd.stride
        self.path = self.out_dir / f"{sc.name}.{rd.format}"
        self.view_kind = render_view(sc)  # "paper" or "field"
        self.flay = fieldview.layout_of(sc) if self.view_kind == "field" else None
        self.nvx, self.nvy = raster.view_size(sc.grid.nx, sc.grid.ny, rd.max_view)
        self.trail_every = max(1, rd.stride // TRAIL_POINTS_PER_FRAME)
        self.norm: cm.Norm | None = None
        self.scene: raster.Scene | None = None
        self.fscene: fieldview.FieldScene | None = None  # the field view's range and tables
        self.release_max = 0.0  # the largest release rate of the frames' rows (the field view's bar)
        self.pending: list = []  # (frame, trail counts, view) before the range is fixed
        self.pending_bytes = 0  # of the views in pending
        self.encoded: list = []  # palette indices per frame (gif)
        self.max_abs = 0.0
        self.numbers: list[tuple] = []  # (t, sum of readings, safe share) of each frame, as printed
        self.waiting: list = []  # (frame, trail count, view) whose series row has not been recorded yet
        self.row_stats: dict[int, tuple] = {}  # step -> (sum of readings, safe share) of member 0, frame steps only
        self._rows_seen = 0  # rows of member 0 taken so far
        self.n_frames = 0
        self.t_capture = self.t_draw = self.t_encode = 0.0
        self.t_readback = 0.0  # the captured views' and the frames' copies to the host (out of capture and draw)
        self.t_warm_up = 0.0  # compiling the kernels and one unseen frame, before the first step
        self.first_draw_s = 0.0
        self.bytes = 0
        self.fixed_early = False
        self._done: set[int] = set()
        self._writer = None
        self._palette = None

    # --- the Tracker protocol ------------------------------------------------------------
    def initialize(self, sim) -> None:
        self.n_robots = sim.shape.n_robots
        self.n_sensors = sim.shape.n_sensors
        self._n_total = sim.n_total
        if self.flay is not None:
            self.rnd = fieldview.get_renderer(self.flay)
            # small obstacles and robots are discs, and sensors where they are few enough to be drawn
            # (a field sized for a million is uploaded at every frame); outlines, influence and
            # "inside" are rings; a source is four segments
            drawn = sim.shape.n_sensors if sim.shape.n_sensors <= fieldview.MOST_SENSORS_DRAWN else 0
            self.rnd.reserve(discs=drawn + len(self.sc.obstacles) + self.n_robots + 16,
                             rings=2 * len(self.sc.obstacles) + self.n_robots + 16,
                             segs=4 * len(self.sc.sources) + 64)
        else:
            self.rnd = raster.get_renderer(self.sc.render.width, self.sc.render.height, self.nvx, self.nvy)
            # every trail step is two segments (line and halo); sensors, obstacles, robots are discs;
            # an obstacle's influence is a ring
            n_trail = sim.n_total // self.trail_every + 2
            self.rnd.reserve(discs=sim.shape.n_sensors + len(self.sc.obstacles) + self.n_robots + 16,
                             rings=len(self.sc.obstacles),
                             segs=2 * self.n_robots * n_trail + 2 * len(self.sc.sources)
                             + sum(len(o.waypoints) for o in self.sc.obstacles) + 16)
        self.trail = np.zeros((self.n_robots, 64, 2))
        self.trail_n = 0
        self._chunks = 0
        self._row = 0
        t0 = time.perf_counter()
        self._warm_up_capture(sim)
        self.t_warm_up = time.perf_counter() - t0
        self._capture(sim)
        t0 = time.perf_counter()
        self._warm_up_draw()
        self.t_warm_up += time.perf_counter() - t0

    def _warm_up_capture(self, sim) -> None:
        """Compile the capture's kernels before the first step, as the
        simulation compiles its own (Simulation._warm_up): timed apart from
        the frames' shares, as compiling is apart from stepping."""
        if self.flay is not None:
            self.rnd.resample(sim.st.rho, 0, sim.parity, self.flay)
        else:
            self.rnd.resample(sim.st.rho, 0, sim.parity)
            self.rnd.view_max_abs()
        fields.to_numpy(self.rnd.view)

    def _warm_up_draw(self) -> None:
        """Draw the first frame once, unseen, with a stand-in colour range: it
        compiles the frame's kernels and lays out the text. The frame is drawn
        again, with the run's range, once that is known."""
        frame, _, view = self.waiting[0]
        norm = cm.Norm(vmax=1.0, linthresh=0.1)
        scene = raster.Scene.from_scenario(self.sc, norm)
        fields.from_numpy(self.rnd.view, view)
        if self.flay is not None:
            self.rnd.draw_image(scene, fieldview.FieldScene(norm, False, 0.0, self.flay.window), frame)
        else:
            self.rnd.draw_image(scene, frame)

    def handle(self, sim) -> None:
        # handle runs at every tracker's stops; frames are at multiples of the stride and at T
        if sim.n % self.interval == 0 or sim.n == sim.n_total:
            self._capture(sim)

    def finalize(self, sim) -> None:
        self._take_rows(sim)  # the final row: every frame has its numbers now
        self._release_waiting()
        if self.norm is None:
            self._fix_range()
        t0 = time.perf_counter()
        self.out_dir.mkdir(parents=True, exist_ok=True)
        if self.sc.render.format == "gif":
            import imageio.v3 as iio

            iio.imwrite(self.path, np.stack(self.encoded), plugin="pillow", mode="L", is_batch=True,
                        palette=self._palette.ravel().tobytes(), loop=0,
                        duration=int(round(1000 / self.sc.render.fps)), optimize=True)
            self.encoded = []
        else:
            self._writer.close()
        self.t_encode += time.perf_counter() - t0
        self.bytes = self.path.stat().st_size
        if self.progress is not None:
            self.progress.end()

    def report(self) -> tuple[dict, dict]:
        """(what the animation is, how long it took): the first is the same
        on every machine, the second is not."""
        total = self.t_capture + self.t_draw + self.t_readback + self.t_encode
        what = {
            "path": str(self.path),
            "view": self.view_kind,
            "frames": self.n_frames,
            "bytes": self.bytes,
            "vmax": self.norm.vmax if self.norm else None,
            "linthresh": self.norm.linthresh if self.norm else None,
            "range_fixed_early": self.fixed_early,
        }
        timing = {
            "ms_per_frame": 1000 * total / max(self.n_frames, 1),
            "render_time_s": total,
            "capture_time_s": self.t_capture,
            "draw_time_s": self.t_draw,
            "read_back_time_s": self.t_readback,
            "encode_time_s": self.t_encode,
            "first_draw_s": self.first_draw_s,
            "warm_up_s": self.t_warm_up,
        }
        return what, timing

    # --- checkpoints (taichi_mas/checkpoint.py) ------------------------------------------------
    _STATE = ("pending", "pending_bytes", "encoded", "max_abs", "numbers", "waiting", "row_stats", "_rows_seen",
              "n_frames", "fixed_early", "_done", "_palette", "norm", "trail", "trail_n", "_chunks", "_row",
              "first_draw_s", "t_capture", "t_draw", "t_readback", "t_encode", "fscene", "release_max")  # the timings too: a resumed run's shares

    def checkpoint_state(self) -> dict:
        """The frames so far and what the later ones need; an mp4 stream
        already being written cannot be saved (its encoder holds the frames)."""
        if self._writer is not None:
            raise CheckpointError(f"{self.path}: an mp4 whose frames outgrew the buffer is being written as it "
                                  "goes and cannot be checkpointed; use render.format = 'gif', a larger "
                                  "render.stride, or run.checkpoint_every = 0")
        return {k: getattr(self, k) for k in self._STATE}

    def restore_state(self, state: dict) -> None:
        for k, v in state.items():
            setattr(self, k, v)
        if self.norm is not None:
            self.scene = raster.Scene.from_scenario(self.sc, self.norm)
        if self._palette is not None:
            self._palette_im = palette_image(self._palette)

    # --- capture -----------------------------------------------------------------------------
    def _capture(self, sim) -> None:
        if sim.n in self._done:
            return
        self._done.add(sim.n)
        t0 = time.perf_counter()
        self._take_rows(sim)
        st = sim.st
        if self.flay is not None:
            self.rnd.resample(st.rho, 0, sim.parity, self.flay)
        else:
            self.rnd.resample(st.rho, 0, sim.parity)
        t = sim.t
        frame = raster.Frame(t=t, pos=fields.to_numpy(st.pos)[0, :self.n_robots].copy(),
                             obstacles=obstacle_positions(self.sc, t), sources=source_positions(self.sc, t),
                             step=sim.n, sensors=mobile.positions(st) if st.moving_sensors else None)
        ti.sync()  # the capture kernels' time stays the capture's (a GPU runs them asynchronously)
        t1 = time.perf_counter()
        view = fields.to_numpy(self.rnd.view)
        t_back = time.perf_counter() - t1
        self.t_readback += t_back
        if self.norm is None and self.flay is None:
            self.max_abs = max(self.max_abs, self.rnd.view_max_abs())
        self.waiting.append((frame, self.trail_n, view))
        self.t_capture += time.perf_counter() - t0 - t_back
        self._release_waiting()

    def _release_waiting(self) -> None:
        """Frames whose row has been recorded get its numbers and go on: kept
        until the colour range is fixed, else drawn at once."""
        while self.waiting and self.waiting[0][0].step < self._rows_seen:
            frame, n_trail, view = self.waiting.pop(0)
            stats = self.row_stats.pop(frame.step)
            if self.n_sensors:
                frame.sensor_sum, frame.safe_fraction = float(stats[0]), float(stats[1])
            if len(stats) > 2:  # (a checkpoint of an earlier version kept only the first two)
                frame.mass, frame.release, frame.inside = float(stats[2]), stats[3], stats[4]
                u = stats[3][np.isfinite(stats[3])]
                if len(u):
                    self.release_max = max(self.release_max, float(u.max()))
            self.numbers.append((frame.t, frame.sensor_sum, frame.safe_fraction))
            if self.norm is None:
                self.pending.append((frame, n_trail, view))
                self.pending_bytes += view.nbytes
                if self.pending_bytes > BUFFER_BYTES:
                    self.fixed_early = True
                    self._fix_range(after_run=False)
            else:
                self._draw_and_encode(frame, n_trail, view)

    def _take_rows(self, sim) -> None:
        """From the rows added since the last call: the header numbers of each
        row, and the robot positions of every trail_every-th step for the trails."""
        cols = np.array([[engine.N_BASE + engine.N_PER_ROBOT * r + engine.R_X,
                          engine.N_BASE + engine.N_PER_ROBOT * r + engine.R_Y] for r in range(self.n_robots)],
                        dtype=int).reshape(-1, 2)
        col_u = engine.N_BASE + engine.N_PER_ROBOT * np.arange(self.n_robots) + engine.R_U
        col_d = engine.N_BASE + engine.N_PER_ROBOT * np.arange(self.n_robots) + engine.R_DOBS
        for rows in sim.rows[self._chunks:]:
            rows = rows[0]
            k = np.arange(self._row, self._row + len(rows))
            for n in k[(k % self.interval == 0) | (k == self._n_total)]:  # the frames' steps
                row = rows[n - self._row]
                # a NaN distance (no obstacle) compares False: not inside
                self.row_stats[int(n)] = (row[engine.C_SUM], row[engine.C_SAFE], row[engine.C_MASS],
                                          row[col_u].copy(), row[col_d] < 0)
            self._rows_seen = self._row + len(rows)
            keep = rows[k % self.trail_every == 0]
            self._row += len(rows)
            if not len(keep) or not self.n_robots:
                continue
            xy = keep[:, cols].transpose(1, 0, 2)  # (n_robots, m, 2)
            need = self.trail_n + xy.shape[1]
            if need > self.trail.shape[1]:
                grown = np.zeros((self.n_robots, max(need, 2 * self.trail.shape[1]), 2))
                grown[:, :self.trail_n] = self.trail[:, :self.trail_n]
                self.trail = grown
            self.trail[:, self.trail_n:need] = xy
            self.trail_n = need
        self._chunks = len(sim.rows)

    # --- drawing ------------------------------------------------------------------------------
    def _fix_range(self, after_run: bool = True) -> None:
        """The colour range from the frames kept so far; then draw them all
        (after_run: the run is over, so the drawing is reported as its own phase)."""
        if self.flay is not None:
            self.fscene = fieldview.field_scene(self.sc, [v for _, _, v in self.pending], self.release_max)
            self.norm = self.fscene.norm
        else:
            self.norm = cm.choose_norm(self.sc, self.max_abs)
        self.scene = raster.Scene.from_scenario(self.sc, self.norm)
        if self.fixed_early and not self.quiet:
            print(f"render: colour range fixed at +-{self.norm.vmax:g} from the first {len(self.pending)} frames "
                  f"(they outgrew {BUFFER_BYTES >> 20} MB); set render.vmax to choose it", file=sys.stderr)
        pending, self.pending, self.pending_bytes = self.pending, [], 0
        if not pending:
            return
        drawn = {}
        if self.sc.render.format == "gif":
            picks = sorted(set(np.linspace(0, len(pending) - 1, min(PALETTE_SAMPLES, len(pending))).round()
                               .astype(int).tolist()))
            for k in picks:
                drawn[k] = self._draw(*pending[k])
            n_colours = self.sc.render.palette_colors
            reserved = (reserved_field_colours(n_colours, self.fscene.signed) if self.fscene is not None
                        else reserved_colours(self.n_robots, n_colours))
            self._palette = build_palette(list(drawn.values()), n_colours, reserved)
            self._palette_im = palette_image(self._palette)
        else:
            import imageio.v2 as iio2

            self.out_dir.mkdir(parents=True, exist_ok=True)
            self._writer = iio2.get_writer(self.path, fps=self.sc.render.fps, codec="libx264", quality=8)
        for k, (frame, n_trail, view) in enumerate(pending):
            im = drawn.pop(k, None)
            if im is None:
                im = self._draw(frame, n_trail, view)
            self._encode(im)
            if after_run and self.progress is not None:
                self.progress.phase("render", k + 1, len(pending), "frames")

    def _draw_and_encode(self, frame, n_trail, view) -> None:
        self._encode(self._draw(frame, n_trail, view))

    def _draw(self, frame, n_trail, view):
        t0 = time.perf_counter()
        back0 = self.rnd.t_readback
        if view is not None:
            fields.from_numpy(self.rnd.view, view)
        if self.fscene is not None:
            im = self.rnd.draw_image(self.scene, self.fscene, frame)
        else:
            frame.trails = [self.trail[r, :n_trail] for r in range(self.n_robots)]
            im = self.rnd.draw_image(self.scene, frame)
        dt = time.perf_counter() - t0
        if self.n_frames == 0 and not self.first_draw_s:
            self.first_draw_s = dt  # the kernels were compiled by _warm_up_draw
        back = self.rnd.t_readback - back0  # the frame's copy to the host (Canvas._finish)
        self.t_draw += dt - back
        self.t_readback += back
        return im

    def _encode(self, im) -> None:
        from PIL import Image

        t0 = time.perf_counter()
        if self.sc.render.format == "gif":
            q = np.array(im.quantize(palette=self._palette_im, dither=Image.Dither.NONE))
            q[q >= len(self._palette)] = 0  # the padding entries repeat colour 0
            self.encoded.append(q)
        else:
            self._writer.append_data(np.asarray(im))
        self.n_frames += 1
        self.t_encode += time.perf_counter() - t0


__all__ = ["FrameRecorder", "build_palette", "check_format", "BUFFER_BYTES"]
