"""Strings that reach the HTML reports are escaped for their context (issue 27, 2).

Hostile ``image_id`` values (a ``javascript:`` URL, quotes that would close an attribute,
tags) and a tampered ``fix.json`` ``status`` go through a batch; the pages are parsed with
the standard library's HTML parser (an oracle independent of the writer): no script
element, no event-handler attribute, no link with a scheme outside the allow-list, and the
hostile text shown as text. When Chromium is installed the pages are opened in it too: the
title the hostile id tries to set stays the page's own.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import urllib.parse
from html.parser import HTMLParser
from pathlib import Path

import pytest

from pipeline.run.batch import run_batch
from pipeline.run.report import write_image_report
from tests.pipeline.toy_data import make_archive

HOSTILE_IDS = [
    "javascript:document.title='X';0",
    "\"><img src=x onerror=\"document.title='X'\">",
    "x' onmouseover='document.title=1",
    "JaVaScRiPt:alert(1)",
    "&amp;<b>bold<b>",
]
HOSTILE_STATUS = "<img src=x onerror=\"document.title='X'\">"
SCHEMES = {"", "http", "https", "data"}
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


class Page(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags, self.hrefs, self.handlers, self.text = [], [], [], []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        for name, value in attrs:
            if name.startswith("on"):
                self.handlers.append((tag, name, value))
            if name in ("href", "src"):
                self.hrefs.append(value or "")

    def handle_data(self, data):
        self.text.append(data)


def parse(path: Path) -> Page:
    page = Page()
    page.feed(path.read_text(encoding="utf-8"))
    return page


def _batch(tmp_path, stages):
    images = make_archive(tmp_path / "in", len(HOSTILE_IDS))
    for img, image_id in zip(images, HOSTILE_IDS, strict=True):
        meta = img.with_suffix(".json")
        doc = json.loads(meta.read_text())
        doc["image_id"] = image_id
        meta.write_text(json.dumps(doc))
    out = tmp_path / "out"
    summary = run_batch(images, out=out, stages_ref=stages, show_progress=False)
    assert summary.counts == {"fixed": len(HOSTILE_IDS)}
    return out


def _check(page: Page, shown: list[str]):
    assert "script" not in page.tags
    assert page.handlers == []
    for url in page.hrefs:
        assert urllib.parse.urlsplit(url).scheme.lower() in SCHEMES, url
    text = "".join(page.text)
    for s in shown:
        assert s in text


def test_hostile_image_ids_are_text_and_relative_links(tmp_path, toy_workers):
    out = _batch(tmp_path, toy_workers)
    index = parse(out / "index.html")
    _check(index, HOSTILE_IDS)
    links = [u for u in index.hrefs if u.endswith("/report.html")]
    assert len(links) == len(HOSTILE_IDS)
    for url in links:  # each link leads to that image's own report
        folder = urllib.parse.unquote(url.removesuffix("/report.html"))
        assert (out / folder / "report.html").is_file()
    for image_id in HOSTILE_IDS:
        _check(parse(out / image_id / "report.html"), [image_id])


def test_a_tampered_status_in_fix_json_is_shown_as_text(tmp_path, toy_workers):
    out = _batch(tmp_path, toy_workers)
    image_dir = out / HOSTILE_IDS[0]
    fix = json.loads((image_dir / "fix.json").read_text())
    fix["status"] = HOSTILE_STATUS
    fix["reason"] = "<script>document.title='X'</script>"
    (image_dir / "fix.json").write_text(json.dumps(fix))
    page = parse(write_image_report(image_dir))
    _check(page, [HOSTILE_STATUS, fix["reason"]])


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (CI installs it: "
                    "apt-get install chromium)")
def test_hostile_pages_run_no_script_in_chromium(tmp_path, toy_workers):
    out = _batch(tmp_path, toy_workers)
    image_dir = out / HOSTILE_IDS[0]
    fix = json.loads((image_dir / "fix.json").read_text())
    fix["status"] = HOSTILE_STATUS
    (image_dir / "fix.json").write_text(json.dumps(fix))
    write_image_report(image_dir)
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
             "--disable-background-networking", "--disable-component-update",
             f"--user-data-dir={tmp_path / 'profile'}", "--dump-dom"]
    for page in (out / "index.html", image_dir / "report.html"):
        dom = subprocess.run([CHROMIUM, *flags, page.as_uri()], capture_output=True, text=True,
                             timeout=120)
        assert dom.returncode == 0, dom.stderr[-2000:]
        parsed = Page()
        parsed.feed(dom.stdout)
        _check(parsed, [])
        title = dom.stdout.split("<title>", 1)[1].split("</title>", 1)[0]
        assert title.startswith("selenofix"), title  # no script set it
