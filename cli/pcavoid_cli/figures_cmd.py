"""``pcavoid figures``: the paper's figures 1-3 (a thin layer over pcavoid.reports.figures)."""

from __future__ import annotations

from pathlib import Path

import click

from pcavoid_cli.common import command, debug_option, handle_errors
from pcavoid_cli.option_groups import choice_option
from pcavoid_cli.options import format_option


@command
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path, file_okay=False),
    required=True,
    help="Folder to write figure1, figure2 and figure3 into (made if missing).",
)
@click.option(
    "--kernel", "kernel", default="gaussian", show_default=True, metavar="SPEC", help="Kernel of figure 3."
)
@click.option("--alpha", type=float, default=1.0, show_default=True, help="Range exponent of eq. 1.")
@click.option(
    "--beta", type=float, default=0.0, show_default=True, help="Alignment exponent (section 5 uses 0)."
)
@choice_option("--edge", choices=["truncate", "renormalize"], help="Kernel at the edges.")
@format_option
@handle_errors
@debug_option
def figures(output: Path, kernel: str, alpha: float, beta: float, edge: str, fmt: str) -> None:
    """Draw the paper's figures 1-3 from the test profile of ALGORITHM.md section 5.

    Figure 1: P over sectors with the isolated maximum A. Figure 2: the weighing functions of
    the registry. Figure 3: P (solid) and Q (broken) with A, B and D.
    """
    from pcavoid.core import Config, Edge, parse_kernel

    k = parse_kernel(kernel)
    Config(k, alpha, beta)  # validates alpha and beta
    from pcavoid.outputs.files import FIGURES_MARKER, atomic_folder
    from pcavoid.reports.figures import paper_figures

    with atomic_folder(output, FIGURES_MARKER, fmt, any_folder=True) as tmp:
        paths = paper_figures(tmp, k, alpha, beta, fmt=fmt, edge=Edge(edge))
    for p in paths:
        click.echo(str(output / p.name))
