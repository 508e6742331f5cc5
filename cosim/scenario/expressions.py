"""Safe arithmetic expressions from scenario strings, evaluated on floats, arrays and CasADi.

A scenario writes constraints and references as text, e.g.
``"5 - sqrt((x1 - 100)^2 + (x2 - 51.5)^2)"`` or ``"10*cos(t) + 100"``. The text is parsed
with :mod:`ast`, every node is checked against a whitelist (numbers, names, ``+ - * / **``,
unary ``-``/``+``, calls of the functions in :data:`FUNCTIONS`), and the checked tree is
compiled once. No attribute, subscript, lambda, comparison or import can get through, so
evaluating the compiled code cannot reach anything but the functions below.

The same compiled expression evaluates on Python floats, numpy arrays (element-wise) and
CasADi symbols (``SX``/``MX``/``DM``): the controller differentiates it.
"""
from __future__ import annotations

import ast
import difflib
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import reduce
from typing import Any

import numpy as np

from cosim.errors import ConfigError

#: name -> (number of arguments (None: one or more), numpy implementation, CasADi function name)
_FUNCTION_TABLE: dict[str, tuple[int | None, Callable[..., Any], str]] = {
    "sin": (1, np.sin, "sin"),
    "cos": (1, np.cos, "cos"),
    "tan": (1, np.tan, "tan"),
    "exp": (1, np.exp, "exp"),
    "log": (1, np.log, "log"),
    "sqrt": (1, np.sqrt, "sqrt"),
    "tanh": (1, np.tanh, "tanh"),
    "abs": (1, np.abs, "fabs"),
    "atan2": (2, np.arctan2, "atan2"),
    "hypot": (2, np.hypot, "hypot"),
    "min": (None, np.minimum, "fmin"),
    "max": (None, np.maximum, "fmax"),
}

#: Functions an expression may call.
FUNCTIONS: tuple[str, ...] = tuple(_FUNCTION_TABLE)
#: Named constants an expression may use.
CONSTANTS: Mapping[str, float] = {"pi": math.pi, "e": math.e}
#: Texts longer than this are refused before parsing (a guard, not a language limit).
MAX_LENGTH = 10_000

_BINARY = (ast.Add, ast.Sub, ast.Mult, ast.Div, ast.Pow)
_UNARY = (ast.USub, ast.UAdd)
#: Plain words for constructs users are likely to try, for the error message.
_FORBIDDEN_WORDS = {
    ast.Attribute: "attribute access",
    ast.Subscript: "indexing",
    ast.Lambda: "lambda",
    ast.Compare: "comparison",
    ast.BoolOp: "'and'/'or'",
    ast.IfExp: "'if ... else'",
    ast.Call: "keyword or starred arguments",
    ast.List: "a list",
    ast.Tuple: "a tuple",
    ast.Dict: "a dict",
    ast.Set: "a set",
    ast.ListComp: "a comprehension",
    ast.GeneratorExp: "a generator",
    ast.NamedExpr: "':='",
    ast.JoinedStr: "an f-string",
    ast.Starred: "'*' unpacking",
    ast.Await: "'await'",
    ast.Yield: "'yield'",
    ast.FloorDiv: "'//'",
    ast.Mod: "'%'",
    ast.MatMult: "'@'",
    ast.LShift: "'<<'",
    ast.RShift: "'>>'",
    ast.BitOr: "'|'",
    ast.BitAnd: "'&'",
    ast.Invert: "'~'",
    ast.Not: "'not'",
}


def _is_casadi(value: Any) -> bool:
    # Checked by module name so that numeric users never import casadi.
    return type(value).__module__.startswith("casadi")


def _call(name: str, *args: Any) -> Any:
    """Apply a whitelisted function, in CasADi when any argument is a CasADi value."""
    _, numeric, casadi_name = _FUNCTION_TABLE[name]
    if any(_is_casadi(a) for a in args):
        # numpy ufuncs on casadi values work but warn (casadi 3.7) and np.maximum is not
        # defined for every casadi type: call casadi's own functions instead.
        import casadi

        function = getattr(casadi, casadi_name)
    else:
        function = numeric
    if len(args) > 2 or (len(args) == 2 and _FUNCTION_TABLE[name][0] is None):
        return reduce(function, args)
    return function(*args)


