"""The editor in a real browser: Debian's chromium driven by Playwright (software WebGL through
SwiftShader; Playwright's own browser download is never used). One editor and one page for the
module: typing into the labelled inputs, the buttons, a gizmo dragged with the mouse, a click on
the scan in landmark mode, screenshots before and after, and the saved spec deforming the file to
the preview's positions bit for bit."""

from __future__ import annotations

import json
import os
import shutil
import time

import numpy as np
import pytest

pytest.importorskip("viser")
sync_api = pytest.importorskip("playwright.sync_api")

from metadeform import cli  # noqa: E402
from metadeform.deformer import Deformer  # noqa: E402
from metadeform.edit import Editor  # noqa: E402
from metadeform.process import deform_file  # noqa: E402

pytestmark = [pytest.mark.browser, pytest.mark.slow]

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox"]
#: Where the README's screenshot is written (docs/editor.png), when METADEFORM_DOCS_SHOT is set:
#: METADEFORM_DOCS_SHOT=1 pytest tests/edit/test_browser.py
DOCS_SHOT = os.path.join(os.path.dirname(__file__), "..", "..", "docs", "editor.png")


def until(cond, timeout: float = 20.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)
    return bool(cond())


def terrain(n: int = 150) -> np.ndarray:
    g = np.linspace(0.0, 1.0, n)
    x, y = np.meshgrid(g, g)
    return np.stack([x.ravel(), y.ravel(), 0.03 * np.sin(6 * x).ravel() * np.cos(5 * y).ravel()], axis=1)


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    if not os.path.exists(CHROMIUM):
        pytest.skip("Debian's chromium is not installed")
    d = tmp_path_factory.mktemp("browser")
    np.save(d / "scan.npy", terrain())
    spec = {"constraints": [{"kind": "point", "center": [0.5, 0.5, 0.0], "radius": 0.25, "offset": [0, 0, 0.1]}]}
    (d / "spec.json").write_text(json.dumps(spec))
    editor = Editor(d / "scan.npy", spec=d / "spec.json", output=d / "out.json", port=0)
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        page = browser.new_page(viewport={"width": 1200, "height": 760})
        page.goto(editor.url)
        page.get_by_text("metadeform edit").wait_for(timeout=60_000)
        assert until(lambda: len(editor.server.get_clients()) == 1)
        close = page.locator(".mantine-Notification-closeButton")  # the software-WebGL notice
        if close.count():
            close.first.click()
        yield editor, page, d
        browser.close()
    editor.close()


def field(page, label: str):
    """The input labelled ``label`` in the panel."""
    return page.locator(
        f"xpath=//label[normalize-space()='{label}']/ancestor::div[contains(@class,'mantine-Flex-root')][1]"
        "//input[not(@type='hidden')]"
    )


def shot(page) -> np.ndarray:
    import io

    from PIL import Image

    page.wait_for_timeout(600)  # the next frames drawn
    return np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB")).astype(np.int16)


def changed(a: np.ndarray, b: np.ndarray) -> int:
    return int((np.abs(a - b).sum(axis=2) > 30).sum())


def project(editor, world) -> tuple[float, float]:
    """Page pixel of a world point, through the page's camera (OpenCV convention)."""
    from viser import transforms as tf

    cam = next(iter(editor.server.get_clients().values())).camera
    R = tf.SO3(np.asarray(cam.wxyz)).as_matrix()
    p = R.T @ (editor.scene.local(world) - np.asarray(cam.position))
    f = 0.5 * cam.image_height / np.tan(0.5 * cam.fov)
    return f * p[0] / p[2] + 0.5 * cam.image_width, f * p[1] / p[2] + 0.5 * cam.image_height


def cli_message(tmp, doc) -> str:
    import contextlib
    import io

    path = tmp / "cli.json"
    path.write_text(json.dumps(doc))
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert cli.main(["validate", str(path)]) == 2
    return err.getvalue().strip().removeprefix("metadeform: error: ")


