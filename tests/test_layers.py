"""The stages and what each may import.

Two checks. The static one reads every import of pcavoid and pcavoid_cli from the source, lazy
ones and ``TYPE_CHECKING`` ones included (bench/import_graph.py), and holds it to the stage order
of its table :data:`LAYERS`: no import runs up the table, and no modules import each other round
in a cycle. The runtime one imports each module of the pure layers in a fresh interpreter and
names the first that brought in a library the layer must not load (the core no I/O, plotting or
CLI library; the readers no plotting or CLI library).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO, run_python

sys.path.insert(0, str(REPO / "bench"))
import import_graph
from import_graph import LAYERS, Import, cycles, imports, layer_of, modules, upward

#: I/O, plotting and CLI libraries (sqlite3: ROS 2 bags).
IO_LIBRARIES = ("mcap", "rosbags", "yaml", "zstandard", "lz4", "sqlite3", "matplotlib", "click")
#: What importing every module of a layer may not bring in, besides the later layers.
LIBRARIES = {
    "pcavoid.core": IO_LIBRARIES,
    "pcavoid.sim": IO_LIBRARIES,
    "pcavoid.mapping": IO_LIBRARIES,
    "pcavoid.io": ("click", "matplotlib"),
}


def test_every_module_is_in_a_layer() -> None:
    found = modules()
    assert len(found) >= 100, sorted(found)  # the walk found the tree (not a vacuous pass)
    for module in found:
        layer_of(module)  # raises for a module of no layer


def test_no_import_runs_up_the_layers() -> None:
    found = imports()
    assert len(found) >= 500, len(found)
    up = upward(found)
    assert up == [], "imports that run up the layers:\n" + "\n".join(
        f"  {i.source}:{i.line} -> {i.target} (layer {layer_of(i.source)} -> {layer_of(i.target)})"
        for i in up
    )


def test_no_import_cycle() -> None:
    loops = cycles(imports())
    assert loops == [], "import cycles:\n" + "\n".join("  " + " <-> ".join(loop) for loop in loops)


def test_the_checks_see_an_upward_import_and_a_cycle() -> None:
    """The checks themselves, on a graph with a known fault."""
    fake = [
        Import("pcavoid.core.a", "pcavoid.jobs.b", 3),
        Import("pcavoid.jobs.b", "pcavoid.jobs.c", 4),
        Import("pcavoid.jobs.c", "pcavoid.jobs.b", 5),
    ]
    assert upward(fake) == fake[:1]
    assert cycles(fake) == [["pcavoid.jobs.b", "pcavoid.jobs.c"]]
    assert layer_of("pcavoid") == layer_of("pcavoid.api") == len(LAYERS) - 2
    assert layer_of("pcavoid.core.x") < layer_of("pcavoid.sim.x") < layer_of("pcavoid.io.x")


def test_the_graph_sees_lazy_relative_and_type_checking_imports(tmp_path: Path) -> None:
    root = tmp_path / "pcavoid"
    (root / "jobs").mkdir(parents=True)
    (root / "__init__.py").write_text("")
    (root / "errors.py").write_text("")
    (root / "jobs" / "__init__.py").write_text("")
    (root / "jobs" / "a.py").write_text(
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from pcavoid.jobs import b\n"
        "def f():\n    from . import c\n    import pcavoid.errors\n"
    )
    (root / "jobs" / "b.py").write_text("")
    (root / "jobs" / "c.py").write_text("")
    found = import_graph.imports(modules({"pcavoid": root}))
    assert {(i.source, i.target) for i in found} == {
        ("pcavoid.jobs.a", "pcavoid.jobs.b"),
        ("pcavoid.jobs.a", "pcavoid.jobs.c"),
        ("pcavoid.jobs.a", "pcavoid.errors"),
    }


_CHECK = """
import importlib, json, pkgutil, sys
package, forbidden = {args!r}
root = importlib.import_module(package).__path__
names = sorted(m.name for m in pkgutil.walk_packages(root, package + "."))
brought = {{}}
for name in [package, *names]:
    importlib.import_module(name)
    for f in forbidden:
        if f not in brought and any(m == f or m.startswith(f + ".") for m in sys.modules):
            brought[f] = name
print(json.dumps({{"modules": names, "brought": brought}}))
"""


def loaded_by(package: str, forbidden: tuple[str, ...]) -> tuple[list[str], dict[str, str]]:
    """The modules of ``package``, and each forbidden name that importing them brought in ->
    the module whose import did."""
    out = run_python(_CHECK.format(args=(package, forbidden)))
    found = json.loads(out.stdout.strip().splitlines()[-1])
    return found["modules"], found["brought"]


@pytest.mark.parametrize("package", sorted(LIBRARIES))
def test_a_pure_layer_loads_no_library_it_must_not(package: str) -> None:
    later = tuple(p for layer in LAYERS[layer_of(package) + 1 :] for p in layer if p != "pcavoid")
    names, brought = loaded_by(package, (*LIBRARIES[package], *later))
    on_disk = sorted(m for m in modules() if m.startswith(package + "."))
    assert names == on_disk, "the walk found every module of the package (not a vacuous pass)"
    assert brought == {}, f"importing {package} brought in: " + ", ".join(
        f"{m} (by {by})" for m, by in sorted(brought.items())
    )


def test_the_runtime_check_sees_a_forbidden_import() -> None:
    _names, brought = loaded_by("pcavoid.io", ("pcavoid.io.writers", "click"))
    assert brought.get("pcavoid.io.writers") == "pcavoid.io.writers"
