"""Co-simulation service for PMP-based continuous-time NMPC.

The orchestration layer: scenarios, wire messages, zenoh transport, nodes, the MCAP
log, replay to Rerun and the ``cosim`` command line. ``cosim.errors`` is the one
module that ``plants`` and ``controller`` import from here.
"""
