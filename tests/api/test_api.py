"""The Python API (``pcavoid.replay``, ``pcavoid.sweep``): the same rows as the command line's
files, P and Q bit for bit the arrays the replay decided on, errors and warnings as documented."""

from __future__ import annotations

import io
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from pcavoid_cli.main import main

import pcavoid
from pcavoid.core.decision import decide
from pcavoid.core.engine import Evaluator, GroupWork
from pcavoid.frames.pipeline import open_frames
from pcavoid.io.writers import write_mcap
from tests.conftest import REPO
from tests.hostile import scans

SAMPLES = REPO / "sample_logs"
CORRIDOR = SAMPLES / "corridor.mcap"
KERNELS = ["greedy", "gaussian:w=1.5", "triangular"]


def _cli(*args: str) -> None:
    result = CliRunner().invoke(main, list(args))
    assert result.exit_code == 0, result.output


@pytest.fixture(scope="module")
def decisions() -> pcavoid.Decisions:
    return pcavoid.replay(CORRIDOR, kernels=KERNELS, alpha=[1, 2], sector_width=[5, 10])


def test_the_table_is_the_parquet_file_of_the_command_line(
    decisions: pcavoid.Decisions, tmp_path: Path
) -> None:
    out = tmp_path / "d.parquet"
    _cli(
        "replay",
        str(CORRIDOR),
        "-o",
        str(out),
        *(a for k in KERNELS for a in ("--kernel", k)),
        "--alpha",
        "1,2",
        "--sector-width",
        "5,10",
    )
    table = decisions.to_arrow()
    assert len(decisions) == table.num_rows == 200 * 12
    assert table.equals(pq.read_table(out))
    assert table.schema.field("kernel").type.value_type == "string"  # dictionary-encoded


def test_to_a_text_stream_is_the_csv_of_the_command_line(tmp_path: Path) -> None:
    csv = tmp_path / "d.csv"
    _cli("replay", str(CORRIDOR), "-o", str(csv))
    stream = io.StringIO()
    d = pcavoid.replay(CORRIDOR, output=stream, keep=False)
    assert stream.getvalue().encode() == csv.read_bytes()
    assert d.rows_written == 400 and len(d) == 0


