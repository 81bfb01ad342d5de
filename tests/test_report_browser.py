"""The HTML report of a demo run (`boomd report`) in a real browser: headless Chromium (Debian's
`chromium` package; .ci/run installs it) takes a screenshot of the page, and a copy of the page
with a small script marks each image with whether it decoded (naturalWidth > 0), read back
through `--dump-dom`. Skipped, saying why, where chromium or the demo's `sim` extra is absent."""

import re
import shutil
import subprocess
import sys

import pytest

pytest.importorskip("mujoco", reason="the demo needs the `sim` extra")
pytest.importorskip("matplotlib", reason="boomd report draws with matplotlib")

CHROMIUM = next((p for p in map(shutil.which, ("chromium", "chromium-browser")) if p), None)
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (Debian package `chromium`; "
                                                         ".ci/run installs it)")
PNG = b"\x89PNG\r\n\x1a\n"
MARK_IMAGES = """
<script>
window.addEventListener("load", () => {
  for (const img of document.images) img.setAttribute("data-loaded", img.complete && img.naturalWidth > 0 ? "yes" : "no");
  document.body.setAttribute("data-images", String(document.images.length));
});
</script>
"""


def chromium(tmp_path, *args) -> subprocess.CompletedProcess:
    """Headless, with its own profile; no sandbox (CI runs as root; the page is our own file)."""
    return subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                           f"--user-data-dir={tmp_path / 'profile'}", *args], capture_output=True, text=True,
                          timeout=120)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("report")
    demo = subprocess.run([sys.executable, "-m", "boomd", "demo", "--holes", "1", "--quiet", "--log-dir",
                           str(tmp / "demo")], cwd=tmp, capture_output=True, text=True, timeout=300)
    assert demo.returncode in (0, 1), demo.stderr[-3000:]  # 1: the hole not aligned, not this test's subject
    log = sorted((tmp / "demo").glob("boomd-*.mcap"))[0]
    out = subprocess.run([sys.executable, "-m", "boomd", "report", str(log), "-o", str(tmp / "report")],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return tmp / "report" / "report.html"


def test_every_image_of_the_report_loads_in_chromium(report, tmp_path):
    page = report.read_text()
    n_images = page.count("<img ")
    assert n_images >= 5
    checked = tmp_path / "checked.html"
    checked.write_text(page + MARK_IMAGES)
    dom = chromium(tmp_path, "--virtual-time-budget=10000", "--dump-dom", checked.as_uri())
    assert dom.returncode == 0, dom.stderr[-2000:]
    assert f'data-images="{n_images}"' in dom.stdout, dom.stdout[-2000:]  # the script ran on the whole page
    marks = re.findall(r'data-loaded="(yes|no)"', dom.stdout)
    assert marks == ["yes"] * n_images, marks


def test_chromium_takes_a_screenshot_of_the_report(report, tmp_path):
    shot = tmp_path / "report.png"
    run = chromium(tmp_path, "--window-size=1280,3000", f"--screenshot={shot}", report.as_uri())
    assert run.returncode == 0, run.stderr[-2000:]
    data = shot.read_bytes()
    assert data.startswith(PNG)
    width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    assert (width, height) == (1280, 3000)
    assert len(data) > 100_000  # the figures are drawn: a blank page of this size compresses to a few kB
