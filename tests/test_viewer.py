"""``preint view`` and ``preint.view`` (issue 37): the final frame is the render of the saved
scene, the edited TF is the preset's curve, hostile messages are refused in the page, the
token guards every request, and a real browser (Debian's Chromium through Playwright) drives
the page as a user does."""
import base64
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request

import mitsuba as mi
import numpy as np
import pytest

pytest.importorskip("trame", reason="the viewer needs the view extra (trame)")
from preint import volume_scene  # noqa: E402
from preint.viewer.editor import MAX_NODES  # noqa: E402
from preint.viewer.session import Session  # noqa: E402


@pytest.fixture(scope="module")
def volume(tmp_path_factory):
    from preint import synthetic
    path = str(tmp_path_factory.mktemp("view") / "ml.npy")
    np.save(path, synthetic.marschner_lobb(40).astype(np.float32))
    return path


def session(volume, **options):
    return Session(volume_scene.options(volume, size="64x48", **options))


def test_final_frame_is_the_saved_scene_rendered(volume, tmp_path):
    """The final frame, before and after a TF edit and a camera move, is bit for bit
    mi.render of the scene Save scene writes (what ``preint render`` loads)."""
    s = session(volume)
    for step in range(2):
        frame = s.render_final()
        path = s.save_scene(str(tmp_path / f"s{step}.xml"))
        ref = np.array(mi.render(mi.load_file(path)), np.float32)
        assert np.array_equal(frame.image, ref)
        assert frame.image.shape == (48, 64, 3) and frame.image.max() > 0.05
        c, op = s.tf.widget_nodes(s.raw_of_s)
        op.insert(1, [float(s.raw_of_s(0.4)), 0.7])
        s.set_tf(s.tf.with_widget_nodes(c, op, s.s_of_raw))
        s.update(azimuth=40.0, elevation=-25.0, zoom=1.3, pan=(0.1, -0.05))
    assert os.path.isfile(str(tmp_path / "s1.tf.json"))          # the edited TF beside the scene


