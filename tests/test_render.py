"""Offscreen rendering: colours, pixels where the geometry says, the z-buffer, the GIF, the figures.

Every render here uses one frame size (W x H) and the paper's 31 x 31 view,
so the kernels compile once for the module (tests/conftest.py starts Taichi).
"""

import math

import numpy as np
import pytest

from taichi_mas import config, engine
from taichi_mas.render import colormap as cm
from taichi_mas.render import raster, shading

W, H = 512, 256
PAPER = "configs/paper_icma05.toml"


@pytest.fixture(scope="module")
def rnd():
    r = raster.get_renderer(W, H, 31, 31)
    yield r
    r.mesh_lines, r.ambient, r.diffuse = True, raster.AMBIENT, raster.DIFFUSE


def scene(norm, sensors=()):
    return raster.Scene(Lx=1.0, Ly=1.0, norm=norm, sensors=np.asarray(sensors, dtype=float).reshape(-1, 2),
                        obstacle_radius=np.zeros(0), influence=0.05)


def draw(rnd, field, pos=(), norm=cm.Norm(0.4, 0.02)):
    rnd.upload(np.broadcast_to(np.asarray(field, dtype=float), (31, 31)))
    frame = raster.Frame(t=0.0, pos=np.asarray(pos, dtype=float).reshape(-1, 2), obstacles=np.zeros((0, 2)),
                         sources=np.zeros((0, 2)))
    return rnd.draw(scene(norm), frame, text=False).astype(np.int64)


def u8(rgb):
    """The kernels' conversion of a 0..255 colour through 0..1 floats."""
    return np.floor(np.asarray(rgb, dtype=np.float64) / 255.0 * 255.0 + 0.5).astype(np.int64)


# --- colours ------------------------------------------------------------------------------

def test_lab_matches_reference_values():
    # Lindbloom's calculator (sRGB, D65): white = (100, 0, 0), pure red = (53.2408, 80.0925, 67.2032)
    assert np.allclose(cm.srgb_to_lab([255, 255, 255]), [100, 0, 0], atol=1e-3)
    assert np.allclose(cm.srgb_to_lab([255, 0, 0]), [53.2408, 80.0925, 67.2032], atol=1e-3)
    rgb = np.random.default_rng(1).uniform(0, 255, (50, 3))
    assert np.allclose(cm.lab_to_srgb(cm.srgb_to_lab(rgb)), rgb, atol=1e-8)


def test_colormap_zero_is_neutral_and_ends_are_ends():
    t = cm.diverging(cm.N_LUT)
    mid = (cm.N_LUT - 1) // 2
    assert np.allclose(t[mid], cm.NEUTRAL, atol=1e-6)
    assert np.allclose(t[0], cm.BLUE, atol=1e-6) and np.allclose(t[-1], cm.RED, atol=1e-6)
    assert np.array_equal(cm.lookup(t, 0.0), t[mid])
    assert np.array_equal(cm.lookup(t, -1.0), t[0]) and np.array_equal(cm.lookup(t, 1.0), t[-1])
    # straight lines in CIELAB: every step of a half moves the same distance (no gamut clipping);
    # the ends have equal lightness, so the halves' steps agree to 0.1 %
    step = np.linalg.norm(np.diff(cm.srgb_to_lab(t), axis=0), axis=1)
    lo, hi = step[:mid], step[mid:]
    assert np.ptp(lo) < 1e-9 * lo[0] and np.ptp(hi) < 1e-9 * hi[0]
    assert abs(lo[0] - hi[0]) < 1e-3 * lo[0]
    with pytest.raises(ValueError, match="odd"):
        cm.diverging(256)


def test_norm_is_signed_symmetric_and_invertible():
    n = cm.Norm(0.4, 0.02)
    assert n(0.0) == 0.0 and n(0.4) == pytest.approx(1.0) and n(-0.4) == pytest.approx(-1.0)
    assert n(5.0) == 1.0 and n(-5.0) == -1.0
    v = np.linspace(-0.4, 0.4, 41)
    assert np.allclose(n.inverse(n(v)), v, rtol=1e-12, atol=1e-15)
    # slope at 0 of log(1 + v/c) / log(1 + vmax/c) is 1 / (c log(1 + vmax/c))
    assert n(1e-9) / 1e-9 == pytest.approx(1 / (0.02 * math.log(21)), rel=1e-6)
    assert cm.Norm(0.4, 0.0)(0.1) == pytest.approx(0.25)
    with pytest.raises(ValueError, match="render.vmax"):
        cm.Norm(0.0, 0.02)


