"""Scene parameters: mi.traverse names, params.update() equal to a fresh load, rollback of
bad values, volumes and TFs from memory, alpha = 1 - T."""
import mitsuba as mi
import numpy as np
import pytest

from helpers import MODES, ortho_z, perspective, preint_integrator, render, scene, write_tf
from preint import synthetic

KEY = "cube.interior_medium."
TF_A = dict(points=[0, 0.3, 0.5, 0.7, 1], color=[[0, 0, 0], [1, 0.3, 0.1], [0.2, 0.6, 1], [1, 1, 0.5], [1, 1, 1]],
            extinction=[0, 0, 10, 4, 12])
TF_B = dict(points=[0, 0.2, 0.45, 1], color=[[1, 1, 1], [0.1, 0.9, 0.2], [0.8, 0.1, 0.5], [0, 0, 1]],
            extinction=[0, 6, 0, 3])


@pytest.fixture(scope="module")
def volumes():
    a = synthetic.marschner_lobb(12).astype(np.float32)
    b = np.clip(1.0 - a + 0.1 * np.sin(np.arange(a.size).reshape(a.shape)), 0, 1).astype(np.float32)
    b[:, :, :4] = 0.0                       # an empty slab: the macro grid must notice it
    return a, b


def files(tmp_path, volumes):
    np.save(tmp_path / "a.npy", volumes[0])
    np.save(tmp_path / "b.npy", volumes[1])
    return (tmp_path / "a.npy", tmp_path / "b.npy",
            write_tf(tmp_path / "tfa.json", **TF_A), write_tf(tmp_path / "tfb.json", **TF_B))


def test_traverse_publishes_the_medium(tmp_path, volumes):
    va, _, tfa, _ = files(tmp_path, volumes)
    sc = scene(va, tfa, preint_integrator("preint"), medium={"extinction_scale": 2.0})
    params = mi.traverse(sc)
    assert isinstance(params[KEY + "data"], mi.TensorXf) and params[KEY + "data"].shape == (12, 12, 12, 1)
    np.testing.assert_allclose(np.asarray(params[KEY + "data"])[..., 0], volumes[0], atol=1e-7)
    assert params[KEY + "tf_points"].shape == (5,) and params[KEY + "tf_color"].shape == (5, 3)
    np.testing.assert_allclose(np.asarray(params[KEY + "tf_extinction"]), TF_A["extinction"])  # unscaled
    assert float(params[KEY + "extinction_scale"][0]) == 2.0
    flags = {k: params.flags(k) for k in params.keys() if k.startswith(KEY)}
    non_diff = int(mi.ParamFlags.NonDifferentiable)
    assert {k[len(KEY):] for k, f in flags.items() if int(f) & non_diff} == {"tf_points", "tf_albedo",
                                                                              "gradient_opacity"}
    assert len(flags) == 7 and params[KEY + "tf_albedo"].shape == (5, 3)          # tf_albedo: zeros
    np.testing.assert_array_equal(np.asarray(params[KEY + "gradient_opacity"]), [[0, 1]])   # none: the factor 1


def test_keys_under_the_medium_id(tmp_path, volumes):
    """A medium declared at scene level with an id is published under that id."""
    va, _, tfa, _ = files(tmp_path, volumes)
    sc = mi.load_dict({"type": "scene", "integrator": preint_integrator("post"), "sensor": ortho_z(),
                       "vol": {"type": "tfmedium", "id": "vol", "filename": str(va), "transfer_function": str(tfa)},
                       "cube": {"type": "cube", "bsdf": {"type": "null"},
                                "to_world": mi.ScalarTransform4f().translate([0.5] * 3) @ mi.ScalarTransform4f().scale(0.5),
                                "interior": {"type": "ref", "id": "vol"}}})
    keys = [k for k in mi.traverse(sc).keys() if k.endswith("tf_color")]
    assert keys == ["vol.tf_color"]


