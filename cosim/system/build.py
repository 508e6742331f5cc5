"""Build the shipped SSP systems: each folder of ``cosim/system/shipped`` zipped with its FMUs, cached.

A shipped system is a ``SystemStructure.ssd`` and its ``.ssv`` files; every component's
``source = "resources/<name>.fmu"`` names an FMU built from ``plants/fmu_src/<name>``
(:func:`plants.fmu.build_fmu`). The archive is cached next to the FMUs, keyed by a hash of
the system's files and of the FMUs, so an edit of either rebuilds it.
"""
from __future__ import annotations

import hashlib
import os
import re
import tempfile
import zipfile
from pathlib import Path

from cosim.errors import ConfigError
from cosim.system.ssp import SSD_FILE

SHIPPED = Path(__file__).parent / "shipped"
BUILTIN_PREFIX = "builtin:"
_SOURCE = re.compile(r'source="resources/([A-Za-z0-9_]+)\.fmu"')


def builtin_systems() -> tuple[str, ...]:
    """Names of the shipped systems."""
    return tuple(sorted(p.name for p in SHIPPED.iterdir() if (p / SSD_FILE).is_file()))


def build_system(name: str) -> Path:
    """Build (or reuse from the cache) the shipped system ``name``; the ``.ssp`` archive."""
    from plants.fmu.build import build_fmu, cache_dir

    if name not in builtin_systems():
        raise ConfigError(f"no shipped system {name!r}; shipped: {', '.join(builtin_systems())}")
    folder = SHIPPED / name
    files = sorted(p for p in folder.iterdir() if p.is_file())
    fmus = {fmu: build_fmu(fmu) for fmu in sorted(set(_SOURCE.findall((folder / SSD_FILE).read_text(encoding="utf-8"))))}
    digest = hashlib.sha256()
    for path in [*files, *fmus.values()]:
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    target = cache_dir() / "ssp" / f"{name}-{digest.hexdigest()[:16]}" / f"{name}.ssp"
    if target.is_file():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        staging = Path(tmp) / "system.zip"
        with zipfile.ZipFile(staging, "w", zipfile.ZIP_DEFLATED) as archive:
            for path in files:
                archive.write(path, path.name)
            for fmu, path in fmus.items():
                archive.write(path, f"resources/{fmu}.fmu")
        os.replace(staging, target)  # atomic: concurrent builders each publish a whole file
    return target


def system_path(path: str) -> Path:
    """The archive or folder a ``[plant] path`` names: ``builtin:<name>`` built, any other path as given."""
    return build_system(path[len(BUILTIN_PREFIX):]) if path.startswith(BUILTIN_PREFIX) else Path(path)
