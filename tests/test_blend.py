"""Blend modes (issue 26): mip, minip and average are the per-ray maximum, minimum and
path-length mean of the trilinear scalar, exact over the cells' cubic pieces, classified
once; checked against a fine-step sampling of the same field (an independent reference:
numpy, samples 1/64 voxel apart) and a closed form."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import ortho_z, perspective, rel_rmse, render, scene, write_tf
from preint import PreintError, references, synthetic

TF = dict(points=[0, 0.5, 1], color=[[0.1, 0.2, 1], [1, 0.5, 0.2], [1, 1, 1]], extinction=[0.5, 3, 8])


@pytest.fixture(scope="module")
def volumes(tmp_path_factory):
    d = tmp_path_factory.mktemp("blend")
    np.save(d / "ml.npy", synthetic.marschner_lobb(24).astype(np.float32))
    rng = np.random.default_rng(5)
    np.save(d / "rand.npy", rng.random((9, 13, 11)).astype(np.float32))
    return d, write_tf(d / "tf.json", **TF)


@pytest.mark.parametrize("blend", ["mip", "minip", "average"])
@pytest.mark.parametrize("name, sensor", [("ml.npy", perspective(res=24)), ("rand.npy", ortho_z(res=16))])
def test_blend_is_the_exact_per_ray_statistic(volumes, blend, name, sensor):
    """Target: within 2e-3 relative RMSE of the exact statistic (measured ~1e-4 and below,
    the reference's own sampling error)."""
    d, tf = volumes
    sc = scene(d / name, tf, {"type": "preint", "blend": blend}, sensor=sensor, bg=0.3)
    ref = references.blend_image(sc, blend, 1 / 64)
    assert rel_rmse(render(sc), ref) < 2e-3


def test_a_constant_volume_is_the_closed_form(tmp_path):
    """s = 0.6 everywhere: every blend gives alpha = 1 - exp(-kappa(0.6) l), l one voxel,
    colour c(0.6), over the background; a ray that misses is the background."""
    np.save(tmp_path / "c.npy", np.full((6, 6, 6), 0.6, np.float32))
    tf = write_tf(tmp_path / "tf.json", **TF)
    kappa = np.interp(0.6, TF["points"], TF["extinction"])
    c = np.array([np.interp(0.6, TF["points"], np.array(TF["color"])[:, k]) for k in range(3)])
    alpha = -np.expm1(-kappa / 6)
    for blend in ("mip", "minip", "average"):
        img = render(scene(tmp_path / "c.npy", tf, {"type": "preint", "blend": blend}, sensor=ortho_z(res=8, half=0.6),
                           bg=0.25))
        np.testing.assert_allclose(img[4, 4], alpha * c + (1 - alpha) * 0.25, rtol=1e-5)
        np.testing.assert_allclose(img[0, 0], 0.25, rtol=1e-6)        # outside the box


@pytest.mark.parametrize("props, message", [
    ({"blend": "max"}, "blend: unknown mode 'max' (one of composite, mip, minip, average)"),
    ({"blend": "mip", "shading": "phong"}, "blend: 'mip' classifies one statistic of the scalar along the ray "
                                           "(exact over the cells' cubic pieces, unlit); it does not take shading"),
    ({"blend": "average", "segments": "even"}, "it does not take segments"),
    ({"blend": "minip", "classification": "post"}, "it does not take classification"),
    ({"blend": "mip", "jitter": True}, "it does not take jitter"),
])
def test_bad_blend_input(props, message):
    with pytest.raises(Exception) as e:
        mi.load_dict({"type": "preint", **props})
    from preint_cli import error_message
    assert message in error_message(e.value)


def test_blend_gradients_are_refused(volumes):
    d, tf = volumes
    sc = scene(d / "rand.npy", tf, {"type": "preint", "blend": "mip"})
    params = mi.traverse(sc)
    dr.enable_grad(params["cube.interior_medium.extinction_scale"])
    params.update()
    import preint
    with pytest.raises(PreintError, match=r"^blend: gradients are available with blend 'composite' only"):
        preint.check(sc, params)
