"""How a scenario's problems are worded: one line each, naming the TOML location and the fix.

A location is written as the user sees it in the file: ``[controller] Ts``,
``[[controller.penalty]] number 1 a``, ``[run] x0[1]``, ``[controller] params alpha``,
``'description' at the top level``. :func:`structure_problems` turns every error of the
structural validation (:mod:`.schema`, pydantic) into such a line, most important first:
unknown keys (with the closest known key), then missing keys and tables, then values. What
is missing at or below the key an unknown key is a misspelling of is not reported again:
``[runn]`` gives "unknown key 'runn' ...; did you mean 'run'?" alone, even when an override
has put ``run.duration`` into a new ``[run]`` table.

The leaves of the schema word their own messages and raise them with :func:`problem`.
"""
from __future__ import annotations

import difflib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from pydantic import ValidationError
from pydantic_core import PydanticCustomError

#: The error type of the schema's own messages.
PROBLEM = "scenario"
_PLANT = ("plant",)


def kind(value: Any) -> str:
    """``value`` as a message shows it: its type and a short repr, e.g. ``"float 10.0"``."""
    text = repr(value)
    return f"{type(value).__name__} {text if len(text) <= 60 else text[:57] + '...'}"


def closest(word: Any, choices: Sequence[str]) -> str | None:
    """The choice ``word`` is most likely a misspelling of (same letters in another case first)."""
    if not isinstance(word, str):
        return None
    lowered = {c.lower(): c for c in choices}
    if word.lower() in lowered:
        return lowered[word.lower()]
    close = difflib.get_close_matches(word, list(choices), n=1)
    return close[0] if close else None


def did_you_mean(word: Any, choices: Sequence[str]) -> str:
    """``"; did you mean 'x'?"`` for the closest choice, or ``""``."""
    close = closest(word, choices)
    return f"; did you mean {close!r}?" if close else ""


def problem(message: str, at: str = "") -> PydanticCustomError:
    """A schema leaf's problem: ``message`` follows the location; ``at`` extends it (``"[0]"``, ``" b"``)."""
    return PydanticCustomError(PROBLEM, "{message}", {"message": message, "at": at})


@dataclass(frozen=True)
class Layout:
    """Where the document's tables are, for naming locations and listing keys.

    Attributes
    ----------
    tables : mapping
        Table path (``("transport", "tls")``) -> its kind (``None`` for an untagged table,
        else the value of its ``kind`` key) -> the keys it allows, in order.
    arrays : frozenset of tuple
        Paths of arrays of tables (``[[controller.penalty]]``).
    """

    tables: Mapping[tuple[str, ...], Mapping[str | None, tuple[str, ...]]]
    arrays: frozenset[tuple[str, ...]]


@dataclass(frozen=True)
class _Place:
    label: str  # "[controller]", "[[controller.penalty]] number 1", "the top level"
    table: tuple[str, ...]
    tag: str | None
    rest: tuple[Any, ...]  # keys and indices below the table

    @property
    def where(self) -> str:
        if not self.rest:
            return self.label
        key = str(self.rest[0]) + "".join(f"[{k}]" if isinstance(k, int) else f" {k}" for k in self.rest[1:])
        return f"{self.label} {key}" if self.table else f"{key!r} at the top level"


def _place(loc: Sequence[Any], layout: Layout) -> _Place:
    table: tuple[str, ...] = ()
    label, tag, i = "the top level", None, 0
    while i < len(loc) and isinstance(loc[i], str) and table + (loc[i],) in layout.tables:
        candidate = table + (loc[i],)
        if candidate in layout.arrays:
            if i + 1 >= len(loc) or not isinstance(loc[i + 1], int):
                break  # the array itself, as a key of its table
            table, label, i = candidate, f"[[{'.'.join(candidate)}]] number {loc[i + 1] + 1}", i + 2
        else:  # a table inside an array's entry is named after the entry: "[[...]] number 1 chosen"
            nested = table in layout.arrays
            table, label, i = candidate, f"{label} {loc[i]}" if nested else f"[{'.'.join(candidate)}]", i + 1
        tag = None
        if None not in layout.tables[table] and i < len(loc):
            tag, i = loc[i], i + 1  # pydantic names the kind of a tagged table in the location
    return _Place(label, table, tag, tuple(loc[i:]))


