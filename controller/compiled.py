"""Generated C for the derived PMP equations, compiled with the fixed driver and loaded.

The CasADi functions of :class:`~controller.derivation.PMPEquations` are generated as C,
compiled by the machine's ``gcc`` together with ``csrc/pmp_driver.c`` into one shared
library, cached by a hash of everything that goes into it, and called through ctypes
once per sample on one preallocated float64 buffer (inputs, outputs, warm starts and
scratch all live in it; its address is looked up once). The codes in that buffer
(statuses, modes, candidates, columns of the candidate report) are positions in the
tables below: the generated header turns each into a C enum and Python decodes with the
same table, so no code number is written by hand in either language.
"""
from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import NamedTuple

import casadi as ca
import numpy as np

from controller.derivation import PMPEquations
from controller.errors import BuildError
from controller.options import MODES
from controller.result import STATUSES

#: Scalar slots at the start of the buffer (index -> meaning), shared with the C driver.
SCALARS = (
    "B_T", "B_TS", "B_SUBSTEPS", "B_EVAL_SUBSTEPS", "B_TOL", "B_MAX_ITER", "B_MAX_HALV",
    "B_TIME_BUDGET", "B_MODE", "B_HOM_STEPS", "B_RESET",
    "B_STATUS", "B_ITER", "B_RESIDUAL", "B_COST", "B_CANDIDATE", "B_FALLBACK", "B_SOLVE_NS",
    "B_WARM_VALID", "B_HOM_VALID", "B_NEAR", "B_ALT_VALID", "B_PRED_MARGIN",
    "B_WORK_BUDGET", "B_NS_PER_WORK", "B_WORK", "B_PRED_FINE", "B_CHECK_MARGIN",
)

# The codes the buffer carries, each a position in one table here; the header turns every
# table into a C enum, so C and Python cannot drift apart.
#: Status codes (B_STATUS): positions in :data:`controller.result.STATUSES`.
STATUS_CODES: tuple[str, ...] = tuple(STATUSES)
#: Solver mode codes (B_MODE): positions in :data:`controller.options.MODES`.
MODE_CODES: tuple[str, ...] = MODES
#: The starts the driver tries each sample, in the order it reports them.
CANDIDATES = ("warm", "alternative", "homotopy", "cold")
#: Candidate code (B_CANDIDATE) when no candidate was usable: the shifted previous solution is held.
HOLD = "hold"
#: Candidate codes (B_CANDIDATE): the candidates, then :data:`HOLD`.
CANDIDATE_CODES: tuple[str, ...] = (*CANDIDATES, HOLD)


class CandidateReport(NamedTuple):
    """What the last solve did with one candidate: a row of the report at B_CAND_REPORT.

    A named tuple, not a dataclass: the report is read on the controller's critical path
    when roots compete (four frozen dataclasses cost 10 us there).

    The fields, in this order, are the row's columns (:data:`REPORT_FIELDS`).

    Attributes
    ----------
    tried : bool
        The candidate was run this sample.
    usable : bool
        It ended on a root of the problem as posed (converged, or out of budget close to
        one) that another candidate had not already found.
    status : str
        How its last Newton solve ended (a key of :data:`controller.result.STATUSES`);
        ``"converged"`` when not tried.
    cost : float
        Augmented cost of its solution (on the fine grid when roots competed).
    margin : float
        Constraint margin of its predicted path; ``>= 0`` is feasible.
    iterations : int
        Newton iterations it spent.
    partial : bool
        The budget stopped its continuation short of the problem as posed: its root solves a
        milder penalty level (usable only if its path keeps out on the fine grid).
    fine : bool
        ``cost`` and ``margin`` are on the fine grid (``eval_substeps``), not the solver's.
    """

    tried: bool
    usable: bool
    status: str
    cost: float
    margin: float
    iterations: int
    partial: bool
    fine: bool

    @classmethod
    def decode(cls, row: list[float]) -> "CandidateReport":
        """The report of the row ``row`` (len(REPORT_FIELDS) floats) as the driver wrote it."""
        tried, usable, status, cost, margin, iterations, partial, fine = row
        return cls(tried != 0.0, usable != 0.0, STATUS_CODES[int(status)], cost, margin, int(iterations),
                   partial != 0.0, fine != 0.0)


#: Columns of the candidate report, one row per candidate of :data:`CANDIDATES`.
REPORT_FIELDS: tuple[str, ...] = CandidateReport._fields

CFLAGS = ("-O3", "-march=native", "-fPIC", "-shared", "-std=c99")  # never -ffast-math
_DRIVER = "pmp_driver.c"


