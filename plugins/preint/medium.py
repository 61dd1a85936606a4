"""The ``tfmedium`` plugin: a scalar volume with a transfer function, as a Mitsuba medium."""
from types import SimpleNamespace

import drjit as dr
import mitsuba as mi
import numpy as np

from . import gradient_opacity
from .geometry import crop_bounds, unit_box_interval
from .errors import PreintError
from .props import (check_range, get_bool, get_float, get_int, get_numbers, get_string,
                    get_transform, resolve_path)
from .tf import TransferFunction, dr_interp
from . import texture, volume
from .volume import MAX_DIMENSION, RawLayout, default_budget_gib, load_field, need_gib, normalise, read_array


def voxel_edges(to_world, shape):
    """World lengths (x, y, z) of a voxel's edges for a (z, y, x) grid filling the box."""
    M = np.array(to_world.matrix, dtype=np.float64)[:3, :3]
    return tuple(float(np.linalg.norm(M[:, k]) / n) for k, n in enumerate(shape[::-1]))


def tensor_prop(props, name):
    """An in-memory array property (``mi.TensorXf``) as numpy."""
    v = props[name]
    if isinstance(v, (str, bool, int, float)) or not hasattr(v, "shape"):
        raise PreintError(f"{name}: expected a tensor (mi.TensorXf), got {type(v).__name__}")
    return np.asarray(v)


def read_crop(props):
    """The crop property as ((x0, y0, z0), (x1, y1, z1)) in the unit cube, or None: all of it."""
    crop = get_numbers(props, "crop", 6)
    if crop is None or crop == (0.0, 0.0, 0.0, 1.0, 1.0, 1.0):
        return None
    lo, hi = crop[:3], crop[3:]
    if not all(0.0 <= a < b <= 1.0 for a, b in zip(lo, hi)):
        raise PreintError(f"crop: needs 0 <= x0 < x1 <= 1 (and so for y, z: fractions of the box), got "
                          f"'{' '.join(f'{v:g}' for v in crop)}'")
    return lo, hi


def missing_volume_hint(message):
    """How to get a volume a scene misses: the example volumes the package writes, or the
    scene's $volume default given another value (the shipped scenes declare one)."""
    import os
    from .synthetic import GENERATED
    if "file not found: " not in message:
        return ""
    path = message.split("file not found: ", 1)[1].split(" (given as")[0]
    if os.path.basename(path) in GENERATED:
        return (f"; write it with: preint example {os.path.splitext(os.path.basename(path))[0]} -o {path} "
                f"(Python: preint.synthetic.ensure_generated('{os.path.dirname(path)}'))")
    return ("; a scene with a $volume default takes another: mi.load_file(scene, volume='/path/to/volume') "
            "(preint render: -D volume=/path/to/volume)")


def read_volume_of(vol, props, p):
    """TFMedium._read_volume: (field, spacing or None, raw value of s): the volume, a file or a tensor in memory;
    with a ``brick`` property (bricks.py), only the brick's block of the file."""
    from .bricks import BrickSpec       # the brick this medium holds, None: the whole volume
    vol.brick = spec = BrickSpec.from_property(get_string(props, "brick")) if "brick" in props else None
    if p.volume_src == "filename":
        try:
            vol.filename = resolve_path(get_string(props, "filename"), "filename")
        except PreintError as e:
            raise PreintError(str(e) + missing_volume_hint(str(e))) from None

        def storage(dtype):
            packed = volume.bytes_layout(dtype, p.bits, p.value_range) if p.storage == "auto" else None
            return 4 if packed is None else packed[0]
        block = None if spec is None else spec.block
        data, spacing = read_array(vol.filename, p.raw, vol.budget_gib,
                                   need_spacing=p.spacing is None and p.honor_spacing, storage=storage, block=block)
        field, to_s = load_field(data, vol.filename, p.bits, p.value_range, p.storage, block=block)
        vol.raw_dtype = str(data.dtype)
        #: how the file is read (bricks.brick_range reads a brick's part with it)
        vol.reader = (vol.filename, p.raw, p.bits, p.value_range, p.storage)
    else:
        if p.raw is not None:
            raise PreintError("dimensions: describes a raw file, but the volume is given as 'data'")
        if spec is not None:
            raise PreintError("data: a volume in memory cannot be rendered as bricks (give it as a file)")
        vol.filename, vol.raw_dtype = "<data>", "float32"
        s, to_s = normalise(tensor_prop(props, "data"), p.bits, p.value_range, "'data'", "data")
        field = texture.Field(mi.TensorXf(s[..., None]), "float32")
        spacing = None
    if p.spacing is not None:
        spacing = np.asarray(p.spacing, dtype=np.float64)
    return field, spacing, to_s


