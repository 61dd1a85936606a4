"""``preint`` command line: render a scene or a volume, compare two images.

    preint render SCENE.xml -o OUT.exr|OUT.png [--spp N] [-D name=value ...] [--variant V]
    preint render VOLUME -o OUT.png [--preset NAME | --tf FILE.json] [--range LO HI] [--size WxH]
                  [--azimuth DEG] [--elevation DEG] [--zoom F] [--ortho] [--background R,G,B]
                  [--classification M] [--step S] [--spp N] [--shading phong] [--light AZ,EL]
                  [--save-scene S.xml]
    preint compare TEST REFERENCE [--json OUT.json] [--heatmap OUT.png]
    preint animate SCENE.xml (--turntable N | --camera-path PATH.json) -o frames/frame_%04d.png
                   [--video OUT.mp4] [--fps F] [--spp N] [-D name=value ...]
                   [--workers K | --scheduler ADDRESS]
    preint example NAME -o OUT.npy
    preint presets

A package of its own because ``import preint`` needs a Mitsuba variant already
set, and the CLI is what sets it (``--variant``).
"""
import argparse
import contextlib
import os
import re
import signal
import sys
import tempfile
import threading

import numpy as np

from . import volume_scene

MARK = "PreintError: "  # how Mitsuba's XML-loader wrapper shows our exception


class UsageError(ValueError):
    """A bad command line, found before any plugin is loaded."""


def plugin_message(exc):
    """The plugin's own sentence from inside Mitsuba's XML-loader wrapper, if there is one."""
    text = str(exc)
    i = text.rfind(MARK)
    if i < 0:
        return None
    return text[i + len(MARK):].splitlines()[0].strip()


def _mitsuba_text(text):
    """One line from a Mitsuba message: no ``[parser.cpp:N]`` tag, the list lines that name
    the culprit (``Found 1 unreferenced property ...:\n  - float "shade": 1``) kept, and
    for a wrapped Python traceback its final ``Type: message`` line."""
    lines = [ln.rstrip() for ln in text.strip().splitlines() if ln.strip()]
    if not lines:
        return ""
    strip = lambda ln: re.sub(r"^\[[\w.]+:\d+\]\s*", "", ln.strip())
    head = strip(lines[0])
    if "Traceback (most recent call last)" in text:
        head = head.split("Traceback (most recent call last)")[0].rstrip(": ")
        tail = next((ln.strip() for ln in reversed(lines) if not ln.startswith(" ")
                     and not ln.startswith("Traceback")), "")
        return f"{head}: {tail}" if head and tail else (tail or head)
    items = [ln.strip()[2:] for ln in lines[1:] if ln.strip().startswith("- ")]
    if head.endswith(":") and items:
        head = f"{head} {'; '.join(items[:5])}{' ...' if len(items) > 5 else ''}"
    return head


def error_message(exc):
    """Our own sentence: from the exception, its causes (mi.render chains them) or
    the text of Mitsuba's XML-loader wrapper; else Mitsuba's own message, one line,
    with the part that names the culprit."""
    e, seen = exc, set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, UsageError) or type(e).__name__ == "PreintError":
            return str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        if plugin_message(e):
            return plugin_message(e)
        e = e.__cause__ or e.__context__
    # no message of ours: the innermost exception that says something else than "see above"
    e, chain = exc, []
    while e is not None and len(chain) < 16:
        chain.append(e)
        e = e.__cause__ or e.__context__
    for e in reversed(chain):
        text = _mitsuba_text(str(e))
        if text and "(see above)" not in text:
            return text if isinstance(e, RuntimeError) or ":" in text else f"{type(e).__name__}: {text}"
    return type(exc).__name__


def write_image(img, path):
    """Write EXR (linear) or PNG (sRGB, 8 bit) via a temporary file, then rename."""
    import mitsuba as mi
    ext = os.path.splitext(path)[1].lower()
    bmp = mi.Bitmap(img)
    if ext == ".png":
        bmp = bmp.convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, srgb_gamma=True)
    write_atomic(path, bmp.write)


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


def check_output(opt, path, exts, noun="", create=False):
    """A file to write: one of the suffixes ``exts``, into a folder that exists (``create``:
    or that can be made, under a writable folder)."""
    if os.path.splitext(path)[1].lower() not in exts:
        listed = exts[0] if len(exts) == 1 else ", ".join(exts[:-1]) + " or " + exts[-1]
        raise UsageError(f"{opt}: {noun + ' ' if noun else ''}must end in {listed}, got '{path}'")
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(folder):
        why = unwritable(folder)
        if why:
            raise UsageError(f"{opt}: cannot write into {folder} ({why})")
        return
    if not create:
        raise UsageError(f"{opt}: folder does not exist: {folder}")
    parent = folder
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent) or not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{opt}: cannot make the folder {folder} ({parent} is not a writable folder)")


