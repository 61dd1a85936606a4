"""What the integrator asks of the scene: its one tfmedium, and the light behind it."""
import drjit as dr
import mitsuba as mi
import numpy as np

from . import surfaces
from .errors import PreintError


def find_tfmedium(scene, who):
    """The scene's one tfmedium (duck-typed: plugin classes are rebuilt per variant).

    The shape holding it must cover the medium's box: the ray marcher reads the box, but
    Mitsuba's own integrators see the medium only inside the shape, and a cube placed
    elsewhere would make the two disagree without a word.
    """
    found = []
    for shape in scene.shapes():
        m = shape.interior_medium()
        if m is not None and getattr(m, "is_tfmedium", False) and m not in [f[1] for f in found]:
            found.append((shape, m))
    if len(found) != 1:
        raise PreintError(f"{who}: the scene needs exactly one tfmedium (found {len(found)}); "
                          f"make it the interior medium of a cube with a null BSDF")
    shape, m = found[0]
    kind = shape.class_name() if hasattr(shape, "class_name") else type(shape).__name__
    if kind == "Mesh" and shape.vertex_count() > 24 and shape.vertex_count() % 24 == 0:
        # Mitsuba merges cubes of equal properties into one mesh at load
        raise PreintError(f"{who}: the scene needs exactly one tfmedium (found {shape.vertex_count() // 24} "
                          f"cubes holding tfmediums of the same properties, which Mitsuba merged into one mesh)")
    if kind != "Cube":
        raise PreintError(f"{who}: the tfmedium is held by a {kind.lower()}; it must be the interior "
                          f"medium of a cube (the ray marcher reads the cube's box)")
    bsdf = shape.bsdf()
    if bsdf is None or not mi.has_flag(bsdf.flags(), mi.BSDFFlags.Null):
        raise PreintError(f"{who}: the cube holding the tfmedium needs a null BSDF (<bsdf type=\"null\"/>), "
                          f"got {bsdf.class_name() if bsdf is not None and hasattr(bsdf, 'class_name') else bsdf}")
    sb, mb = shape.bbox(), m.bbox
    if not all(np.isfinite(float(v[k])) for v in (sb.min, sb.max) for k in range(3)):
        raise PreintError(f"{who}: the cube holding the tfmedium has a NaN or infinite to_world")
    tol = 1e-4 * max(float(dr.max(mb.extents())), 1e-6)
    if float(dr.max(dr.abs(sb.min - mb.min))) > tol or float(dr.max(dr.abs(sb.max - mb.max))) > tol:
        fmt = lambda b: "[" + ", ".join(f"{float(b.min[k]):.4g}..{float(b.max[k]):.4g}" for k in range(3)) + "]"
        raise PreintError(f"{who}: the shape holding the tfmedium spans {fmt(sb)} but the medium's box "
                          f"spans {fmt(mb)}; give the cube a to_world that maps [-1, 1]^3 onto the box "
                          f"(XML applies transforms in order: scale 0.5, then translate 0.5, then the box)")
    return m


def background(scene, ray, active):
    """Radiance of the first emitter seen along the ray past null surfaces (the volume's
    bounding cube): an emitting surface behind, or the environment; no ray is traced when
    every shape is a null interface (the usual volume scene)."""
    if surfaces.opaque_surfaces(scene):
        si, _, _ = surfaces.first_surface(scene, ray, active)
        return dr.select(active, si.emitter(scene).eval(si, active), 0.0)
    env = scene.environment()
    if env is None:
        return mi.Spectrum(0.0)
    si = dr.zeros(mi.SurfaceInteraction3f)
    si.wi = -ray.d
    return dr.select(active, env.eval(si, active), 0.0)
