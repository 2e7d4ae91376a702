"""The engine: everything that advances a simulation by one step, and nothing that reads or writes files.

Layers, bottom up (docs/architecture.md):

* the physics, written once: :mod:`~refdem.engine.kernels` (generic equations),
  :mod:`~refdem.engine.laws` (contact laws), :mod:`~refdem.engine.contact`,
  :mod:`~refdem.engine.integrate`, the geometry of :mod:`~refdem.engine.boundary` and
  :mod:`~refdem.engine.walls`;
* the loops over contacts and particles: :mod:`~refdem.engine.forces` (numpy, the
  reference) and :mod:`~refdem.engine.compiled` (numba, the same bytes), over the pairs of
  :mod:`~refdem.engine.neighbours`;
* the machinery: :mod:`~refdem.engine.state`, :mod:`~refdem.engine.observe`,
  :mod:`~refdem.engine.decomposition` (sums and maxima over ranks; one rank here),
  :mod:`~refdem.engine.drivers` (stages, frames) and :class:`~refdem.engine.simulate.Simulation`.

Modules here import only each other and :mod:`refdem.errors`.
"""
