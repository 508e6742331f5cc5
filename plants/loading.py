"""Load a model class named ``"path/to/file.py:Class"`` or ``"package.module:Class"``, and build it.

The one model loader of the project: plants build their Python models with it, and the
scenario builds the controller's model with it. Everything that can go wrong in the user's
code (a missing file or module, a module that fails to import, a misspelt parameter, a
constructor that rejects its parameters) raises :class:`plants.errors.ModelError` naming the
model and the fix.
"""
from __future__ import annotations

import difflib
import hashlib
import importlib
import importlib.util
import inspect
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from plants.errors import ModelError


def load_class(reference: str, base_dir: str | Path | None = None) -> type:
    """The class named by ``reference``.

    Parameters
    ----------
    reference : str
        ``"file.py:Class"`` (a file anywhere; relative to ``base_dir`` or the working
        directory) or ``"package.module:Class"`` (importable).
    base_dir : str or Path, optional
        Directory that relative file paths are taken from (e.g. the scenario's folder).
    """
    module_part, sep, class_name = reference.rpartition(":")
    if not sep or not module_part or not class_name:
        raise ModelError(
            f"model {reference!r} must be 'path/to/file.py:ClassName' or 'package.module:ClassName'"
        )
    if module_part.endswith(".py"):
        module = _import_file(module_part, reference, base_dir)
    else:
        try:
            module = importlib.import_module(module_part)
        except ModuleNotFoundError as exc:
            raise ModelError(
                f"module {module_part!r} cannot be imported ({exc}); for a file write 'path/to/file.py:{class_name}'"
            ) from exc
        except Exception as exc:  # the user's module raised while importing: say so, not where
            raise ModelError(f"importing module {module_part!r} failed: {type(exc).__name__}: {exc}") from exc
    cls = getattr(module, class_name, None)
    if not inspect.isclass(cls):
        found = sorted(n for n, v in vars(module).items() if inspect.isclass(v) and v.__module__ == module.__name__)
        raise ModelError(
            f"{module_part!r} has no class {class_name!r}; classes defined there: {', '.join(found) or 'none'}"
        )
    return cls


def _import_file(file: str, reference: str, base_dir: str | Path | None) -> Any:
    path = Path(file).expanduser()
    if not path.is_absolute() and base_dir is not None:
        path = Path(base_dir) / path
    if not path.is_file():
        raise ModelError(f"model file {path} does not exist (from {reference!r})")
    # a name unique to the file, so two users' models.py never shadow each other
    name = f"cosim_user_model_{hashlib.sha1(str(path.resolve()).encode()).hexdigest()[:12]}"
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ModelError(f"model file {path} cannot be imported as Python")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        del sys.modules[name]
        raise ModelError(f"importing model file {path} failed: {type(exc).__name__}: {exc}") from exc
    return module


def accepted_params(cls: type) -> tuple[str, ...]:
    """Keyword parameters the constructor of ``cls`` accepts."""
    return tuple(p.name for p in _parameters(cls) if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY))


def construct(cls: type, params: Mapping[str, Any] | None = None) -> Any:
    """``cls(**params)``, with a misspelt or rejected parameter reported as a :class:`ModelError`.

    Parameters
    ----------
    cls : type
        The model class (see :func:`load_class`).
    params : mapping, optional
        Keyword arguments of its constructor.
    """
    params = dict(params or {})
    accepted = accepted_params(cls)
    listing = f"it accepts: {', '.join(accepted) or 'none'}"
    takes_kwargs = any(p.kind is p.VAR_KEYWORD for p in _parameters(cls))
    unknown = [k for k in params if k not in accepted]
    if unknown and not takes_kwargs:
        close = difflib.get_close_matches(unknown[0], accepted, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        names = ", ".join(map(repr, unknown))
        raise ModelError(f"{cls.__name__} takes no parameter{'s' if len(unknown) > 1 else ''} {names}{hint} ({listing})")
    try:
        return cls(**params)
    except Exception as exc:  # the user's constructor rejected the params
        arguments = ", ".join(f"{k}={v!r}" for k, v in params.items())
        raise ModelError(f"{cls.__name__}({arguments}) failed: {type(exc).__name__}: {exc} ({listing})") from exc


def instantiate(reference: str, params: Mapping[str, Any] | None = None, base_dir: str | Path | None = None) -> Any:
    """Load the class named by ``reference`` and call it with ``params`` as keywords."""
    return construct(load_class(reference, base_dir), params)


def _parameters(cls: type) -> list[inspect.Parameter]:
    try:
        return list(inspect.signature(cls).parameters.values())
    except (TypeError, ValueError):
        return []
