"""s linear along the view: the full table must match a 1-D quadrature of the model at any step."""
import numpy as np
import pytest

from helpers import ortho_z, preint_integrator, render, scene, write_tf
from preint.tf import TransferFunction

N, BG = 32, 0.25
# A comb of narrow peaks of different colours, zero extinction near both ends of the ramp.
PTS = [0.0, 0.15, 0.18, 0.21, 0.33, 0.36, 0.39, 0.51, 0.54, 0.57, 0.69, 0.72, 0.75, 1.0]
COL = [[0, 0, 0], [1, 0.1, 0.1], [1, 0.1, 0.1], [1, 0.1, 0.1], [0.1, 0.3, 1], [0.1, 0.3, 1],
       [0.1, 0.3, 1], [1, 0.9, 0.1], [1, 0.9, 0.1], [1, 0.9, 0.1], [0.2, 1, 0.3], [0.2, 1, 0.3],
       [0.2, 1, 0.3], [0, 0, 0]]
KAP = [0, 0, 25, 0, 0, 25, 0, 0, 25, 0, 0, 25, 0, 0]


def quadrature(tf, flip, m=200000):
    """I along a ray parallel to z of a volume whose s is linear between voxel centres."""
    lam = (np.arange(m) + 0.5) / m                     # world distance from the entry face
    z = 1.0 - lam if not flip else lam                 # camera looks down -z (or up +z)
    s = np.interp(z, (np.arange(N) + 0.5) / N, np.linspace(0, 1, N))  # clamped at the border
    kappa, c = tf(s)
    tau = np.cumsum(kappa) / m
    T_before = np.exp(-(tau - kappa / m))
    alpha = 1 - np.exp(-kappa / m)
    return (T_before[:, None] * c * alpha[:, None]).sum(0) + np.exp(-tau[-1]) * BG


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("ramp")
    ramp = np.broadcast_to(np.linspace(0, 1, N, dtype=np.float32)[:, None, None], (N, N, N)).copy()
    np.save(d / "ramp.npy", ramp)
    tf_path = write_tf(d / "comb.json", PTS, COL, KAP)
    tf = TransferFunction(PTS, COL, KAP)
    return d / "ramp.npy", tf_path, {flip: quadrature(tf, flip) for flip in (False, True)}


def pixel(setup, mode, step, flip=False, table_size=1024):
    vol, tf, _ = setup
    img = render(scene(vol, tf, preint_integrator(mode, step, table_size=table_size, ert_threshold=0.0),
                       sensor=ortho_z(4, flip=flip), bg=BG))
    assert np.ptp(img, axis=(0, 1)).max() < 1e-4  # every ray sees the same 1-D field
    return img[1, 1]


@pytest.mark.parametrize("step", [1.0, 4.0, 2.7])
@pytest.mark.parametrize("flip", [False, True])
def test_full_table_matches_quadrature(setup, step, flip):
    ref = setup[2][flip]
    got = pixel(setup, "preint", step, flip)
    np.testing.assert_allclose(got, ref, rtol=0.01, atol=1e-3)


def test_post_at_four_voxels_does_not(setup):
    ref = setup[2][False]
    got = pixel(setup, "post", 4.0)
    assert np.abs(got - ref).max() > 0.05 * np.abs(ref).max()


def test_table_axis_order_front_then_back(setup):
    """Looking down -z the ray meets s = 1 first, looking up +z s = 0 first: the
    two answers differ (asymmetric comb), and each matches its own quadrature."""
    down, up = setup[2][False], setup[2][True]
    assert np.abs(down - up).max() > 0.05
    np.testing.assert_allclose(pixel(setup, "preint", 4.0, flip=True), up, rtol=0.01, atol=1e-3)
    np.testing.assert_allclose(pixel(setup, "preint", 4.0, flip=False), down, rtol=0.01, atol=1e-3)


@pytest.mark.parametrize("mode,order", [("post", 1), ("preint_nosa", 1), ("preint_1d", 1)])
def test_every_mode_converges_on_the_ramp(setup, mode, order):
    """Error falls at least as fast as its order once the step resolves the peaks
    (``preint`` is exact here at every step: see above)."""
    ref = setup[2][False]
    steps = (0.5, 0.25, 0.125, 0.0625)
    err = np.array([np.abs(pixel(setup, mode, st) - ref).max() for st in steps])
    assert err[-1] < 0.015
    assert err[-1] < err[0] * (steps[-1] / steps[0]) ** order * 1.5