def test_colour_range_rule():
    sc = config.load(PAPER)
    assert cm.nice_ceil(0.339) == 0.4 and cm.nice_ceil(0.02) == 0.02 and cm.nice_ceil(0.0201) == 0.025
    n = cm.choose_norm(sc, 0.339)
    assert (n.vmax, n.linthresh) == (0.4, sc.sensors.safe_max)
    assert cm.choose_norm(config.load(PAPER, ["render.vmax=0.07"]), 0.339).vmax == 0.07
    assert cm.choose_norm(sc, 0.0).vmax == sc.sensors.safe_max  # a zero field still gets a range


# --- the top view ---------------------------------------------------------------------------

def test_constant_field_has_its_table_colour(rnd):
    norm = cm.Norm(0.4, 0.02)
    img = draw(rnd, 0.013, norm=norm)
    lay = raster.Layout(W, H, 1.0, 1.0)
    px = lay.to_px(np.array([[0.5, 0.5], [0.1, 0.9], [0.93, 0.07]])).astype(int)
    want = u8(cm.lookup(cm.diverging(cm.N_LUT), norm(0.013)))
    for x, y in px:
        assert np.abs(img[y, x] - want).max() <= 1  # f32 interpolation of s may round one step apart


def test_robot_disc_is_centred_on_its_world_position(rnd):
    p = (0.3, 0.7)
    img = draw(rnd, 0.0, pos=[p])
    lay = raster.Layout(W, H, 1.0, 1.0)
    fill = u8(cm.robot_colour(0))
    ys, xs = np.nonzero(np.all(img == fill, axis=-1))
    centre = lay.to_px(np.array(p))
    # the fill pixels are the pixel centres within the fill radius: symmetric about the
    # centre up to one pixel per row/column, so the centroid is within half a pixel
    assert len(xs) > 20
    assert abs(xs.mean() + 0.5 - centre[0]) < 0.5 and abs(ys.mean() + 0.5 - centre[1]) < 0.5
    r_fill = raster.robot_radius_px(lay, 1) - 1.4 * lay.ui
    assert np.hypot(xs + 0.5 - centre[0], ys + 0.5 - centre[1]).max() <= r_fill + 1e-9
    assert np.array_equal(img[int(centre[1]), int(centre[0])], fill)


def test_voronoi_boundary_lies_on_the_bisector(rnd):
    a, b = np.array([0.25, 0.3]), np.array([0.7, 0.65])
    img = draw(rnd, 0.0, pos=[a, b])
    lay = raster.Layout(W, H, 1.0, 1.0)
    mx0, my0, s = lay.map_rect
    lum = img.sum(-1)
    neutral = u8(cm.NEUTRAL).sum()
    ys, xs = np.nonzero(lum < neutral - 60)
    # world coordinates of those pixel centres, inside the map and away from the robot discs
    w = np.column_stack([(xs + 0.5 - mx0) / s, 1.0 - (ys + 0.5 - my0) / s])
    inside = np.all((w > 2 / s) & (w < 1 - 2 / s), axis=1)
    far = np.minimum(np.linalg.norm(w - a, axis=1), np.linalg.norm(w - b, axis=1)) > 14 / s
    w = w[inside & far]
    # signed distance to the perpendicular bisector of a and b, in pixels
    n = (b - a) / np.linalg.norm(b - a)
    d_px = np.abs((w - 0.5 * (a + b)) @ n) * s
    half_width = 0.6 * lay.ui + 0.5  # the line's half width plus the one-pixel antialiasing ramp
    assert len(w) > 0.8 * (1.0 * s)  # a line, about as long as the bisector's chord of the domain
    assert d_px.max() <= half_width


# --- the 3D view ------------------------------------------------------------------------------

