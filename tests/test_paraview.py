"""ParaView presets as ParaView shows them: colour spaces against closed forms and published
values, log scale, sRGB display colours, colour-only presets."""
import json

import numpy as np
import pytest

from helpers import ortho_z, preint_integrator, render, scene
from preint import paraview
from preint.tf import TransferFunction


def colors(space, rgb_points, x):
    rgb = np.asarray(rgb_points, dtype=np.float64).reshape(-1, 4)
    return paraview.interpolate_colors(np.asarray(x, dtype=np.float64), rgb[:, 0], rgb[:, 1:], space)


def srgb_of_L(L):
    """sRGB grey of CIE lightness L (closed form: Y = ((L + 16) / 116)^3)."""
    Y = ((L + 16) / 116) ** 3
    return 1.055 * Y ** (1 / 2.4) - 0.055


def test_diverging_passes_through_moreland_white():
    """Moreland's cool-warm endpoints meet at the unsaturated white of M = 88 (L* = 88):
    0.8654, the middle point ParaView's own Cool to Warm preset lists."""
    cool, warm = [0.2298, 0.2987, 0.7537], [0.7057, 0.0156, 0.1502]
    mid = colors("Diverging", [0, *cool, 1, *warm], [0.5])[0]
    np.testing.assert_allclose(mid, [srgb_of_L(88.0)] * 3, atol=1e-3)
    assert srgb_of_L(88.0) == pytest.approx(0.8654, abs=2e-4)
    ends = colors("Diverging", [0, *cool, 1, *warm], [0.0, 1.0])
    np.testing.assert_allclose(ends, [cool, warm], atol=1e-6)
    # cool half stays blue-ish, warm half red-ish, and lightness rises to the middle
    q = colors("Diverging", [0, *cool, 1, *warm], [0.25, 0.75])
    assert q[0, 2] > q[0, 0] and q[1, 0] > q[1, 2]
    L = paraview.rgb_to_lab(colors("Diverging", [0, *cool, 1, *warm], np.linspace(0, 0.5, 9)))[:, 0]
    assert np.all(np.diff(L) > 0)


def test_lab_conversion_against_published_values():
    lab = paraview.rgb_to_lab(np.array([[1.0, 0, 0], [0, 0, 1.0], [1.0, 1.0, 1.0]]))
    np.testing.assert_allclose(lab[0], [53.24, 80.09, 67.20], atol=0.1)
    np.testing.assert_allclose(lab[1], [32.30, 79.19, -107.86], atol=0.1)
    np.testing.assert_allclose(lab[2], [100.0, 0.0, 0.0], atol=0.05)
    rgb = np.random.default_rng(1).random((50, 3))
    np.testing.assert_allclose(paraview.lab_to_rgb(paraview.rgb_to_lab(rgb)), rgb, atol=1e-3)
    # interpolation in Lab: the midpoint of black and white is L* = 50
    np.testing.assert_allclose(colors("Lab", [0, 0, 0, 0, 1, 1, 1, 1], [0.5])[0], [srgb_of_L(50.0)] * 3, atol=1e-3)


def test_hsv_goes_the_short_way_round():
    # red -> blue: hue 0 -> 2/3 wraps through magenta; red -> green through yellow
    np.testing.assert_allclose(colors("HSV", [0, 1, 0, 0, 1, 0, 0, 1], [0.5])[0], [1, 0, 1], atol=1e-6)
    np.testing.assert_allclose(colors("HSV", [0, 1, 0, 0, 1, 0, 1, 0], [0.5])[0], [1, 1, 0], atol=1e-6)
    np.testing.assert_allclose(colors("RGB", [0, 1, 0, 0, 1, 0, 0, 1], [0.5])[0], [0.5, 0, 0.5], atol=1e-9)


def test_step_takes_each_nodes_colour_back_to_the_previous_node():
    """VTK's Step: x in (x_i, x_i+1] has node i+1's colour; a node has its own."""
    pts = [0, 1, 0, 0, 0.5, 0, 1, 0, 1, 0, 0, 1]
    c = colors("Step", pts, [0.0, 0.01, 0.49, 0.5, 0.51, 1.0])
    np.testing.assert_allclose(c, [[1, 0, 0], [0, 1, 0], [0, 1, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1]])


