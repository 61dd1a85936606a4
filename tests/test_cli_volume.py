"""`preint render VOLUME`: a volume rendered in one line with ParaView's camera, the saved
scene rendering the same image, and bad flags refused in one line before any work."""
import math
import os
import subprocess
import sys

import mitsuba as mi
import numpy as np
import pytest

from helpers import write_tf
from preint import volume_scene

KAPPA, COLOR, BG = 2.0, [0.8, 0.4, 0.2], 0.25


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "preint_cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd)


@pytest.fixture
def homogeneous(tmp_path):
    np.save(tmp_path / "c.npy", np.full((8, 8, 8), 0.5, np.float32))
    tf = write_tf(tmp_path / "tf.json", [0, 1], [COLOR] * 2, [KAPPA] * 2)
    return tmp_path / "c.npy", tf


@pytest.mark.parametrize("view", [[], ["--ortho"], ["--azimuth", "90"], ["--elevation", "-90", "--zoom", "0.7"]])
def test_centre_pixel_is_the_closed_form(homogeneous, tmp_path, view):
    """The camera is aimed at the box's centre from outside it, so the centre pixel's ray
    crosses one unit of the unit cube along an axis: c (1 - e^-kappa) + e^-kappa L_bg."""
    vol, tf = homogeneous
    out = tmp_path / "x.exr"
    r = run("render", vol, "--tf", tf, "--size", "33x33", "--background", f"{BG},{BG},{BG}", "-o", out, *view)
    assert r.returncode == 0, r.stderr
    img = np.array(mi.Bitmap(str(out)))
    expected = np.array(COLOR) * (1 - math.exp(-KAPPA)) + math.exp(-KAPPA) * BG
    np.testing.assert_allclose(img[16, 16, :3], expected, rtol=2e-3)
    assert np.allclose(img[0, 0, :3], BG, atol=1e-6)          # a corner sees the background


def test_saved_scene_renders_the_same_image(tmp_path):
    rng = np.random.default_rng(4)
    np.save(tmp_path / "r.npy", rng.random((9, 10, 11)).astype(np.float32))
    a, b, xml = tmp_path / "a.exr", tmp_path / "b.exr", tmp_path / "s.xml"
    r = run("render", tmp_path / "r.npy", "--preset", "Cool to Warm", "--size", "40x30", "--azimuth", "30",
            "--elevation", "20", "--shading", "phong", "--save-scene", xml, "-o", a)
    assert r.returncode == 0, r.stderr
    r = run("render", xml, "-o", b, cwd="/")                  # from elsewhere: the paths are absolute
    assert r.returncode == 0, r.stderr
    A, B = np.array(mi.Bitmap(str(a))), np.array(mi.Bitmap(str(b)))
    assert np.ptp(A) > 0.05 and np.max(np.abs(A - B)) <= 1e-6


def test_camera_follows_vtk():
    """Against vtkCamera itself: reset onto the box, Azimuth, Elevation (then ParaView's
    OrthogonalizeViewUp), Zoom."""
    vtk = pytest.importorskip("vtk")
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.8, 0.6])
    for az, el, zoom in ((0, 0, 1), (35, 0, 1), (0, 25, 1), (-120, 40, 2.5), (200, -70, 0.5)):
        ren = vtk.vtkRenderer()
        cam = ren.GetActiveCamera()
        ren.ResetCamera(lo[0], hi[0], lo[1], hi[1], lo[2], hi[2])
        cam.Azimuth(az)
        cam.Elevation(el)
        cam.OrthogonalizeViewUp()
        cam.Zoom(zoom)
        origin, target, up, fov = volume_scene.camera(lo, hi, az, el, zoom)
        np.testing.assert_allclose(origin, cam.GetPosition(), atol=1e-9)
        np.testing.assert_allclose(target, cam.GetFocalPoint(), atol=1e-9)
        np.testing.assert_allclose(up, cam.GetViewUp(), atol=1e-9)
        assert fov == pytest.approx(cam.GetViewAngle())


