"""The kernels of one cell update, in the order binner.py launches them."""

import taichi as ti

from .. import cells, engine
from .candidates import list_from_grid, tile_list
from .gabriel import cell_meets, disk_tiles, gabriel_robot
from .grid import SUP_SLOTS, TILE_SLOTS, cell_box, parent, tile_of, bin_robots
from .tiles import combine, tile_pass, tile_sums, tile_used


# --- kernels -----------------------------------------------------------------------

@ti.kernel
def sensor_box(st: ti.template(), bn: ti.template()):
    """The sensors' bounding box, as per-block partials and a serial combine."""
    for blk in range(st.n_blocks):
        s0 = blk * st.block
        x0 = st.sensor_q[s0, 0]
        x1 = x0
        y0 = st.sensor_q[s0, 1]
        y1 = y0
        for s in range(s0 + 1, ti.min(s0 + st.block, st.n_sensors)):
            x0 = ti.min(x0, st.sensor_q[s, 0])
            x1 = ti.max(x1, st.sensor_q[s, 0])
            y0 = ti.min(y0, st.sensor_q[s, 1])
            y1 = ti.max(y1, st.sensor_q[s, 1])
        bn.box_part[blk, 0] = x0
        bn.box_part[blk, 1] = x1
        bn.box_part[blk, 2] = y0
        bn.box_part[blk, 3] = y1
    ti.loop_config(serialize=True)
    for _ in range(1):
        for blk in range(st.n_blocks):
            for a in ti.static(range(4)):
                v = bn.box_part[blk, a]
                if blk == 0:
                    bn.box[a] = v
                elif a % 2 == 0:
                    bn.box[a] = ti.min(bn.box[a], v)
                else:
                    bn.box[a] = ti.max(bn.box[a], v)


@ti.kernel
def sort_sensors(st: ti.template(), bn: ti.template()):
    """Counting sort of the sensors by tile, serial so that each tile keeps
    the sensors' order; which cells hold a tile with sensors; empty lists."""
    ti.loop_config(serialize=True)
    for _ in range(1):
        for t in range(bn.n_tiles + 1):
            bn.sstart[t] = 0
        for s in range(st.n_sensors):
            t = tile_of(bn, cells.sensor_q(st, s))
            bn.sstart[t + 1] = bn.sstart[t + 1] + 1
        for t in range(bn.n_tiles):
            bn.sstart[t + 1] = bn.sstart[t + 1] + bn.sstart[t]
            bn.sfill[t] = bn.sstart[t]
        for s in range(st.n_sensors):
            t = tile_of(bn, cells.sensor_q(st, s))
            bn.sperm[bn.sfill[t]] = s
            bn.sfill[t] = bn.sfill[t] + 1
        for c in range(bn.n_cells):
            bn.cell_used[c] = 0
        for t in range(bn.grid[0].tiles_x * bn.grid[0].tiles_y):
            if bn.sstart[t + 1] > bn.sstart[t]:
                bn.cell_used[parent(bn, t)] = 1
    for bt in range(st.B * bn.n_tiles):
        bn.clen[bt] = 0
        bn.cstart[bt] = 0
        if ti.static(st.gabriel):
            bn.gstart[bt] = 0
            bn.glen[bt] = 0


