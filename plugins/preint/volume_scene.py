"""The scene of a volume file, ParaView's way: what ``preint render VOLUME`` and ``preint view``
render (the command line's flags are ``preint_cli.volume_flags``; the options here are any
object with their names as attributes, an ``argparse.Namespace`` or the viewer's).

The camera follows ParaView's (VTK's) conventions: it starts on +z of the volume's centre
looking down -z with +y up, at the distance where the box's bounding sphere fills a 30
degree vertical view angle (``vtkRenderer::ResetCamera``); ``--azimuth`` rotates it about
the view-up axis through the centre, then ``--elevation`` about its right axis
(``vtkCamera::Azimuth``, ``Elevation``; positive elevation moves the camera up);
``--zoom`` divides the view angle (or, with ``--ortho``, the parallel scale) as
``vtkCamera::Zoom`` does.  ``--view anterior|posterior|left|right|superior|inferior`` starts
from 3D Slicer's view instead, in the patient frame a NRRD header gives (else the axes are
taken as LPS: x to the patient's left, y posterior, z superior).  The scene is written as Mitsuba XML (``--save-scene``) and the
render loads that very text, so the saved scene renders the same image.
"""
import math
import os
import re
from xml.sax.saxutils import quoteattr

import numpy as np

#: What ``tfmedium`` reads; anything else is taken for a scene file
VOLUME_SUFFIXES = (".nrrd", ".nhdr", ".npy", ".vol", ".raw")
#: ParaView's defaults: the view angle, the background, the colour map
VIEW_ANGLE = 30.0
#: ParaView's default background as ParaView shows it: display (sRGB-encoded) values
BACKGROUND_DISPLAY = (0.32, 0.34, 0.43)
#: ... made linear, the render's colour space (sRGB's decoding; every value is above its
#: linear toe): a PNG then shows ParaView's (82, 87, 110), not (153, 157, 175)
BACKGROUND = tuple(round(((v + 0.055) / 1.055) ** 2.4, 6) for v in BACKGROUND_DISPLAY)
DEFAULT_PRESET = "Cool to Warm"
#: 3D Slicer's views: (the camera's side of the volume, the view's up) in the patient frame
#: (LPS: x to the patient's left, y posterior, z superior); a superior or inferior view has
#: the anterior up
VIEWS = {"anterior": ((0, -1, 0), (0, 0, 1)), "posterior": ((0, 1, 0), (0, 0, 1)),
         "left": ((1, 0, 0), (0, 0, 1)), "right": ((-1, 0, 0), (0, 0, 1)),
         "superior": ((0, 0, 1), (0, -1, 0)), "inferior": ((0, 0, -1), (0, -1, 0))}
MAX_SIZE = 16384


#: Every option and its default, as ``preint render``'s flags give them (``preint_cli.volume_flags``;
#: a test checks that the two agree)
DEFAULTS = dict(preset=None, tf=None, range=None, rescale=None, spacing=None, opacity_unit_distance=None,
                crop=None, clip=None, size="512x512", view=None, azimuth=0.0, elevation=0.0, zoom=1.0, pan=None, ortho=False,
                background=None, classification=None, blend=None, step=1.0, shading=None, light=None, bits=None,
                dimensions=None, dtype=None, byte_order=None, header_bytes=None, save_scene=None)


def options(path, spp=None, **given):
    """The options of the volume at ``path`` as an object (attribute per option), the
    defaults filled in: what ``check_flags`` and ``scene_xml`` take from Python (the
    command line gives its ``argparse.Namespace``).  An unknown name is refused."""
    import types
    unknown = sorted(set(given) - set(DEFAULTS))
    if unknown:
        raise FlagError(f"{unknown[0]}: not an option of a volume scene (have: {', '.join(DEFAULTS)})")
    values = {**DEFAULTS, **given}
    flags = [("--" + name.replace("_", "-"), name, default) for name, default in DEFAULTS.items()]
    return types.SimpleNamespace(scene=str(path), spp=spp, define=None, volume_flags=flags, **values)