def preset_medium(tmp_path, preset, data=None, **medium):
    path = tmp_path / "preset.json"
    path.write_text(json.dumps([preset]))
    v = data if data is not None else np.linspace(0, 1, 64, dtype=np.float32).reshape(4, 4, 4)
    np.save(tmp_path / "v.npy", v)
    return path, tmp_path / "v.npy", medium


def test_srgb_display_colours_render_as_paraview_shows_them(tmp_path):
    """A homogeneous, nearly opaque slab of a preset's grey 0.5 renders linear 0.214, so its
    sRGB PNG shows 0.5 (ParaView's colour); tf_color_space linear keeps the old reading."""
    preset = {"Name": "g", "RGBPoints": [0, 0.5, 0.5, 0.5, 1, 0.5, 0.5, 0.5], "Points": [0, 0.99, 0.5, 0, 1, 0.99, 0.5, 0]}
    np.save(tmp_path / "c.npy", np.full((4, 4, 4), 0.5, np.float32))
    (tmp_path / "p.json").write_text(json.dumps([preset]))
    for space, expected in (("srgb", paraview.srgb_to_linear(0.5)), ("linear", 0.5)):
        med = {"tf_range": "0 1", "opacity_unit_distance": 0.01}
        if space == "linear":
            med["tf_color_space"] = "linear"
        img = render(scene(tmp_path / "c.npy", tmp_path / "p.json", preint_integrator("preint"), sensor=ortho_z(4),
                           bg=0.0, medium=med))
        np.testing.assert_allclose(img[2, 2], expected, rtol=1e-3)
    assert float(paraview.linear_to_srgb(paraview.srgb_to_linear(0.5))) == pytest.approx(0.5)


def test_log_scale_interpolates_log_data_values(tmp_path):
    """Black at 1, white at 100 (display values), log scale: data value 10 is grey 0.5."""
    preset = {"Name": "log", "UseLogScale": True, "RGBPoints": [0, 0, 0, 0, 1, 1, 1, 1]}
    raw = lambda s: s * 1000.0                                  # data v = 1000 s
    tf = paraview.preset_to_tf(preset, (0.001, 0.1), 1.0, "p", raw_of_s=raw, color_space="linear")
    for v, grey in ((1.0, 0.0), (10.0, 0.5), (100.0, 1.0), (31.6227766, 0.75)):
        _, c = tf(np.array([v / 1000.0]))
        np.testing.assert_allclose(c[0], grey, atol=2e-3)
    with pytest.raises(Exception, match=r"'UseLogScale' needs data values above 0.*\[0, 100\]"):
        paraview.preset_to_tf(preset, (0.0, 0.1), 1.0, "p", raw_of_s=raw)


def test_colour_only_preset_gets_paraviews_ramp(tmp_path):
    """No Points: opacity ramps from 0 to 1 over the range (ParaView's default)."""
    preset = {"Name": "c", "RGBPoints": [0, 1, 1, 1, 1, 1, 1, 1]}
    tf = paraview.preset_to_tf(preset, (0.0, 1.0), 0.5, "p", color_space="linear")
    kappa, _ = tf(np.array([0.0, 0.5, 0.25]))
    np.testing.assert_allclose(kappa, [0.0, np.log(2) / 0.5, -np.log(0.75) / 0.5], rtol=1e-4)


@pytest.mark.parametrize("preset,match", [
    ({"Name": "x", "ColorSpace": "Hex", "RGBPoints": [0, 1, 1, 1, 1, 0, 0, 0]}, r"unknown 'ColorSpace' \"Hex\""),
    ({"Name": "x", "ColorSpace": 3, "RGBPoints": [0, 1, 1, 1, 1, 0, 0, 0]}, r"unknown 'ColorSpace' 3"),
    ({"Name": "x", "UseLogScale": "yes", "RGBPoints": [0, 1, 1, 1, 1, 0, 0, 0]}, r"'UseLogScale' must be true or false"),
    ({"Name": "x", "Points": [0, 0, 0.5, 0, 1, 1, 0.5, 0]}, r"needs 'RGBPoints' \(it has only 'Points'\)"),
    ({"Name": "x"}, r"needs 'RGBPoints' \(it has neither colours nor opacities\)"),
])
def test_bad_presets_name_the_key(preset, match):
    with pytest.raises(Exception, match=match):
        paraview.preset_to_tf(preset, (0.0, 1.0), 1.0, "p")


