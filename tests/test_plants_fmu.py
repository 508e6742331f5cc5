"""Every bad FMU input is refused at load with a message that names the problem."""
from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from plants.base import Plant
from plants.errors import FMICallError, FMUError
from plants.fmu import FMI2CoSimulationPlant, FMI2ModelExchangePlant, FMI3CoSimulationPlant, build_fmu, open_fmu
from plants.spec import PlantSpec, open_plant

pytestmark = pytest.mark.process

STATES = {"prey": "x1", "predator": "x2"}
INPUTS = {"u_prey": "u1", "u_predator": "u2"}


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    mp = pytest.MonkeyPatch()
    root = tmp_path_factory.mktemp("cache")
    mp.setenv("COSIM_CACHE_DIR", str(root))
    yield root
    mp.undo()


@pytest.fixture(scope="module")
def lv2(cache: Path) -> Path:
    return build_fmu("lotka_volterra", "2.0")


@pytest.fixture(scope="module")
def lv3(cache: Path) -> Path:
    return build_fmu("lotka_volterra", "3.0")


def rewrite(src: Path, dst: Path, drop: str = "", replace: tuple[str, str] = ("", "")) -> Path:
    """Copy an FMU, leaving out members under ``drop`` and editing modelDescription.xml."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            if drop and item.filename.startswith(drop):
                continue
            data = zin.read(item)
            if item.filename == "modelDescription.xml" and replace[0]:
                data = data.replace(replace[0].encode(), replace[1].encode())
            zout.writestr(item, data)
    return dst


def test_build_is_cached_under_cosim_cache_dir(lv2: Path, cache: Path):
    assert lv2.is_relative_to(cache) and lv2.suffix == ".fmu"
    stamp = lv2.stat().st_mtime_ns
    assert build_fmu("lotka_volterra", "2.0") == lv2 and lv2.stat().st_mtime_ns == stamp


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_builtin_fmu_passes_fmpy_validate(version: str, cache: Path):
    path = build_fmu("lotka_volterra", version)
    run = subprocess.run([sys.executable, "-m", "fmpy.cli", "validate", str(path)], capture_output=True, text=True)
    assert run.returncode == 0 and "No problems found" in run.stdout, run.stdout + run.stderr


@pytest.mark.parametrize("version, interface, flavour", [
    ("2.0", "cs", FMI2CoSimulationPlant), ("2.0", "me", FMI2ModelExchangePlant), ("3.0", "cs", FMI3CoSimulationPlant),
])
def test_open_fmu_picks_the_flavour_of_the_fmi_version_and_interface(version, interface, flavour, cache: Path):
    with open_fmu(build_fmu("lotka_volterra", version), STATES, INPUTS, interface=interface) as plant:
        assert type(plant) is flavour and isinstance(plant, Plant)
        assert (plant.fmi_version, plant.interface) == (version, interface)
        assert plant.reset([2.0, 1.5]).tolist() == [2.0, 1.5]


def test_missing_file(tmp_path: Path):
    with pytest.raises(FMUError, match="does not exist"):
        open_fmu(tmp_path / "nope.fmu", STATES, INPUTS)


def test_not_a_zip(tmp_path: Path):
    path = tmp_path / "model.fmu"
    path.write_text("not an archive")
    with pytest.raises(FMUError, match="not a zip archive"):
        open_fmu(path, STATES, INPUTS)


def test_zip_without_model_description(tmp_path: Path, lv2: Path):
    path = rewrite(lv2, tmp_path / "bare.fmu", drop="modelDescription.xml")
    with pytest.raises(FMUError, match="without modelDescription.xml"):
        open_fmu(path, STATES, INPUTS)


def test_no_binary_for_this_platform(tmp_path: Path, lv2: Path):
    path = rewrite(lv2, tmp_path / "nobin.fmu", drop="binaries/")
    with pytest.raises(FMUError, match="no binary for this platform"):
        open_fmu(path, STATES, INPUTS)


def test_unsupported_fmi_version(tmp_path: Path, lv2: Path):
    path = rewrite(lv2, tmp_path / "v1.fmu", replace=('fmiVersion="2.0"', 'fmiVersion="1.0"'))
    with pytest.raises(FMUError, match=r"FMI 1\.0 FMU; supported are"):
        open_fmu(path, STATES, INPUTS)


def test_unsupported_kind(lv3: Path):
    with pytest.raises(FMUError, match="does not offer Model Exchange"):
        open_fmu(lv3, STATES, INPUTS, interface="me")


def test_mapped_variable_not_in_fmu_suggests_close_name(lv2: Path):
    with pytest.raises(FMUError, match=r"state 'prey' maps to 'x_1', which is not a variable.*did you mean 'x1'"):
        open_fmu(lv2, {"prey": "x_1", "predator": "x2"}, INPUTS)


def test_input_mapped_to_parameter_is_wrong_causality(lv2: Path):
    with pytest.raises(FMUError, match=r"input 'u_prey' maps to 'alpha' whose causality is 'parameter'.*u1, u2"):
        open_fmu(lv2, STATES, {"u_prey": "alpha", "u_predator": "u2"})


def test_parameter_that_is_an_input_is_wrong_causality(lv2: Path):
    with pytest.raises(FMUError, match=r"parameter 'u1' has causality 'input'"):
        open_fmu(lv2, STATES, INPUTS, parameters={"u1": 1.0})


@pytest.mark.parametrize("fixture, call, status", [("lv2", "fmi2SetReal", "fmi2Error"), ("lv3", "fmi3SetFloat64", "fmi3Error")])
def test_fmu_call_error_at_load_names_call_and_status(fixture, call, status, request):
    with pytest.raises(FMICallError, match=f"{call} returned {status}.*not finite") as info:
        open_fmu(request.getfixturevalue(fixture), STATES, INPUTS, parameters={"alpha": float("nan")})
    assert (info.value.function, info.value.status) == (call, status)


def test_fmu_call_error_during_step_names_call_and_status(lv2: Path):
    with open_fmu(lv2, STATES, INPUTS, parameters={"max_steps": 1}) as plant:
        plant.reset([2.0, 1.5])
        plant.step(np.zeros(2), 1e-3)
        with pytest.raises(FMICallError, match="fmi2DoStep returned fmi2Error.*max_steps") as info:
            plant.step(np.zeros(2), 10.0)
    assert info.value.function == "fmi2DoStep"


def test_close_is_idempotent_and_cleans_up(lv2: Path):
    plant = open_fmu(lv2, STATES, INPUTS)
    unzipped = Path(plant._unzipped)
    assert unzipped.is_dir()
    plant.close()
    plant.close()
    assert not unzipped.exists()


PYTHONFMU_SLAVE = '''
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real


class Decay(Fmi2Slave):
    """x' = -k x + u, advanced exactly over each step (the ZOH solution)."""

    author = "cosim tests"
    description = "linear decay, exact discretisation"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x = 1.0
        self.u = 0.0
        self.k = 0.5
        self.register_variable(Real("x", causality=Fmi2Causality.output, initial=Fmi2Initial.exact, start=1.0))
        self.register_variable(Real("u", causality=Fmi2Causality.input, start=0.0))
        self.register_variable(Real("k", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable, start=0.5))

    def do_step(self, t, dt):
        import math
        e = math.exp(-self.k * dt)
        self.x = self.x * e + self.u / self.k * (1.0 - e)
        return True
