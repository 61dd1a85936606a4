"""Bad input gets a clear error naming the property or file, before any work starts."""
import json
import subprocess
import sys

import mitsuba as mi
import numpy as np
import pytest

from helpers import preint_integrator, scene, write_tf

PY = sys.executable


@pytest.fixture
def good(tmp_path):
    np.save(tmp_path / "v.npy", np.full((4, 4, 4), 0.5, np.float32))
    return tmp_path / "v.npy", write_tf(tmp_path / "tf.json", [0, 1], [[1, 1, 1]] * 2, [1, 1])


def raises(match, vol, tf, integ=None, **medium):
    with pytest.raises(Exception, match=match):
        scene(vol, tf, integ or preint_integrator("preint"), medium=medium)


def test_integrator_properties(good):
    vol, tf = good
    raises(r"classification: unknown mode 'bogus'", vol, tf, preint_integrator("bogus"))
    raises(r"step_size: must be > 0", vol, tf, preint_integrator("post", 0.0))
    raises(r"step_size: must be > 0", vol, tf, preint_integrator("post", -1.0))
    raises(r"table_size: needs at least 2", vol, tf, preint_integrator("post", table_size=1))
    raises(r"ert_threshold", vol, tf, preint_integrator("post", ert_threshold=1.5))
    raises(r"table_size: the full 2-D table at 4096\^2 needs 256 MiB.*preint_1d", vol, tf,
           preint_integrator("preint", table_size=4096, max_table_mib=64))


def test_macro_grid_too_fine(good, monkeypatch):
    """A macro grid over its cell limit is refused at render start, naming macro_cell."""
    from preint.macrogrid import MacroGrid
    vol, tf = good
    monkeypatch.setattr(MacroGrid, "MAX_CELLS", 20)
    raises(r"macro_cell", vol, tf, preint_integrator("post", macro_cell=0))   # < 1 voxel
    sc = scene(vol, tf, preint_integrator("post", macro_cell=1))             # 3^3 cells > 20
    with pytest.raises(Exception) as info:      # Mitsuba wraps it: look down the chain
        mi.render(sc)
    e = info.value
    while e is not None and type(e).__name__ != "PreintError":
        e = e.__cause__ or e.__context__
    assert e is not None and "macro_cell: cells of (1, 1, 1) voxels make a grid of 3 x 3 x 3" in str(e)
    mi.render(scene(vol, tf, preint_integrator("post", macro_cell=2)))       # 2^3 cells fit


def test_volume_files(good, tmp_path):
    _, tf = good
    raises(r"filename: file not found", tmp_path / "missing.npy", tf)
    np.save(tmp_path / "flat.npy", np.zeros((4, 4), np.float32))
    raises(r"filename: .*flat.npy is not a 3-D volume", tmp_path / "flat.npy", tf)
    bad = np.full((4, 4, 4), 0.5, np.float32)
    bad[1, 2, 3] = np.nan
    np.save(tmp_path / "nan.npy", bad)
    raises(r"filename: .*nan.npy has 1 NaN or infinite voxel", tmp_path / "nan.npy", tf)
    (tmp_path / "junk.nrrd").write_bytes(b"not a nrrd file")
    raises(r"filename: cannot read volume .*junk.nrrd", tmp_path / "junk.nrrd", tf)


@pytest.mark.parametrize("content,match", [
    ("{not json", r"malformed JSON"),
    (json.dumps({"points": [0, 1], "color": [[1, 1, 1]] * 2}), r"missing key.*'extinction'"),
    (json.dumps({"points": [0.5, 0.2], "color": [[1, 1, 1]] * 2, "extinction": [1, 1]}),
     r"'points' must be strictly increasing"),
    (json.dumps({"points": [], "color": [], "extinction": []}), r"non-empty"),
    (json.dumps({"points": [0, 1], "color": [[1, 1, 1]] * 2, "extinction": [1]}),
     r"'extinction' has 1 entries, but 'points' has 2 entries"),
    (json.dumps({"points": [0, 1], "color": [[1, 1, 1]] * 2, "extinction": [1, -2]}),
     r"'extinction' must be >= 0"),
    (json.dumps({"points": [0, 1], "color": [[1, 1, 2], [1, 1, 1]], "extinction": [1, 1]}),
     r"'color' must lie in \[0, 1\]"),
])
def test_transfer_function_files(good, tmp_path, content, match):
    vol, _ = good
    (tmp_path / "bad.json").write_text(content)
    raises(r"transfer_function .*bad.json: .*" + match if "JSON" not in match
           else r"transfer_function: malformed JSON in .*bad.json", vol, tmp_path / "bad.json")