#: --shading's values: whether each lights the volume
LIT = {"none": False, "phong": True}


class FlagError(ValueError):
    """A bad option, found before anything is loaded: one line naming it.  The message marks
    option names as `name`; ``str()`` gives them as Python's keywords (``zoom``), ``cli()`` as
    the command line's flags (``--zoom``)."""

    def __str__(self):
        return re.sub(r"`(\w+)`", r"\1", self.args[0])

    def cli(self):
        return re.sub(r"`(\w+)`", lambda m: "--" + m.group(1).replace("_", "-"), self.args[0])


def is_volume(path):
    return os.path.splitext(path)[1].lower() in VOLUME_SUFFIXES


def check_flags(args):
    """Every volume flag checked (one line naming it), before anything is read.  A scene
    file takes none of them."""
    if not is_volume(args.scene):
        given = [name for flag, name, default in args.volume_flags if getattr(args, name) != default]
        if given:
            raise FlagError(f"`{given[0]}`: applies to a volume file ({', '.join(VOLUME_SUFFIXES)}), "
                            f"not to the scene {args.scene}")
        return
    if args.define:
        raise FlagError("-D: fills a scene file's $defaults; a volume takes flags (`size`, `preset`, ...)")
    if args.preset is not None and not args.preset.strip():
        raise FlagError("`preset`: an empty name (the presets: preint presets)")
    if getattr(args, "view", None) is not None and args.view not in VIEWS:
        raise FlagError(f"`view`: one of {', '.join(VIEWS)}, got '{str(args.view)[:40]}'")
    check_camera(args)
    args.size_wh = parse_size(args.size)
    args.background_rgb = BACKGROUND if args.background is None else \
        parse_numbers("`background`", args.background, 3, lo=0.0)
    args.light_angles = parse_numbers("`light`", args.light, 2) if args.light else None
    if args.light and args.shading is None:        # a light is asked for: it shades the volume
        args.shading = "phong"
    args.shading = args.shading or "none"
    if args.shading not in LIT:
        raise FlagError(f"`shading`: one of {', '.join(LIT)}, got {str(args.shading)[:30]}")
    args.lit = LIT[args.shading]                   # read once: the rest asks args.lit
    if args.light and not args.lit:
        raise FlagError("`light`: lights the volume only with `shading` phong (given `shading` none)")
    if args.spacing is not None and not all(math.isfinite(v) and 0 < v <= 1e30 for v in args.spacing):
        raise FlagError(f"`spacing`: needs 3 finite numbers in (0, 1e30], got {' '.join(f'{v:g}' for v in args.spacing)}")
    d = args.opacity_unit_distance
    if d is not None and not (math.isfinite(d) and 0 < d <= 1e30):
        raise FlagError(f"`opacity_unit_distance`: must lie in (0, 1e30] (world length), got {d:g}")
    if args.range is not None and not (all(math.isfinite(v) for v in args.range) and args.range[0] < args.range[1]):
        raise FlagError(f"`range`: needs finite LO < HI, got {args.range[0]:g} {args.range[1]:g}")
    if args.tf is not None:
        from preint.files import problem     # (the variant is set: the library imports)
        line = problem("`tf`", args.tf, os.path.abspath(args.tf))
        if line:
            raise FlagError(line)
    raw = (args.dimensions, args.dtype, args.byte_order, args.header_bytes)
    if any(v is not None for v in raw[1:]) and args.dimensions is None:
        raise FlagError("`dtype`, `byte_order` and `header_bytes`: describe a raw file; give `dimensions` too")
    if os.path.splitext(args.scene)[1].lower() == ".raw" and args.dimensions is None:
        raise FlagError(f"`dimensions`: a raw file needs its voxels X Y Z ({args.scene})")
    if args.save_scene and os.path.splitext(args.save_scene)[1].lower() != ".xml":
        raise FlagError(f"`save_scene`: must end in .xml, got '{args.save_scene}'")