def test_camera_conventions_in_closed_form():
    """ParaView's: from +z with +y up, at radius / sin(15 deg); azimuth 90 looks from +x,
    elevation 90 from above (+y)."""
    d = math.sqrt(3) / 2 / math.sin(math.radians(15))
    origin, target, up, fov = volume_scene.camera([0, 0, 0], [1, 1, 1])
    np.testing.assert_allclose(origin, [0.5, 0.5, 0.5 + d])
    np.testing.assert_allclose(up, [0, 1, 0], atol=1e-12)
    assert fov == 30
    origin, *_ = volume_scene.camera([0, 0, 0], [1, 1, 1], azimuth=90)
    np.testing.assert_allclose(origin, [0.5 + d, 0.5, 0.5], atol=1e-12)
    origin, _, up, _ = volume_scene.camera([0, 0, 0], [1, 1, 1], elevation=90)
    np.testing.assert_allclose(origin, [0.5, 0.5 + d, 0.5], atol=1e-12)
    np.testing.assert_allclose(up, [0, 0, -1], atol=1e-12)
    *_, scale = volume_scene.camera([0, 0, 0], [1, 1, 1], zoom=2, ortho=True)
    assert scale == pytest.approx(math.sqrt(3) / 4)


@pytest.mark.parametrize("args,message", [
    (["--size", "800"], "--size: expected WxH"),
    (["--size", "0x10"], "--size: width and height must lie in"),
    (["--zoom", "0"], "--zoom: must lie in"),
    (["--azimuth", "nan"], "--azimuth: must be a finite number"),
    (["--background", "1,2"], "--background: expected 3 comma-separated"),
    (["--background=-1,0,0"], "--background: expected 3 comma-separated finite numbers, each >= 0"),
    (["--light", "10,20", "--shading", "none"], "--light: lights the volume only with --shading phong"),
    (["--range", "5", "1"], "--range: needs finite LO < HI"),
    (["--step", "0"], "--step: must be > 0"),
    (["--tf", "missing.json"], "--tf: file not found"),
    (["--dtype", "uint8"], "--dtype, --byte-order and --header-bytes: describe a raw file"),
    (["--save-scene", "s.txt"], "--save-scene: must end in .xml"),
    (["-D", "res=8"], "-D: fills a scene file's $defaults"),
    (["--zoom", "abc"], "argument --zoom: invalid float value: 'abc'"),          # argparse's, in one line
    (["--classification", "fast"], "classification: unknown mode 'fast' (one of post, pre, preint"),
])
def test_bad_flags_one_line_nothing_written(homogeneous, tmp_path, args, message):
    vol, _ = homogeneous
    out = tmp_path / "x.png"
    r = run("render", vol, "-o", out, *args, cwd=tmp_path)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith("preint: error: "), r.stderr
    assert message in lines[0]
    assert not out.exists()


def test_volume_flags_refused_with_a_scene_file(tmp_path):
    (tmp_path / "s.xml").write_text('<scene version="3.0.0"/>')
    r = run("render", tmp_path / "s.xml", "-o", tmp_path / "x.png", "--azimuth", "10")
    assert r.returncode == 2 and "--azimuth: applies to a volume file" in r.stderr


def test_missing_volume_names_its_absolute_path(tmp_path):
    r = run("render", "nothere.nrrd", "-o", tmp_path / "x.png", cwd=tmp_path)
    assert r.returncode == 2 and f"volume: file not found: {tmp_path / 'nothere.nrrd'}" in r.stderr


