"""The GPU driver's building blocks (taichi_mas/drivers/prims.py) against NumPy:
the stable radix sort, the exclusive scan and the tree range sums, at sizes
that give one, two and three tree levels and one to five sort passes."""

import numpy as np
import pytest
import taichi as ti

from taichi_mas.drivers import prims
from taichi_mas.fields import Group


@ti.kernel
def _sort(so: ti.template()):
    prims.radix_sort(so)


@ti.kernel
def _bounds(so: ti.template(), keys: ti.template(), out: ti.template()):
    for b, r in out:
        out[b, r] = prims.lower_bound(so, b, keys[r])


@pytest.mark.parametrize("n, key_bits", [(1, 1), (50, 3), (64, 6), (65, 7), (3000, 12), (5000, 25)])
def test_radix_sort_is_numpys_stable_sort(n, key_bits):
    rng = np.random.default_rng(n)
    B = 3
    top = min(1 << key_bits, 40 if key_bits > 3 else 1 << key_bits)  # many equal keys
    keys = rng.integers(0, top, (B, n)) * ((1 << key_bits) // top)
    keys[0, :] = keys[0, ::-1].copy()
    g = Group()
    so = prims.Sorter(g, B, n, key_bits)
    probe = g.field(ti.i32, (5,))
    found = g.field(ti.i32, (B, 5))
    g.place()
    k = np.zeros((B, 2, n), np.int32)
    v = np.zeros((B, 2, n), np.int32)
    k[:, 0] = keys
    v[:, 0] = np.arange(n)
    so.key.from_numpy(k)
    so.val.from_numpy(v)
    _sort(so)
    _sort(so)  # again, from what the first left in half 0: the same order
    order = np.argsort(keys, axis=1, kind="stable")
    np.testing.assert_array_equal(so.val.to_numpy()[:, so.out], order)
    np.testing.assert_array_equal(so.key.to_numpy()[:, so.out], np.take_along_axis(keys, order, 1))
    qs = np.array([0, 1, top // 2, (1 << key_bits) - 1, 1 << key_bits], np.int32)
    probe.from_numpy(qs)
    _bounds(so, probe, found)
    want = np.stack([np.searchsorted(np.sort(keys[b]), qs, side="left") for b in range(B)])
    np.testing.assert_array_equal(found.to_numpy(), want)


@ti.kernel
def _scan(x: ti.template(), out: ti.template(), fan: ti.template(), off: ti.template()):
    prims.exclusive_scan(x, out, fan, off, True)


@pytest.mark.parametrize("n", [1, 7, 64, 65, 4096, 4097, 300_000])
def test_exclusive_scan(n):
    B = 2
    g = Group()
    x = g.field(ti.i32, (B, n))
    out = g.field(ti.i32, (B, n))
    fan = g.field(ti.i32, (B, prims.tree_storage(n, False), 1))
    off = g.field(ti.i32, (B, prims.tree_storage(n, False), 1))
    g.place()
    a = np.random.default_rng(n).integers(0, 5, (B, n)).astype(np.int32)
    x.from_numpy(a)
    _scan(x, out, fan, off)
    np.testing.assert_array_equal(out.to_numpy(), np.cumsum(a, axis=1) - a)
    assert not x.to_numpy().any()  # consumed: ready for the next count


@ti.kernel
def _ranges(tree: ti.template(), n: ti.template(), lo: ti.template(), hi: ti.template(),
            parts: ti.template(), total: ti.template()):
    prims.fold(tree, n, True, 1)
    for b, r, piece in ti.ndrange(parts.shape[0], parts.shape[1], parts.shape[2]):
        parts[b, r, piece, 0] = prims.range_piece(tree, n, b, lo[b, r], hi[b, r], piece, 0)
    for b, r in lo:
        total[b, r] = prims.range_total(parts, b, r, 0)


@pytest.mark.parametrize("n", [1, 63, 64, 200, 4096, 300_000])
def test_range_sums_cover_each_item_once(n):
    # integers in f64: the sums are exact in any order, so each range sum
    # equals NumPy's exactly iff every item of the range is added once
    B, R = 2, 40
    rng = np.random.default_rng(n)
    vals = rng.integers(-1000, 1000, (B, n)).astype(np.float64)
    cuts = np.sort(rng.integers(0, n + 1, (B, R + 1)), axis=1)
    cuts[:, 0], cuts[:, -1] = 0, n
    cuts[0, 5:9] = cuts[0, 5]  # empty ranges
    lo, hi = cuts[:, :-1], cuts[:, 1:]
    g = Group()
    tree = g.field(ti.f64, (B, prims.tree_storage(n, True), 1))
    flo = g.field(ti.i32, (B, R))
    fhi = g.field(ti.i32, (B, R))
    parts = g.field(ti.f64, (B, R, prims.range_parts(n), 1))
    total = g.field(ti.f64, (B, R))
    g.place()
    t = np.zeros(tree.shape)
    t[:, :n, 0] = vals
    tree.from_numpy(t)
    flo.from_numpy(lo.astype(np.int32))
    fhi.from_numpy(hi.astype(np.int32))
    _ranges(tree, n, flo, fhi, parts, total)
    want = np.array([[vals[b, lo[b, r]:hi[b, r]].sum() for r in range(R)] for b in range(B)])
    np.testing.assert_array_equal(total.to_numpy(), want)
