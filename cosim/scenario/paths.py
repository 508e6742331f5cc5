"""Which values of a scenario are files, and how a relative one is made absolute.

A file named in a scenario file is found against the file's folder (the scenario can be
run from anywhere); a file named in an override is found against the working directory
(it comes from a command line or a notebook). Both go through :func:`absolute`, with the
folder that applies. The log's ``dir`` and ``path`` are not among them: a run writes its
log relative to where it runs.
"""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from plants.spec import BUILTIN_PREFIX

#: Location in the document -> how its text names a file:
#: "file" a path; "model" ``path/to/file.py:Class`` (or a module, left alone); "fmu" a path
#: or ``builtin:<name>`` (left alone).
FILE_KEYS: Mapping[tuple[str, ...], str] = {
    ("controller", "model"): "model",
    ("plant", "model"): "model",
    ("plant", "path"): "fmu",
    ("transport", "tls", "root_ca"): "file",
    ("transport", "tls", "cert"): "file",
    ("transport", "tls", "key"): "file",
    ("transport", "auth", "password_file"): "file",
    ("transport", "auth", "dictionary_file"): "file",
}


def resolve(text: str, folder: Path) -> Path:
    """``text`` as a path; a relative one (after ``~``) taken from ``folder``."""
    path = Path(text).expanduser()
    return path if path.is_absolute() else (folder / path).resolve()


def absolute(how: str, text: str, folder: Path) -> str:
    """The text of a value of kind ``how`` (see :data:`FILE_KEYS`) with its file made absolute."""
    if how == "model":
        target, sep, cls = text.rpartition(":")
        return f"{resolve(target, folder)}:{cls}" if sep and target.endswith(".py") else text
    if how == "fmu" and text.startswith(BUILTIN_PREFIX):
        return text
    return str(resolve(text, folder))


def absolute_within(location: tuple[str, ...], value: Any, folder: Path) -> Any:
    """``value`` placed at ``location``, with every file in it (a table's too) made absolute.

    Values of the wrong type are left as they are: the schema reports them.
    """
    if isinstance(value, dict):
        return {k: absolute_within(location + (k,), v, folder) for k, v in value.items()}
    how = FILE_KEYS.get(location)
    if how is not None and isinstance(value, str) and value:
        return absolute(how, value, folder)
    return value
