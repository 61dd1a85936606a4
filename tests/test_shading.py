"""Gradient shading (``shading="phong"``): closed forms on a ramp, ambient-only equality,
and convergence of the shaded modes to a shaded fine-step reference."""
import numpy as np
import pytest

from helpers import MODES, preint_integrator, render, scene, sun, write_tf
import mitsuba as mi

T4 = mi.ScalarTransform4f
N, BG = 24, 0.2
# zero extinction near both ends: the border slabs, where the clamped field has no gradient,
# emit nothing, and no segment that touches them does either
PTS = [0.0, 0.1, 0.2, 0.35, 0.5, 0.65, 0.8, 0.9, 1.0]
COL = [[0, 0, 0], [0, 0, 0], [1, 0.3, 0.1], [0.2, 0.5, 1], [1, 0.9, 0.2], [0.3, 1, 0.4], [0.8, 0.8, 0.8], [0, 0, 0], [0, 0, 0]]
KAP = [0, 0, 6, 1, 9, 2, 7, 0, 0]
VIEW = np.array([-1.5, 1.0, -3.0]) / np.linalg.norm([-1.5, 1.0, -3.0])      # the rays' direction
LIGHT = np.array([0.3, -0.6, -1.0]) / np.linalg.norm([0.3, -0.6, -1.0])     # where the light travels
E = 1.7


def ortho(res=6):
    c = np.array([0.5, 0.5, 0.5])
    return {"type": "orthographic", "to_world": T4().look_at(origin=(c - 3 * VIEW).tolist(), target=c.tolist(),
                                                             up=[0, 0, 1]) @ T4().scale([0.45, 0.45, 1]),
            "sampler": {"type": "stratified", "sample_count": 1, "jitter": False},
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}, "pixel_format": "rgb"}}


def ramp_scene(folder, mode, step, tf="tf.json", light=True, **kw):
    kw.setdefault("segments", "cells")      # the same segments lit and unlit (the defaults differ)
    return scene(folder / "ramp.npy", folder / tf, preint_integrator(mode, step, ert_threshold=0.0, **kw),
                 sensor=ortho(), bg=BG, emitters=sun(LIGHT, E) if light else None)


@pytest.fixture(scope="module")
def ramp(tmp_path_factory):
    d = tmp_path_factory.mktemp("shade")
    z = np.linspace(0, 1, N, dtype=np.float32)            # s rises with z: the normal is +z
    np.save(d / "ramp.npy", np.broadcast_to(z[:, None, None], (N, N, N)).copy())
    write_tf(d / "tf.json", PTS, COL, KAP)
    write_tf(d / "white.json", PTS, [[1, 1, 1]] * len(PTS), KAP)
    return d


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("step", [0.5, 2.0])
def test_ramp_under_a_directional_light_is_the_closed_form(ramp, mode, step):
    """The shading model factors, in every mode at any step: a constant normal n = +z
    (facing the viewer), light l = -direction, view v = -ray:
    I = (ka + kd E n.l) (I_0 - T L_bg) + ks E (n.h)^p (I_white - T L_bg) + T L_bg, with I_0
    the mode's unshaded image and I_white that of the same TF in white (its opacity-weighted
    emission).  The next test takes I_0, I_white and T from the numpy quadrature instead."""
    ka, kd, ks, p = 0.15, 0.6, 0.3, 12.0
    lit = render(ramp_scene(ramp, mode, step, shading="phong", ambient=ka, diffuse=kd, specular=ks, specular_power=p))
    plain = render(ramp_scene(ramp, mode, step))
    white = render(ramp_scene(ramp, mode, step, tf="white.json"))
    opacity = render(ramp_scene(ramp, mode, step, tf="white.json", emission=False))      # T L_bg
    n, l, v = np.array([0, 0, 1.0]), -LIGHT, -VIEW
    h = (l + v) / np.linalg.norm(l + v)
    expected = (ka + kd * E * max(n @ l, 0)) * (plain - opacity) + ks * E * max(n @ h, 0) ** p * (white - opacity) + opacity
    assert np.abs(plain - opacity).max() > 0.05                      # the volume shows
    np.testing.assert_allclose(lit, expected, atol=2e-4)


