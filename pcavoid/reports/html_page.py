"""The HTML of pcavoid's pages (``report``, ``simulate`` and ``sweep`` folders: ``index.html``).

One page shell (head, style, an empty icon) and the pieces every page is made of: escaped
text, relative links to the files beside the page, figures and tables. Every text given to
these helpers is escaped (names from a log may hold ``<script>``); only :func:`page`'s body is
taken as HTML. Pages use no script, no server and no other site: they are read from the folder.
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from pathlib import Path, PurePosixPath
from urllib.parse import quote

# An empty icon: a page served over HTTP makes the browser ask the server's root for
# /favicon.ico, and the 404 it gets is a console error (tests/reports/test_browser.py).
ICON = '<link rel="icon" href="data:,">'

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:2em auto;max-width:1100px;
padding:0 1em;color:#222}
h1{font-size:1.5em}h2{margin-top:2em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;font-size:.9em}td,th{border:1px solid #ccc;padding:.25em .6em;text-align:right}
td:nth-child(2),th:nth-child(2){text-align:left;font-family:monospace}
img{max-width:100%;height:auto;border:1px solid #eee}figure{margin:1em 0}
figcaption,.caption{font-size:.85em;color:#555}.warn{color:#a40}
dl{display:grid;grid-template-columns:max-content auto;gap:.2em 1em}dt{font-weight:600}dd{margin:0}
code{background:#f4f4f4;padding:0 .2em}
"""


def esc(text: object) -> str:
    """``text`` (any object, as ``str``) escaped for HTML text and attribute values."""
    return html.escape(str(text), quote=True)


def href(path: Path | str) -> str:
    """A relative link to ``path`` (beside the page or below it), URL-quoted and escaped."""
    return esc(quote(PurePosixPath(Path(path).as_posix()).as_posix()))


def link(path: Path | str, text: str | None = None) -> str:
    """``<a>`` to the file ``path`` beside the page, showing ``text`` (default: its name)."""
    return f'<a href="{href(path)}">{esc(Path(path).as_posix() if text is None else text)}</a>'


def img(path: Path, alt: str, caption: str = "") -> str:
    """The figure ``path`` (by its name: it lies beside the page); a PDF, which a page cannot
    show, as a link to it."""
    if path.suffix == ".pdf":
        return f"<p>{link(path.name, f'{caption or alt} (PDF)')}</p>"
    cap = f"<figcaption>{esc(caption)}</figcaption>" if caption else ""
    return f'<figure><img src="{href(path.name)}" alt="{esc(alt)}">{cap}</figure>'


def table(headers: Sequence[object], rows: Sequence[Sequence[object]], css_class: str = "") -> str:
    """A table of text cells (each escaped), with ``css_class`` if given."""
    head = "".join(f"<th>{esc(h)}</th>" for h in headers)
    body = "".join("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in r) + "</tr>" for r in rows)
    cls = f' class="{esc(css_class)}"' if css_class else ""
    return f"<table{cls}><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def definitions(items: Sequence[tuple[object, object]]) -> str:
    """``<dl>`` of (term, text) pairs, both escaped."""
    return "<dl>" + "".join(f"<dt>{esc(k)}</dt><dd>{esc(v)}</dd>" for k, v in items) + "</dl>"


def page(title: str, body: str, css: str = "") -> str:
    """A whole page: ``title`` (text) as its title and first heading, then ``body`` (HTML) and
    ``css`` added to the shared style."""
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
{ICON}
<title>{esc(title)}</title>
<style>{CSS}{css}</style>
</head>
<body>
<h1>{esc(title)}</h1>
{body}
</body>
</html>
"""