def unwritable(folder):
    """Why a file cannot be written into ``folder`` (None if it can): tried, not guessed
    from the permission bits (root passes those; a read-only mount or a full disk does not)."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=f"{TEMP_PREFIX}{os.getpid()}-", suffix=".probe", dir=folder)
    except OSError as e:
        return e.strerror or str(e)
    try:
        os.write(fd, bytes(1 << 16))
        os.fsync(fd)
    except OSError as e:
        return e.strerror or str(e)
    finally:
        os.close(fd)
        os.remove(tmp)
    return None


def check_scene(args):
    """The scene file or volume and its flags, checked before anything is loaded."""
    if not os.path.isfile(args.scene):
        what = "volume" if volume_scene.is_volume(args.scene) else "scene"
        raise UsageError(f"{what}: file not found: {os.path.abspath(args.scene)}")
    try:
        volume_scene.check_flags(args)
    except volume_scene.FlagError as e:
        raise UsageError(str(e))
    if getattr(args, "save_scene", None):
        check_output("--save-scene", args.save_scene, (".xml",))


def load_scene(args, mi):
    """(scene, source): the scene of a scene file (with -D defaults) or the one made from a
    volume and its flags (written to --save-scene when asked); ``source`` loads it again
    elsewhere (a Dask worker): ("file", path, defines) or ("xml", text, {}).  With --bricks
    the tfmedium reads one voxel of its file (the client never holds the volume)."""
    if not volume_scene.is_volume(args.scene):
        source = ("file", os.path.abspath(args.scene), parse_defines(args.define))
    else:
        try:
            text = volume_scene.scene_xml(args, mi)
        except volume_scene.FlagError as e:
            raise UsageError(str(e))
        source = ("xml", text, {})
    try:
        if getattr(args, "bricks", None) is not None:
            from preint import bricks, distributed
            with bricks.loading(distributed.header_spec()):
                scene = load_source(mi, source)
        else:
            scene = load_source(mi, source)
    except Exception as e:                  # a missing volume: say how to give one
        message = error_message(e)
        if "filename: file not found: " not in message:
            raise
        raise UsageError(message + missing_volume_hint(args.scene, message)) from e
    import preint
    preint.check(scene)                     # the cube, film, step, emitters: before any work
    if source[0] == "xml" and args.save_scene:
        write_atomic(args.save_scene, lambda tmp: open(tmp, "w").write(source[1]))
    return scene, source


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


def cmd_example(args):
    """Write one of the package's generated volumes (no data needed: they are made in code)."""
    load_variant(args.variant)
    from preint import synthetic
    names = {os.path.splitext(k)[0]: k for k in synthetic.GENERATED}
    if args.name not in names:
        raise UsageError(f"example: unknown name '{args.name}' (one of {', '.join(names)})")
    check_output("-o", args.output, (".npy",), "the volume")
    volume = synthetic.GENERATED[names[args.name]]()
    write_atomic(args.output, lambda tmp: np.save(tmp, volume))
    print(f"preint: wrote {args.output} ({' x '.join(str(n) for n in volume.shape[::-1])} voxels, {volume.dtype})")


def load_source(mi, source):
    """The scene; a sampler whose sample_count Mitsuba rounded up from 0 or less (it warns
    "rounding to 1" only then: 1 is square) is refused, where it rendered 1 spp."""
    kind, value, defines = source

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
        scene = mi.load_file(value, **defines) if kind == "file" else mi.load_string(value)
    finally:
        logger.remove_appender(warnings)
    for text in warnings.seen:
        m = re.search(r"\[(\w*Sampler)\] Sample count .*rounding to 1$", text.strip())
        if m:
            raise UsageError(f"sample_count: the {m.group(1)}'s sample_count is below 1 (Mitsuba rounded it "
                             f"to 1); give 1 or more")
    return scene


def cmd_render(args):
    # Every check that needs no rendering comes first: a failed run writes nothing.
    check_scene(args)
    check_output("-o", args.output, (".exr", ".png"), "output")
    if args.spp is not None and args.spp < 1:
        raise UsageError(f"--spp: must be >= 1, got {args.spp}")
    parse_defines(args.define)
    check_cluster(args)
    mi = load_variant(args.variant)
    scene, source = load_scene(args, mi)
    if args.bricks is not None:
        from preint import distributed
        with dask_client(args, args.worker_gib) as client:
            plan, run_bricks = brick_plan(args, source, client, scene)
            img = distributed.render(plan, run_bricks, spp=args.spp or 0)
    else:
        if args.workers or args.scheduler:
            raise UsageError("--workers / --scheduler: preint render spreads a frame over workers as --bricks N")
        bar = ProgressBar(scene.integrator())
        img = mi.render(scene, spp=args.spp or 0)
        bar.close()
    write_image(img, args.output)
    print(f"preint: wrote {args.output}")


class ProgressBar:
    """A tqdm bar on stderr for a long preint render: the integrator reports the fraction
    done (in lane chunks, only when the frame has much work); short renders show nothing."""

    def __init__(self, integrator):
        self.bar = None
        if hasattr(integrator, "progress"):
            integrator.progress = self.update

    def update(self, fraction):
        if self.bar is None:
            from tqdm import tqdm
            self.bar = tqdm(total=1000, desc="render", unit="‰", file=sys.stderr, disable=None,
                            bar_format="{desc}: {percentage:3.0f}%|{bar}| [{elapsed}<{remaining}]")
        self.bar.update(int(round(fraction * 1000)) - self.bar.n)

    def close(self):
        if self.bar is not None:
            self.bar.close()


