"""ParaView presets as ParaView shows them: colour spaces against closed forms and published
values, log scale, sRGB display colours, colour-only presets."""
import json
import os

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
    tf = TransferFunction.from_preset(preset, (0.001, 0.1), 1.0, "p", raw_of_s=raw, color_space="linear")
    for v, grey in ((1.0, 0.0), (10.0, 0.5), (100.0, 1.0), (31.6227766, 0.75)):
        _, c = tf(np.array([v / 1000.0]))
        np.testing.assert_allclose(c[0], grey, atol=2e-3)
    with pytest.raises(Exception, match=r"'UseLogScale' needs data values above 0.*\[0, 100\]"):
        TransferFunction.from_preset(preset, (0.0, 0.1), 1.0, "p", raw_of_s=raw)


def test_colour_only_preset_gets_paraviews_ramp(tmp_path):
    """No Points: opacity ramps from 0 to 1 over the range (ParaView's default)."""
    preset = {"Name": "c", "RGBPoints": [0, 1, 1, 1, 1, 1, 1, 1]}
    tf = TransferFunction.from_preset(preset, (0.0, 1.0), 0.5, "p", color_space="linear")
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
        TransferFunction.from_preset(preset, (0.0, 1.0), 1.0, "p")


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
    tf = TransferFunction.from_preset(preset, (0.2, 0.8), 1.0, "p", color_space="linear")
    s = rng.random(5000)
    x = np.clip((s - 0.2) / 0.6, 0, 1)
    exact = paraview.interpolate_colors(x, nodes[:, 0], nodes[:, 1:], space)
    far = np.min(np.abs(x[:, None] - nodes[None, :, 0]), axis=1) > 3e-5     # off Step's jump widths
    np.testing.assert_allclose(tf(s)[1][far], exact[far], atol=1e-3)


def test_library_presets_by_name(tmp_path):
    """tf_preset without a file finds the package's library: every ParaView colour map and
    every 3D Slicer volume preset, by name (exact, then case-insensitively); an unknown name
    names the closest; `preint presets` lists them with their kind and source.  The
    library's Jet is ParaView's published nodes (RGB), interpolated linearly."""
    import subprocess
    import sys
    lib = paraview.library()
    kinds = [p["Kind"] for p in lib.values()]
    assert kinds.count("colour map") == 198 and kinds.count("volume preset") == 31
    assert {"Black-Body Radiation", "Rainbow Uniform", "Turbo", "Inferno", "Viridis", "Cool to Warm", "Jet",
            "CT-AAA", "CT-Bone", "CT-Cardiac", "CT-Chest-Contrast-Enhanced", "CT-Muscle", "CT-Pulmonary-Arteries",
            "MR-Default", "MR-MIP"} <= set(lib)
    assert all(p["Source"] and p["License"] for p in lib.values())
    np.save(tmp_path / "v.npy", np.linspace(0, 1, 64, dtype=np.float32).reshape(4, 4, 4))
    from helpers import medium_of
    sc = mi_scene(tmp_path, {"tf_preset": "jet", "tf_color_space": "linear"})
    tf = medium_of(sc).tf
    # ParaView's Jet (ColorMaps.json): these seven nodes over [-1, 1], mapped onto the data's range
    nodes = np.array([[-1, 0, 0, 0.5625], [-0.777778, 0, 0, 1], [-0.269841, 0, 1, 1], [-0.015873, 0.5, 1, 0.5],
                      [0.238095, 1, 1, 0], [0.746032, 1, 0, 0], [1, 0.5, 0, 0]])
    x = np.linspace(0, 1, 101)
    expect = np.stack([np.interp(2 * x - 1, nodes[:, 0], nodes[:, c]) for c in (1, 2, 3)], axis=-1)
    np.testing.assert_allclose(tf(x)[1], expect, atol=1e-4)
    with pytest.raises(Exception, match=r"tf_preset: no preset named 'CT-Bon' among the library's 229; closest: "
                                        r"'CT-Bone', 'CT-Bones'"):
        mi_scene(tmp_path, {"tf_preset": "CT-Bon"})
    r = subprocess.run([sys.executable, "-m", "preint_cli", "presets"], capture_output=True, text=True)
    assert r.returncode == 0 and "229 presets: 198 colour maps" in r.stdout
    row = [line for line in r.stdout.splitlines() if line.startswith("CT-AAA ")][0]
    assert "volume preset" in row and "3D Slicer presets.xml" in row


