"""The field view (render.view = "field"): aggregated pixels, robots' dots,
the colour bar, the window, and which runs get it."""

import numpy as np
import pytest
import taichi as ti

from taichi_mas import config
from taichi_mas.errors import ConfigError
from taichi_mas.render import colormap as cm
from taichi_mas.render import fieldview as fv

PAPER = "configs/paper_icma05.toml"


def scenario(*sets):
    """The paper's domain in the field view, without sensors (whose dots would cover the pixels tested)."""
    return config.load(PAPER, ["render.view=field", "render.width=640", "render.height=512",
                               "sensors.layout='none'", "control.mode='uncontrolled'", *sets])


def u8(rgb):
    """The kernels' conversion of a 0..255 colour through 0..1 floats."""
    return np.floor(np.asarray(rgb, dtype=np.float64) / 255.0 * 255.0 + 0.5).astype(np.int64)


def aggregated(rho: np.ndarray, mw: int, mh: int, two_pass: bool = False) -> np.ndarray:
    """The unit square's field aggregated onto an mw x mh map: fv.aggregate, or its two passes."""
    nx, ny = rho.shape
    src = ti.field(ti.f32, shape=(1, 1, nx, ny))
    src.from_numpy(rho[None, None].astype(np.float32))
    agg = ti.field(ti.f32, shape=(mw, mh))
    fx1, fy1 = nx - 1.0, ny - 1.0
    kx, ky = fx1 / mw, fy1 / mh
    if two_pass:
        part = ti.field(ti.f64, shape=(nx, mh))
        fv.aggregate_rows(src, 0, 0, ny, part, 0, nx, mh, 0.0, fy1, ky)
        fv.aggregate_columns(part, 0, nx, agg, mw, mh, 0.0, fx1, kx)
    else:
        fv.aggregate(src, 0, 0, nx, ny, agg, mw, mh, 0.0, fx1, 0.0, fy1, kx, ky)
    return agg.to_numpy()


# --- downsampling that keeps what matters ------------------------------------------------------

@pytest.mark.parametrize("two_pass", [False, True])
@pytest.mark.parametrize("centre", [(1000.3, 2047.6), (4094.2, 0.8), (17.5, 3001.1)])
def test_a_plume_one_node_wide_on_a_4096_grid_keeps_its_peak_in_a_1024_pixel_map(centre, two_pass):
    """The issue's test: 4096^2 nodes, 1024 x 1024 pixels, a plume of width one
    node (a Gaussian of sigma 0.5 node) anywhere: its pixel shows its peak
    node within 1 %. A bilinear sample at the pixel centres (what a
    resampled view gives) misses it."""
    n = 4096
    ci, cj = centre
    i = np.arange(n)[:, None]
    j = np.arange(n)[None, :]
    rho = np.exp(-((i - ci) ** 2 + (j - cj) ** 2) / (2 * 0.5 ** 2)).astype(np.float32)
    peak = float(rho.max())
    agg = aggregated(rho, 1024, 1024, two_pass)
    p, q = np.unravel_index(np.argmax(np.abs(agg)), agg.shape)
    assert abs(agg[p, q] - peak) <= 0.01 * peak
    # the pixel is the one over the plume: x = i h, pixel p covers [p, p + 1) x 1/1024 of the domain
    x, y = ci / (n - 1), cj / (n - 1)
    assert abs(p - x * 1024) <= 1 and abs(q - (1 - y) * 1024) <= 1
    # sampling the node nearest each pixel's centre loses most of the peak, unless
    # the plume sits on such a node (the third case)
    k = np.rint((np.arange(1024) + 0.5) / 1024 * (n - 1)).astype(int)
    sampled = rho[k][:, k]
    far = min(np.abs(k - ci).min(), np.abs(k - cj).min()) >= 1
    assert sampled.max() < 0.5 * peak or not far