CHANGES = {
    "data": lambda f: {"data": f["b_tensor"]},
    "tf": lambda f: {"tf_points": mi.TensorXf(TF_B["points"]), "tf_color": mi.TensorXf(np.array(TF_B["color"], np.float32)),
                     "tf_extinction": mi.TensorXf(TF_B["extinction"])},
    "tf_color": lambda f: {"tf_color": mi.TensorXf(np.array(TF_A["color"], np.float32)[::-1].copy())},
    "tf_extinction": lambda f: {"tf_extinction": mi.TensorXf(np.array([5, 0, 0, 2, 1], np.float32))},
    "extinction_scale": lambda f: {"extinction_scale": 3.0},
}


def fresh(f, change, integ):
    """The same content loaded from scratch: files written with the changed values."""
    vol = f["b"] if change == "data" else f["a"]
    tf, scale = dict(TF_A), 1.0
    if change == "tf":
        tf = dict(TF_B)
    elif change == "tf_color":
        tf["color"] = TF_A["color"][::-1]
    elif change == "tf_extinction":
        tf["extinction"] = [5, 0, 0, 2, 1]
    elif change == "extinction_scale":
        scale = 3.0
    path = write_tf(f["dir"] / f"fresh_{change}.json", **tf)
    return render(scene(vol, path, integ, sensor=perspective(12), medium={"extinction_scale": scale}))


@pytest.mark.parametrize("skipping", [True, False])
@pytest.mark.parametrize("mode", MODES)
def test_update_equals_a_fresh_load(tmp_path, volumes, mode, skipping):
    va, vb, tfa, _ = files(tmp_path, volumes)
    f = {"a": va, "b": vb, "dir": tmp_path, "b_tensor": mi.TensorXf(volumes[1][..., None])}
    integ = preint_integrator(mode, 1.5, empty_space_skipping=skipping, macro_cell=2)
    sc = scene(va, tfa, integ, sensor=perspective(12))
    before = render(sc)                          # builds tables and grid for the first content
    params = mi.traverse(sc)
    for change, values in CHANGES.items():
        for k, v in values(f).items():
            params[KEY + k] = v
        params.update()
        img = render(sc)
        ref = fresh(f, change, integ)
        assert np.abs(img - before).max() > 1e-3, change        # the change is visible
        np.testing.assert_allclose(img, ref, atol=1e-6, rtol=0, err_msg=change)
        sc = scene(va, tfa, integ, sensor=perspective(12))      # the next change starts afresh
        render(sc)
        params = mi.traverse(sc)


def test_stale_state_is_never_used(tmp_path, volumes):
    """Data replaced then restored: the grid and tables follow the content, not the object."""
    va, _, tfa, _ = files(tmp_path, volumes)
    sc = scene(va, tfa, preint_integrator("preint", macro_cell=2), sensor=perspective(12))
    first = render(sc)
    params = mi.traverse(sc)
    params[KEY + "data"] = mi.TensorXf(volumes[1][..., None])
    params.update()
    second = render(sc)
    params[KEY + "data"] = mi.TensorXf(volumes[0][..., None])
    params.update()
    np.testing.assert_array_equal(render(sc), first)
    assert np.abs(second - first).max() > 1e-2


BAD = [
    ("tf_points", mi.TensorXf([0, 0.5, 0.3, 0.7, 1]), r"tf_points: must be strictly increasing"),
    ("tf_points", mi.TensorXf([0, 0.3, 0.5, 1]), r"tf_extinction: has 5 entries, but tf_points has 4 entries"),
    ("tf_extinction", mi.TensorXf([0, -1, 10, 4, 12]), r"tf_extinction: must be >= 0"),
    ("tf_extinction", mi.TensorXf([0, np.nan, 10, 4, 12]), r"tf_extinction: contains NaN"),
    ("tf_color", mi.TensorXf(np.full((5, 3), 1.5, np.float32)), r"tf_color: must lie in \[0, 1\]"),
    ("tf_color", mi.TensorXf(np.full((5, 2), 0.5, np.float32)), r"tf_color: must hold one \[r, g, b\] per point"),
    ("data", mi.TensorXf(np.full((12, 12, 12, 1), 1.5, np.float32)), r"data: the normalised scalar must lie in \[0, 1\]"),
    ("data", mi.TensorXf(np.full((12, 12, 12, 2), 0.5, np.float32)), r"data: expected a tensor of shape \(nz, ny, nx, 1\)"),
    ("data", mi.TensorXf(np.full((12, 12, 12, 1), np.inf, np.float32)), r"data: 1728 NaN or infinite"),
    ("extinction_scale", -2.0, r"extinction_scale: must lie in \[0, inf\)"),
    ("extinction_scale", float("inf"), r"extinction_scale: must be a finite number"),
    ("extinction_scale", 1e12, r"extinction_scale: the largest extinction .* optical depth"),
]


