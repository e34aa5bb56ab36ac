"""Make docs/viewer.png: the viewer's page on the lecture scene, in headless Chromium, after a click on a sphere.

    python docs/make_viewer_screenshot.py

Needs the ``viewer`` extra, selenium, and Debian's ``chromium`` and
``chromium-driver``. It serves ``scenes/lecture.toml`` on a free loopback
port, opens the page in a 1400 x 1400 window, sets the right-hand sphere's alpha to 20
with its number field, clicks the middle sphere, and saves the window.
"""

from __future__ import annotations

import os
import shutil
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from selenium import webdriver  # noqa: E402
from selenium.webdriver.chrome.service import Service  # noqa: E402
from selenium.webdriver.common.action_chains import ActionChains  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.common.keys import Keys  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

from raycaster.viewer.server import ViewerServer  # noqa: E402
from raycaster.viewer.state import ViewerState  # noqa: E402

OUT = ROOT / "docs" / "viewer.png"


def frames(driver) -> int:
    return int(driver.execute_script("return Number(document.getElementById('render').dataset.frames || 0)"))


def main() -> None:
    os.chdir(ROOT)  # so that the page names the scene as a user would type it
    server = ViewerServer(ViewerState.from_file("scenes/lecture.toml"), port=0)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    while not server.server.started:
        time.sleep(0.02)
    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which("chromium") or "/usr/bin/chromium"
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1400,1400", "--hide-scrollbars"):
        options.add_argument(arg)
    driver = webdriver.Chrome(service=Service(shutil.which("chromedriver") or "/usr/bin/chromedriver"), options=options)
    try:
        driver.get(server.url)
        WebDriverWait(driver, 60).until(lambda d: frames(d) >= 1)
        field = driver.find_element(By.CSS_SELECTOR, 'input[type=number][data-key="materials.shiny_50.shininess"]')
        count = frames(driver)
        field.send_keys(Keys.CONTROL, "a")
        field.send_keys("20", Keys.ENTER)
        WebDriverWait(driver, 60).until(lambda d: frames(d) > count)
        img = driver.find_element(By.ID, "render")
        # A little up and left of the image's centre: on the middle sphere, near its highlight.
        ActionChains(driver).move_to_element_with_offset(img, -25, -30).click().perform()
        WebDriverWait(driver, 60).until(lambda d: d.find_elements(By.ID, "probe-sum"))
        time.sleep(0.3)
        driver.save_screenshot(str(OUT))
    finally:
        driver.quit()
        server.stop()
        thread.join(30)
    print(OUT)


if __name__ == "__main__":
    main()
