"""`orthocal report`'s page in a real headless Chromium (Debian's `chromium`, which .ci/run
installs): it loads with no console message, every image decodes, and its screenshot is not
blank. Each check is first shown to fail on a page that is broken in that way."""
import re
import shutil
import subprocess
from pathlib import Path

import pytest
import matplotlib.image as mpimg
import numpy as np

from orthocal_ros.records.report_html import write_report

SAMPLE = Path(__file__).resolve().parents[1] / "bags" / "sample"
BROWSER = shutil.which("chromium")
pytestmark = [pytest.mark.slow,                      # ~10 s a test: a browser start per check
              pytest.mark.skipif(BROWSER is None, reason="no chromium on this machine (Debian "
                                 "package `chromium`; .ci/run installs it)")]
FLAGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--no-first-run",
         "--disable-extensions", "--virtual-time-budget=5000"]
CONSOLE = re.compile(r":CONSOLE[:(]|Uncaught")
# appended to a copy of the page: at `load` (every image loaded or failed), the title says how
# many images decoded (a decoded image has a natural width)
PROBE = ('<script>window.addEventListener("load", function () { var im = Array.from('
         'document.images); document.title = "images " + im.filter(function (i) { return '
         'i.complete && i.naturalWidth > 0; }).length + "/" + im.length; });</script>')


def chromium(tmp_path, page, *args):
    """Chromium's (stdout, stderr) for `page` (a file) with the extra args."""
    run = subprocess.run([BROWSER, *FLAGS, f"--user-data-dir={tmp_path / 'profile'}", *args,
                          page.resolve().as_uri()], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    return run.stdout, run.stderr


def console_messages(tmp_path, page):
    """Every console message (errors, uncaught exceptions, logs) the page produced."""
    _, err = chromium(tmp_path, page, "--enable-logging=stderr", "--v=0",
                      f"--screenshot={tmp_path / 'console.png'}")
    return [line for line in err.splitlines() if CONSOLE.search(line)]


def decoded_images(tmp_path, page):
    """(decoded, total) images of the page, counted by PROBE in Chromium."""
    probe = page.with_name("probe_" + page.name)
    probe.write_text(page.read_text().replace("</body>", PROBE + "</body>", 1))
    dom, _ = chromium(tmp_path, probe, "--dump-dom")
    m = re.search(r"<title>images (\d+)/(\d+)</title>", dom)
    assert m, "the probe did not run: " + dom[:300]
    return int(m.group(1)), int(m.group(2))


def screenshot_colours(tmp_path, page):
    """How many colours the screenshot of the page has, and its non-white share."""
    shot = tmp_path / f"{page.stem}.png"
    chromium(tmp_path, page, f"--screenshot={shot}", "--window-size=1200,2400")
    rgb = (mpimg.imread(shot)[..., :3] * 255).round().astype(np.uint8).reshape(-1, 3)
    colours = np.unique(rgb, axis=0)
    return len(colours), float(np.mean(np.any(rgb != 255, axis=1)))


def test_the_checks_catch_a_broken_page(tmp_path):
    bad = tmp_path / "bad.html"
    bad.write_text('<!DOCTYPE html><html><head><title>b</title></head><body>'
                   '<img src="data:image/png;base64,AAAA"><script>undefined_function();'
                   '</script></body></html>')
    assert any("Uncaught" in line for line in console_messages(tmp_path, bad))
    assert decoded_images(tmp_path, bad) == (0, 1)
    blank = tmp_path / "blank.html"
    blank.write_text("<!DOCTYPE html><html><head><title>b</title></head><body></body></html>")
    assert screenshot_colours(tmp_path, blank)[0] == 1


def test_the_report_loads_cleanly_and_shows_its_figures(tmp_path):
    page, _ = write_report(SAMPLE, tmp_path / "report")
    assert console_messages(tmp_path, page) == []
    decoded, total = decoded_images(tmp_path, page)
    assert decoded == total == 2
    colours, ink = screenshot_colours(tmp_path, page)
    assert colours > 50 and ink > 0.05, (colours, ink)
