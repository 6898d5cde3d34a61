"""The web dashboard (`/`, src/api/dashboard/) in Debian's chromium driven by Playwright, against a
live `scancov serve` with API keys: the key is asked for once, every page loads with no console
error, a job submitted from the jobs page advances to done, its labels are tabled and plotted, an
evaluation shows Table III and its plots, and an uploaded scan (a real riverside02 PCD when
SCANCOV_REAL_DATA is set, and a simulated KITTI .bin) gets its covariance ellipse drawn — the
ellipse the page draws is the one the REST predict's covariance gives. Screenshots go to out/."""

import json
import os
import shutil
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from support import ROOT, add_key, serve, simulate

sync_api = pytest.importorskip("playwright.sync_api")

CHROMIUM = os.environ.get("SCANCOV_CHROMIUM", "/usr/bin/chromium")
# The brief's flags: nothing is fetched and no browser is downloaded.
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]
SHOTS = ROOT / "out" / "dashboard"
CHI2_2D_95 = 5.991


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    work = tmp_path_factory.mktemp("dashboard")
    data = simulate(work, frames=12, seed=3)
    keys = work / "keys.txt"
    admin = add_key(keys, "admin", "dashboard")
    predict = add_key(keys, "predict", "vehicle")
    served = serve(work, "--data-root", str(data), "--api-keys", str(keys))
    base = "http://" + served.http
    yield dict(base=base, admin=admin, predict=predict, data=data, served=served)
    served.stop()


def rest(server, path, body=None, key=None, data=None, content_type="application/json"):
    request = urllib.request.Request(server["base"] + path, method="POST" if body or data else "GET")
    request.add_header("authorization", f"Bearer {key or server['admin']}")
    if body is not None:
        data = json.dumps(body).encode()
    if data is not None:
        request.add_header("content-type", content_type)
    try:
        with urllib.request.urlopen(request, data=data, timeout=120) as r:
            return json.loads(r.read())
    except urllib.error.HTTPError as e:
        raise AssertionError(f"{path}: {e.code} {e.read().decode()}") from None


@pytest.fixture(scope="module")
def evaluation(server):
    """A finished evaluation of the simulated sequence, submitted over REST."""
    view = rest(server, "/v1/evaluations", {"sequence": "urban", "window": 5})
    deadline = time.time() + 600
    while view["state"] in ("queued", "running"):
        assert time.time() < deadline, view
        time.sleep(0.5)
        view = rest(server, f"/v1/evaluations/{view['id']}")
    assert view["state"] == "succeeded", view
    return view


@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: `make test` installs Debian's chromium package")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS, headless=True)
        yield b
        b.close()


class Page:
    """A browser page that records console errors and uncaught exceptions."""

    def __init__(self, browser, server, key):
        self.context = browser.new_context(viewport={"width": 1280, "height": 900})
        if key:
            self.context.add_init_script(f"localStorage.setItem('scancov.apiKey', {json.dumps(key)})")
        self.page = self.context.new_page()
        self.errors = []
        self.page.on("console", lambda m: m.type == "error" and self.errors.append(m.text))
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.base = server["base"]

    def open(self, hash_):
        self.page.goto(f"{self.base}/{hash_}")
        return self.page

    def shot(self, name):
        SHOTS.mkdir(parents=True, exist_ok=True)
        self.page.screenshot(path=str(SHOTS / f"{name}.png"), full_page=True)

    def close(self):
        self.context.close()


@pytest.fixture
def admin_page(browser, server):
    p = Page(browser, server, server["admin"])
    yield p
    p.close()


def test_the_pages_are_embedded_and_open(server):
    with urllib.request.urlopen(server["base"] + "/") as r:
        assert r.headers["content-type"].startswith("text/html")
        assert "default-src 'self'" in r.headers["content-security-policy"]
        html = r.read().decode()
    for asset in ("/ui/app.js", "/ui/style.css"):
        assert asset in html
        with urllib.request.urlopen(server["base"] + asset) as r:
            assert r.status == 200 and len(r.read()) > 1000
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(server["base"] + "/ui/nope.js")
    assert e.value.code == 404 and "nope.js" in json.loads(e.value.read())["error"]["message"]


