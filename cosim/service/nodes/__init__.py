"""The run's processes: plant, controller and recorder, each an importable ``run(config)``.

Each node's ``run`` is its loop inside the one node life of :func:`.common.node_life` (session,
publishers, settle, start barrier, loop, end-of-run, linger, result); :func:`.entry.node_process`
makes a process one of them, the same way for ``cosim <verb>`` and for a node forked by ``cosim run``.

The lockstep protocol, in the order of :func:`cosim.inprocess.closed_loop`:

1. every node declares its subscribers and publishers, then its liveliness token, and waits
   at the start barrier until its peers are up;
2. the plant publishes ``PlantState`` k (``t_k = k Ts``, ``x_k``);
3. the controller answers ``Control`` k (``u_k``, solve statistics), then the
   ``HorizonSolution`` k for the log;
4. the plant holds ``u_k`` over ``Ts`` and publishes ``PlantState`` k+1; after the last
   sample K (``K = round(duration / Ts)``; states 0..K, controls 0..K-1) it publishes
   ``EndOfRun``; the recorder finishes the MCAP file and leaves, then the others leave.

A message of another run or with an unexpected k is rejected and counted, never applied.
A node that vanishes ends the others' waits with a message naming it; every wait has a
timeout (``[transport] timeout_s``).
"""
