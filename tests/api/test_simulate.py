"""``pcavoid.simulate``: a study as a library call, the same folder as ``pcavoid simulate``
writes, typed results (runs, the summary with its intervals, the paired comparisons)."""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest
from click.testing import CliRunner
from pcavoid_cli.main import main

import pcavoid
from pcavoid.errors import ConfigError
from pcavoid.io.worlds import load_worlds
from pcavoid.sim.loop import Outcome, SimSettings
from pcavoid.sim.sensors import Noise
from pcavoid.studies.simulate import SimPlan
from tests.conftest import REPO

WORLDS = str(REPO / "sample_logs" / "worlds.json")
KERNELS = ["greedy", "erosion"]


def test_the_library_writes_the_folder_the_command_line_writes(tmp_path: Path) -> None:
    study = pcavoid.simulate(WORLDS + ":1-2", kernels=KERNELS, trials=2, output=tmp_path / "lib")
    args = ["simulate", WORLDS + ":1-2", "--kernel", "greedy", "--kernel", "erosion", "--trials", "2"]
    result = CliRunner().invoke(main, [*args, "-o", str(tmp_path / "cli")])
    assert result.exit_code == 0, result.output
    written = sorted(p.name for p in (tmp_path / "cli").iterdir())
    assert sorted(p.name for p in (tmp_path / "lib").iterdir()) == written
    for name in written:
        if not name.endswith((".png", ".html")):  # the page names its folder
            assert (tmp_path / "lib" / name).read_bytes() == (tmp_path / "cli" / name).read_bytes(), name
    assert study.folder == tmp_path / "lib"
    assert all(p.parent == study.folder and p.exists() for p in [*study.files, *study.logs])
    assert {p.name for p in study.files} | {p.name for p in study.logs} <= set(written)


def test_the_result_is_typed(tmp_path: Path) -> None:
    study = pcavoid.simulate(WORLDS, kernels=KERNELS, trials=2)
    assert isinstance(study, pcavoid.Study) and study.folder is None and study.logs == []
    assert len(study.runs) == len(study.worlds) * 2 * 2
    assert [c.label for c in study.configs] == [c.label for c in study.plan.run.configs]
    for c, summary in enumerate(study.configs):
        runs = [r for r in study.runs if r.config == c]
        assert summary.runs == len(runs)
        assert summary.success.k == sum(r.outcome is Outcome.SUCCESS for r in runs)
        assert summary.success.low <= summary.success.rate <= summary.success.high
    assert [(x.a, x.b) for x in study.comparisons] == [(1, 0)]
    assert not study.lost and study.failed == []


def test_worlds_records_a_plan_and_an_execution() -> None:
    worlds = load_worlds(WORLDS)[:1]
    sim = SimSettings(noise=Noise(sigma=0.01))
    a = pcavoid.simulate(worlds, kernels="greedy", sim=sim, trials=1, seed=4, jobs=2)
    plan = SimPlan.from_options(
        pcavoid.GridOptions(kernels=(pcavoid.parse_kernel("greedy"),)), sim, trials=1, seed=4
    )
    b = pcavoid.simulate(worlds[0], plan=plan)
    assert [(r.seed, r.outcome, r.time_s) for r in a.runs] == [(r.seed, r.outcome, r.time_s) for r in b.runs]
    with pytest.raises(ConfigError, match="either a plan or the grid's keywords"):
        pcavoid.simulate(worlds, plan=plan, kernels="greedy")
    with pytest.raises(ConfigError, match="given twice"):
        pcavoid.simulate([worlds[0], worlds[0]], kernels="greedy", trials=1)
    with pytest.raises(pcavoid.LogError, match="4 worlds, more than the 1 a study may have"):
        pcavoid.simulate(WORLDS, kernels="greedy", max_worlds=1)
    with pytest.raises(ConfigError, match="keep_logs must be one of none, failed, all, got 'some'"):
        pcavoid.simulate(worlds, kernels="greedy", keep_logs="some")


def test_a_world_that_cannot_be_simulated_is_a_warning(monkeypatch: pytest.MonkeyPatch) -> None:
    import pcavoid.studies.simulate as simulate

    real = simulate.simulate_one

    def flaky(world: object, plan: object) -> object:
        if getattr(world, "name", "") == "generated_2":
            raise RuntimeError("the world broke")
        return real(world, plan)  # type: ignore[arg-type]

    monkeypatch.setattr(simulate, "simulate_one", flaky)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        study = pcavoid.simulate(WORLDS + ":1-2", kernels="greedy", trials=1, retries=0)
    assert study.lost and [w for w, _ in study.failed] == ["generated_2"]
    assert [str(w.message) for w in caught if w.category is pcavoid.PcavoidWarning] == [
        "world generated_2 was not simulated: RuntimeError: the world broke"
    ]