def test_unedited_view_is_preint_render_of_the_volume(volume, tmp_path):
    """Unedited, the viewer's final frame is ``preint render VOLUME`` with the same flags."""
    s = session(volume, preset="Inferno", azimuth=30.0)
    out = str(tmp_path / "r.exr")
    r = subprocess.run([sys.executable, "-m", "preint_cli", "render", volume, "-o", out, "--size", "64x48",
                        "--preset", "Inferno", "--azimuth", "30"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    ref = np.array(mi.Bitmap(out), np.float32)[..., :3]
    assert np.array_equal(s.render_final().image, ref)


@pytest.mark.parametrize("preset", ["Cool to Warm", "Inferno", "CT-Bone"])
def test_editor_tf_is_the_presets_curve(volume, preset):
    """The editor's nodes of a preset, made a TF, give the curve the medium made of the
    preset file (kappa and colour at 2000 values of s)."""
    s = session(volume, preset=preset)
    ours = s.renderer_tf()
    p = s.params.scene
    k = s.params.tf_prefix
    ref_points, ref_k = np.asarray(p[k + "tf_points"], np.float64), np.asarray(p[k + "tf_extinction"], np.float64)
    ref_c = np.asarray(p[k + "tf_color"], np.float64)
    x = np.linspace(0, 1, 2000)
    kappa_ref = np.interp(x, ref_points, ref_k)
    kappa = np.interp(x, ours.points, ours.extinction)
    assert np.max(np.abs(kappa - kappa_ref)) <= 2e-3 * max(kappa_ref.max(), 1e-6)
    for ch in range(3):
        assert np.max(np.abs(np.interp(x, ours.points, ours.color[:, ch]) -
                             np.interp(x, ref_points, ref_c[:, ch]))) <= 2e-3


def test_preview_is_the_table_path_close_to_final(volume):
    """A preview at the final's size is the table / even path: close to the final frame."""
    s = session(volume)
    s.preview_side = 10 ** 6
    preview, final = s.render_preview(), s.render_final()
    assert preview.image.shape == final.image.shape
    assert np.abs(preview.image - final.image).mean() < 0.01


def test_preview_films_take_few_sizes():
    """The preview's film follows the measured time but takes one of a few sizes (a film of
    another size compiles new kernels, which cost more than the frame)."""
    from preint.viewer import session as S
    s = S.Session.__new__(S.Session)
    s.preview_times, s.opts = [], volume_scene.options("v.npy", size="800x600")
    s.size = lambda: (800, 600)
    for per_pixel, want in ((1e-6, 256), (4e-7, 384), (1e-9, 800), (1.0, 64)):
        s.preview_times = [per_pixel] * 5
        s._adapt(per_pixel, 1)
        assert s.preview_side == want and (want in S.PREVIEW_SIDES or want == 800)


def test_hostile_messages_are_refused_in_the_page(volume):
    """NaN cameras, 10^6 control points, a 10^52 film, unknown options: a message in the page,
    nothing changed, the session still renders."""
    from preint.viewer.app import ViewerApp
    s = session(volume)
    app = ViewerApp(s, "t")
    before = (s.opts.azimuth, s.opts.zoom, s.generation)
    app.drag(float("nan"), 0, False, 100, 100)
    assert "drag" in app.state.message and "finite" in app.state.message
    app.wheel(float("inf"))
    assert "wheel" in app.state.message
    app._on_tf([[0.0, [1, 0, 0]]] * 10 ** 6, app.state.opacity_nodes)
    assert str(MAX_NODES) in app.state.message
    app._on_tf(app.state.color_nodes, [[0.0, float("nan")], [1.0, 1.0]])
    assert "finite" in app.state.message
    app.edit_point(0, None, 2.0, None)
    assert "opacit" in app.state.message
    app.edit_point(0, None, None, "red")
    assert "#rrggbb" in app.state.message
    app._on_options("composite", "bogus", 1.0, False, 0, 0)
    assert "classification" in app.state.message
    app._on_options("composite", "preint", -1.0, False, 0, 0)
    assert "step" in app.state.message
    with pytest.raises(Exception, match="scale"):
        s.save_png("/nonexistent/x.png", scale=10 ** 52)
    assert (s.opts.azimuth, s.opts.zoom, s.generation) == before
    app.drag(10, 0, False, 100, 100)
    assert app.state.message == "" and s.opts.azimuth != before[0]
    assert s.render_final().image.max() > 0


def test_pan_moves_the_focal_point_along_the_view():
    """camera(pan=(dx, dy)): target and origin move by radius (dx right + dy up)."""
    o0, t0, up, _ = volume_scene.camera([0, 0, 0], [2, 1, 1], 30, 20)
    o1, t1, up1, _ = volume_scene.camera([0, 0, 0], [2, 1, 1], 30, 20, pan=(0.5, -0.25))
    radius = 0.5 * np.linalg.norm([2, 1, 1])
    view = (t0 - o0) / np.linalg.norm(t0 - o0)
    right = np.cross(view, up)
    np.testing.assert_allclose(t1 - t0, radius * (0.5 * right - 0.25 * up), atol=1e-12)
    np.testing.assert_allclose(o1 - o0, t1 - t0, atol=1e-12)
    np.testing.assert_allclose(up1, up)


def test_volume_defaults_are_the_flags_defaults():
    """volume_scene.DEFAULTS (Python's) are the command line's defaults."""
    from preint_cli.program import parser
    args = parser().parse_args(["render", "v.npy", "-o", "x.png"])
    assert {name: default for _, name, default in args.volume_flags} == volume_scene.DEFAULTS


def test_python_view_gives_its_state(volume):
    """preint.view: .image() is mi.render of .scene(), .tf the renderer's TF, a token URL."""
    import preint
    v = preint.view(volume, size="48x32", preset="Viridis")
    try:
        assert v.url.startswith("http://127.0.0.1:") and "?token=" in v.url
        ref = np.array(mi.render(mi.load_string(v.scene())), np.float32)
        assert np.array_equal(v.image(), ref)
        assert len(v.tf.points) >= 2 and v.tf.extinction.max() > 0
        assert "<iframe" in v._repr_html_()
    finally:
        v.stop()
    with pytest.raises(preint.PreintError, match=r"^zoom: must lie in \[0.001, 1000\], got 0$"):   # Python's name, not --zoom
        preint.view(volume, zoom=0.0)


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "preint_cli", *map(str, args)], capture_output=True, text=True,
                          timeout=120)


