"""The ``tfmedium`` plugin: a scalar volume with a transfer function, as a Mitsuba medium."""
import drjit as dr
import mitsuba as mi
import numpy as np

from .errors import PreintError
from .props import (get_bool, get_float, get_int, get_numbers, get_string, get_transform,
                    resolve_path)
from .tf import TransferFunction, dr_interp
from .volume import RawLayout, load_volume


def unit_box_interval(o, w):
    """(t0, t1) of the rays o + t w through [0, 1]^3; empty where t1 < t0.

    (Our own slab test: in mono variants ``BoundingBox3f.ray_intersect`` rejects
    the variant's own ``Ray3f``.)
    """
    inv = dr.rcp(w)
    ta, tb = -o * inv, (1.0 - o) * inv
    lo, hi = dr.minimum(ta, tb), dr.maximum(ta, tb)
    parallel, inside = w == 0.0, (o >= 0.0) & (o <= 1.0)  # avoid 0 * inf on a face
    lo = dr.select(parallel, dr.select(inside, -dr.inf, dr.inf), lo)
    hi = dr.select(parallel, dr.select(inside, dr.inf, -dr.inf), hi)
    return (dr.maximum(dr.maximum(lo.x, lo.y), lo.z),
            dr.minimum(dr.minimum(hi.x, hi.y), hi.z))


