"""The layering holds: cosim -> {controller, plants}; the libraries import nothing above them
nor each other, and each foreign library with a wire or file format stays in its one room."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def imported_packages(path: Path) -> set[str]:
    """Top-level names of every module ``path`` imports (at any depth of the file)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            names |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "import_module" and node.args:
            if isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
                names.add(node.args[0].value.split(".")[0])
    return names


def sources(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


@pytest.mark.parametrize("library, forbidden", [("controller", {"cosim", "plants"}), ("plants", {"cosim", "controller"})])
def test_a_library_imports_neither_the_service_nor_the_other_library(library, forbidden):
    offenders = {str(p.relative_to(ROOT)): sorted(imported_packages(p) & forbidden) for p in sources(library)}
    assert not {k: v for k, v in offenders.items() if v}


def test_the_walker_sees_imports_inside_functions(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("def f():\n    from cosim.errors import ConfigError\n    import plants.spec\n")
    assert imported_packages(probe) == {"cosim", "plants"}


@pytest.mark.parametrize("foreign, rooms", [
    ("zenoh", ["cosim/service/transport.py"]),
    ("fmpy", ["plants/fmu/"]),
    ("rerun", ["cosim/view/"]),
])
def test_each_foreign_library_stays_in_its_room(foreign, rooms):
    users = [
        str(p.relative_to(ROOT)) for package in ("controller", "plants", "cosim") for p in sources(package)
        if foreign in imported_packages(p)
    ]
    assert users and all(any(user.startswith(room) for room in rooms) for user in users), users
