"""Per-frame cost of the renderer at two frame sizes, side by side.

    .venv/bin/python benchmarks/render_bench.py

Renders the saved states of a paper run (snapshots at t = 0, 0.6, ..., 4.2 s)
at 512 x 256 and 1024 x 512: the draw (Taichi kernels, readback, text) and the
GIF palette quantisation, median of 5 passes over the snapshots, compile
excluded. `measure_render()` is what `taichi-mas bench` calls.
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


if __name__ == "__main__":
    for row in measure_render():
        print(f"{row['width']}x{row['height']}: draw {row['draw_ms']:.1f} ms/frame, GIF quantise "
              f"{row['quantise_ms']:.1f} ms/frame (first draw incl. compile {row['first_draw_s']:.2f} s)")
