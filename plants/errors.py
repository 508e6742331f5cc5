"""The plants library's exception tree, rooted in :class:`PlantError`.

Misuse and bad input raise at load (a spec, a model class, an FMU that does not fit);
a plant that cannot go on while stepping raises :class:`SimulationError` or
:class:`FMICallError`. Each error mixes in the builtin it specialises. Nothing here knows
the service above: ``cosim`` catches these at its boundary.
"""
from __future__ import annotations


class PlantError(Exception):
    """Root of every error the plants library raises on purpose."""


class PlantConfigError(PlantError, ValueError):
    """A plant spec or option is malformed; the message names the key and the fix."""


class ModelError(PlantConfigError):
    """A model class cannot be found, imported or instantiated, or lacks what a plant needs."""


class BuildError(PlantError, RuntimeError):
    """A built-in FMU failed to compile; the message carries the compiler's output."""


class SimulationError(PlantError, RuntimeError):
    """The plant cannot go on: the integrator failed or the state became non-finite."""


class FMUError(PlantError, ValueError):
    """An FMU is missing, malformed, or does not fit the scenario's mapping."""


class FMICallError(FMUError, RuntimeError):
    """An FMI function returned an error status.

    Parameters
    ----------
    function : str
        Name of the FMI call, e.g. ``"fmi2DoStep"``.
    status : str
        The status it returned, e.g. ``"fmi2Error"``.
    detail : str
        The FMU's own log messages, if any.
    """

    def __init__(self, function: str, status: str, detail: str = "") -> None:
        self.function = function
        self.status = status
        message = f"FMU call {function} returned {status}"
        super().__init__(f"{message}: {detail}" if detail else message)
