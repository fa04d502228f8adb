"""The fast field update (taichi_mas.stencil) against the plain per-row path.

The plain path is a loop of ``engine.substep_parallel`` (diffusion.diffuse_row
per row, then engine.add_sources). The fast path computes the same formula
per node; the fused (temporally blocked) path computes the same substeps
tile by tile. Neither is bit-identical: Taichi compiles with fast math, so
LLVM may associate a + b - 2c differently in each kernel.

Round-off bound used below: one substep evaluates a sum of at most 8 terms
whose magnitudes add up to at most (1 + 4 cx + 4 cy) max|rho| <= 2 max|rho|
(stability: cx + cy <= 1/4), so two evaluation orders differ by at most
8 * eps * 2 max|rho| = 16 eps max|rho|. The update is non-expansive in the
max norm (non-negative weights summing to 1; the Robin C2 term grows a
difference by a factor 1 + 2 h cx |C2| < 1.01 per substep), so after n
substeps the paths differ by at most 16 n eps max|rho| (a splat's value
differs by a few eps of itself, far below that). eps = 2^-52 (f64), 2^-23
(f32).

One batch shape (2 members, 67 x 45 nodes, 17 substeps per control step)
per precision keeps compilation to one State and one Blocking each.
"""

import functools
import math

import numpy as np
import pytest

from taichi_mas import config, engine, stencil
from taichi_mas.simulation import Simulation

NX, NY = 67, 45
SUBSTEPS = 17  # odd and above K_MAX: two fused passes (9 + 8), one of them out of place
STRIP = 8  # rows per strip in the tests: halos (up to 16 rows) then span several strips
EPS = {"f64": 2.0 ** -52, "f32": 2.0 ** -23}


def plain_advance(st, p, t0, n_sub, dt_s, **_):  # one substep per pass whatever run.fuse_substeps says
    for sub in range(n_sub):
        engine.substep_parallel(st, (p + sub) % 2, t0 + sub * dt_s, 0)


def bound(n_sub, field, precision):
    return 16 * n_sub * EPS[precision] * np.max(np.abs(field))


def member(tmp_path, seed, boundary, sources):
    rng = np.random.default_rng(seed)
    path = tmp_path / f"ic{seed}.npy"
    # positive readings, so that every actuator releases (docs/model.md §7)
    np.save(path, rng.uniform(0.0, 1.0, (NX, NY)))
    dt = 0.002
    h2 = min(1 / (NX - 1), 1 / (NY - 1)) ** 2
    k = 0.2 * SUBSTEPS * h2 / dt  # k dt_s (1/hx^2 + 1/hy^2) < 0.4: stable
    return config.from_dict({
        "grid": {"nx": NX, "ny": NY},
        "time": {"T": 0.04, "dt": dt, "substeps": SUBSTEPS},
        "diffusion": {"k": k},
        "boundary": boundary,
        "initial": {"type": "file", "path": str(path)},
        "sources": sources,
        "sensors": {"layout": "nodes", "stride": 4},
        "robots": {"positions": [[0.3, 0.3], [0.7, 0.62], [0.52, 0.04]], "t_react": 0.0},
        "control": {"K_c": 0.05, "period": 2 * dt},
        "run": {"engine": "parallel"},
    })


def batch(tmp_path):
    """Two members: Dirichlet on some sides and Robin with non-zero C1, C2 on
    the others (different sides in each), segments of both types on the
    Robin sides (at corners too), a decaying, a moving, a switched (t_on
    inside a control step) and a boundary source."""
    a = member(tmp_path, 1,
               {"x0": {"type": "dirichlet", "C": 0.25},
                "x1": {"type": "robin", "C1": 0.3, "C2": -0.4,
                       "segments": [{"range": [0.2, 0.35], "type": "dirichlet", "C": 0.625}]},
                "y0": {"type": "robin", "C1": -0.2, "C2": 0.1,
                       "segments": [{"range": [0.5, 1.0], "type": "robin", "C1": 0.4, "C2": -0.1}]},
                "y1": {"type": "dirichlet", "C": -0.5}},
               [{"strength": 0.01, "position": [0.41, 0.52]},
                {"strength": 0.02, "profile": "exp", "decay": 2.0, "position": [0.999, 0.5]},
                {"strength": 0.05, "position": [0.2, 0.2], "waypoints": [[0.8, 0.9]], "speed": 3.0},
                {"strength": 0.03, "t_on": 0.0051, "position": [0.0, 0.37]}])
    b = member(tmp_path, 2,
               {"x0": {"type": "robin", "C1": 0.5, "C2": 0.2,
                       "segments": [{"range": [0.0, 0.3], "type": "dirichlet", "C": -0.1875}]},
                "x1": {"type": "dirichlet", "C": 0.1},
                "y0": {"type": "dirichlet", "C": 0.3},
                "y1": {"type": "robin", "C1": -0.1, "C2": -0.3,
                       "segments": [{"range": [0.0, 0.25], "type": "dirichlet", "C": 0.0625}]}},
               [{"strength": 0.02, "position": [1.0, 1.0]},
                {"strength": 0.04, "profile": "exp", "decay": 5.0, "position": [0.5, 0.5],
                 "waypoints": [[0.1, 0.5]], "speed": 2.0},
                {"strength": 0.01, "t_on": 0.003, "t_off": 0.0111, "position": [0.33, 0.77]},
                {"strength": 0.0, "position": [0.5, 0.5]}])
    return [a, b]


