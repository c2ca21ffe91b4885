"""Rewrite the README's screenshots with headless Debian chromium (the test suite's flags).

  python docs/screenshots.py study STUDY_DIR docs/study_page.png      # the rating page, one clip scored
  python docs/screenshots.py html PAGE.html docs/html_report.png      # an HTML report's samples section
"""

from __future__ import annotations

import io
import shutil
import sys
import tempfile
from pathlib import Path

from PIL import Image
from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By
from selenium.webdriver.support import expected_conditions as EC
from selenium.webdriver.support.ui import WebDriverWait

FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync", "--hide-scrollbars")


def driver(width: int, height: int, profile: str) -> webdriver.Chrome:
    o = webdriver.ChromeOptions()
    for f in FLAGS:
        o.add_argument(f)
    o.add_argument(f"--window-size={width},{height}")
    o.add_argument(f"--user-data-dir={profile}")
    o.binary_location = "/usr/bin/chromium"
    return webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=o)


def save_small(png: bytes, out: Path) -> None:
    """A 256-colour PNG: a fraction of the size, no visible loss on a page of flat colours."""
    Image.open(io.BytesIO(png)).convert("RGB").quantize(colors=256).save(out, optimize=True)


def study(study_dir: str, out: str) -> None:
    from sgm.study.server import serve_in_thread

    srv, url = serve_in_thread(study_dir)
    profile = tempfile.mkdtemp()
    d = driver(900, 1010, profile)
    try:
        wait = WebDriverWait(d, 10)
        d.get(url + "/")
        wait.until(EC.visibility_of_element_located((By.ID, "rater"))).send_keys("Dana")
        d.find_element(By.ID, "start").click()
        wait.until(EC.visibility_of_element_located((By.ID, "clip")))
        d.find_element(By.CSS_SELECTOR, "label:has(#scene-4)").click()
        d.find_element(By.CSS_SELECTOR, "label:has(#motion-3)").click()
        wait.until(lambda _: d.execute_script("return Array.from(document.images).every(i => i.complete)"))
        save_small(d.get_screenshot_as_png(), Path(out))
    finally:
        d.quit()
        srv.shutdown()
        shutil.rmtree(profile, ignore_errors=True)


def html(page: str, out: str) -> None:
    profile = tempfile.mkdtemp()
    d = driver(1000, 1000, profile)
    try:
        d.get(Path(page).resolve().as_uri())
        section = d.find_element(By.CSS_SELECTOR, "table.samples")
        d.execute_script("arguments[0].scrollIntoView()", section)
        save_small(section.screenshot_as_png, Path(out))
    finally:
        d.quit()
        shutil.rmtree(profile, ignore_errors=True)


if __name__ == "__main__":
    kind, src, dst = sys.argv[1:4]
    {"study": study, "html": html}[kind](src, dst)
    print(dst)
