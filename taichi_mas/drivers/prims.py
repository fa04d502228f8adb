"""The GPU driver's parallel building blocks: tree sums, an exclusive scan,
a stable radix sort and range sums over a tree.

Each is a ti.func of top-level loops (a launch each, Taichi's "offloaded
tasks"), called at a kernel's top level, over (member, item) with a thread
per at most FAN items; every sum adds in index order. So the results are
the same on every run, backend and batch size, and no loop uses an atomic.
Sizes are compile-time (the fields' shapes), so every loop has a fixed size
(drivers/gpu.py: a fixed-size loop is what Vulkan dispatches fast).

Trees: a tree sum of n items by FAN has the levels ``engine.fan_levels(n)``
= (n, ceil(n / FAN), ..., 1); level k's entry c is the sum of level k-1's
entries c*FAN .. (c+1)*FAN - 1. The levels are kept one after the other in a
field (B, storage, columns) from an offset (:func:`level_starts`).
"""


import taichi as ti

from ..engine import FAN, fan_levels
from ..fields import SCRATCH, STATE, Spec


def level_starts(n: int, with_items: bool) -> tuple[int, ...]:
    """Where each level of a tree of n items starts in its field: level 0
    (the items) at 0 when they are kept in the same field (with_items), else
    level 1 at 0 (level 0 is the caller's, start -1)."""
    sizes = fan_levels(n)
    starts = [0 if with_items else -1]
    at = sizes[0] if with_items else 0
    for s in sizes[1:]:
        starts.append(at)
        at += s
    return tuple(starts)


def tree_storage(n: int, with_items: bool) -> int:
    """The entries a tree of n items takes in its field."""
    return max(1, sum(fan_levels(n)[0 if with_items else 1:]))


@ti.func
def fold(fan: ti.template(), n: ti.template(), with_items: ti.template(), first: ti.template()):
    """Levels first.. of the tree of n items per member in fan (B, storage,
    columns), from level first-1 (written by the caller); a loop per level,
    a thread per entry, each column summed in index order."""
    sizes = ti.static(fan_levels(n))
    starts = ti.static(level_starts(n, with_items))
    for k in ti.static(range(first, len(sizes))):
        for b, c in ti.ndrange(fan.shape[0], sizes[k]):
            for q in ti.static(range(fan.shape[2])):
                acc = ti.cast(0, fan.dtype)
                for e in range(c * FAN, ti.min((c + 1) * FAN, sizes[k - 1])):
                    acc += fan[b, starts[k - 1] + e, q]
                fan[b, starts[k] + c, q] = acc


@ti.func
def exclusive_scan(x: ti.template(), out: ti.template(), fan: ti.template(), off: ti.template(),
                   consume: ti.template()):
    """out[b, i] = x[b, 0] + .. + x[b, i-1] for each member (x, out: (B, n)
    i32). fan and off (B, tree_storage(n, False), 1): the block sums up the
    tree, then each block's offset down it, then each item's offset within
    its block. consume: x is left zero (its last reader clears it)."""
    B = ti.static(x.shape[0])
    n = ti.static(x.shape[1])
    sizes = ti.static(fan_levels(n))
    starts = ti.static(level_starts(n, False))
    top = ti.static(len(sizes) - 1)
    if ti.static(top == 0):  # one item
        for b in range(B):
            out[b, 0] = 0
            if ti.static(consume):
                x[b, 0] = 0
    else:
        for b, c in ti.ndrange(B, sizes[1]):
            acc = 0
            for e in range(c * FAN, ti.min((c + 1) * FAN, n)):
                acc += x[b, e]
            fan[b, c, 0] = acc
        fold(fan, n, False, 2)
        for b in range(B):
            off[b, starts[top], 0] = 0
        for k in ti.static(range(top - 1, 0, -1)):  # a level's offsets from its parents'
            for b, c in ti.ndrange(B, sizes[k]):
                parent = c // FAN
                acc = off[b, starts[k + 1] + parent, 0]
                for e in range(parent * FAN, c):
                    acc += fan[b, starts[k] + e, 0]
                off[b, starts[k] + c, 0] = acc
        for b, c in ti.ndrange(B, sizes[1]):  # a block's items, from its offset (level 1 starts at 0)
            acc = off[b, c, 0]
            for e in range(c * FAN, ti.min((c + 1) * FAN, n)):
                out[b, e] = acc
                acc += x[b, e]
                if ti.static(consume):
                    x[b, e] = 0