@ti.kernel
def prepare(st: ti.template(), bn: ti.template(), cs: ti.template(), n: ti.i32):
    """Which members are due; robots binned; Gabriel neighbours and cells;
    the nearest-robot lists of the cells, then of the tiles; the Gabriel
    lists' lengths."""
    ti.loop_config(serialize=True)
    for b in range(st.B):
        bn.due[b] = 1 if engine.control_due(st, b, n) else 0
        bn.totals[b, 0] = 0
        bn.totals[b, 1] = 0
    for b in range(st.B):
        if bn.due[b]:
            bin_robots(st, bn, b)
    if ti.static(st.gabriel):
        for b, i in ti.ndrange(st.B, st.n_robots):
            if bn.due[b]:
                gabriel_robot(st, bn, b, i)
    for b, c in ti.ndrange(st.B, bn.n_cells):
        if bn.due[b] and bn.cell_used[c]:
            bc = b * bn.n_cells + c
            ax, bx, ay, by = cell_box(bn, b, c % bn.grid[0].cells_x, c // bn.grid[0].cells_x)
            cnt = list_from_grid(st, bn, bn.sup, b, ax, bx, ay, by, bc * SUP_SLOTS, SUP_SLOTS)
            bn.sup_len[bc] = cnt if cnt <= SUP_SLOTS else -1
    for b, t in ti.ndrange(st.B, bn.n_tiles):
        bt = b * bn.n_tiles + t
        if ti.static(st.gabriel):
            bn.gcount[bt] = 0
        if bn.due[b]:
            base = bt * TILE_SLOTS
            bn.cstart[bt] = base
            bn.clen[bt] = 0
            if tile_used(bn, t):
                cnt = tile_list(st, bn, cs, b, t, base, TILE_SLOTS)
                if cnt <= TILE_SLOTS:
                    bn.clen[bt] = cnt
                else:
                    bn.clen[bt] = -cnt
    # a tile whose list outgrew its slots gets room in its member's shared part
    for b, t in ti.ndrange(st.B, bn.n_tiles):
        bt = b * bn.n_tiles + t
        if bn.due[b] and bn.clen[bt] < 0:
            cnt = -bn.clen[bt]
            at = ti.atomic_add(bn.totals[b, 0], cnt)
            bn.clen[bt] = 0
            if at + cnt <= cs.shared_capacity:
                base = cs.fixed + b * cs.shared_capacity + at
                tile_list(st, bn, cs, b, t, base, cnt)
                bn.cstart[bt] = base
                bn.clen[bt] = cnt
    if ti.static(st.gabriel):
        for b, i in ti.ndrange(st.B, st.n_robots):
            if bn.due[b]:
                ixlo, ixhi, iylo, iyhi, thr = disk_tiles(st, bn, b, i)
                for iy in range(iylo, iyhi + 1):
                    for ix in range(ixlo, ixhi + 1):
                        t = iy * bn.grid[0].tiles_x + ix
                        if cell_meets(st, bn, b, i, t, thr):
                            ti.atomic_add(bn.gcount[b * bn.n_tiles + t], 1)
        for b in range(st.B):
            if bn.due[b]:
                acc = 0
                for t in range(bn.n_tiles):
                    bt = b * bn.n_tiles + t
                    bn.gstart[bt] = b * cs.gabriel_capacity + acc
                    bn.glen[bt] = bn.gcount[bt]
                    acc += bn.gcount[bt]
                bn.totals[b, 1] = acc


@ti.kernel
def assign(st: ti.template(), bn: ti.template(), cs: ti.template()):
    """Gabriel lists filled; the sensors assigned; masses, counts, centroids."""
    if ti.static(st.gabriel):
        # serial per member, robots in index order: each tile's list comes out sorted
        for b in range(st.B):
            if bn.due[b]:
                for t in range(bn.n_tiles):
                    bn.gfill[b * bn.n_tiles + t] = bn.gstart[b * bn.n_tiles + t]
                # the counts fitted this member's part of gcand (lloyd_step made sure)
                for i in range(st.n_robots):
                    ixlo, ixhi, iylo, iyhi, thr = disk_tiles(st, bn, b, i)
                    for iy in range(iylo, iyhi + 1):
                        for ix in range(ixlo, ixhi + 1):
                            t = iy * bn.grid[0].tiles_x + ix
                            if cell_meets(st, bn, b, i, t, thr):
                                bt = b * bn.n_tiles + t
                                cs.gcand[bn.gfill[bt]] = i
                                bn.gfill[bt] = bn.gfill[bt] + 1
    for b, r in ti.ndrange(st.B, st.n_robots):
        if bn.due[b]:
            cells.clear_cells(st, b, r)
    for b, t in ti.ndrange(st.B, bn.n_tiles):
        if bn.due[b] and tile_used(bn, t):
            tile_pass(st, bn, cs, b, t)
    combine(st, bn, cs, 0, True)


@ti.kernel
def cell_sums(st: ti.template(), bn: ti.template(), cs: ti.template()):
    """docs/model.md §7: each cell's reading sum under the last control update's cells."""
    for b, r in ti.ndrange(st.B, st.n_robots):
        st.cell_sum[b, r] = 0.0
    for b, t in ti.ndrange(st.B, bn.n_tiles):
        if tile_used(bn, t):
            tile_sums(st, bn, cs, b, t)
    combine(st, bn, cs, 1, False)