def test_bad_input_fails_before_serving(volume, tmp_path):
    """A port in use, an unknown preset, a scene file without a sensor or with a volume's
    flag: one line, exit 2, nothing served."""
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        r = run_cli("view", volume, "--no-browser", "--port", port)
    assert r.returncode == 2 and f"--port: {port} on 127.0.0.1 is in use" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    r = run_cli("view", volume, "--no-browser", "--preset", "No Such Preset")
    assert r.returncode == 2 and "No Such Preset" in r.stderr and "Traceback" not in r.stderr
    xml = tmp_path / "s.xml"
    xml.write_text("<scene version='3.0.0'/>")
    r = run_cli("view", xml, "--no-browser")
    assert r.returncode == 2 and "has no <sensor>" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = run_cli("view", xml, "--no-browser", "--azimuth", "10")
    assert r.returncode == 2 and "--azimuth: applies to a volume file" in r.stderr


# -- a scene file ---------------------------------------------------------------------------
def saved_scene(volume, folder, **flags):
    """``preint render VOLUME --save-scene`` into ``folder``, the volume beside it by a relative name."""
    folder.mkdir(exist_ok=True)
    shutil.copy(volume, folder / "vol.npy")
    xml = folder / "scene.xml"
    extra = [x for k, v in flags.items() for x in (("--" + k,) if v is True else ("--" + k, str(v)))]
    r = run_cli("render", folder / "vol.npy", "--size", "64x48", "--save-scene", xml, "-o", folder / "s.png", *extra)
    assert r.returncode == 0, r.stderr
    xml.write_text(xml.read_text().replace(str(folder / "vol.npy"), "vol.npy"))
    return xml


@pytest.mark.parametrize("ortho", [False, True])
def test_scene_file_view_turns_the_files_camera(volume, tmp_path, ortho):
    """preint view SCENE.xml: unedited, the final frame is the file's render (bits); turned,
    zoomed and panned, it is ParaView's camera of the volume viewer with the angles added (an
    independent construction: look_at of the orbit's closed form); saved elsewhere, the scene
    still finds its relative volume and renders the final frame."""
    from preint.viewer.scene_file import FileSession
    a = tmp_path / "a"
    a.mkdir()
    xml = saved_scene(volume, a, azimuth=20, **({"ortho": True} if ortho else {}))
    s = FileSession(str(xml))
    assert np.array_equal(s.render_final().image, np.array(mi.render(mi.load_file(str(xml))), np.float32))
    s.update(azimuth=30.0, elevation=10.0, zoom=1.3, pan=(0.1, -0.2))
    final = s.render_final().image
    v = session(volume, azimuth=50.0, elevation=10.0, zoom=1.3, pan=(0.1, -0.2), ortho=ortho)
    assert np.abs(final - v.render_final().image).max() < 1e-3
    preview = s.render_preview().image
    assert preview.shape == final.shape and np.abs(preview - final).mean() < 0.01
    b = tmp_path / "b"
    b.mkdir()
    s.set_tf(s.tf.with_widget_nodes(*s.tf.widget_nodes(s.raw_of_s)[:1],
                                    [[x, 0.5 * o] + rest for x, o, *rest in s.tf.widget_nodes(s.raw_of_s)[1]],
                                    s.s_of_raw))
    edited = s.render_final().image
    s.save_scene(str(b / "saved.xml"))
    assert (b / "saved.tf.json").is_file() and "transfer_function" in (b / "saved.xml").read_text()
    out = b / "saved.png"
    r = run_cli("render", b / "saved.xml", "-o", out)
    assert r.returncode == 0, r.stderr
    ref = np.array(mi.render(mi.load_file(str(b / "saved.xml"))), np.float32)
    assert np.array_equal(edited, ref) and not np.array_equal(edited, final)
    s.close()


