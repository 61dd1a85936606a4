"""Gradients of the image (issue 13): reverse and forward mode through mi.render against
central finite differences of the primal render, every mode and differentiable parameter,
with empty-space skipping and early ray termination on; the skipping rule; bad input."""
import os

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import MODES, UNIT_CUBE, perspective
from preint import PreintError

KEY = "cube.interior_medium."
RES = 12
PTS = np.array([0.0, 0.3, 0.5, 0.7, 1.0])
#: zero extinction below 0.3 and at 0.5: cells there are empty, yet their derivative is not
EXT = np.array([0.0, 0.0, 6.0, 0.0, 30.0])


def make_scene(mode, seed=1, table_size=32, film=None, **kw):
    rng = np.random.default_rng(seed)
    sensor = perspective(res=RES)
    sensor["film"].update(film or {})
    vol = (0.05 + 0.9 * rng.random((10, 11, 12))).astype(np.float32)
    vol[:, :, :8] *= 0.2                        # a block of low values: empty macro cells
    col = rng.uniform(0.1, 0.9, (len(PTS), 3))
    integrator = dict(dict(type="preint", classification=mode, step_size=1.0, empty_space_skipping=True), **kw)
    if table_size is not None:          # None: the exact TF (no table)
        integrator["table_size"] = table_size
    return mi.load_dict({
        "type": "scene", "integrator": integrator, "sensor": sensor,
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [0.5] * 3}},
        "cube": {"type": "cube", "to_world": UNIT_CUBE, "bsdf": {"type": "null"},
                 "interior": {"type": "tfmedium", "data": mi.TensorXf(vol),
                              "tf_points": mi.TensorXf(PTS.astype(np.float32)),
                              "tf_color": mi.TensorXf(col.astype(np.float32)),
                              "tf_extinction": mi.TensorXf(EXT.astype(np.float32))}}})


def weights():
    ch = 3 if mi.is_rgb else 1
    return np.random.default_rng(7).uniform(0.5, 1.5, (RES, RES, ch)).astype(np.float32)


def loss(img, w):
    return dr.sum(img * mi.TensorXf(w), axis=None)


def value(sc, w):
    with dr.suspend_grad():
        return float(np.sum(np.array(mi.render(sc, spp=1, seed=0), dtype=np.float64) * w))


def reverse(sc, params, name, w):
    dr.enable_grad(params[KEY + name])
    params.update()
    dr.backward(loss(mi.render(sc, params, spp=1, seed=0), w))
    g = np.array(dr.grad(params[KEY + name]), dtype=np.float64).ravel()
    dr.disable_grad(params[KEY + name])
    params.update()
    return g


def forward(sc, params, name, v, w):
    x = params[KEY + name]
    dr.enable_grad(x)
    params.update()
    dr.set_grad(x, mi.TensorXf(v.astype(np.float32).reshape(x.shape)))
    img = mi.render(sc, params, spp=1, seed=0)
    t = float(np.sum(np.array(dr.forward_to(img), dtype=np.float64) * w))
    dr.disable_grad(x)
    params.update()
    return t


def at(sc, params, name, x0, w):
    def f(x):
        params[KEY + name] = mi.TensorXf(x.astype(np.float32).reshape(x0.shape))
        params.update()
        return value(sc, w)
    return f


def fd(f, x0, v, eps):
    """Central difference along v; one-sided (second order) where x - eps v would leave
    the parameter's domain (an extinction of 0)."""
    if np.all(x0 - eps * v >= 0):
        return (f(x0 + eps * v) - f(x0 - eps * v)) / (2 * eps)
    return (-3 * f(x0) + 4 * f(x0 + eps * v) - f(x0 + 2 * eps * v)) / (2 * eps)


def check_components(sc, name, eps, tol=0.02):
    """Reverse mode against finite differences, component by component."""
    params = mi.traverse(sc)
    w = weights()
    x0 = np.array(params[KEY + name], dtype=np.float64).ravel()
    g = reverse(sc, params, name, w)
    f = at(sc, params, name, np.array(params[KEY + name]), w)
    ref = np.array([fd(f, x0, np.eye(x0.size)[k], eps) for k in range(x0.size)])
    f(x0)
    big = np.abs(ref) > 1e-2 * np.abs(ref).max()
    err = np.abs(g - ref)[big] / np.abs(ref)[big]
    assert err.max() <= tol, (name, g, ref)
    return params, w, x0, g


