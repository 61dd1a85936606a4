"""Loading what the command line renders: the variant and the plugins, a scene file (with
-D defaults) or a scene made from a volume and its flags, checked before any work."""
import os
import re
import sys

from .errors import UsageError, error_message
from .output import check_output, write_atomic


def parse_defines(items):
    params = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise UsageError(f"-D: expected name=value, got '{item}'")
        params[name] = value
    return params


def load_variant(variant):
    """Set the variant, then import and register the plugins for it."""
    import mitsuba as mi
    if variant not in mi.variants():
        raise UsageError(f"--variant: '{variant}' is not available (have: {', '.join(mi.variants())})")
    if variant.startswith("cuda"):
        import drjit as dr
        if not dr.has_backend(dr.JitBackend.CUDA):
            raise UsageError(f"--variant: '{variant}' needs a CUDA GPU and its driver, which this machine does "
                             f"not have; use llvm_ad_rgb or llvm_ad_mono")
    if "spectral" in variant or "polarized" in variant or variant.startswith("scalar"):
        raise UsageError(f"--variant: '{variant}' is not supported; use an RGB or mono LLVM (or CUDA) variant, "
                         f"e.g. llvm_ad_rgb")
    mi.set_variant(variant)
    import preint
    preint.register()
    return mi


def file_problem(name, path, shown=None):
    """Refuse a path that is not a regular file in one line: missing, or what it is (a
    folder, a FIFO, a device, a symbolic-link loop)."""
    from preint.files import problem
    line = problem(name, path, shown)
    if line:
        raise UsageError(line)


#: --spp's largest value: the integrator's (a larger one reached Mitsuba's XML parser, which
#: could not read it, or its sampler, which rounded it up)
MAX_SPP = 1 << 20


def check_spp(spp):
    if spp is not None and not 1 <= spp <= MAX_SPP:
        raise UsageError(f"--spp: samples per pixel must lie in [1, {MAX_SPP}], got {str(spp)[:30]}")


def format_of(path):
    """The file's format as its name says it ('.nii.gz', '.npz', ...)."""
    name = os.path.basename(path).lower()
    stem, ext = os.path.splitext(name)
    return os.path.splitext(stem)[1] + ext if ext in (".gz", ".bz2", ".xz") else ext


def check_format(path):
    """A file that is neither a volume (by its suffix) nor XML (its first character is '<'):
    refused naming its format, instead of Mitsuba's XML parser failing on it."""
    from preint import volume_scene         # (the variant is set: the library imports)
    if volume_scene.is_volume(path) or format_of(path) == ".xml":
        return
    with open(path, "rb") as f:
        head = f.read(256).lstrip(b"\xef\xbb\xbf \t\r\n")
    if not head.startswith(b"<"):
        fmt = format_of(path) or "(no suffix)"
        raise UsageError(f"{path}: unsupported format '{fmt}': a volume is {', '.join(volume_scene.VOLUME_SUFFIXES)} "
                         f"and a scene Mitsuba XML (convert e.g. a .npz or NIfTI volume with numpy.save to .npy)")


#: How deep includes of includes are followed (Mitsuba's own loader has no bound)
MAX_INCLUDE_DEPTH = 16


def check_includes(path, depth=0):
    """Every ``<include filename=...>`` of a scene file (and theirs) a regular file, before
    Mitsuba's loader opens them: an include of a FIFO blocked it for ever.  A name with a
    $default is left to the loader."""
    import xml.etree.ElementTree as ET
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError, UnicodeError):
        return                              # the loader's own message names what is wrong
    for el in root.iter("include"):
        name = el.get("filename") or ""
        if not name or "$" in name:
            continue
        full = name if os.path.isabs(name) else os.path.join(os.path.dirname(os.path.abspath(path)), name)
        file_problem(f"include in {os.path.basename(path)}", full)
        if depth >= MAX_INCLUDE_DEPTH:
            raise UsageError(f"include in {os.path.basename(path)}: includes nest deeper than {MAX_INCLUDE_DEPTH} "
                             f"(a loop?): {full}")
        check_includes(full, depth + 1)


def check_scene(args):
    """The scene file or volume and its flags, checked before anything is loaded."""
    from preint import volume_scene
    file_problem("volume" if volume_scene.is_volume(args.scene) else "scene", args.scene,
                 os.path.abspath(args.scene))
    check_format(args.scene)
    if not volume_scene.is_volume(args.scene):
        check_includes(args.scene)
    try:
        volume_scene.check_flags(args)
    except volume_scene.FlagError as e:
        raise UsageError(e.cli())
    if getattr(args, "save_scene", None):
        check_output("--save-scene", args.save_scene, (".xml",))