_temp_files = set()        # temporary outputs in flight: a signal handler removes them
TEMP_PREFIX = ".preint-"


def sweep_stale_temp(folder):
    """Remove temporary outputs that a killed run (SIGKILL, a crash) left in ``folder``:
    they carry the pid of their process, which no longer exists."""
    try:
        names = os.listdir(folder)
    except OSError:
        return
    for name in names:
        m = re.match(re.escape(TEMP_PREFIX) + r"(\d+)-", name)
        if not m:
            continue
        pid = int(m.group(1))
        try:
            os.kill(pid, 0)
            continue                 # still running: not ours to touch
        except ProcessLookupError:
            pass
        except PermissionError:
            continue
        try:
            os.remove(os.path.join(folder, name))
        except OSError:
            pass


def write_atomic(path, write):
    """Call write(tmp) on a temporary file beside ``path``, then rename it into place."""
    ext = os.path.splitext(path)[1]
    folder = os.path.dirname(os.path.abspath(path))
    sweep_stale_temp(folder)
    fd, tmp = tempfile.mkstemp(prefix=f"{TEMP_PREFIX}{os.getpid()}-", suffix=ext, dir=folder)
    os.close(fd)
    _temp_files.add(tmp)
    try:
        write(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp made it private
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
        _temp_files.discard(tmp)


def cmd_compare(args):
    import json
    for opt, path, ext in (("--json", args.json, (".json",)), ("--heatmap", args.heatmap, (".png",))):
        if path:
            check_output(opt, path, ext)
    mi = load_variant(args.variant)
    from preint import metrics
    test = metrics.read_image(args.test, "test image")
    ref = metrics.read_image(args.reference, "reference image")
    if test.shape != ref.shape:
        raise UsageError(f"compare: image sizes differ: {test.shape[1]}x{test.shape[0]} "
                         f"vs {ref.shape[1]}x{ref.shape[0]}")
    bad = {}
    for name, img, path in (("test", test, args.test), ("reference", ref, args.reference)):
        nonfinite = ~np.all(np.isfinite(img), axis=-1)
        if nonfinite.any():
            y, x = np.argwhere(nonfinite)[0]
            bad[name] = {"non_finite_pixels": int(nonfinite.sum()), "first": [int(x), int(y)], "file": path}
    if bad:
        # no metric means anything over NaN pixels: report them, valid JSON, exit 2
        msg = "; ".join(f"{k} image {v['file']} has {v['non_finite_pixels']} non-finite pixel(s), "
                        f"the first at x={v['first'][0]}, y={v['first'][1]}" for k, v in bad.items())
        if args.json:
            doc = {"error": "non-finite pixels", "non_finite": bad,
                   "test": os.path.abspath(args.test), "reference": os.path.abspath(args.reference)}
            write_atomic(args.json, lambda tmp: open(tmp, "w").write(json.dumps(doc, indent=2, allow_nan=False) + "\n"))
        raise UsageError(f"compare: {msg}")
    if not np.any(ref):    # relative RMSE and PSNR are relative to the reference's signal
        raise UsageError(f"compare: the reference image {args.reference} is zero everywhere: relative RMSE and "
                         f"PSNR have no scale (compare against a reference with signal)")
    result = metrics.compare(test, ref, with_flip=False)
    result["flip"], flip_map = metrics.flip(test, ref)
    result = {k: (v if np.isfinite(v) else None) if isinstance(v, float) else v for k, v in result.items()}
    fmt = lambda v, f: "inf" if v is None else format(v, f)    # PSNR of identical images
    rows = [("RMSE", fmt(result['rmse'], ".6g")), ("relative RMSE", fmt(result['rel_rmse'], ".6g")),
            ("PSNR [dB]", fmt(result['psnr'], ".2f")), ("FLIP (LDR, mean)", fmt(result['flip'], ".6g"))]
    print(f"{'metric':<18} value")
    for name, value in rows:
        print(f"{name:<18} {value}")
    if args.json:
        doc = dict(result, test=os.path.abspath(args.test), reference=os.path.abspath(args.reference))
        write_atomic(args.json, lambda tmp: open(tmp, "w").write(json.dumps(doc, indent=2, allow_nan=False) + "\n"))
    if args.heatmap:
        heat = mi.Bitmap(np.ascontiguousarray(flip_map, dtype=np.float32))
        write_atomic(args.heatmap, lambda tmp: heat.convert(
            mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, srgb_gamma=False).write(tmp))


MAX_FRAMES = 100000
#: Largest camera coordinate: the sensor is float32 (3.4e38), and its transforms multiply
MAX_COORDINATE = 1e30
#: Largest camera-path file (a path of MAX_FRAMES poses is ~10 MiB)
MAX_PATH_BYTES = 64 * 2**20


def camera_path(path):
    """Camera poses from JSON: a list of {"origin": [x, y, z], "target": [...], "up": [...]}."""
    import json
    import os
    # a FIFO or a device (/dev/zero) would block or fill memory: a regular file, of a bounded size
    if not os.path.isfile(path):
        raise UsageError(f"--camera-path: {path} is not a regular file" if os.path.exists(path) else
                         f"--camera-path: file not found: {path}")
    if os.path.getsize(path) > MAX_PATH_BYTES:
        raise UsageError(f"--camera-path: {path} has {os.path.getsize(path)} bytes, over the "
                         f"{MAX_PATH_BYTES >> 20} MiB a camera path may have")
    try:
        with open(path) as f:
            poses = json.load(f)
    except RecursionError:
        raise UsageError(f"--camera-path: {path} is nested too deeply to be a camera path")
    except (OSError, ValueError) as e:
        raise UsageError(f"--camera-path: cannot read {path}: {e}")
    if not isinstance(poses, list) or not 1 <= len(poses) <= MAX_FRAMES:
        raise UsageError(f"--camera-path: {path} must hold a list of 1 to {MAX_FRAMES} poses")
    out = []
    for k, p in enumerate(poses):
        try:
            for key in ("origin", "target", "up"):      # a string or a boolean is not a coordinate
                if not all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in p[key]):
                    raise UsageError(f"--camera-path: pose {k}: '{key}' must hold numbers, found "
                                     f"{json.dumps(p[key])[:40]}")
            v = [np.asarray(p[key], dtype=np.float64) for key in ("origin", "target", "up")]
        except (TypeError, KeyError, ValueError, OverflowError) as e:
            if isinstance(e, UsageError):
                raise
            raise UsageError(f"--camera-path: pose {k} needs 'origin', 'target' and 'up', each three numbers")
        for key, a in zip(("origin", "target", "up"), v):
            if a.shape != (3,) or not np.all(np.isfinite(a)) or np.abs(a).max() > MAX_COORDINATE:
                raise UsageError(f"--camera-path: pose {k}: '{key}' must be three finite numbers, at most "
                                 f"{MAX_COORDINATE:g} in magnitude")
        view = v[1] - v[0]
        if np.linalg.norm(view) <= 1e-9 * max(np.abs(v[0]).max(), 1.0):
            raise UsageError(f"--camera-path: pose {k}: 'origin' and 'target' are the same point (no view direction)")
        if np.linalg.norm(np.cross(view, v[2])) < 1e-9 * np.linalg.norm(view) * max(np.linalg.norm(v[2]), 1e-300):
            raise UsageError(f"--camera-path: pose {k}: 'up' is zero or parallel to the view direction")
        out.append(v)
    return out


