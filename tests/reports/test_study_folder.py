"""The simulation folder: tables that parse, real PNGs, and a page that links only what is there."""

from __future__ import annotations

import csv
import dataclasses
import json
import re
from collections.abc import Iterator
from fnmatch import fnmatchcase
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote

import numpy as np
import pytest
from matplotlib.image import imread

from pcavoid.core.engine import Config
from pcavoid.core.kernels import KERNELS, Kernel
from pcavoid.outputs.files import SIMULATE_MARKER, atomic_folder, output_patterns, sim_log_name
from pcavoid.reports.study_folder import write_simulation
from pcavoid.reports.study_plots import select_worlds
from pcavoid.reports.study_tables import RUN_COLUMNS, SUMMARY_COLUMNS
from pcavoid.sim.loop import Outcome, RunResult
from pcavoid.sim.summary import summarize
from pcavoid.sim.world import World, generate_world

ODD_WORLD = '<script>alert("w")</script> & =1'
ODD_KERNEL = "odd<b>&"


@pytest.fixture(scope="module")
def odd_kernel() -> Iterator[Kernel]:
    """A kernel whose name (and so its label) needs escaping in HTML."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setitem(KERNELS, ODD_KERNEL, dataclasses.replace(KERNELS["box"], name=ODD_KERNEL))
        yield Kernel(ODD_KERNEL)


def _trace(world: World, to: tuple[float, float], n: int = 12) -> np.ndarray:
    sx, sy, yaw = world.start
    t = np.linspace(0.0, 1.0, n)
    return np.column_stack([sx + t * (to[0] - sx), sy + t * (to[1] - sy), np.full(n, yaw)]).astype(np.float32)


def _study(worlds: list[World], n_configs: int, seeds: int = 2) -> list[RunResult]:
    """Configuration 0 collides in every world but the first; the others reach the goal."""
    out = []
    for world in worlds:
        for c in range(n_configs):
            for s in range(seeds):
                crash = c == 0 and world.index != worlds[0].index
                hit = (world.start[0] + 0.3 * s, world.start[1] + 2.5)
                out.append(
                    RunResult(
                        world=world.name,
                        world_index=world.index,
                        config=c,
                        seed=s,
                        outcome=Outcome.COLLISION if crash else Outcome.SUCCESS,
                        time_s=3.5 if crash else 12.25 + c,
                        path_m=2.5 if crash else 10.0,
                        score=0.0 if crash else 0.3,
                        steps=35 if crash else 122,
                        blocked_steps=c,
                        contact=hit if crash else None,
                        trace=_trace(world, hit if crash else world.goal),
                    )
                )
    return out


class _Links(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.refs: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        for key, value in attrs:
            if key in ("href", "src") and value is not None and not value.startswith("data:"):  # no file
                self.refs.append(value)


@pytest.fixture(scope="module")
def written(
    tmp_path_factory: pytest.TempPathFactory, odd_kernel: Kernel
) -> tuple[Path, list[Path], list[RunResult], list[Config]]:
    worlds = [generate_world(0, 0.05), dataclasses.replace(generate_world(3, 0.05), name=ODD_WORLD)]
    configs = [Config(Kernel("greedy")), Config(odd_kernel, alpha=2.0, sector_width_deg=10.0)]
    results = _study(worlds, len(configs))
    summary = summarize(results, configs)
    folder = tmp_path_factory.mktemp("simulate") / "sim"
    kept = sim_log_name("world_3", 0, 1)
    with atomic_folder(folder, SIMULATE_MARKER) as tmp:
        (tmp / kept).write_bytes(b"\x89MCAP0\r\n")  # the caller's log, kept beside the results
        files = write_simulation(
            tmp,
            results,
            configs,
            {w.name: w for w in worlds},
            summary,
            settings_info={"sensor": "laser <720 beams>", "trials": 2, "noise": {"sigma": 0.01}},
            logs=[Path(kept)],
        )
        files = [folder / p.name for p in files]
    return folder, files, results, configs


def test_runs_tables_parse_with_one_row_per_run(
    written: tuple[Path, list[Path], list[RunResult], list[Config]],
) -> None:
    folder, _, results, configs = written
    with (folder / "runs.csv").open(newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    lines = (folder / "runs.jsonl").read_text(encoding="utf-8").splitlines()
    records = [json.loads(line) for line in lines]
    assert len(rows) == len(records) == len(results) == 8
    assert list(rows[0]) == list(RUN_COLUMNS) == list(records[0])
    for row, rec, r in zip(rows, records, results, strict=True):
        assert rec["world"] == r.world and row["world"] == ("'" if r.world.startswith("=") else "") + r.world
        assert int(row["config"]) == rec["config"] == r.config
        assert rec["kernel"] == configs[r.config].kernel.label and row["kernel"] == rec["kernel"]
        assert float(row["alpha"]) == rec["alpha"] == configs[r.config].alpha
        assert float(row["sector_width_deg"]) == configs[r.config].sector_width_deg
        assert row["outcome"] == rec["outcome"] == r.outcome.value
        assert float(row["time_s"]) == rec["time_s"] == r.time_s
        assert int(row["steps"]) == rec["steps"] == r.steps
        if r.contact is None:
            assert row["contact_x"] == row["contact_y"] == ""
            assert rec["contact_x"] is None and rec["contact_y"] is None
        else:
            assert (float(row["contact_x"]), float(row["contact_y"])) == pytest.approx(r.contact)
            assert (rec["contact_x"], rec["contact_y"]) == pytest.approx(r.contact)


def test_runs_tables_read_with_pandas(
    written: tuple[Path, list[Path], list[RunResult], list[Config]],
) -> None:
    pd = pytest.importorskip("pandas")
    folder, _, results, _ = written
    a = pd.read_csv(folder / "runs.csv")
    b = pd.read_json(folder / "runs.jsonl", lines=True)
    assert list(a.columns) == list(b.columns) == list(RUN_COLUMNS) and len(a) == len(b) == len(results)
    assert a["contact_x"].isna().sum() == b["contact_x"].isna().sum() == 6
    assert list(a["score"]) == [r.score for r in results]
    # pandas parses JSON floats fast but not exactly unless asked (0.3 -> 0.30000000000000004)
    exact = pd.read_json(folder / "runs.jsonl", lines=True, precise_float=True)
    assert list(exact["score"]) == [r.score for r in results]
    assert list(b["outcome"]) == [r.outcome.value for r in results]


def test_summary_and_comparisons(written: tuple[Path, list[Path], list[RunResult], list[Config]]) -> None:
    folder, _, _, configs = written
    with (folder / "summary.csv").open(newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == list(SUMMARY_COLUMNS) and len(rows) == 2
    assert rows[0]["successes"] == "2" and rows[0]["collisions"] == "2" and rows[1]["successes"] == "4"
    assert float(rows[0]["success_rate"]) == 0.5 and float(rows[0]["success_low"]) < 0.5
    assert float(rows[1]["success_high"]) == 1.0 and rows[0]["mean_time_s"] == "12.25"
    data = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    assert data["settings"] == {"sensor": "laser <720 beams>", "trials": 2, "noise": {"sigma": 0.01}}
    assert data["baseline"] == 0 and data["configurations"][1]["label"] == configs[1].label
    (cmp,) = data["comparisons"]
    assert (cmp["a"], cmp["b"], cmp["worlds"], cmp["success_diff"]) == (1, 0, 2, 0.5)
    assert cmp["success_verdict"] == "not supported" and "only 2 worlds" in cmp["note"]
    with (folder / "comparisons.csv").open(newline="", encoding="utf-8") as f:
        (row,) = list(csv.DictReader(f))
    assert row["success_verdict"] == "not supported" and float(row["success_diff"]) == 0.5
    assert row["comparable"] == "true"


def test_every_figure_is_a_real_png(written: tuple[Path, list[Path], list[RunResult], list[Config]]) -> None:
    folder, files, _, _ = written
    pngs = sorted(p.name for p in files if p.suffix == ".png")
    assert pngs == sorted(
        ["rates.png", "trajectories_generated_0.png", "trajectories_script_alert_w_script_1.png"]
    )
    for name in pngs:
        data = (folder / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        image = imread(folder / name)
        assert image.ndim == 3 and image.shape[0] > 300 and image.shape[1] > 300
        assert float(np.ptp(image[..., :3])) > 0.5  # something is drawn


def test_the_page_links_only_files_that_exist_and_escapes_labels(
    written: tuple[Path, list[Path], list[RunResult], list[Config]],
) -> None:
    folder, _, _, _ = written
    page = (folder / "index.html").read_text(encoding="utf-8")
    parser = _Links()
    parser.feed(page)
    refs = [unquote(r) for r in parser.refs]
    assert {"runs.csv", "runs.jsonl", "summary.csv", "summary.json", "comparisons.csv", "rates.png"} <= set(
        refs
    )
    assert sim_log_name("world_3", 0, 1) in refs
    for ref in refs:
        assert "://" not in ref and not ref.startswith("/")
        assert (folder / ref).is_file(), ref
    assert ODD_WORLD not in page and "<script>" not in page and ODD_KERNEL not in page
    assert "&lt;script&gt;alert(&quot;w&quot;)&lt;/script&gt; &amp; =1 (world 3)" in page
    assert "odd&lt;b&gt;&amp;" in page and "laser &lt;720 beams&gt;" in page
    assert re.search(r"<td>#1</td><td>odd&lt;b&gt;&amp;:radius=4 a=2 b=1 w=10</td>", page)


def test_the_manifest_owns_every_file_written(
    written: tuple[Path, list[Path], list[RunResult], list[Config]],
) -> None:
    folder, files, _, _ = written
    manifest = json.loads((folder / SIMULATE_MARKER).read_text(encoding="utf-8"))
    assert manifest["complete"] is True
    names = sorted(p.name for p in folder.iterdir())
    assert sorted([*manifest["files"], SIMULATE_MARKER]) == names
    assert {p.name for p in files} | {sim_log_name("world_3", 0, 1), SIMULATE_MARKER} == set(names)
    patterns = output_patterns(SIMULATE_MARKER, ["png"])
    for name in names:
        assert any(fnmatchcase(name, p) for p in patterns), name


def test_svg_figures_and_a_second_run_into_the_same_folder(tmp_path: Path) -> None:
    worlds = [generate_world(1, 0.05)]
    configs = [Config(Kernel("greedy"))]
    results = _study(worlds, 1, seeds=1)
    folder = tmp_path / "out"
    for fmt in ("png", "svg"):
        with atomic_folder(folder, SIMULATE_MARKER, fmt) as tmp:
            write_simulation(
                tmp,
                results,
                configs,
                {worlds[0].name: worlds[0]},
                summarize(results, configs),
                settings_info={},
                fmt=fmt,
            )
    names = {p.name for p in folder.iterdir()}
    assert {"rates.svg", "trajectories_generated_1.svg"} <= names
    assert "rates.png" not in names  # the earlier run's figures are replaced, not left behind
    assert '<img src="rates.svg"' in (folder / "index.html").read_text(encoding="utf-8")


def test_a_log_outside_the_folder_is_refused(tmp_path: Path) -> None:
    world = generate_world(0, 0.05)
    configs = [Config(Kernel("greedy"))]
    results = _study([world], 1, seeds=1)
    for bad in (Path("missing.mcap"), Path("../x.mcap"), tmp_path / "abs.mcap"):
        with pytest.raises(ValueError, match="inside the simulation folder"):
            write_simulation(
                tmp_path,
                results,
                configs,
                {world.name: world},
                summarize(results, configs),
                settings_info={},
                logs=[bad],
            )


def test_selected_worlds_are_the_first_then_the_most_disputed() -> None:
    worlds = [generate_world(i, 0.05) for i in range(10)]
    results = _study(worlds, 2, seeds=1)
    # configuration 0 crashes everywhere but world 0: worlds 1.. are disputed, world 0 is not
    assert select_worlds(results, 2)[0] == "generated_0"
    assert select_worlds(results, 2) == [f"generated_{i}" for i in range(6)]
    agree = [r for r in results if r.world in ("generated_0", "generated_5")] + [
        dataclasses.replace(r, outcome=Outcome.SUCCESS, score=0.3)
        for r in results
        if r.world in ("generated_1", "generated_2")
    ]
    assert select_worlds(agree, 2) == ["generated_0", "generated_5", "generated_1", "generated_2"]
    assert select_worlds(agree, 2, limit=2) == ["generated_0", "generated_5"]
    assert select_worlds([], 2) == []