PHONG = (0.15, 0.6, 0.3, 12.0)


def closed_form(I_0, I_white, T_bg):
    ka, kd, ks, p = PHONG
    n, l, v = np.array([0, 0, 1.0]), -LIGHT, -VIEW
    h = (l + v) / np.linalg.norm(l + v)
    return (ka + kd * E * max(n @ l, 0)) * (I_0 - T_bg) + ks * E * max(n @ h, 0) ** p * (I_white - T_bg) + T_bg


@pytest.mark.parametrize("step", [0.5, 2.0])
def test_ramp_lit_against_the_quadrature(ramp, step):
    """The closed form with I_0, I_white and T from the fine-step numpy quadrature (1/64
    voxel, independent of the renderer): ``preint`` (the exact TF on cell segments, along
    which s is linear on the ramp: exact) renders it to 2e-4 at both steps, and the shaded
    quadrature itself (its own central-difference gradient and light) agrees with it."""
    from preint import references
    lights = [{"type": "directional", "direction": LIGHT.tolist(), "irradiance": [E] * 3}]
    ref = lambda tf, **kw: references.fine_step_image(ramp_scene(ramp, "preint", step, tf=tf), 1 / 64, **kw)
    plain, white = ref("tf.json"), ref("white.json")
    T_bg = plain.T[..., None] * BG
    expected = closed_form(plain.image, white.image, T_bg)
    assert np.abs(plain.image - T_bg).max() > 0.05                         # the volume shows
    shaded = ref("tf.json", shading=(PHONG, lights)).image
    np.testing.assert_allclose(shaded, expected, atol=1e-3)
    ka, kd, ks, p = PHONG
    lit = render(ramp_scene(ramp, "preint", step, shading="phong", ambient=ka, diffuse=kd, specular=ks, specular_power=p))
    np.testing.assert_allclose(lit, expected, atol=2e-4)


@pytest.mark.parametrize("mode", ["post", "preint"])
def test_closed_form_in_mono_too(ramp, mode, variant):
    """Mono variants: the same model on luminance (the lights' and the TF's)."""
    lit = render(ramp_scene(ramp, mode, 1.0, shading="phong", specular=0.0))
    plain, opacity = render(ramp_scene(ramp, mode, 1.0)), render(ramp_scene(ramp, mode, 1.0, tf="white.json", emission=False))
    factor = 0.1 + 0.7 * E * max(-LIGHT @ np.array([0, 0, 1.0]), 0)
    np.testing.assert_allclose(lit, factor * (plain - opacity) + opacity, atol=2e-4)


@pytest.mark.parametrize("mode", MODES)
def test_ambient_only_equals_unshaded(ramp, mode):
    a = render(ramp_scene(ramp, mode, 1.0, shading="phong", ambient=1.0, diffuse=0.0, specular=0.0))
    np.testing.assert_array_equal(a, render(ramp_scene(ramp, mode, 1.0)))


def test_no_light_leaves_the_ambient_term(ramp):
    a = render(ramp_scene(ramp, "preint", 1.0, light=False, shading="phong", ambient=0.4))
    plain, opacity = render(ramp_scene(ramp, "preint", 1.0)), render(ramp_scene(ramp, "preint", 1.0, tf="white.json", emission=False))
    np.testing.assert_allclose(a, 0.4 * (plain - opacity) + opacity, atol=1e-6)


@pytest.mark.parametrize("prop,value,match", [("shading", "gouraud", "shading: unknown model 'gouraud'"),
                                              ("diffuse", -1.0, "diffuse"), ("specular_power", float("nan"), "specular_power")])
def test_bad_shading_input(ramp, prop, value, match):
    with pytest.raises(Exception, match=match):
        ramp_scene(ramp, "preint", 1.0, **{"shading": "phong", prop: value})