def structure_problems(error: ValidationError, layout: Layout) -> list[str]:
    """Every problem of a structural validation, one line each, most important first."""
    details = error.errors(include_url=False)
    meant = []  # locations that unknown keys are misspellings of
    for e in details:
        if e["type"] == "extra_forbidden":
            place = _place(e["loc"][:-1], layout)
            close = closest(e["loc"][-1], layout.tables.get(place.table, {}).get(place.tag, ()))
            if close:
                meant.append(tuple(e["loc"][:-1]) + (close,))
    ranked = []
    for e in details:
        loc = tuple(e["loc"])
        if e["type"] == "missing" and any(loc[: len(m)] == m for m in meant):
            continue
        ranked.append(_line(e, layout))
    return [line for _, line in sorted(ranked, key=lambda r: r[0])]


def _line(e: Mapping[str, Any], layout: Layout) -> tuple[int, str]:
    kind_of_error, loc, value = e["type"], tuple(e["loc"]), e.get("input")
    if kind_of_error == "extra_forbidden":
        return 0, _unknown_key(loc, layout)
    if kind_of_error == "missing":
        place = _place(loc[:-1], layout)
        key = loc[-1]
        if place.table + (key,) in layout.tables:
            return 1, f"the scenario is missing the [{'.'.join(place.table + (key,))}] table"
        return 1, f"{place.label} is missing the key {key!r}"
    place = _place(loc, layout)
    if kind_of_error in ("model_type", "model_attributes_type", "dict_type") and not place.rest:
        if not loc:
            return 1, f"the scenario must be a table, got {kind(value)}"
        parent = _place(loc[:-1], layout).label
        return 1, f"{place.label} in {parent} must be a table, got {kind(value)}"
    if kind_of_error in ("union_tag_invalid", "union_tag_not_found"):
        return 1, _bad_kind(place, layout, value)
    if kind_of_error == PROBLEM:
        ctx = e.get("ctx") or {}
        return 2, f"{place.where}{ctx.get('at', '')} {ctx.get('message', e['msg'])}"
    return 2, f"{place.where}: {e['msg']}"  # a check of pydantic's own; none is expected


def _unknown_key(loc: tuple[Any, ...], layout: Layout) -> str:
    key = loc[-1]
    place = _place(loc[:-1], layout)
    kinds = layout.tables.get(place.table, {})
    allowed = kinds.get(place.tag, ())
    close = closest(key, allowed)
    other = next((tag for tag, keys in kinds.items() if tag != place.tag and key in keys), None)
    if place.table == _PLANT:  # the wording of the plants library's [plant] tables, kept
        hint = f"; did you mean {close!r}?" if close else ""
        if other and not close:
            hint = f"; {key!r} belongs to a plant of another kind"
        return f"[plant] has unknown key {key!r} for kind {place.tag!r}{hint} (keys: {', '.join(allowed)})"
    if close:
        hint = f"; did you mean {close!r}?"
    elif other:
        hint = f"; {key!r} belongs to kind {other!r}"
    else:
        hint = f"; known keys: {', '.join(allowed)}"
    label = place.label + (f" (kind = {place.tag!r})" if place.tag is not None else "")
    return f"unknown key {key!r} in {label}{hint}"


def _bad_kind(place: _Place, layout: Layout, value: Any) -> str:
    tags = tuple(t for t in layout.tables.get(place.table, {}) if t is not None)
    if not isinstance(value, Mapping) or "kind" not in value:
        return f"{place.label} is missing the key 'kind' (one of {', '.join(map(repr, tags))})"
    given = value["kind"]
    if place.table == _PLANT:
        return f"[plant] kind = {given!r} is not known; use one of {', '.join(map(repr, tags))}"
    return f"{place.label}: kind = {given!r} must be one of {tags}{did_you_mean(given, tags)}"
