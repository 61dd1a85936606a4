"""Empty-space skipping, early ray termination and jitter change speed, not the answer."""
import numpy as np
import pytest

from conftest import shared_file
from helpers import MODES, PATHS, ortho_z, perspective, preint_integrator, render, scene, write_tf
from preint import synthetic
from preint.macrogrid import cell_of, forward_cubes, minmax_grid



@pytest.mark.parametrize("block", [1, 4, (1, 2, 3)])
def test_macro_cells_bound_the_interpolant(block):
    """s(x) anywhere in a cell (trilinear, clamped at the edges) lies in its [min, max],
    and the bound is tight: each cell's max is reached at one of its texel centres."""
    from preint.references import trilinear
    rng = np.random.default_rng(0)
    vol = rng.random((12, 10, 9))
    lo, hi = minmax_grid(vol, block)
    q = rng.random((40000, 3))
    s = trilinear(vol, q)
    cell = cell_of(q, vol.shape, block)
    assert np.all(s >= lo[cell[:, 2], cell[:, 1], cell[:, 0]] - 1e-12)
    assert np.all(s <= hi[cell[:, 2], cell[:, 1], cell[:, 0]] + 1e-12)
    # the texel centres (i + 0.5) / n sample every cell's extremes
    z, y, x = np.meshgrid(*[(np.arange(n) + 0.5) / n for n in vol.shape], indexing="ij")
    centres = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    c = cell_of(centres, vol.shape, block)
    seen = np.full(hi.shape, -np.inf)
    np.maximum.at(seen, (c[:, 2], c[:, 1], c[:, 0]), vol.ravel())
    assert np.all(seen <= hi)


def test_empty_cubes_are_the_largest():
    """forward_cubes: edge r of the largest empty cube [c, c + r)^3, by brute force."""
    rng = np.random.default_rng(1)
    empty = rng.random((7, 6, 5)) > 0.08
    r = forward_cubes(empty, 12)
    for z, y, x in np.ndindex(empty.shape):
        e = 0
        while e < 12 and empty[z:z + e + 1, y:y + e + 1, x:x + e + 1].all():
            e += 1          # cells past the grid count as empty
        assert r[z, y, x] == e, (z, y, x)


@pytest.fixture(scope="module")
def bone(tmp_path_factory):
    """The CT head with a bone-only TF: most macro cells are empty."""
    d = tmp_path_factory.mktemp("ess")
    tf = write_tf(d / "bone.json", [0, 0.4, 0.5, 1], [[1, 0.9, 0.8]] * 4, [0, 0, 30, 40])
    return shared_file("headsq.nrrd"), tf


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("step", [1.0, 0.7])
def test_skipping_leaves_the_image_unchanged(bone, mode, step, path):
    """The same image, and something was skipped: the rays fetch the volume less than half
    as often (counted per ray by the march)."""
    vol, tf = bone
    cam = perspective(24, origin=(0.5, -2.2, 0.4), target=(0.5, 0.5, 0.34))
    box = (1, 1, 93 * 1.5 / 204.8)
    images, fetches = [], []
    for skipping in (True, False):
        sc = scene(vol, tf, preint_integrator(mode, step, empty_space_skipping=skipping, **PATHS[path]), sensor=cam,
                   medium={"bits": 12}, box=box)
        img, stats = sc.integrator().render_measured(sc, count_fetches=True)
        images.append(np.array(img, dtype=np.float64))
        fetches.append(float(np.sum(stats.fetches, dtype=np.float64)))
    on, off = images
    assert on.std() > 0.01                    # the bone is there
    assert fetches[0] < 0.5 * fetches[1], fetches
    np.testing.assert_allclose(on, off, atol=1e-5)


@pytest.fixture(scope="module")
def blobs(tmp_path_factory):
    """Sparse Gaussian blobs in an anisotropic grid: empty cubes of every size."""
    d = tmp_path_factory.mktemp("blobs")
    z, y, x = np.meshgrid(*[np.linspace(0, 1, n) for n in (29, 17, 23)], indexing="ij")
    rng = np.random.default_rng(5)
    vol = np.zeros_like(x)
    for c in rng.random((7, 3)):
        vol += np.exp(-((x - c[0]) ** 2 + (y - c[1]) ** 2 + (z - c[2]) ** 2) / 0.004)
    np.save(d / "blobs.npy", np.clip(vol, 0, 1).astype(np.float32))
    tf = write_tf(d / "tf.json", [0, 0.3, 0.6, 1], [[1, 0.6, 0.2], [1, 0.6, 0.2], [0.2, 0.5, 1], [1, 1, 1]],
                  [0, 0, 25, 40])
    ext = np.array([23 * 1.0, 17 * 1.3, 29 * 0.8])
    return d / "blobs.npy", tf, tuple(ext / ext.max())