def test_missing_tf_file(good, tmp_path):
    vol, _ = good
    raises(r"transfer_function: file not found", vol, tmp_path / "nope.json")


def test_preint_check_raises_outside_the_custom_op():
    """Issue 25: mi.render(scene, params) wraps our errors in Dr.Jit's custom op; preint.check
    raises the same one line itself, and names two tfmedium cubes that Mitsuba merged."""
    import preint
    from helpers import UNIT_CUBE, ortho_z
    T = mi.ScalarTransform4f
    med = {"type": "tfmedium", "data": mi.TensorXf(np.full((4, 4, 4), 0.5, np.float32)),
           "tf_points": mi.TensorXf([0.0, 1.0]), "tf_color": mi.TensorXf(np.ones((2, 3), np.float32)),
           "tf_extinction": mi.TensorXf([1.0, 1.0])}
    cube = lambda at: {"type": "cube", "to_world": T().translate(at) @ UNIT_CUBE, "bsdf": {"type": "null"},
                       "interior": dict(med)}
    sc = mi.load_dict({"type": "scene", "integrator": {"type": "preint"}, "sensor": ortho_z(),
                       "a": cube([0, 0, 0])})
    preint.check(sc, mi.traverse(sc))
    with pytest.raises(preint.PreintError, match=r"^spp: 2097152 samples per pixel, over 1048576$"):
        preint.check(sc, spp=1 << 21)
    two = mi.load_dict({"type": "scene", "integrator": {"type": "preint"}, "sensor": ortho_z(),
                        "a": cube([0, 0, 0]), "b": cube([3, 0, 0])})
    with pytest.raises(preint.PreintError, match=r"needs exactly one tfmedium \(found 2 cubes holding tfmediums "
                                                  r"of the same properties, which Mitsuba merged into one mesh\)"):
        preint.check(two)


def test_scene_without_tfmedium():
    sc = mi.load_dict({"type": "scene", "integrator": {"type": "preint"},
                       "sensor": {"type": "orthographic", "film": {"type": "hdrfilm", "width": 2, "height": 2}}})
    with pytest.raises(Exception) as info:
        mi.render(sc)
    # mi.render wraps it; the cause says what is wrong
    assert "exactly one tfmedium (found 0)" in str(info.value.__cause__)


@pytest.mark.parametrize("setup,match", [
    ("", "no Mitsuba variant is set"),
    ("mi.set_variant('scalar_rgb');", "variant 'scalar_rgb' is scalar"),
])
def test_import_needs_a_vector_variant(setup, match):
    r = subprocess.run([PY, "-c", f"import mitsuba as mi; {setup} import preint"],
                       capture_output=True, text=True)
    assert r.returncode != 0 and match in r.stderr


