"""The static results page (``index.html``), loaded in a real headless browser."""

import json
import re
import shutil
import subprocess
from html import unescape
from pathlib import Path

import pytest

from conftest import run_cli

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or \
    shutil.which("google-chrome")
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None, reason="no chromium on PATH (Debian: apt-get install -y chromium); the "
                             "page's structure is still checked by test_page_without_a_browser")


def _chromium(*args, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
                           "--hide-scrollbars", "--enable-logging=stderr", "--v=0",
                           "--virtual-time-budget=5000", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout)


@pytest.fixture
def small_sweep(toy_plugin, tmp_path) -> Path:
    out = run_cli(["-m", "method=toy_faulty", "method.mode=ok,raise", "task.horizon_factor=3",
                   f"output_root={tmp_path}", "name=page"], cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    folder = tmp_path / "page"
    assert (folder / "index.html").is_file()  # the sweep's end writes it with the tables
    return folder


def test_page_without_a_browser(small_sweep):
    page = (small_sweep / "index.html").read_text()
    assert page.count("<table") >= 2 and 'class="failed"' in page
    assert "http://" not in page.replace("http://www.w3.org", "") and "https://" not in page
    for src in re.findall(r'<img src="([^"]+)"', page):
        assert (small_sweep / unescape(src)).is_file(), src  # relative links to the PNGs
    assert "lfdbench -m method=toy_faulty" in page  # provenance: the command
    assert "min wall" in page and "numpy" in page  # wall time and versions


@needs_chromium
def test_page_renders_in_headless_chromium(small_sweep, tmp_path):
    page = small_sweep / "index.html"
    dom = _chromium("--dump-dom", page.as_uri(), cwd=tmp_path)
    assert dom.returncode == 0, dom.stderr[-2000:]
    console = [ln for ln in dom.stderr.splitlines() if "CONSOLE" in ln]
    assert not console, console  # no JavaScript errors or warnings
    m = re.search(r'data-selftest="([^"]+)"', dom.stdout)
    assert m, "the page's load hook did not run"
    state = json.loads(unescape(m.group(1)))
    assert state["tables"] >= 2 and state["rows"] >= 2 and state["failed"] == 1
    assert state["images"] >= 1 and state["broken"] == 0, state  # every figure loaded

    shot = tmp_path / "page.png"
    out = _chromium(f"--screenshot={shot}", "--window-size=1280,1600", page.as_uri(), cwd=tmp_path)
    assert out.returncode == 0 and shot.is_file() and shot.stat().st_size > 20_000
    from PIL import Image  # matplotlib's dependency

    with Image.open(shot) as img:
        assert img.size == (1280, 1600)
        colours = img.convert("RGB").resize((64, 80)).getcolors(64 * 80)
        assert colours is None or len(colours) > 20  # not a blank page


@needs_chromium
def test_sorting_by_a_header_reorders_the_rows(small_sweep, tmp_path):
    """Click the status header from a tiny driver page (same folder, no network)."""
    driver = small_sweep / "_sort_check.html"
    driver.write_text(
        "<!DOCTYPE html><html><body><iframe id=f src='index.html'></iframe><script>"
        "document.getElementById('f').onload=function(){var d=this.contentDocument;"
        "var t=d.querySelector('table.sortable'); var ths=t.tHead.rows[0].cells; var th=null;"
        "for(var i=0;i<ths.length;i++){if(ths[i].textContent.trim()==='status') th=ths[i];}"
        "th.click(); var a=t.tBodies[0].rows[0].className; th.click();"
        "var b=t.tBodies[0].rows[0].className;"
        "document.body.setAttribute('data-sorted', JSON.stringify([a,b]));};"
        "</script></body></html>")
    dom = _chromium("--allow-file-access-from-files", "--dump-dom", driver.as_uri(), cwd=tmp_path)
    m = re.search(r'data-sorted="([^"]+)"', dom.stdout)
    assert m, dom.stderr[-1500:]
    first, second = json.loads(unescape(m.group(1)))
    assert {first, second} == {"failed", ""}  # ascending puts one kind first, descending the other
