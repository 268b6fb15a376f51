"""The studio in headless Chromium (Debian's chromium + chromium-driver, driven by Selenium).

Skipped when /usr/bin/chromium, /usr/bin/chromedriver or selenium is missing. No browser is
downloaded: both executables are given explicitly. Set ``IOCGYM_STUDIO_SCREENSHOTS=DIR`` to
keep the screenshots (the README's are made that way into ``docs/studio``).
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import pytest

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
if not (os.path.exists(CHROMIUM) and os.access(CHROMIUM, os.X_OK)):
    pytest.skip(f"{CHROMIUM} is missing (apt-get install -y chromium chromium-driver)", allow_module_level=True)
if not os.path.exists(CHROMEDRIVER):
    pytest.skip(f"{CHROMEDRIVER} is missing (apt-get install -y chromium-driver)", allow_module_level=True)
webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (pip install selenium)")
from selenium.webdriver.chrome.service import Service  # noqa: E402
from selenium.webdriver.common.action_chains import ActionChains  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support import expected_conditions as EC  # noqa: E402
from selenium.webdriver.support.ui import Select, WebDriverWait  # noqa: E402

from iocgym.studio.app import ServerThread, create_app  # noqa: E402
from iocgym.studio.study import THESIS_CHARACTERS  # noqa: E402

ADMIN = "browser-admin-token-0123456789"
# the thesis's 20-character study for the README's screenshots; 6 characters for the test otherwise
CHARS = list(THESIS_CHARACTERS) if os.environ.get("IOCGYM_STUDIO_SCREENSHOTS") else list("abegk2")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-dev-shm-usage", "--window-size=1300,1000"]


@pytest.fixture(scope="module")
def server(tmp_path_factory, uji_v1_dir, tiny_assoc_vae):
    path = tmp_path_factory.mktemp("studio-browser") / "studio.sqlite"
    # the thesis model ("auto": lognormal when installed) for the README's screenshots; the fast fallback otherwise
    models = ["auto"] if os.environ.get("IOCGYM_STUDIO_SCREENSHOTS") else ["perturbation"]
    # a trained AssocVAE given by $IOCGYM_ASSOC_VAE for the screenshots; a small one fitted for the test otherwise
    vae = os.environ.get("IOCGYM_ASSOC_VAE") or tiny_assoc_vae
    app = create_app(path, admin_token=ADMIN, study_config={"characters": CHARS, "models": models, "seed": 1}, assoc_vae=vae)
    app.extensions["iocgym_studio"].ensure_study()
    with ServerThread(app, threads=4) as srv:
        yield srv


@pytest.fixture(scope="module")
def driver(tmp_path_factory):
    os.environ.setdefault("SE_OFFLINE", "true")  # never let selenium-manager look anything up
    profile = tmp_path_factory.mktemp("chromium-profile")
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in FLAGS + [f"--user-data-dir={profile}"]:
        opts.add_argument(flag)
    drv = webdriver.Chrome(service=Service(executable_path=CHROMEDRIVER), options=opts)
    drv.set_page_load_timeout(30)
    drv.set_script_timeout(30)
    yield drv
    drv.quit()
    shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture(scope="module")
def shots(tmp_path_factory) -> Path:
    out = os.environ.get("IOCGYM_STUDIO_SCREENSHOTS")
    folder = Path(out) if out else tmp_path_factory.mktemp("shots")
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def _wait(driver, cond, timeout=30):
    return WebDriverWait(driver, timeout).until(cond)


def _fetch_status(driver, method, url, body=None):
    script = """
    const [method, url, body, done] = arguments;
    fetch(url, {method, headers: body ? {'Content-Type': 'application/json'} : {}, body: body ? JSON.stringify(body) : undefined})
      .then(r => done(r.status)).catch(e => done(String(e)));
    """
    return driver.execute_async_script(script, method, url, body)


def _draw_symbol(driver, canvas):
    """A 'b' like symbol: a down stroke and a loop, drawn with the mouse."""
    chain = ActionChains(driver, duration=20)
    chain.move_to_element_with_offset(canvas, -60, -120).click_and_hold()
    for _ in range(12):
        chain.move_by_offset(0, 18)
    chain.release()
    chain.move_to_element_with_offset(canvas, -60, 40).click_and_hold()
    import math

    for k in range(1, 25):
        a = math.pi * (1 - k / 12)
        chain.move_to_element_with_offset(canvas, int(-60 + 55 + 55 * math.cos(a)), int(60 - 50 * math.sin(a) - 10))
    chain.release()
    chain.perform()


def test_draw_a_symbol_and_get_a_motion(server, driver, shots):
    driver.get(server.url + "/draw")
    canvas = driver.find_element(By.ID, "pad")
    _wait(driver, lambda d: len(d.find_elements(By.CSS_SELECTOR, "#backend option")) >= 2)
    _draw_symbol(driver, canvas)
    assert driver.execute_script("return document.getElementById('write').disabled") is False
    driver.find_element(By.ID, "write").click()
    _wait(driver, lambda d: d.find_element(By.ID, "result").get_attribute("data-ready") == "1", timeout=90)
    anim = driver.find_element(By.ID, "anim").get_attribute("src")
    assert anim.startswith("data:image/gif;base64,")
    assert driver.find_element(By.ID, "image").get_attribute("src").startswith("data:image/png;base64,")
    labels = [e.text for e in driver.find_elements(By.CSS_SELECTOR, "#neighbours span")]
    assert len(labels) == 3 and all(len(t) == 1 for t in labels)
    assert "AssocVAE" in driver.find_element(By.ID, "neighbours-note").text
    assert driver.find_element(By.ID, "kind").text
    driver.save_screenshot(str(shots / "draw.png"))


def test_draw_with_the_baxter_and_the_assoc_vae(server, driver, shots):
    driver.get(server.url + "/draw")
    canvas = driver.find_element(By.ID, "pad")
    _wait(driver, lambda d: len(d.find_elements(By.CSS_SELECTOR, "#backend option")) >= 3)
    Select(driver.find_element(By.ID, "backend")).select_by_value("assoc-vae")
    assert "AssocVAE" in driver.find_element(By.ID, "backend-note").text
    _draw_symbol(driver, canvas)
    driver.find_element(By.ID, "write").click()
    _wait(driver, lambda d: d.find_element(By.ID, "result").get_attribute("data-ready") == "1", timeout=90)
    assert "Baxter" in driver.find_element(By.ID, "kind").text
    assert driver.find_element(By.ID, "anim-caption").text == "animation (assoc-vae)"
    captions = [e.text for e in driver.find_elements(By.CSS_SELECTOR, "#model-images .model-image figcaption")]
    assert captions == ["the model's reconstruction of the input"]
    assert "latent" in driver.find_element(By.ID, "neighbours-note").text
    assert "pixel error" in driver.find_element(By.ID, "metrics").text
    driver.save_screenshot(str(shots / "draw_baxter.png"))


def _complete_page(driver, position, choice):
    _wait(driver, lambda d: d.find_element(By.ID, "question").get_attribute("data-position") == str(position))
    options = driver.find_elements(By.CSS_SELECTOR, "#options .option")
    assert len(options) == 5
    ActionChains(driver).move_to_element(options[0].find_element(By.TAG_NAME, "canvas")).perform()  # hover: play
    return options


def test_complete_a_whole_study_and_refuse_going_back(server, driver, shots):
    driver.get(server.url + "/study")
    driver.execute_script("localStorage.clear()")
    driver.get(server.url + "/study")
    _wait(driver, EC.visibility_of_element_located((By.ID, "start"))).click()
    _wait(driver, EC.visibility_of_element_located((By.ID, "age"))).send_keys("34")
    driver.find_element(By.ID, "demo-submit").click()
    token = _wait(driver, lambda d: d.execute_script("return localStorage.getItem('iocgym-study-token')"))
    n = len(CHARS)
    for pos in range(n):
        options = _complete_page(driver, pos, pos % 5)
        if pos == 1:
            time.sleep(0.6)  # let the five animations play a little for the screenshot
        options[pos % 5].click()
        driver.find_elements(By.CSS_SELECTOR, "#likert input")[1 + pos % 3].click()
        if pos == 1:
            driver.save_screenshot(str(shots / "study.png"))
        assert driver.find_element(By.ID, "submit").is_enabled()
        driver.find_element(By.ID, "submit").click()
        if pos == 0:
            # going back: the browser's back button, then forward again, shows the current page, not the past one
            _wait(driver, lambda d: d.find_element(By.ID, "question").get_attribute("data-position") == "1")
            driver.back()
            driver.forward()
            _wait(driver, lambda d: d.find_element(By.ID, "question").get_attribute("data-position") == "1")
            assert "Page 2 of" in driver.find_element(By.ID, "page-label").text
            # re-submitting page 1 with another answer is refused by the server, the same answer is idempotent
            url = f"/api/study/{token}/answer"
            assert _fetch_status(driver, "POST", url, {"position": 0, "choice": 4, "confidence": 5}) == 409
            assert _fetch_status(driver, "POST", url, {"position": 0, "choice": 0, "confidence": 2}) == 200
            assert _fetch_status(driver, "POST", url, {"position": 3, "choice": 0, "confidence": 2}) == 409  # skipping
    _wait(driver, lambda d: d.execute_script("return document.body.dataset.stage") == "done")
    assert "Thank you" in driver.find_element(By.ID, "done").text
    db = server.app.extensions["iocgym_studio"].db
    rows = [r for r in db.responses() if r["token"] == token]
    assert [r["position"] for r in rows] == list(range(n))
    assert [r["choice"] for r in rows] == [p % 5 for p in range(n)]
    assert [r["confidence"] for r in rows] == [2 + p % 3 for p in range(n)]
    assert db.participant(token)["demographics"]["age"] == 34


def test_admin_page_needs_the_token(server, driver, shots):
    driver.get(server.url + "/admin")
    assert "403" in driver.title
    assert _fetch_status(driver, "GET", "/admin") == 403
    assert _fetch_status(driver, "GET", "/admin/api/results") == 403
    # a second participant completes through the API so that the results have two people
    import json
    import urllib.request

    def post(path, body=None):
        req = urllib.request.Request(server.url + path, data=json.dumps(body or {}).encode(), method="POST",
                                     headers={"Content-Type": "application/json"})
        with urllib.request.urlopen(req, timeout=10) as r:
            return json.loads(r.read())

    tok = post("/api/study/join")["token"]
    post(f"/api/study/{tok}/demographics", {"age": 50, "gender": "male", "handedness": "left", "robotics_experience": "none"})
    for pos in range(len(CHARS)):
        post(f"/api/study/{tok}/answer", {"position": pos, "choice": 2, "confidence": 3})
    driver.get(server.url + f"/admin?token={ADMIN}")
    _wait(driver, lambda d: d.find_elements(By.CSS_SELECTOR, "#results table"))
    _wait(driver, lambda d: (d.find_element(By.ID, "figure").get_attribute("src") or "").startswith("blob:"))
    assert "H1" in driver.find_element(By.ID, "results").text
    time.sleep(0.3)
    driver.save_screenshot(str(shots / "admin.png"))


def test_an_invitation_link_shows_the_instructions_first(server, driver):
    """Invited participants read the same instructions as open enrollment, and Start makes no new
    participant; a stale second tab is moved to the server's current page on a conflict."""
    r = server.app.test_client().post("/admin/api/invitations", json={"n": 1}, headers={"X-Admin-Token": ADMIN})
    tok = r.get_json()["tokens"][0]
    db = server.app.extensions["iocgym_studio"].db
    study_id = db.active_study()["id"]
    before = len(db.participants(study_id))
    driver.get(server.url + "/study")
    driver.execute_script("localStorage.clear()")
    driver.get(server.url + f"/study?t={tok}")
    intro = _wait(driver, EC.visibility_of_element_located((By.ID, "intro")))
    assert "Exactly" in intro.text and "cannot skip" in intro.text
    driver.find_element(By.ID, "start").click()
    _wait(driver, EC.visibility_of_element_located((By.ID, "age"))).send_keys("41")
    driver.find_element(By.ID, "demo-submit").click()
    _wait(driver, lambda d: d.find_element(By.ID, "question").get_attribute("data-position") == "0")
    assert len(db.participants(study_id)) == before  # the invitation's participant, no other
    # another tab answered page 1 meanwhile: this tab's answer (another option) is refused, and it shows page 2
    assert _fetch_status(driver, "POST", f"/api/study/{tok}/answer", {"position": 0, "choice": 2, "confidence": 3}) == 200
    options = _complete_page(driver, 0, 0)
    options[0].click()
    driver.find_elements(By.CSS_SELECTOR, "#likert input")[1].click()
    driver.find_element(By.ID, "submit").click()
    _wait(driver, lambda d: d.find_element(By.ID, "question").get_attribute("data-position") == "1")
    assert "already answered" in driver.find_element(By.ID, "message").text
