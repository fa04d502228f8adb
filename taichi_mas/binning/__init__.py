"""Cell updates of the parallel (large-grid) driver at a cost per sensor that
does not grow with the robot count.

``update_cells(st, n)`` does what :func:`engine.cells_parallel` does (item 2
of docs/model.md §11 for the members whose control update is due at step n, then the
per-step per-cell reading sums of the release law), with the same results.

Geometry, fixed per sensor layout (:func:`refresh`): a grid of about one
cell per robot over the box that holds the sensors and the domain, each
cell cut into sx x sy tiles; the sensors sorted by tile. At each control
update the robots are counted into the grid (a robot outside lands in the
nearest border cell, which only makes it farther than its cell says).

- exact cells: per tile a list of every robot that can be nearest to some
  point of the tile. A robot is left out when its distance lower bound to
  the tile exceeds U (the smallest upper bound of a nearby robot u), or
  when every corner of the tile is nearer to u (|x - p|^2 - |x - u|^2 is
  linear in x, so then the whole tile is). The bounds carry margins far
  above f64 round-off. A cell first gathers such a list for itself (a ring
  search through the grid), and its tiles filter it. A sensor compares the
  squared distances of :func:`cells.nearest_robot` over its tile's list
  (held in registers, sorted by index, strict ``<``), so it gets the brute
  force's label, ties included; a sensor outside its tile's padded box (a
  layout written after :func:`refresh`) scans all robots.
- Gabriel cells: neighbours within R_i through the grid, searched in rings
  around p_i and stopped once no farther robot can be a neighbour (a
  neighbour j has no heard robot k with (p_k - p_i).(p_j - p_k) > 0, so the
  nearest heard robot in j's octant bounds |p_j - p_i| by sqrt(2) times its
  distance); the diametral-disk test visits the cells around the midpoint,
  nearest first. Neighbour lists, polygons and radii are those of
  :func:`cells.gabriel_robot`, to the bit. Per tile a list of the robots
  whose cell may reach it (its disk (p_i, r_i) meets the tile, and no
  neighbour's half-plane holds the whole tile) replaces the scan over all
  robots.
- sums: one thread per tile; the tile's sensors add into f64 partial sums
  kept per entry of the tile's list (run-length in registers, no search, no
  atomics); COMBINE_PARTS bands of tiles then add their tiles' partials in
  tile order, in parallel, and each robot adds the bands in band order. The
  same numbers on every run, machine and list length.

Costs (S sensors, R robots, about 0.2 sqrt(S R) tiles): O(S * c) with c the list
length (about 1..3 for robots spread over the sensors), O(R) per update for
the lists. Robots far denser than one per cell somewhere make the lists
there long (still exact, slower).
"""

from .binner import Binner, binner, lloyd_step, refresh, update_cells, warm_up
from .grid import TILE_SLOTS, tile_split

__all__ = ["Binner", "binner", "lloyd_step", "refresh", "update_cells", "warm_up", "TILE_SLOTS", "tile_split"]
