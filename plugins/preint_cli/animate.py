"""``preint animate``: many frames from one loaded scene -- a turntable, a camera path or a
TF sweep -- rendered here, on Dask workers or as bricks, and written by one loop."""
import contextlib
import os
import re
import sys

import numpy as np

from . import volume_flags
from .cluster import brick_plan, check_cluster, cluster_flags, dask_client, render_bricks
from .errors import UsageError, error_message
from .output import check_output, read_frame, unwritable, write_image, write_video
from .scenes import check_scene, check_spp, describe_volume, file_problem, load_scene, load_variant, save_scene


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


def tf_sweep(paths, frames, medium):
    """Frame k's TF along the keyframe TFs in ``paths`` (evenly, piecewise linear between
    consecutive keyframes, each blend exact on the union of their control points), as
    (points, color, extinction) lists: what the medium's tf_* parameters take.  Each file is
    read as the scene's ``medium`` reads its own (a preset placed on its data's range and
    voxel), so that a keyframe's frame is the render of that file."""
    keys = [medium.read_tf_file(p) for p in paths]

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
        for flag, value in (("--preset", getattr(args, "preset", None)), ("--tf", getattr(args, "tf", None))):
            if value is not None:
                raise UsageError(f"{flag}: the --tf-sweep keyframes are the frames' TFs; {flag} would be ignored")
        if len(args.tf_sweep) < 2:
            raise UsageError(f"--tf-sweep: needs at least two TF files (keyframes), got {len(args.tf_sweep)}")
        for p in args.tf_sweep:
            file_problem("--tf-sweep", p)
        if args.frames is None:
            args.frames = 24
        if not 2 <= args.frames <= MAX_FRAMES:
            raise UsageError(f"--frames: must lie in [2, {MAX_FRAMES}], got {args.frames}")
    check_spp(args.spp)
    if not 0 < args.fps <= 240:
        raise UsageError(f"--fps: must lie in (0, 240], got {args.fps:g}")
    if args.video:
        check_output("--video", args.video, (".mp4", ".mkv", ".mov"), create=True)
        try:
            import imageio_ffmpeg
        except ImportError:
            raise UsageError("--video: needs imageio-ffmpeg (pip install -e '.[video]')")
        check_encoder(imageio_ffmpeg)
    check_cluster(args)


def check_encoder(imageio_ffmpeg):
    """The ffmpeg imageio-ffmpeg runs answers with its version, before any frame renders (a
    broken one made imageio-ffmpeg raise IndexError at the end)."""
    try:
        exe = imageio_ffmpeg.get_ffmpeg_exe()
    except Exception as e:                  # noqa: BLE001  (imageio-ffmpeg's own reasons)
        raise UsageError(f"--video: no ffmpeg found for imageio-ffmpeg ({error_message(e)})")
    try:
        version = imageio_ffmpeg.get_ffmpeg_version()
    except Exception:                       # noqa: BLE001  (it parses ffmpeg's output: IndexError when none)
        version = None
    if not version:
        raise UsageError(f"--video: the encoder {exe} (imageio-ffmpeg's ffmpeg, IMAGEIO_FFMPEG_EXE) does not "
                         f"run as ffmpeg: it gave no version")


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


def frame_changes(mi, scene, poses, tf_of, args):
    """(change, n): frame k's change (``preint.frames.FrameParams``) and the frame count: a
    TF sweep, a camera path, or a turntable about the volume's centre and the camera's up."""
    from preint.scene import find_tfmedium
    params = mi.traverse(scene.sensors()[0])
    if "to_world" not in params:
        raise UsageError("animate: the scene's sensor has no to_world to move")
    M0 = np.array(params["to_world"].matrix, dtype=np.float64).reshape(4, 4)
    T0 = mi.ScalarTransform4f(mi.ScalarMatrix4f(M0))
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
    return ((lambda k: {"tf": tf_of(k)}) if tf_of else (lambda k: {"to_world": pose(k)})), n


# -- runners: each gives (frames, the scene whose medium renders); frames(todo, change)
# -- yields (k, image, error) for the frames asked, in any order --------------------------
@contextlib.contextmanager
def here(args, mi, scene, source):
    """Frames one after another in this process, on the loaded scene."""
    from preint.frames import FrameParams
    params = FrameParams(scene)

    def frames(todo, change):
        for k in todo:
            try:
                params.apply(change(k))
                yield k, mi.render(scene, spp=args.spp or 0, seed=k), None
            except Exception as e:                 # one failing frame is reported, the rest go on
                yield k, None, e
    yield frames, scene