def test_scene_file_view_refuses_what_it_cannot_change(volume, tmp_path):
    """A scene file's lights are its own; a non-preint integrator takes no preint options;
    the scene needs one tfmedium of its own and a sensor the viewer can turn; Python's
    preint.view takes no volume options with a scene."""
    import preint
    from preint.viewer.scene_file import FileSession
    xml = saved_scene(volume, tmp_path)
    s = FileSession(str(xml))
    with pytest.raises(preint.PreintError, match="shading"):
        s.update(shading="phong")
    lit = FileSession(str(saved_scene(volume, tmp_path / "lit", shading="phong")))
    lit.update(blend="average", shading="phong", light="0,0")      # what the page sends with shading on
    with pytest.raises(preint.PreintError, match="shading"):
        lit.update(shading="phong", light="30,0")
    s.update(blend="mip")
    assert 'name="blend" value="mip"' in s.xml()
    text = xml.read_text()
    other = tmp_path / "volpath.xml"
    other.write_text(text.replace('<integrator type="preint">', '<integrator type="volpath">')
                     .replace('<float name="step_size" value="1.0"/>', ""))
    with pytest.raises(preint.PreintError, match="blend: the scene's integrator is 'volpath'"):
        FileSession(str(other)).update(blend="mip")
    for bad, match in ((text.replace('type="perspective"', 'type="thinlens"'), "sensor: preint view turns"),
                       (text.replace('type="tfmedium"', 'type="homogeneous"'), "found 0"),
                       ("<scene version='3.0.0'><sensor", "not XML")):
        other.write_text(bad)
        with pytest.raises(preint.PreintError, match=match):
            FileSession(str(other))
    with pytest.raises(preint.PreintError, match="zoom: applies to a volume file"):
        preint.view(str(xml), zoom=2.0)


# -- in a real browser ------------------------------------------------------------------------
def chromium():
    path = shutil.which("chromium")
    if path is None:
        pytest.skip("needs Debian's chromium (make test installs it as root: scripts/check_chromium.sh)")
    pytest.importorskip("playwright", reason="needs playwright (the test extra)")
    return path


FINAL_AFTER = ("n => { const e = document.querySelector('[aria-label=\"Render status\"]'); "
               "return e && +e.dataset.frame > n && e.textContent.startsWith('final'); }")


def png_pixels(data):
    """A PNG's 8-bit pixels (Mitsuba's reader)."""
    import tempfile
    with tempfile.NamedTemporaryFile(suffix=".png") as f:
        f.write(data)
        f.flush()
        return np.array(mi.Bitmap(f.name))


