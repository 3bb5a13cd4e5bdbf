"""The site's names (deftransfer.web.site): pose names become safe, unique page names
that never replace the site's own pages; printed names are escaped."""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import pytest
from helpers import (
    assert_one_line_error,
    run_cli,
)

from deftransfer.commands import run_correspond, run_transfer

# --------------------------------------------------------------------------------------
# Hostile names: pose names become safe, unique page names; printed names are escaped

HOSTILE_NAMES = [
    "javascript:alert(1)", "JavaScript:alert(2)", "data:text,x", "a#b?c%41", "%2e%2e",
    "index", "index-pose", "Index", "INDEX-POSE-pose", "correspondence", "animation",
    "reference", "plotly.min", ".hidden", "..", "a b", "<img src=x onerror=alert(3)>",
    "x\" onclick=\"alert(4)", "tab\there", "esc\x1b[31m", "ünï", "snow☃",
    "javascript~3aalert~281~29", "~", "x" * 240,
]
SAFE_PAGE = re.compile(r"[A-Za-z0-9_~-][A-Za-z0-9._~-]*\.html")


def test_page_names_are_safe_unique_and_not_site_pages():
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from deftransfer.web import SITE_PAGES, page_name

    pages = [page_name(n) for n in HOSTILE_NAMES]
    assert all(SAFE_PAGE.fullmatch(p) and len(p) <= 125 for p in pages), pages
    assert len(set(pages)) == len(pages)
    assert not {p.lower() for p in pages} & {f"{s}.html" for s in SITE_PAGES}
    assert page_name("horse-01") == "horse-01.html" and page_name("a.b_c") == "a.b_c.html"

    @settings(max_examples=150, derandomize=True, deadline=None)
    @given(st.lists(st.text(min_size=1, max_size=40), min_size=2, max_size=8, unique=True))
    def distinct(names):
        got = [page_name(n) for n in names]
        assert len(set(got)) == len(got) and all(SAFE_PAGE.fullmatch(p) for p in got)

    distinct()


def test_index_page_refuses_links_that_are_not_relative_files():
    from deftransfer.web import index_html

    for href in ("javascript:alert(1)", "https://example.com/", "/etc/passwd", "a#b", "a?b",
                 "a%41.html", "../up.html", "C:\\x.html", "a\nb.html"):
        with pytest.raises(ValueError, match="is not a relative file path"):
            index_html(title="t", links=[("x", href)])


@pytest.fixture(scope="module")
def hostile_site(inputs, tmp_path_factory) -> dict:
    """A results folder from poses with hostile names (and an earlier pose in it)."""
    poses = tmp_path_factory.mktemp("hostile-poses")
    out = tmp_path_factory.mktemp("hostile-site")
    run_correspond(inputs / "src.obj", inputs / "tgt.obj", inputs / "m.yml", out_dir=out)
    run_transfer([inputs / "p1.obj"], out_dir=out)
    names = [n for n in HOSTILE_NAMES if n not in ("..", "x" * 240)]
    paths = [shutil.copy(inputs / "p2.obj", poses / f"{n}.obj") for n in names]
    run_transfer(paths, out_dir=out)
    return {"dir": out, "names": names}


def index_links(folder: Path) -> list[str]:
    import html

    page = (folder / "index.html").read_text()
    return [html.unescape(h) for h in re.findall(r'<a href="([^"]*)"', page)]


def test_hostile_pose_names_get_safe_pages_and_keep_the_site(hostile_site):
    out, names = hostile_site["dir"], hostile_site["names"]
    links = index_links(out)
    # every pose (and the earlier p1) has its own page; every link is a file in the folder
    assert len(links) == len(set(links)) == 3 + len(names) + 1, links
    assert all(SAFE_PAGE.fullmatch(h) and (out / h).is_file() for h in links), links
    assert "deftransfer results" in (out / "index.html").read_text()
    assert "correspondence" in (out / "correspondence.html").read_text()[:3000].lower()
    for n in names:
        assert (out / f"{n}.obj").is_file()  # results keep the pose's name


@pytest.mark.browser
def test_hostile_pose_names_in_chromium(hostile_site, chromium):
    """Click every link of index.html: no dialog opens, every link goes to its file (each
    navigation is stopped at its request, so the index stays open for the next click)."""
    from urllib.parse import unquote, urlparse

    from browser_util import OpenedPage

    out = hostile_site["dir"]
    dialogs: list[str] = []
    opened = OpenedPage(chromium, out / "index.html")
    page, index = opened.page, opened.page.url

    def stop_navigation(route) -> None:
        if route.request.is_navigation_request() and route.request.url != index:
            route.abort("aborted")  # (no error page: the index stays)
        else:
            route.continue_()

    def dismiss(dialog) -> None:
        dialogs.append(dialog.message)
        dialog.dismiss()

    page.on("dialog", dismiss)
    page.route("**/*", stop_navigation)
    try:
        hrefs = page.eval_on_selector_all("a", "els => els.map(e => e.href)")
        assert len(hrefs) == len(index_links(out)) > len(HOSTILE_NAMES) // 2
        for i in range(len(hrefs)):
            try:
                with page.expect_request(lambda r: r.is_navigation_request(),
                                         timeout=5000) as request:
                    page.locator("a").nth(i).click()
            except Exception as err:  # a script link opens a dialog instead of a page
                raise AssertionError(f"{hrefs[i]}: no page opened; dialogs {dialogs}") from err
            url = request.value.url
            assert url.startswith(out.resolve().as_uri() + "/"), url
            target = Path(unquote(urlparse(url).path))
            assert target.parent == out.resolve() and target.is_file(), url
            assert not urlparse(url).query and not urlparse(url).fragment, url
        assert page.url == index and opened.errors == []
    finally:
        page.unroute("**/*", stop_navigation)
        page.remove_listener("dialog", dismiss)
        opened.close()
    assert dialogs == []


def test_printed_names_escape_control_characters(inputs, tmp_path, capsys):
    bad = tmp_path / "pose\x1b[2J\u202e\x07.obj"
    code, stdout, err = run_cli(["transfer", "--poses", bad, "--correspondence",
                                 inputs / "corr" / "correspondence.npz", "--out", tmp_path / "o",
                                 "-q"], capsys)
    assert_one_line_error(code, stdout, err, r"pose\\x1b\[2J\\u202e\\x07\.obj: no such mesh file")
    assert not re.search("[\x00-\x1f\x7f\u202e]", err.rstrip("\n"))
    # an undecodable byte in a name prints as the byte, not as a crash
    raw = os.fsdecode(os.fsencode(str(tmp_path)) + b"/\xff\xfe.obj")
    code, stdout, err = run_cli(["correspond", raw, inputs / "tgt.obj", inputs / "m.yml",
                                 "--out", tmp_path / "o", "-q"], capsys)
    assert_one_line_error(code, stdout, err, r"\\xff\\xfe\.obj: no such mesh file")
    # the summary line of a good run, and warnings, are escaped too
    out = tmp_path / "out\x1b[0m"
    code, stdout, err = run_cli(["transfer", "--poses", inputs / "p1.obj", "--correspondence",
                                 inputs / "corr" / "correspondence.npz", "--out", out, "-q",
                                 "--pose-scale", "1"], capsys)
    assert code == 0 and "out\\x1b[0m" in stdout and "\x1b" not in stdout + err


