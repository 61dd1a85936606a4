"""Single scattering of the scene's delta emitters in the volume, with volumetric shadows.

With a TF albedo, sigma_s = albedo kappa, and the light scattered once towards the eye at x is

    L_s(x) = sigma_s(x) sum_l E_l(x) T_l(x) p(w_l, -w)

(E_l the emitter's irradiance, T_l the volume's transmittance from x to it, p the medium's
phase function).  In the emission-absorption integral that is an emission of colour albedo
lit by the factor S(x) = sum_l E_l T_l p: the classifier pre-integrates it with the albedo TF's
tables and S interpolated along the segment (front- and back-weighted parts, as lighting
does).  T_l comes either from a shadow ray per sample (``shadows="rays"``: the same march, emission
off, O(steps^2) a ray) or from a light-transmittance grid (``shadows="grid"``, the default):
T_l marched once from the points of a grid at twice the volume's resolution (at most
GRID_MAX per axis, the box's faces included) towards the light,
read trilinearly per sample, rebuilt only when the light, the TF or the data change.  Opaque
surfaces block the shadow rays.  Only delta emitters (directional, point, spot) scatter.
"""
from typing import NamedTuple

import drjit as dr
import mitsuba as mi
import numpy as np

from . import surfaces
from .shading import LitSample, as_color, delta_emitters

class ScatteringModel(NamedTuple):
    """The ``scattering`` option: its name and whether light is scattered (single) or not."""
    name: str
    scatters: bool


class ShadowModel(NamedTuple):
    """The ``shadows`` option: a light-transmittance grid per light, or a shadow ray per sample."""
    name: str
    grid: bool


#: the options' values -> their objects
SCATTERING = {m.name: m for m in (ScatteringModel("none", False), ScatteringModel("single", True))}
SHADOWS = {m.name: m for m in (ShadowModel("grid", True), ShadowModel("rays", False))}
#: Light-transmittance grid: at most this many points an axis (the volume's own below it)
GRID_MAX = 128
_warned = set()


def light_key(emitter):
    """What a light's transmittance grid depends on: its class and parameters."""
    params = mi.traverse(emitter)
    return (emitter.class_name(),) + tuple((k, np.array(params[k].matrix if hasattr(params[k], "matrix") else params[k],
                                                        dtype=np.float64).tobytes()) for k in sorted(params.keys()))


def transmittance_grid(scene, medium, emitter, transmittance):
    """(nz, ny, nx) grid of the volume's transmittance to the light from the points i / (n - 1)
    of the unit cube (its faces included), as a linear texture over the unit cube."""
    # twice the volume's resolution, points on the box's faces too (a lookup near a face must
    # not clamp to a point half a cell inside: measured, that darkened shadows near the light)
    nz, ny, nx = (min(2 * n + 1, GRID_MAX) for n in medium.shape)
    k = dr.arange(mi.UInt32, nx * ny * nz)
    x, yz = k % nx, k // nx
    y, z = yz % ny, yz // ny
    q = mi.Point3f(mi.Float(x) / (nx - 1), mi.Float(y) / (ny - 1), mi.Float(z) / (nz - 1))
    p = mi.Transform4f(medium.to_world) @ q
    it = dr.zeros(mi.Interaction3f)
    it.p = p
    ds, _ = emitter.sample_direction(it, mi.Point2f(0.5))
    lit = ds.pdf > 0.0
    if surfaces.opaque_surfaces(scene):
        _, blocked, _ = surfaces.first_surface(scene, mi.Ray3f(p, ds.d), lit, t_max=ds.dist)
        lit &= ~blocked
    T = dr.select(lit, transmittance(p, ds.d, ds.dist, lit), 0.0)
    return mi.Texture3f(mi.TensorXf(T, shape=(nz, ny, nx, 1)), filter_mode=dr.FilterMode.Linear,
                        wrap_mode=dr.WrapMode.Clamp)


class ScatterSample(LitSample):
    """A lit sample with single scattering: also what the albedo TF's twin classifier
    stores (``v_scatter``) and the in-scattered light factor S there."""
    DRJIT_STRUCT = dict(LitSample.DRJIT_STRUCT, v_scatter=object, S=mi.Color3f)

    def __init__(self, v=None, L_c=None, L_w=None, t=None, s=None, v_scatter=None, S=None):
        LitSample.__init__(self, v, L_c, L_w, t, s)
        self.v_scatter, self.S = v_scatter, S


class InScatter:
    """S(t) at the points ray_o + t ray_d of one wavefront."""

    def __init__(self, scene, medium, ray, transmittance, grids=None):
        """``grids``: per light, its transmittance texture (shadows="grid"), else None."""
        self.lights = delta_emitters(scene)
        self.grids, self.to_local = grids, mi.Transform4f(medium.to_local)
        self.opaque = surfaces.opaque_surfaces(scene)
        self.scene, self.transmittance = scene, transmittance
        self.ray_o, self.ray_d = mi.Point3f(ray.o), mi.Vector3f(ray.d)
        self.phase = medium.phase_function()
        if not self.lights:
            warn_once(("lights", id(scene)), "scattering: the scene has no delta emitter (directional, point, "
                                             "spot); only those scatter, so single scattering adds nothing")

    def __call__(self, t, active=True):
        p = dr.fma(self.ray_d, t, self.ray_o)
        it = dr.zeros(mi.Interaction3f)
        it.p = p
        mei = dr.zeros(mi.MediumInteraction3f)
        mei.p, mei.wi = p, -self.ray_d
        mei.sh_frame = mi.Frame3f(mei.wi)
        ctx = mi.PhaseFunctionContext()
        S = mi.Color3f(0.0)
        for k, emitter in enumerate(self.lights):
            ds, E = emitter.sample_direction(it, mi.Point2f(0.5), active)
            lit = mi.Bool(active) & (ds.pdf > 0.0)
            if self.opaque:
                _, blocked, _ = surfaces.first_surface(self.scene, mi.Ray3f(p, ds.d), lit, t_max=ds.dist)
                lit &= ~blocked
            if self.grids is not None:
                grid = self.grids[k]
                n = mi.Vector3f(*[float(v) for v in grid.shape[2::-1]])
                T = grid.eval(((self.to_local @ p) * (n - 1.0) + 0.5) / n)[0]     # points at i / (n - 1)
            else:
                T = self.transmittance(p, ds.d, ds.dist, lit)
            value, _ = self.phase.eval_pdf(ctx, mei, ds.d, lit)
            S += dr.select(lit, as_color(E) * as_color(value) * T, 0.0)
        return S


def warn_once(key, message):
    if key not in _warned:
        _warned.add(key)
        mi.Log(mi.LogLevel.Warn, message)

