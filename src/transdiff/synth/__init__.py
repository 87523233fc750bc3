"""Synthetic transparent-object RGB-D data: glassware meshes, physics-settled scenes, physically based rendering,
and a depth-sensor model."""