def test_a_raw_file_with_its_flags(tmp_path):
    v = np.full((4, 5, 6), 128, np.uint8)           # (z, y, x)
    v.tofile(tmp_path / "v.raw")
    tf = write_tf(tmp_path / "tf.json", [0, 1], [COLOR] * 2, [KAPPA] * 2)
    out = tmp_path / "x.exr"
    r = run("render", tmp_path / "v.raw", "--dimensions", 6, 5, 4, "--dtype", "uint8", "--tf", tf,
            "--size", "9x9", "--save-scene", tmp_path / "s.xml", "-o", out)
    assert r.returncode == 0, r.stderr
    assert '<string name="dimensions" value="6 5 4"/>' in (tmp_path / "s.xml").read_text()
    bg = np.array(volume_scene.BACKGROUND)          # ParaView's, the default
    expected = np.array(COLOR) * (1 - math.exp(-KAPPA)) + math.exp(-KAPPA) * bg
    np.testing.assert_allclose(np.array(mi.Bitmap(str(out)))[4, 4, :3], expected, rtol=2e-3)


def test_animate_makes_the_frames_folder(homogeneous, tmp_path):
    vol, tf = homogeneous
    r = run("animate", vol, "--tf", tf, "--size", "8x8", "--turntable", 2, "-o", tmp_path / "new" / "sub" / "f_%02d.png")
    assert r.returncode == 0, r.stderr
    assert sorted(os.listdir(tmp_path / "new" / "sub")) == ["f_00.png", "f_01.png"]
    (tmp_path / "a_file").write_text("")
    r = run("animate", vol, "--tf", tf, "--turntable", 2, "-o", tmp_path / "a_file" / "sub" / "f_%02d.png")
    assert r.returncode == 2 and f"-o: cannot make the folder {tmp_path / 'a_file' / 'sub'}" in r.stderr


def test_the_integrators_messages_are_not_prefixed_twice(tmp_path):
    (tmp_path / "s.xml").write_text('<scene version="3.0.0"><integrator type="preint"/>'
                                    '<sensor type="perspective"><film type="hdrfilm"><integer name="width" value="4"/>'
                                    '<integer name="height" value="4"/></film></sensor></scene>')
    r = run("render", tmp_path / "s.xml", "-o", tmp_path / "x.png")
    assert r.returncode == 2 and r.stderr.startswith("preint: error: the scene needs exactly one tfmedium"), r.stderr


def test_iso_values_as_one_number_from_python():
    a = mi.load_dict({"type": "preint", "iso_values": 0.5})
    b = mi.load_dict({"type": "preint", "iso_values": "0.5"})
    assert a.settings.iso == b.settings.iso and a.settings.iso.values == (0.5,)
    # several, as a Dr.Jit array (load_dict refuses a plain list before the plugin sees it)
    for values in (mi.Float([0.25, 0.5]), mi.TensorXf([0.25, 0.5])):
        c = mi.load_dict({"type": "preint", "iso_values": values})
        assert c.settings.iso.values == (0.25, 0.5)
    with pytest.raises(Exception, match="iso_values: must be strictly increasing"):
        mi.load_dict({"type": "preint", "iso_values": mi.Float([0.5, 0.25])})


def test_a_shipped_scene_without_its_volume_says_how_to_get_one(tmp_path):
    """A clone has no CT head and no generated volumes yet: the message names the resolved
    path and the way out (preint example for a generated one, -D volume=... otherwise)."""
    scenes = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scenes")
    r = run("render", os.path.join(scenes, "phantom.xml"), "-o", tmp_path / "x.png", "-D", "volume=nothere/phantom.npy")
    missing = os.path.join(scenes, "nothere", "phantom.npy")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert f"filename: file not found: {missing}" in r.stderr
    assert f"write it with: preint example phantom -o {missing}" in r.stderr
    r = run("render", os.path.join(scenes, "headsq.xml"), "-o", tmp_path / "x.png", "-D", "volume=nothere.nrrd")
    assert r.returncode == 2 and "point the scene at your volume with -D volume=/path/to/volume" in r.stderr