'''


def test_fmu_built_by_pythonfmu_runs_through_the_spec(tmp_path: Path):
    """An FMU whose model and binary come from another tool (pythonfmu), opened by open_plant."""
    source = tmp_path / "decay.py"
    source.write_text(PYTHONFMU_SLAVE)
    build = subprocess.run(
        [sys.executable, "-m", "pythonfmu", "build", "-f", str(source), "-d", str(tmp_path)],
        capture_output=True, text=True, timeout=120,
    )
    assert build.returncode == 0, build.stderr
    spec = PlantSpec(kind="fmu", path="Decay.fmu", states={"y": "x"}, inputs={"v": "u"}, parameters={"k": 2.0})
    with open_plant(spec, base_dir=tmp_path) as plant:
        assert (plant.state_names, plant.input_names) == (("y",), ("v",))
        x0, u, dt, k = 3.0, 0.7, 0.01, 2.0
        plant.reset([x0])
        for _ in range(100):
            x = plant.step(np.array([u]), dt)[0]
    t = 100 * dt
    assert x == pytest.approx(x0 * np.exp(-k * t) + u / k * (1 - np.exp(-k * t)), rel=1e-12)
    with pytest.raises(FMUError, match="does not offer Model Exchange"):
        open_plant(PlantSpec(kind="fmu", path=str(tmp_path / "Decay.fmu"), interface="me"))
    shutil.rmtree(tmp_path, ignore_errors=True)
