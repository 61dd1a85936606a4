"""Opaque surfaces in and behind the volume: where the march stops, and their direct light.

The march ends at the first surface along the ray whose BSDF is not ``null`` (null
interfaces, such as the volume's own cube, are passed through).  That surface adds its
emission and the direct illumination of every emitter through its BSDF (one direction per
emitter and path sample: delta lights exactly, area and environment lights by their own
sampling), each shadow ray blocked by opaque surfaces and attenuated by the volume's
transmittance -- the same march, emission off.  Surfaces get direct light only.
"""
import drjit as dr
import mitsuba as mi

#: Null interfaces a ray may pass through before it gives up (nested boxes, cameras inside)
MAX_NULL_CROSSINGS = 16


def is_null(si):
    return mi.has_flag(si.bsdf().flags(), mi.BSDFFlags.Null)


def opaque_surfaces(scene):
    """True when some shape is more than a non-emitting null interface."""
    return not all(s.emitter() is None and s.bsdf() is not None
                   and mi.has_flag(s.bsdf().flags(), mi.BSDFFlags.Null) for s in scene.shapes())


@dr.syntax
def first_surface(scene, ray, active, t_max=None):
    """(si, hit, t): the first intersection along ``ray`` that is not a null interface, and
    its distance from the ray's origin (inf without one; at most ``t_max`` when given)."""
    r = mi.Ray3f(ray)
    si = scene.ray_intersect(r, active)
    k = mi.UInt32(0)
    through = active & si.is_valid() & is_null(si)
    while dr.hint(through, label="preint_null_crossings"):
        r = si.spawn_ray(ray.d)
        si_next = scene.ray_intersect(r, through)
        si = dr.select(through, si_next, si)
        k += 1
        through &= si.is_valid() & is_null(si) & (k < MAX_NULL_CROSSINGS)
    hit = active & si.is_valid() & ~is_null(si)
    t = dr.select(hit, dr.norm(si.p - ray.o), dr.inf)
    if t_max is not None:
        hit &= t < t_max
        t = dr.select(hit, t, dr.inf)
    return si, hit, t


def direct_light(scene, si, hit, sample, transmittance):
    """Emission of the surface plus the direct light of every emitter through its BSDF, one
    direction per emitter (a delta light's exactly; an area or environment light's by its
    own sampling with ``sample``): no random choice between emitters, so a scene's lamps
    light it without noise at one sample per pixel.  ``transmittance(o, d, dist, active)``
    gives the volume's along a shadow segment."""
    L = dr.select(hit, si.emitter(scene).eval(si, hit), 0.0)
    bsdf = si.bsdf()
    for emitter in scene.emitters():
        ds, weight = emitter.sample_direction(si, sample, hit)
        active = hit & (ds.pdf > 0.0)
        shadow = si.spawn_ray_to(ds.p)
        d = mi.Vector3f(shadow.d)
        dist = dr.norm(d)
        d = d / dr.maximum(dist, 1e-30)
        _, blocked, _ = first_surface(scene, mi.Ray3f(shadow.o, d), active, t_max=dist * (1.0 - 1e-4))
        active &= ~blocked
        f = bsdf.eval(mi.BSDFContext(), si, si.to_local(d), active)
        T = transmittance(shadow.o, d, dist, active)
        L += dr.select(active, f * weight * T, 0.0)
    return L