def test_tf_gradients_of_a_16_bit_volume_match_finite_differences(tmp_path):
    """pre classifies the voxels in its derivative pass: of a 16-bit volume (its texels are
    bytes, the medium publishes no ``data``) as of a float one (an AttributeError before)."""
    vol = (1000 + 60000 * np.random.default_rng(2).random((10, 11, 12))).astype(np.uint16)
    np.save(tmp_path / "v16.npy", vol)
    sc = make_scene("pre", table_size=None)
    d = mi.traverse(sc)
    col = np.array(d[KEY + "tf_color"]).reshape(-1, 3)
    sc = mi.load_dict({
        "type": "scene", "integrator": {"type": "preint", "classification": "pre"}, "sensor": perspective(res=RES),
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [0.5] * 3}},
        "cube": {"type": "cube", "to_world": UNIT_CUBE, "bsdf": {"type": "null"},
                 "interior": {"type": "tfmedium", "filename": str(tmp_path / "v16.npy"),
                              "tf_points": mi.TensorXf(PTS.astype(np.float32)),
                              "tf_color": mi.TensorXf(col.astype(np.float32)),
                              "tf_extinction": mi.TensorXf(EXT.astype(np.float32))}}})
    assert "data" not in [k.split(".")[-1] for k in mi.traverse(sc).keys()]
    params, w, x0, g = check_components(sc, "tf_extinction", 1e-2)
    v = np.random.default_rng(3).standard_normal(x0.size)
    t = forward(sc, params, "tf_extinction", v, w)           # forward mode agrees with reverse
    assert abs(t - g @ v) <= 1e-4 * max(abs(g @ v), np.abs(g).sum() * 1e-2), (t, g @ v)


@pytest.mark.parametrize("mode", MODES)
def test_tf_gradients_match_finite_differences(mode):
    """tf_extinction (zero control values included), tf_color and extinction_scale, with
    skipping and early termination on; forward mode agrees with reverse to 1e-4."""
    sc = make_scene(mode)
    for name, eps in (("tf_extinction", 1e-2), ("tf_color", 1e-3), ("extinction_scale", 1e-3)):
        params, w, x0, g = check_components(sc, name, eps)
        v = np.random.default_rng(3).standard_normal(x0.size)
        t = forward(sc, params, name, v, w)
        assert abs(t - g @ v) <= 1e-4 * max(abs(g @ v), np.abs(g).sum() * 1e-2), (name, t, g @ v)


@pytest.mark.parametrize("mode", MODES)
def test_data_gradient_matches_finite_differences(mode):
    """The voxels, along a random direction.  (A fine table: the 1-D modes switch to the
    segment's midpoint limit below one bin of s_b - s_f, a jump of O(bin^2) that a finite
    difference across it would see and the derivative does not.)"""
    sc = make_scene(mode, table_size=256)
    params = mi.traverse(sc)
    w = weights()
    x0 = np.array(params[KEY + "data"], dtype=np.float64)
    g = reverse(sc, params, "data", w)
    v = np.random.default_rng(5).standard_normal(x0.size)
    f = at(sc, params, "data", x0, w)
    ref = fd(f, x0.ravel(), v, 1e-4)     # kinks of kappa(s) at the control points: a small step
    f(x0.ravel())
    assert abs(g @ v - ref) <= 0.02 * abs(ref), (g @ v, ref)
    t = forward(sc, params, "data", v, w)
    assert abs(t - g @ v) <= 1e-4 * abs(g @ v)


def test_gradients_mono_and_cells(variant):
    """llvm_ad_mono as well as RGB, and cell-aligned segments."""
    sc = make_scene("preint", segments="cells")
    check_components(sc, "tf_extinction", 1e-2)


