"""The HTML pages pcavoid writes (``report``, ``sweep`` and ``simulate -o DIR``: DIR/index.html), opened
in a real browser: Debian's headless Chromium driven by playwright-core (tests/browser/check_pages.js).

Every page is opened twice: from ``file://``, as ``open DIR/index.html`` does (what the commands
tell the user), and from a local ``http.server`` on 127.0.0.1, as a folder shared on a web server
is read (a browser then also asks the server for ``/favicon.ico``, which a file never shows). On
each: every ``<img>`` loads (naturalWidth > 0), the console has no error, no request fails or
answers 400 or more, and every ``<a href>`` resolves to a file in the page's own folder (a link
to another origin is reported, not fetched: the pages are read offline, so they must have none).
A hand-written page with a broken image and dead links shows the check reports each of them.

Skips with the reason where node/npm or /usr/bin/chromium is missing or ``npm ci`` cannot reach
the registry (``.ci/run`` installs Debian's chromium when it can).
"""

from __future__ import annotations

import contextlib
import functools
import json
import shutil
import struct
import subprocess
import threading
import zlib
from collections.abc import Iterator
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlsplit

import pytest
from click.testing import CliRunner
from pcavoid_cli.main import main

from tests.conftest import REPO, SAMPLES, npm_ci

BROWSER_DIR = REPO / "tests" / "browser"
CHROMIUM = Path("/usr/bin/chromium")
CHECK_TIMEOUT_S = 180

#: name -> the command that writes DIR (the folder is appended as ``-o DIR``)
PAGES: dict[str, tuple[str, ...]] = {
    "report": ("report", str(SAMPLES / "corridor.mcap"), "--kernel", "greedy", "--kernel", "gaussian"),
    "report-svg": ("report", str(SAMPLES / "sonar_ring.bag"), "--kernel", "box", "--format", "svg"),
    "sweep": (
        "sweep",
        str(SAMPLES / "corridor.mcap"),
        str(SAMPLES / "paper_profile.mcap"),
        *("--kernel", "greedy", "--kernel", "gaussian", "--alpha", "1,2"),
    ),
    "sweep-pdf": ("sweep", str(SAMPLES / "corridor.mcap"), "--kernel", "box", "--format", "pdf"),
    "sim": (
        "simulate",
        f"{SAMPLES / 'worlds.json'}:1-3",
        *("--kernel", "greedy", "--kernel", "box", "--trials", "1", "--time-limit", "3"),
        *("--keep-logs", "all"),
    ),
    "sim-pdf": (
        "simulate",
        f"{SAMPLES / 'worlds.json'}:1",
        *("--kernel", "greedy", "--trials", "1", "--time-limit", "3", "--format", "pdf"),
    ),
}


class _QuietHandler(SimpleHTTPRequestHandler):
    def log_message(self, format: str, *args: Any) -> None:
        pass