def _namespace() -> dict[str, Any]:
    names: dict[str, Any] = {"__builtins__": {}}
    for fname in FUNCTIONS:
        names[f"_f_{fname}"] = (lambda n: lambda *a: _call(n, *a))(fname)
    return names


_FUNCTIONS_NAMESPACE = _namespace()


@dataclass(frozen=True)
class Expression:
    """A checked arithmetic expression, callable on floats, numpy arrays or CasADi symbols.

    Built by :func:`compile_expression`. Picklable: it is rebuilt from its text.

    Parameters
    ----------
    text : str
        The expression as written (``^`` means power).
    variables : tuple of (str, int)
        Each usable name and the index of the positional argument it stands for.
    context : str
        Where the text came from, used in error messages (e.g. ``"[controller] x_ref[0]"``).
    """

    text: str
    variables: tuple[tuple[str, int], ...]
    context: str = "expression"
    _code: Any = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_code", _check_and_compile(self.text, dict(self.variables), self.context))

    @property
    def n_args(self) -> int:
        """Number of positional arguments the expression takes."""
        return 1 + max((i for _, i in self.variables), default=-1)

    @property
    def names_used(self) -> frozenset[str]:
        """The variable names the text refers to."""
        return self._code[1]

    def __call__(self, *args: Any) -> Any:
        """Evaluate on ``n_args`` arguments (floats, arrays broadcasting together, or CasADi)."""
        if len(args) != self.n_args:
            raise TypeError(f"{self.context}: expected {self.n_args} arguments, got {len(args)}")
        local = {f"_v{i}": a for i, a in enumerate(args)}
        value = eval(self._code[0], _FUNCTIONS_NAMESPACE, local)  # noqa: S307 - whitelisted tree
        arrays = [np.shape(a) for a in args if isinstance(a, np.ndarray) and a.ndim > 0]
        if arrays and not isinstance(value, np.ndarray) and not _is_casadi(value):
            # A constant or t-free expression still gives one value per sample.
            value = np.full(np.broadcast_shapes(*arrays), float(value))
        return value

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.text, self.variables, self.context))


def compile_expression(
    text: str, variables: Sequence[str] | Mapping[str, int], *, context: str = "expression"
) -> Expression:
    """Parse, check and compile ``text`` into a callable.

    Parameters
    ----------
    text : str
        Arithmetic on numbers, the names in ``variables``, ``pi``, ``e`` and the
        functions in :data:`FUNCTIONS`; ``^`` and ``**`` are both power.
    variables : sequence of str or mapping of str to int
        A sequence names the positional arguments in order; a mapping gives each name
        the index of the argument it stands for (several names may share one, as
        ``prey`` and ``x1`` do).
    context : str
        Prefix of error messages, naming where the text came from.

    Returns
    -------
    Expression
        ``expr(*args)`` evaluates it; on numpy arrays element-wise, on CasADi symbols
        it builds the symbolic expression (so it can be differentiated).

    Raises
    ------
    ConfigError
        Bad syntax, a forbidden construct, an unknown name (with close matches) or a
        function called with the wrong number of arguments; the message quotes the
        text and gives the column.
    """
    if not isinstance(text, str):
        raise ConfigError(f"{context}: an expression must be a string, got {type(text).__name__} {text!r}")
    mapping = dict(variables) if isinstance(variables, Mapping) else {n: i for i, n in enumerate(variables)}
    return Expression(text, tuple(mapping.items()), context)


def state_variables(state_names: Sequence[str]) -> dict[str, int]:
    """The names a state expression may use: each state name and ``x1 ... xn`` (1-based).

    Raises
    ------
    ConfigError
        A state name collides with a function, a constant, ``t`` or another state's
        ``x<i>`` alias.
    """
    names: dict[str, int] = {}
    for i, name in enumerate(state_names):
        if name in _FUNCTION_TABLE or name in CONSTANTS or name == "t":
            raise ConfigError(f"state name {name!r} collides with a function or constant of expressions; rename it")
        if name.isidentifier():
            names[name] = i
    for i in range(len(state_names)):
        alias = f"x{i + 1}"
        if names.get(alias, i) != i:
            raise ConfigError(f"state name {alias!r} is not state number {i + 1}; rename it to avoid ambiguity")
        names[alias] = i
    return names


