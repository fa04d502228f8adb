"""Boundary conditions node by node: each side's own, and its segments
(docs/model.md §3).

A side x0 (x = 0), x1 (x = Lx), y0 (y = 0) or y1 (y = Ly) has a default
condition and may list segments, each with a condition of its own over a
coordinate range along the side (y on the x sides, x on the y sides). A
segment holds the side's nodes whose coordinate lies in its closed range,
to within 1e-9 of a node spacing (so that a range written as decimals,
[0.3, 0.5] on a grid of spacing 0.05, holds the nodes at both ends);
no node may lie in two segments of one side (config.validate refuses it).

What the kernels read is the table this module fills: per member, side and
node along the side, (C, C1, C2, Dirichlet flag) (params.BOUNDARY). The
corner rule (a Dirichlet y side wins at a corner, then a Dirichlet x side)
is the stepping's (diffusion.fixed_value), node by node, so a segment that
holds a corner node takes part in it as its side would.
"""

from __future__ import annotations

import math

SIDES = ("x0", "x1", "y0", "y1")  # the order of the side axis of st.bc[b, side, n] (params.BOUNDARY)
SLACK = 1e-9  # of a node spacing: a range end this close to a node holds it


def side_axis(sc, name: str) -> tuple[str, float, float]:
    """(the coordinate along the side, the side's length, its node spacing)."""
    if name in ("x0", "x1"):
        return "y", sc.grid.Ly, sc.hy
    return "x", sc.grid.Lx, sc.hx


def side_nodes(sc, name: str) -> int:
    """Nodes along the side: ny on an x side, nx on a y side."""
    return sc.grid.ny if name in ("x0", "x1") else sc.grid.nx


def segment_nodes(sc, name: str, seg) -> tuple[int, int]:
    """(first, last) node index along the side that the segment holds;
    first > last where its range holds none."""
    _, _, h = side_axis(sc, name)
    lo, hi = seg.range
    n0 = max(0, math.ceil(lo / h - SLACK))
    n1 = min(side_nodes(sc, name) - 1, math.floor(hi / h + SLACK))
    return n0, n1


def conditions(sc, name: str) -> list[tuple[bool, float, float, float]]:
    """(Dirichlet, C, C1, C2) of every node along the side: the side's own
    condition, then each segment's over the nodes it holds."""
    side = getattr(sc.boundary, name)
    rows = [(side.type == "dirichlet", side.C, side.C1, side.C2)] * side_nodes(sc, name)
    for seg in side.segments:
        n0, n1 = segment_nodes(sc, name, seg)
        for n in range(n0, n1 + 1):
            rows[n] = (seg.type == "dirichlet", seg.C, seg.C1, seg.C2)
    return rows


def closed(sc) -> bool:
    """No node of the boundary passes mass: every one Robin with C1 = C2 = 0."""
    return all(not d and c1 == 0.0 and c2 == 0.0 for name in SIDES for d, _, c1, c2 in conditions(sc, name))


def segment_lines(sc) -> list[tuple[float, float, float, float, str]]:
    """(x0, y0, x1, y1, type) of every segment, from its first to its last
    node, in world coordinates: what the top view draws along the edge."""
    out = []
    for name in SIDES:
        _, _, h = side_axis(sc, name)
        for seg in getattr(sc.boundary, name).segments:
            n0, n1 = segment_nodes(sc, name, seg)
            a, b = n0 * h, n1 * h
            if name in ("x0", "x1"):
                x = 0.0 if name == "x0" else sc.grid.Lx
                out.append((x, a, x, b, seg.type))
            else:
                y = 0.0 if name == "y0" else sc.grid.Ly
                out.append((a, y, b, y, seg.type))
    return out