#: A frame pattern: exactly one integer field, %d or %0Nd ("%%" a literal percent sign)
FRAME_FIELD = re.compile(r"%(0\d{1,2})?d")


def frame_path(pattern, k):
    fields = FRAME_FIELD.findall(pattern.replace("%%", ""))
    if len(fields) != 1 or "%" in FRAME_FIELD.sub("", pattern.replace("%%", "")) or \
            any(ord(ch) < 32 for ch in pattern):
        raise UsageError(f"-o: '{pattern}' needs one integer field such as %04d for the frame number "
                         f"(and no other % field or control character)")
    return pattern % k


def tf_sweep(paths, frames):
    """Frame k's TF along the keyframe TFs in ``paths`` (evenly, piecewise linear between
    consecutive keyframes, each blend exact on the union of their control points), as
    (points, color, extinction) lists: what the medium's tf_* parameters take."""
    from preint.tf import TransferFunction
    keys = [TransferFunction.from_json(p) for p in paths]

    def tf(k):
        u = k / max(frames - 1, 1) * (len(keys) - 1)
        j = min(int(u), len(keys) - 2)
        t = keys[j].blend(keys[j + 1], u - j)
        return [t.points.tolist(), t.color.tolist(), t.extinction.tolist(), t.albedo.tolist()]
    return tf


def check_animate(args):
    """Every animate argument checked before anything is loaded or written."""
    check_scene(args)
    first = frame_path(args.output, 0)
    check_output("-o", first, (".exr", ".png"), "frames", create=True)
    if sum(x is not None for x in (args.turntable, args.camera_path, args.tf_sweep)) != 1:
        raise UsageError("animate: give one of --turntable N, --camera-path PATH.json or --tf-sweep A.json B.json ...")
    if args.turntable is not None and not 1 <= args.turntable <= MAX_FRAMES:
        raise UsageError(f"--turntable: frames must lie in [1, {MAX_FRAMES}], got {args.turntable}")
    if args.frames is not None and args.tf_sweep is None:
        raise UsageError("--frames: only with --tf-sweep (a turntable takes its count, a camera path its poses)")
    if args.tf_sweep is not None:
        if len(args.tf_sweep) < 2:
            raise UsageError(f"--tf-sweep: needs at least two TF files (keyframes), got {len(args.tf_sweep)}")
        for p in args.tf_sweep:
            if not os.path.isfile(p):
                raise UsageError(f"--tf-sweep: file not found: {p}")
        if args.frames is None:
            args.frames = 24
        if not 2 <= args.frames <= MAX_FRAMES:
            raise UsageError(f"--frames: must lie in [2, {MAX_FRAMES}], got {args.frames}")
    if args.spp is not None and args.spp < 1:
        raise UsageError(f"--spp: must be >= 1, got {args.spp}")
    if not 0 < args.fps <= 240:
        raise UsageError(f"--fps: must lie in (0, 240], got {args.fps:g}")
    if args.video:
        check_output("--video", args.video, (".mp4", ".mkv", ".mov"))
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            raise UsageError("--video: needs imageio-ffmpeg (pip install -e '.[video]')")
    check_cluster(args)