def run(scs, advance, monkeypatch, n_steps=6):
    monkeypatch.setattr(stencil, "advance_field", advance)
    sim = Simulation(scs, engine_name="parallel")
    sim.advance(n_steps)
    return sim.fields(), sim.robots()["release"], sim.t


VARIANTS = {
    "fast": functools.partial(stencil.advance_field, max_fused=1),
    "fused16": functools.partial(stencil.advance_field, max_fused=16, strip_rows=STRIP),
    "fused5": functools.partial(stencil.advance_field, max_fused=5, strip_rows=STRIP),
}


def check_simulation(tmp_path, monkeypatch, precision):
    scs = batch(tmp_path)
    ref, release, t = run(scs, plain_advance, monkeypatch)
    assert np.all(release > 0)  # the actuators take part
    n_sub = round(t / scs[0].time.dt) * SUBSTEPS
    for name, adv in VARIANTS.items():
        got, _, _ = run(scs, adv, monkeypatch)
        for b in range(2):
            err = np.max(np.abs(got[b] - ref[b]))
            assert err <= bound(n_sub, ref[b], precision), (name, b, err)
    # the Dirichlet sides and segments hold their value exactly (the y side at the corners)
    a, b = got
    c = np.float32 if precision == "f32" else np.float64  # C in the field's precision
    assert np.all(a[0, :-1] == 0.25) and np.all(a[:, -1] == -0.5) and np.all(a[-1, 9:16] == 0.625)
    assert np.all(b[0, 1:14] == -0.1875) and np.all(b[:, 0] == c(0.3)) and np.all(b[:17, -1] == 0.0625)


def test_simulation_fast_and_fused_equal_plain_f64(tmp_path, monkeypatch):
    check_simulation(tmp_path, monkeypatch, "f64")


def test_simulation_fast_and_fused_equal_plain_f32(tmp_path, monkeypatch, f32):
    check_simulation(tmp_path, monkeypatch, "f32")


# f32: the same code in the other dtype, which test_simulation_fast_and_fused_equal_plain_f32 runs by default
@pytest.mark.parametrize("precision", ["f64", pytest.param("f32", marks=pytest.mark.slow)])
def test_substep_counts_and_parities(tmp_path, monkeypatch, precision, request):
    # straight on the State: any n_sub from either parity, random fields and
    # release rates; the result must sit at parity (p + n_sub) % 2
    if precision == "f32":
        request.getfixturevalue("f32")
    scs = batch(tmp_path)
    sim = Simulation(scs, engine_name="parallel")
    st = sim.st
    rng = np.random.default_rng(7)
    rho0 = rng.uniform(-1, 1, st.rho.shape).astype(st.rho.to_numpy().dtype)
    st.release.from_numpy(rng.uniform(0.0, 0.05, st.release.shape))
    st.pos.from_numpy(rng.uniform(0.0, 1.0, st.pos.shape))
    dt_s = scs[0].time.dt / SUBSTEPS
    t0 = 0.0047  # the switched sources turn on and off inside these runs
    for n_sub in (1, 2, 3, 7, 16, 33):
        for p in (0, 1):
            q = (p + n_sub) % 2
            st.rho.from_numpy(rho0)
            plain_advance(st, p, t0, n_sub, dt_s)
            ref = st.rho.to_numpy()[:, q].astype(np.float64)
            for name, adv in VARIANTS.items():
                st.rho.from_numpy(rho0)
                adv(st, p, t0, n_sub, dt_s)
                got = st.rho.to_numpy()[:, q].astype(np.float64)
                err = np.max(np.abs(got - ref))
                assert err <= bound(n_sub, ref, precision), (name, n_sub, p, err)


def test_pass_sizes():
    # ceil(n / m) passes, sizes within 1 of each other, largest first
    for n in range(1, 70):
        for m in (1, 2, 5, 16):
            sizes = stencil.pass_sizes(n, m)
            assert sum(sizes) == n
            assert len(sizes) == math.ceil(n / m)
            assert max(sizes) <= m and max(sizes) - min(sizes) <= 1
            assert sizes == sorted(sizes, reverse=True)


def test_blocking_rejects_bad_arguments(tmp_path):
    scs = batch(tmp_path)
    st = Simulation(scs, engine_name="parallel").st
    with pytest.raises(ValueError, match="max_fused"):
        stencil.advance_blocked(st, 0, 0.0, 4, 1e-4, max_fused=stencil.K_MAX + 1)
    with pytest.raises(ValueError, match="strip_rows"):
        stencil.blocking_for(st, -3)


