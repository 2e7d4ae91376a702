"""Converters between other codes' output and refdem trajectories (docs/interop.md).

* :mod:`refdem.interop.lammps` -- LAMMPS text dumps (``dump custom ... id type x y
  diameter ...``) to refdem's HDF5 layout (``refdem import lammps``).
"""

__all__ = ["lammps"]
