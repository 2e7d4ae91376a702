"""Files: what goes into a run and what comes out of it.

* :mod:`~refdem.io.scene` -- scene files (TOML): the one place that validates input;
* :mod:`~refdem.io.h5md` -- trajectories (HDF5, H5MD layout): frames, contacts,
  observables, the restart state (docs/trajectory.md);
* :mod:`~refdem.io.verify` -- checking every frame and checksum of a trajectory;
* :mod:`~refdem.io.lammps`, :mod:`~refdem.io.lammps_export`, :mod:`~refdem.analysis.xyz` --
  other codes' formats (docs/interop.md); :mod:`~refdem.analysis.compare` -- do two
  trajectories of one scene agree;
* :mod:`~refdem.io.progress` -- the progress line of long runs.

Modules here use the engine's data types (:mod:`refdem.engine`), never the analysis.
"""