def test_skipping_keeps_the_gradient_of_a_zero_extinction():
    """The rule: with tf_extinction differentiated nothing is skipped, so the derivative
    with respect to a zero control value (whose cells the primal skips) is there -- and the
    same as without skipping; for tf_color skipping stays on and changes nothing."""
    on, off = make_scene("preint"), make_scene("preint", empty_space_skipping=False)
    w = weights()
    g_on = reverse(on, mi.traverse(on), "tf_extinction", w)
    g_off = reverse(off, mi.traverse(off), "tf_extinction", w)
    assert on.integrator().render_measured(on)[1].empty_fraction > 0.2
    assert abs(g_on[1]) > 1e-3 * np.abs(g_on).max()       # points 0.3 (kappa 0) ...
    np.testing.assert_allclose(g_on, g_off, rtol=1e-4, atol=1e-6 * np.abs(g_off).max())
    c_on = reverse(on, mi.traverse(on), "tf_color", w)
    c_off = reverse(off, mi.traverse(off), "tf_color", w)
    np.testing.assert_allclose(c_on, c_off, rtol=1e-4, atol=1e-6 * np.abs(c_off).max())


def test_optimizer_steps_reduce_the_loss():
    """mi.ad.Adam and params.update(opt) unchanged: a few steps towards a target image."""
    sc = make_scene("preint")
    params = mi.traverse(sc)
    target = mi.TensorXf(np.array(mi.render(sc, spp=1, seed=0)))
    params[KEY + "tf_extinction"] = mi.TensorXf((EXT * 0.5).astype(np.float32))
    params.update()
    opt = mi.ad.Adam(lr=0.5)
    opt[KEY + "tf_extinction"] = params[KEY + "tf_extinction"]
    params.update(opt)
    losses = []
    for _ in range(6):
        img = mi.render(sc, params, spp=1, seed=0)
        L = dr.mean(dr.square(img - target), axis=None)
        dr.backward(L)
        losses.append(float(np.array(L).ravel()[0]))
        opt.step()
        opt[KEY + "tf_extinction"] = dr.maximum(opt[KEY + "tf_extinction"], 0.0)
        params.update(opt)
    assert losses[-1] < 0.5 * losses[0], losses


def _error_of(fn):
    from preint_cli import error_message
    with pytest.raises(Exception) as e:
        fn()
    return error_message(e.value)


@pytest.mark.parametrize("name, start", [("tf_points", "tf_points: the control points' positions are not differentiable"),
                                         ("tf_albedo", "tf_albedo: gradients through single scattering are not available")])
def test_a_parameter_that_cannot_be_differentiated_is_named(name, start):
    """Refused at params.update(), as a PreintError of its own (inside mi.render Dr.Jit's
    custom op would re-raise it in its words); the medium keeps its last valid state."""
    from preint import PreintError
    sc = make_scene("post")
    params = mi.traverse(sc)
    before = np.array(mi.render(sc, spp=1))
    dr.enable_grad(params[KEY + name])
    with pytest.raises(PreintError) as e:
        params.update()
    assert str(e.value).startswith(start), str(e.value)
    assert np.array_equal(np.array(mi.render(sc, spp=1)), before)


@pytest.mark.parametrize("key", ["sensor.x_fov", "env.radiance.value"])
def test_a_scene_parameter_the_integrator_does_not_differentiate_is_named(key):
    """Issue 28: gradients with respect to the camera or the background were silently 0
    (central finite differences say otherwise)."""
    sc = make_scene("preint")
    params = mi.traverse(sc)
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(sc, params, spp=1)
    msg = _error_of(lambda: dr.backward(dr.sum(img, axis=None)))
    assert msg.startswith(f"{key}: the preint integrator differentiates the tfmedium's data, tf_color, "
                          f"tf_extinction and extinction_scale only"), msg


def test_gradients_of_a_lit_render_are_refused():
    sc = make_scene("preint", shading="phong")
    params = mi.traverse(sc)
    dr.enable_grad(params[KEY + "tf_color"])
    params.update()
    msg = _error_of(lambda: mi.render(sc, params, spp=1))
    assert msg.startswith("shading: gradients are available for unlit renders only"), msg