class TFMedium(mi.Medium):
    r"""
    .. _medium-tfmedium:

    Transfer-function medium (:monosp:`tfmedium`)
    ---------------------------------------------

    .. pluginparameters::

     * - filename
       - |string|
       - Scalar volume: ``.npy`` (indexed (z, y, x)), ``.nrrd`` / ``.nhdr``, Mitsuba ``.vol``,
         or a headerless raw file when ``dimensions`` is given.
     * - dimensions, dtype, byte_order, header_bytes
       - |string|, |string|, |string|, |int|
       - Raw files: ``"x y z"`` voxels, one of uint8, int8, uint16, int16, uint32, int32, float32,
         float64 (default uint8), ``little`` or ``big`` (default little), bytes to skip (default 0).
     * - spacing
       - |string|
       - ``"sx sy sz"`` voxel spacing, overriding the file's (NRRD spacing, .vol bounding box).
     * - transfer_function
       - |string|
       - JSON file ``{"points": [...], "color": [[r, g, b], ...], "extinction": [...]}``:
         points strictly increasing in [0, 1], linear RGB, extinction per unit world length;
         or a ParaView preset file (``RGBPoints``, ``Points`` with midpoint and sharpness).
     * - tf_preset
       - |string|
       - Name of the preset to use from a ParaView file holding several. (Default: the first)
     * - tf_range
       - |string|
       - ``"lo hi"`` raw data values the preset's x range maps onto. (Default: the data's range,
         as ParaView rescales a preset)
     * - opacity_unit_distance
       - |float|
       - World length over which a preset's opacity holds: kappa = -ln(1 - o) / u.
         (Default: one voxel)
     * - bits
       - |int|
       - Significant bits of integer data (e.g. 12 gives s = v / 4095). Default: the type's width.
     * - range
       - |string|
       - ``"lo hi"``: map raw values in [lo, hi] to [0, 1] (floats are otherwise taken as s).
     * - extinction_scale
       - |float|
       - Multiplies the TF's extinction. (Default: 1)
     * - honor_spacing
       - |bool|
       - Give the unit cube the file's physical proportions (NRRD spacing), largest axis 1.
         (Default: true)
     * - to_world
       - |transform|
       - Maps the unit cube [0, 1]^3 to the world, as in ``gridvolume``. (Default: identity)

    The interior medium of a ``cube`` (``null`` BSDF) that covers the same box.  For Mitsuba's
    own integrators it is a pure absorber, sigma_t = kappa(s(x)), sigma_s = 0, so ``volpath``
    renders its transmittance; the ``preint`` integrator reads its volume and TF directly.
    s(x) is the trilinear interpolation of the voxels, centres at (i + 0.5) / n, clamped.

    .. tabs::
        .. code-tab:: xml

            <shape type="cube">
                <transform name="to_world"><scale value="0.5"/><translate value="0.5, 0.5, 0.5"/></transform>
                <bsdf type="null"/>
                <medium type="tfmedium" name="interior">
                    <string name="filename" value="volume.npy"/>
                    <string name="transfer_function" value="tf.json"/>
                </medium>
            </shape>
    """

    is_tfmedium = True  # duck-typed by the integrator (classes are rebuilt per variant)

    def __init__(self, props):
        mi.Medium.__init__(self, props)
        self.m_is_homogeneous = False
        self.m_has_spectral_extinction = False

        filename = resolve_path(get_string(props, "filename", required=True), "filename")
        tf_path = resolve_path(get_string(props, "transfer_function", required=True), "transfer_function")
        bits = get_int(props, "bits", 0)
        if bits < 0:
            raise PreintError(f"bits: must be positive, got {bits}")
        value_range = get_numbers(props, "range", 2)
        raw = None
        if "dimensions" in props:
            raw = RawLayout(get_numbers(props, "dimensions", 3, int), get_string(props, "dtype", "uint8"),
                            get_string(props, "byte_order", "little"), get_int(props, "header_bytes", 0))
        spacing_prop = get_numbers(props, "spacing", 3)
        if spacing_prop is not None and min(spacing_prop) <= 0:
            raise PreintError(f"spacing: must be positive, got {' '.join(map(str, spacing_prop))}")
        self.extinction_scale = get_float(props, "extinction_scale", 1.0)
        if not self.extinction_scale >= 0:
            raise PreintError(f"extinction_scale: must be >= 0, got {self.extinction_scale:g}")
        honor_spacing = get_bool(props, "honor_spacing", True)
        to_world = get_transform(props, "to_world")
        preset = get_string(props, "tf_preset", "") or None
        tf_range = get_numbers(props, "tf_range", 2)
        unit_distance = get_float(props, "opacity_unit_distance", 0.0) if "opacity_unit_distance" in props else None

        self.data, spacing, to_s = load_volume(filename, bits or None, value_range, raw)
        if spacing_prop is not None:
            spacing = np.asarray(spacing_prop, dtype=np.float64)
        self.filename = filename

        # Box proportions: physical extent (x, y, z) normalised so the largest axis is 1.
        nz, ny, nx = self.data.shape
        extent = np.array([nx, ny, nz], dtype=np.float64)
        if honor_spacing and spacing is not None:
            extent = extent * spacing
            extent = extent / extent.max()
        else:
            extent = np.ones(3)
        self.extent = extent
        self.to_world = to_world @ mi.ScalarTransform4f().scale(mi.ScalarVector3f(extent))
        self.to_local = self.to_world.inverse()

        # World length of the smallest voxel edge: the unit of ``step_size``.
        M = np.array(self.to_world.matrix, dtype=np.float64)[:3, :3]
        self.voxel_edges = tuple(float(np.linalg.norm(M[:, k]) / n) for k, n in enumerate((nx, ny, nz)))
        self.voxel_size = min(self.voxel_edges)

        # TF last: a ParaView preset is mapped onto the data's range (or tf_range, raw
        # values), its opacity per unit distance (default: one voxel) made extinction.
        if tf_range is not None:
            s_range = tuple(float(v) for v in to_s(np.asarray(tf_range)))
            if not s_range[1] > s_range[0]:
                raise PreintError(f"tf_range: needs lo < hi, got {tf_range[0]:g} {tf_range[1]:g}")
        else:
            s_range = (float(self.data.min()), float(self.data.max()))
        if unit_distance is None:
            unit_distance = self.voxel_size
        elif not unit_distance > 0:
            raise PreintError(f"opacity_unit_distance: must be > 0, got {unit_distance:g}")
        self.tf = TransferFunction.from_json(tf_path, preset, s_range, unit_distance) \
            .scaled(self.extinction_scale)

        corners = [self.to_world @ mi.ScalarPoint3f(x, y, z)
                   for x in (0, 1) for y in (0, 1) for z in (0, 1)]
        self.bbox = mi.ScalarBoundingBox3f(corners[0])
        for c in corners[1:]:
            self.bbox.expand(c)

        self.s_tex = mi.Texture3f(mi.TensorXf(self.data[..., None]),
                                  filter_mode=dr.FilterMode.Linear, wrap_mode=dr.WrapMode.Clamp)
        self.majorant = self.tf.max_extinction

    # -- scalar field -------------------------------------------------------
    def local_ray(self, ray):
        """The ray in unit-cube coordinates; its parameter t is still world distance."""
        to_local = mi.Transform4f(self.to_local)
        return mi.Ray3f(to_local @ ray.o, to_local @ ray.d)

    def eval_scalar(self, p_local):
        return self.s_tex.eval(p_local)[0]

    def exact_kappa(self, p_world):
        """(kappa, s) of the exact TF at s(x), x in world space; kappa is zero outside the box."""
        q = mi.Transform4f(self.to_local) @ p_world
        inside = dr.all((q >= 0.0) & (q <= 1.0))
        s = self.eval_scalar(q)
        return dr.select(inside, dr_interp(s, self.tf.points, self.tf.extinction), 0.0), s

    def eval_exact(self, p_world):
        """(kappa, c) of the exact TF at s(x), x in world space; kappa is zero outside the box."""
        kappa, s = self.exact_kappa(p_world)
        return kappa, mi.Color3f(*(dr_interp(s, self.tf.points, self.tf.color[:, i]) for i in range(3)))

    # -- Mitsuba's Medium interface ------------------------------------------
    def get_majorant(self, mei, active=True):
        return mi.UnpolarizedSpectrum(self.majorant)

    def intersect_aabb(self, ray):
        lo, size = mi.Vector3f(self.bbox.min), mi.Vector3f(self.bbox.extents())
        t0, t1 = unit_box_interval((ray.o - lo) / size, ray.d / size)
        return t1 >= t0, t0, t1

    def get_scattering_coefficients(self, mei, active=True):
        # sigma_t = kappa(s(x)) of the exact TF; sigma_n = majorant - sigma_t; no scattering.
        kappa, _ = self.exact_kappa(mei.p)
        sigma_t = mi.UnpolarizedSpectrum(dr.select(mi.Bool(active), kappa, 0.0))
        sigma_n = mi.UnpolarizedSpectrum(self.majorant) - sigma_t
        return mi.UnpolarizedSpectrum(0.0), sigma_n, sigma_t

    def traverse(self, callback):
        pass

    def to_string(self):
        nz, ny, nx = self.data.shape
        return (f"TFMedium[filename='{self.filename}', resolution={nx}x{ny}x{nz}, "
                f"tf='{self.tf.source}', extinction_scale={self.extinction_scale:g}, "
                f"majorant={self.majorant:g}]")


mi.register_medium("tfmedium", lambda props: TFMedium(props))
