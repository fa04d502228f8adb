"""What every kind of frame draws on: the image, the overlay and label
layers, the overlay colours and items, and the frame parameters.

Both views (raster.Renderer, the paper's; fieldview.FieldRenderer, the field
first) paint their base into ``img``, ink their overlays with map2d's
order-free kernels (``ink_segments``, ``ink_discs``, ``ink_rings``), and end
with ``composite`` and one read-back of the frame, here.
"""

import time

import numpy as np
import taichi as ti
from PIL import Image

from ..fields import copy_in, copy_out, fill
from .map2d import composite, ink_discs, ink_rings, ink_segments
from .shading import FrameParams


class Canvas:
    """The fields of one frame size: img (packed RGB), labels (RGBA), ink
    (the overlays' atomic-max keys), the overlay palette and item fields."""

    # columns of the item fields: robot positions, and the rows of ink_discs, ink_rings, ink_segments
    COLUMNS = {"rpos": 2, "discs": 7, "rings": 7, "segs": 8}

    def __init__(self, width: int, height: int):
        self.W, self.H = width, height
        self.img = ti.field(ti.u32, shape=(height, width))
        self.labels = ti.field(ti.u32, shape=(height, width))
        self.ink = ti.field(ti.i32, shape=(height, width))
        fill(self.ink, 0)  # composite resets what it reads, so it is filled once
        self._labels_key = None
        # in a tree of its own: its 8-byte members never follow 4-byte elements (fields.py);
        # written by write_params when its inputs change
        fb = ti.FieldsBuilder()
        self.params = FrameParams.field()
        fb.place(*self.params.field_dict.values())
        self._params_tree = fb.finalize()
        self._params_key = None
        self._pal_index: dict = {}
        self.pal = ti.field(ti.f32, shape=(64, 3))
        self._pal_np = np.zeros((64, 3), dtype=np.float32)
        self._pal_dirty = True
        self.discs = self.rings = self.segs = self.rpos = None
        self._caps = {name: 0 for name in self.COLUMNS}
        self.t_readback = 0.0  # [s] spent copying frames to the host, after their kernels have finished

    def _colour(self, rgb) -> int:
        """The overlay palette's index of an RGB colour (0..255), added on first use."""
        key = tuple(float(v) for v in rgb)
        k = self._pal_index.get(key)
        if k is None:
            k = len(self._pal_index)
            if k >= self._pal_np.shape[0]:
                grown = np.zeros((2 * k, 3), dtype=np.float32)
                grown[:k] = self._pal_np
                self._pal_np = grown
                self.pal = ti.field(ti.f32, shape=grown.shape)
            self._pal_index[key] = k
            self._pal_np[k] = np.asarray(rgb, dtype=np.float32) / 255.0
            self._pal_dirty = True
        return k

    def reserve(self, discs: int = 0, rings: int = 0, segs: int = 0) -> None:
        """Room for this many overlay items, so that a run's growing trails never reallocate
        (a new field means compiling the kernel that draws it again)."""
        for name, n in (("discs", discs), ("rings", rings), ("segs", segs)):
            if n > self._caps[name]:
                self._alloc(name, n)

    def _alloc(self, name: str, n: int) -> None:
        cap = max(16, 1 << max(0, n - 1).bit_length())
        setattr(self, name, ti.field(ti.f32, shape=(cap, self.COLUMNS[name])))
        self._caps[name] = cap

    def _items(self, name: str, rows: np.ndarray):
        """Upload overlay items into a field of at least len(rows) rows (capacity grows by doubling)."""
        n = len(rows)
        if n > self._caps[name] or getattr(self, name) is None:
            self._alloc(name, n)
        if n:
            buf = np.zeros((self._caps[name], self.COLUMNS[name]), dtype=np.float32)
            buf[:n] = rows
            getattr(self, name).from_numpy(buf)
        return getattr(self, name), n

    def _ink(self, discs: np.ndarray, rings: np.ndarray, segs: np.ndarray, box) -> None:
        """The overlays into ink, clipped to the pixels box = (x0, x1, y0, y1)."""
        if self._pal_dirty:
            if self.pal.shape[0] != self._pal_np.shape[0]:
                self.pal = ti.field(ti.f32, shape=self._pal_np.shape)
            self.pal.from_numpy(self._pal_np)
            self._pal_dirty = False
        df, nd = self._items("discs", discs)
        rf, nr = self._items("rings", rings)
        sf, ns = self._items("segs", segs)
        if ns:
            ink_segments(sf, ns, self.ink, self.params, *box)
        if nd:
            ink_discs(df, nd, self.ink, self.params, *box)
        if nr:
            ink_rings(rf, nr, self.ink, self.params, *box)

    def _set_label_layer(self, rgba: np.ndarray) -> None:
        copy_in(self.labels, np.ascontiguousarray(rgba).view(np.uint32).reshape(self.H, self.W))

    def _finish(self):
        """Blend the overlays and labels over img; the frame, read back once, as a Pillow RGB image."""
        composite(self.img, self.ink, self.pal, self.labels, self.W, self.H)
        img = np.empty((self.H, self.W), dtype=np.uint32)
        ti.sync()  # the kernels' time stays theirs (a GPU runs them asynchronously)
        t0 = time.perf_counter()
        copy_out(self.img, img)
        self.t_readback += time.perf_counter() - t0
        rgba = img.view(np.uint8).reshape(self.H, self.W, 4)
        return Image.fromarray(rgba, "RGBA").convert("RGB")


@ti.kernel
def write_params(frame: ti.template(), fp: FrameParams):
    """frame[None] = fp in one launch (a struct written from Python goes member by member)."""
    frame[None] = fp


__all__ = ["Canvas", "write_params"]