def test_framed_typed_and_refused(app):
    editor, page, d = app
    for corner in np.array(np.meshgrid(*zip(editor.scene.lo, editor.scene.hi))).reshape(3, -1).T:
        x, y = project(editor, corner)  # the whole scan in view
        assert 0 <= x <= 1200 and 0 <= y <= 760
    before = shot(page)
    radius = field(page, "radius")
    radius.fill("0.3125")
    radius.press("Enter")
    assert until(lambda: editor.state.entry(0)["radius"] == 0.3125)
    assert editor.wait_idle()
    assert changed(before, shot(page)) > 500  # a wider bump, a wider wireframe
    if os.environ.get("METADEFORM_DOCS_SHOT"):  # the README's picture
        page.screenshot(path=DOCS_SHOT)
    radius.fill("-1")
    radius.press("Enter")
    bad = {"constraints": [dict(editor.state.doc["constraints"][0], radius=-1)]}
    message = page.locator("#md-message")
    assert until(lambda: message.count() == 1)
    assert message.inner_text() == cli_message(d, bad) == "constraints[0].radius: must be > 0, got -1"
    assert editor.state.entry(0)["radius"] == 0.3125
    radius.fill("0.25")
    radius.press("Enter")
    assert until(lambda: editor.state.entry(0)["radius"] == 0.25)


def test_buttons_add_undo_redo(app):
    editor, page, _ = app
    page.get_by_role("button", name="Add sphere", exact=True).click()
    assert until(lambda: len(editor.state) == 2 and editor.selected == 1)
    assert until(lambda: field(page, "sphere_radius").count() == 1)
    page.get_by_role("button", name="Undo", exact=True).click()
    assert until(lambda: len(editor.state) == 1)
    page.get_by_role("button", name="Redo", exact=True).click()
    assert until(lambda: len(editor.state) == 2)
    field(page, "constraint").click()  # the list: select the sphere, remove it
    page.get_by_role("option", name="1: sphere", exact=True).click()
    assert until(lambda: editor.selected == 1)
    page.get_by_role("button", name="Remove", exact=True).click()
    assert until(lambda: len(editor.state) == 1 and editor.selected == 0)
    assert editor.state.entry(0)["kind"] == "point"
    assert editor.wait_idle()


def test_drag_a_gizmo_then_save(app):
    editor, page, d = app
    assert until(lambda: ("center", None) in editor.scene._gizmos)
    editor.wait_idle()
    before = shot(page)
    center = np.asarray(editor.state.entry(0)["center"])
    size = editor.scene._gizmos[("center", None)].scale
    x, y = project(editor, center + [0, 0, 0.3 * size])  # on the gizmo's z arrow
    page.mouse.move(x, y)
    page.mouse.down()
    for k in range(1, 11):
        page.mouse.move(x, y - 4 * k)
    page.mouse.up()
    assert until(lambda: editor.state.entry(0)["center"][2] > center[2] + 0.05)
    assert editor.state.entry(0)["center"][:2] == list(center[:2])
    assert editor.wait_idle()
    after = shot(page)
    assert changed(before, after) > 500
    page.get_by_role("button", name="Save spec", exact=True).click()
    assert until(lambda: (d / "out.json").exists())
    deform_file(Deformer.from_spec(d / "out.json"), d / "scan.npy", d / "out.npy")
    out = np.load(d / "out.npy")
    assert np.array_equal(out[editor.sample.index], editor.preview.deformed)  # bit for bit
    assert np.array_equal(editor.scene.shown(), (out[editor.sample.index] - editor.preview.origin).astype(np.float32))


def test_landmark_click(app):
    editor, page, _ = app
    page.get_by_text("Landmarks", exact=True).click()  # the folder opens
    page.get_by_label("landmark mode").check()
    assert until(lambda: editor.landmarking)
    k = int(np.argmin(np.linalg.norm(editor.sample.points[:, :2] - [0.15, 0.2], axis=1)))
    x, y = project(editor, editor.sample.points[k])  # a point of the scan (where nothing moves)
    page.mouse.click(x, y)
    assert until(lambda: len(editor.landmarks) == 1)
    spacing = 1.0 / 149
    assert np.linalg.norm(editor.landmarks.sources[0] - editor.sample.points[k]) < 2.5 * spacing
