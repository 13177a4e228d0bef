"""Figures and report folders: the data drawn, valid images, links, escaping, no growth."""

from __future__ import annotations

import html.parser
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from matplotlib.figure import Figure
from pcavoid_cli.main import main

from pcavoid.core import Evaluator, config_grid, parse_kernel
from pcavoid.core.clearance import clearance
from pcavoid.core.records import ScanBatch
from pcavoid.core.sectors import SectorGrid
from pcavoid.core.smoothing import smooth
from pcavoid.io.writers import write_mcap
from pcavoid.reports.collect import FramePicker, Timeline
from pcavoid.reports.plots import plot_clearance, plot_kernels, plot_p_and_q
from pcavoid.sim.scenes import corridor_run, paper_profile
from tests.conftest import SAMPLES, run_python

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _paper_p_q() -> tuple[np.ndarray, np.ndarray]:
    grid = SectorGrid.from_degrees(180, 5)
    p = clearance(paper_profile(), grid.centers, 1.0, 0.0)
    return p, smooth(p, parse_kernel("gaussian"))


def test_figure3_draws_p_and_q_and_labels_a_b_d_at_the_papers_sectors() -> None:
    p, q = _paper_p_q()
    ax = Figure().add_subplot()
    drawn = plot_p_and_q(ax, p, q)
    assert np.array_equal(drawn.lines["P"].get_ydata(), p)
    assert np.array_equal(drawn.lines["Q"].get_ydata(), q)
    assert drawn.lines["P"].get_linestyle() == "-" and drawn.lines["Q"].get_linestyle() == "--"
    assert drawn.points["A"].xy == pytest.approx((4.0, p[4]))
    assert drawn.points["B"].xy == pytest.approx((4.0, q[4]))
    assert drawn.points["D"].xy == pytest.approx((24.0, q[24]))
    assert q[4] < p[4]


def test_figure1_labels_the_isolated_maximum_a() -> None:
    p, _ = _paper_p_q()
    drawn = plot_clearance(Figure().add_subplot(), p)
    assert np.array_equal(drawn.lines["P"].get_xdata(), np.arange(36))
    assert drawn.points["A"].xy == pytest.approx((4.0, p.max()))
    assert drawn.points["A"].get_text() == "A"


def test_figure2_draws_each_kernel_over_sector_distance() -> None:
    kernels = [parse_kernel(s) for s in ("gaussian", "rational:radius=inf", "triangular:l=2")]
    drawn = plot_kernels(Figure().add_subplot(), kernels)
    for k in kernels:
        line = drawn.lines[k.label]
        d, y = np.asarray(line.get_xdata()), np.asarray(line.get_ydata())
        scale = k(np.array([0.0]))[0]
        assert np.allclose(y, k(np.abs(d)) / scale)


def _png_ok(path: Path) -> tuple[int, int]:
    from matplotlib.image import imread

    assert path.read_bytes()[:8] == PNG_MAGIC
    img = imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 300
    return img.shape[0], img.shape[1]


def test_figures_command_writes_three_valid_images(tmp_path: Path) -> None:
    result = CliRunner().invoke(main, ["figures", "-o", str(tmp_path / "figs"), "--kernel", "gaussian:w=1.5"])
    assert result.exit_code == 0, result.output
    names = sorted(p.name for p in (tmp_path / "figs").iterdir())
    assert names == ["figure1.png", "figure2.png", "figure3.png", "pcavoid-figures.json"]
    for name in names[:3]:
        _png_ok(tmp_path / "figs" / name)
    result = CliRunner().invoke(main, ["figures", "-o", str(tmp_path / "svg"), "--format", "svg"])
    assert result.exit_code == 0
    assert (tmp_path / "svg" / "figure3.svg").read_text().lstrip().startswith("<?xml")