@pytest.mark.parametrize("key,value,match", BAD, ids=[f"{k}-{i}" for i, (k, _, _) in enumerate(BAD)])
def test_bad_values_raise_and_leave_the_scene(tmp_path, volumes, key, value, match):
    va, _, tfa, _ = files(tmp_path, volumes)
    sc = scene(va, tfa, preint_integrator("preint"), sensor=perspective(10))
    before = render(sc)
    params = mi.traverse(sc)
    params[KEY + key] = value
    with pytest.raises(Exception, match=match) as info:
        params.update()
    assert "\n" not in str(info.value)
    np.testing.assert_array_equal(render(sc), before)
    # the scene still updates normally afterwards
    params = mi.traverse(sc)
    params[KEY + "extinction_scale"] = 2.0
    params.update()
    assert np.abs(render(sc) - before).max() > 1e-3


def test_volume_and_tf_from_memory(tmp_path, volumes):
    """The in-memory form equals the files, with range, spacing and to_world applied alike."""
    raw = volumes[0] * 4000.0 - 1000.0                       # "Hounsfield" floats
    np.save(tmp_path / "hu.npy", raw)
    tfa = write_tf(tmp_path / "tfa.json", **TF_A)
    common = {"range": "-1000 3000", "spacing": "1 1 2", "honor_spacing": True}
    box = (0.5, 0.5, 1.0)
    ref = render(scene(tmp_path / "hu.npy", tfa, preint_integrator("preint"), sensor=perspective(12),
                       medium=common, box=box))
    med = {"type": "tfmedium", "data": mi.TensorXf(raw[..., None]),
           "tf_points": mi.TensorXf(TF_A["points"]), "tf_color": mi.TensorXf(np.array(TF_A["color"], np.float32)),
           "tf_extinction": mi.TensorXf(TF_A["extinction"]), **common}
    T = mi.ScalarTransform4f
    unit = T().translate([0.5] * 3) @ T().scale(0.5)
    sc = mi.load_dict({"type": "scene", "integrator": preint_integrator("preint"), "sensor": perspective(12),
                       "env": {"type": "constant", "radiance": {"type": "rgb", "value": [0.5] * 3}},
                       "cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": med,
                                "to_world": unit @ unit.inverse() @ T().scale(list(box)) @ unit}})
    np.testing.assert_allclose(render(sc), ref, atol=1e-6)


@pytest.mark.parametrize("extra,match", [
    ({"filename": "x.npy"}, r"filename: give either 'filename' or data, not both"),
    ({"transfer_function": "tf.json"}, r"transfer_function: give either 'transfer_function' or tf_points"),
    ({"tf_color": None}, r"tf_color: required with"),
    ({"tf_color": "0.5"}, r"tf_color: expected a tensor"),
    ({"bits": 12}, r"bits: applies to integer voxels"),
    ({"tf_preset": "CT-Bone"}, r"tf_preset: applies to a ParaView preset file"),
])
def test_memory_forms_are_checked(tmp_path, extra, match):
    np.save(tmp_path / "x.npy", np.zeros((2, 2, 2), np.float32))
    write_tf(tmp_path / "tf.json", [0, 1], [[1, 1, 1]] * 2, [1, 1])
    med = {"type": "tfmedium", "data": mi.TensorXf(np.zeros((2, 2, 2, 1), np.float32)),
           "tf_points": mi.TensorXf([0, 1]), "tf_color": mi.TensorXf(np.ones((2, 3), np.float32)),
           "tf_extinction": mi.TensorXf([1, 1])}
    for k, v in extra.items():
        if v is None:
            del med[k]
        else:
            med[k] = str(tmp_path / v) if k in ("filename", "transfer_function") else v
    with pytest.raises(Exception, match=match):
        mi.load_dict(med)