def load_scene(args, mi):
    """(scene, source): the scene of a scene file (with -D defaults) or the one made from a
    volume and its flags (written to --save-scene when asked); ``source`` loads it again
    elsewhere (a Dask worker): ("file", path, defines) or ("xml", text, {}).  ``save_scene``
    writes it for --save-scene once the run has succeeded.  With --bricks
    the tfmedium reads one voxel of its file (the client never holds the volume)."""
    from preint import volume_scene
    if not volume_scene.is_volume(args.scene):
        source = ("file", os.path.abspath(args.scene), parse_defines(args.define))
    else:
        try:
            text = volume_scene.scene_xml(args, mi)
        except volume_scene.FlagError as e:
            raise UsageError(e.cli())
        source = ("xml", text, {})
    try:
        brick = None
        if getattr(args, "bricks", None) is not None:    # the client reads one voxel of the volume
            from preint import distributed
            brick = distributed.header_spec()
        scene = load_source(mi, source, brick)
    except Exception as e:                  # a missing volume: say how to give one
        message = error_message(e)
        if "filename: file not found: " not in message:
            raise
        for python_hint in ("; write it with: ", "; a scene with a $volume default"):   # the medium's, for Python
            message = message.split(python_hint)[0]
        raise UsageError(message + missing_volume_hint(args.scene, message)) from e
    import preint
    preint.check(scene)                     # the cube, film, step, emitters: before any work
    return scene, source


def save_scene(args, source):
    """--save-scene: the scene made from a volume and its flags, once the render has
    succeeded (a failed or interrupted run leaves nothing behind)."""
    if source[0] == "xml" and getattr(args, "save_scene", None):
        write_atomic(args.save_scene, lambda tmp: open(tmp, "w").write(source[1]))


def missing_volume_hint(scene, message):
    """How to get the volume a scene misses: the example volumes the package generates, or
    -D volume=... for a scene that declares that default (the shipped ones do)."""
    from preint import synthetic
    path = message.split("filename: file not found: ", 1)[1].split(" (given as")[0]
    name = os.path.basename(path)
    if name in synthetic.GENERATED:
        return f"; write it with: preint example {os.path.splitext(name)[0]} -o {path}"
    try:
        with open(scene) as f:
            declares = '<default name="volume"' in f.read()
    except OSError:
        declares = False
    return "; point the scene at your volume with -D volume=/path/to/volume" if declares else ""


def load_source(mi, source, brick=None):
    """The scene; a sampler whose sample_count Mitsuba rounded up from 0 or less (it warns
    "rounding to 1" only then: 1 is square) is refused, where it rendered 1 spp."""
    from preint.frames import load_source as load

    class Warnings(mi.Appender):
        def __init__(self):
            super().__init__()
            self.seen = []

        def append(self, level, text):
            if level == mi.LogLevel.Warn:
                self.seen.append(text)

        def log_progress(self, *args):
            pass
    warnings, logger = Warnings(), mi.logger()
    logger.add_appender(warnings)
    try:
        scene = load(source, brick)
    finally:
        logger.remove_appender(warnings)
    for text in warnings.seen:
        m = re.search(r"\[(\w*Sampler)\] Sample count .*rounding to 1$", text.strip())
        if m:
            raise UsageError(f"sample_count: the {m.group(1)}'s sample_count is below 1 (Mitsuba rounded it "
                             f"to 1); give 1 or more")
    return scene


def describe_volume(args, scene):
    """The volume's line (voxel type, raw range, an absolute preset's data values, the share
    of voxels visible) and a warning where the TF and the data barely meet, on stderr; not for
    a bricked load (it read one voxel)."""
    if getattr(args, "bricks", None) is not None:
        return
    from preint import volume_info, volume_scene
    from preint.scene import find_tfmedium
    info = volume_info.describe(find_tfmedium(scene, "volume"))
    option = (lambda name: "--" + name.replace("_", "-")) if volume_scene.is_volume(args.scene) else (lambda n: n)
    print(f"preint: {info.line(option)}", file=sys.stderr)
    warning = info.warning(option)
    if warning:
        print(f"preint: warning: {warning}", file=sys.stderr)