@dataclass(frozen=True)
class Layout:
    """Offsets (in float64 slots) of every field of the shared buffer."""

    nx: int
    nu: int
    nc: int
    steps: int
    offsets: dict[str, int]
    size: int

    @classmethod
    def of(cls, nx: int, nu: int, nc: int, steps: int) -> "Layout":
        offsets = {name: i for i, name in enumerate(SCALARS)}
        offsets["B_CAND_REPORT"] = len(SCALARS)
        position = len(SCALARS) + len(CANDIDATES) * len(REPORT_FIELDS)
        nodes, nz = steps + 1, 2 * nx
        arrays = [
            ("O_XK", nx), ("O_U0", nu), ("O_XREF", nx), ("O_CK", max(nc, 1)),
            ("O_S", nodes * nz), ("O_U", nodes * nu), ("O_UPREV", nodes * nu),
            ("O_SWARM", nodes * nz), ("O_SALT", nodes * nz), ("O_SHOM", nodes * nz),
            ("O_SHOMTRY", nodes * nz), ("O_SCAND", len(CANDIDATES) * nodes * nz), ("O_STRIAL", nodes * nz), ("O_DS", nodes * nz),
            ("O_AB", nodes * nz * (nx + 1)),
        ]
        for name, length in arrays:
            offsets[name] = position
            position += length
        return cls(nx, nu, nc, steps, offsets, position)


#: Work units a call costs beyond the instructions of its generated code: the call and the
#: driver's arithmetic around it (see :func:`work_weights`).
CALL_OVERHEAD = 20
#: Prefix of the generated functions' names (controller.derivation).
_PREFIX = "pmpm_"


def work_weights(equations: PMPEquations) -> dict[str, int]:
    """Work units of each model call and of the condensed Newton step, for the budget.

    A model call weighs the instructions of its generated code (CasADi's
    ``n_instructions``) plus :data:`CALL_OVERHEAD` and the RK4 arithmetic the driver does
    per call (``2 nz`` for the field, ``2 nz (nx + 1)`` for its derivative); the condensed
    Newton step weighs its multiply-adds, ``nx nz nx + nx^3 + (N + 1) nz nx``. A sample's
    work, their sum over its calls, is a deterministic number: the budget of a lockstep run.
    """
    nx, nz = equations.nx, 2 * equations.nx
    driver = {"field_lc": 2 * nz, "field_jv": 2 * nz * (nx + 1)}
    weights = {}
    for function in equations.generated():
        name = function.name().removeprefix(_PREFIX)
        weights[f"W_{name.upper()}"] = function.n_instructions() + CALL_OVERHEAD + driver.get(name, 0)
    return weights


def _theta_matters(equations: PMPEquations) -> bool:
    """Whether the homotopy parameter theta enters the field (only a Gaussian penalty makes it)."""
    field = equations.field_lc
    t, z, par = ca.SX.sym("t"), ca.SX.sym("z", 2 * equations.nx), ca.SX.sym("par", 2)
    return any(ca.depends_on(out, par[0]) for out in field(t, z, par))


def _header(equations: PMPEquations, layout: Layout) -> str:
    functions = equations.generated()
    sizes = {
        "PMP_SZ_ARG": max(f.sz_arg() for f in functions),
        "PMP_SZ_RES": max(f.sz_res() for f in functions),
        "PMP_SZ_IW": max(f.sz_iw() for f in functions),
        "PMP_SZ_W": max(f.sz_w() for f in functions),
    }
    lines = ["/* Generated by controller.compiled: sizes, codes and buffer layout. */", "#pragma once"]
    dims = {"NX": layout.nx, "NU": layout.nu, "NC": layout.nc, "NSTEPS": layout.steps}
    nx, nz = layout.nx, 2 * layout.nx
    work = {**work_weights(equations),
            "W_NEWTON_STEP": nx * nz * nx + nx**3 + (layout.steps + 1) * nz * nx,
            "THETA_MATTERS": int(_theta_matters(equations))}
    lines += [f"#define {k} {v}" for k, v in {**dims, **sizes, **layout.offsets, **work}.items()]
    lines += [
        _enum("ST_", STATUS_CODES),
        _enum("MODE_", MODE_CODES),
        _enum("CAND_", CANDIDATE_CODES, {"NCAND": len(CANDIDATES)}),
        _enum("REPORT_", REPORT_FIELDS, {"REPORT_FIELDS": len(REPORT_FIELDS)}),
    ]
    return "\n".join(lines) + "\n"


def _enum(prefix: str, names: tuple[str, ...], counts: dict[str, int] | None = None) -> str:
    """A C enum naming each position of ``names`` ``PREFIX_NAME``, then the ``counts``."""
    items = [f"{prefix}{name.upper()} = {code}" for code, name in enumerate(names)]
    items += [f"{name} = {value}" for name, value in (counts or {}).items()]
    return "enum { " + ", ".join(items) + " };"