def trapezoid_rows(f):
    """Each row's trapezoid share, NumPy (hx hy left out): ends of a row at
    1/2, the rows i = 0 and nx-1 at 1/2 (docs/model.md §1)."""
    w = np.ones(f.shape[-1])
    w[[0, -1]] = 0.5
    rows = (f.astype(np.float64) * w).sum(axis=-1)
    rows[..., [0, -1]] *= 0.5
    return rows


def test_every_path_sums_the_same_row_masses(tmp_path):
    # the first pass of a step sums the mass of the field it reads
    # (diffusion.row_mass); the observation after the last step sums it on
    # its own (engine.record_parallel, last = 1). Every path must give the
    # same bits, or a run's mass column would depend on where a row falls
    scs = batch(tmp_path)
    sim = Simulation(scs, engine_name="parallel")
    st = sim.st
    rng = np.random.default_rng(11)
    rho0 = rng.uniform(-1, 1, st.rho.shape).astype(st.rho.to_numpy().dtype)
    dt_s = scs[0].time.dt / SUBSTEPS
    paths = {
        "plain": lambda p: engine.substep_parallel(st, p, 0.0, 1),
        "fast": lambda p: stencil.advance_field(st, p, 0.0, 3, dt_s, max_fused=1, mass=True),
        "fused16": lambda p: stencil.advance_field(st, p, 0.0, 17, dt_s, max_fused=16, strip_rows=STRIP, mass=True),
        "fused5 in place": lambda p: stencil.advance_blocked(st, p, 0.0, 10, dt_s, max_fused=5, strip_rows=STRIP,
                                                             mass=True),
        "observation": lambda p: engine.record_parallel(st, 0, p, 0, 1),
    }
    for p in (0, 1):
        want = trapezoid_rows(rho0[:, p])
        got = {}
        for name, go in paths.items():
            st.rho.from_numpy(rho0)
            st.mass_row.fill(np.nan)
            go(p)
            got[name] = st.mass_row.to_numpy()
        for name, rows in got.items():
            assert np.array_equal(rows, got["observation"]), (name, p)
        np.testing.assert_allclose(got["observation"], want, rtol=1e-14, atol=1e-15 * np.abs(want).max())


def test_the_mass_column_is_the_fields_trapezoid_mass(tmp_path):
    # wiring: rows 0..n-1 take their mass from the step's first pass, the
    # last row from the observation; each is the trapezoid mass of rho(t_n)
    scs = batch(tmp_path)
    sim = Simulation(scs, engine_name="parallel")
    fields = [sim.fields()]
    for _ in range(3):
        sim.advance(1)
        fields.append(sim.fields())
    last = sim.observe()
    h = scs[0].hx * scs[0].hy
    for b in range(2):
        mass = [*sim.series(b)[:, engine.C_MASS], last[b, engine.C_MASS]]
        want = [trapezoid_rows(f[b]).sum() * h for f in fields]
        np.testing.assert_allclose(mass, want, rtol=1e-13)


def test_readings_are_summed_in_sensor_order_whatever_order_they_are_read(tmp_path):
    # engine.read_parallel takes the readings tile by tile (engine.read_order),
    # then sums them in sensor order: the sum is that of the readings one by
    # one in sensor order, to the bit
    scs = batch(tmp_path)
    sim = Simulation(scs, engine_name="parallel")
    st = sim.st
    order = st.read_order.to_numpy()[:st.n_sensors]
    assert sorted(order) == list(range(st.n_sensors)) and not np.array_equal(order, np.arange(st.n_sensors))
    row = sim.observe()
    for b in range(2):
        r = sim.readings()[b]
        q = st.sensor_q.to_numpy()[:st.n_sensors]
        i, j = np.rint(q[:, 0] / scs[b].hx).astype(int), np.rint(q[:, 1] / scs[b].hy).astype(int)
        assert np.array_equal(r, sim.field(b)[i, j])  # every 4th node: the node's value
        s = 0.0
        for blk in range(0, len(r), st.block):
            part = 0.0
            for x in r[blk:blk + st.block]:
                part += float(x)
            s += part
        assert row[b, engine.C_SUM] == s


def test_read_order_walks_tiles_of_the_field():
    # by tiles of READ_TILE^2 nodes, inside a tile by (i, j), ties in sensor order
    T = engine.READ_TILE
    i, j = np.meshgrid(np.arange(0, 200, 4), np.arange(0, 150, 4), indexing="xy")  # numbered along x first
    ij = np.stack([i.ravel(), j.ravel()], axis=1).astype(np.int32)
    ij = np.concatenate([ij, ij[:5]])  # five sensors on a node twice
    order = engine.read_order(ij)
    assert sorted(order) == list(range(len(ij)))
    keys = [(a // T, b // T, a, b, s) for s, (a, b) in ((s, ij[s]) for s in order)]
    assert keys == sorted(keys)
