"""Local illumination of the volume: Blinn-Phong with the scalar field's gradient.

VTK's ``vtkVolumeProperty`` model (``Shade`` on), for each of the scene's delta emitters
(``directional``, ``point``, ``spot``) with irradiance E_l and direction l at the sample:

    c_lit = c(s) (ambient + diffuse sum_l E_l max(0, n.l)) + specular sum_l E_l max(0, n.h)^p

n is the normalised world-space gradient of the scalar: central differences at the voxels
(one-sided at the volume's faces), interpolated trilinearly between them as s is -- VTK's
and most DVR systems' estimate.  It is continuous, unlike the analytic gradient of the
trilinear field, which jumps at every cell face: with that one, lighting interpolated along a
segment converged only at first order (measured).  Anisotropic spacing and ``to_world``
enter through the medium's world-to-local map; n is flipped to face the viewer (two-sided);
h is the half vector of l and the view direction.  s and the gradient sit in one 4-channel
texture (16 bytes a voxel, built when a lit render first needs it), so a lit sample is one
texture fetch.  Where the gradient vanishes only the ambient term
remains.  No shadows.  Per sample this gives two factors: ``L_c`` = ambient + diffuse D
(multiplies the emitted colour) and ``L_w`` = specular S (multiplies the "white" emission,
the opacity-weighted term that carries no TF colour); ``Classifier.segment`` combines them
with the front- and back-weighted parts of a segment (interpolated pre-integrated lighting,
Lum, Wilson & Ma 2004).
"""
import drjit as dr
import mitsuba as mi
import numpy as np

from .errors import PreintError
from .props import get_float

#: vtkVolumeProperty's defaults
DEFAULTS = {"ambient": 0.1, "diffuse": 0.7, "specular": 0.2, "specular_power": 10.0}
SHADING = ("none", "phong")


def read_properties(props):
    """(ambient, diffuse, specular, specular_power) from the integrator's properties."""
    k = {name: get_float(props, name, v, lo=0.0, hi=1e4 if name == "specular_power" else 1e3)
         for name, v in DEFAULTS.items()}
    return k["ambient"], k["diffuse"], k["specular"], k["specular_power"]


def delta_emitters(scene):
    """The scene's delta emitters (the lights that shade); others stay the background."""
    return [e for e in scene.emitters() if mi.has_flag(e.flags(), mi.EmitterFlags.Delta)]


def as_color(v):
    """An emitter's spectrum as linear RGB (mono variants: grey)."""
    return v if mi.is_rgb else mi.Color3f(v[0])


def gradient_texture(medium):
    """[s, ds/dx, ds/dy, ds/dz] per voxel (texel units) as one linear texture, built in Dr.Jit
    (one lane per output float) and kept on the medium until its data change."""
    cached = getattr(medium, "_gradient", None)
    if cached is not None and cached[0] == medium.data_key:
        return cached[1]
    medium.check_derived("shading", 16)
    field = medium.field
    nz, ny, nx = field.local_shape           # a brick's own block (its ghost voxels included)
    j = dr.arange(mi.UInt32, 4 * nx * ny * nz)
    v, ch = j >> 2, j & 3
    x, yz = v % nx, v // nx
    y, z = yz % ny, yz // ny
    out = field.gather(v)
    for k, (i, n, stride) in enumerate(((x, nx, 1), (y, ny, nx), (z, nz, nx * ny))):
        lo, hi = dr.select(i > 0, i - 1, i), dr.select(i + 1 < n, i + 1, i)
        diff = field.gather(v - (i - lo) * stride) - field.gather(v + (hi - i) * stride)
        g = -diff / dr.maximum(mi.Float(hi - lo), 1.0)
        out = dr.select(ch == k + 1, g, out)
    tex = mi.Texture3f(mi.TensorXf(out, shape=(nz, ny, nx, 4)), filter_mode=dr.FilterMode.Linear,
                       wrap_mode=dr.WrapMode.Clamp)
    medium._gradient = (medium.data_key, tex)
    return tex


class Shader:
    """Lighting factors (L_c, L_w) at points along one wavefront of world rays."""

    def __init__(self, scene, medium, coefficients, ray):
        self.ka, self.kd, self.ks, self.p = coefficients
        self.lights = delta_emitters(scene)
        self.medium = medium
        self.tex = gradient_texture(medium)
        self.ray_o, self.view = mi.Point3f(ray.o), -mi.Vector3f(ray.d)
        A = np.array(medium.to_local.matrix, dtype=np.float64)[:3, :3]
        nz, ny, nx = medium.shape
        # world gradient = A^T (n * texel gradient): one 3x3 matrix, texel units to world
        self.M = mi.Matrix3f((A.T @ np.diag([nx, ny, nz])).astype(np.float32).tolist())

    def fetch(self, p_local):
        """(s, texel-space gradient) at unit-cube points p: one 4-channel fetch."""
        v = self.tex.eval(self.medium.field.local(p_local))
        return v[0], mi.Vector3f(v[1], v[2], v[3])

    def light(self, t, g_texel, active=True):
        """(L_c, L_w) at the points ray_o + t ray_d with texel-space gradient g."""
        g = self.M @ g_texel
        norm = dr.norm(g)
        lit = mi.Bool(active) & (norm > 1e-12)
        nrm = g / dr.maximum(norm, 1e-30)
        nrm = dr.select(dr.dot(nrm, self.view) < 0.0, -nrm, nrm)        # two-sided: face the viewer
        it = dr.zeros(mi.Interaction3f)
        it.p = dr.fma(self.view, -t, self.ray_o)
        D, S = mi.Color3f(0.0), mi.Color3f(0.0)
        for emitter in self.lights:
            ds, E = emitter.sample_direction(it, mi.Point2f(0.5), lit)
            E = as_color(E)
            D += E * dr.maximum(dr.dot(nrm, ds.d), 0.0)
            if self.ks > 0:
                h = dr.normalize(ds.d + self.view)
                S += E * dr.power(dr.maximum(dr.dot(nrm, h), 0.0), self.p)
        L_c = self.ka + self.kd * dr.select(lit, D, 0.0)
        L_w = self.ks * dr.select(lit, S, 0.0)
        return L_c, L_w


class LitSample:
    """A sample of a lit wavefront: what the mode stores (``v``: s, or pre's (kappa,
    kappa c)), the lighting factors (L_c, L_w) there, its ray parameter t and scalar s
    (isosurfaces read s and t)."""
    DRJIT_STRUCT = {"v": object, "L_c": mi.Color3f, "L_w": mi.Color3f, "t": mi.Float, "s": mi.Float}

    def __init__(self, v=None, L_c=None, L_w=None, t=None, s=None):
        self.v, self.L_c, self.L_w, self.t, self.s = v, L_c, L_w, t, s


def check(shading):
    if shading not in SHADING:
        raise PreintError(f"shading: unknown model '{shading}' (one of {', '.join(SHADING)})")
    return shading
