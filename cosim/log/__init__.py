"""The MCAP log of a run and everything that reads it.

- :mod:`.rows`: row k (``Sample``) and the one result shape of a run (``RunLog``), one assembler;
- :mod:`.writer`: :class:`~.writer.LogWriter` (the recorder's) and ``write_closed_loop`` (in process);
- :mod:`.reader`: ``read_log`` into a ``RunLog``, one pass over the file; :mod:`.regions`: forbidden regions to draw;
- :mod:`.recover`, :mod:`.inspect`, :mod:`.margins`, :mod:`.plot` (the paper's figures): what the
  ``cosim recover | inspect | plot`` verbs call (replay in Rerun is :mod:`cosim.view.replay`).
"""
