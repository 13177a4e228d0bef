"""The run records (pcavoid.frames.spec) and the one pipeline (pcavoid.frames.pipeline), without click."""

from __future__ import annotations

import dataclasses
import math
import threading
from pathlib import Path

import pytest
from pcavoid_cli.main import main
from pcavoid_cli.options import grid_from_values
from pcavoid_cli.source_options import source_from_values

from pcavoid.core import Edge, NoReturn, Settings, config_grid, parse_kernel
from pcavoid.core.records import Mount
from pcavoid.errors import ConfigError
from pcavoid.frames.pipeline import open_frames
from pcavoid.frames.spec import GridOptions, RunSpec, Source
from pcavoid.jobs.grid_file import load_grid
from pcavoid.jobs.replay import replay
from pcavoid.jobs.sweep import SweepPlan

SAMPLES = Path(__file__).resolve().parents[2] / "sample_logs"


def _cli_values(command: str, *args: str) -> dict[str, object]:
    """The option values click parses for ``pcavoid COMMAND LOG ARGS`` (nothing is run)."""
    ctx = main.commands[command].make_context(command, ["log.mcap", *args])
    return dict(ctx.params)


def test_the_defaults_of_the_options_are_the_librarys() -> None:
    values = _cli_values("replay")
    everything = grid_from_values(values, given=set(values))  # every default, as if typed
    assert everything.run() == GridOptions().run()
    assert GridOptions().run() == RunSpec(
        config_grid([parse_kernel("greedy"), parse_kernel("gaussian")]), Settings()
    )
    assert source_from_values(values) == Source()


def test_only_the_options_given_are_set() -> None:
    values = _cli_values("sweep", "-o", "out", "--alpha", "1,2", "--no-return", "nan", "--edge", "wrap")
    grid = grid_from_values(values, given={"alpha", "edge"})
    assert grid.alpha == (1.0, 2.0) and grid.edge is Edge.WRAP
    assert grid.no_return == frozenset({NoReturn.NAN})  # a flag: set when given
    assert grid.beta is None and grid.kernels is None and grid.fov is None


def test_the_command_line_lays_over_a_grid_file(tmp_path: Path) -> None:
    path = tmp_path / "grid.yaml"
    path.write_text("alpha: [1, 2]\nbeta: [0, 3]\nfov: 270\nseed: 4\ntopic: /front\nrank_by: regret_mean\n")
    cli = GridOptions(alpha=(5.0,), rank_by="spike_rate")
    merged = cli.over(load_grid(path))
    assert merged.alpha == (5.0,) and merged.beta == (0.0, 3.0)
    assert merged.fov == 270.0 and merged.seed == 4 and merged.rank_by == "spike_rate"
    plan = SweepPlan.from_options(merged, where=path)
    assert plan.source.topics == ("/front",) and plan.options.seed == 4
    assert plan.options.robot_width is None  # as wide as the robot: the Jackal's 0.33 m
    assert plan.options.corridor_width == pytest.approx(0.33)
    assert [c.alpha for c in plan.run.configs] == [5.0] * 4 and plan.run.settings.fov_deg == 270.0
    named = SweepPlan.from_options(merged, Source(topics=("/rear",)))
    assert named.source.topics == ("/rear",)  # a --topic beats the file's


def test_bad_grids_and_plans_are_refused_naming_the_problem(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="wrap needs a full circle"):
        GridOptions(edge=Edge.WRAP).run()
    with pytest.raises(ConfigError, match=r"g\.yaml: .*more than the limit of 3"):
        GridOptions(alpha=(1.0, 2.0)).run(max_configs=3, where=tmp_path / "g.yaml")
    with pytest.raises(ConfigError, match="'nope' is not a metric"):
        SweepPlan.from_options(GridOptions(rank_by="nope"))
    with pytest.raises(ConfigError, match="one scan topic per log"):
        SweepPlan(GridOptions().run(), Source(topics=("/a", "/b")))
    with pytest.raises(ConfigError, match="at least one configuration"):
        RunSpec(())


def test_a_source_is_checked_and_frozen() -> None:
    with pytest.raises(ConfigError, match="--z-min 1 is above --z-max 0"):
        Source(z_band=(1.0, 0.0))
    with pytest.raises(ConfigError, match="a height must be a number"):
        Source(z_band=(math.nan, 1.0))
    assert Source(z_band=(0.5, 0.5)).z_band == (0.5, 0.5)  # closed: exactly that height
    source = Source(topics=["/scan"], mounts={"/laser": Mount(1.0)})  # type: ignore[arg-type]
    assert source.topics == ("/scan",) and source.mounts == {"laser": Mount(1.0)}
    with pytest.raises(dataclasses.FrozenInstanceError):
        source.strict = True  # type: ignore[misc]
    assert not source.windowed and Source(end="+1").windowed


def test_open_frames_frames_a_scan_log_and_a_ring() -> None:
    with open_frames(SAMPLES / "corridor.mcap") as frames:
        assert frames.streams == ["/scan"] and not frames.ring
        counted = sum(len(b) for b in frames)
    run = GridOptions().run()
    assert counted == replay(SAMPLES / "corridor.mcap", run).frames
    with open_frames(SAMPLES / "sonar_ring.bag", batch_frames=7) as frames:
        assert frames.ring and len(frames.streams) == 1
        sizes = [len(b) for b in frames]
    assert max(sizes) <= 7 and sum(sizes) > 7
    with open_frames(SAMPLES / "corridor.mcap", Source(start="+1", end="+2")) as frames:
        windowed = sum(len(b) for b in frames)
    assert 0 < windowed < counted


def _read_ahead_threads() -> list[str]:
    return [t.name for t in threading.enumerate() if t.name == "pcavoid-prefetch"]


def test_stopping_early_stops_the_read_ahead() -> None:
    with open_frames(SAMPLES / "corridor.mcap", batch_frames=10) as frames:
        first = next(iter(frames))
        assert _read_ahead_threads()  # reading ahead of the consumer
    assert len(first) == 10 and not _read_ahead_threads()

    def fail_after_one() -> None:
        with open_frames(SAMPLES / "corridor_ros1.bag", batch_frames=10) as frames:
            next(iter(frames))
            raise RuntimeError("a consumer that fails")

    with pytest.raises(RuntimeError):
        fail_after_one()
    assert not _read_ahead_threads()


def test_the_topics_are_named_before_the_window_fails() -> None:
    named: list[list[str]] = []
    with (
        pytest.raises(ConfigError, match="ends before it starts"),
        open_frames(SAMPLES / "corridor.mcap", Source(start="+2", end="+1"), on_select=named.append),
    ):
        pass
    assert named == [["/scan"]]


def test_empty_grid_lists_are_refused() -> None:
    for name in ("kernels", "alpha", "beta", "sector_width"):
        with pytest.raises(ConfigError, match=f"{name}: the list is empty"):
            GridOptions(**{name: ()}).run()  # type: ignore[arg-type]
