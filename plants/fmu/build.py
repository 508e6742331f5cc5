"""Build the FMUs whose C sources live in ``plants/fmu_src`` with the machine's gcc, cached.

The cache is keyed by a hash of the sources, the FMI headers and the compiler command, so
an edit rebuilds and an unchanged tree reuses the FMU. ``COSIM_CACHE_DIR`` overrides the
cache location (default ``~/.cache/cosim``).
"""
from __future__ import annotations

import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import zipfile
from pathlib import Path

import fmpy

from plants.errors import BuildError, PlantConfigError

SOURCE_ROOT = Path(__file__).parents[1] / "fmu_src"
#: the FMI 2.0 wrapper that the one-file ODE models of ``fmu_src`` include (``fmi2_ode.h``)
SHARED_SOURCES = SOURCE_ROOT / "ode"
CACHE_ENV = "COSIM_CACHE_DIR"
CFLAGS = ("-O2", "-fPIC", "-shared", "-std=c99", "-Wall", "-Wextra", "-Werror")
#: FMI version -> (C wrapper, model description) inside each source directory
WRAPPERS = {"2.0": ("fmi2.c", "modelDescription2.xml"), "3.0": ("fmi3.c", "modelDescription3.xml")}


def builtin_fmus() -> tuple[str, ...]:
    """Names of the FMUs that can be built from this package's sources."""
    return tuple(sorted(p.name for p in SOURCE_ROOT.iterdir() if (p / "model.h").is_file()))


def cache_dir() -> Path:
    """Root of the build cache: ``$COSIM_CACHE_DIR`` or ``~/.cache/cosim``."""
    root = os.environ.get(CACHE_ENV)
    return Path(root).expanduser() if root else Path.home() / ".cache" / "cosim"


def fmi_headers() -> Path:
    """The directory of the FMI 2.0/3.0 headers that fmpy ships."""
    headers = Path(fmpy.__file__).parent / "c-code"
    if not (headers / "fmi2Functions.h").is_file():
        raise BuildError(f"the installed fmpy has no FMI headers in {headers.name}/")
    return headers


def platform_dir(fmi_version: str) -> str:
    """Name of the ``binaries/`` subdirectory for this machine in an FMU of ``fmi_version``."""
    system, machine = platform.system(), platform.machine().lower()
    arch = {"amd64": "x86_64", "arm64": "aarch64"}.get(machine, machine)
    if fmi_version == "2.0":
        names = {("Linux", "x86_64"): "linux64", ("Darwin", "x86_64"): "darwin64",
                 ("Darwin", "aarch64"): "darwin64"}
        if (system, arch) not in names:
            raise BuildError(f"building FMI 2.0 FMUs on {system} {arch} is not supported")
        return names[(system, arch)]
    return f"{arch}-{ {'Linux': 'linux', 'Darwin': 'darwin'}.get(system, system.lower()) }"


def build_fmu(name: str, fmi_version: str = "2.0") -> Path:
    """Build (or reuse from the cache) the FMU ``name`` of ``plants/fmu_src``.

    Parameters
    ----------
    name : str
        A directory of ``plants/fmu_src``, e.g. ``"lotka_volterra"``.
    fmi_version : {"2.0", "3.0"}
        FMI version of the wrapper to build.

    Returns
    -------
    Path
        The ``.fmu`` file in the cache.
    """
    if name not in builtin_fmus():
        raise PlantConfigError(f"no built-in FMU {name!r}; built-in FMUs: {', '.join(builtin_fmus())}")
    if fmi_version not in WRAPPERS:
        raise PlantConfigError(f"fmi_version {fmi_version!r} is not supported; use one of {', '.join(WRAPPERS)}")
    source = SOURCE_ROOT / name
    wrapper, description = WRAPPERS[fmi_version]
    headers = fmi_headers()
    compiler = shutil.which("gcc") or shutil.which("cc")
    if compiler is None:
        raise BuildError("no C compiler (gcc or cc) on PATH; install gcc to build the built-in FMUs")
    digest = hashlib.sha256()
    for path in [*sorted(source.iterdir()), *sorted(SHARED_SOURCES.iterdir()), *sorted(headers.glob("fmi*.h"))]:
        if path.is_file():
            digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    digest.update(" ".join((fmi_version, compiler, *CFLAGS)).encode())
    target = cache_dir() / "fmu" / f"{name}-fmi{fmi_version[0]}-{digest.hexdigest()[:16]}" / f"{name}.fmu"
    if target.is_file():
        return target

    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        library = Path(tmp) / f"{name}.{'dylib' if platform.system() == 'Darwin' else 'so'}"
        command = [compiler, *CFLAGS, f"-I{headers}", f"-I{source}", f"-I{SHARED_SOURCES}", str(source / wrapper), "-o", str(library), "-lm"]
        run = subprocess.run(command, capture_output=True, text=True)
        if run.returncode != 0:
            raise BuildError(f"gcc failed to build the {name} FMU (FMI {fmi_version}):\n{run.stderr}")
        staging = Path(tmp) / "fmu.zip"
        with zipfile.ZipFile(staging, "w", zipfile.ZIP_DEFLATED) as fmu:
            fmu.write(source / description, "modelDescription.xml")
            fmu.write(library, f"binaries/{platform_dir(fmi_version)}/{library.name}")
        # rename is atomic: concurrent builders of the same sources each publish a whole file
        os.replace(staging, target)
    return target