#: Properties that place a preset's x range or opacity: refused with a TF that has neither
#: (tensors, or the project's JSON, whose points are s itself and whose extinction is kappa)
PRESET_ONLY = ("tf_range", "opacity_unit_distance", "rescale")


def read_tf_of(vol, props, p, field, to_s):
    """TFMedium._read_tf: The TF: a file or preset, or three tensors.  A ParaView preset is mapped onto the
    data's range (or tf_range, raw values), its opacity per unit distance (default: one
    voxel) made extinction (``tf_placement``, kept for the TF files read later: ``read_tf_file``)."""
    if p.tf_path is None:
        for name in ("tf_preset", "tf_range", "opacity_unit_distance", "tf_color_space", "rescale"):
            if name in props:
                raise PreintError(f"{name}: applies to a ParaView preset file, but the TF is given "
                                  f"as tf_points / tf_color / tf_extinction")
        vol.tf_placement = tf_placement(vol, p, field, to_s)
        albedo = tensor_prop(props, "tf_albedo") if "tf_albedo" in props else None
        return TransferFunction.from_tensors(*(tensor_prop(props, k) for k in vol.TF_KEYS), albedo=albedo)
    vol.tf_placement = tf_placement(vol, p, field, to_s)
    try:
        return TransferFunction.from_json(p.tf_path, p.preset, **vol.tf_placement,
                                          preset_only=[k for k in PRESET_ONLY if k in props])
    except PreintError as e:
        lo, hi = vol.tf_placement["s_range"]
        if "empty scalar range" in str(e) and not hi > lo:       # the data's fault, not the preset's
            raw = float(vol.tf_placement["raw_of_s"](lo))
            raise PreintError(f"filename: {vol.filename} holds the one value {raw:g}: a preset is mapped onto the "
                              f"data's range, which is empty; give tf_range \"lo hi\" (raw values)") from None
        raise