def test_import_never_sets_a_variant():
    r = subprocess.run([PY, "-c", "import mitsuba as mi; mi.set_variant('llvm_ad_mono'); import preint;"
                        "print(mi.variant())"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "llvm_ad_mono"


def test_cube_must_cover_the_medium(good):
    """A cube placed elsewhere than the medium's box would make volpath and preint disagree."""
    vol, tf = good
    from helpers import T
    sc = mi.load_dict({"type": "scene", "integrator": {"type": "preint"},
                       "sensor": {"type": "orthographic", "film": {"type": "hdrfilm", "width": 2, "height": 2}},
                       "cube": {"type": "cube", "to_world": T().scale(0.5) @ T().translate([0.5, 0.5, 0.5]),
                                "bsdf": {"type": "null"},
                                "interior": {"type": "tfmedium", "filename": str(vol), "transfer_function": str(tf)}}})
    with pytest.raises(Exception) as info:
        mi.render(sc)
    assert "the shape holding the tfmedium spans [-0.25..0.75" in str(info.value.__cause__)


NAN = float("nan")


@pytest.mark.parametrize("case, message", [
    (dict(emitters={"sun": {"type": "directional", "direction": [0, 0, NAN]}}),
     "sun: to_world has NaN or infinite entries (a zero or NaN direction or position)"),
    (dict(emitters={"sun": {"type": "directional", "direction": [0, 0, 0]}}),
     "sun: to_world has NaN or infinite entries"),
    (dict(emitters={"lamp": {"type": "point", "position": [0, NAN, 0]}}), "lamp: position must be finite, got 0 nan 0"),
    (dict(sensor="fov"), "sensor: x_fov must lie in (0, 180) degrees, got nan"),
    (dict(sensor="tiny"), "sensor: to_world scales by 1e-30, outside 1e-15..1e15"),
    (dict(medium={"phase": {"type": "hg", "g": NAN}}, integrator=dict(scattering="single"),
          emitters={"sun": {"type": "directional", "direction": [0, 0, -1]}}),
     "phase: HGPhaseFunction's g must lie in (-1, 1), got nan"),
    (dict(medium={"to_world": mi.ScalarTransform4f().scale(1e30)}), "(a voxel edge of 1.25e+29 world units: lower the "
                                                                    "extinction, or to_world's scale)"),
])
def test_lights_cameras_and_phases_are_named(tmp_path, case, message):
    """Issue 28: a NaN or zero light direction, a NaN position, a NaN fov, a 1e-30 camera
    scale, a NaN HG g were refused by the generic NaN-image guard or blamed on look_at's up
    vector; a 1e30 medium scale on the TF alone."""
    import preint
    from helpers import ortho_z, perspective
    T = mi.ScalarTransform4f
    vol, tf = tmp_path / "v.npy", tmp_path / "tf.json"
    np.save(vol, np.full((8, 8, 8), 0.5, np.float32))
    write_tf(tf, [0, 1], [[1, 1, 1], [1, 1, 1]], [1, 2])
    sensor = {"fov": perspective(fov=NAN), None: None}.get(case.get("sensor"))
    if case.get("sensor") == "tiny":
        sensor = ortho_z()
        sensor["to_world"] = sensor["to_world"] @ T().scale(1e-30)
    from preint_cli import error_message
    with pytest.raises(Exception) as e:      # at load (the medium's) or at the check
        sc = scene(vol, tf, preint_integrator("preint", shading="phong" if "emitters" in case and "integrator" not in case
                                              else "none", **case.get("integrator", {})),
                   sensor=sensor, emitters=case.get("emitters"), medium=case.get("medium"))
        preint.check(sc)
    assert message in error_message(e.value), error_message(e.value)


def test_shapes_and_crops_are_named_as_they_are():
    """Issue 28: tf_extinction of shape (4, 1) said 'has 4 entries but tf_points has 4';
    crop_width 0 was reported as the film's size."""
    import preint
    from preint_cli import error_message
    from helpers import ortho_z
    pts, col = mi.TensorXf(np.array([0, 0.3, 0.6, 1], np.float32)), mi.TensorXf(np.ones((4, 3), np.float32))
    with pytest.raises(Exception) as e:
        mi.load_dict({"type": "tfmedium", "data": mi.TensorXf(np.full((4, 4, 4), 0.5, np.float32)), "tf_points": pts,
                      "tf_color": col, "tf_extinction": mi.TensorXf(np.ones((4, 1), np.float32))})
    assert error_message(e.value) == ("tf_extinction: has shape [4, 1], but tf_points has 4 entries (one extinction "
                                      "per point, a flat list)")
    sensor = ortho_z()
    sensor["film"]["crop_width"] = 0
    sc = mi.load_dict({"type": "scene", "integrator": {"type": "preint"}, "sensor": sensor,
                       "cube": {"type": "cube", "bsdf": {"type": "null"}, "to_world": mi.ScalarTransform4f().translate(
                           [0.5, 0.5, 0.5]) @ mi.ScalarTransform4f().scale(0.5), "interior": {
                           "type": "tfmedium", "data": mi.TensorXf(np.full((4, 4, 4), 0.5, np.float32)),
                           "tf_points": pts, "tf_color": col, "tf_extinction": mi.TensorXf(np.ones(4, np.float32))}}})
    with pytest.raises(preint.PreintError, match=r"^film: crop_width x crop_height is 0 x 8 pixels; each must be >= 1$"):
        preint.check(sc)
