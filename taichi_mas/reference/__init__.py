"""The NumPy reference: one slow, obvious twin per piece of the model, and a
whole run built from them (:func:`run`). It shares no kernel code with the
engine: the tests compare the two, and `taichi-mas bench` times the run
against the kernels."""

from .field import dirichlet_nodes, geometry, initial_field, splat, step_field, trapezoid_mass, trapezoid_weights
from .network import bilinear_stencil, centroids, nearest_labels, read_bilinear, repulsive_force, repulsive_potential
from .run import run

__all__ = ["run", "initial_field", "step_field", "splat", "trapezoid_mass", "trapezoid_weights",
           "dirichlet_nodes", "geometry", "bilinear_stencil", "read_bilinear", "nearest_labels", "centroids", "repulsive_force",
           "repulsive_potential"]
