"""What importing a layer may bring in: the core no I/O library, the readers no command or CLI.

Each check imports every module of a package (found on disk, so a new module is checked too)
in a fresh interpreter, one module at a time, and names the first module that brought in
anything it must not.
"""

from __future__ import annotations

import json

import pytest

from tests.conftest import run_python

#: I/O, plotting and CLI libraries (sqlite3: ROS 2 bags), and pcavoid's own edges.
IO_LIBRARIES = ("mcap", "rosbags", "yaml", "zstandard", "lz4", "sqlite3", "matplotlib", "click")
#: The command layer: the jobs the commands run, and the records and pipeline they share.
COMMANDS = (
    "pcavoid.jobs.replay",
    "pcavoid.jobs.sweep",
    "pcavoid.reports",
    "pcavoid.jobs.info",
    "pcavoid.frames.pipeline",
    "pcavoid.frames.spec",
    "pcavoid.reports.sweep_folder",
)

CONTRACTS = {
    "pcavoid.core": (
        ("pcavoid.sim.scenes",),  # the simulated scans: pure numpy too
        (*IO_LIBRARIES, "pcavoid.io", "pcavoid_cli", *COMMANDS),
    ),
    "pcavoid.io": ((), ("click", "matplotlib", "pcavoid_cli", *COMMANDS)),
}

_CHECK = """
import importlib, json, pkgutil, sys
package, extra, forbidden = {args!r}
root = importlib.import_module(package).__path__
modules = sorted(m.name for m in pkgutil.walk_packages(root, package + "."))
brought = {{}}
for name in [package, *modules, *extra]:
    importlib.import_module(name)
    for f in forbidden:
        if f not in brought and any(m == f or m.startswith(f + ".") for m in sys.modules):
            brought[f] = name
print(json.dumps({{"modules": modules, "brought": brought}}))
"""


def imports_of(
    package: str, extra: tuple[str, ...], forbidden: tuple[str, ...]
) -> tuple[list[str], dict[str, str]]:
    """The modules of ``package``, and each forbidden name (a module or package) that the
    imports brought in -> the module whose import did."""
    out = run_python(_CHECK.format(args=(package, extra, forbidden)))
    found = json.loads(out.stdout.strip().splitlines()[-1])
    return found["modules"], found["brought"]


@pytest.mark.parametrize("package", sorted(CONTRACTS))
def test_a_layer_imports_only_what_it_may(package: str) -> None:
    extra, forbidden = CONTRACTS[package]
    modules, brought = imports_of(package, extra, forbidden)
    assert len(modules) >= 8, modules  # the walk found the package's modules (not a vacuous pass)
    assert brought == {}, f"importing {package} brought in: " + ", ".join(
        f"{m} (by {by})" for m, by in sorted(brought.items())
    )


def test_the_check_sees_a_forbidden_import() -> None:
    """The check itself: a module that does import a forbidden one is named."""
    _modules, brought = imports_of("pcavoid.io", ("pcavoid.jobs.replay",), ("click", "pcavoid.jobs.replay"))
    assert brought.get("pcavoid.jobs.replay") == "pcavoid.jobs.replay"
