"""Distributed refdem: an mpi4py slab decomposition that reproduces the serial run bit for bit.

See ``docs/parallel.md``. ``mpirun -n K python -m parallel run SCENE.toml -o OUT.h5``.
"""

from .simulate import ParallelSimulation, RootWriter

__all__ = ["ParallelSimulation", "RootWriter"]
