"""The parameter grid of a run: every combination of kernels, alphas, betas and sector widths
as :class:`~pcavoid.core.engine.Config` points, and the limit on how many a run may have
(checked before any is made, so a grid of a billion points is refused, not built)."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

from pcavoid.core.engine import Config
from pcavoid.core.kernels import Kernel
from pcavoid.errors import ConfigError


def config_grid(
    kernels: Sequence[Kernel],
    alphas: Sequence[float] = (1.0,),
    betas: Sequence[float] = (1.0,),
    widths_deg: Sequence[float] = (5.0,),
    *,
    max_configs: int | None = None,
) -> list[Config]:
    """Every combination, kernels varying slowest and sector widths fastest.

    With ``max_configs``, a grid of more combinations is refused (:func:`check_grid_size`)
    before any is made.
    """
    if max_configs is not None:
        check_grid_size(len(kernels), len(alphas), len(betas), len(widths_deg), max_configs)
    return [Config(k, a, b, w) for k, a, b, w in itertools.product(kernels, alphas, betas, widths_deg)]


def check_grid_size(kernels: int, alphas: int, betas: int, widths: int, max_configs: int) -> None:
    """:class:`ConfigError` saying how many configurations the grid makes, when over ``max_configs``."""
    n = kernels * alphas * betas * widths
    if n > max_configs:
        sizes = f"{_count(kernels, 'kernel')} x {alphas} alpha x {betas} beta"
        sizes += f" x {_count(widths, 'sector width')}"
        raise ConfigError(
            f"the grid makes {n:,} configurations ({sizes}), more than the limit of {max_configs:,}:"
            f" narrow the grid, or pass --max-configs {n} to run them all (docs/metrics.md says what"
            " each costs)"
        )


def _count(n: int, what: str) -> str:
    return f"{n} {what}" if n == 1 else f"{n} {what}s"