def check_camera(args):
    """The camera's turn, zoom and pan and the step (a volume's, or the viewer's of a scene file)."""
    if getattr(args, "pan", None) is not None and not all(math.isfinite(v) and abs(v) <= 1e3 for v in args.pan):
        raise FlagError(f"`pan`: needs 2 finite numbers in [-1000, 1000] (box radii), got "
                        f"{' '.join(f'{v:g}' for v in args.pan)}")
    for name in ("azimuth", "elevation"):
        if not math.isfinite(getattr(args, name)):
            raise FlagError(f"`{name}`: must be a finite number, got {getattr(args, name)}")
    if not (math.isfinite(args.zoom) and 1e-3 <= args.zoom <= 1e3):
        raise FlagError(f"`zoom`: must lie in [0.001, 1000], got {args.zoom:g}")
    if not (math.isfinite(args.step) and args.step > 0):
        raise FlagError(f"`step`: must be > 0 (voxels), got {args.step:g}")


def parse_size(text):
    parts = text.lower().split("x")
    try:
        w, h = (int(v) for v in parts)
    except ValueError:
        raise FlagError(f"`size`: expected WxH (e.g. 800x600), got '{text}'")
    if not (1 <= w <= MAX_SIZE and 1 <= h <= MAX_SIZE):
        raise FlagError(f"`size`: width and height must lie in [1, {MAX_SIZE}], got '{text}'")
    return w, h


#: Largest magnitude a flag's number may have: the scene holds it as float32 (1e39 became inf)
MAX_FLAG_NUMBER = 1e38


def parse_numbers(flag, text, count, lo=None):
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) != count or not all(math.isfinite(x) and abs(x) <= MAX_FLAG_NUMBER for x in v) \
            or (lo is not None and min(v) < lo):
        bound = f", each >= {lo:g}" if lo is not None else ""
        raise FlagError(f"{flag}: expected {count} comma-separated finite numbers{bound} (at most "
                        f"{MAX_FLAG_NUMBER:g} in magnitude), got '{text[:60]}'")
    return v