class _Links(html.parser.HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.links: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        for key, value in attrs:
            if key in ("src", "href") and value and not value.startswith("data:"):  # data: is no file
                self.links.append(value)


def _report(tmp_path: Path, log: Path, *args: str) -> tuple[int, Path, str]:
    out = tmp_path / "report"
    result = CliRunner().invoke(main, ["report", str(log), "-o", str(out), *args])
    if result.exception and not isinstance(result.exception, SystemExit):
        raise result.exception
    return result.exit_code, out, result.stderr


def test_report_folder_is_complete_and_every_link_resolves(tmp_path: Path) -> None:
    args = ["--kernel", "greedy", "--kernel", "gaussian", "--alpha", "1,2", "--frame", "7"]
    code, out, err = _report(tmp_path, SAMPLES / "corridor.mcap", *args)
    assert code == 0, err  # the sample's NaN readings are counted, not a loss
    page = (out / "index.html").read_text()
    parser = _Links()
    parser.feed(page)
    assert parser.links, "the page links its figures"
    for link in parser.links:
        assert "://" not in link and not link.startswith("/")
        assert (out / link).is_file(), link
    for png in out.glob("*.png"):
        _png_ok(png)
    assert json.loads((out / "pcavoid-report.json").read_text())["complete"] is True
    assert "Frame 7 at" in page and "asked for" in page
    assert "configurations disagree most" in page and "most isolated peak in P" in page
    assert "unknown sectors blocked" in page
    assert "<dt>readings</dt><dd>48000 in the field of view, 89 invalid (0.2%) dropped: 89 NaN</dd>" in page
    assert "<h2>Notes</h2>" in page and "--no-return nan" in page
    assert [x for x in err.splitlines() if x.startswith("note:")] and "warning" not in err
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".partial")]


def test_strings_from_the_log_arrive_escaped(tmp_path: Path) -> None:
    log = tmp_path / "evil.mcap"
    scans = [
        s._replace(topic="/scan<script>alert(1)</script>", frame_id="<script>x</script>")
        for s in corridor_run(30)
    ]
    write_mcap(log, scans)
    code, out, err = _report(tmp_path, log, "--no-return", "nan")
    assert code == 0, err
    page = (out / "index.html").read_text()
    assert "<script" not in page.lower()
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in page
    assert "&lt;script&gt;x&lt;/script&gt;" in page


def test_the_number_of_figures_does_not_grow_with_the_log(tmp_path: Path) -> None:
    # one timeline, two auto-selected frames (P/Q panels and a top view each), the kernels
    bound = 1 + 2 * 2 + 1
    for frames in (40, 2000):
        log = tmp_path / f"l{frames}.mcap"
        write_mcap(log, corridor_run(frames))
        _, out, _ = _report(tmp_path / str(frames), log, "--no-return", "nan")
        figures = [p for p in out.iterdir() if p.suffix == ".png"]
        assert 3 <= len(figures) <= bound, frames


def test_a_failed_report_leaves_nothing_and_a_foreign_folder_is_never_replaced(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"")
    code, out, err = _report(tmp_path, bad)
    assert code == 1 and "the file is empty" in err
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == ["bad.mcap"]
    mine = tmp_path / "report"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    code, _, err = _report(tmp_path, SAMPLES / "paper_profile.mcap")
    assert code == 2 and "is not a pcavoid report" in err
    assert (mine / "notes.txt").read_text() == "mine"


def test_a_report_replaces_an_earlier_report(tmp_path: Path) -> None:
    code, out, _ = _report(tmp_path, SAMPLES / "paper_profile.mcap", "--beta", "0", "--frame", "3")
    assert code == 0
    earlier = {p.name for p in out.glob("frame_*_3_*")}
    assert earlier
    (out / "stale.png").write_bytes(b"x")  # not pcavoid's: kept (tests/outputs/test_hostile_outputs.py)
    code, out, _ = _report(tmp_path, SAMPLES / "paper_profile.mcap", "--beta", "0")
    assert code == 0 and (out / "index.html").exists()
    assert not {p.name for p in out.glob("frame_*_3_*")}  # the earlier report's own files went
    assert (out / "stale.png").read_bytes() == b"x"


def test_commands_that_draw_nothing_do_not_import_matplotlib() -> None:
    log = str(SAMPLES / "paper_profile.mcap")
    for args in (["--help"], ["info", log], ["replay", log]):
        code = (
            "import sys\n"
            "from pcavoid_cli.main import main\n"
            "try:\n"
            f"    main({args!r})\n"
            "except SystemExit:\n"
            "    pass\n"
            "print('matplotlib' in sys.modules, file=sys.stderr)\n"
        )
        out = run_python(code)
        assert out.stderr.strip().splitlines()[-1] == "False", args