def test_tf_color_space_property(tmp_path):
    np.save(tmp_path / "v.npy", np.full((2, 2, 2), 0.5, np.float32))
    TransferFunction([0, 1], [[0.5] * 3] * 2, [1, 1]).save(tmp_path / "tf.json")
    with pytest.raises(Exception, match=r"tf_color_space: expected 'srgb' or 'linear', got 'hsv'"):
        scene(tmp_path / "v.npy", tmp_path / "tf.json", preint_integrator("post"), medium={"tf_color_space": "hsv"})
    # the project's JSON is linear by default; srgb converts it like a preset
    sc = scene(tmp_path / "v.npy", tmp_path / "tf.json", preint_integrator("post"), medium={"tf_color_space": "srgb"})
    from helpers import medium_of
    np.testing.assert_allclose(medium_of(sc).tf.color[0], paraview.srgb_to_linear(0.5), rtol=1e-6)


@pytest.mark.parametrize("space", ["RGB", "HSV", "Lab", "Diverging", "Step"])
def test_sampled_tf_follows_the_colour_space(space):
    """The piecewise-linear TF the renderer reads agrees with the preset's own curve to 1e-3
    at any s (the preset's x range on the data range [0.2, 0.8]), Step's jumps included."""
    rng = np.random.default_rng(4)
    xs = np.sort(np.concatenate([[0, 1], rng.random(4)]))
    nodes = np.array([(x, *rng.random(3)) for x in xs])
    preset = {"Name": "r", "ColorSpace": space, "RGBPoints": nodes.ravel().tolist()}
    tf = paraview.preset_to_tf(preset, (0.2, 0.8), 1.0, "p", color_space="linear")
    s = rng.random(5000)
    x = np.clip((s - 0.2) / 0.6, 0, 1)
    exact = paraview.interpolate_colors(x, nodes[:, 0], nodes[:, 1:], space)
    far = np.min(np.abs(x[:, None] - nodes[None, :, 0]), axis=1) > 3e-5     # off Step's jump widths
    np.testing.assert_allclose(tf(s)[1][far], exact[far], atol=1e-3)


def test_library_presets_by_name(tmp_path):
    """tf_preset without a file finds the package's library; an unknown name lists them;
    `preint presets` shows them.  The library's Jet is MATLAB's formula at any x."""
    import subprocess
    import sys
    lib = paraview.library()
    assert {"Cool to Warm", "Viridis", "Plasma", "Inferno", "Magma", "Grayscale", "Jet", "X Ray"} <= set(lib)
    np.save(tmp_path / "v.npy", np.linspace(0, 1, 64, dtype=np.float32).reshape(4, 4, 4))
    from helpers import medium_of
    sc = mi_scene(tmp_path, {"tf_preset": "Jet", "tf_color_space": "linear"})
    tf = medium_of(sc).tf
    x = np.linspace(0, 1, 101)
    jet = np.clip(1.5 - np.abs(4 * x[:, None] - np.array([3, 2, 1])), 0, 1)
    np.testing.assert_allclose(tf(x)[1], jet, atol=1e-4)
    with pytest.raises(Exception, match=r"tf_preset: no preset named 'Nope' in the library \(have 'Cool to Warm'"):
        mi_scene(tmp_path, {"tf_preset": "Nope"})
    r = subprocess.run([sys.executable, "-m", "preint_cli", "presets"], capture_output=True, text=True)
    assert r.returncode == 0 and "Viridis" in r.stdout and "Diverging" in r.stdout


def mi_scene(tmp_path, medium):
    import mitsuba as mi
    from helpers import UNIT_CUBE, ortho_z
    med = {"type": "tfmedium", "filename": str(tmp_path / "v.npy"), **medium}
    return mi.load_dict({"type": "scene", "integrator": preint_integrator("post"), "sensor": ortho_z(),
                         "cube": {"type": "cube", "to_world": UNIT_CUBE, "bsdf": {"type": "null"}, "interior": med}})
