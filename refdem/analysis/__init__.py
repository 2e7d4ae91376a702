"""The contact-network analysis of recorded trajectories (docs/analysis.md).

* :mod:`~refdem.analysis.network` -- the contact graph of a frame;
* :mod:`~refdem.analysis.cascade` -- fragile clusters (the isostatic cascade) and the
  cascades of broken contacts;
* :mod:`~refdem.analysis.powerlaw` -- the discrete power-law fit of cluster sizes;
* :mod:`~refdem.analysis.stickslip` -- stick regimes and slip events of a time series;
* :mod:`~refdem.analysis.frames` -- all of it, frame by frame, for a whole trajectory;
* :mod:`~refdem.analysis.compare` -- do two trajectories of one scene agree;
* :mod:`~refdem.analysis.xyz` -- frames with their per-particle fields for OVITO;
* :mod:`~refdem.analysis.plot`, :mod:`~refdem.analysis.animate` -- figures and videos
  (matplotlib, optional).

Modules here read trajectories through :mod:`refdem.io`; they never run a simulation.
"""
