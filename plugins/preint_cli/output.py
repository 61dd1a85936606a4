"""Files the command line writes: checked before any work, written through a temporary
file beside the target and renamed into place, so that a failed or interrupted run
leaves nothing behind; and the progress bar of a long render."""
import os
import re
import sys
import tempfile

import numpy as np

from .errors import UsageError, error_message


def check_output(opt, path, exts, noun="", create=False):
    """A file to write: one of the suffixes ``exts``, into a folder that exists (``create``:
    or that can be made, under a writable folder)."""
    if os.path.splitext(path)[1].lower() not in exts:
        listed = exts[0] if len(exts) == 1 else ", ".join(exts[:-1]) + " or " + exts[-1]
        raise UsageError(f"{opt}: {noun + ' ' if noun else ''}must end in {listed}, got '{path}'")
    if os.path.isdir(path):
        raise UsageError(f"{opt}: {os.path.abspath(path)} is a folder; give a file name ending in {exts[0]}")
    folder = os.path.dirname(os.path.abspath(path))
    name_max = os.pathconf(folder, "PC_NAME_MAX") if os.path.isdir(folder) else 255
    if len(os.fsencode(os.path.basename(path))) > name_max:
        raise UsageError(f"{opt}: the file name is {len(os.fsencode(os.path.basename(path)))} bytes long, over "
                         f"the {name_max} a name may have here")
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


def remove_temp_files():
    """Remove the temporary outputs in flight (a signal handler calls it)."""
    for tmp in list(_temp_files):
        try:
            os.remove(tmp)
        except OSError:
            pass


def write_image(img, path):
    """Write EXR (linear) or PNG (sRGB, 8 bit) via a temporary file, then rename."""
    import mitsuba as mi
    ext = os.path.splitext(path)[1].lower()
    bmp = mi.Bitmap(img)
    if ext == ".png":
        bmp = bmp.convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, srgb_gamma=True)
    write_atomic(path, bmp.write)


def read_frame(p):
    """A frame as 8-bit sRGB (H, W, 3); a file that is not a readable image raises."""
    import mitsuba as mi
    bmp = mi.Bitmap(p)
    return np.array(bmp.convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, srgb_gamma=True))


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
