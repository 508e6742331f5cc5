"""The same system run by OSP libcosim (libcosimpy, a test extra) and by our master, inputs prescribed.

:func:`run_master` and :func:`run_libcosim` take the same system, communication step and
input sequences and return the same outputs, so a test compares them value for value and a
benchmark times them in the same process. Two traps of libcosim, as measured with libcosimpy
0.0.6:

- It reads a connection only between two components: one that starts or ends at the
  system's own connector fails with "No such node (<xmlattr>.startElement)". So
  :func:`components_only` writes the copy it reads: the system's connectors and their
  connections removed; those only name values for the controller and change nothing the
  FMUs compute.
- It initializes the FMUs inside its first step, not before: there are no outputs at t0 to
  read (before ``step()`` its last-value observer reads 0.0 for every variable, parameters
  included: on ``lv_split`` the prey's ``x1`` where the FMU starts at 40, ``alpha`` where
  it is 0.25), so :func:`run_libcosim`'s row at t0 is NaN, the comparison starts after the
  first step, and the first step's inputs are set through the override manipulator before it.
"""
from __future__ import annotations

import tempfile
import time
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree

import numpy as np

from cosim.execution import Connection, Execution, FixedStep
from cosim.system.component import FMUComponent, initialize_system
from cosim.system.ssp import NS, SSD_FILE, read_system, unpack

Port = tuple[str, str]


@dataclass(frozen=True)
class Run:
    """Outputs of one run and what it cost.

    Attributes
    ----------
    outputs : numpy.ndarray
        Shape (steps + 1, len(outputs)): at t0, then after each step.
    seconds : float
        Wall time of the steps (without loading and initializing) [s].
    """

    outputs: np.ndarray
    seconds: float


def components_only(ssp: str | Path, into: str | Path) -> Path:
    """A copy of the archive ``ssp`` without the system's own connectors and their connections (what libcosim reads)."""
    for prefix, uri in NS.items():
        ElementTree.register_namespace(prefix, uri)
    target = Path(into) / Path(ssp).name
    with zipfile.ZipFile(ssp) as source, zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as copy:
        for item in source.namelist():
            data = source.read(item)
            if item == SSD_FILE:
                root = ElementTree.fromstring(data)
                system = root.find("ssd:System", NS)
                for connectors in system.findall("ssd:Connectors", NS):
                    system.remove(connectors)
                connections = system.find("ssd:Connections", NS)
                for c in list(connections):
                    if c.get("startElement") is None or c.get("endElement") is None:
                        connections.remove(c)
                data = ElementTree.tostring(root, xml_declaration=True, encoding="UTF-8")
            copy.writestr(item, data)
    return target


def run_master(ssp: str | Path, step_ns: int, inputs: Mapping[Port, np.ndarray], outputs: Sequence[Port],
               algorithm: str = "jacobi", held: bool = False) -> Run:
    """Run the system's FMUs on our :class:`~cosim.execution.Execution` for ``len(next(iter(inputs.values())))`` steps.

    Parameters
    ----------
    ssp : str or Path
        An ``.ssp`` archive.
    step_ns : int
        Communication step [ns].
    inputs : mapping of (component, variable) to numpy.ndarray
        Each unconnected input's value during each step, shape (steps,).
    outputs : sequence of (component, variable)
    algorithm : {"jacobi", "gauss-seidel"}
    held : bool
        Hold each input at its first value and run all steps in one call (no Python between
        steps on libcosim's side): ``outputs`` then has two rows, at t0 and at the end.
    """
    from plants.fmu.slave import open_slave

    with tempfile.TemporaryDirectory(prefix="cosim-ssp-") as tmp:
        d = read_system(unpack(ssp, tmp), ssp)
        components = [FMUComponent(n, open_slave(c.fmu, interface=c.interface), c.parameters) for n, c in d.components.items()]
        try:
            execution = Execution(components, [Connection(c.start, c.end, c.factor, c.offset) for c in d.connections
                                               if c.start[0] is not None and c.end[0] is not None],
                                  FixedStep(step_ns, algorithm))
            by_name = execution.components
            steps = len(next(iter(inputs.values())))
            result = np.empty((steps + 1, len(outputs)))
            initialize_system(execution)
            result[0] = [by_name[c].get_output(v)[0] for c, v in outputs]
            feeds = [(by_name[c], v, np.asarray(u, dtype=float)) for (c, v), u in inputs.items()]
            value = np.empty(1)
            if held:
                for component, port, u in feeds:
                    value[0] = u[0]
                    component.set_input(port, value)
                start = time.perf_counter()
                execution.simulate_until(execution.t_ns + steps * step_ns)
                seconds = time.perf_counter() - start
                return Run(np.vstack([result[0], [by_name[c].get_output(v)[0] for c, v in outputs]]), seconds)
            start = time.perf_counter()
            for k in range(steps):
                for component, port, u in feeds:
                    value[0] = u[k]
                    component.set_input(port, value)
                execution.step()
                for j, (c, v) in enumerate(outputs):
                    result[k + 1, j] = by_name[c].get_output(v)[0]
            seconds = time.perf_counter() - start
        finally:
            for component in components:
                component.close()
    return Run(result, seconds)


def run_libcosim(ssp: str | Path, step_ns: int, inputs: Mapping[Port, np.ndarray], outputs: Sequence[Port],
                 held: bool = False) -> Run:
    """The same run as :func:`run_master` (Jacobi) through libcosim's fixed-step algorithm (its row at t0 is NaN)."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver

    with tempfile.TemporaryDirectory(prefix="cosim-libcosim-") as tmp:
        d = read_system(unpack(ssp, Path(tmp) / "ours"), ssp)
        execution = CosimExecution.from_ssp_file(str(components_only(ssp, tmp)), step_size=step_ns)
        observer, override = CosimObserver.create_last_value(), CosimManipulator.create_override()
        execution.add_observer(observer)
        execution.add_manipulator(override)
        index = {n: execution.slave_index_from_instance_name(n) for n in d.components}
        vr = {(n, v.name.decode()): v.reference for n in d.components for v in execution.slave_variables(index[n])}
        feeds = [(index[c], [vr[(c, v)]], np.asarray(u, dtype=float)) for (c, v), u in inputs.items()]
        reads = [(index[c], [vr[(c, v)]]) for c, v in outputs]
        steps = len(next(iter(inputs.values())))
        result = np.empty((steps + 1, len(outputs)))
        for slave, refs, u in feeds:
            override.slave_real_values(slave, refs, [float(u[0])])
        if held:
            start = time.perf_counter()
            execution.simulate_until(steps * step_ns)
            seconds = time.perf_counter() - start
            return Run(np.vstack([np.full(len(outputs), np.nan),
                                  [observer.last_real_values(slave, refs)[0] for slave, refs in reads]]), seconds)
        start = time.perf_counter()
        for k in range(steps):
            for slave, refs, u in feeds:
                override.slave_real_values(slave, refs, [float(u[k])])
            execution.step()
            if k == 0:
                result[0] = np.nan  # libcosim initializes inside its first step
            for j, (slave, refs) in enumerate(reads):
                result[k + 1, j] = observer.last_real_values(slave, refs)[0]
        seconds = time.perf_counter() - start
    return Run(result, seconds)