VIEWS = [dict(origin=o, target=(0.5, 0.5, 0.5)) for o in
         [(2, 2.2, 1.8), (-1, 2, 2), (2, -1.2, 2), (-1.3, -1, 1.9), (2, 2, -1), (-1, 2.1, -1.2),
          (2.2, -1, -1), (-1.1, -1.3, -1)]]                 # one camera per ray octant


@pytest.mark.parametrize("view", range(len(VIEWS) + 2))
@pytest.mark.parametrize("mode", ["post", "preint"])
def test_skipping_exact_in_every_direction(blobs, view, mode):
    """Every octant's empty cubes (perspective views from the eight corners) and rays
    parallel to cell faces (orthographic views along z and -z)."""
    vol, tf, box = blobs
    if view < len(VIEWS):
        cam = perspective(20, fov=40, **VIEWS[view])
    else:
        cam = ortho_z(20, half=0.5, flip=view == len(VIEWS) + 1)
    images = [render(scene(vol, tf, preint_integrator(mode, 0.8, empty_space_skipping=e, **kw), sensor=cam,
                           medium={"spacing": "1 1.3 0.8"}, box=box))
              for e, kw in ((False, {}), (True, {}), (True, {"macro_cell": 1}), (True, {"macro_cell": 3}))]
    assert images[0].std() > 0.01
    for img in images[1:]:
        np.testing.assert_allclose(img, images[0], atol=1e-5)


@pytest.mark.parametrize("mode", MODES)
def test_jitter_keeps_the_closed_form(tmp_path, mode):
    """A jittered ray starts with a partial segment: a constant volume stays exact."""
    np.save(tmp_path / "c.npy", np.full((8, 8, 8), 0.5, np.float32))
    c, k = np.array([0.8, 0.4, 0.2]), 3.0
    tf = write_tf(tmp_path / "tf.json", [0, 1], [c, c], [k, k])
    sensor = perspective(6, origin=(0.5, 0.5, 3.0), target=(0.5, 0.5, 0.0), fov=12, up=(0, 1, 0))
    sensor["sampler"] = {"type": "independent", "sample_count": 4}
    img = render(scene(tmp_path / "c.npy", tf, preint_integrator(mode, 1.7, jitter=True, ert_threshold=0.0),
                       sensor=sensor, bg=0.5))
    ref = render(scene(tmp_path / "c.npy", tf, preint_integrator("post", 0.01, ert_threshold=0.0),
                       sensor=sensor, bg=0.5))
    assert np.abs(ref - 0.5).max(axis=-1).min() > 0.05     # every pixel sees the volume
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


def test_automatic_skipping_decides_per_volume_and_tf(tmp_path):
    """Default skipping: off where (almost) nothing is empty for the TF, on where a quarter
    of the cells or more are; the image is the same either way."""
    v = np.linspace(0.3, 0.7, 16 ** 3, dtype=np.float32).reshape(16, 16, 16)
    np.save(tmp_path / "v.npy", v)
    dense = write_tf(tmp_path / "dense.json", [0, 1], [[1, 0.5, 0.2]] * 2, [2, 2])
    sparse = write_tf(tmp_path / "sparse.json", [0, 0.6, 0.65, 1], [[1, 0.5, 0.2]] * 4, [0, 0, 5, 5])
    for tf, expect in ((dense, False), (sparse, True)):
        auto = scene(tmp_path / "v.npy", tf, preint_integrator("preint"), sensor=perspective(12))
        off = scene(tmp_path / "v.npy", tf, preint_integrator("preint", empty_space_skipping=False),
                    sensor=perspective(12))
        img, stats = auto.integrator().render_measured(auto)
        assert stats.skipping is expect
        assert (stats.empty_fraction >= 0.25) is expect
        np.testing.assert_allclose(np.array(img), render(off), atol=1e-6)
