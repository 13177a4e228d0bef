"""What a user installs: the wheel holds every module and data file of the source tree."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import pcavoid
from tests.conftest import INSTALLED_CLI, INSTALLED_PCAVOID, REPO, run_python

#: Source folders and the package name each installs as.
PACKAGES = {"pcavoid": REPO / "pcavoid", "pcavoid_cli": REPO / "cli" / "pcavoid_cli"}


def _source_files(suffixes: tuple[str, ...]) -> set[str]:
    """Paths inside the wheel that the source tree's files must have, e.g. ``pcavoid/io/tf.py``."""
    found = set()
    for name, root in PACKAGES.items():
        for path in root.rglob("*"):
            if path.is_file() and path.suffix in suffixes and "__pycache__" not in path.parts:
                found.add(f"{name}/{path.relative_to(root).as_posix()}")
    return found


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> zipfile.ZipFile:
    """``pip wheel . --no-deps`` on a clean copy of the project (no stale ``build/`` folder)."""
    if not (REPO / "pyproject.toml").exists():
        pytest.skip("not a source checkout")
    work = tmp_path_factory.mktemp("wheel")
    src = work / "src"
    src.mkdir()
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "build", "dist")
    for item in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / item, src / item)
    shutil.copytree(REPO / "pcavoid", src / "pcavoid", ignore=ignore)
    shutil.copytree(REPO / "cli", src / "cli", ignore=ignore)
    out = work / "dist"
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", ".", "--no-deps", "--quiet", "-w", str(out)],
        cwd=src,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    (built,) = out.glob("pcavoid-*.whl")
    return zipfile.ZipFile(built)


def test_the_wheel_holds_every_module(wheel: zipfile.ZipFile) -> None:
    names = set(wheel.namelist())
    modules = _source_files((".py",))
    assert {"pcavoid/__init__.py", "pcavoid/reports/report.py", "pcavoid_cli/main.py"} <= modules
    missing = sorted(modules - names)
    assert not missing, f"modules missing from the wheel: {missing}"


def test_the_wheel_holds_the_package_data(wheel: zipfile.ZipFile) -> None:
    data = _source_files((".typed", ".json", ".yaml", ".md"))
    assert {"pcavoid/py.typed", "pcavoid/data/barn_worlds.json", "pcavoid/data/BARN-LICENSE.md"} <= data
    assert not sorted(data - set(wheel.namelist()))


def test_the_wheel_ships_no_tests_or_samples(wheel: zipfile.ZipFile) -> None:
    tops = {n.split("/")[0] for n in wheel.namelist()}
    assert tops == {"pcavoid", "pcavoid_cli", f"pcavoid-{pcavoid.__version__}.dist-info"}


def test_the_console_script_is_declared(wheel: zipfile.ZipFile) -> None:
    (entry,) = [n for n in wheel.namelist() if n.endswith(".dist-info/entry_points.txt")]
    text = wheel.read(entry).decode()
    assert "pcavoid = pcavoid_cli.launch:main" in text


def test_the_installed_package_is_the_source_tree() -> None:
    """The copy under test (see conftest) is this source tree, file for file: an installation
    that is missing a module, or is older than the source, fails here instead of passing."""
    if INSTALLED_PCAVOID.resolve() == (REPO / "pcavoid").resolve():
        pytest.skip("pcavoid is installed in editable mode: the tests import the source tree")
    roots = {"pcavoid": INSTALLED_PCAVOID, "pcavoid_cli": INSTALLED_CLI}
    stale = []
    for module in sorted(_source_files((".py",))):
        name, _, rel = module.partition("/")
        installed = roots[name] / rel
        source = PACKAGES[name] / rel
        if not installed.is_file() or installed.read_bytes() != source.read_bytes():
            stale.append(module)
    assert not stale, (
        f"the installed pcavoid differs from the source in {stale}: python -m pip install '.[test]'"
    )
    extra = sorted(
        f"{name}/{p.relative_to(root).as_posix()}"
        for name, root in roots.items()
        for p in root.rglob("*.py")
        if "__pycache__" not in p.parts and not (PACKAGES[name] / p.relative_to(root)).is_file()
    )
    assert not extra, f"the installed pcavoid has modules the source no longer has (a stale build/?): {extra}"


