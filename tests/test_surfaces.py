"""Opaque surfaces behind and inside the volume, lit through it, against Mitsuba's volpath
(max_depth 2: direct light only, delta tracking through the same tfmedium): emission off,
the two render the same image, so their difference is volpath's noise (chi^2 per pixel ~ 1)."""
import numpy as np
import pytest

import mitsuba as mi
from helpers import perspective, render, write_tf
from preint import references, synthetic

T4 = mi.ScalarTransform4f


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("surf")
    np.save(d / "ml.npy", synthetic.marschner_lobb(16))
    write_tf(d / "tf.json", [0, 0.4, 1], [[1, 0.5, 0.2], [0.2, 0.5, 1], [1, 1, 1]], [0, 0.5, 1.5])
    return d


def surface_scene(folder, where="behind", light="point", emission=False, mode="preint", step=0.25, **kw):
    sphere = {"behind": ([0.5, 1.6, 0.5], 0.45), "inside": ([0.5, 0.5, 0.5], 0.22)}[where]
    d = {"type": "scene",
         "integrator": {"type": "preint", "classification": mode, "step_size": step, "ert_threshold": 0.0,
                        "emission": emission, **kw},
         "sensor": perspective(20, origin=(0.5, -1.3, 0.6), target=(0.5, 0.8, 0.5), fov=30),
         "volume": {"type": "tfmedium", "filename": str(folder / "ml.npy"), "transfer_function": str(folder / "tf.json")},
         "cube": {"type": "cube", "to_world": T4().translate([0.5] * 3) @ T4().scale(0.5), "bsdf": {"type": "null"},
                  "interior": {"type": "ref", "id": "volume"}},
         "ball": {"type": "sphere", "center": sphere[0], "radius": sphere[1],
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.8, 0.6, 0.4]}}}}
    if where == "inside":        # volpath must know the sphere sits in the medium
        d["ball"]["exterior"] = {"type": "ref", "id": "volume"}
    if light == "point":
        d["lamp"] = {"type": "point", "position": [1.6, -1.0, 1.8], "intensity": {"type": "rgb", "value": [6, 6, 6]}}
    else:
        d["sun"] = {"type": "directional", "direction": [-0.3, 0.6, -0.7], "irradiance": {"type": "rgb", "value": [2, 2, 2]}}
    return mi.load_dict(d)


@pytest.mark.parametrize("where,light", [("behind", "point"), ("inside", "directional")])
def test_surface_through_the_volume_matches_volpath(folder, where, light):
    sc = surface_scene(folder, where, light)
    img = render(sc)[..., :3]
    vp, se = references.mc_image(sc, mi.load_dict({"type": "volpath", "max_depth": 2}), 512, seed=3)
    vp, se = vp[..., :3], se[..., :3]
    lit = vp.mean(axis=-1) > 0.01
    assert lit.mean() > 0.1                                  # the sphere shows, lit
    z = (img - vp)[lit] / np.maximum(se[lit], 1e-4)
    assert 0.4 < np.mean(z ** 2) < 2.0 and abs(np.mean(z)) < 0.3, (np.mean(z ** 2), np.mean(z))


def test_no_volume_shadow_without_extinction(folder):
    """A zero TF: the sphere is lit as if the volume were not there (Lambert, closed form at
    the pixel through the sphere's centre)."""
    write_tf(folder / "zero.json", [0, 1], [[0, 0, 0]] * 2, [0, 0])
    sc = surface_scene(folder, "behind", "point")
    params = mi.traverse(sc)
    params["volume.tf_extinction"] = mi.TensorXf(np.zeros(3, np.float32))
    params.update()
    img = render(sc)
    # the ray through the film centre hits the sphere where the camera-centre line meets it
    o, c, r = np.array([0.5, -1.3, 0.6]), np.array([0.5, 1.6, 0.5]), 0.45
    d = (np.array([0.5, 0.8, 0.5]) - o) / np.linalg.norm(np.array([0.5, 0.8, 0.5]) - o)
    b = d @ (o - c)
    t = -b - np.sqrt(b * b - ((o - c) @ (o - c) - r * r))
    p = o + t * d
    n = (p - c) / r
    to = np.array([1.6, -1.0, 1.8]) - p
    E = 6.0 / (to @ to) * max(n @ to / np.linalg.norm(to), 0)
    expected = np.array([0.8, 0.6, 0.4]) / np.pi * E
    centre = img[9:11, 9:11, :3].mean(axis=(0, 1))
    np.testing.assert_allclose(centre, expected, rtol=0.03)


def test_emission_on_composites_the_volume_in_front(folder):
    """Emission on: the volume's light adds in front of the surface, T times the surface."""
    on = render(surface_scene(folder, "behind", "point", emission=True))
    off = render(surface_scene(folder, "behind", "point", emission=False))
    assert (on[..., :3] >= off[..., :3] - 1e-6).all() and (on - off)[..., :3].max() > 0.05
