"""The project's exception tree, rooted in :class:`CosimError`.

Misuse and bad input raise; numerical non-convergence is reported as a status.
Each error mixes in the builtin it specialises, so ``except ValueError`` still works.
This module imports nothing of the project, so ``plants`` and ``controller`` use it too.
"""
from __future__ import annotations


class CosimError(Exception):
    """Root of every error this project raises on purpose."""


class ConfigError(CosimError, ValueError):
    """A scenario, problem or option is malformed; the message names the key and the fix."""


class ModelError(CosimError, ValueError):
    """A model cannot be loaded or differentiated (bad module path, wrong shapes, ...)."""


class BuildError(CosimError, RuntimeError):
    """Generated C code (solver or FMU) failed to compile; the message carries gcc's output."""


class PlantError(CosimError, RuntimeError):
    """The plant cannot go on (integration failure, non-finite state, FMU trouble)."""


class FMUError(PlantError):
    """An FMU is missing, malformed, or does not fit the scenario's mapping."""


class FMICallError(FMUError):
    """An FMI function returned an error status.

    Parameters
    ----------
    function : str
        Name of the FMI call, e.g. ``"fmi2DoStep"``.
    status : str
        The status it returned, e.g. ``"fmi2Error"``.
    """

    def __init__(self, function: str, status: str, detail: str = "") -> None:
        self.function = function
        self.status = status
        message = f"FMU call {function} returned {status}"
        super().__init__(f"{message}: {detail}" if detail else message)


class MessageError(CosimError, ValueError):
    """A wire message cannot be decoded or does not belong to this run."""


class TransportError(CosimError, RuntimeError):
    """A zenoh session, a peer or a wait on the wire failed."""


class PeerLostError(TransportError):
    """A node of the run vanished (liveliness lost) or stopped answering."""


class LogError(CosimError, ValueError):
    """An MCAP log is not ours, not an MCAP file, or damaged."""


class TruncatedLogError(LogError):
    """An MCAP log ends before its footer (its writer was killed); `cosim recover` salvages it."""