@contextlib.contextmanager
def as_bricks(args, mi, scene, source):
    """Each frame as bricks (``preint.distributed``), the plan made once."""
    with dask_client(args, args.worker_gib) as client:
        plan, run_bricks = brick_plan(args, source, client, scene)

        def frames(todo, change):
            for k in todo:
                try:
                    yield k, render_bricks(plan, run_bricks, args.spp, seed=k, change=change(k)), None
                except Exception as e:
                    yield k, None, e
        yield frames, plan.scene


@contextlib.contextmanager
def on_dask(args, mi, scene, source):
    """Frames spread over the workers of --workers or --scheduler, each loading the scene
    once (``preint.frames.render_frame``); a lost worker's frames are rerun by Dask."""
    try:
        from dask.distributed import as_completed
    except ImportError:
        raise UsageError("--workers / --scheduler: needs dask.distributed (pip install -e '.[distributed]')")
    from preint_worker import call_caught
    with dask_client(args) as client:
        def frames(todo, change):
            futures = {client.submit(call_caught, args.variant, "preint.frames:render_frame", source, args.spp, k,
                                     change(k), pure=False, retries=2): k for k in todo}
            for future in as_completed(futures):
                img, error = future.result()
                yield futures[future], img, error
        yield frames, scene


def runner(args):
    return as_bricks if args.bricks is not None else on_dask if args.workers or args.scheduler else here


def run(args):
    """Many frames from one loaded scene: the camera (or the TF) changes through
    mi.traverse + params.update(); every runner's frames are written by one loop."""
    mi = load_variant(args.variant)         # first: the checks of files use the library's
    check_animate(args)
    poses = camera_path(args.camera_path) if args.camera_path else None
    from tqdm import tqdm
    scene, source = load_scene(args, mi)
    from preint.scene import find_tfmedium
    folder = os.path.dirname(os.path.abspath(frame_path(args.output, 0)))
    failed = []
    with runner(args)(args, mi, scene, source) as (frames, placed):
        # a sweep's keyframes placed as the medium that renders reads its TF (with bricks:
        # the plan's, on the whole volume's range)
        tf_of = tf_sweep(args.tf_sweep, args.frames, find_tfmedium(placed, "animate")) if args.tf_sweep else None
        change, n = frame_changes(mi, scene, poses, tf_of, args)
        describe_volume(args, scene)                                       # every check passed
        os.makedirs(folder, exist_ok=True)                                 # checked above
        size = tuple(int(v) for v in scene.sensors()[0].film().size())
        todo = [k for k in range(n) if not frame_done(frame_path(args.output, k), size)]   # resume
        bar = tqdm(total=n, initial=n - len(todo), desc="animate", unit="frame", file=sys.stderr, disable=None)
        for k, img, error in frames(todo, change):
            if error is None:
                try:
                    write_image(img, frame_path(args.output, k))
                except Exception as e:
                    error = e
            if error is not None:                   # one failing frame is reported, the rest go on ...
                failed.append(f"frame {k}: {error_message(error)}")
                why = unwritable(folder)
                if why:                              # ... unless no frame can be written any more
                    bar.close()
                    raise UsageError(f"animate: stopped at frame {k}: cannot write into the frames' folder ({why})")
                bar.write(f"preint: error: {failed[-1]}", file=sys.stderr)
            bar.update(1)
    bar.close()
    written = [frame_path(args.output, k) for k in range(n) if os.path.exists(frame_path(args.output, k))]
    if args.video and written:
        os.makedirs(os.path.dirname(os.path.abspath(args.video)), exist_ok=True)     # checked above
        write_video(written, args.video, args.fps)
    if not failed:
        save_scene(args, source)
    print(f"preint: wrote {len(written)} of {n} frames ({args.output})"
          + (f" and {args.video}" if args.video and written else ""))
    if failed:
        raise UsageError(f"animate: {len(failed)} of {n} frames failed; the first: {failed[0]}")


def add_parser(sub):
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
    volume_flags.add_flags(a)
    return a
