"""The running service: the zenoh transport, the three node processes and ``cosim run``.

- :mod:`.transport`: zenoh sessions with safe defaults, liveliness and the start barrier
  (the only module that imports zenoh);
- :mod:`.nodes`: the plant, controller and recorder processes, each an importable ``run(config)``;
- :mod:`.launch`: ``cosim run``, which starts the three as processes and sums the run up.
"""