@pytest.mark.parametrize("two_pass", [False, True])
@pytest.mark.parametrize("n, size", [(300, 400), (513, 700), (1001, 640), (4096, 960)])
def test_every_node_falls_in_exactly_one_pixel(n, size, two_pass):
    """A spike at any node, the corners and edges included, shows in one
    pixel and only there, with its value and sign, through the renderer's
    own layout (pixels of at least one node: a zoom interpolates): the map's whole pixels fall short of the domain's right and
    bottom edges by less than a pixel (4096^2 in a 960-pixel frame: 566
    pixels of 7.24 nodes end at node 4093.2), and those nodes count too."""
    sc = config.load(PAPER, [f"grid.nx={n}", f"grid.ny={n}", "render.view='field'", f"render.width={size}",
                             f"render.height={size}"])
    lay = fv.layout_of(sc)
    rnd = fv.get_renderer(lay)
    rng = np.random.default_rng(n)
    nodes = [(0, 0), (n - 1, n - 1), (n - 1, 0), (0, n - 1), (n - 1, n // 2), (n // 3, 0)]
    nodes += [tuple(rng.integers(0, n, 2)) for _ in range(4)]
    rho = np.zeros((n, n))
    for k, (i, j) in enumerate(nodes):
        rho[i, j] = -1.0 - k  # distinct values, and the sign is kept
    try:
        rnd.two_pass = two_pass
        rnd.upload(rho, lay)
    finally:
        rnd.two_pass = True
    agg = rnd.view.to_numpy()
    assert np.count_nonzero(agg) == len(nodes)
    for k in range(len(nodes)):
        assert np.count_nonzero(agg == -1.0 - k) == 1, nodes[k]


def test_each_pixel_is_its_largest_node_and_a_zoom_interpolates():
    rng = np.random.default_rng(5)
    rho = rng.normal(size=(41, 41))
    agg = aggregated(rho, 10, 10)  # 4 nodes a pixel, the last pixels 5
    assert np.abs(agg).max() == pytest.approx(np.abs(rho).max(), rel=1e-6)
    # pixel (p, q) holds one of its own nodes: x in [p, p + 1) / 10, y in (1 - (q + 1) / 10, 1 - q / 10]
    for p, q in [(0, 0), (3, 7), (9, 9)]:
        i = np.arange(41)[(np.arange(41) / 40 >= p / 10) & ((np.arange(41) / 40 < (p + 1) / 10) | (p == 9))]
        j = np.arange(41)[(np.arange(41) / 40 >= 1 - (q + 1) / 10) & ((np.arange(41) / 40 < 1 - q / 10) | (q == 0))]
        block = rho[np.ix_(i, j)]
        assert agg[p, q] == pytest.approx(block.flat[np.argmax(np.abs(block))], rel=1e-6)
    # 400 pixels over 11 x 11 nodes: a pixel that holds no node is bilinear at its
    # centre, so a linear field is exact there; one that holds a node (every 40th) shows it
    x = np.linspace(0, 1, 11)
    lin = 2.0 * x[:, None] - 3.0 * x[None, :]
    zoom = aggregated(lin, 400, 400)
    c = (np.arange(400) + 0.5) / 400
    between = (np.arange(400) % 40 != 0) & (np.arange(400) % 40 != 39)  # clear of the node pixels
    want = 2.0 * c[:, None] - 3.0 * (1 - c)[None, :]
    np.testing.assert_allclose(zoom[np.ix_(between, between)], want[np.ix_(between, between)], atol=1e-5)
    assert zoom[0, 0] == pytest.approx(lin[0, 10])  # node (0, 1), the top-left pixel's


@pytest.mark.parametrize("nx, ny, size, window", [
    (1025, 777, 512, (0.0, 1.0, 0.0, 1.0)),  # about 4 nodes a pixel, two node spacings
    (3001, 3001, 640, (0.0, 1.0, 0.0, 1.0)),  # 7.7 nodes a pixel
    (2000, 2000, 640, (0.13, 0.61, 0.27, 0.88)),  # a window whose ends fall between nodes
])
def test_the_two_pass_aggregate_equals_the_one_pass_one(nx, ny, size, window):
    rho = np.random.default_rng(nx).normal(size=(nx, ny))
    lay = fv.FieldLayout(size, size, 1.0, 1.0, window)
    rnd = fv.get_renderer(lay)
    got = {}
    try:
        for two in (True, False):
            rnd.two_pass = two
            rnd.upload(rho, lay)
            got[two] = rnd.view.to_numpy()
    finally:
        rnd.two_pass = True
    assert np.array_equal(got[True], got[False])
    assert np.abs(got[True]).max() > 3  # it is the field's (of normal values), not zeros


# --- the colour range ---------------------------------------------------------------------------

def test_a_few_spike_pixels_do_not_set_the_colour_range():
    sc = scenario()
    body = np.full(10_000, 0.05)  # the polluted area
    spikes = np.full(20, 8.0)  # needle peaks at point sources
    norm = cm.percentile_norm(sc, [np.concatenate([body, spikes, np.zeros(50_000)])])
    assert norm.vmax == cm.nice_ceil(0.05)  # the 95th percentile of the pixels above the safe level
    assert cm.percentile_norm(scenario("render.percentile=100"), [np.r_[body, spikes]]).vmax == 8.0
    assert cm.percentile_norm(scenario("render.vmax=0.3"), [np.r_[body, spikes]]).vmax == 0.3


# --- what a frame shows -------------------------------------------------------------------------

def test_a_dot_is_drawn_where_each_robot_is_coloured_by_its_release():
    sc = scenario()
    pos = np.array([[0.2, 0.3], [0.7, 0.8], [0.55, 0.15]])
    release = np.array([0.0, 1e-3, 4e-4])
    img = fv.render_frame({"rho": np.zeros((31, 31)), "pos": pos, "release": release}, sc, text=False)
    lay = fv.layout_of(sc)
    fs = fv.field_scene(sc, [np.zeros(1)], float(release.max()))
    ramp = cm.release_ramp()
    for k, (x, y) in enumerate(lay.to_px(pos)):
        want = u8(ramp[fv.release_level(release, fs.release_max, 3)[k]])
        assert np.abs(img[int(y), int(x)].astype(int) - want).max() <= 1, k
    assert fv.release_level(release, fs.release_max, 3).tolist() == [0, cm.N_RELEASE - 1, 4]
    # away from the robots the zero field is the table's first colour (white, a field that is >= 0)
    assert np.abs(img[int(lay.to_px([0.9, 0.5])[1]), int(lay.to_px([0.9, 0.5])[0])].astype(int)
                  - u8(cm.sequential()[0])).max() <= 1


def test_colours_follow_the_colourbar():
    """A pixel of value v has the colour of the bar at v's tick height, for the
    sequential table (field >= 0) and the diverging one (field < 0 somewhere)."""
    for low in (0.0, -0.3):
        sc = scenario()
        x = np.linspace(0, 1, 31)
        rho = np.broadcast_to(low + (0.3 - low) * x[:, None], (31, 31)).copy()
        fs = fv.FieldScene(norm=cm.Norm(0.3, 0.02), signed=low < 0, release_max=0.0, window=fv.window_of(sc))
        img = fv.render_frame({"rho": rho}, sc, fs=fs, text=False).astype(int)
        lay = fv.layout_of(sc)
        cx0, cx1, cy0, cy1 = lay.colourbar
        for v in (0.0, 0.02, 0.1, 0.25) + ((-0.1,) if low < 0 else ()):
            xw = (v - low) / (0.3 - low)
            px, py = lay.to_px([xw, 0.5])
            s = float(fs.norm(v))
            up = (s + 1) / 2 if fs.signed else s
            bar = img[int(np.clip(cy1 - up * (cy1 - cy0), cy0 + 1, cy1 - 1)), int(0.5 * (cx0 + cx1))]
            # the pixel spans 1/31 of the ramp's nodes and the bar a pixel of table: a few steps apart at most
            assert np.abs(img[int(py), int(px)] - bar).max() <= 12, (low, v)
        bottom = img[int(cy1) - 1, int(0.5 * (cx0 + cx1))]
        assert np.abs(bottom - u8(cm.BLUE if low < 0 else cm.NEUTRAL)).max() <= 6


def test_a_robot_s_dot_has_the_colour_of_the_release_bar_at_its_rate():
    sc = scenario()
    lay = fv.layout_of(sc)
    top = 4e-3
    u = np.array([0.0, 1e-4, 4e-4, 1.3e-3, 2.1e-3, 3.1e-3, 4e-3])  # none on a band's edge
    pos = np.column_stack([np.linspace(0.1, 0.9, len(u)), np.full(len(u), 0.5)])
    fs = fv.FieldScene(norm=cm.Norm(0.3, 0.02), signed=False, release_max=top, window=fv.window_of(sc))
    img = fv.render_frame({"rho": np.zeros((31, 31)), "pos": pos, "release": u}, sc, fs=fs, text=False).astype(int)
    rx0, rx1, ry0, ry1 = lay.release_bar
    n0, n1 = lay.release_none
    for k, (x, y) in enumerate(lay.to_px(pos)):
        dot = img[int(y), int(x)]
        if u[k] == 0:  # the grey swatch under the bar
            bar = img[int(0.5 * (n0 + n1)), int(0.5 * (rx0 + rx1))]
        else:  # the bar at u's height (the ticks' mapping: text.field_label_layer)
            bar = img[int(np.clip(ry1 - u[k] / top * (ry1 - ry0), ry0 + 1, ry1 - 1)), int(0.5 * (rx0 + rx1))]
        assert np.abs(dot - bar).max() <= 1, (k, u[k], dot, bar)


def test_the_window_maps_a_robot_to_its_pixel_and_crops_the_rest():
    sc = scenario("render.window=[0.5, 1.0, 0.0, 0.5]")
    lay = fv.layout_of(sc)
    mx, my, mw, mh, s = lay.map_box
    assert s == pytest.approx(mw / 0.5, rel=2 / mw)
    # (0.75, 0.25), the window's centre, at the map's centre; (0.5, 0.5) at its top-left corner
    np.testing.assert_allclose(lay.to_px([0.75, 0.25]), [mx + 0.25 * s, my + 0.25 * s])
    np.testing.assert_allclose(lay.to_px([0.5, 0.5]), [mx, my])
    pos = np.array([[0.75, 0.25], [0.2, 0.8]])  # the second is outside the window
    img = fv.render_frame({"rho": np.zeros((31, 31)), "pos": pos, "release": np.zeros(2)}, sc, text=False)
    grey = u8(cm.release_ramp()[0])
    on_map = img[my:my + mh, mx:mx + mw].astype(int)  # (the release bar has this grey too)
    ys, xs = np.nonzero(np.all(np.abs(on_map - grey) <= 1, axis=-1))
    xs, ys = xs + mx, ys + my
    assert len(xs) > 4
    cx, cy = lay.to_px(pos[0])
    assert abs(xs.mean() + 0.5 - cx) < 0.5 and abs(ys.mean() + 0.5 - cy) < 0.5  # one dot, the first robot's


def test_a_robot_inside_an_obstacle_is_ringed():
    sc = scenario()
    lay = fv.layout_of(sc)
    args = {"rho": np.zeros((31, 31)), "pos": np.array([[0.4, 0.4]]), "release": np.zeros(1)}
    plain = fv.render_frame({**args, "inside": np.array([False])}, sc, text=False)
    ringed = fv.render_frame({**args, "inside": np.array([True])}, sc, text=False)
    gold = u8(cm.FIELD_INK["inside"])
    assert not np.any(np.all(np.abs(plain.astype(int) - gold) <= 1, axis=-1))
    ys, xs = np.nonzero(np.all(np.abs(ringed.astype(int) - gold) <= 1, axis=-1))
    cx, cy = lay.to_px([0.4, 0.4])
    assert len(xs) > 10 and abs(xs.mean() + 0.5 - cx) < 1 and abs(ys.mean() + 0.5 - cy) < 1


# --- which runs get it, and bad input -------------------------------------------------------------

def test_auto_picks_the_field_view_for_a_swarm_or_a_large_grid_and_the_paper_keeps_its_view():
    assert config.render_view(config.load(PAPER)) == "paper"
    assert config.render_view(config.load("configs/large_4096.toml")) == "field"
    assert config.render_view(config.load(PAPER, ["grid.nx=1025", "grid.ny=1025"])) == "field"
    assert config.render_view(config.load(PAPER, ["robots.layout='grid'", "robots.count=65"])) == "field"
    assert config.render_view(config.load(PAPER, ["render.view='paper'", "grid.nx=1025", "grid.ny=1025"])) == "paper"


@pytest.mark.parametrize("sets, key", [
    (["render.view='top'"], "render.view"),
    (["render.view='field'", "render.window=[0.5, 0.2, 0, 1]"], "render.window"),
    (["render.view='field'", "render.window=[0, 1, 0]"], "render.window"),
    (["render.view='field'", "render.window=[0, 1.5, 0, 1]"], "render.window"),
    (["render.window=[0, 0.5, 0, 0.5]"], "render.window"),  # the paper's view has no window
    (["render.percentile=0"], "render.percentile"),
    (["render.view='field'", "render.width=100", "render.height=2000"], "render.width"),
    (["render.view='field'", "render.width=2000", "render.height=120"], "render.height"),
    (["render.view='field'", "render.window=[0, 1, 0, 0.01]"], "render.width"),  # a sliver 7 px tall: wider helps
    (["render.view='field'", "render.window=[0, 0.01, 0, 1]"], "render.height"),  # 4 px wide: taller helps
])
def test_bad_render_keys_are_refused_naming_the_key(sets, key):
    with pytest.raises(ConfigError) as e:
        config.load(PAPER, sets)
    assert key in str(e.value) and "\n" not in str(e.value)
    assert e.value.keys[0] == key  # the key a --set is looked up by comes first


def test_a_run_that_draws_nothing_is_not_held_to_the_field_view_s_frame():
    sc = config.load(PAPER, ["render.view='field'", "render.width=320", "render.height=160", "render.enabled=false"])
    assert sc.render.width == 320


def test_the_window_holds_the_points_inside_it_and_on_its_edges():
    """FieldLayout.in_window: what the strip counts as in view, and which sensors are drawn."""
    lay = fv.layout_of(scenario("render.window=[0.5, 1.0, 0.0, 0.5]"))
    pts = [[0.75, 0.25], [0.5, 0.0], [1.0, 0.5], [0.2, 0.8], [0.49, 0.25], [0.75, 0.51]]
    assert lay.in_window(pts).tolist() == [True, True, True, False, False, False]