def test_timeline_stays_bounded_and_keeps_blocked_marks() -> None:
    ev = Evaluator(config_grid([parse_kernel("greedy")]))
    tl = Timeline(1, cap=64)
    blocked_frames = 0
    scans = list(corridor_run(50))
    for rep in range(40):
        batch_scans = [
            s._replace(ranges=np.full_like(s.ranges, np.nan)) if (rep == 17 and i == 3) else s
            for i, s in enumerate(scans)
        ]
        for res in ev.run(batch_scans, 50):
            from dataclasses import replace

            assert isinstance(res.batch, ScanBatch)
            moved = replace(
                res,
                batch=replace(
                    res.batch,
                    frame=res.batch.frame + rep * 50,
                    time_ns=res.batch.time_ns + rep * 5_000_000_000,
                ),
            )
            blocked_frames += int(res.blocked.sum())
            tl.add(moved)
    assert tl.bin.size <= 64 and tl.stride > 1
    assert blocked_frames == 1 and int(tl.blocked.sum()) == 1
    assert np.all(np.diff(tl.time_ns) > 0)


def test_frame_picker_keeps_the_most_disagreeing_frame() -> None:
    ev = Evaluator(config_grid([parse_kernel("greedy"), parse_kernel("box:radius=3")], betas=[0.0]))
    scans = list(corridor_run(60))
    picker = FramePicker()
    results = list(ev.run(scans, 16))
    for r in results:
        picker.add(r)
    pick = picker.picks["configurations disagree most"]
    sectors = np.concatenate([r.sector for r in results], axis=1)
    differs = np.flatnonzero(sectors[0] != sectors[1])
    assert differs.size and pick.frame in differs.tolist()


@pytest.mark.parametrize(
    ("spec", "says", "never"),
    [("greedy", "A = D = sector 4", "falls to B"), ("gaussian", "falls to B; D = sector 24", "A = D")],
)
def test_figure3_names_b_only_when_it_draws_b(tmp_path: Path, spec: str, says: str, never: str) -> None:
    import matplotlib

    from pcavoid.reports.figures import paper_figures

    with matplotlib.rc_context({"svg.fonttype": "none"}):  # text as text, so the test can read it
        paper_figures(tmp_path, parse_kernel(spec), fmt="svg")
    text = (tmp_path / "figure3.svg").read_text()
    assert says in text and never not in text
    assert (">B<" in text) == (spec != "greedy")  # the label B is drawn exactly when it is named


def test_a_long_log_name_is_wrapped_inside_the_top_view(tmp_path: Path) -> None:
    """A 45-character bag name used to run under the colour bar and off both edges."""
    name = "warehouse_run_2026_11_03_robot07_front_lidar.mcap"
    log = tmp_path / name
    write_mcap(log, list(corridor_run(20)))
    code, _, err = _report(tmp_path, log, "--kernel", "greedy", "--kernel", "gaussian")
    assert code == 0, err
    import matplotlib

    from pcavoid.reports.report import TOP_VIEW_TITLE_CHARS, _title

    title = _title(log, "/scan", "frame 111 at 2023-11-14T22:13:31.100000000Z", width=TOP_VIEW_TITLE_CHARS)
    assert name in title.splitlines() and all(len(x) <= TOP_VIEW_TITLE_CHARS for x in title.splitlines())
    with matplotlib.rc_context({"svg.fonttype": "none"}):
        fig = Figure(figsize=(7.5, 5.8), dpi=110, layout="constrained")
        fig.add_subplot()
        text = fig.suptitle(title + "\nsectors shaded by Q of #1; arrows: chosen heading per configuration")
        fig.canvas.draw()
        box = text.get_window_extent()
        assert box.x0 >= 0 and box.x1 <= fig.bbox.width, (box, fig.bbox)
    long = _title(tmp_path / ("x" * 200 + ".bag"), "/scan", "now", width=60)
    assert (
        all(len(x) <= 60 for x in long.splitlines()) and "".join(long.splitlines()[:-1]) == "x" * 200 + ".bag"
    )
