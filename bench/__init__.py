"""The benchmarks of refdem: accuracy, stability and speed (``refdem bench``, docs/bench.md).

Installed with refdem (a package beside it, not part of the library). ``refdem bench
accuracy | stability | throughput`` is :mod:`bench.cli`; the scripts ``bench/bench_*.py``
(run from the repository root, bench/README.md) use the same modules:

* :mod:`bench.scenes`: the benchmark scenes and packings (binary pair, gas, jammed packing,
  rough-wall shear cell), cached where they take time to make;
* :mod:`bench.collisions`: binary collisions against the exact spring-dashpot;
* :mod:`bench.timing`: the timing core (CPU time of equal chunks, cProfile breakdown, memory);
* :mod:`bench.accuracy`, :mod:`bench.stability`, :mod:`bench.throughput`: the three benchmarks;
* :mod:`bench.peer`: refdem against the peer code at equal accuracy (its numbers: ``peer.json``);
* :mod:`bench.provenance`: the machine and the git commit of a measurement;
* :mod:`bench.report`: Markdown tables, progress, JSON values, figures, log-log slopes.
"""