MAX_BRICKS = 16                # an axis: 4096 bricks in all


def check_cluster(args):
    """--workers, --scheduler, --connect-timeout, --bricks, --worker-memory: checked before
    anything is loaded (--bricks against the volume's voxels once its header is read)."""
    if args.workers is not None and not 1 <= args.workers <= 256:
        raise UsageError(f"--workers: must lie in [1, 256], got {args.workers}")
    if args.scheduler is not None and not args.scheduler.strip():
        raise UsageError("--scheduler: empty address (give e.g. tcp://host:8786, or --workers K)")
    if args.workers is not None and args.scheduler:
        raise UsageError("--workers and --scheduler: give one (a local cluster, or a running one)")
    if not 0 < args.connect_timeout <= 300:
        raise UsageError(f"--connect-timeout: must lie in (0, 300] seconds, got {args.connect_timeout:g}")
    if args.bricks is not None and not 1 <= args.bricks <= MAX_BRICKS:
        raise UsageError(f"--bricks: bricks an axis must lie in [1, {MAX_BRICKS}], got {args.bricks}")
    args.worker_gib = None
    if args.worker_memory is not None:
        if args.bricks is None:
            raise UsageError("--worker-memory: only with --bricks (what one worker may hold)")
        args.worker_gib = parse_size(args.worker_memory)


SIZE_UNITS = {"": 2**30, "b": 1, "k": 2**10, "kb": 1e3, "kib": 2**10, "m": 2**20, "mb": 1e6, "mib": 2**20,
              "g": 2**30, "gb": 1e9, "gib": 2**30, "t": 2**40, "tb": 1e12, "tib": 2**40}


def parse_size(text):
    """GiB of a memory size such as 3GiB, 512MiB, 2.5G, 4e9B (a bare number: GiB)."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([A-Za-z]*)\s*", text)
    unit = m.group(2).lower() if m else None
    if m is None or unit not in SIZE_UNITS:
        raise UsageError(f"--worker-memory: cannot read '{text}' as a memory size (e.g. 3GiB, 512MiB, 2.5G)")
    gib = float(m.group(1)) * SIZE_UNITS[unit] / 2**30
    if not 0 < gib < 2**20:
        raise UsageError(f"--worker-memory: must be > 0 and < 1 PiB, got '{text}'")
    return gib


@contextlib.contextmanager
def dask_client(args, memory_gib=None):
    """A Dask client of --scheduler's cluster, of a local one of --workers processes (each
    limited to ``memory_gib`` when given), or None when neither is given."""
    if not (args.workers or args.scheduler):
        yield None
        return
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise UsageError("--workers / --scheduler: needs dask.distributed (pip install -e '.[distributed]')")
    cluster = None
    try:
        if args.scheduler:
            client = connect(Client, args.scheduler, args.connect_timeout)
        else:
            limit = "auto" if memory_gib is None else int(memory_gib * 2**30)
            cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True, memory_limit=limit,
                                   host="127.0.0.1", dashboard_address=None, silence_logs=50)
            client = Client(cluster)
        yield client
        client.close()
    finally:
        if cluster is not None:
            cluster.close()


def brick_plan(args, source, client, header):
    """(plan, run_bricks) of a --bricks render on ``client`` (None: in this process);
    ``header``: load_scene's scene (its tfmedium read one voxel)."""
    from preint import distributed
    run_bricks, run_ranges = distributed.runners(client)
    return distributed.Plan(source, args.bricks, args.variant, run_ranges, args.worker_gib, header), run_bricks


