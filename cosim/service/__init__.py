"""The running service: the zenoh transport, the three node processes and ``cosim run``.

- :mod:`.transport`: zenoh sessions with safe defaults, liveliness and the start barrier
  (the only package that imports zenoh: configuration, barrier, session);
- :mod:`.nodes`: the plant, controller and recorder processes, each an importable ``run(config)``;
- :mod:`.launch`: ``cosim run``, which starts the three as processes and sums the run up;
  :mod:`.spawn` starts a node (forked or a new interpreter), :mod:`.reports` carries its
  result and progress back.
"""
