"""Single scattering of the scene's delta emitters in the volume, with volumetric shadows.

With a TF albedo, sigma_s = albedo kappa, and the light scattered once towards the eye at x is

    L_s(x) = sigma_s(x) sum_l E_l(x) T_l(x) p(w_l, -w)

(E_l the emitter's irradiance, T_l the volume's transmittance from x to it, p the medium's
phase function).  In the emission-absorption integral that is an emission of colour albedo
lit by the factor S(x) = sum_l E_l T_l p: the classifier pre-integrates it with the albedo TF's
tables and S interpolated along the segment (front- and back-weighted parts, as lighting
does).  T_l comes from a shadow ray per sample: the same march, emission off (O(steps^2) a
ray; a transmittance grid per light would be the faster choice, not built yet).  Opaque
surfaces block the shadow rays.  Only delta emitters (directional, point, spot) scatter.
"""
import drjit as dr
import mitsuba as mi

from . import surfaces
from .shading import as_color, delta_emitters

SCATTERING = ("none", "single")
_warned = set()


class InScatter:
    """S(t) at the points ray_o + t ray_d of one wavefront."""

    def __init__(self, scene, medium, ray, transmittance):
        self.lights = delta_emitters(scene)
        self.opaque = surfaces.opaque_surfaces(scene)
        self.scene, self.transmittance = scene, transmittance
        self.ray_o, self.ray_d = mi.Point3f(ray.o), mi.Vector3f(ray.d)
        self.phase = medium.phase_function()
        if not self.lights and id(scene) not in _warned:
            _warned.add(id(scene))
            mi.Log(mi.LogLevel.Warn, "scattering: the scene has no delta emitter (directional, point, spot); "
                                     "only those scatter, so single scattering adds nothing")

    def __call__(self, t, active=True):
        p = dr.fma(self.ray_d, t, self.ray_o)
        it = dr.zeros(mi.Interaction3f)
        it.p = p
        mei = dr.zeros(mi.MediumInteraction3f)
        mei.p, mei.wi = p, -self.ray_d
        mei.sh_frame = mi.Frame3f(mei.wi)
        ctx = mi.PhaseFunctionContext()
        S = mi.Color3f(0.0)
        for emitter in self.lights:
            ds, E = emitter.sample_direction(it, mi.Point2f(0.5), active)
            lit = mi.Bool(active) & (ds.pdf > 0.0)
            if self.opaque:
                _, blocked, _ = surfaces.first_surface(self.scene, mi.Ray3f(p, ds.d), lit, t_max=ds.dist)
                lit &= ~blocked
            T = self.transmittance(p, ds.d, ds.dist, lit)
            value, _ = self.phase.eval_pdf(ctx, mei, ds.d, lit)
            S += dr.select(lit, as_color(E) * as_color(value) * T, 0.0)
        return S