def test_alpha_is_one_minus_transmittance(tmp_path):
    """Homogeneous slab: alpha = 1 - exp(-kappa L) inside the box, 0 outside it."""
    np.save(tmp_path / "c.npy", np.full((4, 4, 4), 0.5, np.float32))
    kappa = 1.3
    tf = write_tf(tmp_path / "tf.json", [0, 1], [[0.8, 0.4, 0.2]] * 2, [kappa, kappa])
    sensor = ortho_z(res=8, half=0.8)
    sensor["film"]["pixel_format"] = "rgba"
    for mode in MODES:
        img = render(scene(tmp_path / "c.npy", tf, preint_integrator(mode, 1.0), sensor=sensor, bg=0.0))
        assert img.shape[-1] == 4
        inside, outside = img[3:5, 3:5, 3], img[0, 0, 3]
        np.testing.assert_allclose(inside, 1 - np.exp(-kappa), rtol=1e-4, err_msg=mode)
        assert outside == 0.0
        # colour over black is C = c alpha: premultiplied, so it composites with alpha
        if mode == "preint_nosa":      # its colour is first order in kappa d (design page)
            continue
        np.testing.assert_allclose(img[3:5, 3:5, 0], 0.8 * (1 - np.exp(-kappa)), rtol=5e-3, err_msg=mode)


@pytest.mark.parametrize("film", [dict(width=9, height=7), dict(width=9, height=7, pixel_format="rgba"),
                                  dict(width=12, height=10, crop_offset_x=3, crop_offset_y=2, crop_width=5,
                                       crop_height=6)])
def test_one_sample_a_pixel_image_is_mitsubas_splat(tmp_path, monkeypatch, film, variant):
    """One sample a pixel through a box filter: the integrator writes the image block as it
    is, and the image is the one Mitsuba's splat (a scatter-add) makes, bit for bit -- in a
    crop window, with alpha, with jittered samples, in RGB and mono."""
    from preint.integrator import PreintIntegrator
    np.save(tmp_path / "v.npy", np.random.default_rng(3).random((6, 7, 8)).astype(np.float32))
    tf = write_tf(tmp_path / "tf.json", [0, 0.5, 1], [[1, 0.2, 0.1], [0.1, 1, 0.3], [0.2, 0.3, 1]], [0, 4, 9])
    sensor = ortho_z(half=0.6)
    sensor["film"].update(film)
    sensor["sampler"]["jitter"] = True
    sc = scene(tmp_path / "v.npy", tf, preint_integrator("preint", 1.0), sensor=sensor, bg=0.2)
    assert PreintIntegrator.one_pixel_a_sample(sc.sensors()[0].film())
    direct = np.array(mi.render(sc, seed=5))
    monkeypatch.setattr(PreintIntegrator, "one_pixel_a_sample", staticmethod(lambda f: False))
    splat = np.array(mi.render(sc, seed=5))
    assert direct.shape == splat.shape and np.ptp(splat) > 0.1
    assert np.array_equal(direct, splat)


def test_other_filters_splat():
    """A filter wider than a pixel spreads a sample over its neighbours: splatted."""
    from preint.integrator import PreintIntegrator
    for rfilter in ("gaussian", "tent"):
        film = mi.load_dict({"type": "hdrfilm", "width": 4, "height": 4, "rfilter": {"type": rfilter}})
        assert not PreintIntegrator.one_pixel_a_sample(film)