def test_the_readme_layout_is_short_and_names_every_stage() -> None:
    """The README's Layout is at most 20 lines and names every stage package; the tree says the
    rest, through each module's docstring."""
    readme = (REPO / "README.md").read_text()
    layout = readme[readme.index("## Layout") :].split("\n## ", 1)[0].rstrip("\n").splitlines()
    assert len(layout) <= 20, f"README's Layout is {len(layout)} lines"
    text = "\n".join(layout)
    stages = sorted(p.parent.name for p in PACKAGES["pcavoid"].glob("*/__init__.py"))
    assert len(stages) >= 8, stages
    for stage in stages:
        if stage != "data":
            assert f"{stage}/" in text, f"README's Layout leaves out pcavoid/{stage}/"


def test_every_module_says_what_it_holds() -> None:
    import ast

    bare = []
    for module in sorted(_source_files((".py",))):
        name, rest = module.split("/", 1)
        text = (PACKAGES[name] / rest).read_text(encoding="utf-8")
        if text.strip() and not ast.get_docstring(ast.parse(text)):
            bare.append(module)
    assert not bare, f"modules without a docstring: {bare}"


def test_every_doc_the_code_cites_exists() -> None:
    import re

    cited: set[str] = set()
    for path in [
        REPO / "README.md",
        *PACKAGES["pcavoid"].rglob("*.py"),
        *PACKAGES["pcavoid_cli"].rglob("*.py"),
    ]:
        cited |= set(re.findall(r"docs/[\w-]+\.md", path.read_text(encoding="utf-8")))
    assert cited, "the code cites its docs"
    missing = sorted(c for c in cited if not (REPO / c).is_file())
    assert not missing, missing


def _pcavoid_file() -> str:
    return str(pcavoid.__file__)


def test_worker_processes_import_the_same_pcavoid() -> None:
    """A sweep's workers (spawned, as on macOS and from Python 3.14 on Linux) test the same copy."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        assert pool.submit(_pcavoid_file).result(timeout=60) == str(pcavoid.__file__)


def _readme_command(heading: str) -> str:
    """The one command in the fenced block under ``## heading`` of the README."""
    lines = (REPO / "README.md").read_text(encoding="utf-8").splitlines()
    start = lines.index(f"## {heading}")
    fences = [i for i in range(start + 1, len(lines)) if lines[i].startswith("```")][:2]
    body = [x for x in lines[fences[0] + 1 : fences[1]] if x.strip()]
    assert len(body) == 1, f"README's '{heading}' should hold one command"
    return body[0]


def test_ci_runs_the_readmes_commands_as_written() -> None:
    """CI installs the project exactly as the README says: a plain install, never editable."""
    ci = (REPO / ".ci" / "run").read_text(encoding="utf-8")
    for heading in ("Set up and run", "Run the tests"):
        command = _readme_command(heading)
        assert " -e" not in command and "--editable" not in command, command
        assert any(command in line for line in ci.splitlines()), f".ci/run does not run: {command}"


def test_the_readmes_python_examples_run(tmp_path: Path) -> None:
    """Every ```python block of the README runs as written, with the installed pcavoid, from a
    folder holding the sample logs (not the checkout, which would shadow the installation)."""
    blocks = re.findall(r"```python\n(.*?)```", (REPO / "README.md").read_text(encoding="utf-8"), re.S)
    assert blocks
    (tmp_path / "sample_logs").symlink_to(REPO / "sample_logs")
    for code in blocks:
        done = run_python(code, cwd=tmp_path)
        assert done.stdout.strip(), code