def test_the_key_is_asked_for_once_and_kept(browser, server):
    p = Page(browser, server, None)
    try:
        page = p.open("#/models")
        notice = page.locator("#notice")
        sync_api.expect(notice).to_contain_text("API key")
        sync_api.expect(page.locator("#key-form")).to_have_class("wanted")
        page.fill("#key", server["admin"])
        page.click("#key-form button[type=submit]")
        sync_api.expect(page.locator("[data-model=localization]")).to_be_visible()
        sync_api.expect(notice).to_be_hidden()
        # Kept in the browser: a new visit needs no key.
        page.reload()
        sync_api.expect(page.locator("[data-model=localization]")).to_be_visible()
        assert page.evaluate("localStorage.getItem('scancov.apiKey')") == server["admin"]
    finally:
        p.close()


def test_models_page(admin_page, server):
    page = admin_page.open("#/models")
    card = page.locator("[data-model=localization]")
    sync_api.expect(card).to_contain_text("ready")
    model = rest(server, "/v1/models/localization")
    sync_api.expect(card).to_contain_text(model["serving"]["sha256"])
    sync_api.expect(card.locator(f"[data-version='{model['serving_version']}']")).to_contain_text("serving")
    # An admin's reload answers with the new state.
    card.locator("[data-reload=localization]").click()
    sync_api.expect(page.locator("#notice")).to_contain_text("serving version")
    admin_page.shot("models")
    assert admin_page.errors == []


def test_a_reload_without_the_admin_role_says_why(browser, server):
    p = Page(browser, server, server["predict"])
    try:
        page = p.open("#/models")
        page.locator("[data-reload=localization]").click()
        sync_api.expect(page.locator("#notice")).to_contain_text("admin")
    finally:
        p.close()


def test_a_job_submitted_from_the_page_advances_to_done(admin_page, server):
    page = admin_page.open("#/jobs")
    page.fill("#job-sequence", "urban")
    page.select_option("#job-scenario", "slam")
    page.fill("#job-frame_start", "2")
    page.fill("#job-frame_end", "6")
    page.fill("#job-stride", "1")
    page.fill("#job-samples", "6")
    page.select_option("#job-icp_preset", "accurate")
    page.click("#submit-job button[type=submit]")
    sync_api.expect(page.locator("#notice")).to_contain_text("submitted: 4 frames")
    job_id = page.locator("#notice").text_content().split()[1]
    label = rest(server, f"/v1/jobs/{job_id}")["spec"]["label"]
    assert label["map_surface_variation"] == 0.03 and label["icp"]["kernel"] == "huber:0.1", label
    row = page.locator(f"tr[data-job='{job_id}']")
    bar = row.locator("[role=progressbar]")
    seen = set()
    deadline = time.time() + 300
    while row.get_attribute("data-state") != "succeeded":
        assert time.time() < deadline, (row.get_attribute("data-state"), seen)
        assert row.get_attribute("data-state") in ("queued", "running"), row.text_content()
        seen.add(int(bar.get_attribute("aria-valuenow")))
        page.wait_for_timeout(200)
    sync_api.expect(bar).to_have_attribute("aria-valuenow", "4")
    assert bar.get_attribute("aria-valuemax") == "4"
    assert min(seen) < 4, f"the bar was never seen short of done: {seen}"
    admin_page.shot("jobs")
    # Its labels: one row per frame, σ plotted over frames.
    row.locator("a", has_text="labels").click()
    table = page.locator("#labels")
    sync_api.expect(table.locator("tr[data-frame]")).to_have_count(4)
    assert page.locator("polyline[data-series]").count() == 6
    first = table.locator("tr[data-frame='2'] td").all_text_contents()
    assert all(float(v) > 0 for v in first[1:7]), first
    admin_page.shot("labels")
    assert admin_page.errors == []


def test_a_running_job_can_be_cancelled(admin_page, server):
    view = rest(server, "/v1/jobs", {"labelling": {"sequence": "urban", "scenario": "slam",
                                                   "frame_start": 1, "stride": 1,
                                                   "samples": 500}})
    page = admin_page.open("#/jobs")
    page.locator(f"[data-cancel='{view['id']}']").click()
    sync_api.expect(page.locator(f"tr[data-job='{view['id']}']")).to_have_attribute(
        "data-state", "cancelled")
    assert admin_page.errors == []


