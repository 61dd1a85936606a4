"""Gradient opacity (issue 26): the extinction times a piecewise-linear factor of the data's
gradient magnitude (data units per world unit, VTK's), per segment its 2-point
Gauss-Legendre mean; against a fine-step reference that applies it at every point (numpy,
its own trilinear gradient), a constant factor against extinction_scale."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import medium_of, perspective, rel_rmse, render, scene, write_tf
from preint import PreintError, references, synthetic

TF = dict(points=[0, 0.5, 1], color=[[0.1, 0.2, 1], [1, 0.5, 0.2], [1, 1, 1]], extinction=[0.5, 3, 8])


@pytest.fixture(scope="module")
def volumes(tmp_path_factory):
    d = tmp_path_factory.mktemp("go")
    np.save(d / "ml.npy", synthetic.marschner_lobb(24).astype(np.float32))
    np.save(d / "rand.npy", np.random.default_rng(1).random((10, 12, 14)).astype(np.float32))
    return d, write_tf(d / "tf.json", **TF)


@pytest.mark.parametrize("segments", ["cubic", "cells", "even"])
@pytest.mark.parametrize("mode", ["preint", "post", "pre", "preint_1d"])
def test_a_constant_factor_is_extinction_scale(volumes, segments, mode):
    """Target: constant gradient opacity 0.5 = extinction_scale 0.5 to 1e-6."""
    d, tf = volumes
    make = lambda medium: render(scene(d / "rand.npy", tf, {"type": "preint", "segments": segments,
                                                            "classification": mode}, sensor=perspective(res=12),
                                       medium=medium))
    assert np.abs(make({"gradient_opacity": "0 0.5 10 0.5"}) - make({"extinction_scale": 0.5})).max() <= 1e-6


@pytest.mark.parametrize("name, bound", [("ml.npy", 2e-3), ("rand.npy", 1e-2)])
@pytest.mark.parametrize("nodes", ["0 1 4 0.2 12 1", "0 0 6 1"])
def test_against_the_per_point_reference(volumes, name, bound, nodes):
    """At the default (one voxel): measured 9e-4 on Marschner-Lobb, 3-4e-3 on white noise
    (gradients that jump at every face); a quarter voxel at least 3x closer."""
    d, tf = volumes
    make = lambda step: scene(d / name, tf, {"type": "preint", "step_size": step}, sensor=perspective(res=24),
                              bg=0.3, medium={"gradient_opacity": nodes})
    sc = make(1.0)
    ref = references.fine_step_image(sc, 1 / 64).image
    err = rel_rmse(render(sc), ref)
    assert err < bound
    assert rel_rmse(render(make(0.25)), ref) < err / 3
    plain = render(scene(d / name, tf, {"type": "preint"}, sensor=perspective(res=24), bg=0.3))
    assert rel_rmse(plain, ref) > 10 * err                 # the factor shows


def test_traverse_update_and_refusals(volumes):
    d, tf = volumes
    sc = scene(d / "rand.npy", tf, {"type": "preint"}, sensor=perspective(res=12))
    params = mi.traverse(sc)
    key = "cube.interior_medium.gradient_opacity"
    before = render(sc)
    assert not medium_of(sc).gradient_opacity_on
    params[key] = mi.TensorXf(np.array([[0.0, 0.5], [3.0, 0.5]], np.float32))
    params.update()
    half = render(scene(d / "rand.npy", tf, {"type": "preint"}, sensor=perspective(res=12),
                        medium={"extinction_scale": 0.5}))
    assert np.abs(render(sc) - half).max() <= 1e-6
    for bad, message in ((np.array([[1.0, 1.0], [0.0, 1.0]]), "gradient magnitudes must not decrease"),
                         (np.array([[0.0, -1.0]]), "factors must be >= 0")):
        params[key] = mi.TensorXf(bad.astype(np.float32))
        with pytest.raises(PreintError, match="gradient_opacity: " + message):
            params.update()
    assert np.abs(render(sc) - half).max() <= 1e-6         # the last valid one stays
    dr.enable_grad(params[key])
    with pytest.raises(PreintError, match=r"^gradient_opacity: not differentiable"):
        params.update()
    assert np.abs(before - half).max() > 1e-3


@pytest.mark.parametrize("props, message", [
    ({"gradient_opacity": "0 1 2"}, "gradient_opacity: expected pairs 'g0 o0 g1 o1 ...'"),
    ({"gradient_opacity": "0 -1"}, "gradient_opacity: factors must be >= 0"),
    ({"gradient_opacity": "5 1 2 1"}, "gradient_opacity: gradient magnitudes must not decrease"),
    ({"gradient_opacity": "0 nan"}, "gradient_opacity: values must be finite"),
])
def test_bad_gradient_opacity(volumes, props, message):
    from preint_cli import error_message
    d, tf = volumes
    with pytest.raises(Exception) as e:
        mi.load_dict({"type": "tfmedium", "filename": str(d / "rand.npy"), "transfer_function": str(tf), **props})
    assert message in error_message(e.value), error_message(e.value)


def test_slicer_presets_bring_theirs(volumes):
    """uCT-Skull's gradient opacity (0 1, 0 1, 46.96 0.1, 128.36 1, 255 1) is applied; CT-Bone's
    (1 over every gradient >= 0) costs nothing."""
    d, _ = volumes
    med = lambda preset: mi.load_dict({"type": "tfmedium", "filename": str(d / "rand.npy"), "tf_preset": preset})
    skull, bone = med("uCT-Skull"), med("CT-Bone")
    assert skull.gradient_opacity_on and not bone.gradient_opacity_on
    np.testing.assert_allclose(np.asarray(skull.gradient_opacity)[2], [46.9644546508789, 0.1], rtol=1e-6)


@pytest.mark.parametrize("medium", [{"crop": "0.1 0 0.2 0.9 0.85 1"}, {"gradient_opacity": "0 0 6 1"}])
def test_mitsubas_volpath_sees_the_crop_and_the_factor(volumes, medium):
    """The medium's Mitsuba interface (sigma_t, the majorant) carries the crop and the gradient
    opacity: volpath's transmittance (a pure absorber over a constant background, 4096 spp)
    agrees with the fine-step reference's within its noise."""
    d, tf = volumes
    sc = scene(d / "rand.npy", tf, {"type": "preint"}, sensor=perspective(res=10), bg=0.3, medium=medium)
    fine = references.fine_step_image(sc, 1 / 32)
    vp, se = references.volpath_image(sc, 4096, seed=4)
    z = (vp[..., 0] / 0.3 - fine.T) / np.maximum(se[..., 0] / 0.3, 1e-6)
    assert np.mean(z ** 2) < 1.5 and np.abs(z).max() < 5