def test_example_volumes(tmp_path):
    """preint example writes the package's phantom: 12-bit, zero outside its outer ellipsoid,
    the skull (intensity 1) at 4095; then it renders from the command line."""
    out = tmp_path / "phantom.npy"
    r = run("example", "phantom", "-o", out)
    assert r.returncode == 0, r.stderr
    v = np.load(out)
    assert v.shape == (128, 128, 128) and v.dtype == np.uint16
    assert v[0, 0, 0] == 0 and v.max() == 4095
    r = run("render", out, "--bits", 12, "--size", "16x16", "-o", tmp_path / "p.png")
    assert r.returncode == 0, r.stderr
    r = run("example", "bunny", "-o", out)
    assert r.returncode == 2 and "example: unknown name 'bunny' (one of phantom, marschner_lobb)" in r.stderr


@pytest.mark.parametrize("pattern", ["f_%c.png", "f_%s.png", "f_%d_%d.png", "f_%x.png", "f\x01_%d.png", "f.png"])
def test_frame_patterns_take_one_integer_field(homogeneous, tmp_path, pattern):
    """Issue 28: '-o f_%c.png' was accepted (a control character in a file name)."""
    vol, tf = homogeneous
    r = run("animate", vol, "--tf", tf, "--turntable", 2, "-o", tmp_path / pattern)
    assert r.returncode == 2 and "needs one integer field such as %04d" in r.stderr, r.stderr
    assert sorted(os.listdir(tmp_path)) == ["c.npy", "tf.json"]
    r = run("animate", vol, "--tf", tf, "--size", "4x4", "--turntable", 1, "-o", tmp_path / "g_100%%_%03d.png")
    assert r.returncode == 0 and os.path.isfile(tmp_path / "g_100%_000.png"), r.stderr


def test_compare_refuses_a_reference_without_signal(tmp_path):
    """Issue 28: an all-zero reference gave relative RMSE 5.75e29 and PSNR -595 dB, exit 0."""
    zero, one = tmp_path / "zero.exr", tmp_path / "one.exr"
    mi.Bitmap(np.zeros((4, 4, 3), np.float32)).write(str(zero))
    mi.Bitmap(np.full((4, 4, 3), 0.5, np.float32)).write(str(one))
    r = run("compare", one, zero)
    assert r.returncode == 2 and "compare: the reference image" in r.stderr and "is zero everywhere" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert run("compare", zero, one).returncode == 0          # a black test image against a real one is fine


def test_compare_reads_the_size_from_the_header_first(tmp_path):
    """Issue 28: a PNG whose header claims 100000^2 pixels reached the decoder (bad_alloc)."""
    import struct
    import zlib
    small = tmp_path / "small.png"
    mi.Bitmap(np.full((4, 5, 3), 0.5, np.float32)).convert(
        mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, srgb_gamma=True).write(str(small))
    data = small.read_bytes()
    ihdr = struct.pack(">IIBBBBB", 100000, 100000, 8, 2, 0, 0, 0)
    (tmp_path / "huge.png").write_bytes(data[:8] + struct.pack(">I", 13) + b"IHDR" + ihdr
                                        + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr)) + data[33:])
    r = run("compare", small, tmp_path / "huge.png")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert f"reference image: {tmp_path / 'huge.png'} claims 100000 x 100000 pixels in its header" in r.stderr
    (tmp_path / "x.tga").write_bytes(b"\0" * 64)
    r = run("compare", tmp_path / "x.tga", small)
    assert r.returncode == 2 and "compare reads .exr, .png, .jpg, .jpeg images" in r.stderr
    assert run("compare", small, small).returncode == 0


def test_unknown_tf_keys_are_refused(homogeneous, tmp_path):
    """Issue 28: an unknown key ("opacity") was ignored."""
    vol, _ = homogeneous
    (tmp_path / "bad.json").write_text('{"points": [0, 1], "color": [[1, 1, 1], [1, 1, 1]], "extinction": [1, 1], '
                                       '"opacity": [0, 1]}')
    r = run("render", vol, "--tf", tmp_path / "bad.json", "-o", tmp_path / "x.png")
    assert r.returncode == 2 and "unknown key(s) 'opacity' (known: points, color, extinction, albedo, description)" \
        in r.stderr, r.stderr


