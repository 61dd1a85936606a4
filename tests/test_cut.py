"""Cropping (the medium's crop) and clipping planes (the integrator's clip_planes), issue 26:
the volume exists only in the kept region; columns that never meet the cut are unchanged,
cut columns are background, oblique cuts match the fine-step reference restricted to the
region (numpy, its own interval arithmetic), shadows and gradients see the cut."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import extinction_scale_gradient, ortho_z, perspective, rel_rmse, render, scene, sun, write_tf
from preint import references

TF = dict(points=[0, 0.5, 1], color=[[0.1, 0.2, 1], [1, 0.5, 0.2], [1, 1, 1]], extinction=[0.5, 3, 8])


@pytest.fixture(scope="module")
def vol(tmp_path_factory):
    d = tmp_path_factory.mktemp("cut")
    rng = np.random.default_rng(1)
    np.save(d / "r.npy", rng.random((10, 12, 14)).astype(np.float32))
    return d / "r.npy", write_tf(d / "tf.json", **TF)


@pytest.mark.parametrize("segments", ["cubic", "cells", "even"])
def test_columns_beside_the_cut_are_unchanged_and_cut_ones_background(vol, segments):
    """A cut parallel to the view (x = 1/2, pixel centres off it): the kept half to 1e-6
    (bit for bit here), the other half the background; crop and the equivalent plane agree."""
    v, tf = vol
    sensor = ortho_z(res=16, half=0.5)
    make = lambda medium=None, **kw: render(scene(v, tf, {"type": "preint", "segments": segments, **kw},
                                                  sensor=sensor, bg=0.3, medium=medium))
    base, crop = make(), make({"crop": "0 0 0 0.5 1 1"})
    clip = make(clip_planes="-1 0 0 0.5")
    kept = np.arange(16) < 8                     # image column i sees x = (i + 0.5) / 16
    assert np.abs(crop[:, kept] - base[:, kept]).max() <= 1e-6
    assert np.abs(crop[:, ~kept] - 0.3).max() <= 1e-6
    np.testing.assert_array_equal(clip, crop)


@pytest.mark.parametrize("blend", ["composite", "mip"])
def test_oblique_cuts_match_the_reference(vol, blend):
    """A crop on three axes and two oblique planes, in perspective: the default render against
    the fine-step reference over the same region."""
    v, tf = vol
    sc = scene(v, tf, {"type": "preint", "blend": blend, "clip_planes": "1 1 0 -0.7  0 -1 2 0.1"},
               sensor=perspective(res=24), bg=0.3, medium={"crop": "0.1 0 0.2 0.9 0.85 1"})
    img = render(sc)
    if blend == "mip":
        ref = references.blend_image(sc, "mip", 1 / 64)
    else:
        ref = references.fine_step_image(sc, 1 / 64).image
    assert rel_rmse(img, ref) < 2e-3
    whole = render(scene(v, tf, {"type": "preint", "blend": blend}, sensor=perspective(res=24), bg=0.3))
    assert rel_rmse(whole, img) > 0.05                       # the cut shows


def test_shadows_see_the_cut(vol, tmp_path):
    """Single scattering with a sun shining along +x: cutting away x < 1/2 removes the part
    that shadows the kept one, which brightens (every kept pixel), by shadow rays and by the
    light-transmittance grid alike (to 2 %, as without a cut); cut columns: background."""
    v, _ = vol
    tf = write_tf(tmp_path / "albedo.json", **TF)
    import json
    d = json.loads(open(tf).read())
    d["albedo"] = [0.9, 0.9, 0.9]
    (tmp_path / "albedo.json").write_text(json.dumps(d))

    def lit(shadows, **kw):
        return render(scene(v, tmp_path / "albedo.json", {"type": "preint", "scattering": "single", "shadows": shadows,
                                                           "emission": False, **kw},
                            sensor=ortho_z(res=16, half=0.5), bg=0.0, emitters=sun([1, 0, 0], 3.0)))
    kept = np.arange(16) >= 8
    for shadows in ("rays", "grid"):
        cut, base = lit(shadows, clip_planes="1 0 0 -0.5"), lit(shadows)   # keep x >= 1/2
        assert np.abs(cut[:, ~kept]).max() <= 1e-6
        assert np.all(cut[:, kept].sum(axis=-1) > base[:, kept].sum(axis=-1) * 1.05)
    assert rel_rmse(lit("grid", clip_planes="1 0 0 -0.5"), lit("rays", clip_planes="1 0 0 -0.5")) < 0.02


def test_gradients_keep_working_with_a_crop(vol):
    v, tf = vol
    sc = scene(v, tf, {"type": "preint", "table_size": 64, "segments": "even"}, sensor=perspective(res=12),
               medium={"crop": "0 0.2 0 1 1 0.7"})
    ad, fd = extinction_scale_gradient(sc)
    assert ad == pytest.approx(fd, rel=0.02)


@pytest.mark.parametrize("where, props, message", [
    ("medium", {"crop": "0 0 0 1.5 1 1"}, "crop: needs 0 <= x0 < x1 <= 1"),
    ("medium", {"crop": "0.5 0 0 0.5 1 1"}, "crop: needs 0 <= x0 < x1 <= 1"),
    ("medium", {"crop": "0 0 0 1 1"}, "crop: expected 6 numbers"),
    ("integrator", {"clip_planes": "0 0 0 1"}, "clip_planes: plane 0 has a zero normal"),
    ("integrator", {"clip_planes": " ".join(["1 0 0 0"] * 7)}, "clip_planes: expected 4 numbers per plane, 1 to 6"),
    ("integrator", {"clip_planes": "1 0 0"}, "clip_planes: expected 4 numbers per plane"),
    ("integrator", {"clip_planes": "1 nan 0 0"}, "clip_planes: plane 0"),
])
def test_bad_cuts(vol, where, props, message):
    from preint_cli import error_message
    v, tf = vol
    with pytest.raises(Exception) as e:
        if where == "medium":
            mi.load_dict({"type": "tfmedium", "filename": str(v), "transfer_function": str(tf), **props})
        else:
            mi.load_dict({"type": "preint", **props})
    assert message in error_message(e.value), error_message(e.value)