# -- convergence to the shaded fine-step reference (numpy, its own gradient and lights) -----
LIGHTS = [{"type": "directional", "direction": [0.4, 0.7, -0.6], "irradiance": [1.2, 1.1, 0.9]},
          {"type": "point", "position": [1.4, -0.6, 1.5], "intensity": [2.0, 2.2, 2.5]}]
COEFFS = (0.1, 0.7, 0.2, 10.0)        # VTK's defaults


@pytest.fixture(scope="module")
def ml(tmp_path_factory):
    from preint import synthetic
    d = tmp_path_factory.mktemp("ml_shade")
    np.save(d / "ml.npy", synthetic.marschner_lobb(24))
    write_tf(d / "tf.json", [0, 0.3, 0.45, 0.6, 0.8, 1.0],
             [[0, 0, 0], [0.9, 0.3, 0.1], [1, 0.8, 0.2], [0.2, 0.6, 1], [1, 1, 1], [1, 1, 1]], [0, 2, 8, 3, 12, 12])
    return d


def ml_scene(folder, mode, step, **kw):
    from helpers import perspective
    emitters = {"sun": {"type": "directional", "direction": LIGHTS[0]["direction"],
                        "irradiance": {"type": "rgb", "value": LIGHTS[0]["irradiance"]}},
                "lamp": {"type": "point", "position": LIGHTS[1]["position"],
                         "intensity": {"type": "rgb", "value": LIGHTS[1]["intensity"]}}}
    return mi.load_dict({"type": "scene", "integrator": preint_integrator(mode, step, ert_threshold=0.0, **kw),
                         "sensor": dict(perspective(12)),
                         "env": {"type": "constant", "radiance": {"type": "rgb", "value": [0.3] * 3}},
                         "cube": {"type": "cube", "to_world": T4().translate([0.5] * 3) @ T4().scale(0.5),
                                  "bsdf": {"type": "null"},
                                  "interior": {"type": "tfmedium", "filename": str(folder / "ml.npy"),
                                               "transfer_function": str(folder / "tf.json")}}, **emitters})


@pytest.fixture(scope="module")
def shaded_references(ml):
    from preint import references, tables
    from helpers import medium_of
    sc = ml_scene(ml, "post", 1.0)
    ref = references.fine_step_image(sc, 1 / 64, shading=(COEFFS, LIGHTS)).image
    tf_tab = tables.get_table("tf", medium_of(sc).tf, 256)
    ref_pre = references.fine_step_image(sc, 1 / 64, field="preclassified", tf_table=tf_tab,
                                         shading=(COEFFS, LIGHTS)).image
    return ref, ref_pre


@pytest.mark.parametrize("mode", MODES)
def test_shaded_modes_converge_to_the_shaded_reference(ml, shaded_references, mode):
    from helpers import rel_rmse
    ref = shaded_references[1] if mode == "pre" else shaded_references[0]
    # post, pre (lighting at the front sample) and preint_nosa converge at first order
    steps = (0.5, 0.125, 0.03125) if mode in ("post", "pre", "preint_nosa") else (2.0, 0.5, 0.125)
    err = [rel_rmse(render(ml_scene(ml, mode, st, shading="phong")), ref) for st in steps]
    assert err[2] < 0.01 and err[2] < 0.5 * err[0], err


@pytest.mark.parametrize("step,factor", [(1.0, 0.6), (0.5, 0.4)])
def test_shaded_preint_beats_shaded_post(ml, shaded_references, step, factor):
    """Interpolated pre-integrated lighting converges at second order, per-sample shading
    at first (measured: 0.031 against 0.059 at one voxel, 0.0094 against 0.028 at half)."""
    from helpers import rel_rmse
    e = {m: rel_rmse(render(ml_scene(ml, m, step, shading="phong")), shaded_references[0]) for m in ("post", "preint")}
    assert e["preint"] < factor * e["post"], e
