"""Per-frame cost of the renderer: the paper's view at two frame sizes, and
the field view at three frame sizes and three swarm sizes on a 4096^2 field.

    .venv/bin/python benchmarks/render_bench.py [--view paper|field|both]

The paper's view (measure_render):
Renders the saved states of a paper run (snapshots at t = 0, 0.6, ..., 4.2 s)
at 512 x 256 and 1024 x 512: the draw (Taichi kernels, readback, text) and the
GIF palette quantisation, median of 5 passes over the snapshots, compile
excluded. `measure_render()` is what `taichi-mas bench` calls.

The field view (measure_field_view): frames of 512^2, 1024^2 and 2048^2
pixels with 16, 1,024 and 16,384 robots over a 4096^2 field.
"""

import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from taichi_mas.configs import path as config_path



def measure_render(sizes=((512, 256), (1024, 512)), passes: int = 5) -> list[dict]:
    import taichi as ti
    from PIL import Image

    from taichi_mas import config, runtime
    from taichi_mas.render import colormap as cm
    from taichi_mas.render import raster
    from taichi_mas.render.animation import build_palette, palette_image, reserved_colours
    from taichi_mas.runner import run_scenario

    try:
        runtime.current()
    except RuntimeError:
        runtime.init("cpu", "f64")
    sc = config.load(config_path("paper_icma05.toml"))
    with tempfile.TemporaryDirectory() as d:
        run_scenario(sc, d, quiet=True, render=False)
        snap = dict(np.load(Path(d) / "snapshots.npz"))
    norm = cm.choose_norm(sc, float(np.abs(snap["rho"]).max()))
    out = []
    for W, H in sizes:
        r = raster.get_renderer(W, H, sc.grid.nx, sc.grid.ny)
        scene = raster.Scene.from_scenario(sc, norm)
        frames = [raster.Frame(t=float(snap["t"][k]), pos=snap["pos"][k], obstacles=snap["obstacles"][k],
                               sources=snap["sources"][k], trails=[np.zeros((0, 2))] * sc.n_robots,
                               sensor_sum=1.0, safe_fraction=0.5) for k in range(len(snap["t"]))]
        t0 = time.perf_counter()
        r.upload(snap["rho"][0])
        r.draw_image(scene, frames[0])
        warm = time.perf_counter() - t0
        draw, quant, ims = [], [], [None] * len(frames)
        for _ in range(passes):
            for k, fr in enumerate(frames):
                r.upload(snap["rho"][k])
                ti.sync()
                t0 = time.perf_counter()
                ims[k] = r.draw_image(scene, fr)
                draw.append(time.perf_counter() - t0)
        pal = palette_image(build_palette(ims, 256, reserved_colours(sc.n_robots, 256)))
        for _ in range(passes):
            for im in ims:
                t0 = time.perf_counter()
                im.quantize(palette=pal, dither=Image.Dither.NONE)
                quant.append(time.perf_counter() - t0)
        out.append({"width": W, "height": H, "draw_ms": 1e3 * statistics.median(draw),
                    "quantise_ms": 1e3 * statistics.median(quant), "first_draw_s": warm})
    return out


FIELD_OUTPUTS = (512, 1024, 2048)  # frames of N x N pixels


def plume_field(n: int):
    """configs/large_4096.toml's four plumes on n x n nodes (Gaussians of 20
    nodes) and a needle one node wide at each source, in a Taichi field
    rho[b, parity, i, j] as a run holds it (f64)."""
    import taichi as ti

    from taichi_mas import config, fields, runtime
    from taichi_mas.layouts import source_positions

    try:
        runtime.current()
    except RuntimeError:
        runtime.init("cpu", "f64")
    base = config.load(config_path("large_4096.toml"), [f"grid.nx={n}", f"grid.ny={n}"])
    x = np.linspace(0.0, base.grid.Lx, n)
    y = np.linspace(0.0, base.grid.Ly, n)
    rho = np.zeros((n, n))
    h = x[1] - x[0]
    for sx, sy in source_positions(base, 0.0):
        gx, gy = np.exp(-((x - sx) / (20 * h)) ** 2), np.exp(-((y - sy) / (20 * h)) ** 2)
        rho += 0.5 * gx[:, None] * gy[None, :]
        rho[int(round(sx / h)), int(round(sy / h))] += 8.0
    field = ti.field(ti.f64, shape=(1, 2, n, n))
    fields.from_numpy(field, np.stack([rho, rho])[None])
    return field


def measure_aggregate(outputs=FIELD_OUTPUTS, n: int = 4096, passes: int = 5) -> list[dict]:
    """ms of FieldRenderer.resample (the field view's capture kernels) on an
    n x n f64 field, in two passes (the default) and in one, alternating,
    each the median of ``passes`` after one that compiles."""
    import taichi as ti

    from taichi_mas.render import fieldview

    field = plume_field(n)
    out = []
    for size in outputs:
        lay = fieldview.FieldLayout(size, size, 1.0, 1.0, (0.0, 1.0, 0.0, 1.0))
        rnd = fieldview.get_renderer(lay)
        ms = {True: [], False: []}
        try:
            for two in (True, False):
                rnd.two_pass = two
                rnd.resample(field, 0, 0, lay)
            for _ in range(passes):
                for two in (True, False):
                    rnd.two_pass = two
                    ti.sync()
                    t0 = time.perf_counter()
                    rnd.resample(field, 0, 0, lay)
                    ti.sync()
                    ms[two].append(1e3 * (time.perf_counter() - t0))
        finally:
            rnd.two_pass = True
        out.append({"frame_px": size, "map_px": lay.map_box[2], "grid": n, "two_pass_ms": statistics.median(ms[True]),
                    "one_pass_ms": statistics.median(ms[False])})
    return out
