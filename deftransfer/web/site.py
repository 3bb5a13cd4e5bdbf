"""A results folder as a site: page names, links, the index page, plotly.js, writing pages.

Every page is a standalone HTML file that loads ``plotly.min.js`` from its own
folder (written once by :func:`write_plotly_js`), so a results folder opens from
``file://`` with no network.
"""

from __future__ import annotations

import hashlib
import os
import pkgutil
import re
from collections.abc import Sequence
from pathlib import Path

from ..errors import OutputError
from ..output import write_bytes_atomic, write_text_atomic
from .templates import PLOTLY_JS, Markup, fill, fill_each, static_text

__all__ = [
    "SITE_PAGES",
    "index_html",
    "is_plotly_js",
    "page_name",
    "plotly_js_bytes",
    "relative_link",
    "write_page",
    "write_plotly_js",
]

#: Pages of a results site; a pose page never takes one of these names.
SITE_PAGES = ("index", "correspondence", "animation", "reference")
_SITE_PAGE_LIKE = re.compile("(?:" + "|".join(SITE_PAGES) + ")(?:-pose)*", re.IGNORECASE)
#: Longest page name kept as it is (file systems allow 255 bytes, with room for ".html").
_MAX_PAGE_STEM = 120
_SCHEME = re.compile(r"[A-Za-z][A-Za-z0-9+.-]*:")


def page_name(name: str) -> str:
    """The file name of the page of a pose called ``name``: a safe, relative link.

    Letters, digits, ``-`` and ``_`` (and ``.`` after the first character) are kept;
    every other character becomes ``~`` and two hex digits per UTF-8 byte, so the
    name can form no URL scheme (``javascript:``), query (``?``), fragment (``#``) or
    escape (``%``), and no hidden file. Distinct names give distinct pages, and no
    pose page takes a site page's name: ``index`` gets ``index-pose.html``,
    ``index-pose`` gets ``index-pose-pose.html``. Very long names are shortened
    and end in a hash of the whole name.

    Examples
    --------
    >>> page_name("horse-01")
    'horse-01.html'
    >>> page_name("javascript:alert(1)")
    'javascript~3aalert~281~29.html'
    >>> page_name("index"), page_name("index-pose")
    ('index-pose.html', 'index-pose-pose.html')
    """
    out = []
    for i, ch in enumerate(str(name)):
        if ch.isascii() and (ch.isalnum() or ch in "-_" or (ch == "." and i > 0)):
            out.append(ch)
        else:
            out.append("".join(f"~{b:02x}" for b in ch.encode("utf-8", "surrogatepass")))
    stem = "".join(out) or "~"
    if _SITE_PAGE_LIKE.fullmatch(stem):
        stem += "-pose"
    if len(stem) > _MAX_PAGE_STEM:  # "~h" cannot come from the escapes above
        digest = hashlib.sha1(str(name).encode("utf-8", "surrogatepass")).hexdigest()[:16]
        stem = stem[: _MAX_PAGE_STEM - 18] + "~h" + digest
    return stem + ".html"


def relative_link(href: str) -> str:
    """``href`` if it is a relative file path (no scheme, query, fragment, escape).

    Raises
    ------
    ValueError
        If it is not.

    Examples
    --------
    >>> relative_link("pose a.html")
    'pose a.html'
    """
    href = str(href)
    parts = href.replace("\\", "/").split("/")
    if (not href or _SCHEME.match(href) or href.startswith("/") or any(c in href for c in "?#%\\")
            or ".." in parts or any(ord(c) < 32 for c in href)):
        raise ValueError(f"{href!r} is not a relative file path; links must name a file")
    return href


def index_html(*, title: str, links: Sequence[tuple[str, str]], summary: str = "") -> str:
    """A small hub page linking the other pages of a results folder.

    Parameters
    ----------
    title : str
        Page heading.
    links : sequence of (label, href) pairs
        Link text and relative address, e.g. ``("Animation", "animation.html")``;
        shown in the given order.
    summary : str
        Text shown under the heading; blank lines separate paragraphs.

    Returns
    -------
    str
        The HTML page (self-contained; no scripts, no external CSS).

    Raises
    ------
    ValueError
        If a link is not a relative file path (see :func:`page_name`).

    Examples
    --------
    >>> page = index_html(title="Results", links=[("Pose 1", "pose-1.html")])
    >>> '<a href="pose-1.html">Pose 1</a>' in page
    True
    """
    from html import escape

    paragraphs = [p.strip() for p in str(summary).split("\n\n") if p.strip()]
    return fill(
        "index.html",
        head=fill("head.html", title=title, style=Markup(static_text("index.css"))),
        title=title,
        # (a summary's line breaks: the one piece of markup made in Python)
        paragraphs=fill_each("index-paragraph.html", [
            {"lines": Markup("<br>".join(escape(line) for line in p.splitlines()))}
            for p in paragraphs]),
        links=fill_each("index-link.html", [{"href": relative_link(href), "label": label}
                                            for label, href in links]),
    )


def write_plotly_js(out_dir: str | os.PathLike) -> Path:
    """Write the plotly.js shipped with the installed plotly package into a folder.

    Every page loads ``plotly.min.js`` from its own folder; call this once per
    output folder. An identical file already there is left untouched (no rewrite,
    same modification time).

    Parameters
    ----------
    out_dir : path-like
        The folder of the pages; created if needed.

    Returns
    -------
    Path
        ``out_dir / "plotly.min.js"``.

    Raises
    ------
    OutputError
        If the folder or file cannot be written.
    """
    path = Path(out_dir) / PLOTLY_JS
    data = plotly_js_bytes()
    try:
        if path.is_file() and path.stat().st_size == len(data) and path.read_bytes() == data:
            return path
    except OSError as err:
        raise OutputError(f"{path}: cannot read ({err.strerror or err})") from err
    write_bytes_atomic(path, data)
    return path


def plotly_js_bytes() -> bytes:
    """The plotly.js shipped with the installed plotly package (``plotly.min.js``).

    Read as bytes from the package data that ``plotly.offline.get_plotlyjs`` decodes
    (0.7 ms, against 14 ms to decode its 4.7 MB and encode them again); through
    ``get_plotlyjs`` if a plotly keeps it elsewhere."""
    try:
        data = pkgutil.get_data("plotly", "package_data/plotly.min.js")
    except OSError:
        data = None
    if data is None:
        from plotly.offline import get_plotlyjs

        data = get_plotlyjs().encode("utf-8")
    return data


def is_plotly_js(path: str | os.PathLike) -> bool:
    """True if the file at ``path`` is a plotly.js bundle (which may be replaced by the
    installed one)."""
    try:
        with open(path, "rb") as fh:
            return b"plotly.js" in fh.read(512)
    except OSError:
        return False


def write_page(path: str | os.PathLike, html: str) -> None:
    """Write a page (atomically: a failure leaves no half-written file).

    The page needs ``plotly.min.js`` in the same folder: see :func:`write_plotly_js`.

    Raises
    ------
    OutputError
        If the file cannot be written.
    """
    write_text_atomic(path, html)
