"""The layering holds: cosim -> {controller, plants}; the libraries import nothing above them
nor each other; inside cosim every module stands on one floor and imports nothing from a floor
above its own; and each foreign library with a wire or file format stays in its one room."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[1]


#: cosim's floors, bottom to top: a module imports only from its own floor and those below,
#: at any level of the file. Each entry is a module prefix (``cosim.log`` is the package and
#: everything in it); ``cosim`` alone is the package's ``__init__``.
FLOORS: list[list[str]] = [
    ["cosim.errors", "cosim.messages", "cosim.jsonable"],
    ["cosim.execution"],
    # below the scenario: a [plant] kind = "ssp" is checked and opened where every plant is
    # (cosim.scenario.build.check_plant, cosim.uncertainty.open_scenario_plant)
    ["cosim.system"],
    ["cosim.scenario", "cosim.uncertainty"],
    ["cosim.log"],
    ["cosim.service", "cosim.inprocess"],
    ["cosim.view"],
    ["cosim.sweep", "cosim.bench", "cosim.check"],
    ["cosim.commands"],
    ["cosim.cli", "cosim"],
]


def imported_modules(path: Path) -> set[str]:
    """Dotted names of every module ``path`` imports (at any depth of the file); a ``from``
    import of a submodule names the submodule (``from cosim import jsonable``: ``cosim.jsonable``)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            for alias in node.names:
                sub = f"{node.module}.{alias.name}"
                names.add(sub if is_module(sub) else node.module)
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "import_module" and node.args:
            if isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
                names.add(node.args[0].value)
    return names


def is_module(name: str) -> bool:
    """Whether the dotted ``name`` is a module or package of this repository."""
    path = ROOT.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def imported_packages(path: Path) -> set[str]:
    """Top-level names of every module ``path`` imports (at any depth of the file)."""
    return {name.split(".")[0] for name in imported_modules(path)}


def module_name(path: Path, root: Path = ROOT) -> str:
    """``cosim/log/reader.py`` -> ``cosim.log.reader``; a package's ``__init__`` is the package."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def floors_of(module: str) -> list[int]:
    """The floors whose longest matching prefix is ``module``'s (one, if the floors are right)."""
    matches = [(len(prefix), i) for i, floor in enumerate(FLOORS) for prefix in floor
               if module == prefix or (prefix != "cosim" and module.startswith(prefix + "."))]
    longest = max((n for n, _ in matches), default=0)
    return sorted({i for n, i in matches if n == longest})


def upward_imports(path: Path, root: Path = ROOT) -> list[str]:
    """The cosim modules ``path`` (a file under ``root``) imports from a floor above its own."""
    own = floors_of(module_name(path, root))[0]
    return sorted(name for name in imported_modules(path)
                  if name.split(".")[0] == "cosim" and floors_of(name) and floors_of(name)[0] > own)


def sources(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


@pytest.mark.parametrize("library, forbidden", [("controller", {"cosim", "plants"}), ("plants", {"cosim", "controller"})])
def test_a_library_imports_neither_the_service_nor_the_other_library(library, forbidden):
    offenders = {str(p.relative_to(ROOT)): sorted(imported_packages(p) & forbidden) for p in sources(library)}
    assert not {k: v for k, v in offenders.items() if v}


def test_every_cosim_module_stands_on_exactly_one_floor():
    unplaced = {module_name(p): floors_of(module_name(p)) for p in sources("cosim")}
    assert not {m: f for m, f in unplaced.items() if len(f) != 1}, "place each module on one floor in FLOORS"


def test_a_new_package_stands_on_no_floor_until_it_is_placed():
    assert floors_of("cosim.newpackage.module") == [] and floors_of("cosim") == [len(FLOORS) - 1]
    assert floors_of("cosim.log.reader") == floors_of("cosim.log") == [4]


def test_no_cosim_module_imports_from_a_floor_above_its_own():
    offenders = {module_name(p): upward_imports(p) for p in sources("cosim")}
    assert not {m: names for m, names in offenders.items() if names}


def test_the_floor_walker_catches_an_upward_import_inside_a_function(tmp_path):
    probe = tmp_path / "cosim" / "log" / "probe.py"
    probe.parent.mkdir(parents=True)
    probe.write_text("import cosim.errors\n\ndef f():\n    from cosim.view import sinks\n"
                     "    importlib.import_module('cosim.commands.run')\n")
    assert module_name(probe, tmp_path) == "cosim.log.probe"
    assert upward_imports(probe, tmp_path) == ["cosim.commands.run", "cosim.view.sinks"]


def test_the_walker_sees_imports_inside_functions(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("def f():\n    from cosim.errors import ConfigError\n    import plants.spec\n")
    assert imported_packages(probe) == {"cosim", "plants"}


@pytest.mark.parametrize("foreign, rooms", [
    ("zenoh", ["cosim/service/transport/"]),
    ("fmpy", ["plants/fmu/"]),
    ("rerun", ["cosim/view/"]),
])
def test_each_foreign_library_stays_in_its_room(foreign, rooms):
    users = [
        str(p.relative_to(ROOT)) for package in ("controller", "plants", "cosim") for p in sources(package)
        if foreign in imported_packages(p)
    ]
    assert users and all(any(user.startswith(room) for room in rooms) for user in users), users