FIELD_ROBOTS = (16, 1024, 16384)


def measure_field_view(outputs=FIELD_OUTPUTS, robots=FIELD_ROBOTS, n: int = 4096, frames: int = 5) -> list[dict]:
    """ms per frame of the field view (render.view = "field") on an n x n field in f64.

    The field: configs/large_4096.toml's four plumes (Gaussians of 20 nodes)
    and a needle one node wide at each source, in a Taichi field as a run
    holds it. For each frame size and robot count (a lattice, as the
    config's, with random release rates): capture (aggregate the field to
    the map and read the map back), draw (the frame's kernels, its read-back
    and text) and encode (the GIF quantisation against a fixed palette),
    each the median of ``frames`` frames, after one frame that compiles.
    """
    import taichi as ti
    from PIL import Image

    from taichi_mas import config, fields
    from taichi_mas.layouts import robot_positions, source_positions
    from taichi_mas.render import fieldview, raster
    from taichi_mas.render.animation import build_palette, palette_image, reserved_field_colours

    field = plume_field(n)
    rng = np.random.default_rng(0)
    out = []
    for size in outputs:
        for n_robots in robots:
            sc = config.load(config_path("large_4096.toml"), [
                f"grid.nx={n}", f"grid.ny={n}", "render.view='field'", f"render.width={size}",
                f"render.height={size}", f"robots.count={n_robots}"])
            lay = fieldview.layout_of(sc)
            rnd = fieldview.get_renderer(lay)
            rnd.reserve(discs=n_robots + 64, rings=n_robots + 64, segs=64)
            rnd.resample(field, 0, 0, lay)
            view = fields.to_numpy(rnd.view)
            fs = fieldview.field_scene(sc, [view], 1e-3)
            scene = raster.Scene.from_scenario(sc, fs.norm)
            pos = np.asarray(robot_positions(sc), dtype=np.float64)
            frame = raster.Frame(t=0.1, pos=pos, obstacles=np.zeros((0, 2)), sources=source_positions(sc, 0.0),
                                 mass=1.0, safe_fraction=0.9, release=rng.uniform(0, 1e-3, n_robots),
                                 inside=np.zeros(n_robots, dtype=bool))
            im = rnd.draw_image(scene, fs, frame)  # compiles
            pal = palette_image(build_palette([im], 256, reserved_field_colours(256, fs.signed)))
            cap, draw, enc = [], [], []
            for _ in range(frames):
                ti.sync()
                t0 = time.perf_counter()
                rnd.resample(field, 0, 0, lay)
                view = fields.to_numpy(rnd.view)
                t1 = time.perf_counter()
                fields.from_numpy(rnd.view, view)
                im = rnd.draw_image(scene, fs, frame)
                t2 = time.perf_counter()
                im.quantize(palette=pal, dither=Image.Dither.NONE)
                t3 = time.perf_counter()
                cap.append(t1 - t0)
                draw.append(t2 - t1)
                enc.append(t3 - t2)
            mx, my, mw, mh, _ = lay.map_box
            out.append({"frame_px": size, "map_px": mw, "robots": n_robots, "grid": n,
                        "capture_ms": 1e3 * statistics.median(cap), "draw_ms": 1e3 * statistics.median(draw),
                        "encode_ms": 1e3 * statistics.median(enc),
                        "total_ms": 1e3 * (statistics.median(cap) + statistics.median(draw) + statistics.median(enc))})
    return out


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description="ms per frame of the paper's view and of the field view")
    ap.add_argument("--view", choices=("paper", "field", "aggregate", "both"), default="both",
                    help="aggregate: the field view's capture in two passes against one")
    a = ap.parse_args()
    if a.view in ("paper", "both"):
        for row in measure_render():
            print(f"paper view {row['width']}x{row['height']}: draw {row['draw_ms']:.1f} ms/frame, GIF quantise "
                  f"{row['quantise_ms']:.1f} ms/frame (first draw incl. compile {row['first_draw_s']:.2f} s)")
    if a.view == "aggregate":
        print("the field view's capture of a 4096^2 f64 field: frame px, map px: two passes, one pass (ms)")
        for r in measure_aggregate():
            print(f"  {r['frame_px']:>5} {r['map_px']:>5}: {r['two_pass_ms']:6.1f} {r['one_pass_ms']:6.1f}")
    if a.view in ("field", "both"):
        print("field view of a 4096^2 f64 field: frame px, map px, robots: capture + draw + encode = total ms/frame")
        for r in measure_field_view():
            print(f"  {r['frame_px']:>5} {r['map_px']:>5} {r['robots']:>6}: {r['capture_ms']:6.1f} + {r['draw_ms']:6.1f}"
                  f" + {r['encode_ms']:6.1f} = {r['total_ms']:6.1f}")