def test_shipped_presets_regenerate_bit_for_bit(tmp_path):
    """The package's preset data come out of scripts/make_presets.py from the published files."""
    import filecmp
    import subprocess
    import sys
    from conftest import ROOT, shared_file
    shared = os.path.dirname(shared_file("presets/paraview_ColorMaps.json"))
    r = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "make_presets.py"), "--shared", shared,
                        "--out", str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    for name in ("paraview.json", "slicer.json", "LICENSE.paraview.txt", "LICENSE.slicer.txt"):
        assert filecmp.cmp(tmp_path / name, os.path.join(paraview.LIBRARY, name), shallow=False), name


def test_slicer_presets_keep_their_absolute_values(tmp_path):
    """CT-AAA on HU data: at 166.222 HU the image has the preset's colour there (its display
    colour 0.882353 0.603922 0.290196 made linear) to 3 % in chromaticity; the opacity at
    214.389 HU (0.696078 per unit distance) is the extinction -ln(1 - o) / unit; the same
    preset over a data range twice as wide is not stretched (no rescale to the data)."""
    from helpers import UNIT_CUBE, medium_of, ortho_z
    import mitsuba as mi
    for value, rescale in ((166.222, "1 0"), (166.222 + 1024, "1 -1024")):
        v = np.full((8, 8, 8), value, np.float32)
        v[0, 0, 0], v[-1, -1, -1] = -3024, 3071 + 1024          # the data's range
        np.save(tmp_path / "hu.npy", v)
        med = {"type": "tfmedium", "filename": str(tmp_path / "hu.npy"), "tf_preset": "CT-AAA", "range": "-3024 4095",
               "rescale": rescale, "opacity_unit_distance": 1.0}
        sc = mi.load_dict({"type": "scene", "integrator": {"type": "preint"}, "sensor": ortho_z(res=4, half=0.2),
                           "cube": {"type": "cube", "to_world": UNIT_CUBE, "bsdf": {"type": "null"}, "interior": med}})
        img = np.array(mi.render(sc), dtype=np.float64)[1:3, 1:3].reshape(-1, 3)
        expect = paraview.srgb_to_linear(np.array([0.882353, 0.603922, 0.290196]))
        chroma = lambda c: c / np.sum(c, axis=-1, keepdims=True)
        np.testing.assert_allclose(chroma(img), np.broadcast_to(chroma(expect), img.shape), rtol=0.03)
        tf = medium_of(sc).tf
        s_of = lambda hu: (hu - float(rescale.split()[1]) + 3024) / (4095 + 3024)
        assert tf(s_of(214.389))[0] == pytest.approx(-np.log(1 - 0.696078), rel=1e-4)


def test_a_presets_shading_is_used_only_when_shading_is_on(tmp_path):
    """CT-Bone's coefficients (ambient 0.1, diffuse 0.9, specular 0.2, power 10) stand in for
    the integrator's when it shades and is given none; given ones win; unlit stays unlit."""
    import mitsuba as mi
    from helpers import UNIT_CUBE, perspective, sun
    rng = np.random.default_rng(2)
    np.save(tmp_path / "ct.npy", (rng.random((12, 12, 12)) * 1500).astype(np.float32))

    def image(**integrator):
        med = {"type": "tfmedium", "filename": str(tmp_path / "ct.npy"), "tf_preset": "CT-Bone", "range": "0 1500",
               "rescale": "1500 0"}
        sc = mi.load_dict({"type": "scene", "integrator": dict(type="preint", segments="cells", **integrator),
                           "sensor": perspective(res=12), **sun([0, -1, -1], 2.0),
                           "cube": {"type": "cube", "to_world": UNIT_CUBE, "bsdf": {"type": "null"}, "interior": med}})
        return np.array(mi.render(sc), dtype=np.float64)
    preset = image(shading="phong")
    np.testing.assert_array_equal(preset, image(shading="phong", ambient=0.1, diffuse=0.9, specular=0.2,
                                                specular_power=10.0))
    assert np.abs(preset - image(shading="phong", diffuse=0.7)).max() > 1e-3
    unlit = image()
    assert np.abs(unlit - preset).max() > 1e-3


def mi_scene(tmp_path, medium):
    import mitsuba as mi
    from helpers import UNIT_CUBE, ortho_z
    med = {"type": "tfmedium", "filename": str(tmp_path / "v.npy"), **medium}
    return mi.load_dict({"type": "scene", "integrator": preint_integrator("post"), "sensor": ortho_z(),
                         "cube": {"type": "cube", "to_world": UNIT_CUBE, "bsdf": {"type": "null"}, "interior": med}})