def test_readme_gradient_example_runs_and_lowers_the_loss():
    """The README's example, as written, on a small scene: the loss falls."""
    import os
    import re
    from conftest import ROOT
    text = open(os.path.join(ROOT, "README.md")).read()
    code = re.search(r"## Gradients\n.*?```python\n(.*?)```", text, re.S).group(1)
    code = code.replace('key = "volume."', f'key = "{KEY}"').replace("range(300)", "range(40)")
    scene = make_scene("preint")
    target = mi.TensorXf(np.array(mi.render(scene, spp=1, seed=0)))
    params = mi.traverse(scene)
    params[KEY + "tf_extinction"] = mi.TensorXf((EXT * 0.3 + 1.0).astype(np.float32))
    params.update()
    err = lambda: float(np.mean((np.array(mi.render(scene, spp=1, seed=0)) - np.array(target)) ** 2))
    before = err()
    exec(code, {"mi": mi, "dr": dr, "np": np, "scene": scene, "target": target})
    assert err() < 0.2 * before


def test_jittered_samples_are_replayed():
    """With jitter and 4 spp the derivative pass replays the primal's samples: called with
    the same seed (mi.render insists on another one, to decorrelate), render_backward gives
    the finite difference of that very render."""
    sc = make_scene("preint", jitter=True)
    params = mi.traverse(sc)
    w = weights()
    x = params[KEY + "tf_extinction"]
    dr.enable_grad(x)
    params.update()
    sc.integrator().render_backward(sc, params, mi.TensorXf(w), 0, 3, 4)
    g = np.array(dr.grad(x), dtype=np.float64)
    dr.disable_grad(x)
    params.update()
    x0 = np.array(x, dtype=np.float64)

    def f(v):
        params[KEY + "tf_extinction"] = mi.TensorXf(v.astype(np.float32))
        params.update()
        return float(np.sum(np.array(mi.render(sc, spp=4, seed=3), dtype=np.float64) * w))
    ref = np.array([fd(f, x0, np.eye(x0.size)[k], 1e-2) for k in range(x0.size)])
    big = np.abs(ref) > 1e-2 * np.abs(ref).max()
    assert np.max(np.abs(g - ref)[big] / np.abs(ref)[big]) <= 0.02, (g, ref)


@pytest.mark.parametrize("mode", MODES)
def test_gradients_stay_finite_for_opaque_and_empty_tfs(mode):
    """Extinction from 0 to an optical depth of ~1e4 a voxel, and a TF that is zero
    everywhere: every gradient finite (the replay divides by 1 - alpha only where the ray is
    not opaque; the tables' series branches cover tau -> 0)."""
    for ext in (np.array([0.0, 1e5, 0.0, 1e5, 0.0]), np.zeros(5)):
        sc = make_scene(mode)
        params = mi.traverse(sc)
        params[KEY + "tf_extinction"] = mi.TensorXf(ext.astype(np.float32))
        params.update()
        w = weights()
        for name in ("tf_extinction", "tf_color", "data"):
            g = reverse(sc, params, name, w)
            assert np.all(np.isfinite(g)), (mode, name, ext)


@pytest.mark.parametrize("pixel_format", ["rgb", "rgba"])
def test_one_sample_a_pixel_derivatives_are_the_splats(monkeypatch, pixel_format):
    """With one sample a pixel through a box filter the derivative passes read and write the
    image per pixel: the same gradient and tangent as through Mitsuba's splat (whose
    adjoint is a gather), with and without alpha (whose channel is not differentiated)."""
    from preint.integrator import PreintIntegrator
    sc = make_scene("preint", film={"pixel_format": pixel_format})
    params = mi.traverse(sc)
    w = weights()
    if pixel_format == "rgba":
        w = np.concatenate([w, np.ones((RES, RES, 1), np.float32)], axis=-1)
    v = np.random.default_rng(2).normal(size=EXT.size)
    direct = (reverse(sc, params, "tf_extinction", w), forward(sc, params, "tf_extinction", v, w))
    monkeypatch.setattr(PreintIntegrator, "one_pixel_a_sample", staticmethod(lambda f: False))
    splat = (reverse(sc, params, "tf_extinction", w), forward(sc, params, "tf_extinction", v, w))
    assert np.abs(direct[0]).max() > 1e-3
    np.testing.assert_allclose(direct[0], splat[0], rtol=1e-5, atol=1e-7 * np.abs(splat[0]).max())
    np.testing.assert_allclose(direct[1], splat[1], rtol=1e-5)