@pytest.fixture(scope="module")
def checker(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The folder of check_pages.js with playwright-core installed from its lock file."""
    if not CHROMIUM.is_file():
        pytest.skip(f"{CHROMIUM} is missing (Debian's chromium: apt-get install chromium)")
    return npm_ci(BROWSER_DIR, ("check_pages.js",), ("playwright-core",), tmp_path_factory.mktemp("browser"))


def check(checker: Path, urls: list[str]) -> dict[str, dict[str, Any]]:
    """What Chromium met on each page of ``urls`` (check_pages.js's record of it), by URL."""
    node = shutil.which("node")
    assert node is not None
    done = subprocess.run(
        [node, str(checker / "check_pages.js"), "--chromium", str(CHROMIUM), *urls],
        capture_output=True,
        text=True,
        timeout=CHECK_TIMEOUT_S,
    )
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert "HeadlessChrome" in out["userAgent"]
    return {p["url"]: p for p in out["pages"]}


def problems(page: dict[str, Any]) -> list[str]:
    """Everything a reader of ``page`` would meet that is broken, one line each (none: [])."""
    found = []
    if page["status"] not in (200, 0):
        found.append(f"page: status {page['status']}")
    for img in page["images"]:
        if not img["complete"] or img["naturalWidth"] <= 0:
            found.append(f"image {img['src']} did not load")
    found += [f"console error: {text}" for text in page["consoleErrors"]]
    found += [f"request failed: {r['url']} ({r['error']})" for r in page["failed"]]
    found += [f"HTTP {r['status']}: {r['url']}" for r in page["badResponses"]]
    folder = unquote(urlsplit(page["url"]).path).rsplit("/", 1)[0] + "/"
    for link in page["links"]:
        if link["kind"] == "external":
            found.append(f"external link {link['href']} (the page is read offline)")
        elif link["ok"] is not True:
            found.append(f"dead link {link['href']}: {link['detail']}")
        elif link["kind"] != "fragment":
            target = unquote(urlsplit(link["url"]).path)
            if not target.startswith(folder):
                found.append(f"link {link['href']} leaves the page's folder")
    return found


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One folder per entry of PAGES, written by the command."""
    root = tmp_path_factory.mktemp("site")
    for name, args in PAGES.items():
        result = CliRunner().invoke(main, [*args, "-o", str(root / name)])
        assert result.exit_code == 0, result.output
        assert (root / name / "index.html").is_file()
    return root


@contextlib.contextmanager
def serve(folder: Path) -> Iterator[str]:
    """``folder`` on a local HTTP server on 127.0.0.1 (a port of its own): its base URL."""
    server = ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(_QuietHandler, directory=str(folder)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=10)


@pytest.fixture(scope="module")
def checked(checker: Path, site: Path) -> dict[tuple[str, str], dict[str, Any]]:
    """Every page of ``site`` from file:// and from http://: (name, scheme) -> what Chromium met.

    Each page has a server, and so an origin, of its own: the browser asks each origin for
    /favicon.ico once, so a page sharing one would hide another page's request.
    """
    urls = {}
    with contextlib.ExitStack() as servers:
        for name in PAGES:
            urls[name, "file"] = (site / name / "index.html").as_uri()
            urls[name, "http"] = f"{servers.enter_context(serve(site))}/{name}/index.html"
        seen = check(checker, list(urls.values()))
    return {key: seen[url] for key, url in urls.items()}


@pytest.mark.parametrize("scheme", ["file", "http"])
@pytest.mark.parametrize("name", list(PAGES))
def test_a_page_loads_whole_in_chromium(
    checked: dict[tuple[str, str], dict[str, Any]], site: Path, name: str, scheme: str
) -> None:
    page = checked[name, scheme]
    assert problems(page) == []
    html = (site / name / "index.html").read_text(encoding="utf-8")
    assert page["title"].startswith("pcavoid ")
    figures = sorted(p.name for p in (site / name).iterdir() if p.suffix in (".png", ".svg", ".pdf"))
    assert figures
    shown = sorted(img["src"] for img in page["images"])
    linked = sorted(link["href"] for link in page["links"])
    assert len(shown) == html.count("<img ")  # the browser met every image the page holds
    assert len(linked) == html.count("<a href=")
    if name.endswith("-pdf"):
        assert shown == []
        assert set(figures) <= set(linked)  # a PDF figure is a link, and it resolves
    else:
        assert shown == figures  # every figure of the folder is on the page, and loads
        assert all(img["naturalWidth"] > 100 and img["naturalHeight"] > 100 for img in page["images"])
    if name.startswith("sim"):
        data = ["comparisons.csv", "runs.csv", "runs.jsonl", "runs.parquet", "summary.csv", "summary.json"]
        assert set(data) <= set(linked)
        logs = sorted(p.name for p in (site / name).glob("*.mcap"))
        assert [h for h in linked if h.endswith(".mcap")] == logs
        if name == "sim":
            assert len(logs) == 6  # --keep-logs all: 3 worlds x 2 configurations x 1 seed
    if name.startswith("sweep"):
        assert {"results.csv", "results.jsonl", "results.parquet", "sweep-logs.json"} <= set(linked)
        assert "Ranked by <code>path_contact_rate</code>" in html
        if name == "sweep":
            assert len(shown) == 3  # a heat map per kernel and the trade-off plot
    if scheme == "http" and not name.startswith("report"):
        assert {link["kind"] for link in page["links"]} == {"http"}
        assert all(link["detail"] == "HTTP 200" for link in page["links"])


def _png(width: int, height: int) -> bytes:
    """A grey RGB PNG of ``width`` x ``height`` pixels."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    rows = b"".join(b"\x00" + b"\x80" * (3 * width) for _ in range(height))
    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    body = chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b"")
    return b"\x89PNG\r\n\x1a\n" + body


BAD_PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>bad</title></head>
<body>
<h1 id="top">A page with faults</h1>
<img src="good.png" alt="loads">
<img src="missing.png" alt="no such file">
<img src="corrupt.png" alt="not an image">
<a href="good.png">a file that exists</a>
<a href="gone.csv">a file that does not</a>
<a href="#top">an anchor that exists</a>
<a href="#nowhere">an anchor that does not</a>
<a href="../outside.txt">a file outside the folder</a>
<a href="https://example.org/">another site</a>
<script>console.error("boom"); undefinedFunction();</script>
</body></html>
"""


def test_a_broken_page_is_reported(checker: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "index.html").write_text(BAD_PAGE, encoding="utf-8")
    (bad / "good.png").write_bytes(_png(4, 3))
    (bad / "corrupt.png").write_bytes(b"this is no PNG")
    (tmp_path / "outside.txt").write_text("out of the folder")
    file_url = (bad / "index.html").as_uri()
    with serve(tmp_path) as base:
        http_url = f"{base}/bad/index.html"
        seen = check(checker, [file_url, http_url])

    for url, scheme in ((file_url, "file"), (http_url, "http")):
        page = seen[url]
        sizes = {img["src"]: (img["naturalWidth"], img["naturalHeight"]) for img in page["images"]}
        assert sizes == {"good.png": (4, 3), "missing.png": (0, 0), "corrupt.png": (0, 0)}
        ok = {link["href"]: link["ok"] for link in page["links"]}
        assert ok == {
            "good.png": True,
            "gone.csv": False,
            "#top": True,
            "#nowhere": False,
            "../outside.txt": True,  # it exists, but out of the folder: problems() says so
            "https://example.org/": None,  # never fetched
        }
        found = problems(page)
        expected = [
            "image missing.png did not load",
            "image corrupt.png did not load",
            "console error: boom",
            "console error: uncaught: undefinedFunction is not defined",
            "dead link gone.csv: ",
            "dead link #nowhere: no element with id nowhere",
            "link ../outside.txt leaves the page's folder",
            "external link https://example.org/ (the page is read offline)",
        ]
        for line in expected:
            assert any(f.startswith(line) for f in found), (scheme, line, found)
        assert not any("good.png" in f for f in found), found
        if scheme == "file":
            assert any(f.startswith("request failed: ") and "missing.png" in f for f in found), found
        else:
            assert any(f.startswith("HTTP 404: ") and f.endswith("/bad/missing.png") for f in found), found
            # no icon link: the browser asks for /favicon.ico, and the 404 is a console error
            icon = [f for f in found if f.startswith("console error: Failed to load") and "/favicon.ico" in f]
            assert icon, found
