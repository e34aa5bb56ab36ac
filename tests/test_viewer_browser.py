"""The viewer's page in a real browser: headless Chromium driven by Selenium.

Needs Debian's ``chromium`` and ``chromium-driver`` (``apt-get install -y
chromium chromium-driver``; ``.ci/run`` installs them) and the ``selenium``
package; skips cleanly without them. Expected values come from the CLI run on
the scene file with the edited value written in by text substitution.
"""

from __future__ import annotations

import base64
import json
import math
import shutil
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import SCENES

pytest.importorskip("starlette")
pytest.importorskip("uvicorn")
webdriver = pytest.importorskip("selenium.webdriver")

from selenium.common.exceptions import WebDriverException  # noqa: E402
from selenium.webdriver.common.action_chains import ActionChains  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.common.keys import Keys  # noqa: E402
from selenium.webdriver.support.ui import Select, WebDriverWait  # noqa: E402

from raycaster import cli  # noqa: E402
from raycaster.viewer.server import ViewerServer  # noqa: E402
from raycaster.viewer.state import ViewerState  # noqa: E402

LECTURE = SCENES / "lecture.toml"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None or DRIVER is None, reason="headless Chromium is absent (apt-get install chromium chromium-driver)"
)
#: Seconds to wait for the page: the first render of a process compiles nothing
#: (numba's cache is on disk) but a loaded 2-core machine is slow.
WAIT = 60


@pytest.fixture(scope="module")
def browser():
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--window-size=1400,1100",
    ):
        options.add_argument(arg)
    try:
        driver = webdriver.Chrome(service=Service(DRIVER), options=options)
    except WebDriverException as exc:
        pytest.skip(f"headless Chromium does not start here: {exc.msg}")
    yield driver
    driver.quit()


@pytest.fixture
def viewer():
    """A viewer of the lecture scene served on a free loopback port, in a thread."""
    server = ViewerServer(ViewerState.from_file(LECTURE), port=0)
    thread = threading.Thread(target=server.run, name="viewer-test-server", daemon=True)
    thread.start()
    deadline = time.monotonic() + WAIT
    while not server.server.started:
        assert time.monotonic() < deadline, "the server did not start"
        time.sleep(0.02)
    yield server
    server.stop()
    thread.join(WAIT)


def frames(driver) -> int:
    return int(driver.execute_script("return Number(document.getElementById('render').dataset.frames || 0)"))


def wait_for_frame(driver, after: int, version: str | None = None) -> None:
    def ready(d) -> bool:
        img = d.find_element(By.ID, "render")
        return (
            frames(d) > after
            and d.execute_script("return arguments[0].complete && arguments[0].naturalWidth > 0", img)
            and (version is None or img.get_attribute("data-version") == version)
        )

    WebDriverWait(driver, WAIT).until(ready)


def shown_pixels(driver) -> np.ndarray:
    """The image on the page, as the browser decoded it, (H, W, 3) uint8 (drawn on a canvas, read back losslessly)."""
    url = driver.execute_script(
        "const img = document.getElementById('render');"
        "const c = document.createElement('canvas'); c.width = img.naturalWidth; c.height = img.naturalHeight;"
        "c.getContext('2d').drawImage(img, 0, 0); return c.toDataURL('image/png');"
    )
    path = Path(f"/tmp/viewer-browser-{id(driver)}-{time.monotonic_ns()}.png")
    path.write_bytes(base64.b64decode(url.split(",", 1)[1]))
    try:
        return read_png(path)[..., :3]
    finally:
        path.unlink(missing_ok=True)


