"""Pre-integrated isosurfaces (Engel, Kraus & Ertl 2001), composited with the volume.

A segment's crossing of an iso value is read off its end values (s_f, s_b) -- at any
step, so a thin shell is not lost between samples -- and the hit found by bisection on the
trilinear field (to 1e-3 voxel, ``settings.Iso.steps``).  The volume before it, the shaded
surface (the TF's colour at the iso value, ``iso_opacity``) and the volume after it
composite front to back into the segment's one (C, alpha).  One surface per segment (the
first along the ray).  The samples are ``shading.LitSample`` records of a lit wavefront.
"""
import drjit as dr
import mitsuba as mi

from .scattering import ScatterSample
from .shading import LitSample


@dr.syntax
def segment(cls, wf, f, b, dt):
    """(C, alpha) of the segment [f, b] with the first isosurface it crosses, through the
    classifier ``cls`` (its ``iso`` settings) in the lit wavefront ``wf``."""
    values, opacity, steps = cls.iso.values, cls.iso.opacity, cls.iso.steps
    s_f, s_b = f.s, b.s
    up = s_b >= s_f
    lo_s, hi_s = dr.minimum(s_f, s_b), dr.maximum(s_f, s_b)
    v_iso = mi.Float(0.0)
    hit = mi.Bool(False)
    for v in values:          # ascending: going up the first is the smallest, going down the largest
        crosses = (lo_s < v) & (v <= hi_s) & (s_f != v)
        v_iso = dr.select(crosses & (~hit | ~up), v, v_iso)
        hit |= crosses
    C, alpha = cls.lit_segment(wf, f, b, dt)
    if hit:
        t_hit = crossing(cls.medium, wf.ray_local, f.t, b.t, s_f, v_iso, steps)
        p_hit = wf.ray_local[0] + t_hit * wf.ray_local[1]
        _, g = wf.shader.fetch(p_hit)
        Ls_c, Ls_w = wf.shader.light(t_hit, g)                 # the surface, always lit
        h = surface_sample(cls, wf, f, p_hit, t_hit, v_iso, Ls_c, Ls_w)
        C_1, alpha_1 = cls.lit_segment(wf, f, h, t_hit - f.t)
        C_2, alpha_2 = cls.lit_segment(wf, h, b, b.t - t_hit)
        _, c_iso = cls._tf(v_iso)
        C_s = opacity * (c_iso * Ls_c + Ls_w)
        C = C_1 + (1.0 - alpha_1) * (C_s + (1.0 - opacity) * C_2)
        alpha = 1.0 - (1.0 - alpha_1) * (1.0 - opacity) * (1.0 - alpha_2)
    return C, alpha


def crossing(medium, ray_local, t_f, t_b, s_f, v_iso, steps):
    """The ray parameter where the trilinear field crosses v_iso in [t_f, t_b]: bisection
    on the sign of s - v_iso, from the front."""
    o, w = ray_local
    lo, hi, s_lo = mi.Float(t_f), mi.Float(t_b), mi.Float(s_f)
    for _ in range(steps):
        m = 0.5 * (lo + hi)
        s_m = medium.eval_scalar(o + m * w)
        same = (s_m - v_iso) * (s_lo - v_iso) > 0.0
        lo, s_lo = dr.select(same, m, lo), dr.select(same, s_m, s_lo)
        hi = dr.select(same, hi, m)
    return 0.5 * (lo + hi)


def surface_sample(cls, wf, f, p_hit, t_hit, v_iso, Ls_c, Ls_w):
    """The sample record at the hit, where the volume before and after it meet: lit like
    the volume (by the lights, or by ``wf.ambient``), in-scattered light too."""
    v_hit = cls.value_at(p_hit, v_iso)
    Lh_c = Ls_c if wf.volume_lit else mi.Color3f(wf.ambient)
    Lh_w = Ls_w if wf.volume_lit else mi.Color3f(0.0)
    if isinstance(f, ScatterSample):
        return ScatterSample(v_hit, Lh_c, Lh_w, t_hit, v_iso, cls.scatter.value_at(p_hit, v_iso), wf.in_scatter(t_hit))
    return LitSample(v_hit, Lh_c, Lh_w, t_hit, v_iso)