def _generate(equations: PMPEquations, folder: Path) -> None:
    generator = ca.CodeGenerator("pmp_model.c", {"with_header": False, "casadi_int": "long long int"})
    for function in equations.generated():
        generator.add(function)
    generator.generate(str(folder) + os.sep)


#: Says when a solver is compiled (INFO): the seconds a problem's first run spends on it.
_log = logging.getLogger(__name__)


def cache_root() -> Path:
    """Where built solvers are cached: ``$COSIM_CACHE_DIR`` or ``~/.cache/cosim``."""
    return Path(os.environ.get("COSIM_CACHE_DIR") or Path.home() / ".cache" / "cosim")


def build(equations: PMPEquations, layout: Layout) -> Path:
    """Generate, compile and cache the solver library; return its path.

    Raises
    ------
    BuildError
        If no C compiler is found or compilation fails (gcc's output is included).
    """
    compiler = os.environ.get("CC", "gcc")
    if shutil.which(compiler) is None:
        raise BuildError(f"C compiler {compiler!r} not found; install gcc or set CC")
    driver = resources.files("controller").joinpath("csrc", _DRIVER).read_text()
    with tempfile.TemporaryDirectory(prefix="cosim-pmp-") as tmp:
        tmp_path = Path(tmp)
        _generate(equations, tmp_path)
        header = _header(equations, layout)
        model = (tmp_path / "pmp_model.c").read_text()
        digest = hashlib.sha256("\0".join([model, header, driver, compiler, *CFLAGS]).encode()).hexdigest()[:20]
        target = cache_root() / "solvers" / digest / "libpmp.so"
        if target.exists():
            return target
        _log.info("compiling the solver of this problem (its first run; cached in %s)", target.parent)
        (tmp_path / "pmp_config.h").write_text(header)
        (tmp_path / _DRIVER).write_text(driver)
        out = tmp_path / "libpmp.so"
        cmd = [compiler, *CFLAGS, "-I", str(tmp_path), "-o", str(out),
               str(tmp_path / _DRIVER), str(tmp_path / "pmp_model.c"), "-lm"]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            raise BuildError(f"compiling the PMP solver failed:\n{done.stderr.strip()}")
        install(out, target)
    return target


def install(built: Path, target: Path) -> None:
    """Copy the library ``built`` to ``target`` atomically: concurrent builders never see half a file."""
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = target.with_name(f".{os.getpid()}.so")
    shutil.copyfile(built, staging)
    os.replace(staging, target)


class CompiledSolver:
    """The loaded solver library and its buffer.

    Parameters
    ----------
    equations : PMPEquations
    steps : int
        Horizon steps ``n``.
    """

    def __init__(self, equations: PMPEquations, steps: int) -> None:
        self.layout = Layout.of(equations.nx, equations.nu, equations.nc, steps)
        self.path = build(equations, self.layout)
        self._lib = ctypes.CDLL(str(self.path))
        self._solve = self._lib.pmp_solve
        self._solve.argtypes = [ctypes.c_void_p]
        self._solve.restype = None
        self._check = self._lib.pmp_check_plan
        self._check.argtypes = [ctypes.c_void_p]
        self._check.restype = None
        self.buffer = np.zeros(self.layout.size)
        self._address = self.buffer.ctypes.data

    def view(self, name: str, length: int) -> np.ndarray:
        """A writable view of ``length`` slots at offset ``name`` (no copy)."""
        start = self.layout.offsets[name]
        return self.buffer[start:start + length]

    def solve(self) -> None:
        """One call of the compiled solver on the buffer as it is."""
        self._solve(self._address)

    def check_plan(self) -> float:
        """The applied plan's constraint margin on the fine grid (``inf`` without constraints).

        A diagnostic off the critical path: one integration of the last solve's nodes with
        ``eval_substeps`` RK4 steps per interval; it changes neither the control nor the
        warm starts.
        """
        self._check(self._address)
        return float(self.buffer[self.layout.offsets["B_CHECK_MARGIN"]])

    def status(self) -> str:
        """How the last solve ended: a key of :data:`controller.result.STATUSES`."""
        return STATUS_CODES[int(self.buffer[self.layout.offsets["B_STATUS"]])]

    def candidate(self) -> str:
        """Which candidate the last solve returned: one of :data:`CANDIDATES`, or :data:`HOLD`."""
        return CANDIDATE_CODES[int(self.buffer[self.layout.offsets["B_CANDIDATE"]])]

    def candidate_report(self) -> dict[str, CandidateReport]:
        """What the last solve did with each candidate, by name, in the order of :data:`CANDIDATES`."""
        flat, width = self.view("B_CAND_REPORT", len(CANDIDATES) * len(REPORT_FIELDS)).tolist(), len(REPORT_FIELDS)
        return {name: CandidateReport.decode(flat[i * width:(i + 1) * width]) for i, name in enumerate(CANDIDATES)}
