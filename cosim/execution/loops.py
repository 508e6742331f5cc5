"""Algebraic loops: a cycle of connections through outputs that feed through from inputs."""
from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

from cosim.execution.connection import Connection


def algebraic_loop(feedthrough: Mapping[str, Mapping[str, Sequence[str]]],
                   connections: Iterable[Connection]) -> list[str] | None:
    """The ports of one algebraic loop, in order, or None if there is none.

    Parameters
    ----------
    feedthrough : mapping of str to mapping of str to sequence of str
        Component -> output port -> the input ports that output depends on within the same step
        (direct feedthrough); a component or output not named has none.
    connections : iterable of Connection

    Returns
    -------
    list of str or None
        ``"component.port"`` names around the loop, its first repeated at the end.

    Notes
    -----
    A loop every component of which passes its input straight to its output has no component
    whose output is known before its inputs are, so no Gauss-Seidel sequence resolves it; a
    loop through one component without feedthrough (an integrator) is broken by stepping that
    component first.
    """
    edges: dict[tuple[str, str], list[tuple[str, str]]] = {}
    for c in connections:
        edges.setdefault(c.source, []).append(c.target)
    for component, outputs in feedthrough.items():
        for output, inputs in outputs.items():
            for port in inputs:
                edges.setdefault((component, port), []).append((component, output))
    state: dict[tuple[str, str], int] = {}  # 1 on the current path, 2 done
    for start in sorted(edges):
        if state.get(start):
            continue
        path, stack = [start], [iter(edges.get(start, ()))]
        state[start] = 1
        while stack:
            node = next(stack[-1], None)
            if node is None:
                state[path.pop()] = 2
                stack.pop()
            elif state.get(node) == 1:
                loop = path[path.index(node):] + [node]
                return [f"{c}.{p}" for c, p in loop]
            elif not state.get(node):
                state[node] = 1
                path.append(node)
                stack.append(iter(edges.get(node, ())))
    return None
