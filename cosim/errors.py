"""The service's exception tree, rooted in :class:`CosimError`.

Misuse and bad input raise; numerical non-convergence is reported as a status. Each error
mixes in the builtin it specialises, so ``except ValueError`` still works. The libraries
below have their own roots (:class:`controller.errors.ControllerError`,
:class:`plants.errors.PlantError`); :data:`LIBRARY_ERRORS` lists all three for the places
that turn any of them into a plain message.
"""
from __future__ import annotations

from controller.errors import ControllerError
from plants.errors import PlantError


class CosimError(Exception):
    """Root of every error the service raises on purpose."""


class ConfigError(CosimError, ValueError):
    """A scenario or a command-line value is malformed; the message names the key and the fix."""


class MessageError(CosimError, ValueError):
    """A wire message cannot be decoded or does not belong to this run."""


class TransportError(CosimError, RuntimeError):
    """A zenoh session, a peer or a wait on the wire failed."""


class PeerLostError(TransportError):
    """A node of the run vanished (liveliness lost) or stopped answering."""


class WaitTimeout(TransportError):
    """A wait on the wire (start barrier, a sample, a control) gave up after its timeout."""


class EngineError(CosimError, RuntimeError):
    """Ray could not be started, or the cluster an address names could not be joined."""


class LogError(CosimError, ValueError):
    """An MCAP log is not ours, not an MCAP file, or damaged."""


class TruncatedLogError(LogError):
    """An MCAP log ends before its footer (its writer was killed); `cosim recover` salvages it."""


#: The roots of the service and of both libraries: what the command line reports as one line.
LIBRARY_ERRORS: tuple[type[Exception], ...] = (CosimError, ControllerError, PlantError)
