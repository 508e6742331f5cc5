"""Python LV plant, C FMU (FMI 2.0 CS and ME, FMI 3.0 CS) and scipy.solve_ivp agree over 20 s."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from plants.lotka_volterra import LotkaVolterra
from plants.python_model import PythonModelPlant
from plants.spec import PlantSpec, open_plant

pytestmark = pytest.mark.process

TS, T_END = 1e-3, 20.0
N = round(T_END / TS)
X0 = np.array([2.0, 1.5])


@pytest.fixture(scope="module", autouse=True)
def fmu_cache(tmp_path_factory: pytest.TempPathFactory):
    mp = pytest.MonkeyPatch()
    mp.setenv("COSIM_CACHE_DIR", str(tmp_path_factory.mktemp("cache")))
    yield
    mp.undo()


def inputs() -> np.ndarray:
    """A sample-by-sample input sequence (N, 2) that keeps both populations O(1)."""
    t = np.arange(N) * TS
    return np.column_stack([0.05 * np.sin(2 * np.pi * t / 5.0), -0.03 * np.cos(2 * np.pi * t / 3.0)])


def run(spec: dict) -> np.ndarray:
    """States (N+1, 2) of the plant described by ``spec`` under :func:`inputs`."""
    u = inputs()
    with open_plant(PlantSpec(**spec)) as plant:
        x = [plant.reset(X0)]
        x += [plant.step(u[k], TS) for k in range(N)]
        assert plant.t == pytest.approx(T_END, abs=1e-9)
    return np.array(x)


@pytest.fixture(scope="module")
def reference() -> np.ndarray:
    """solve_ivp (DOP853, rtol 1e-12) interval by interval, the input held on each."""
    lv, u = LotkaVolterra(), inputs()
    x = [X0]
    for k in range(N):
        uk = u[k]
        sol = solve_ivp(
            lambda t, y: [y[0] * (lv.alpha - lv.beta * y[1] + uk[0]), y[1] * (lv.gamma * y[0] - lv.delta + uk[1])],
            (k * TS, (k + 1) * TS), x[-1], method="DOP853", rtol=1e-12, atol=1e-14,
        )
        x.append(sol.y[:, -1])
    return np.array(x)


@pytest.fixture(scope="module")
def python_run() -> np.ndarray:
    return run({"kind": "python", "model": "plants.lotka_volterra:LotkaVolterra"})


def relative_error(x: np.ndarray, ref: np.ndarray) -> float:
    return float(np.max(np.abs(x - ref) / (1e-12 + 1e-8 * np.abs(ref))))


def test_python_plant_matches_solve_ivp(python_run, reference):
    assert np.min(reference) > 0.05  # the comparison is relative: keep away from extinction
    assert relative_error(python_run, reference) <= 1.0


@pytest.mark.parametrize(
    "extra",
    [
        {"interface": "cs", "fmi_version": "2.0"},
        {"interface": "me", "fmi_version": "2.0"},
        {"interface": "cs", "fmi_version": "3.0"},
    ],
    ids=["fmi2-cs", "fmi2-me", "fmi3-cs"],
)
def test_c_fmu_matches_python_plant_and_solve_ivp(extra, python_run, reference):
    x = run({"kind": "fmu", "path": "builtin:lotka_volterra", **extra})
    assert relative_error(x, python_run) <= 1.0
    assert relative_error(x, reference) <= 1.0


class RhsLotkaVolterra:
    """The LV model behind ``rhs(t, x, u)`` on arrays, the plant's other kind of model."""

    state_names, input_names = LotkaVolterra.state_names, LotkaVolterra.input_names
    lv = LotkaVolterra()

    def rhs(self, t: float, x: np.ndarray, u: np.ndarray) -> list[float]:
        lv = self.lv
        return [x[0] * (lv.alpha - lv.beta * x[1] + u[0]), x[1] * (lv.gamma * x[0] - lv.delta + u[1])]