def test_evaluation_pages(admin_page, evaluation):
    page = admin_page.open("#/evaluations")
    sync_api.expect(page.locator(f"tr[data-evaluation='{evaluation['id']}']")).to_contain_text("succeeded")
    page.click(f"tr[data-evaluation='{evaluation['id']}'] a")
    table = page.locator("#table3")
    runs = [r["name"] for r in evaluation["result"]["runs"]]
    sync_api.expect(table.locator("tr[data-run]")).to_have_count(len(runs))
    fixed = evaluation["result"]["runs"][runs.index("fixed")]
    cell = table.locator("tr[data-run=fixed] td").nth(1).text_content()
    assert abs(float(cell) - fixed["windows"]["mean_ape_translation_rmse"]) <= 1e-3 * float(cell)
    images = page.locator("img[data-plot]")
    sync_api.expect(images).to_have_count(len(evaluation["plots"]))
    for k in range(images.count()):
        images.nth(k).scroll_into_view_if_needed()
        page.wait_for_function("img => img.complete && img.naturalWidth > 0", arg=images.nth(k).element_handle())
    admin_page.shot("evaluation")
    assert admin_page.errors == []


def expected_ellipse(covariance):
    c = np.asarray(covariance)[:2, :2]
    l2, l1 = np.linalg.eigvalsh(c)
    return np.sqrt(CHI2_2D_95 * l1), np.sqrt(CHI2_2D_95 * l2)


def upload(admin_page, path):
    page = admin_page.open("#/try")
    page.set_input_files("#try-file", str(path))
    page.click("#try-form button[type=submit]")
    ellipse = page.locator("#cov-ellipse")
    sync_api.expect(ellipse).to_have_count(1, timeout=60_000)
    return page, ellipse


def check_ellipse(page, ellipse, answer):
    major, minor = expected_ellipse(answer["covariance"])
    assert float(ellipse.get_attribute("data-major-m")) == pytest.approx(major, rel=1e-9)
    assert float(ellipse.get_attribute("data-minor-m")) == pytest.approx(minor, rel=1e-9)
    magnify = float(ellipse.get_attribute("data-magnify"))
    rx, ry = float(ellipse.get_attribute("rx")), float(ellipse.get_attribute("ry"))
    assert 5 < rx < 320 and 0 < ry <= rx and rx / ry == pytest.approx(major / minor, rel=1e-2)
    assert magnify >= 1
    # The weakest direction: the top eigenvector of the translational block.
    values, vectors = np.linalg.eigh(np.asarray(answer["covariance"])[:3, :3])
    text = page.locator("#weakest").text_content()
    shown = np.array([float(v) for v in text.split("(")[2].split(")")[0].split(",")])
    assert abs(abs(shown @ vectors[:, 2]) - 1) < 0.02, (text, vectors[:, 2])
    # The scan itself is drawn under the ellipse.
    drawn = page.evaluate("""() => {
        const c = document.querySelector('#scan-stage canvas');
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++;
        return n; }""")
    assert drawn > 2000, drawn


def test_try_a_simulated_kitti_bin(admin_page, server):
    scan = server["data"] / "urban" / "velodyne" / "000004.bin"
    page, ellipse = upload(admin_page, scan)
    answer = rest(server, "/v1/models/localization/predict?layout=xyzi", data=scan.read_bytes(),
                  content_type="application/octet-stream")
    check_ellipse(page, ellipse, answer)
    assert admin_page.errors == []


def test_try_a_real_riverside02_pcd(admin_page, server, tmp_path):
    root = os.environ.get("SCANCOV_REAL_DATA")
    if not root:
        pytest.skip("SCANCOV_REAL_DATA is not set")
    scan = Path(root) / "riverside02" / "scans" / "000100.pcd"
    page, ellipse = upload(admin_page, scan)
    answer = rest(server, "/v1/models/localization/predict?layout=pcd", data=scan.read_bytes(),
                  content_type="application/octet-stream")
    check_ellipse(page, ellipse, answer)
    admin_page.shot("try")
    assert admin_page.errors == []
    # The README's screenshot is this page: refreshed by `SCANCOV_UPDATE_SCREENSHOT=1 make test`.
    if os.environ.get("SCANCOV_UPDATE_SCREENSHOT"):
        shutil.copy(SHOTS / "try.png", ROOT / "docs" / "dashboard-try.png")


def test_an_unreadable_upload_is_refused_with_its_reason(admin_page, tmp_path):
    bad = tmp_path / "broken.pcd"
    bad.write_text("VERSION .7\nFIELDS x y\n")
    page = admin_page.open("#/try")
    page.set_input_files("#try-file", str(bad))
    page.click("#try-form button[type=submit]")
    sync_api.expect(page.locator("#notice")).to_contain_text("PCD")
    assert page.locator("#cov-ellipse").count() == 0