def test_negative_light_is_refused(homogeneous):
    """Issue 28: negative emitter radiance rendered into negative pixels, from XML and after
    params.update()."""
    from helpers import ortho_z, preint_integrator, scene

    def message(render):
        with pytest.raises(Exception) as e:
            render()
        chain, x = [], e.value
        while x is not None:            # mi.render's dr.custom wraps ours: it is the cause
            chain.append(str(x))
            x = x.__cause__ or x.__context__
        return " | ".join(chain)
    vol, tf = homogeneous
    sc = scene(vol, tf, preint_integrator("preint"), sensor=ortho_z(4), bg=-0.5)
    assert "env: radiance.value must be finite and >= 0 (light is not negative), got -0.5" in message(
        lambda: mi.render(sc))
    sc = scene(vol, tf, preint_integrator("preint"), sensor=ortho_z(4), bg=0.5)
    params = mi.traverse(sc)
    assert np.all(np.array(mi.render(sc)) > 0)
    params["env.radiance.value"] = mi.Color3f(0.5, -1.0, 0.5)
    params.update()
    assert "env: radiance.value must be finite and >= 0 (light is not negative), got -1" in message(
        lambda: mi.render(sc))


def test_negative_numbers_with_an_exponent_are_numbers():
    """argparse's own pattern takes -5e-1 for a flag; the program reads it as -0.5."""
    from preint_cli.program import parser
    args = parser().parse_args(["render", "v.npy", "-o", "o.png", "--clip", "1", "0", "0", "-5e-1",
                                "--range", "-1e2", "2e2", "--azimuth", "-4.5e1", "--elevation", "-.5E+1"])
    assert args.clip == [[1.0, 0.0, 0.0, -0.5]] and args.range == [-100.0, 200.0]
    assert (args.azimuth, args.elevation) == (-45.0, -5.0)


def test_the_default_background_shows_as_paraviews(tmp_path):
    """ParaView's background (0.32, 0.34, 0.43) is a display colour: a PNG of an empty volume
    shows it as ParaView does, round(255 x) = (82, 87, 110) (it showed (153, 157, 175): the
    display values taken as linear and encoded again)."""
    v = tmp_path / "v.npy"
    np.save(v, np.zeros((4, 4, 4), np.float32))
    tf = write_tf(tmp_path / "tf.json", [0, 1], [[1, 1, 1]] * 2, [0, 0])
    r = run("render", v, "--tf", tf, "--size", "6x6", "-o", tmp_path / "bg.png")
    assert r.returncode == 0, r.stderr
    px = np.array(mi.Bitmap(str(tmp_path / "bg.png")))[0, 0, :3].astype(int)
    assert np.abs(px - [82, 87, 110]).max() <= 1, px


def test_the_headlight_turns_with_a_turntable(tmp_path):
    """preint render VOLUME's headlight is set from the view: in a turntable it turns with the
    camera, so frame k is the render from that azimuth (the back of a volume was dark: the
    light stayed where the first frame put it)."""
    v = tmp_path / "half.npy"
    np.save(v, np.concatenate([np.full((16, 16, 8), 0.3), np.full((16, 16, 8), 0.7)], axis=2).astype(np.float32))
    common = ("--shading", "phong", "--background", "0.1,0.1,0.1", "--size", "32x32")
    r = run("animate", v, *common, "--turntable", 2, "-o", tmp_path / "f_%02d.png")
    assert r.returncode == 0, r.stderr
    for k, azimuth in ((0, 0), (1, 180)):
        r = run("render", v, *common, "--azimuth", azimuth, "-o", tmp_path / f"r_{k}.png")
        assert r.returncode == 0, r.stderr
        frame, still = (np.array(mi.Bitmap(str(tmp_path / f"{n}_{k:02d}.png" if n == "f" else tmp_path / f"r_{k}.png")),
                                 dtype=np.float64) for n in ("f", "r"))
        assert np.abs(frame - still).max() <= 1.0, (k, np.abs(frame - still).max())


