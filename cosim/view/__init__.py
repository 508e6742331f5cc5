"""The Rerun views of a run: one layout and one way of sending samples, for replay and live.

``blueprint`` is the layout (shared by ``cosim replay`` and the live view), ``series``
turns rows of a run into Rerun columns (``send_columns``), ``sinks`` opens where they go
(a spawned viewer, a loopback web viewer, an ``.rrd`` file), ``replay`` sends whole logs
(``cosim replay``), ``live`` is the viewer node that follows a run on the bus (``cosim view``,
``cosim run --view``).
"""
