"""The controller library's exception tree, rooted in :class:`ControllerError`.

Misuse and bad input raise; numerical non-convergence is a status of the result, never an
exception. Each error mixes in the builtin it specialises, so ``except ValueError`` still
works. Nothing here knows the service above: ``cosim`` catches these at its boundary.
"""
from __future__ import annotations


class ControllerError(Exception):
    """Root of every error the controller library raises on purpose."""


class ProblemError(ControllerError, ValueError):
    """A problem, a penalty or a solver option is malformed; the message names it and the fix."""


class ModelError(ProblemError):
    """A model cannot be evaluated on symbols or has the wrong shapes."""


class StateError(ControllerError, ValueError):
    """A measured state handed to a controller has the wrong shape or is not finite."""


class BuildError(ControllerError, RuntimeError):
    """The generated C code of a solver failed to compile; the message carries the compiler's output."""