@dataclass(frozen=True)
class StateExpression:
    """A scalar function of the state ``c(x)``, e.g. a constraint ``C(x)``.

    ``x`` is anything indexable by state number: a float array (nx,), an array
    (nx, K) evaluating K states at once, or a CasADi column (nx, 1).
    """

    expression: Expression

    @property
    def text(self) -> str:
        """The expression as written."""
        return self.expression.text

    def __call__(self, x: Any) -> Any:
        return self.expression(*(x[i] for i in range(self.expression.n_args)))


@dataclass(frozen=True)
class TimeVector:
    """A vector function of time ``r(t)``, e.g. a reference ``x_ref(t)``.

    Returns a list of ``len(expressions)`` values (floats, arrays like ``t``, or CasADi).
    """

    expressions: tuple[Expression, ...]

    @property
    def texts(self) -> tuple[str, ...]:
        """The expressions as written."""
        return tuple(e.text for e in self.expressions)

    def __call__(self, t: Any) -> list[Any]:
        return [e(t) for e in self.expressions]


def state_expression(text: str, state_names: Sequence[str], *, context: str = "expression") -> StateExpression:
    """Compile a scalar expression of the state, by name or as ``x1 ... xn``."""
    # The mapping holds every x<i> alias, so the expression always takes all nx states.
    expr = compile_expression(text, state_variables(state_names), context=context)
    return StateExpression(expr)


def time_vector(texts: Sequence[str], *, context: str = "expression") -> TimeVector:
    """Compile one expression of ``t`` [s] per component."""
    return TimeVector(tuple(compile_expression(s, ("t",), context=f"{context}[{i}]") for i, s in enumerate(texts)))


# --- checking ----------------------------------------------------------------------------


def _check_and_compile(text: str, variables: Mapping[str, int], context: str) -> tuple[Any, frozenset[str]]:
    if len(text) > MAX_LENGTH:
        raise ConfigError(f"{context}: expression is {len(text)} characters long; the limit is {MAX_LENGTH}")
    # '^' binds looser than '+' in Python, so it is rewritten to '**' before parsing,
    # not after; no string literal can exist, so every '^' is an operator. Line breaks
    # (TOML multi-line strings) are plain spaces here.
    rewritten = "".join("**" if ch == "^" else " " if ch in "\r\n\t\f\v" else ch for ch in text)
    origin = [i for i, ch in enumerate(text) for _ in range(2 if ch == "^" else 1)]
    source = rewritten.lstrip()
    lead = len(rewritten) - len(source)

    def where(col: int | None) -> str:
        if col is None:
            return ""
        # ast columns count UTF-8 bytes; report characters of the text as written.
        offset = lead + len(source.encode("utf-8")[:col].decode("utf-8", errors="ignore"))
        return f" at column {origin[offset] + 1 if offset < len(origin) else len(text) + 1}"

    if not source.strip():
        raise ConfigError(f"{context}: the expression is empty; write e.g. '10*cos(t) + 100'")
    try:
        tree = ast.parse(source, mode="eval")
    except SyntaxError as exc:
        detail = (exc.msg or "invalid syntax").split(" (")[0]
        col = exc.offset - 1 if exc.offset and exc.lineno == 1 else None
        raise ConfigError(f"{context}: bad syntax in {_quote(text)}{where(col)}: {detail}") from None
    except (RecursionError, MemoryError) as exc:
        raise ConfigError(f"{context}: expression {_quote(text)} is nested too deeply ({type(exc).__name__})") from None
    except ValueError as exc:  # e.g. a NUL character
        raise ConfigError(f"{context}: cannot parse {_quote(text)}: {exc}") from None
    used: set[str] = set()
    try:
        body = _Checker(text, variables, context, where, used).visit(tree.body)
        expression = ast.fix_missing_locations(ast.Expression(body=body))
        code = compile(expression, f"<{context}>", "eval")
    except (RecursionError, MemoryError) as exc:
        raise ConfigError(f"{context}: expression {_quote(text)} is nested too deeply ({type(exc).__name__})") from None
    return code, frozenset(used)


