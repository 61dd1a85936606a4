"""Empty-space skipping, early ray termination and jitter change speed, not the answer."""
import numpy as np
import pytest

from conftest import SHARED_DATA
from helpers import MODES, perspective, preint_integrator, render, scene, write_tf
from preint import synthetic
from preint.traversal import minmax_grid

import os


def test_macro_cells_bound_the_interpolant():
    """s(x) anywhere in a cell (trilinear, one voxel of support) lies in its [min, max]."""
    from preint.references import trilinear
    rng = np.random.default_rng(0)
    vol = rng.random((12, 10, 9))
    lo, hi = minmax_grid(vol, 4)
    q = rng.random((20000, 3))
    s = trilinear(vol, q)
    cell = np.minimum((q * np.array([9, 10, 12]) / 4).astype(int), np.array(lo.shape[::-1]) - 1)
    assert np.all(s >= lo[cell[:, 2], cell[:, 1], cell[:, 0]] - 1e-12)
    assert np.all(s <= hi[cell[:, 2], cell[:, 1], cell[:, 0]] + 1e-12)


@pytest.fixture(scope="module")
def bone(tmp_path_factory):
    """The CT head with a bone-only TF: most macro cells are empty."""
    d = tmp_path_factory.mktemp("ess")
    tf = write_tf(d / "bone.json", [0, 0.4, 0.5, 1], [[1, 0.9, 0.8]] * 4, [0, 0, 30, 40])
    return os.path.join(SHARED_DATA, "headsq.nrrd"), tf


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("step", [1.0, 0.7])
def test_skipping_leaves_the_image_unchanged(bone, mode, step):
    vol, tf = bone
    cam = perspective(24, origin=(0.5, -2.2, 0.4), target=(0.5, 0.5, 0.34))
    box = (1, 1, 93 * 1.5 / 204.8)
    on = render(scene(vol, tf, preint_integrator(mode, step, empty_space_skipping=True), sensor=cam,
                      medium={"bits": 12}, box=box))
    off = render(scene(vol, tf, preint_integrator(mode, step, empty_space_skipping=False), sensor=cam,
                       medium={"bits": 12}, box=box))
    assert on.std() > 0.01                    # the bone is there
    np.testing.assert_allclose(on, off, atol=1e-5)


@pytest.mark.parametrize("mode", MODES)
def test_jitter_keeps_the_closed_form(tmp_path, mode):
    """A jittered ray starts with a partial segment: a constant volume stays exact."""
    np.save(tmp_path / "c.npy", np.full((8, 8, 8), 0.5, np.float32))
    c, k = np.array([0.8, 0.4, 0.2]), 3.0
    tf = write_tf(tmp_path / "tf.json", [0, 1], [c, c], [k, k])
    sensor = perspective(6, origin=(0.5, 0.5, 3.0), target=(0.5, 0.5, 0.0), fov=12)
    sensor["sampler"] = {"type": "independent", "sample_count": 4}
    img = render(scene(tmp_path / "c.npy", tf, preint_integrator(mode, 1.7, jitter=True, ert_threshold=0.0),
                       sensor=sensor, bg=0.5))
    ref = render(scene(tmp_path / "c.npy", tf, preint_integrator("post", 0.01, ert_threshold=0.0),
                       sensor=sensor, bg=0.5))
    if mode != "preint_nosa":
        np.testing.assert_allclose(img, ref, rtol=5e-3)


def test_jitter_trades_slicing_for_noise(tmp_path):
    np.save(tmp_path / "ml.npy", synthetic.marschner_lobb(24))
    tf = write_tf(tmp_path / "tf.json", [0, 0.4, 0.5, 0.6, 1], [[1, 0.5, 0.2]] * 5, [0, 0, 20, 0, 0])
    cam = perspective(16)
    a = render(scene(tmp_path / "ml.npy", tf, preint_integrator("post", 2.0, jitter=True), sensor=cam))
    b = render(scene(tmp_path / "ml.npy", tf, preint_integrator("post", 2.0, jitter=False), sensor=cam))
    b2 = render(scene(tmp_path / "ml.npy", tf, preint_integrator("post", 2.0, jitter=False), sensor=cam))
    assert np.array_equal(b, b2)              # off by default: deterministic
    assert np.abs(a - b).max() > 1e-3         # on: sample positions move per ray