def test_python_gets_the_missing_volume_hint_too(tmp_path):
    """The README's first Python snippet, on a clone without the CT head or the generated
    volumes: the exception says how to get one (as the command line does)."""
    scenes = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scenes")
    from preint import PreintError  # noqa: F401
    with pytest.raises(Exception, match=r"a scene with a \$volume default takes another: mi.load_file\(scene, "
                                        r"volume='/path/to/volume'\)"):
        mi.load_file(os.path.join(scenes, "headsq.xml"), volume=str(tmp_path / "nothere.nrrd"))
    with pytest.raises(Exception, match=r"write it with: preint example phantom -o .*preint.synthetic.ensure_generated"):
        mi.load_file(os.path.join(scenes, "phantom.xml"), volume=str(tmp_path / "phantom.npy"))


def _lookat(xml_path):
    import re
    m = re.search(r'<lookat origin="([^"]+)" target="([^"]+)" up="([^"]+)"', open(xml_path).read())
    return [np.array([float(v) for v in g.split(",")]) for g in m.groups()]


def _nrrd(path, space, directions):
    v = np.arange(8 * 6 * 4, dtype=np.uint8).reshape(4, 6, 8)            # x 8, y 6, z 4 voxels
    head = f"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 8 6 4\nspace: {space}\nspace directions: {directions}\n" \
           "encoding: raw\n\n"
    path.write_bytes(head.encode() + v.tobytes())
    return path


@pytest.mark.parametrize("space,directions,view,side,up", [
    (None, None, "anterior", (0, -1, 0), (0, 0, 1)),                       # no frame: the axes are LPS
    (None, None, "superior", (0, 0, 1), (0, -1, 0)),                       # anterior up
    ("right-anterior-superior", "(1,0,0) (0,1,0) (0,0,1)", "anterior", (0, 1, 0), (0, 0, 1)),
    ("left-posterior-superior", "(0,2,0) (1.5,0,0) (0,0,3)", "anterior", (-1, 0, 0), (0, 0, 1)),
    ("LPS", "(1,0,0) (0,1,0) (0,0,1)", "left", (1, 0, 0), (0, 0, 1)),
])
def test_slicer_views_in_the_patient_frame(tmp_path, space, directions, view, side, up):
    """--view NAME: the camera on that side of the patient with that up, in the frame the
    NRRD header gives (space, space directions: axis k's patient direction); the distance
    ParaView's (the box's bounding sphere fills 30 degrees)."""
    if space is None:
        np.save(tmp_path / "v.npy", np.linspace(0, 1, 4 * 6 * 8, dtype=np.float32).reshape(4, 6, 8))
        vol = tmp_path / "v.npy"
    else:
        vol = _nrrd(tmp_path / "v.nrrd", space, directions)
    r = run("render", vol, "--view", view, "--size", "8x8", "-o", tmp_path / "o.png", "--save-scene", tmp_path / "s.xml")
    assert r.returncode == 0, r.stderr
    origin, target, up_xml = _lookat(tmp_path / "s.xml")
    offset = origin - target
    radius = np.linalg.norm(offset) * np.sin(np.radians(15))
    np.testing.assert_allclose(offset / np.linalg.norm(offset), side, atol=1e-9)
    np.testing.assert_allclose(up_xml, up, atol=1e-9)
    assert radius > 0


def test_bad_view_is_refused(tmp_path):
    np.save(tmp_path / "v.npy", np.zeros((4, 4, 4), np.float32))
    r = run("render", tmp_path / "v.npy", "--view", "front", "-o", tmp_path / "o.png")
    assert r.returncode == 2 and "--view" in r.stderr and "anterior" in r.stderr and not (tmp_path / "o.png").exists()