def cmd_animate(args):
    """Many frames from one loaded scene: the camera (or the TF) changes through
    mi.traverse + params.update()."""
    check_animate(args)
    poses = camera_path(args.camera_path) if args.camera_path else None
    mi = load_variant(args.variant)
    from tqdm import tqdm
    tf_of = tf_sweep(args.tf_sweep, args.frames) if args.tf_sweep else None   # files read before loading
    scene, source = load_scene(args, mi)
    sensor = scene.sensors()[0]
    params = mi.traverse(sensor)
    if "to_world" not in params:
        raise UsageError("animate: the scene's sensor has no to_world to move")
    M0 = np.array(params["to_world"].matrix, dtype=np.float64).reshape(4, 4)
    T0 = mi.ScalarTransform4f(mi.ScalarMatrix4f(M0))
    from preint.scene import find_tfmedium
    centre = find_tfmedium(scene, "animate").bbox.center()
    up = M0[:3, 1] / np.linalg.norm(M0[:3, 1])                       # the camera's up axis
    n = args.frames if tf_of else args.turntable if poses is None else len(poses)

    def pose(k):
        """Frame k's camera to_world as a 4x4 list; the sensor is given the matrix alone (its
        inverse recomputed), so a frame is the same bits in this process and on a worker."""
        if poses is not None:
            o, t, u = poses[k]
            T = mi.ScalarTransform4f().look_at(origin=o.tolist(), target=t.tolist(), up=u.tolist())
        elif k == 0:
            T = T0                                # the scene as written, exactly
        else:
            T = mi.ScalarTransform4f().translate(centre) @ mi.ScalarTransform4f().rotate(up.tolist(), 360.0 * k / n) \
                @ mi.ScalarTransform4f().translate(-centre) @ T0
        return np.array(T.matrix, dtype=np.float64).tolist()

    change = (lambda k: {"tf": tf_of(k)}) if tf_of else (lambda k: {"to_world": pose(k)})
    os.makedirs(os.path.dirname(os.path.abspath(frame_path(args.output, 0))), exist_ok=True)   # checked above
    size = tuple(int(v) for v in sensor.film().size())
    todo = [k for k in range(n) if not frame_done(frame_path(args.output, k), size)]   # resume
    failed = []
    bar = tqdm(total=n, initial=n - len(todo), desc="animate", unit="frame", file=sys.stderr, disable=None)
    if args.bricks is not None:                  # each frame as bricks, the plan made once
        from preint import distributed
        with dask_client(args, args.worker_gib) as client:
            plan, run_bricks = brick_plan(args, source, client, scene)
            for k in todo:
                try:
                    img = distributed.render(plan, run_bricks, spp=args.spp or 0, seed=k, change=change(k))
                    write_image(img, frame_path(args.output, k))
                except Exception as e:            # one failing frame is reported, the rest go on
                    failed.append(f"frame {k}: {error_message(e)}")
                    bar.write(f"preint: error: {failed[-1]}", file=sys.stderr)
                bar.update(1)
    elif args.workers or args.scheduler:
        changes = {k: change(k) for k in todo}
        for k, message in render_on_dask(args, source, todo, changes):
            if message:
                failed.append(f"frame {k}: {message}")
                bar.write(f"preint: error: {failed[-1]}", file=sys.stderr)
            bar.update(1)
    else:
        frame_params = FrameParams(scene)
        for k in todo:
            try:
                frame_params.apply(change(k))
                write_image(mi.render(scene, spp=args.spp or 0, seed=k), frame_path(args.output, k))
            except Exception as e:              # one failing frame is reported, the rest go on ...
                failed.append(f"frame {k}: {error_message(e)}")
                why = unwritable(os.path.dirname(os.path.abspath(frame_path(args.output, k))))
                if why:                          # ... unless no frame can be written any more
                    bar.close()
                    raise UsageError(f"animate: stopped at frame {k}: cannot write into the frames' folder "
                                     f"({why})")
                bar.write(f"preint: error: {failed[-1]}", file=sys.stderr)
            bar.update(1)
    bar.close()
    frames = [frame_path(args.output, k) for k in range(n) if os.path.exists(frame_path(args.output, k))]
    if args.video and frames:
        write_video(frames, args.video, args.fps)
    print(f"preint: wrote {len(frames)} of {n} frames ({args.output})"
          + (f" and {args.video}" if args.video and frames else ""))
    if failed:
        raise UsageError(f"animate: {len(failed)} of {n} frames failed; the first: {failed[0]}")


class FrameParams:
    """What changes between frames, through mi.traverse: the first sensor's to_world, or the
    tfmedium's tf_points / tf_color / tf_extinction / tf_albedo."""

    def __init__(self, scene):
        import mitsuba as mi
        self.sensor = mi.traverse(scene.sensors()[0])
        self.scene = mi.traverse(scene)
        self.tf_prefix = next((k[:-len("tf_points")] for k in self.scene.keys() if k.endswith("tf_points")), None)

    def apply(self, change):
        import mitsuba as mi
        if "to_world" in change:
            self.sensor["to_world"] = as_transform(change["to_world"])
            self.sensor.update()
        if "tf" in change:
            for name, v in zip(("tf_points", "tf_color", "tf_extinction", "tf_albedo"), change["tf"]):
                self.scene[self.tf_prefix + name] = mi.TensorXf(np.asarray(v, dtype=np.float32))
            self.scene.update()


def as_transform(matrix):
    import mitsuba as mi
    return mi.ScalarTransform4f(mi.ScalarMatrix4f(np.array(matrix, dtype=np.float32)))


_worker_scenes = {}        # per Dask worker process: the scene it loaded, by what defines it


def render_frame(source, variant, spp, k, change, out):
    """A Dask task: frame k with ``change`` applied (FrameParams.apply), written to ``out``;
    the worker loads the scene (``load_scene``'s source) once and keeps it.  Returns (k,
    None) or (k, the one-line message)."""
    try:
        key = (source[0], source[1], tuple(sorted(source[2].items())), variant)
        if key not in _worker_scenes:
            mi = load_variant(variant)
            scene = load_source(mi, source)
            _worker_scenes[key] = (scene, FrameParams(scene))
        import mitsuba as mi
        scene, frame_params = _worker_scenes[key]
        frame_params.apply(change)
        write_image(mi.render(scene, spp=spp or 0, seed=k), out)
        return k, None
    except Exception as e:
        return k, error_message(e)


