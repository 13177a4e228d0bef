"""The ``pcavoid`` console script: process-wide defaults, set before numpy loads, then the CLI.

numpy's BLAS (OpenBLAS in the wheels; MKL or BLIS in some builds) starts a pool of threads,
one per core, when numpy is imported, and its idle threads spin after each call. pcavoid's
matrix products are small (a sector kernel times a batch of at most 512 frames) and a sweep
parallelises with processes, so the pool only costs: start-up time, and cores taken from the
log-reading thread and the sweep's workers. When the user has set none of the variables below,
the command runs its BLAS on one thread; a user who sets any of them gets exactly what they set.
See docs/decisions.md ("Start-up and threads") for the measurements.

The library (``import pcavoid``) sets nothing: only this entry point does.
"""

from __future__ import annotations

import gc
import os
from collections.abc import MutableMapping

#: The thread-count variables of the BLAS and OpenMP runtimes numpy may be built with.
THREAD_VARIABLES = (
    "OPENBLAS_NUM_THREADS",
    "GOTO_NUM_THREADS",
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "BLIS_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
)


def one_thread_defaults(environ: MutableMapping[str, str]) -> bool:
    """Set every variable of :data:`THREAD_VARIABLES` to 1 unless the user set any of them.

    Returns whether it set them. Child processes (a sweep's workers) inherit the environment.
    """
    if any(name in environ for name in THREAD_VARIABLES):
        return False
    for name in THREAD_VARIABLES:
        environ[name] = "1"
    return True


def main() -> None:
    """The console script's entry point.

    When the command is done (click ends it with ``SystemExit``), every object still alive is
    moved out of the garbage collector's reach (:func:`gc.freeze`): the interpreter's last
    collection at exit then does not walk numpy's, click's and pcavoid's objects once more
    (about 15 ms on the development machine, a tenth of a replay of a small log). Outputs are
    closed by then (every writer is a context manager) and exit handlers still run; the only
    difference is that cyclic garbage left at exit is not collected, which Python does not
    promise anyway.
    """
    one_thread_defaults(os.environ)
    from pcavoid_cli.main import main as cli

    try:
        cli()
    finally:
        gc.freeze()
