"""Every scene in scenes/ loads from XML and renders with every mode, close to the
fine-step quadrature of the same scene."""
import glob
import os

import mitsuba as mi
import numpy as np
import pytest

from conftest import ROOT, shared_file
from helpers import MODES, medium_of, reference_image, rel_rmse, render
from preint import tables
from preint.scene import find_tfmedium

SCENES = sorted(glob.glob(os.path.join(ROOT, "scenes", "*.xml")))


from preint.scene import find_tfmedium  # noqa: E402


def load(path, generated, **params):
    name = os.path.basename(path)
    if name == "phantom.xml":
        params.setdefault("volume", generated["phantom.npy"])
    elif name == "marschner_lobb.xml":
        params.setdefault("volume", generated["marschner_lobb.npy"])
    elif name.startswith("headsq"):
        params.setdefault("volume", shared_file("headsq.nrrd"))
    params.setdefault("res", "12")
    return mi.load_file(path, **params)


def test_scene_list():
    assert {os.path.basename(s) for s in SCENES} >= {"phantom.xml", "marschner_lobb.xml", "headsq.xml",
                                                     "headsq_paraview.xml"}


@pytest.mark.parametrize("path", SCENES, ids=os.path.basename)
@pytest.mark.parametrize("mode", MODES)
def test_scene_every_mode(generated, path, mode):
    # Fine steps: the comb on Marschner-Lobb needs them (s is far from linear inside a
    # voxel there); preint_nosa is first order, so it gets a finer one still.
    step = "0.015625" if mode == "preint_nosa" else "0.0625"
    # 1024 table entries: the comb's narrow peaks survive the TF's resampling
    sc = load(path, generated, classification=mode, step=step, table_size="1024")
    img = render(sc)
    from preint import references
    shading = references.scene_lighting(sc)        # a lit scene: the shaded reference
    if mode == "pre":
        tf_tab = tables.get_table("tf", medium_of(sc).tf, 1024)
        ref = references.fine_step_image(sc, 1 / 32, field="preclassified", tf_table=tf_tab, shading=shading).image
    else:
        ref = references.fine_step_image(sc, 1 / 32, shading=shading).image
    err = rel_rmse(img, ref)
    assert err < 0.01, (os.path.basename(path), mode, err)


@pytest.mark.parametrize("path", SCENES, ids=os.path.basename)
def test_scene_transmittance_matches_volpath(generated, path):
    """Mitsuba's volpath sees the medium only inside the scene's cube: the shipped scenes'
    cubes must cover the box that the ray marcher reads."""
    from preint import references
    sc = load(path, generated, res="8")
    fine = references.fine_step_image(sc, 1 / 16)
    vp, se = references.volpath_image(sc, 2048, seed=5)
    bg = references.constant_background(sc)
    T_vp = vp[..., 2] / bg[2]
    p = np.clip(fine.T, 1 / 2048, 1 - 1 / 2048)
    z = (T_vp - fine.T) / np.sqrt(p * (1 - p) / 2048)
    assert np.abs(z).max() < 5 and np.mean(z ** 2) < 2


@pytest.mark.parametrize("path", SCENES, ids=os.path.basename)
def test_scene_publishes_the_medium_as_volume(generated, path):
    """The shipped scenes declare the medium with id "volume": the README's keys."""
    sc = load(path, generated, res="8")
    keys = {k for k in mi.traverse(sc).keys() if k.startswith("volume.")}
    expected = {"volume.data", "volume.tf_points", "volume.tf_color", "volume.tf_extinction", "volume.tf_albedo",
                "volume.extinction_scale", "volume.gradient_opacity"}
    # 8- and 16-bit volumes keep their bytes and publish no voxels (voxel_storage float32
    # does: test_bricks.py); marschner_lobb's is float
    bytes_layout = find_tfmedium(sc, "test").field.layout == "bytes"
    assert bytes_layout == (os.path.basename(path) != "marschner_lobb.xml")
    assert keys == (expected - {"volume.data"} if bytes_layout else expected)


@pytest.mark.parametrize("path", SCENES, ids=os.path.basename)
def test_scene_renders_the_defaults_with_table_size_0(generated, path):
    """``-D table_size=0`` switches a shipped scene to the defaults (the exact TF, no table),
    close to the fine-step quadrature of the same scene (at an eighth of a voxel: the lit
    scene's lighting, interpolated along a segment, converges at first order)."""
    from preint import references
    sc = load(path, generated, table_size="0", step="0.125")
    assert sc.integrator().settings.tf_eval.name == "exact" and sc.integrator().settings.table_size is None
    ref = references.fine_step_image(sc, 1 / 32, shading=references.scene_lighting(sc)).image
    assert rel_rmse(render(sc), ref) < 0.01