def test_p_and_q_are_the_arrays_the_replay_decided_on(decisions: pcavoid.Decisions) -> None:
    """Bit for bit: the evaluator's own P and Q of each batch, seen through ``observe``."""
    run = decisions.run
    evaluator = Evaluator(run.configs, run.settings)
    seen: list[GroupWork] = []
    starts = []
    with open_frames(CORRIDOR, batch_frames=evaluator.batch_frames()) as frames:
        start = 0
        for batch in frames:
            evaluator.evaluate(batch, observe=seen.append)
            starts += [start] * len(evaluator.grids())
            start += len(batch)
    assert start == decisions.frames
    checked = 0
    for work, first in zip(seen, starts, strict=True):
        for c, (gi, ai, ki) in enumerate(evaluator.slots):
            if gi != work.index:
                continue
            for row in (0, work.p.shape[1] // 2, work.p.shape[1] - 1):
                f = decisions.frame(first + row, config=c)
                np.testing.assert_array_equal(f.r, work.ranges[row])
                np.testing.assert_array_equal(f.p, work.p[ai, row])
                np.testing.assert_array_equal(f.q, work.q[ki, ai, row])
                assert f.sector == int(work.decisions.sector[ki, ai, row])
                checked += 1
    assert checked >= 12 * 3


def test_the_arrays_remake_every_decision(decisions: pcavoid.Decisions) -> None:
    table = decisions.to_arrow().to_pydict()
    n_cfg = len(decisions.configs)
    for c in range(n_cfg):
        a = decisions.arrays(config=c)
        assert a.q.shape == a.p.shape == a.r.shape == (200, len(a.centers_deg))
        centers = np.radians(a.centers_deg)
        again = decide(a.q, centers, 0.0, a.r, decisions.run.settings.safety_distance)
        np.testing.assert_array_equal(again.sector, a.sector)
        np.testing.assert_allclose(a.p.sum(axis=1), 1.0, rtol=1e-12)
        assert table["sector"][c::n_cfg] == [None if s < 0 else int(s) for s in a.sector]
        assert a.time_ns.tolist() == table["time_ns"][c::n_cfg]


def test_a_frame_record(decisions: pcavoid.Decisions) -> None:
    f = decisions.frame(-1, config=4)
    assert f.index == 199 and f.topic == "/scan" and f.frame == 199
    assert f.config == decisions.configs[4]
    assert f.sector is not None and f.q.argmax() == f.sector
    assert f.heading_deg == pytest.approx(f.centers_deg[f.sector])
    row = decisions.to_arrow().slice(199 * 12 + 4, 1).to_pylist()[0]
    assert (row["sector"], row["heading_deg"], row["q_max"]) == (f.sector, f.heading_deg, f.q_max)
    with pytest.raises(IndexError, match="200 frames"):
        decisions.frame(200)
    with pytest.raises(IndexError, match="has 12"):
        decisions.frame(0, config=12)


def test_a_goal_replay_keeps_the_goal_alignment(tmp_path: Path) -> None:
    """A kept simulated run, replayed with its goal: the arrays remake the run's decisions."""
    sim = tmp_path / "sim"
    worlds = f"{SAMPLES / 'worlds.json'}:1"
    _cli("simulate", worlds, "-o", str(sim), "--keep-logs", "all", "--kernel", "gaussian")
    log = sorted(sim.glob("run_*.mcap"))[0]
    d = pcavoid.replay(log, kernels=["gaussian"], source=pcavoid.Source(goal_topic="/goal_pose"))
    plain = pcavoid.replay(log, kernels=["gaussian"])
    a, b = d.arrays(), plain.arrays()
    np.testing.assert_array_equal(a.r, b.r)
    assert not np.array_equal(a.p, b.p)  # eq. 1's alignment is about the goal, not straight ahead
    seen: list[GroupWork] = []
    evaluator = Evaluator(d.run.configs, d.run.settings)
    with open_frames(
        log, pcavoid.Source(goal_topic="/goal_pose"), batch_frames=evaluator.batch_frames()
    ) as fr:
        for batch in fr:
            evaluator.evaluate(batch, observe=seen.append, goal=fr.goal_bearings(batch))
    np.testing.assert_array_equal(a.q[: seen[0].q.shape[2]], seen[0].q[0, 0])


def test_keep_false_streams_to_the_output_only(tmp_path: Path) -> None:
    out = tmp_path / "d.parquet"
    d = pcavoid.replay(CORRIDOR, output=out, keep=False)
    assert d.rows_written == 400 == pq.read_metadata(out).num_rows
    with pytest.raises(pcavoid.ConfigError, match="kept no rows"):
        d.to_arrow()


def test_bad_input_is_one_error_naming_what_is_wrong(tmp_path: Path) -> None:
    with pytest.raises(pcavoid.LogError, match=r"nothing\.mcap"):
        pcavoid.replay(tmp_path / "nothing.mcap")
    with pytest.raises(pcavoid.ConfigError, match="unknown kernel 'nonsense'"):
        pcavoid.replay(CORRIDOR, kernels=["nonsense"])
    with pytest.raises(pcavoid.ConfigError, match="alpha: 'x' is not a number"):
        pcavoid.replay(CORRIDOR, alpha=["x"])  # type: ignore[list-item]
    with pytest.raises(pcavoid.ConfigError, match="does not exist"):
        pcavoid.replay(CORRIDOR, output=tmp_path / "no" / "d.csv")
    assert not (tmp_path / "no").exists()


def test_a_damaged_log_warns_and_keeps_what_it_read(tmp_path: Path) -> None:
    whole, cut = tmp_path / "whole.mcap", tmp_path / "cut.mcap"
    write_mcap(whole, scans(200), chunk_size=16_000)
    data = whole.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        d = pcavoid.replay(cut)
    lost = [w for w in caught if issubclass(w.category, pcavoid.PcavoidWarning)]
    assert lost and all("cut.mcap" in str(w.message) for w in lost)
    assert d.outcome.lost and 0 < d.frames < 200
    assert d.to_arrow().num_rows == d.frames * 2


def test_sweep_is_the_results_parquet_of_the_command_line(tmp_path: Path) -> None:
    logs = [str(CORRIDOR), str(SAMPLES / "corridor_ros1.bag")]
    s = pcavoid.sweep(logs, kernels=["greedy", "gaussian"], alpha=[1, 2])
    _cli(
        "sweep",
        *logs,
        "--kernel",
        "greedy",
        "--kernel",
        "gaussian",
        "--alpha",
        "1,2",
        "-o",
        str(tmp_path / "sw"),
    )
    theirs = pq.read_table(tmp_path / "sw" / "results.parquet")
    mine = s.to_arrow()
    assert mine.num_rows == 3 * 4
    assert mine.drop(["compute_us"]).equals(theirs.drop(["compute_us"]))  # all but the timing
    with pytest.raises(pcavoid.ConfigError, match="not both"):
        pcavoid.sweep(logs, plan=s.plan, kernels=["greedy"])
    with pytest.raises(pcavoid.ConfigError, match="no file matches"):
        pcavoid.sweep(str(tmp_path / "*.nothing"))


def test_to_pandas(decisions: pcavoid.Decisions) -> None:
    pd = pytest.importorskip("pandas")
    frame = decisions.to_pandas()
    assert isinstance(frame, pd.DataFrame) and len(frame) == len(decisions)
    assert isinstance(frame["kernel"].dtype, pd.CategoricalDtype)
    assert frame.groupby("config")["heading_deg"].count().min() > 0


def test_public_names_resolve_and_import_pcavoid_stays_light() -> None:
    for name in pcavoid.__all__:
        assert getattr(pcavoid, name) is not None
    code = "import sys, pcavoid; print(sorted(m for m in ('numpy', 'pyarrow', 'mcap') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        pcavoid.nothing  # noqa: B018
