"""Studies: grids of shear cells, run, analysed and tabulated (``refdem study``; docs/study.md).

* :mod:`~refdem.study.grid` -- the grid file, the cells, the resumable runs;
* :mod:`~refdem.study.metrics` -- what is measured in each cell and across cells.
"""