def radix_plan(key_bits: int) -> tuple[int, int]:
    """(passes, bits per pass) of a radix sort of keys below 2**key_bits:
    at most 6 bits a pass (64 bins: the counts of all blocks take no more
    room than the keys), as few passes as that allows, the bits spread
    evenly over them."""
    bits = max(1, key_bits)
    passes = -(-bits // 6)
    return passes, -(-bits // passes)


class Sorter:
    """The fields of a stable sort of n (key, value) pairs per member, keys
    below 2**key_bits: key and val (B, 2, n) (the two halves take turns;
    the result is in half :attr:`out`), the per-block digit counts and
    their scan (B, bins x blocks, bin-major), the scan's tree. hist is zero
    between sorts (as Taichi allocates it; each scan clears it)."""

    def __init__(self, group, B: int, n: int, key_bits: int):
        self.B, self.n = B, max(n, 1)
        self.passes, self.digit = radix_plan(key_bits)
        self.out = self.passes % 2
        self.blocks = -(-self.n // FAN)
        for name, f in group.from_specs(self.specs(B, n, key_bits)).items():
            setattr(self, name, f)

    @staticmethod
    def specs(B: int, n: int, key_bits: int) -> dict[str, Spec]:
        """Its fields (what __init__ allocates and the budget counts)."""
        n = max(n, 1)
        m = (1 << radix_plan(key_bits)[1]) * -(-n // FAN)  # digit bins x blocks
        return {"key": Spec("i32", (B, 2, n), STATE), "val": Spec("i32", (B, 2, n), STATE),
                "hist": Spec("i32", (B, m), SCRATCH), "pos": Spec("i32", (B, m), SCRATCH),
                "fan": Spec("i32", (B, tree_storage(m, False), 1), SCRATCH),
                "off": Spec("i32", (B, tree_storage(m, False), 1), SCRATCH)}


@ti.func
def radix_sort(so: ti.template()):
    """Sort each member's pairs in half 0 of so.key/so.val by key, stably
    (equal keys keep their order), into half so.out: per pass, each block
    of FAN keys counts its digits, the counts are scanned in (digit, block)
    order, and each block writes its keys, in order, from its offsets."""
    B = ti.static(so.B)
    n = ti.static(so.n)
    nb = ti.static(so.blocks)
    mask = ti.static((1 << so.digit) - 1)
    for p in ti.static(range(so.passes)):
        src = ti.static(p % 2)
        shift = ti.static(p * so.digit)
        for b, c in ti.ndrange(B, nb):  # (the last pass's scan left hist zero, as it starts)
            for e in range(c * FAN, ti.min((c + 1) * FAN, n)):
                g = (so.key[b, src, e] >> shift) & mask
                so.hist[b, g * nb + c] = so.hist[b, g * nb + c] + 1  # the block's own counts: no atomic
        exclusive_scan(so.hist, so.pos, so.fan, so.off, True)
        for b, c in ti.ndrange(B, nb):
            for e in range(c * FAN, ti.min((c + 1) * FAN, n)):
                key = so.key[b, src, e]
                at = (key >> shift) & mask
                dst = so.pos[b, at * nb + c]
                so.pos[b, at * nb + c] = dst + 1
                so.key[b, 1 - src, dst] = key
                so.val[b, 1 - src, dst] = so.val[b, src, e]


@ti.func
def lower_bound(so: ti.template(), b, key):
    """The first position in member b's sorted keys holding a key >= key."""
    lo = 0
    hi = so.n
    while lo < hi:
        mid = (lo + hi) // 2
        if so.key[b, so.out, mid] < key:
            lo = mid + 1
        else:
            hi = mid
    return lo


def range_parts(n: int) -> int:
    """The pieces a range sum over a tree of n items is cut into: a left and
    a right piece per level."""
    return 2 * len(fan_levels(n))


@ti.func
def range_piece(tree: ti.template(), n: ti.template(), b, lo, hi, piece, q: ti.template()):
    """One piece of sum(items lo .. hi-1) of member b's tree (kept with its
    items, tree (B, tree_storage(n, True), columns)), column q: piece 2k is
    the left end of the range at level k, 2k+1 its right end, each at most
    FAN - 1 entries; the range moves up a level past its whole blocks.
    Adding the pieces in :func:`range_total`'s order gives the sum."""
    starts = ti.static(level_starts(n, True))
    level = piece // 2
    left = piece % 2 == 0
    for _ in range(level):  # the range at `level`
        up_lo = (lo + FAN - 1) // FAN
        up_hi = hi // FAN
        if up_lo < up_hi:
            lo = up_lo
            hi = up_hi
        else:
            lo = 0
            hi = 0
    whole_lo = (lo + FAN - 1) // FAN * FAN  # the range's whole blocks at this level: [whole_lo, whole_hi)
    whole_hi = hi // FAN * FAN
    a = lo
    z = ti.min(whole_lo, hi)
    if not left:
        a = ti.max(whole_hi, whole_lo)
        z = hi if whole_lo < hi else a
    at = 0
    for k in ti.static(range(len(starts))):
        if level == k:
            at = starts[k]
    acc = ti.cast(0, tree.dtype)
    for e in range(a, z):
        acc += tree[b, at + e, q]
    return acc


@ti.func
def range_total(parts: ti.template(), b, r, q: ti.template()):
    """The pieces of range_piece of entry (b, r) (parts (B, R, range_parts, columns))
    added left to right: the left pieces from level 0 up, the right ones down."""
    acc = ti.cast(0, parts.dtype)
    levels = ti.static(parts.shape[2] // 2)
    for k in ti.static(range(levels)):
        acc += parts[b, r, 2 * k, q]
    for k in ti.static(range(levels - 1, -1, -1)):
        acc += parts[b, r, 2 * k + 1, q]
    return acc
