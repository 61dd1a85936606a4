"""Scene builders and camera rays shared by the tests."""

import mitsuba as mi
import numpy as np

from preint import classify, references
from preint.tf import TransferFunction
from preint.metrics import rel_rmse  # noqa: F401  (re-exported for the tests)

T = mi.ScalarTransform4f
UNIT_CUBE = T().translate([0.5, 0.5, 0.5]) @ T().scale(0.5)
#: every classification, from the registry (a new mode is tested by what iterates over it)
MODES = tuple(classify.MODES)
#: the two ways through the renderer a closed form is checked on: what a user who sets
#: nothing gets (the exact TF, cubic pieces) and the tables with even segments (the slides'
#: setting, whose last, partial segment is rescaled)
PATHS = {"defaults": {}, "table/even": {"tf_eval": "table", "segments": "even"}}


def write_tf(path, points, color, extinction):
    return TransferFunction(points, color, extinction).save(path)


def sun(direction, irradiance):
    """A directional light (the lighting tests' one light)."""
    return {"sun": {"type": "directional", "direction": [float(v) for v in direction], "irradiance": {"type": "rgb", "value": [irradiance] * 3}}}


def ortho_z(res=8, half=0.4, flip=False, center=(0.5, 0.5)):
    """Orthographic camera looking down -z (or +z with flip) through the unit cube."""
    cx, cy = center
    z0, z1 = (-2.0, 0.0) if flip else (3.0, 0.0)
    return {"type": "orthographic",
            "to_world": T().look_at(origin=[cx, cy, z0], target=[cx, cy, z1], up=[0, 1, 0])
            @ T().scale([half, half, 1]),
            "sampler": {"type": "stratified", "sample_count": 1, "jitter": False},
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"},
                     "pixel_format": "rgb"}}


def perspective(res=16, origin=(1.6, -1.2, 2.0), target=(0.5, 0.5, 0.5), fov=35, up=(0, 0, 1)):
    return {"type": "perspective", "fov": fov,
            "to_world": T().look_at(origin=list(origin), target=list(target), up=list(up)),
            "sampler": {"type": "stratified", "sample_count": 1, "jitter": False},
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"},
                     "pixel_format": "rgb"}}


def scene(volume, tf, integrator, sensor=None, bg=0.5, to_world=UNIT_CUBE, medium=None, box=None, emitters=None):
    """A tfmedium inside a null cube.  ``to_world`` places the cube (and the medium's unit
    cube with it); ``box`` (x, y, z) is the proportions the medium derives from the file's
    spacing, which only the cube must be told about; ``emitters``: more scene entries
    (lights) by name."""
    med = {"type": "tfmedium", "filename": str(volume), "transfer_function": str(tf)}
    med.update(medium or {})
    if to_world is not UNIT_CUBE:
        med["to_world"] = to_world @ UNIT_CUBE.inverse()
    if box is not None:
        to_world = to_world @ UNIT_CUBE.inverse() @ T().scale(list(box)) @ UNIT_CUBE
    return mi.load_dict({
        "type": "scene",
        "integrator": integrator,
        "sensor": sensor or ortho_z(),
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [bg] * 3}},
        "cube": {"type": "cube", "to_world": to_world, "bsdf": {"type": "null"}, "interior": med},
        **(emitters or {}),
    })


def preint_integrator(mode, step=1.0, **kw):
    d = {"type": "preint", "classification": mode, "step_size": float(step)}
    d.update(kw)
    return d


def render(sc, spp=None):
    img = np.array(mi.render(sc, spp=spp or 0), dtype=np.float64)
    if img.ndim == 2:
        img = img[..., None]
    return img


def medium_of(sc):
    from preint.scene import find_tfmedium
    return find_tfmedium(sc, "test")


def reference_image(sc, h_voxels=1 / 64, field="scalar", tf_table=None):
    """Fine-step quadrature (numpy) of the scene's tfmedium through its camera: (image, T)."""
    r = references.fine_step_image(sc, h_voxels, field=field, tf_table=tf_table)
    return r.image, r.T


def luminance(rgb):
    return rgb @ np.array([0.212671, 0.715160, 0.072169])


def extinction_scale_gradient(sc, h=0.01):
    """(reverse-mode gradient, central difference) of the image's sum with respect to the
    tfmedium's extinction_scale at 1 (the key under the cube's medium)."""
    import drjit as dr
    params = mi.traverse(sc)
    key = "cube.interior_medium.extinction_scale"

    def image_sum(v):
        params[key] = v
        params.update()
        with dr.suspend_grad():
            return float(np.sum(np.array(mi.render(sc, spp=1), dtype=np.float64)))
    fd = (image_sum(1 + h) - image_sum(1 - h)) / (2 * h)
    params[key] = mi.Float(1.0)
    dr.enable_grad(params[key])
    params.update()
    dr.backward(dr.sum(mi.render(sc, params, spp=1), axis=None))
    return float(dr.grad(params[key])[0]), fd