def connect(Client, address, timeout):
    """A Dask client of the scheduler at ``address``, or one line within ``timeout`` seconds:
    Client's own timeout covers the TCP connect, not a server that accepts and never
    speaks, nor one that sends a frame length it never fills (a garbage length is a
    MemoryError), so the handshake runs in a thread that is waited for, then abandoned."""
    import threading
    box = {}

    def handshake():
        try:
            box["client"] = Client(address, timeout=timeout)
        except BaseException as e:          # anything the far end makes Dask raise
            box["error"] = e
    t = threading.Thread(target=handshake, daemon=True)
    t.start()
    t.join(timeout)
    if "client" in box:
        return box["client"]
    if t.is_alive():
        raise UsageError(f"--scheduler: {address} did not answer as a Dask scheduler within {timeout:g} s")
    e = box["error"]
    if isinstance(e, (OSError, TimeoutError)):
        raise UsageError(f"--scheduler: cannot reach {address} ({type(e).__name__})")
    raise UsageError(f"--scheduler: {address} is not a Dask scheduler (it answered {type(e).__name__})")


def render_on_dask(args, source, todo, changes):
    """(k, message) per frame as they finish, on a local cluster of --workers processes or the
    cluster at --scheduler; a lost worker's frames are rerun by Dask (tasks are idempotent)."""
    try:
        from dask.distributed import as_completed
    except ImportError:
        raise UsageError("--workers / --scheduler: needs dask.distributed (pip install -e '.[distributed]')")
    with dask_client(args) as client:
        futures = [client.submit(render_frame, source, args.variant, args.spp, k, changes[k],
                                 os.path.abspath(frame_path(args.output, k)), pure=False, retries=2)
                   for k in todo]
        for future in as_completed(futures):
            yield future.result()


def read_frame(p):
    """A frame as 8-bit sRGB (H, W, 3); a file that is not a readable image raises."""
    import mitsuba as mi
    bmp = mi.Bitmap(p)
    return np.array(bmp.convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, srgb_gamma=True))


def frame_done(p, size):
    """Does frame file ``p`` hold a readable image of the film's (width, height)?  On resume
    only those count as done: a 0-byte or garbage file (a full disk, a killed copy) is
    rendered again, where it counted before and then broke --video."""
    if not os.path.isfile(p):
        return False
    try:
        img = read_frame(p)
    except Exception:
        img = None
    if img is not None and img.shape[:2] == (size[1], size[0]):
        return True
    print(f"preint: {p} is not a readable {size[0]} x {size[1]} image; rendering it again", file=sys.stderr)
    return False


def write_video(frames, path, fps):
    """The frames (PNG or EXR files) as a video through imageio-ffmpeg, atomically, one frame
    in memory at a time.  A frame that cannot be read, or whose size is not the first's, is
    named; the encoder is closed whatever happens (an open one wrote its temporary .mp4
    after that was swept)."""
    import imageio_ffmpeg

    def frame(p, shape=None):
        try:
            img = read_frame(p)
        except Exception as e:
            raise UsageError(f"--video: frame {p} is not a readable image ({error_message(e)})")
        if shape is not None and img.shape != shape:
            raise UsageError(f"--video: frame {p} is {img.shape[1]} x {img.shape[0]}, the first "
                             f"{shape[1]} x {shape[0]}")
        return img

    def write(tmp):
        first = frame(frames[0])
        h, w = first.shape[:2]
        writer = imageio_ffmpeg.write_frames(tmp, (w, h), fps=fps, macro_block_size=1, quality=8,
                                             output_params=["-f", "mp4"] if tmp.endswith(".mp4") else None)
        writer.send(None)
        try:
            writer.send(np.ascontiguousarray(first))
            for p in frames[1:]:
                writer.send(np.ascontiguousarray(frame(p, first.shape)))
        finally:
            writer.close()
    write_atomic(path, write)


def cmd_presets(args):
    """The presets shipped with the package, usable as tf_preset without a file."""
    load_variant(args.variant)
    from preint import paraview
    lib = paraview.library()
    width = max(len(n) for n in lib)
    print(f"{'name':<{width}}  {'kind':<13} {'colour space':<12} {'nodes':>5}  source; licence")
    for name, p in lib.items():
        print(f"{name:<{width}}  {p.get('Kind', 'colour map'):<13} {p.get('ColorSpace', 'RGB'):<12} "
              f"{len(p['RGBPoints']) // 4:>5}  {p.get('Source', '')}; {p.get('License', '')}")
    kinds = [p.get("Kind", "colour map") for p in lib.values()]
    print(f"{len(lib)} presets: {kinds.count('colour map')} colour maps (mapped onto the data's range), "
          f"{kinds.count('volume preset')} volume presets (absolute values, opacity, shading)")


class Parser(argparse.ArgumentParser):
    """argparse with its errors as one line (``preint: error: ...``, exit 2), not a usage block."""

    def error(self, message):
        sys.stderr.write(f"preint: error: {message.splitlines()[0] if message else 'bad arguments'} "
                         f"(see {self.prog} --help)\n")
        sys.exit(2)


def cluster_flags(p):
    p.add_argument("--workers", type=int, help="a local Dask cluster of K processes: animate spreads frames "
                   "over it, --bricks a frame's bricks")
    p.add_argument("--scheduler", help="address of a running Dask scheduler to use instead")
    p.add_argument("--connect-timeout", type=float, default=30.0, metavar="S",
                   help="seconds for --scheduler to answer (default 30)")
    p.add_argument("--bricks", type=int, metavar="N", help="cut the volume into N^3 bricks, each read and "
                   "rendered by a worker (or here, one after another), composited per sample")
    p.add_argument("--worker-memory", metavar="SIZE", help="with --bricks: memory a worker may use (e.g. 3GiB); "
                   "a local cluster's workers are limited to it")