def test_browser_drives_the_viewer(volume, tmp_path):
    """Load, wait for the final frame (the bits of ``preint render`` of the saved scene),
    drag, edit a TF point, pick a preset, save and render, a NaN message, the token refusal
    over HTTP and WebSocket, and a clean stop on Ctrl-C."""
    exe = chromium()
    from playwright.sync_api import sync_playwright
    save = tmp_path / "saved"
    save.mkdir()
    proc = subprocess.Popen([sys.executable, "-m", "preint_cli", "view", volume, "--no-browser", "--size", "96x64",
                             "--save-dir", str(save)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith("preint view: http://127.0.0.1:") and "?token=" in line, proc.stderr.read()
        url = line.split()[-1]
        base = url.split("?")[0]
        for bad in (base, base + "?token=wrong", base + "index.html"):
            with pytest.raises(urllib.error.HTTPError) as e:
                urllib.request.urlopen(bad, timeout=10)
            assert e.value.code == 403
        ws = urllib.request.Request(base + "ws", headers={
            "Connection": "Upgrade", "Upgrade": "websocket", "Sec-WebSocket-Version": "13",
            "Sec-WebSocket-Key": base64.b64encode(os.urandom(16)).decode()})
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(ws, timeout=10)
        assert e.value.code == 403
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=exe, headless=True, args=["--no-sandbox"])
            page = browser.new_page()
            page.goto(url)
            page.wait_for_function(FINAL_AFTER, arg=0, timeout=180000)
            status = page.get_by_label("Render status")

            def frame():
                return int(status.get_attribute("data-frame"))

            def saved_file(before, ext, seconds):
                """The name of the file ending in ``ext`` that appeared in the save folder."""
                for _ in range(int(seconds * 10)):
                    new = [f for f in set(os.listdir(save)) - before if f.endswith(ext) and ".part" not in f]
                    if new:
                        return new[0]
                    time.sleep(0.1)
                raise AssertionError(f"no {ext} file saved within {seconds} s")

            def saved_render():
                """Save scene, render it with preint render, compare with the page's PNG."""
                for _ in range(60):           # settled: a final frame, and no other for a second
                    n = frame()
                    time.sleep(1.0)
                    if frame() == n and status.text_content().startswith("final"):
                        break
                before = set(os.listdir(save))
                shown = page.get_by_label("Volume view").get_attribute("src")
                page.get_by_label("Save scene").click()
                xml = saved_file(before, ".xml", 30)
                assert page.get_by_label("Volume view").get_attribute("src") == shown   # no frame came meanwhile
                out = str(tmp_path / (xml + ".png"))
                r = run_cli("render", save / xml, "-o", out)
                assert r.returncode == 0, r.stderr
                return xml, png_pixels(open(out, "rb").read())

            def page_pixels():
                src = page.get_by_label("Volume view").get_attribute("src")
                assert src.startswith("data:image/png;base64,")
                return png_pixels(base64.b64decode(src.split(",", 1)[1]))

            img0 = page_pixels()
            xml, ref = saved_render()
            assert np.array_equal(img0, ref) and img0.shape[:2] == (64, 96)
            # Save PNG at twice the view's size: the same view, finer (its 2x2 means near the frame's)
            before = set(os.listdir(save))
            page.get_by_label("PNG scale").select_option("2")
            page.get_by_label("Save PNG").click()
            big = png_pixels((save / saved_file(before, ".png", 60)).read_bytes()).astype(np.float64)
            assert big.shape[:2] == (128, 192)
            halved = big.reshape(64, 2, 96, 2, -1).mean(axis=(1, 3))
            assert np.abs(halved - img0.astype(np.float64)).mean() < 4.0     # of 255
            # drag: previews while moving, then a new final frame from another azimuth
            n = frame()
            box = page.get_by_label("Volume view").bounding_box()
            page.mouse.move(box["x"] + 30, box["y"] + 30)
            page.mouse.down()
            for k in range(8):
                page.mouse.move(box["x"] + 30 + 5 * k, box["y"] + 30)
                time.sleep(0.02)
            page.mouse.up()
            page.wait_for_function(FINAL_AFTER, arg=n, timeout=120000)
            img1 = page_pixels()
            xml1, ref1 = saved_render()
            assert np.array_equal(img1, ref1) and not np.array_equal(img1, img0)
            assert (save / xml1).read_text() != (save / xml).read_text()
            # edit a TF point's opacity in the point form
            n = frame()
            page.get_by_label("Point index").fill("1")
            page.get_by_label("Point opacity").fill("0.05")
            page.get_by_label("Point opacity").dispatch_event("change")
            page.get_by_label("Point opacity").blur()       # (a blur sends the change again)
            page.wait_for_function(FINAL_AFTER, arg=n, timeout=180000)
            assert page.get_by_label("Viewer message").text_content().strip() == ""
            img2 = page_pixels()
            xml2, ref2 = saved_render()
            assert np.array_equal(img2, ref2) and img2.mean() < img1.mean()     # less opaque: darker over the dark grey
            assert "transfer_function" in (save / xml2).read_text()
            # a preset
            n = frame()
            page.get_by_label("Preset").select_option("Inferno")
            page.wait_for_function(FINAL_AFTER, arg=n, timeout=180000)
            xml3, ref3 = saved_render()
            assert np.array_equal(page_pixels(), ref3) and 'value="Inferno"' in (save / xml3).read_text()
            # a second tab: it shows the same view, and a drag there moves both
            tab = browser.new_page()
            tab.goto(url)
            tab.wait_for_function("n => { const e = document.querySelector('[aria-label=\"Render status\"]'); "
                                  "return e && +e.dataset.frame >= n; }", arg=frame(), timeout=60000)
            same = "s => document.querySelector('[aria-label=\"Volume view\"]').src === s"   # (state reaches a tab in its time)
            tab.wait_for_function(same, arg=page.get_by_label("Volume view").get_attribute("src"), timeout=30000)
            n = frame()
            box2 = tab.get_by_label("Volume view").bounding_box()
            tab.mouse.move(box2["x"] + 40, box2["y"] + 30)
            tab.mouse.down()
            for k in range(6):
                tab.mouse.move(box2["x"] + 40 - 6 * k, box2["y"] + 30 + 2 * k)
                time.sleep(0.02)
            tab.mouse.up()
            page.wait_for_function(FINAL_AFTER, arg=n, timeout=120000)
            xml4, ref4 = saved_render()
            assert np.array_equal(page_pixels(), ref4) and not np.array_equal(ref4, ref3)
            tab.wait_for_function(same, arg=page.get_by_label("Volume view").get_attribute("src"), timeout=30000)
            tab.close()
            # a hostile message: refused in the page, the server keeps running
            page.evaluate("window.trame.trigger('drag', [NaN, 0, false, 100, 100])")
            page.wait_for_function("() => document.querySelector('[aria-label=\"Viewer message\"]')"
                                   ".textContent.includes('finite')", timeout=30000)
            browser.close()
        assert proc.poll() is None
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 130 and time.monotonic() - t0 < 5
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_sixteen_bit_volume_and_mip_preview(tmp_path):
    """A 16-bit CT-like volume (its texels are bytes: no 'data' parameter) gives the page its
    histogram over the raw values (the most populated bin numpy's), and a blend other than
    composite previews (it takes no segment kind) close to its final frame."""
    rng = np.random.default_rng(4)
    raw = np.concatenate([rng.integers(0, 60, 3096), rng.integers(1000, 1200, 1000)]).astype(np.uint16)
    np.save(tmp_path / "ct.npy", rng.permutation(raw).reshape(16, 16, 16))
    s = Session(volume_scene.options(str(tmp_path / "ct.npy"), size="32x32"))
    hist = np.array(s.histogram(bins=64))
    counts, edges = np.histogram(raw, bins=64, range=s.raw_range())
    assert np.argmax(hist[:, 1]) == np.argmax(counts) and hist[:, 1].max() == 1.0
    assert edges[0] <= raw.min() and raw.max() <= edges[-1]
    s.update(blend="mip")
    s.preview_side = 10 ** 6
    preview, final = s.render_preview(), s.render_final()
    assert np.abs(preview.image - final.image).mean() < 0.02
    s.close()


def test_scene_file_with_defaults_and_a_blend(volume, tmp_path):
    """A scene file whose TF and classification come from <default>s ($tf, $mode): the viewer
    reads them; picking mip leaves the file's classification out (mip takes none), and the
    final frame is the saved scene's render."""
    from preint.viewer.scene_file import FileSession
    a = tmp_path / "a"
    xml = saved_scene(volume, a)
    json_tf = a / "tf.json"
    json_tf.write_text('{"points": [0, 0.5, 1], "color": [[0, 0, 0], [1, 0.5, 0.2], [1, 1, 1]], '
                       '"extinction": [0, 6, 12]}')
    text = xml.read_text().replace('<string name="tf_preset" value="Cool to Warm"/>',
                                   '<string name="transfer_function" value="$tf"/>')
    text = text.replace('<integrator type="preint">', '<default name="tf" value="tf.json"/>'
                        '<default name="mode" value="preint"/><integrator type="preint">'
                        '<string name="classification" value="$mode"/>')
    xml.write_text(text)
    s = FileSession(str(xml))
    assert s.opts.tf == str(json_tf) and s.opts.classification == "preint"
    s.update(blend="mip", classification=None)
    assert 'name="classification"' not in s.xml()
    s.render_preview()
    final = s.render_final().image
    s.save_scene(str(tmp_path / "saved.xml"))
    assert np.array_equal(final, np.array(mi.render(mi.load_file(str(tmp_path / "saved.xml"))), np.float32))
    s.close()
