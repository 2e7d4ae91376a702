"""The command line: ``refdem run`` and its sub-commands (``refdem --help``).

* :mod:`~refdem.cli.main` -- the parser, ``refdem run`` and the shared helpers (outputs,
  signals, summaries);
* :mod:`~refdem.cli.analysis` -- ``fragile``, ``analyze``, ``powerlaw``, ``plot``, ``import``;
* :mod:`~refdem.cli.tools` -- ``export``, ``compare``, ``animate``, ``verify``;
* :mod:`~refdem.cli.scene` -- ``refdem scene shear-cell``;
* :mod:`~refdem.cli.bench` -- ``refdem bench`` (the benchmarks live in the ``bench`` package).
"""