def _quote(text: str, limit: int = 80) -> str:
    return repr(text if len(text) <= limit else text[: limit - 3] + "...")


class _Checker(ast.NodeTransformer):
    """Reject every node outside the whitelist; rename variables and functions."""

    def __init__(self, text, variables, context, where, used) -> None:
        self.text, self.variables, self.context, self.where, self.used = text, variables, context, where, used

    def fail(self, node: ast.AST, message: str, hint: str = "") -> ConfigError:
        pos = self.where(getattr(node, "col_offset", None))
        return ConfigError(f"{self.context}: {message} in {_quote(self.text)}{pos}{hint}")

    def generic_visit(self, node: ast.AST) -> ast.AST:
        word = _FORBIDDEN_WORDS.get(type(node), type(node).__name__)
        if isinstance(node, ast.Attribute):
            # Point at the dot, not at the start of what precedes it.
            node = ast.Name("", ast.Load(), col_offset=node.value.end_col_offset)
        allowed = f"numbers, names, + - * / ^ and calls of {', '.join(FUNCTIONS)}"
        raise self.fail(node, f"{word} is not allowed", f" (allowed: {allowed})")

    def visit_Constant(self, node: ast.Constant) -> ast.AST:
        if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
            raise self.fail(node, f"{node.value!r} is not a number")
        # Floats, not ints: '9**9**9' on ints would compute for ever; on floats it overflows.
        return ast.copy_location(ast.Constant(float(node.value)), node)

    def visit_BinOp(self, node: ast.BinOp) -> ast.AST:
        if not isinstance(node.op, _BINARY):
            return self._op(node, node.op)
        return ast.copy_location(ast.BinOp(self.visit(node.left), node.op, self.visit(node.right)), node)

    def _op(self, node: ast.AST, op: ast.AST) -> ast.AST:
        word = _FORBIDDEN_WORDS.get(type(op), type(op).__name__)
        raise self.fail(node, f"operator {word} is not allowed", " (use + - * / ^)")

    def visit_UnaryOp(self, node: ast.UnaryOp) -> ast.AST:
        if not isinstance(node.op, _UNARY):
            return self._op(node, node.op)
        return ast.copy_location(ast.UnaryOp(node.op, self.visit(node.operand)), node)

    def visit_Name(self, node: ast.Name) -> ast.AST:
        name = node.id
        if name in self.variables:
            self.used.add(name)
            return ast.copy_location(ast.Name(f"_v{self.variables[name]}", ast.Load()), node)
        if name in CONSTANTS:
            return ast.copy_location(ast.Constant(CONSTANTS[name]), node)
        if name in _FUNCTION_TABLE:
            raise self.fail(node, f"{name!r} is a function; call it as {name}(...)")
        known = [n for n in self.variables if not n.startswith("_")]
        close = difflib.get_close_matches(name, known + list(CONSTANTS) + list(FUNCTIONS), n=3, cutoff=0.5)
        hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
        listing = ", ".join(known + list(CONSTANTS))
        raise self.fail(node, f"unknown name {name!r}", f"{hint} (known names: {listing})")

    def visit_Call(self, node: ast.Call) -> ast.AST:
        if not isinstance(node.func, ast.Name):
            raise self.fail(node, "only named functions can be called", f" ({', '.join(FUNCTIONS)})")
        name = node.func.id
        if name not in _FUNCTION_TABLE:
            close = difflib.get_close_matches(name, FUNCTIONS, n=3)
            hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
            raise self.fail(node, f"unknown function {name!r}", f"{hint} (functions: {', '.join(FUNCTIONS)})")
        if node.keywords or any(isinstance(a, ast.Starred) for a in node.args):
            return self.generic_visit(node)
        arity = _FUNCTION_TABLE[name][0]
        if (arity is None and not node.args) or (arity is not None and len(node.args) != arity):
            wanted = "one or more arguments" if arity is None else f"{arity} argument{'s' * (arity > 1)}"
            raise self.fail(node, f"{name}() takes {wanted}, got {len(node.args)}")
        args = [self.visit(a) for a in node.args]
        call = ast.Call(ast.Name(f"_f_{name}", ast.Load()), args, [])
        return ast.copy_location(call, node)
