"""Shared fixtures: paths to the sample logs and to ../shared/real_logs (skipped when absent).

The tests exercise the *installed* pcavoid, as a user gets it from ``pip install .``, not the
source tree that pytest puts on ``sys.path``: a module missing from the package fails the tests
here instead of failing for every user. (An editable install, ``pip install -e``, serves the
source tree and works too; CI uses a plain install.)
"""

from __future__ import annotations

import importlib
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pytest
from hypothesis import settings

# CI runs the property tests on a fixed sequence of examples (a submission must not fail on a
# draw); locally they explore new examples on every run.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

REPO = Path(__file__).resolve().parents[1]


def _import_installed() -> tuple[Path, Path]:
    """Import ``pcavoid`` and ``pcavoid_cli`` with the checkout hidden from ``sys.path``.

    Once the top-level packages come from the installation, every submodule does too (Python
    looks them up in the package's own ``__path__``).
    """
    if "pcavoid" in sys.modules:  # a worker process that unpickled a test function first
        return Path(str(sys.modules["pcavoid"].__file__)).parent, Path(
            str(importlib.import_module("pcavoid_cli").__file__)
        ).parent
    checkout = [p for p in sys.path if Path(p or os.curdir).resolve() in (REPO, REPO / "cli")]
    sys.path[:] = [p for p in sys.path if p not in checkout]
    try:
        pcavoid = importlib.import_module("pcavoid")
        cli = importlib.import_module("pcavoid_cli")
    except ImportError as err:
        raise RuntimeError(
            f"pcavoid is not installed ({err}); the tests run against the installed package: "
            "python -m pip install '.[test]'"
        ) from err
    finally:
        # The checkout goes to the end, not back to the front: `tests` and `sample_logs` stay
        # importable, and worker processes (which copy sys.path) import the installed pcavoid too.
        sys.path.extend(checkout or [str(REPO)])
    return Path(str(pcavoid.__file__)).parent, Path(str(cli.__file__)).parent


INSTALLED_PCAVOID, INSTALLED_CLI = _import_installed()


def pytest_report_header() -> list[str]:
    return [f"pcavoid under test: {INSTALLED_PCAVOID} (cli: {INSTALLED_CLI})"]


def run_python(code: str, **kwargs: Any) -> subprocess.CompletedProcess[str]:
    """Run ``code`` in a fresh interpreter outside the checkout (so it imports the installed pcavoid)."""
    kwargs.setdefault("cwd", tempfile.gettempdir())
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, **kwargs)


def npm_ci(
    source: Path, files: Sequence[str], modules: Sequence[str], work: Path, timeout_s: float = 120
) -> Path:
    """A folder with ``files`` of ``source`` and the node_modules its package-lock.json pins.

    ``source`` itself when its node_modules already holds every one of ``modules``; otherwise
    ``npm ci`` into ``work``. Skips the test, with the reason, where node or npm is missing or
    ``npm ci`` fails or times out (the npm registry unreachable).
    """
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        pytest.skip(f"node and npm are needed for the check in {source.relative_to(REPO)} (not on PATH)")
    if all((source / "node_modules" / m / "package.json").is_file() for m in modules):
        return source
    for name in ("package.json", "package-lock.json", *files):
        shutil.copy(source / name, work / name)
    try:
        done = subprocess.run(
            [npm, "ci", "--no-audit", "--no-fund", "--loglevel=error", "--fetch-retries=1"],
            cwd=work,
            capture_output=True,
            text=True,
            timeout=timeout_s,
            env={**os.environ, "npm_config_update_notifier": "false"},
        )
    except subprocess.TimeoutExpired:
        pytest.skip(f"npm ci did not finish in {timeout_s:g} s (is the npm registry reachable?)")
    if done.returncode != 0:
        said = [ln for ln in done.stderr.splitlines() if ln.strip() and "complete log" not in ln]
        pytest.skip(f"npm ci failed (is the npm registry reachable?): {(said or ['no output'])[0]}")
    return work


SAMPLES = REPO / "sample_logs"
REAL_LOGS = Path(os.environ.get("PCAVOID_REAL_LOGS", REPO.parent / "shared" / "real_logs"))

#: The real LaserScan logs of ../shared/real_logs: (path relative to it, scan topic, messages).
REAL_SCAN_LOGS = [
    ("ros1/hokuyo_scan_matcher_demo.bag", "/scan", 360),
    ("ros1/sick_lms1xx_radar.bag", "/sick_lms_1xx/scan", 89),
    ("ros1/utm30_tilt_laser.bag", "/scan", 178),
    ("ros1/tiago_laser.bag", "/scan", 274),
    ("ros2/lidar360_nov1", "/scan", 436),
]

SAMPLE_CORRIDOR_LOGS = ["corridor.mcap", "corridor_ros1.bag", "corridor_ros2", "corridor_ros2_mcap"]


def real_log(rel: str) -> Path:
    path = REAL_LOGS / rel
    if not path.exists():
        pytest.skip(f"real log {rel} is not here (../shared/real_logs is absent)")
    return path


@pytest.fixture(autouse=True)
def _environment_restored() -> Any:
    """Each test sees the environment the session started with. A Dask cluster started inside
    the test process sets ``MALLOC_TRIM_THRESHOLD_`` in ``os.environ``; every later ``pcavoid``
    subprocess inherited it and ran 3x slower (15 s -> 45 s, two thirds of it in the kernel
    unmapping numpy's temporaries), which failed the hostile-worlds budget in a full run."""
    saved = dict(os.environ)
    yield
    if dict(os.environ) != saved:
        os.environ.clear()
        os.environ.update(saved)


@pytest.fixture
def samples() -> Path:
    return SAMPLES
