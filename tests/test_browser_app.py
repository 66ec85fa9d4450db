"""The web app in real headless Chromium: upload through the page, keyboard labeling, save and reload, a run in the embedded Rerun viewer."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

from _app_packages import RunningServer, tabletop_package, zip_dir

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


@pytest.fixture()
def page(browser):
    ctx = browser.new_context(viewport={"width": 1400, "height": 1100})
    pg = ctx.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.errors = errors
    yield pg
    ctx.close()
    assert errors == [], f"errors in the page: {errors}"


def test_upload_step_label_save_reload(page, tmp_path):
    from app.server import create_app

    pkg = tabletop_package(tmp_path / "pkg" / "tt-b", seq_id="tt-b", frames=40)
    zip_path = tmp_path / "tt-b.zip"
    zip_path.write_bytes(zip_dir(pkg, prefix="tt-b/"))
    ARTIFACTS.mkdir(exist_ok=True)
    with RunningServer(create_app(tmp_path / "data", viewer_port=0)) as srv:
        page.goto(srv.url + "/")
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
        seg = page.wait_for_selector(f".track[data-lane='truth-primitive'] .seg[data-start='3'][data-end='18']")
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
        import httpx

        ann = httpx.get(srv.url + "/api/sequences/tt-b/annotations").json()
        assert ann["revision"] == 1 and any(l["start_frame"] == 3 and l["end_frame"] == 18 for l in ann["labels"])


def test_run_shows_in_embedded_rerun_viewer(page, tmp_path, tabletop_small):
    import httpx

    from app.server import create_app

    dataset, _ = tabletop_small
    # a package whose frames are magenta: the viewer's own UI never is, so magenta pixels are the run's camera images
    pkg = tabletop_package(tmp_path / "pkg" / "tt-v", seq_id="tt-v", frames=30, background=MAGENTA_BGR)
    with RunningServer(create_app(tmp_path / "data")) as srv:
        with httpx.Client(base_url=srv.url, timeout=30) as c:
            for p in sorted(q for q in dataset.iterdir() if (q / "sequence.json").is_file())[:4]:
                extra = {"annotations.json": (dataset / "annotations" / f"{p.name}.json").read_bytes()}
                assert c.post("/api/sequences", content=zip_dir(p, extra=extra, skip={"annotations.json"}), headers={"content-type": "application/zip"}).status_code == 201
            assert c.post("/api/sequences", content=zip_dir(pkg), headers={"content-type": "application/zip"}).status_code == 201
            job = c.post("/api/models/train", json={"name": "tt", "scenario": "tabletop", "camera": "cam2"}).json()
            for _ in range(600):
                if c.get(f"/api/jobs/{job['id']}").json()["status"] in ("done", "failed"):
                    break
                time.sleep(0.1)
            assert c.get("/api/models/tt").status_code == 200
        page.goto(srv.url + "/label/tt-v")
        page.wait_for_selector("body[data-ready='1']")
        page.select_option("#run-camera", "cam2")
        page.click("#run-start")
        page.wait_for_selector("body[data-run-status='done']", timeout=60_000)
        src = page.get_attribute("#viewer-frame", "src")
        assert "url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A" in src and "%2Fproxy" in src
        frame = page.query_selector("#viewer-frame")
        frame.scroll_into_view_if_needed()
        found = 0
        deadline = time.monotonic() + 90
        shot = ARTIFACTS / "rerun-viewer.png"
        ARTIFACTS.mkdir(exist_ok=True)
        while time.monotonic() < deadline:
            time.sleep(3)
            frame.screenshot(path=str(shot))
            import cv2

            img = cv2.imread(str(shot))
            magenta = (img[:, :, 0] > 180) & (img[:, :, 1] < 90) & (img[:, :, 2] > 180)
            found = int(magenta.sum())
            if found > 2000:
                break
        page.screenshot(path=str(ARTIFACTS / "label-page-with-run.png"), full_page=True)
        assert found > 2000, f"the embedded viewer shows no camera image of the run (magenta pixels: {found}); see {shot}"
