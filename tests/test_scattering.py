"""Single scattering (TF albedo, ``scattering="single"``) against Mitsuba's volpath with
max_depth 2 (exactly single scattering) in the same tfmedium: emission off, a black
environment, a directional or a point light; the difference is volpath's noise."""
import numpy as np
import pytest

import mitsuba as mi
from helpers import perspective, render, write_tf
from preint import references, synthetic
from preint.errors import PreintError
from preint.tf import TransferFunction

T4 = mi.ScalarTransform4f


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("scatter")
    np.save(d / "ml.npy", synthetic.marschner_lobb(16))
    tf = TransferFunction([0, 0.4, 1], [[0, 0, 0]] * 3, [0, 2.0, 5.0], albedo=[[0.9, 0.7, 0.5], [0.8, 0.8, 0.8], [0.6, 0.9, 0.3]])
    tf.save(d / "tf.json")
    return d


def scatter_scene(folder, light="directional", phase=None, mode="preint", step=0.25, **kw):
    medium = {"type": "tfmedium", "filename": str(folder / "ml.npy"), "transfer_function": str(folder / "tf.json")}
    if phase:
        medium["phase"] = phase
    d = {"type": "scene",
         "integrator": {"type": "preint", "classification": mode, "step_size": step, "ert_threshold": 0.0,
                        "emission": False, "scattering": "single", **kw},
         "sensor": perspective(16, origin=(1.6, -1.2, 1.4), target=(0.5, 0.5, 0.5), fov=40),
         "cube": {"type": "cube", "to_world": T4().translate([0.5] * 3) @ T4().scale(0.5), "bsdf": {"type": "null"},
                  "interior": medium}}
    if light == "directional":
        d["sun"] = {"type": "directional", "direction": [-0.5, 0.3, -0.8], "irradiance": {"type": "rgb", "value": [3, 3, 3]}}
    else:
        d["lamp"] = {"type": "point", "position": [1.3, 1.6, 1.5], "intensity": {"type": "rgb", "value": [5, 5, 5]}}
    return mi.load_dict(d)


@pytest.mark.parametrize("shadows", ["rays", "grid"])
@pytest.mark.parametrize("light,phase", [("directional", None), ("point", {"type": "hg", "g": 0.6})])
def test_single_scattering_matches_volpath(folder, light, phase, shadows):
    sc = scatter_scene(folder, light, phase, shadows=shadows)
    img = render(sc)[..., :3]
    vp, se = references.mc_image(sc, mi.load_dict({"type": "volpath", "max_depth": 2}), 1024, seed=4)
    vp, se = vp[..., :3], se[..., :3]
    lit = vp.mean(-1) > 0.01
    assert lit.mean() > 0.2
    z = (img - vp)[lit] / np.maximum(se[lit], 1e-4)
    assert 0.4 < np.mean(z ** 2) < 2.0 and abs(np.mean(z)) < 0.3, (np.mean(z ** 2), np.mean(z))


def test_zero_albedo_scatters_nothing(folder):
    """A pure absorber: scattering single adds nothing to T L_bg (here 0: no environment)."""
    write_tf(folder / "absorb.json", [0, 1], [[0, 0, 0]] * 2, [0, 4])
    sc = scatter_scene(folder)
    params = mi.traverse(sc)
    params["PreintIntegrator.tf_albedo" if False else [k for k in params.keys() if k.endswith("tf_albedo")][0]] = \
        mi.TensorXf(np.zeros((3, 3), np.float32))
    params.update()
    assert np.abs(render(sc)).max() == 0.0


def test_bad_scattering_input(folder):
    with pytest.raises(Exception, match="scattering: unknown model 'double'"):
        scatter_scene(folder, scattering="double")
    with pytest.raises(PreintError, match="albedo.* must lie in \\[0, 1\\]"):
        TransferFunction([0, 1], [[0, 0, 0]] * 2, [0, 1], albedo=[1.5, 0.2])


@pytest.mark.parametrize("light", ["directional", "point"])
def test_shadow_grid_matches_shadow_rays(folder, light):
    """The light-transmittance grid against a shadow ray per sample: close, at a fraction of
    the cost (measured in the README)."""
    grid = render(scatter_scene(folder, light, shadows="grid"))
    rays = render(scatter_scene(folder, light, shadows="rays"))
    lit = rays[..., :3].mean(-1) > 0.01
    rel = np.sqrt(np.mean((grid - rays)[lit] ** 2)) / np.sqrt(np.mean(rays[lit] ** 2))
    assert rel < 0.02, rel


def test_shadow_rays_are_bounded(folder):
    """shadows="rays" costs segments^2 a ray: refused where that passes 2^28."""
    np.save(folder / "big.npy", np.zeros((128, 128, 128), np.float32))
    sc = scatter_scene(folder, shadows="rays", step=1 / 256)
    params = mi.traverse(sc)
    params[[k for k in params.keys() if k.endswith(".data")][0]] = mi.TensorXf(np.load(folder / "big.npy")[..., None])
    params.update()
    from preint_cli import error_message
    with pytest.raises(Exception) as e:
        mi.render(sc)
    assert "shadows: 'rays' marches a shadow ray" in error_message(e.value)     # the one line the CLI prints
