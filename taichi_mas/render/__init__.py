"""Offscreen rendering: frames drawn by Taichi kernels, the animation, the paper's figures.

- :mod:`.colormap`: the diverging CIELAB colour table and the value norm (NumPy);
- :mod:`.raster`: the kernels (3D height field with a z-buffer, top view, overlays)
  and :func:`.raster.render_frame` for plain arrays;
- :mod:`.text`: numbers and labels (Pillow);
- :mod:`.animation`: :class:`.animation.FrameRecorder`, the tracker that writes the GIF;
- :mod:`.figures`: :func:`.figures.plot_dir`, the paper's figures as PNG (matplotlib).

Importing this package starts nothing: Taichi is started by taichi_mas.runtime.init.
"""