def test_a_nearly_opaque_volume_without_early_termination():
    """Issue 28: on a volume of optical depth ~40 a voxel, where the image depends on the
    extinction little more than the truncation does, the gradient with ert_threshold=0 is
    the finite difference of the rendered image to 2 % (with ERT on it was 0.66x: the
    stopping point moves; README, scripts/ert_gradient.py)."""
    from helpers import extinction_scale_gradient, scene as make, write_tf
    import tempfile
    rng = np.random.default_rng(3)
    with tempfile.TemporaryDirectory() as folder:
        vol, tf = os.path.join(folder, "v.npy"), os.path.join(folder, "tf.json")
        np.save(vol, (0.3 + 0.7 * rng.random((16, 16, 16))).astype(np.float32))
        write_tf(tf, [0, 0.5, 1], [[1, 0.2, 0.1], [0.2, 1, 0.3], [0.9, 0.9, 1]], [2, 40, 80])
        sc = make(vol, tf, dict(type="preint", ert_threshold=0.0, segments="even", table_size=256),
                  sensor=perspective(res=16))
        ad, fd = extinction_scale_gradient(sc)
        assert ad == pytest.approx(fd, rel=0.02)


def test_primal_state_is_handed_to_the_derivative_pass(monkeypatch):
    """render_measured(..., keep_primal=True) returns the PrimalState that render_backward and
    render_forward take as state_in: then they march no primal (counted), and the gradient
    and the tangent are finite differences' (the explicit state is the render's own L).  A
    state of another render is refused in one line; a plain render keeps nothing."""
    from preint.render import PrimalState
    sc = make_scene("preint")
    integrator = sc.integrator()
    params = mi.traverse(sc)
    w = weights()
    x = params[KEY + "tf_extinction"]
    x0 = np.array(x, dtype=np.float64)
    dr.enable_grad(x)
    params.update()
    _, stats = integrator.render_measured(sc, seed=0, spp=1, keep_primal=True)
    assert isinstance(stats.primal, PrimalState) and integrator.op_primal is None
    primals = []
    sample = type(integrator).sample

    def counted(self, mode, *args, **kwargs):
        primals.append(mode == dr.ADMode.Primal)
        return sample(self, mode, *args, **kwargs)
    monkeypatch.setattr(type(integrator), "sample", counted)
    integrator.render_backward(sc, params, mi.TensorXf(w), 0, 0, 1, state_in=stats.primal)
    g = np.array(dr.grad(x), dtype=np.float64)
    dr.set_grad(x, mi.TensorXf(np.eye(x0.size)[4].astype(np.float32)))
    tangent = integrator.render_forward(sc, params, 0, 0, 1, state_in=stats.primal)
    t = float(np.sum(np.array(tangent, dtype=np.float64) * w))
    assert primals == [False, False]                     # the replays only, no primal march
    with pytest.raises(PreintError, match=r"^state_in: the primal state of another render"):
        integrator.render_backward(sc, params, mi.TensorXf(w), 0, 0, 4, state_in=stats.primal)
    with pytest.raises(PreintError, match=r"^state_in: a PrimalState"):
        integrator.render_backward(sc, params, mi.TensorXf(w), 0, 0, 1, state_in=np.zeros(3))
    dr.disable_grad(x)
    params.update()
    integrator.render(sc, seed=0, spp=1)                 # a plain render keeps nothing
    assert integrator.op_primal is None
    f = at(sc, params, "tf_extinction", np.array(params[KEY + "tf_extinction"]), w)
    ref = np.array([fd(f, x0, np.eye(x0.size)[k], 1e-2) for k in range(x0.size)])
    big = np.abs(ref) > 1e-2 * np.abs(ref).max()
    assert np.max(np.abs(g - ref)[big] / np.abs(ref)[big]) <= 0.02, (g, ref)
    assert abs(t - ref[4]) <= 0.02 * abs(ref[4]), (t, ref[4])
