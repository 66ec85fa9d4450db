"""The web app in real headless Chromium: upload through the page, keyboard labeling, export/import, a failed and a finished run, the embedded Rerun viewer.

One browser and one server (with the Rerun web viewer) for the module; each
test works on its own sequence.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import httpx
import pytest

from _app_packages import RunningServer, fit_tabletop_model, tabletop_package, video_only_package, zip_dir

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync", "--enable-unsafe-swiftshader", "--use-angle=swiftshader"]
ARTIFACTS = Path(__file__).resolve().parents[1] / "test-artifacts"
MAGENTA_BGR = (255, 0, 255)

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not os.path.exists(CHROMIUM) and not os.environ.get("CI"), reason="needs /usr/bin/chromium (in CI these tests must run)"),
]


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def server(tmp_path_factory, tabletop_small):
    """One app (with the Rerun web viewer) for the module, holding a tabletop model fitted on the small simulated set."""
    from app.server import create_app

    root = tmp_path_factory.mktemp("browser-app")
    model = fit_tabletop_model(*tabletop_small, root / "tt.json")
    with RunningServer(create_app(root / "data")) as srv:
        assert httpx.post(srv.url + "/api/models", params={"name": "tt"}, content=model.read_bytes()).status_code == 201
        yield srv


@pytest.fixture()
def page(browser):
    ctx = browser.new_context(viewport={"width": 1400, "height": 1100}, accept_downloads=True)
    pg = ctx.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.on("dialog", lambda d: d.accept())  # "save first?" and the like: yes
    pg.errors = errors
    yield pg
    ctx.close()
    assert errors == [], f"errors in the page: {errors}"


def _upload(srv, pkg: Path) -> None:
    r = httpx.post(srv.url + "/api/sequences", content=zip_dir(pkg), headers={"content-type": "application/zip"}, timeout=30)
    assert r.status_code == 201, r.text


def _segs(page, lane: str = "truth-primitive") -> list[tuple[str, int, int]]:
    return [tuple(x) for x in page.eval_on_selector_all(f".track[data-lane='{lane}'] .seg", "s => s.map(x => [x.dataset.label, +x.dataset.start, +x.dataset.end])")]


def _open(page, srv, seq: str) -> None:
    page.goto(f"{srv.url}/label/{seq}")
    page.wait_for_selector("body[data-ready='1']", state="attached")


def test_upload_step_label_save_reload(page, server, tmp_path):
    pkg = tabletop_package(tmp_path / "pkg" / "tt-b", seq_id="tt-b", frames=40)
    zip_path = tmp_path / "tt-b.zip"
    zip_path.write_bytes(zip_dir(pkg, prefix="tt-b/"))
    ARTIFACTS.mkdir(exist_ok=True)
    page.goto(server.url + "/")
    page.wait_for_selector("body[data-ready='1']")
    page.set_input_files("#zip-file", str(zip_path))
    page.click("#zip-form button[type=submit]")
    page.wait_for_selector("#zip-msg.ok")
    assert "Accepted tt-b: 40 frames, 2 cameras" in page.inner_text("#zip-msg")
    page.click("#open-uploaded")
    page.wait_for_selector("body[data-ready='1']")
    # frame stepping, all cameras on the same frame
    for _ in range(3):
        page.keyboard.press("ArrowRight")
    page.wait_for_selector("body[data-frame='3']")
    page.keyboard.press("s")
    page.keyboard.press("Shift+ArrowRight")  # one second = 15 frames
    page.wait_for_selector("body[data-frame='18']")
    assert page.eval_on_selector_all("#videos img", "imgs => imgs.map(i => i.dataset.frame)") == ["18", "18"]
    page.fill("#new-label", "pour cup")  # a label the store does not know yet joins the palette
    page.press("#new-label", "Enter")
    page.keyboard.press("1")
    assert page.get_attribute("#palette .chip.active", "data-name") == "take cup"
    page.keyboard.press("2")
    chosen = page.get_attribute("#palette .chip.active", "data-name")
    assert chosen == "pour cup"
    page.keyboard.press("e")
    seg = page.wait_for_selector(".track[data-lane='truth-primitive'] .seg[data-start='3'][data-end='18']")
    assert seg.get_attribute("data-label") == chosen
    assert page.evaluate("document.body.dataset.dirty") == "1"
    assert page.evaluate("localStorage.getItem('actrec-draft:tt-b') !== null")
    page.keyboard.press("Control+z")
    page.wait_for_selector(".seg[data-start='3'][data-end='18']", state="detached")
    page.keyboard.press("Control+Shift+z")
    page.wait_for_selector(".seg[data-start='3'][data-end='18']")
    page.screenshot(path=str(ARTIFACTS / "label-page.png"), full_page=True)
    page.keyboard.press("Control+s")
    page.wait_for_selector("body[data-dirty='0']")
    page.reload()
    page.wait_for_selector("body[data-ready='1']")
    assert page.query_selector(".track[data-lane='truth-primitive'] .seg[data-start='3'][data-end='18']") is not None
    assert page.evaluate("localStorage.getItem('actrec-draft:tt-b')") is None
    ann = httpx.get(server.url + "/api/sequences/tt-b/annotations").json()
    assert ann["revision"] == 1 and any(l["start_frame"] == 3 and l["end_frame"] == 18 for l in ann["labels"])


def test_keyboard_labeling_regressions_and_export_import_round_trip(page, server, tmp_path):
    """Bugs found on the demo data: a new segment stayed selected, so the next s/e moved it instead of starting the next one;
    a select kept the keyboard; a no-op relabel made an undo step; overlapping segments hid each other."""
    _upload(server, tabletop_package(tmp_path / "tt-k", seq_id="tt-k", frames=60))
    _open(page, server, "tt-k")
    assert _segs(page) == [("take cup", 3, 10)]
    # two segments in a row with s ... e, s ... e
    page.keyboard.press("Home")
    for _ in range(20):
        page.keyboard.press("ArrowRight")
    page.keyboard.press("s")
    page.keyboard.press("Shift+ArrowRight")  # 15 frames: 20 -> 35
    page.keyboard.press("e")
    for _ in range(5):
        page.keyboard.press("ArrowRight")
    page.keyboard.press("s")  # must not move the segment just made
    for _ in range(10):
        page.keyboard.press("ArrowRight")
    page.keyboard.press("e")
    assert sorted(_segs(page)) == [("take cup", 3, 10), ("take cup", 20, 35), ("take cup", 40, 50)]
    # overlapping labels stack on their own rows
    page.keyboard.press("Home")
    for _ in range(5):
        page.keyboard.press("ArrowRight")
    page.keyboard.press("s")
    for _ in range(20):
        page.keyboard.press("ArrowRight")
    page.keyboard.press("e")  # 5..25 overlaps 3..10 and 20..35
    rows = page.eval_on_selector_all(".track[data-lane='truth-primitive'] .seg", "s => s.map(x => [+x.dataset.start, getComputedStyle(x).getPropertyValue('--row').trim()])")
    assert dict(rows)[5] != dict(rows)[3] and dict(rows)[5] != dict(rows)[20]
    # a select gives the keyboard back after a change
    page.select_option("#speed", "2")
    page.keyboard.press("Home")
    page.wait_for_selector("body[data-frame='0']", state="attached")
    # select a segment, relabel it to its own label (no undo step), delete, undo, redo
    seg = page.query_selector(".seg[data-start='40']")
    seg.click()
    undo_depth = page.evaluate("document.body.dataset.undoDepth")
    digit = (int(page.get_attribute("#palette .chip[data-name='take cup']", "data-index")) + 1) % 10
    page.keyboard.press(str(digit))  # take cup again
    assert page.evaluate("document.body.dataset.undoDepth") == undo_depth
    page.keyboard.press("Delete")
    page.wait_for_selector(".seg[data-start='40']", state="detached")
    page.keyboard.press("Control+z")
    page.wait_for_selector(".seg[data-start='40']")
    page.keyboard.press("Control+Shift+z")
    page.wait_for_selector(".seg[data-start='40']", state="detached")
    # drag the right edge of 20..35 to the right, then undo restores it in one step
    handle = page.query_selector(".seg[data-start='20'] .h.r").bounding_box()
    width = page.query_selector(".track[data-lane='truth-primitive']").bounding_box()["width"]
    y = handle["y"] + handle["height"] / 2
    page.mouse.move(handle["x"] + 2, y)
    page.mouse.down()
    page.mouse.move(handle["x"] + 2 + width * 8 / 60, y, steps=5)
    page.mouse.up()
    moved = [s for s in _segs(page) if s[1] == 20][0]
    assert 41 <= moved[2] <= 45, moved
    page.keyboard.press("Control+z")
    assert [s for s in _segs(page) if s[1] == 20][0][2] == 35
    page.keyboard.press("Control+Shift+z")
    # export with unsaved changes saves first (the dialog is accepted), then the file holds them
    with page.expect_download() as dl:
        page.click("#export-csv")
    csv_path = tmp_path / "tt-k.csv"
    dl.value.save_as(csv_path)
    saved = httpx.get(server.url + "/api/sequences/tt-k/annotations").json()
    assert page.evaluate("document.body.dataset.dirty") == "0" and len(saved["labels"]) == 4  # 3 primitives + the task
    assert csv_path.read_text().count("\n") == 1 + 4
    with page.expect_download() as dl:
        page.click("#export-eaf")
    eaf_path = tmp_path / "tt-k.eaf"
    dl.value.save_as(eaf_path)
    key = lambda doc: sorted((l["layer"], l["label"], l.get("object"), l["start_frame"], l["end_frame"]) for l in doc["labels"])  # noqa: E731
    for path, revision in ((eaf_path, saved["revision"] + 1), (csv_path, saved["revision"] + 2)):
        page.set_input_files("#import-file", str(path))
        page.wait_for_selector(f"#banner .msg.ok:has-text('revision {revision}')")
        now = httpx.get(server.url + "/api/sequences/tt-k/annotations").json()
        assert now["revision"] == revision and key(now) == key(saved), path.name
        assert sorted(_segs(page)) == sorted((f"{l['label']} {l['object']}", l["start_frame"], l["end_frame"]) for l in now["labels"] if l["layer"] == "primitive")


def test_detection_error_shows_on_the_page(page, server, tmp_path):
    """A video-only package without object templates: the run fails and the page says why."""
    pkg = tabletop_package(tmp_path / "src", seq_id="tt-novis", frames=20)
    _upload(server, video_only_package(pkg, tmp_path / "tt-novis", cameras=("cam1", "cam2"), templates=False))
    _open(page, server, "tt-novis")
    page.click("#run-start")
    page.wait_for_selector("body[data-run-status='failed']", state="attached", timeout=30_000)
    msg = page.inner_text("#run-msg")
    assert msg.startswith("Run failed: detection in the video failed:") and "object templates templates/<type>.png" in msg, msg
    assert "Traceback" not in msg and "/tmp" not in msg
    page.wait_for_selector("#runs tbody tr td:has-text('failed: detection in the video failed')")


def test_run_shows_in_embedded_rerun_viewer(page, server, tmp_path):
    # a package whose frames are magenta: the viewer's own UI never is, so magenta pixels are the run's camera images
    _upload(server, tabletop_package(tmp_path / "tt-v", seq_id="tt-v", frames=30, background=MAGENTA_BGR))
    _open(page, server, "tt-v")
    assert page.input_value("#run-camera") == "cam2"  # the camera the model was trained from
    page.click("#run-start")
    page.wait_for_selector("body[data-run-status='done']", state="attached", timeout=60_000)
    src = page.get_attribute("#viewer-frame", "src")
    assert "url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A" in src and "%2Fproxy" in src
    frame = page.query_selector("#viewer-frame")
    frame.scroll_into_view_if_needed()
    found = 0
    deadline = time.monotonic() + 90
    shot = ARTIFACTS / "rerun-viewer.png"
    ARTIFACTS.mkdir(exist_ok=True)
    import cv2

    while time.monotonic() < deadline:
        time.sleep(1.5)
        frame.screenshot(path=str(shot))
        img = cv2.imread(str(shot))
        magenta = (img[:, :, 0] > 180) & (img[:, :, 1] < 90) & (img[:, :, 2] > 180)
        found = int(magenta.sum())
        if found > 2000:
            break
    page.screenshot(path=str(ARTIFACTS / "label-page-with-run.png"), full_page=True)
    assert found > 2000, f"the embedded viewer shows no camera image of the run (magenta pixels: {found}); see {shot}"