def rotation(axis, degrees):
    """3x3 right-handed rotation about ``axis`` (vtkTransform::RotateWXYZ)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    t = math.radians(degrees)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(t) * K + (1 - math.cos(t)) * K @ K


#: A NRRD 'space' -> the signs that take its axes to left-posterior-superior (DICOM's, LPS)
PATIENT_SPACES = {"left-posterior-superior": (1, 1, 1), "lps": (1, 1, 1),
                  "right-anterior-superior": (-1, -1, 1), "ras": (-1, -1, 1),
                  "left-anterior-superior": (1, -1, 1), "las": (1, -1, 1)}


def patient_axes(path):
    """3x3 whose column k is the patient-frame (LPS) direction of the volume's axis k (x, y,
    z of its box), from a NRRD header's 'space' and 'space directions'; None where the file
    gives no patient frame (then the axes are taken as LPS themselves)."""
    if os.path.splitext(path)[1].lower() not in (".nrrd", ".nhdr"):
        return None
    from .volume import nrrd_fields
    fields = nrrd_fields(path) or {}
    signs = PATIENT_SPACES.get(fields.get("space", "").lower())
    dirs = re.findall(r"\(([^)]*)\)", fields.get("space directions", ""))
    if signs is None or len(dirs) != 3:
        return None
    try:
        D = np.array([[float(v) for v in d.split(",")] for d in dirs]).T      # columns: the axes
    except ValueError:
        return None
    if D.shape != (3, 3) or not np.all(np.isfinite(D)) or abs(np.linalg.det(D)) < 1e-12 * np.abs(D).max() ** 3:
        return None
    D = np.diag(np.asarray(signs, np.float64)) @ D
    return D / np.linalg.norm(D, axis=0, keepdims=True)


def view_vectors(path, view):
    """(the camera's side, up) in the box's frame for a Slicer view name (VIEWS), through the
    file's patient frame (``volume.patient_axes``; none: the axes are LPS); None: ParaView's
    +z with +y up."""
    if view is None:
        return None
    A = patient_axes(path)
    side, up = (np.asarray(v, np.float64) for v in VIEWS[view])
    if A is not None:
        side, up = np.linalg.solve(A, side), np.linalg.solve(A, up)
    side = side / np.linalg.norm(side)
    up = up - side * float(up @ side)
    return side, up / np.linalg.norm(up)


def camera(box_min, box_max, azimuth=0.0, elevation=0.0, zoom=1.0, ortho=False, pan=None, view=None):
    """(origin, target, up, view angle in degrees or parallel scale) of ParaView's camera
    reset onto the box (from +z, +y up; or from ``view``'s (side, up), ``view_vectors``),
    turned by azimuth then elevation, zoomed; ``pan`` (dx, dy) moves the camera and its
    focal point along the view's right and up by these multiples of the box's bounding
    radius (the viewer's shift-drag)."""
    lo, hi = np.asarray(box_min, np.float64), np.asarray(box_max, np.float64)
    focal = 0.5 * (lo + hi)
    radius = 0.5 * float(np.linalg.norm(hi - lo))
    distance = radius / math.sin(math.radians(VIEW_ANGLE) / 2)
    offset, up = np.array([0.0, 0.0, distance]), np.array([0.0, 1.0, 0.0])
    if view is not None:
        offset, up = distance * np.asarray(view[0], np.float64), np.asarray(view[1], np.float64)
    R = rotation(up, azimuth)                    # about the view up, through the focal point
    offset, up = R @ offset, R @ up
    right = np.cross(-offset, up)                # the direction of projection x view up
    R = rotation(-right, elevation)              # vtkCamera::Elevation: about -(camera x axis)
    offset, up = R @ offset, R @ up
    scale = radius / zoom if ortho else VIEW_ANGLE / zoom
    up = up / np.linalg.norm(up)
    if pan is not None and any(pan):
        right = np.cross(-offset, up)
        focal = focal + radius * (pan[0] * right / np.linalg.norm(right) + pan[1] * up)
    return focal + offset, focal, up, scale


def medium_xml(args, path):
    """The tfmedium's properties as XML lines."""
    lines = [f'<string name="filename" value={quoteattr(path)}/>']
    if args.tf:
        lines.append(f'<string name="transfer_function" value={quoteattr(os.path.abspath(args.tf))}/>')
    if args.preset is not None or not args.tf:
        lines.append(f'<string name="tf_preset" value={quoteattr(DEFAULT_PRESET if args.preset is None else args.preset)}/>')
    for name, values in (("tf_range", args.range), ("rescale", args.rescale), ("crop", args.crop),
                         ("spacing", args.spacing)):
        if values is not None:
            lines.append(f'<string name="{name}" value="{" ".join(repr(v) for v in values)}"/>')
    if args.opacity_unit_distance is not None:
        lines.append(f'<float name="opacity_unit_distance" value="{args.opacity_unit_distance!r}"/>')
    if args.bits is not None:
        lines.append(f'<integer name="bits" value="{args.bits}"/>')
    if args.dimensions is not None:
        lines.append(f'<string name="dimensions" value="{" ".join(str(v) for v in args.dimensions)}"/>')
        for name, value in (("dtype", args.dtype), ("byte_order", args.byte_order)):
            if value is not None:
                lines.append(f'<string name="{name}" value={quoteattr(value)}/>')
        if args.header_bytes is not None:
            lines.append(f'<integer name="header_bytes" value="{args.header_bytes}"/>')
    return lines


def scene_xml(args, mi):
    """The scene of the volume ``args.scene`` and the flags, as Mitsuba XML text (the
    volume is read once here to learn its box from its spacing)."""
    path = os.path.abspath(args.scene)
    if not os.path.isfile(path):
        raise FlagError(f"volume: file not found: {path}")
    integrator = ['<integrator type="preint">', f'<float name="step_size" value="{args.step!r}"/>']
    clip = " ".join(repr(v) for plane in args.clip for v in plane) if args.clip else None
    for name, value in (("classification", args.classification), ("blend", args.blend), ("clip_planes", clip),
                        ("shading", "phong" if args.lit else None)):
        if value is not None:        # given: the integrator checks it (and its combinations)
            integrator.append(f'<string name="{name}" value={quoteattr(value)}/>')
    integrator.append('</integrator>')
    mi.load_string(f'<integrator version="3.0.0" type="preint">{"".join(integrator[1:-1])}</integrator>')   # checked first
    med = medium_xml(args, path)
    medium = mi.load_string('<medium version="3.0.0" type="tfmedium">' + "".join(med) + "</medium>")
    ext = [float(v) for v in medium.extent]
    origin, target, up, scale = camera([0, 0, 0], ext, args.azimuth, args.elevation, args.zoom, args.ortho,
                                       getattr(args, "pan", None), view_vectors(path, getattr(args, "view", None)))
    w, h = args.size_wh
    vec = lambda v: ", ".join(repr(float(x)) for x in v)
    if args.ortho:   # Mitsuba's orthographic film spans x in [-1, 1]: scale by the half-width
        half_w = scale * w / h
        sensor = ['<sensor type="orthographic">', '<transform name="to_world">',
                  f'<scale value="{half_w!r}, {half_w!r}, 1"/>',
                  f'<lookat origin="{vec(origin)}" target="{vec(target)}" up="{vec(up)}"/>', '</transform>']
    else:
        sensor = ['<sensor type="perspective">', f'<float name="fov" value="{scale!r}"/>',
                  '<string name="fov_axis" value="y"/>', '<transform name="to_world">',
                  f'<lookat origin="{vec(origin)}" target="{vec(target)}" up="{vec(up)}"/>', '</transform>']
    spp = args.spp or 1
    sensor += ['<sampler type="stratified">', f'<integer name="sample_count" value="{spp}"/>',
               f'<boolean name="jitter" value="{"true" if spp > 1 else "false"}"/>', '</sampler>',
               '<film type="hdrfilm">', f'<integer name="width" value="{w}"/>', f'<integer name="height" value="{h}"/>',
               '<rfilter type="box"/>', '</film>', '</sensor>']
    lights = []
    if args.lit:     # a headlight unless --light: angles from the view direction
        az, el = args.light_angles or (0.0, 0.0)
        view = (target - origin) / np.linalg.norm(target - origin)
        R = rotation(up, az)
        d = R @ view
        d = rotation(np.cross(d, R @ up), el) @ d
        # id "headlight": set from the view, it turns with the camera in animations (frames.py)
        lights = ['<emitter type="directional" id="headlight">', f'<vector name="direction" value="{vec(d)}"/>',
                  '<rgb name="irradiance" value="1, 1, 1"/>', '</emitter>']
    bg = vec(args.background_rgb)
    # the medium at scene level with an id: mi.traverse keys are volume.tf_color, ... (inside
    # its shape they were Mitsuba's object_<address>.interior_medium..., new every run)
    box = ['<medium type="tfmedium" id="volume">'] + med + ['</medium>', '<shape type="cube">',
           '<transform name="to_world">', '<scale value="0.5"/>', '<translate value="0.5, 0.5, 0.5"/>',
           f'<scale value="{vec(ext)}"/>', '</transform>', '<bsdf type="null"/>', '<ref name="interior" id="volume"/>',
           '</shape>']
    body = integrator + sensor + [f'<emitter type="constant"><rgb name="radiance" value="{bg}"/></emitter>'] \
        + lights + box
    comment = f"<!-- written by preint render {os.path.basename(path)}: ParaView's camera, see preint_cli/volume_scene.py -->"
    return "\n".join([comment, '<scene version="3.0.0">'] + ["    " + line for line in body] + ["</scene>"]) + "\n"