@pytest.mark.parametrize(
    "model, method",
    [(LotkaVolterra(), "RK45"), (LotkaVolterra(), "Radau"), (RhsLotkaVolterra(), "dop853"), (RhsLotkaVolterra(), "DOP853")],
    ids=["control-affine-RK45", "control-affine-Radau", "rhs-dop853", "rhs-solve_ivp-DOP853"],
)
def test_every_integrator_holds_each_new_input(model, method, reference):
    """Each kind of model under each kind of integrator follows the reference over 0.5 s of inputs
    that change every sample: an integrator fed a stale held input would not (the inputs move the
    states by ~1e-3 relative over that time, 1e5 times the tolerance)."""
    steps = 500
    u = inputs()[:steps]
    plant = PythonModelPlant(model, rtol=1e-10, atol=1e-12, method=method)
    x = np.array([plant.reset(X0)] + [plant.step(uk, TS) for uk in u])
    assert relative_error(x, reference[: steps + 1]) <= 1.0
    frozen = PythonModelPlant(model, rtol=1e-10, atol=1e-12, method=method)
    y = np.array([frozen.reset(X0)] + [frozen.step(u[0], TS) for _ in u])
    assert relative_error(y, reference[: steps + 1]) > 1e3


def test_fmu_parameters_change_the_dynamics(reference):
    """A parameter set in the scenario reaches the C code: doubling alpha moves the run."""
    x = run({"kind": "fmu", "path": "builtin:lotka_volterra", "parameters": {"alpha": 0.5}})
    assert x[0].tolist() == X0.tolist()
    assert np.max(np.abs(x[-1] - reference[-1])) > 0.1


def test_plants_are_deterministic():
    for spec in (
        {"kind": "python", "model": "plants.lotka_volterra:LotkaVolterra"},
        {"kind": "fmu", "path": "builtin:lotka_volterra"},
    ):
        u = inputs()[:500]
        runs = []
        for _ in range(2):
            with open_plant(PlantSpec(**spec)) as plant:
                plant.reset(X0)
                runs.append(np.array([plant.step(uk, TS) for uk in u]))
        assert runs[0].tobytes() == runs[1].tobytes()


def test_reset_restarts_the_fmu():
    with open_plant(PlantSpec(kind="fmu", path="builtin:lotka_volterra")) as plant:
        plant.reset(X0)
        first = [plant.step(np.array([0.1, 0.0]), TS) for _ in range(100)]
        assert plant.reset(X0).tolist() == X0.tolist()
        second = [plant.step(np.array([0.1, 0.0]), TS) for _ in range(100)]
    assert np.array(first).tobytes() == np.array(second).tobytes()


@pytest.mark.parametrize("method", ["dop853", "dopri5"])
def test_python_plant_restarts_as_a_fresh_integrator_bit_for_bit_and_without_growing(method):
    """Each step restarts the Runge-Kutta code as scipy's set_initial_value would, bit for bit;
    without set_initial_value's new work arrays (each leaked ~64 B in scipy 1.17's runner)."""
    from scipy.integrate import ode

    model = LotkaVolterra()
    u = inputs()[:2000]
    with open_plant(PlantSpec(kind="python", model="plants.lotka_volterra:LotkaVolterra", method=method)) as plant:
        x = [plant.reset(X0)]
        x += [plant.step(uk, TS) for uk in u]
        rtol, atol = plant.rtol, plant.atol
        held = np.zeros(2)
        def rhs(t, s):  # the plant's control-affine right-hand side, in Python floats
            xl, ul = s.tolist(), held.tolist()
            return [fi + sum(gij * uj for gij, uj in zip(gi, ul)) for fi, gi in zip(model.f(xl), model.g(xl))]

        solver = ode(rhs).set_integrator(method, rtol=rtol, atol=atol, nsteps=100_000)
        fresh, t = [X0], 0.0
        for uk in u:
            held[:] = uk
            solver.set_initial_value(fresh[-1], t)
            t += TS  # the plant's clock, accumulated as the plant does
            fresh.append(solver.integrate(t))
        assert np.array(x).tobytes() == np.array(fresh).tobytes()

        def rss_mib() -> float:
            with open("/proc/self/statm") as f:
                return int(f.read().split()[1]) * 4096 / 2**20

        plant.step(u[0], TS)
        before = rss_mib()
        for k in range(40_000):
            plant.step(u[k % len(u)], TS)
        assert rss_mib() - before < 1.0  # 2.4 MiB with the leak