def main(argv=None):
    ap = Parser(prog="preint", description="Pre-integrated volume rendering with Mitsuba 3")
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("render", help="render a Mitsuba scene, or a volume file with ParaView's camera, "
                                      "to EXR (linear) or PNG (sRGB)")
    r.add_argument("scene", help="SCENE.xml, or a volume (.nrrd, .nhdr, .npy, .vol, .raw)")
    r.add_argument("-o", "--output", required=True)
    r.add_argument("--spp", type=int, default=None, help="samples per pixel (default: the scene's)")
    r.add_argument("-D", dest="define", action="append", metavar="name=value",
                   help="fill an XML $name default (repeatable)")
    r.add_argument("--variant", default="llvm_ad_rgb")
    cluster_flags(r)
    volume_scene.add_flags(r)
    r.set_defaults(func=cmd_render)
    c = sub.add_parser("compare", help="error metrics of TEST against REFERENCE (EXR or PNG)")
    c.add_argument("test")
    c.add_argument("reference")
    c.add_argument("--json", help="also write the numbers as JSON")
    c.add_argument("--heatmap", help="write the FLIP error map as PNG")
    c.add_argument("--variant", default="llvm_ad_rgb")
    c.set_defaults(func=cmd_compare)
    a = sub.add_parser("animate", help="render many frames from one loaded scene (turntable, camera path, TF sweep)")
    a.add_argument("scene")
    a.add_argument("-o", "--output", required=True, help="frame pattern, e.g. frames/frame_%%04d.png")
    a.add_argument("--turntable", type=int, help="N frames around the volume's centre, about the camera's up")
    a.add_argument("--camera-path", help="JSON list of {origin, target, up} poses")
    a.add_argument("--tf-sweep", nargs="+", metavar="TF.json",
                   help="keyframe TFs (two or more): --frames frames blend through them in order")
    a.add_argument("--frames", type=int, help="frames of a --tf-sweep (default 24)")
    a.add_argument("--video", help="also write the frames as a video (.mp4; needs imageio-ffmpeg)")
    a.add_argument("--fps", type=float, default=24.0)
    a.add_argument("--spp", type=int, default=None)
    a.add_argument("-D", dest="define", action="append", metavar="name=value")
    cluster_flags(a)
    a.add_argument("--variant", default="llvm_ad_rgb")
    volume_scene.add_flags(a)
    a.set_defaults(func=cmd_animate)
    e = sub.add_parser("example", help="write an example volume made in code (phantom, marschner_lobb)")
    e.add_argument("name")
    e.add_argument("-o", "--output", required=True, help="the volume, .npy")
    e.add_argument("--variant", default="llvm_ad_rgb")
    e.set_defaults(func=cmd_example)
    p = sub.add_parser("presets", help="list the presets shipped with the package (tf_preset names): "
                                       "ParaView's colour maps, 3D Slicer's volume presets")
    p.add_argument("--variant", default="llvm_ad_rgb")
    p.set_defaults(func=cmd_presets)
    args = ap.parse_args(argv)
    return run_interruptible(lambda: args.func(args))


EXIT_CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}


def run_interruptible(work):
    """Run ``work`` in a worker thread; errors become one line and exit 2.  SIGINT and
    SIGTERM are handled here, in the main thread, at once (a Dr.Jit kernel does not return
    to Python until it is done): the temporary outputs are removed, one line is printed and
    the process exits with 128 + the signal, with no traceback and no partial file."""
    outcome = {}

    def target():
        try:
            work()
            outcome["rc"] = 0
        except BaseException as e:   # noqa: BLE001  (reported as one line below)
            outcome["error"] = e

    def on_signal(signum, frame):
        for tmp in list(_temp_files):
            try:
                os.remove(tmp)
            except OSError:
                pass
        name = signal.Signals(signum).name
        sys.stderr.write(f"preint: interrupted by {name}, nothing written\n")
        sys.stderr.flush()
        os._exit(EXIT_CODES.get(signum, 128 + signum))

    in_main = threading.current_thread() is threading.main_thread()
    previous = {}
    if in_main:
        for sig in EXIT_CODES:
            previous[sig] = signal.signal(sig, on_signal)
    try:
        worker = threading.Thread(target=target, name="preint-render", daemon=True)
        worker.start()
        while worker.is_alive():
            worker.join(0.1)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    e = outcome.get("error")
    if e is None:
        return outcome.get("rc", 0)
    if isinstance(e, BrokenPipeError):       # `preint presets | head`: the reader left, nothing to say
        try:
            sys.stdout = open(os.devnull, "w")   # and no second complaint at interpreter exit
        except OSError:
            pass
        return 0
    if isinstance(e, MemoryError):
        print("preint: error: out of memory", file=sys.stderr)
    else:
        message = error_message(e)       # the integrator's own "preint: ..." is the program's name here
        print(f"preint: error: {message[len('preint: '):] if message.startswith('preint: ') else message}",
              file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