def read_png(path: Path) -> np.ndarray:
    """An 8-bit PNG's pixels, (H, W, C) uint8."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    spec = inp.spec()
    px = np.asarray(inp.read_image(0, 0, 0, spec.nchannels, oiio.UINT8)).reshape(spec.height, spec.width, -1)
    inp.close()
    return px


def cli_png(tmp_path: Path, scene: Path, width: int, height: int, pass_name: str = "beauty") -> np.ndarray:
    """``raycaster render SCENE -o X.png --width W --height H --pass P``, read back."""
    out = tmp_path / f"cli-{pass_name}-{width}x{height}.png"
    args = ["render", str(scene), "-o", str(out), "--width", str(width), "--height", str(height), "--pass", pass_name]
    assert cli.main([*args, "-q"]) == 0
    return read_png(out)


def type_value(driver, key: str, text: str, version: str) -> None:
    """Type ``text`` into the number field of ``key`` and press Enter, as a user would; wait for the new image."""
    field = driver.find_element(By.CSS_SELECTOR, f'input[type=number][data-key="{key}"]')
    count = frames(driver)
    field.send_keys(Keys.CONTROL, "a")
    field.send_keys(text, Keys.ENTER)
    wait_for_frame(driver, count, version=version)


def lecture_with(tmp_path: Path, old: str, new: str) -> Path:
    text = LECTURE.read_text()
    assert text.count(old) == 1
    path = tmp_path / "lecture.toml"
    path.write_text(text.replace(old, new))
    return path


def open_page(driver, viewer, size: str = "640x480") -> None:
    driver.get(viewer.url)
    wait_for_frame(driver, 0)
    before = frames(driver)
    Select(driver.find_element(By.ID, "size")).select_by_value(size)
    wait_for_frame(driver, before)


def test_the_page_loads_and_shows_the_first_image(browser, viewer):
    browser.get(viewer.url)
    wait_for_frame(browser, 0)
    img = browser.find_element(By.ID, "render")
    assert int(img.get_attribute("naturalWidth")) > 0
    assert img.get_attribute("data-version") == "0"
    # The pass selector lists the film's registry (what the scene can fill),
    # and the controls cover the lecture's values.
    passes = [o.get_attribute("value") for o in browser.find_elements(By.CSS_SELECTOR, "#pass option")]
    from raycaster.film import PASSES

    # The lecture scene has no texture map, so no uv pass (it would be black).
    assert passes == [p for p in PASSES if p != "uv"]
    for key in ("materials.shiny_50.shininess", "lights[0].position[0]", "lights[0].diffuse[1]", "camera.eye[2]"):
        assert browser.find_elements(By.CSS_SELECTOR, f'input[type=number][data-key="{key}"]'), key
    assert browser.get_log("browser") == []  # no script errors, no failed requests


def test_alpha_changed_with_the_control_changes_the_image_to_the_clis(browser, viewer, tmp_path):
    open_page(browser, viewer)
    before_pixels = shown_pixels(browser)
    np.testing.assert_array_equal(before_pixels, cli_png(tmp_path, LECTURE, 640, 480))
    field = browser.find_element(By.CSS_SELECTOR, 'input[type=number][data-key="materials.shiny_50.shininess"]')
    assert field.get_attribute("value") == "50"
    type_value(browser, "materials.shiny_50.shininess", "5", version="1")
    after = shown_pixels(browser)
    assert viewer.state.scene_json()["materials"]["shiny_50"]["shininess"] == 5
    changed = np.any(after != before_pixels, axis=-1)
    assert changed.sum() > 500
    # Only the right-hand sphere (shiny_50) changed: its highlight spread out.
    cols = np.nonzero(changed.any(axis=0))[0]
    assert cols.min() > 400, cols.min()
    edited = lecture_with(tmp_path, "shininess = 50", "shininess = 5")
    np.testing.assert_array_equal(after, cli_png(tmp_path, edited, 640, 480))


def test_a_click_on_a_sphere_shows_the_clis_probe(browser, viewer, tmp_path, capsys):
    open_page(browser, viewer)
    type_value(browser, "materials.shiny_5.shininess", "20", version="1")
    img = browser.find_element(By.ID, "render")
    ActionChains(browser).move_to_element(img).click().perform()  # the image's centre: the middle sphere
    WebDriverWait(browser, WAIT).until(lambda d: d.find_elements(By.ID, "probe-sum"))
    body = browser.find_element(By.ID, "probe-body")
    row, col = int(body.get_attribute("data-row")), int(body.get_attribute("data-col"))
    assert (body.get_attribute("data-width"), body.get_attribute("data-height")) == ("640", "480")
    assert abs(row - 240) <= 1 and abs(col - 320) <= 1, (row, col)
    total = browser.find_element(By.ID, "probe-sum")
    shown = json.loads(total.get_attribute("data-color"))

    edited = lecture_with(tmp_path, "shininess = 5\n", "shininess = 20\n")
    capsys.readouterr()
    args = ["probe", str(edited), str(row), str(col), "--width", "640", "--height", "480", "--json"]
    assert cli.main(args) == 0
    expected = json.loads(capsys.readouterr().out)
    assert expected["hit"] and expected["shape"] == "sphere"
    assert shown == expected["color"]
    # The text shows the same sum, to the six digits `raycaster probe` prints.
    for x in expected["color"]:
        assert f"{x:.6g}" in total.text, (x, total.text)
    assert "I = ambient" in total.text
    # The panel is laid out like the equation: each term of the one light, with its value.
    panel = body.text
    for word in ("I_a ρ_a", "max(0, s·n)", "max(0, r·v)^α", "r = 2 (n·s) n − s"):
        assert word in panel
    light = expected["lights"][0]
    assert f"{light['s_dot_n']:.6g}" in panel and f"{light['phong_alpha']:.6g}" in panel


def test_drag_orbits_the_camera_and_the_wheel_zooms(browser, viewer):
    open_page(browser, viewer)
    img = browser.find_element(By.ID, "render")
    count = frames(browser)
    ActionChains(browser).move_to_element(img).click_and_hold().move_by_offset(60, 0).move_by_offset(
        60, 30
    ).release().perform()
    wait_for_frame(browser, count)
    WebDriverWait(browser, WAIT).until(lambda d: not d.execute_script("return editing || Object.keys(pending).length"))
    eye = np.array(viewer.state.scene_json()["camera"]["eye"], float)
    assert not np.allclose(eye, [0, 0, 9])
    assert math.isclose(np.linalg.norm(eye), 9, rel_tol=1e-5)  # an orbit about look_at keeps the distance
    assert browser.find_elements(By.ID, "probe-sum") == []  # a drag is not a click
    ActionChains(browser).scroll_to_element(img).scroll_from_origin(
        webdriver.common.actions.wheel_input.ScrollOrigin.from_element(img), 0, 200
    ).perform()
    WebDriverWait(browser, WAIT).until(
        lambda d: not math.isclose(np.linalg.norm(viewer.state.scene_json()["camera"]["eye"]), 9, rel_tol=1e-3)
    )
    assert np.linalg.norm(viewer.state.scene_json()["camera"]["eye"]) > 9  # scrolling down moves away


def test_a_fast_drag_shows_frames_as_it_goes_and_cancels_no_render(browser, viewer):
    open_page(browser, viewer)
    img = browser.find_element(By.ID, "render")
    count = frames(browser)
    # 60 pointer moves 10 ms apart: far faster than a frame comes (tens of milliseconds at best).
    chain = ActionChains(browser, duration=10).move_to_element(img).click_and_hold()
    for _ in range(60):
        chain.move_by_offset(2, 0)
    chain.release().perform()
    WebDriverWait(browser, WAIT).until(
        lambda d: not d.execute_script("return editing || framing || Object.keys(pending).length")
    )
    # The page sends the next edit only once the last one's frame is shown, so
    # no render it asked for was cancelled by its own newer edit...
    assert img.get_attribute("data-restarts") == "0"
    # ...and the last frame shows the last position.
    assert img.get_attribute("data-version") == str(viewer.state.version)
    assert frames(browser) > count and viewer.state.version >= 1
    assert math.isclose(np.linalg.norm(viewer.state.scene_json()["camera"]["eye"]), 9, rel_tol=1e-5)


def test_dragging_a_light_moves_it_parallel_to_the_image(browser, viewer):
    open_page(browser, viewer)
    Select(browser.find_element(By.ID, "drag-mode")).select_by_value("0")
    img = browser.find_element(By.ID, "render")
    count = frames(browser)
    ActionChains(browser).move_to_element(img).click_and_hold().move_by_offset(80, 0).release().perform()
    wait_for_frame(browser, count)
    WebDriverWait(browser, WAIT).until(lambda d: not d.execute_script("return editing || Object.keys(pending).length"))
    x, y, z = viewer.state.scene_json()["lights"][0]["position"]
    # The camera looks down -z from z = 9 with a 30 degree fov over 480 rows: at the
    # light's depth (1) a pixel spans 2 tan(15 deg) / 480, and a drag to the right
    # moves the light along +x only, with the pointer.
    assert math.isclose(x, -3 + 80 * 2 * math.tan(math.radians(15)) / 480, rel_tol=1e-3)
    assert math.isclose(y, 4, abs_tol=1e-6) and math.isclose(z, 8, abs_tol=1e-6)


def test_the_pass_selector_shows_the_clis_pass(browser, viewer, tmp_path):
    open_page(browser, viewer)
    for pass_name in ("specular", "normal", "depth"):
        count = frames(browser)
        Select(browser.find_element(By.ID, "pass")).select_by_value(pass_name)
        wait_for_frame(browser, count)
        expected = cli_png(tmp_path, LECTURE, 640, 480, pass_name)
        np.testing.assert_array_equal(shown_pixels(browser), expected, err_msg=pass_name)


def test_copy_scene_and_the_save_links(browser, viewer):
    import tomllib

    import httpx

    open_page(browser, viewer)
    type_value(browser, "lights[0].position[1]", "2.5", version="1")
    browser.find_element(By.ID, "copy-scene").click()
    WebDriverWait(browser, WAIT).until(lambda d: d.find_element(By.ID, "toml-text").get_attribute("value"))
    text = browser.find_element(By.ID, "toml-text").get_attribute("value")
    data = tomllib.loads(text)
    assert data["lights"][0]["position"] == [-3, 2.5, 8]
    assert data == tomllib.loads(LECTURE.read_text().replace("position = [-3, 4, 8]", "position = [-3, 2.5, 8]"))
    browser.find_element(By.CSS_SELECTOR, "#toml-dialog button").click()
    # The save links name the frame shown: a PNG of the pass, an EXR of every pass, at the size shown.
    png, exr = (browser.find_element(By.ID, i) for i in ("save-png", "save-exr"))
    assert png.get_attribute("download") == "lecture-beauty-640x480.png"
    assert exr.get_attribute("download") == "lecture-640x480.exr"
    got = httpx.get(png.get_attribute("href"), timeout=WAIT)
    assert got.status_code == 200 and got.content[:4] == b"\x89PNG" and got.headers["x-raycaster-version"] == "1"
    got = httpx.get(exr.get_attribute("href"), timeout=WAIT)
    assert got.status_code == 200 and got.content[:4] == b"\x76\x2f\x31\x01"  # OpenEXR's magic number


def test_a_refused_edit_shows_its_one_line_and_puts_the_control_back(browser, viewer):
    open_page(browser, viewer)
    field = browser.find_element(By.CSS_SELECTOR, 'input[type=number][data-key="materials.shiny_50.shininess"]')
    field.send_keys(Keys.CONTROL, "a")
    field.send_keys("-3", Keys.ENTER)
    error = browser.find_element(By.ID, "error")
    WebDriverWait(browser, WAIT).until(lambda d: error.is_displayed())
    assert error.text == "error: " + str(LECTURE) + ": materials.shiny_50.shininess: expected a number > 0, got -3"
    # The field shows the scene's value again: the refused one never applied.
    WebDriverWait(browser, WAIT).until(lambda d: field.get_attribute("value") == "50")
    assert viewer.state.version == 0