def tf_placement(vol, p, field, to_s):
    """How a TF file is placed on this volume (``TransferFunction.from_json``'s keywords): a
    preset's x range onto the data's range of s (or tf_range's raw values, or a brick's whole
    volume's), its opacity per unit distance (one voxel), Slicer's absolute values through
    rescale, the file's colour space."""
    if p.tf_range is not None:
        s_range = tuple(float(v) for v in to_s(np.asarray(p.tf_range)))
        if not (s_range[1] > s_range[0] and np.isfinite(s_range[1] - s_range[0])
                and np.isfinite(p.tf_range[1] - p.tf_range[0])):
            raise PreintError(f"tf_range: needs lo < hi, their difference finite, got {p.tf_range[0]:g} "
                              f"{p.tf_range[1]:g}")
    elif vol.brick is not None and vol.brick.s_range is not None:
        s_range = vol.brick.s_range            # the whole volume's (bricks.py), not the brick's
    else:
        s_range = field.s_range()
    unit_distance = p.unit_distance
    if unit_distance is None:
        unit_distance = min(voxel_edges(vol.to_world, field.shape))
    s0, s1 = (float(v) for v in to_s(np.array([0.0, 1.0])))
    slope, intercept = p.rescale
    # an absolute (Slicer) preset's x is a data value: raw = (x - intercept) / slope
    s_of_x = None if p.tf_range is not None else \
        (lambda x: s0 + (s1 - s0) * (np.asarray(x, dtype=np.float64) - intercept) / slope)
    return dict(s_range=s_range, unit_distance=unit_distance, raw_of_s=lambda v: (np.asarray(v) - s0) / (s1 - s0),
                color_space=p.tf_color_space, s_of_x=s_of_x)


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
     * - data
       - |tensor|
       - The volume in memory instead of a file: ``mi.TensorXf`` (nz, ny, nx[, 1]), treated
         as float data (``range`` maps it). Published by ``traverse`` as the normalised s.
     * - max_volume_gib
       - |float|
       - Memory a volume may take to load and render, checked from the file's header before
         any data is read. (Default: half the machine's memory)
     * - voxel_storage
       - |string|
       - ``auto``: 8- and 16-bit integer voxels stay 1 or 2 bytes a voxel (``texture.py``;
         ``traverse`` then publishes no ``data``); ``float32``: the normalised float32 field,
         published as ``data``. (Default: auto)
     * - dimensions, dtype, byte_order, header_bytes
       - |string|, |string|, |string|, |int|
       - Raw files: ``"x y z"`` voxels, one of uint8, int8, uint16, int16, uint32, int32, float32,
         float64 (default uint8), ``little`` or ``big`` (default little), bytes to skip (default 0).
     * - spacing
       - |string|
       - ``"sx sy sz"`` voxel spacing, overriding the file's (NRRD spacing, .vol bounding box).
         A volume without one (.npy, raw, ``data``) fills the unit cube whatever its voxel
         counts; ``"1 1 1"`` makes the box follow them.
     * - transfer_function
       - |string|
       - JSON file ``{"points": [...], "color": [[r, g, b], ...], "extinction": [...]}``:
         points strictly increasing in [0, 1], linear RGB, extinction per unit world length;
         or a ParaView preset file (``RGBPoints``, ``Points`` with midpoint and sharpness,
         ``ColorSpace``, ``UseLogScale``).
     * - tf_points, tf_color, tf_extinction, tf_albedo
       - |tensor|
       - The TF in memory instead of a file: ``mi.TensorXf`` (N,), (N, 3), (N,) and the
         optional albedo (N, 3) (a TF file's optional key ``albedo``: per point, grey or RGB
         in [0, 1], default 0): sigma_s = albedo kappa, which Mitsuba's ``volpath`` sees too;
         the medium's nested ``phase`` (default isotropic) is its phase function.
     * - tf_preset
       - |string|
       - Name of the preset to use from a ParaView file holding several (default: the first);
         without ``transfer_function``, a preset of the library shipped with the package
         (``preint presets`` lists them).
     * - tf_color_space
       - |string|
       - How the TF file's colours are encoded: ``srgb`` (display values, converted to linear
         RGB) or ``linear``. (Default: ``srgb`` for ParaView presets, ``linear`` for the
         project's JSON)
     * - tf_range
       - |string|
       - ``"lo hi"`` raw data values the preset's x range maps onto. (Default: the data's range,
         as ParaView rescales a preset; a 3D Slicer preset keeps its absolute values)
     * - crop
       - |string|
       - ``"x0 y0 z0 x1 y1 z1"``: the part of the volume's box that exists, as fractions of
         the box along each axis (VTK's cropping region); the rest is empty space (no
         emission, no shadow, no isosurface). (Default: the whole box)
     * - gradient_opacity
       - |string|
       - ``"g0 o0 ..."``: the extinction's factor, piecewise linear in the data's gradient
         magnitude (VTK's; ``gradient_opacity.py``). (Default: none; a Slicer preset's own)
     * - rescale
       - |string|
       - ``"slope intercept"``: data value = slope raw + intercept (DICOM's; "1 -1024" for
         CT stored with an offset), where a Slicer preset's HU are read. (Default: "1 0")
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
     * - brick
       - |string|
       - The brick this medium holds (``bricks.BrickSpec`` as JSON), written into the scene's
         XML by ``frames.load_source``, not by hand. (Default: the whole volume)

    ``mi.traverse`` publishes ``data``, ``tf_points``, ``tf_color``, ``tf_extinction``,
    ``tf_albedo``, ``extinction_scale`` and ``gradient_opacity`` (``data``, ``tf_color``,
    ``tf_extinction``, ``extinction_scale`` differentiable, ``adjoint.py``); ``params.update()`` re-derives
    what they feed, and a bad value raises, naming the key, with the scene left as it was.

    The interior medium of a ``cube`` (``null`` BSDF) that covers the same box.  For Mitsuba's
    own integrators sigma_t = kappa(s(x)) and sigma_s = albedo(s) sigma_t: without a TF albedo
    a pure absorber, whose transmittance ``volpath`` renders; the ``preint`` integrator reads
    its volume and TF directly.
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

    #: What ``traverse`` publishes: name -> differentiable.  ``data`` is the normalised s.
    PARAMETERS = {"data": True, "tf_points": False, "tf_color": True, "tf_extinction": True, "tf_albedo": False,
                  "extinction_scale": True, "gradient_opacity": False}
    TF_KEYS = ("tf_points", "tf_color", "tf_extinction")
    #: Largest optical depth of one voxel: kappa above this is opaque within a voxel
    #: anyway (1 - e^-50 == 1 in float32), and sums over it must stay finite in float32.
    MAX_OPTICAL_DEPTH = 1e6

    def __init__(self, props):
        mi.Medium.__init__(self, props)
        self.m_is_homogeneous = False
        self.m_has_spectral_extinction = False
        p = self._read_properties(props)          # every one checked before any file is read
        field, spacing, to_s = self._read_volume(props, p)
        self._place(field.shape, spacing, p.honor_spacing, p.to_world)
        tf = self._read_tf(props, p, field, to_s)
        self.tf_source = tf.source
        #: the preset by name (None: a TF of points) and rescale's (slope, intercept): volume_info's
        self.preset, self.rescale = p.preset, p.rescale
        #: a (Slicer) preset's shading coefficients, used when the integrator shades with none given
        self.preset_shading = getattr(tf, "preset_shading", None)
        s0, s1 = (float(v) for v in to_s(np.array([0.0, 1.0])))
        #: data units per unit of s (the gradient opacity's scale): raw per s, times rescale's slope
        self.data_per_s = p.rescale[0] / (s1 - s0)
        go = p.gradient_opacity if p.gradient_opacity is not None else getattr(tf, "preset_gradient_opacity", None)
        # checked here too, before _derive, to name the file rather than the tensor
        scale_ok = self._optical_depth(tf.max_extinction, field.shape) <= self.MAX_OPTICAL_DEPTH
        culprit = "extinction_scale" if scale_ok else "opacity_unit_distance" if p.unit_distance is not None else \
            (p.tf_path and f"transfer_function {p.tf_path}" or "tf_extinction")
        self._check_optical_depth(tf.max_extinction * p.scale, field.shape, culprit)

        # -- published parameters (Dr.Jit), then everything derived from them --
        self.field = field
        if field.layout == "float32":          # the bytes layout publishes no voxels (texture.py)
            self.data = field.tensor
        else:
            self.PARAMETERS = {k: v for k, v in self.PARAMETERS.items() if k != "data"}
        self.tf_points = mi.TensorXf(tf.points.astype(np.float32))
        self.tf_color = mi.TensorXf(tf.color.astype(np.float32))
        self.tf_extinction = mi.TensorXf(tf.extinction.astype(np.float32))
        self.tf_albedo = mi.TensorXf(tf.albedo.astype(np.float32))
        self.extinction_scale = mi.Float(p.scale)
        self.gradient_opacity = mi.TensorXf(np.asarray([[0.0, 1.0]] if go is None else go, np.float32))
        self._committed = {}
        self._derive(set(self.PARAMETERS), checked_data=True)   # normalise() checked s

    def _read_properties(self, props):
        """The properties, each checked, as a namespace (files are not read yet)."""
        p = SimpleNamespace()
        p.bits = get_int(props, "bits", 0, lo=1, hi=32) if "bits" in props else None
        p.value_range = get_numbers(props, "range", 2)
        p.raw = None
        if "dimensions" in props:
            p.raw = RawLayout(get_numbers(props, "dimensions", 3, int), get_string(props, "dtype", "uint8"),
                              get_string(props, "byte_order", "little"), get_int(props, "header_bytes", 0))
        p.spacing = get_numbers(props, "spacing", 3)
        if p.spacing is not None:
            for v in p.spacing:
                check_range("spacing", v, 1e-30, 1e30, lo_open=True)
        p.scale = get_float(props, "extinction_scale", 1.0, lo=0.0)
        p.honor_spacing = get_bool(props, "honor_spacing", True)
        p.to_world = get_transform(props, "to_world")
        p.preset = get_string(props, "tf_preset", "") or None
        p.tf_range = get_numbers(props, "tf_range", 2)
        #: the kept part of the unit cube, ((x0, y0, z0), (x1, y1, z1)), or None: all of it
        self.crop = read_crop(props)
        p.gradient_opacity = gradient_opacity.read_property(props)
        p.rescale = get_numbers(props, "rescale", 2) or (1.0, 0.0)
        if not (p.rescale[0] > 0 and abs(p.rescale[0]) < 1e30 and abs(p.rescale[1]) < 1e30):
            raise PreintError(f"rescale: the slope must be > 0 (and both within 1e30), got "
                              f"'{p.rescale[0]:g} {p.rescale[1]:g}'")
        p.unit_distance = (get_float(props, "opacity_unit_distance", 0.0, lo=0.0, lo_open=True)
                           if "opacity_unit_distance" in props else None)
        self.budget_gib = get_float(props, "max_volume_gib", default_budget_gib(), lo=0.0, lo_open=True)
        p.storage = get_string(props, "voxel_storage", "auto")
        if p.storage not in texture.LAYOUTS:
            raise PreintError(f"voxel_storage: expected one of {', '.join(texture.LAYOUTS)}, got '{p.storage}'")
        p.tf_color_space = get_string(props, "tf_color_space", "") or None
        if p.tf_color_space not in (None, "srgb", "linear"):
            raise PreintError(f"tf_color_space: expected 'srgb' or 'linear', got '{p.tf_color_space}'")
        p.volume_src = self._one_of(props, "filename", "data")
        if "transfer_function" not in props and not any(k in props for k in self.TF_KEYS) and p.preset:
            from .paraview import find_preset      # a library preset by name, no file
            p.tf_path, p.preset = find_preset(p.preset)
        else:
            tf_src = self._one_of(props, "transfer_function", *self.TF_KEYS)
            p.tf_path = resolve_path(get_string(props, "transfer_function"), "transfer_function") \
                if tf_src == "transfer_function" else None
        return p

    _read_volume = read_volume_of   # (module level: the class stays readable)

    def _place(self, shape, spacing, honor_spacing, to_world):
        """The box: the physical extent (x, y, z) normalised so that the largest axis is 1.
        It stays fixed afterwards; a new resolution through ``data`` fills it."""
        nz, ny, nx = shape
        extent = np.array([nx, ny, nz], dtype=np.float64)
        if honor_spacing and spacing is not None:
            extent = extent * spacing
            extent = extent / extent.max()
            if not np.all(np.isfinite(extent)) or extent.min() < 1e-6:
                raise PreintError(f"spacing: proportions {' '.join(f'{v:g}' for v in spacing)} make the "
                                  f"box degenerate (extent {' '.join(f'{v:g}' for v in extent)})")
        else:
            extent = np.ones(3)
        self.extent = extent
        self.to_world = to_world @ mi.ScalarTransform4f().scale(mi.ScalarVector3f(extent))
        self.to_local = self.to_world.inverse()
        corners = [self.to_world @ mi.ScalarPoint3f(x, y, z)
                   for x in (0, 1) for y in (0, 1) for z in (0, 1)]
        self.bbox = mi.ScalarBoundingBox3f(corners[0])
        for c in corners[1:]:
            self.bbox.expand(c)

    _read_tf = read_tf_of   # (module level: the class stays readable)

    def read_tf_file(self, path, preset=None):
        """A TF file (the project's JSON or a preset) read as this medium reads its own:
        placed on its data's range and voxel (``tf_placement``): what a TF sweep's keyframes
        must be to match a render of the same file."""
        return TransferFunction.from_json(path, preset, **self.tf_placement)

    @staticmethod
    def _one_of(props, first, *others):
        """Which of a file property and its in-memory form(s) is given: exactly one."""
        given = [k for k in (first,) + others if k in props]
        if first in given and len(given) > 1:
            raise PreintError(f"{first}: give either '{first}' or {' / '.join(others)}, not both "
                              f"(got {', '.join(given)})")
        if not given:
            raise PreintError(f"{first}: required property is missing (or give {' / '.join(others)})")
        if first not in given and len(given) != len(others):
            missing = [k for k in others if k not in given]
            raise PreintError(f"{missing[0]}: required with {', '.join(given)}")
        return given[0] if first in given else others[0]

    # -- scene parameters ------------------------------------------------------
    def traverse(self, callback):
        for name, diff in self.PARAMETERS.items():
            flags = mi.ParamFlags.Differentiable if diff else mi.ParamFlags.NonDifferentiable
            callback.put(name, getattr(self, name), flags)

    def parameters_changed(self, keys=None):
        """Re-derive what depends on ``keys``; a bad value raises, naming its key, and every
        parameter goes back to its last valid value (the next render is the previous one)."""
        keys = set(keys or self.PARAMETERS) & set(self.PARAMETERS)
        try:
            # a gradient that cannot be taken is refused here, at params.update(): inside
            # mi.render, Dr.Jit's custom op would re-raise it in its own words
            from .adjoint import wanted
            wanted(self)
            self._derive(keys)
        except PreintError:
            for name, value in self._committed.items():
                mi.set_property(getattr(self, name), value)
            raise

    def _derive(self, keys, checked_data=False):
        """Checks the published parameters named in ``keys`` and rebuilds what they feed:
        the scalar field and its texture (data), the effective TF and majorant (TF, scale).
        Nothing is assigned until every check has passed."""
        keys = keys & set(self.PARAMETERS)
        if "data" in keys:
            s = self._data_view() if checked_data else self._checked_data()
        # the whole volume's shape (a brick's field is its block of it): the voxel size is
        # the step's unit; a new tensor through traverse is a new whole volume
        shape = s.shape if "data" in keys and not checked_data else self.field.shape
        if keys & {"tf_points", "tf_color", "tf_extinction", "tf_albedo", "extinction_scale"}:
            albedo = np.asarray(self.tf_albedo)
            # a TF edit that changes the point count and leaves the default (zero) albedo
            # alone keeps a pure absorber, not a length mismatch
            if albedo.shape[:1] != tuple(np.asarray(self.tf_points).shape[:1]) and not np.any(albedo):
                albedo = None
            raw_tf = TransferFunction.from_tensors(self.tf_points, self.tf_color, self.tf_extinction, albedo)
            scale = self._checked_scale()
            tf = raw_tf.scaled(scale)
            self._check_optical_depth(tf.max_extinction, shape,
                                      "extinction_scale" if scale != 1 else "tf_extinction")
        elif "data" in keys:   # the bound depends on the voxel size: a new resolution
            self._check_optical_depth(self.tf.max_extinction, shape, "data")
        if "gradient_opacity" in keys:
            nodes = gradient_opacity.checked_nodes(self.gradient_opacity)
        # every check passed: derive
        if "data" in keys or not hasattr(self, "data_key"):
            if "data" in keys and not checked_data:                 # a new tensor: a new field
                self.field = texture.Field(self.data, "float32")
            self.data_key = self.field.key()
            self.voxel_edges = voxel_edges(self.to_world, shape)      # world lengths (x, y, z)
            self.voxel_size = min(self.voxel_edges)                   # the unit of step_size
        if keys & {"tf_points", "tf_color", "tf_extinction", "tf_albedo", "extinction_scale"}:
            if albedo is None:
                self.tf_albedo = mi.TensorXf(tf.albedo.astype(np.float32))
            self.tf = tf                                              # extinction scaled
            self.majorant = tf.max_extinction
        if "gradient_opacity" in keys:
            self.go_nodes = nodes
            self.gradient_opacity_on = not gradient_opacity.is_one(nodes)
            self.go_max = float(nodes[:, 1].max()) if self.gradient_opacity_on else 1.0   # the majorant's factor
        for name in keys:                                             # snapshots to roll back to
            value = getattr(self, name)
            self._committed[name] = type(value)(value)

    gradient_factor = gradient_opacity.factor      # at unit-cube points p (gradient_opacity.py)

    def _optical_depth(self, max_extinction, shape):
        """Optical depth of the smallest voxel edge at extinction ``max_extinction``."""
        return max_extinction * min(voxel_edges(self.to_world, shape))

    def _check_optical_depth(self, max_extinction, shape, culprit):
        tau = self._optical_depth(max_extinction, shape)
        if tau > self.MAX_OPTICAL_DEPTH:
            edge = min(voxel_edges(self.to_world, shape))
            raise PreintError(f"{culprit}: the largest extinction {max_extinction:g} is an optical depth of "
                              f"{tau:g} per voxel (a voxel edge of {edge:.3g} world units: lower the extinction, "
                              f"or to_world's scale), over {self.MAX_OPTICAL_DEPTH:g} (a voxel is opaque long "
                              f"before that)")

    def _checked_data(self):
        t = self.data
        shape = tuple(t.shape)
        if len(shape) == 3:
            shape = shape + (1,)
        if len(shape) != 4 or shape[-1] != 1 or min(shape) < 1:
            raise PreintError(f"data: expected a tensor of shape (nz, ny, nx, 1), got {list(t.shape)}")
        if max(shape) > MAX_DIMENSION:
            raise PreintError(f"data: {max(shape)} voxels along an axis, over {MAX_DIMENSION}")
        s = self._data_view(t, shape)
        if not np.all(np.isfinite(s)):
            raise PreintError(f"data: {int(np.count_nonzero(~np.isfinite(s)))} NaN or infinite value(s)")
        lo, hi = float(s.min()), float(s.max())
        if lo < 0.0 or hi > 1.0:
            raise PreintError(f"data: the normalised scalar must lie in [0, 1], found [{lo:g}, {hi:g}] "
                              f"(clip it, e.g. dr.clip(v, 0, 1))")
        if len(t.shape) == 3:
            mi.set_property(self.data, mi.TensorXf(s[..., None]))
        return s

    def _data_view(self, t=None, shape=None):
        """The published tensor's voxels as a numpy (z, y, x) view of its memory (no copy:
        the macro grid, pre-classification and the references read it)."""
        t = self.data if t is None else t
        shape = tuple(t.shape) if shape is None else shape
        return np.asarray(t, dtype=np.float32).reshape(shape[:3])

    def _checked_scale(self):
        if dr.width(self.extinction_scale) != 1:
            raise PreintError(f"extinction_scale: expected one number, got {dr.width(self.extinction_scale)}")
        v = float(self.extinction_scale[0])
        check_range("extinction_scale", v, 0.0)
        return v

    # -- scalar field -------------------------------------------------------
    # the voxels as the march reads them (texture.py); ``shape`` is the whole volume's
    shape = property(lambda self: self.field.shape)
    #: the float32 texture of the float32 layout (scripts' baseline marchers)
    s_tex = property(lambda self: self.field.tex)

    @property
    def scalar(self):
        """The normalised s of the stored voxels, numpy (z, y, x) float32: a view of the
        published ``data`` (float32 layout) or a copy (bytes layout; references, checks)."""
        return self.field.s_numpy()

    def check_derived(self, what, bytes_per_voxel):
        """Refuse, before it is built, a per-voxel structure (``pre``'s classified volume, the
        lighting's gradient texture) that would take the volume past ``max_volume_gib``."""
        f = self.field
        need = need_gib(f.local_shape, f.nbytes / np.prod(f.local_shape) + bytes_per_voxel)
        if need > self.budget_gib:
            nz, ny, nx = f.local_shape
            raise PreintError(f"{what}: {bytes_per_voxel} bytes a voxel more for the {nx} x {ny} x {nz} volume "
                              f"need about {need:.3g} GiB with it, over max_volume_gib = {self.budget_gib:.3g}")

    def local_ray(self, ray):
        """The ray in unit-cube coordinates; its parameter t is still world distance."""
        to_local = mi.Transform4f(self.to_local)
        return mi.Ray3f(to_local @ ray.o, to_local @ ray.d)

    def eval_scalar(self, p_local):
        return self.field.eval(p_local)

    def exact_kappa(self, p_world):
        """(kappa, s) of the exact TF at s(x), x in world space, times the gradient opacity;
        zero outside the box's crop (what volpath sees; the clip planes are the integrator's)."""
        q = mi.Transform4f(self.to_local) @ p_world
        lo, hi = crop_bounds(self.crop)
        s = self.eval_scalar(q)
        kappa = dr_interp(s, self.tf.points, self.tf.extinction) * \
            (self.gradient_factor(q) if self.gradient_opacity_on else 1.0)
        return dr.select(dr.all((q >= lo) & (q <= hi)), kappa, 0.0), s

    def eval_exact(self, p_world):
        """(kappa, c) of the exact TF at s(x), x in world space; kappa is zero outside the box."""
        kappa, s = self.exact_kappa(p_world)
        return kappa, mi.Color3f(*(dr_interp(s, self.tf.points, self.tf.color[:, i]) for i in range(3)))

    # -- Mitsuba's Medium interface ------------------------------------------
    def get_majorant(self, mei, active=True):
        return mi.UnpolarizedSpectrum(self.majorant * self.go_max)

    def intersect_aabb(self, ray):
        lo, size = mi.Vector3f(self.bbox.min), mi.Vector3f(self.bbox.extents())
        t0, t1 = unit_box_interval((ray.o - lo) / size, ray.d / size)
        return t1 >= t0, t0, t1

    def get_scattering_coefficients(self, mei, active=True):
        # sigma_t = kappa(s(x)) of the exact TF; sigma_s = albedo(s) sigma_t; sigma_n = majorant - sigma_t
        kappa, s = self.exact_kappa(mei.p)
        kappa = dr.select(mi.Bool(active), kappa, 0.0)
        sigma_t = mi.UnpolarizedSpectrum(kappa)
        sigma_n = mi.UnpolarizedSpectrum(self.majorant * self.go_max) - sigma_t
        if not self.tf.scatters:
            return mi.UnpolarizedSpectrum(0.0), sigma_n, sigma_t
        albedo = mi.Color3f(*(dr_interp(s, self.tf.points, self.tf.albedo[:, i]) for i in range(3)))
        sigma_s = albedo * kappa if mi.is_rgb else mi.UnpolarizedSpectrum(mi.luminance(albedo) * kappa)
        return sigma_s, sigma_n, sigma_t

    def to_string(self):
        nz, ny, nx = self.shape
        return (f"TFMedium[filename='{self.filename}', resolution={nx}x{ny}x{nz}, "
                f"tf='{self.tf_source}', extinction_scale={float(self.extinction_scale[0]):g}, "
                f"majorant={self.majorant:g}]")


mi.register_medium("tfmedium", lambda props: TFMedium(props))
