"""Distributed refdem: an mpi4py slab decomposition that reproduces the serial run bit for bit.

See ``docs/parallel.md``. ``mpirun -n K python -m parallel run SCENE.toml -o OUT.h5``.
"""

from .simulate import RootWriter, SlabDecomposition, distribute

__all__ = ["RootWriter", "SlabDecomposition", "distribute"]
