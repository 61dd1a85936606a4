"""Every mode converges to the fine-step quadrature (numpy) as the step shrinks, and
every mode's opacity agrees with Mitsuba's own volpath (delta tracking)."""
import numpy as np
import pytest

from helpers import (MODES, medium_of, perspective, preint_integrator, reference_image, rel_rmse,
                     render, scene, write_tf)
from preint import synthetic, tables

SMOOTH = dict(points=[0, 0.3, 0.45, 0.6, 0.8, 1.0],
              color=[[0, 0, 0], [0.9, 0.3, 0.1], [1, 0.8, 0.2], [0.2, 0.6, 1], [1, 1, 1], [1, 1, 1]],
              extinction=[0, 2, 8, 3, 12, 12])


@pytest.fixture(scope="module")
def ml(tmp_path_factory):
    d = tmp_path_factory.mktemp("ml")
    np.save(d / "ml.npy", synthetic.marschner_lobb(24))
    tf = write_tf(d / "smooth.json", **SMOOTH)
    black = write_tf(d / "black.json", SMOOTH["points"], [[0, 0, 0]] * 6, SMOOTH["extinction"])
    return d / "ml.npy", tf, black


def ml_scene(ml, mode, step, tf=None, **kw):
    vol, tf_smooth, _ = ml
    return scene(vol, tf or tf_smooth, preint_integrator(mode, step, ert_threshold=0.0, **kw),
                 sensor=perspective(12), bg=0.3)


@pytest.fixture(scope="module")
def references(ml):
    sc = ml_scene(ml, "post", 1.0)
    ref, _ = reference_image(sc, 1 / 64)
    tf_tab = tables.get_table("tf", medium_of(sc).tf, 256)
    ref_pre, _ = reference_image(sc, 1 / 64, field="preclassified", tf_table=tf_tab)
    return ref, ref_pre


def test_fine_step_reference_has_converged(ml, references):
    coarser, _ = reference_image(ml_scene(ml, "post", 1.0), 1 / 16)
    assert rel_rmse(coarser, references[0]) < 1e-3


@pytest.mark.parametrize("mode", MODES)
def test_converges_to_fine_step_reference(ml, references, mode):
    # Pre-classification interpolates classified voxels: its limit is that model's integral.
    ref = references[1] if mode == "pre" else references[0]
    # preint_nosa is first order (no self-attenuation inside a segment): smaller steps.
    steps = (0.5, 0.125, 0.03125) if mode == "preint_nosa" else (2.0, 0.5, 0.125)
    err = [rel_rmse(render(ml_scene(ml, mode, st)), ref) for st in steps]
    assert err[2] < 0.01, err
    # (the default, the exact TF on cubic pieces, is at float32's floor from the largest step)
    assert err[2] < err[0] or max(err) < 1e-5, err


def test_same_image_for_a_tf_linear_in_s(tmp_path):
    """With kappa linear and c constant over the data, kappa(s(x)) = trilinear kappa:
    all five modes converge to one image."""
    np.save(tmp_path / "ml.npy", synthetic.marschner_lobb(16))
    tf = write_tf(tmp_path / "lin.json", [0, 1], [[0.9, 0.5, 0.2]] * 2, [0, 6])
    imgs = {m: render(scene(tmp_path / "ml.npy", tf,
                            preint_integrator(m, 1 / 64 if m == "preint_nosa" else 0.125,
                                              ert_threshold=0.0),
                            sensor=perspective(8), bg=0.3)) for m in MODES}
    for m in MODES:
        assert rel_rmse(imgs[m], imgs["post"]) < 3e-3, m


@pytest.fixture(scope="module")
def volpath_T(ml):
    """Transmittance from Mitsuba's volpath on the same scene (black TF, L_bg = 1)."""
    vol, _, black = ml
    spp = 1024
    sc = scene(vol, black, {"type": "volpath", "max_depth": -1}, sensor=perspective(12), bg=1.0)
    return render(sc, spp=spp)[..., 0], spp


@pytest.mark.parametrize("mode", MODES)
def test_opacity_against_volpath(ml, volpath_T, mode):
    T_vp, spp = volpath_T
    vol, _, black = ml
    # The same pixel footprint as volpath (many jittered rays), a fine step.
    sc = scene(vol, black, preint_integrator(mode, 0.25, ert_threshold=0.0), bg=1.0,
               sensor=dict(perspective(12), sampler={"type": "independent", "sample_count": 1024}))
    T = render(sc)[..., 0]
    # volpath's estimate per path is 0 or 1: binomial noise around the true T (ours is
    # the far better estimate of it; floored so a pixel with T ~ 0 still has a scale).
    p = np.clip(T, 1.0 / spp, 1.0 - 1.0 / spp)
    sigma = np.sqrt(p * (1 - p) / spp)
    z = (T - T_vp) / sigma
    assert np.mean(z ** 2) < 2.0, np.mean(z ** 2)    # chi^2 per pixel ~ 1 for pure noise
    assert np.abs(z).max() < 5.0
    assert abs(np.mean(T - T_vp)) < 3 * np.sqrt(np.mean(sigma ** 2) / T.size) + 2e-3
