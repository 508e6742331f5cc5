"""Any function over many items on the sweep engine: what the benchmarks' loops run on.

``parallel_map(fn, items, workers=2)`` is ``[fn(item) for item in items]`` computed by Ray
tasks (local or on a cluster, as :class:`~cosim.sweep.engine.Engine`), results in the items'
order. ``fn`` and the items are pickled: ``fn`` must be a module-level function importable on
the workers. For scenario runs with rows, logs and resume, use :func:`cosim.sweep.run_sweep`.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from cosim.errors import CosimError

T = TypeVar("T")


def parallel_map(fn: Callable[[Any], T], items: Sequence[Any], *, workers: int | None = None,
                 address: str | None = None, retries: int = 3, batch: int = 1,
                 runtime_env: dict[str, Any] | None = None,
                 on_result: Callable[[int, T], None] | None = None) -> list[T]:
    """``[fn(item) for item in items]``, one Ray task per ``batch`` items.

    Parameters
    ----------
    fn : callable
        Importable on the workers; its exceptions propagate (as Ray wraps them).
    items : sequence
    workers, address, runtime_env
        As for :class:`~cosim.sweep.engine.Engine`.
    retries : int
        Ray's retries of a task whose worker or node died.
    batch : int
        Items per task.
    on_result : callable, optional
        Called with ``(item index, result)`` as each result arrives (in any order).

    Raises
    ------
    CosimError
        Ray gave up on a task (its worker or node died ``retries + 1`` times).
    """
    from cosim.sweep.engine import Engine, Lost

    items = list(items)
    batches = [items[i:i + batch] for i in range(0, len(items), batch)]
    results: list[Any] = [None] * len(items)
    with Engine(workers=workers, address=address, runtime_env=runtime_env) as engine:
        for index, _, values in engine.map_unordered(fn, batches, retries=retries, raise_errors=True):
            for offset, value in enumerate(values):
                if isinstance(value, Lost):
                    raise CosimError(f"item {index * batch + offset} was lost: {value.message}")
                results[index * batch + offset] = value
                if on_result is not None:
                    on_result(index * batch + offset, value)
    return results