def polygon_area(p):
    x, y = p[:, 0], p[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def test_flat_field_renders_one_flat_shade(rnd):
    rnd.mesh_lines = False
    try:
        img = draw(rnd, 0.0)
    finally:
        rnd.mesh_lines = True
    lay = raster.Layout(W, H, 1.0, 1.0)
    # a flat field's normal is (0, 0, 1): shade = ambient + diffuse * light_z everywhere
    shade = raster.AMBIENT + raster.DIFFUSE * max(0.0, lay.light()[2])
    table = cm.diverging(cm.N_LUT)
    want = np.floor(np.float32(table[(cm.N_LUT - 1) // 2] / 255.0) * np.float32(shade) * 255.0 + 0.5)
    left = img[:, : W // 2]
    hit = np.all(np.abs(left - want) <= 1, axis=-1)
    quad = lay.project(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float))
    area = polygon_area(quad)
    perimeter = np.linalg.norm(quad - np.roll(quad, 1, axis=0), axis=1).sum()
    # the pixel count of a convex polygon differs from its area by less than its perimeter
    assert abs(hit.sum() - area) < perimeter
    # and nothing inside it has another colour
    from matplotlib.path import Path as MPath

    yy, xx = np.mgrid[0:H, 0: W // 2]
    centre = quad.mean(0)
    shrunk = centre + (quad - centre) * 0.97
    inner = MPath(shrunk).contains_points(np.column_stack([xx.ravel() + 0.5, yy.ravel() + 0.5])).reshape(H, -1)
    assert inner.sum() > 0.8 * area and hit[inner].all()


def test_single_peak_renders_highest_at_its_projection(rnd):
    i0, j0 = 18, 12  # node (0.6, 0.4)
    x = np.arange(31)[:, None] / 30
    y = np.arange(31)[None, :] / 30
    field = np.exp(-((x - 0.6) ** 2 + (y - 0.4) ** 2) / (2 * 0.06 ** 2))
    assert field[i0, j0] == 1.0
    rnd.mesh_lines, rnd.ambient, rnd.diffuse = False, 1.0, 0.0  # colour = table(h): green falls with h
    try:
        img = draw(rnd, field, norm=cm.Norm(1.0, 0.0))
    finally:
        rnd.mesh_lines, rnd.ambient, rnd.diffuse = True, raster.AMBIENT, raster.DIFFUSE
    lay = raster.Layout(W, H, 1.0, 1.0)
    left = img[:, : W // 2]
    g = left[..., 1]
    ys, xs = np.nonzero(g == g.min())
    top = lay.project(np.array([0.6, 0.4, lay.z_half]))
    # h falls linearly from the peak vertex across its triangles, so the reddest pixels
    # are those whose centres are nearest the vertex: within a pixel of it
    assert np.hypot(xs.mean() + 0.5 - top[0], ys.mean() + 0.5 - top[1]) < 1.5
    assert g.min() <= u8(cm.RED)[1] + 12  # near the red end: the peak was drawn, not hidden


def _nearest_triangles(key64: bool):
    """The winners of raster_mesh per pixel of the 3D panel (-1: none), and the renderer."""
    import taichi as ti

    from taichi_mas.render import view3d

    r = raster.Renderer(W, H, 6, 5, key64=key64)  # a small mesh of its own, with tall random heights
    r.view.from_numpy(np.random.default_rng(7).uniform(-0.4, 0.4, (6, 5)).astype(np.float32))
    lay = raster.Layout(W, H, 1.0, 1.0)
    r._set_params(lay, cm.Norm(0.4, 0.0))
    raster.normalise_view(r.view, r.view_s, 6, 5, r.params)
    raster.mesh_nodes(r.view_s, 6, 5, r.mesh_h, r.mesh_s, r.mx, r.my, r.params)
    for stage in ((view3d.KEY64,) if key64 else (view3d.DEPTH, view3d.TRIANGLE)):
        raster.raster_mesh(r.mesh_s, r.mx, r.my, r.zkey, r.ztri, r.params, 0, W // 2, 0, H, stage)
    ti.sync()
    key = r.zkey.to_numpy()[:, : W // 2]
    if key64:
        return np.where(key < (1 << raster.ZMAX_SHIFT), key & 0xFFFFFFFF, -1), r
    return np.where(key < view3d.NONE32, r.ztri.to_numpy()[:, : W // 2], -1), r


def test_the_32_bit_depth_buffer_keeps_the_64_bit_one_s_triangles():
    # Vulkan has no valid 64-bit atomics: its two passes of 32-bit ones (least
    # depth, then least triangle at that depth) must pick the same winners
    got64, _ = _nearest_triangles(True)
    got32, _ = _nearest_triangles(False)
    assert (got64 >= 0).mean() > 0.1  # a fifth of the panel is covered: the comparison means something
    np.testing.assert_array_equal(got32, got64)


def test_visibility_buffer_matches_brute_force():
    """The z-buffer kernel against its NumPy twin: every pixel keeps the nearest triangle."""
    got, r = _nearest_triangles(True)

    ms = r.mesh_s.to_numpy().astype(np.float64)
    mx, my = r.mx, r.my
    best_d = np.full(got.shape, np.inf)
    best = np.full(got.shape, -1)
    yy, xx = np.mgrid[0:H, 0: W // 2] + 0.5
    depth_of = {}
    for cell in range((mx - 1) * (my - 1)):
        ci, cj = divmod(cell, my - 1)
        for half, tri in ((0, [(ci, cj), (ci + 1, cj), (ci + 1, cj + 1)]),
                          (1, [(ci, cj), (ci + 1, cj + 1), (ci, cj + 1)])):
            (ax, ay, ad), (bx, by, bd), (cx, cy, cd) = (ms[i, j] for i, j in tri)
            area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
            w0 = ((bx - xx) * (cy - yy) - (by - yy) * (cx - xx)) / area
            w1 = ((cx - xx) * (ay - yy) - (cy - yy) * (ax - xx)) / area
            w2 = 1 - w0 - w1
            d = w0 * ad + w1 * bd + w2 * cd
            ins = (w0 >= -1e-7) & (w1 >= -1e-7) & (w2 >= -1e-7)
            t_id = 2 * cell + half
            depth_of[t_id] = np.where(ins, d, np.inf)
            better = ins & (d < best_d)
            best_d[better] = d[better]
            best[better] = t_id
    assert np.array_equal(got >= 0, best >= 0)
    differ = (got != best) & (got >= 0)
    # where the ids differ, both triangles are at the same depth to the key's resolution
    p = r.params[None]
    span = p.depth_max - p.depth_min
    for y, x in zip(*np.nonzero(differ)):
        assert abs(depth_of[got[y, x]][y, x] - best_d[y, x]) < 4 * span / (1 << shading.DEPTH_BITS) + 1e-6 * span
    assert differ.mean() < 0.01


# --- the animation --------------------------------------------------------------------------

@pytest.mark.parametrize("buffer_bytes", [None, 0])
def test_header_numbers_are_the_recorded_rows_with_noise(tmp_path, monkeypatch, buffer_bytes):
    # the header must print what series.csv holds; with sensor noise a
    # recomputation from the noiseless field disagrees (96 % vs 49 % safe).
    # buffer_bytes = 0: the colour range is fixed at the first frame, so every
    # later frame is drawn as soon as its row is recorded
    from taichi_mas.render import animation
    from taichi_mas.render.animation import FrameRecorder
    from taichi_mas.simulation import Simulation

    if buffer_bytes is not None:
        monkeypatch.setattr(animation, "BUFFER_BYTES", buffer_bytes)
    sc = config.load(PAPER, ["time.T=0.3", "render.stride=25", f"render.width={W}", f"render.height={H}",
                             "sensors.noise_std=0.01", "sensors.noise_seed=3"])
    sim = Simulation(sc)
    rec = FrameRecorder(sc, tmp_path, quiet=True)
    sim.run([rec])
    rows = sim.series(0)
    steps = list(range(0, sc.n_steps + 1, 25))
    assert [round(t, 9) for t, _, _ in rec.numbers] == [round(n * sc.time.dt, 9) for n in steps]
    assert rec.n_frames == len(steps)
    for (t, s_sum, safe), n in zip(rec.numbers, steps):
        assert (s_sum, safe) == (rows[n, engine.C_SUM], rows[n, engine.C_SAFE]), t
    # at t = 0 the field is 0, so without the noise every sensor would be safe
    # (100 %); with sd 0.01 against the band [-0.001, 0.02] about half are not
    assert rec.numbers[0][2] < 0.9


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    from taichi_mas.render.animation import FrameRecorder
    from taichi_mas.simulation import Simulation
    from taichi_mas.trackers import Snapshots

    sc = config.load(PAPER, ["time.T=0.2", "render.stride=25", f"render.width={W}", f"render.height={H}"])
    out = tmp_path_factory.mktemp("gif")
    sim = Simulation(sc)
    rec = FrameRecorder(sc, out, quiet=True)
    snaps = Snapshots([0.0, 0.05, 0.1, 0.15, 0.2], sc.time.dt)  # the frame times, kept independently
    sim.run([rec, snaps])
    return sc, sim, rec, snaps


def test_gif_has_the_frames_and_size(short_run):
    import imageio.v3 as iio

    sc, sim, rec, snaps = short_run
    rep = rec.report()[0]
    frames = iio.imread(rep["path"], index=None)
    # T/dt = 100 steps, a frame every 25 and one at t = 0
    assert frames.shape == (5, H, W, 3) and rep["frames"] == 5
    assert rep["bytes"] == (rec.path.stat().st_size) > 0
    assert not np.array_equal(frames[0], frames[-1])
    # one range for the run: max |rho| over the frames, rounded up (colormap.choose_norm)
    assert rep["vmax"] == cm.nice_ceil(max(np.abs(s["rho"]).max() for s in snaps.saved.values()))


def test_frame_numbers_are_those_of_the_state_at_t(short_run):
    sc, sim, rec, _ = short_run
    rows = sim.series(0)
    assert [round(t, 9) for t, _, _ in rec.numbers] == [0.0, 0.05, 0.1, 0.15, 0.2]
    for t, s_sum, safe in rec.numbers:
        k = int(np.argmin(np.abs(rows[:, engine.C_T] - t)))
        # the row for t_n holds the readings of rho(t_n) (docs/model.md §11 items 1 and 4)
        assert s_sum == pytest.approx(rows[k, engine.C_SUM], rel=1e-12, abs=1e-15)
        assert safe == pytest.approx(rows[k, engine.C_SAFE], abs=1e-12)


def test_mp4_without_imageio_ffmpeg_is_a_config_error(tmp_path):
    pytest.importorskip("PIL")
    try:
        import imageio_ffmpeg  # noqa: F401
        pytest.skip("imageio-ffmpeg is installed here")
    except ImportError:
        pass
    from taichi_mas.render.animation import FrameRecorder

    sc = config.load(PAPER, ["render.format=mp4"])
    with pytest.raises(config.ConfigError, match="imageio-ffmpeg"):
        FrameRecorder(sc, tmp_path, quiet=True)


# --- the figures ------------------------------------------------------------------------------

FIGURES = ["fig01_layout.png", "fig02_frame_t1.0s.png", "fig03_frame_t1.3s.png", "fig04_frame_t1.8s.png",
           "fig05_frame_t3.9s.png", "fig06_obstacle_distance.png", "fig07_trajectories.png",
           "fig08_sensor_sum.png", "fig09_voronoi.png", "fig10_safe.png", "fig11_ledger.png", "metrics.png"]


def test_every_figure_is_drawn_from_the_files(tmp_path):
    from taichi_mas.render.figures import plot_dir
    from taichi_mas.runner import run_scenario

    # T = 4.2 s covers every snapshot time of Figs. 2-5 and 9; few frames keep it short
    base = ["time.T=4.2", "render.stride=700", f"render.width={W}", f"render.height={H}"]
    for mode in ("cvt", "uniform", "uncontrolled"):
        sc = config.load(PAPER, base + [f"control.mode={mode}"])
        res = run_scenario(sc, tmp_path / mode, quiet=True, render=mode == "cvt")
        if mode == "cvt":  # the animation's time as shares of the stepping time, in run_info.json and on screen
            from taichi_mas.runner import one_screen

            r, step_s = res.run_info["render"], res.run_info["wall_time_s"]
            assert r["share_of_stepping"]["total"] == pytest.approx(r["render_time_s"] / step_s)
            assert r["share_of_stepping"]["draw"] == pytest.approx(r["draw_time_s"] / step_s)
            assert min(r["share_of_stepping"][k] for k in ("capture", "draw", "read_back", "encode")) > 0
            assert f"{100 * r['share_of_stepping']['total']:.0f} % of the stepping time: capture " in \
                one_screen(res.summary, res.run_info, tmp_path / mode, res.files)
    assert res.summary["config"]["control"]["mode"] == "uncontrolled"
    assert (tmp_path / "cvt" / "metrics.png").is_file()  # a run with rendering on draws its own
    assert not (tmp_path / "uniform" / "metrics.png").exists()  # and one without, none
    paper = plot_dir(tmp_path)
    assert sorted(p.name for p in paper) == sorted(FIGURES)
    for p in paper:
        assert p.parent == tmp_path and p.stat().st_size > 10_000
    single = plot_dir(tmp_path / "cvt")
    assert sorted(p.name for p in single) == sorted(FIGURES)
    with pytest.raises(FileNotFoundError, match="taichi-mas run"):
        plot_dir(tmp_path / "nothing")


@pytest.mark.parametrize("n_colours", [256, 64, 16])
def test_gif_palette_keeps_the_overlay_colours(n_colours):
    from PIL import Image

    from taichi_mas.render.animation import build_palette, reserved_colours

    rng = np.random.default_rng(5)
    images = [Image.fromarray(rng.integers(0, 256, (40, 60, 3), dtype=np.uint8)) for _ in range(3)]
    res = reserved_colours(4, n_colours)
    pal = build_palette(images, n_colours, res)
    # one index left free (Pillow marks unchanged pixels with it), entries distinct,
    # and the robots' colours (listed first) kept exactly
    assert len(pal) <= n_colours - 1
    assert len(np.unique(pal, axis=0)) == len(pal)
    have = {tuple(c) for c in pal}
    assert all(tuple(np.rint(cm.robot_colour(r)).astype(np.uint8)) in have for r in range(4))


def test_f32_run_compiles_without_precision_warnings(tmp_path):
    # the render kernels mix f64 view parameters with the field's precision;
    # an f32 run must not print Taichi's "may lose precision" warnings (an
    # empty kernel cache, so that every kernel compiles)
    import os
    import subprocess
    import sys

    env = dict(os.environ, TI_OFFLINE_CACHE_FILE_PATH=str(tmp_path / "cache"))
    cmd = [sys.executable, "-m", "taichi_mas.cli", "run", PAPER, "--precision", "f32", "--set", "time.T=0.1",
           "--set", "render.stride=10", "--quiet", "--out", str(tmp_path / "out")]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (tmp_path / "out" / "paper_icma05.gif").exists()
    assert "lose precision" not in r.stderr, r.stderr[-3000:]


def test_no_snapshots_leaves_no_snapshot_file_of_an_earlier_run(tmp_path):
    from taichi_mas.runner import run_scenario

    run_scenario(config.load(PAPER, ["time.T=0.1"]), tmp_path, quiet=True, render=False)
    assert (tmp_path / "snapshots.npz").is_file()
    res = run_scenario(config.load(PAPER, ["time.T=0.1", "render.snapshots=[]"]), tmp_path, quiet=True, render=False)
    assert not (tmp_path / "snapshots.npz").exists() and "snapshots.npz" not in res.files


def _metrics_run(n_robots, t_react=0.3, T=1.0):
    """A RunFiles of made-up series: every column metrics.png reads."""
    from types import SimpleNamespace

    from taichi_mas.render.figures import RunFiles

    t = np.linspace(0.0, T, 51)
    s = {"t": t, "sensor_sum": np.sin(3 * t) + 2, "mass": 1 + t, "safe_fraction": 0.5 + 0.4 * t,
         "overdose_fraction": 0.1 * t, "source_in": t, "released": 0.5 * t, "boundary_out": 0.1 * t}
    for i in range(1, n_robots + 1):
        s[f"u_{i}"] = 0.01 * i * t
    sc = SimpleNamespace(robots=SimpleNamespace(t_react=t_react), time=SimpleNamespace(T=T))
    return RunFiles(None, s, {"final_over_peak": 0.5, "final_safe_fraction": 0.9}, sc, None)


@pytest.mark.parametrize("n_robots", [4, 40])
def test_metrics_png_draws_every_number_with_its_unit(n_robots):
    from taichi_mas.render.figures import MANY_ROBOTS, metrics_figure

    run = _metrics_run(n_robots)
    fig = metrics_figure({"run": run})
    axes = {ax.get_title(): ax for ax in fig.axes if ax.get_title()}
    units = {k: ax.get_ylabel() for k, ax in axes.items()}
    assert units == {"Sum of the sensor readings": "\u03a3 readings [mass/area]", "Mass of the field": "mass",
                     "Sensors in the safe band (thick) and overdosed (thin)": "sensors [%]",
                     "Where the mass went (cumulative)": "mass", "Release rate of the robots": "u [mass/s]"}
    s = run.series

    def curves(ax):  # the data lines, without the reaction-time marker (x constant)
        return [ln for ln in ax.get_lines() if np.ptp(ln.get_xdata()) > 0]

    def marker(ax):
        return [ln for ln in ax.get_lines() if np.ptp(ln.get_xdata()) == 0]

    assert np.array_equal(curves(axes["Sum of the sensor readings"])[0].get_ydata(), s["sensor_sum"])
    assert np.array_equal(curves(axes["Mass of the field"])[0].get_ydata(), s["mass"])
    safe = curves(axes["Sensors in the safe band (thick) and overdosed (thin)"])
    assert np.allclose(safe[0].get_ydata(), 100 * s["safe_fraction"]) and np.allclose(safe[1].get_ydata(),
                                                                                        100 * s["overdose_fraction"])
    ledger = [ln.get_ydata() for ln in curves(axes["Where the mass went (cumulative)"])]
    assert all(np.array_equal(a, s[k]) for a, k in zip(ledger, ("source_in", "released", "boundary_out")))
    u = curves(axes["Release rate of the robots"])
    if n_robots <= MANY_ROBOTS:  # a line per robot
        assert len(u) == n_robots and np.array_equal(u[-1].get_ydata(), s[f"u_{n_robots}"])
    else:  # their mean (and the band from least to largest)
        want = np.mean([s[f"u_{i}"] for i in range(1, n_robots + 1)], axis=0)
        assert len(u) == 1 and np.allclose(u[0].get_ydata(), want)
    for ax in axes.values():  # the reaction time, on every panel
        assert [m.get_xdata()[0] for m in marker(ax)] == [0.3]


def test_metrics_png_of_several_runs_marks_each_reaction_time(tmp_path):
    from taichi_mas.render.figures import fig_metrics, metrics_figure

    runs = {"a": _metrics_run(3, t_react=0.2), "b": _metrics_run(3, t_react=0.5)}
    styles = {"a": ("a", "#c0392b", "-"), "b": ("b", "#1e8449", "--")}
    fig = metrics_figure(runs, styles)
    mass = next(ax for ax in fig.axes if ax.get_title() == "Mass of the field")
    assert sorted(ln.get_xdata()[0] for ln in mass.get_lines() if np.ptp(ln.get_xdata()) == 0) == [0.2, 0.5]
    assert len([ln for ln in mass.get_lines() if np.ptp(ln.get_xdata()) > 0]) == 2
    path = fig_metrics(runs, tmp_path / "metrics.png", styles)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_render_shares_are_of_the_stepping_time():
    from taichi_mas.runner import render_shares

    t = {"capture_time_s": 0.1, "draw_time_s": 0.3, "read_back_time_s": 0.1, "encode_time_s": 0.5,
         "render_time_s": 1.0}
    assert render_shares(t, 4.0) == pytest.approx({"capture": 0.025, "draw": 0.075, "read_back": 0.025,
                                                   "encode": 0.125, "total": 0.25})
    assert render_shares(t, 0.0) == {}  # no step took time: no share to give


def test_a_resumed_animation_keeps_the_time_spent_before(tmp_path):
    # run_info.json's render timings and shares of a resumed run count the
    # frames drawn before the interrupt: the timings travel in the checkpoint
    from taichi_mas.render.animation import FrameRecorder
    from taichi_mas.simulation import Simulation

    sc = config.load(PAPER, ["time.T=0.1"])
    sim = Simulation(sc)
    rec = FrameRecorder(sc, tmp_path, quiet=True)
    rec.initialize(sim)
    rec.t_capture, rec.t_draw, rec.t_readback, rec.t_encode = 0.25, 1.5, 0.125, 0.5
    again = FrameRecorder(sc, tmp_path, quiet=True)
    again.initialize(sim)
    again.restore_state(rec.checkpoint_state())
    t = again.report()[1]
    assert (t["capture_time_s"], t["draw_time_s"], t["read_back_time_s"], t["encode_time_s"],
            t["render_time_s"]) == (0.25, 1.5, 0.125, 0.5, 2.375)
