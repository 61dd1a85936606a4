"""Scalar volumes: read a file, normalise its values to [0, 1], report its physical extent.

Arrays are indexed (z, y, x) like Mitsuba's ``VolumeGrid``.  Integers are
normalised by their type (uint8 / 255, uint16 / 65535, or ``bits``: 12 gives
/ 4095); floats are taken as already normalised unless ``value_range`` (lo, hi)
maps [lo, hi] to [0, 1].  The data's own min/max is never used behind the
user's back, so a constant volume renders as that constant.
"""
import os

import numpy as np

from .errors import PreintError

SUFFIXES = (".npy", ".nrrd", ".nhdr")


def read_array(path):
    """Raw array (z, y, x) and voxel spacing (x, y, z), or None when the file has none."""
    if not os.path.isfile(path):
        raise PreintError(f"filename: volume file not found: {path}")
    ext = os.path.splitext(path)[1].lower()
    try:
        if ext == ".npy":
            return np.load(path, allow_pickle=False), None
        if ext in (".nrrd", ".nhdr"):
            import nrrd
            data, header = nrrd.read(path, index_order="C")
            return data, _nrrd_spacing(header, data.ndim)
    except PreintError:
        raise
    except Exception as e:  # pynrrd / numpy raise many types for a bad file
        raise PreintError(f"filename: cannot read volume {path}: {e}")
    raise PreintError(f"filename: unsupported volume format '{ext}' ({path}); "
                      f"supported: {', '.join(SUFFIXES)}")


def _nrrd_spacing(header, ndim):
    if "spacings" in header:
        sp = np.asarray(header["spacings"], dtype=np.float64)
    elif "space directions" in header and header["space directions"] is not None:
        dirs = np.asarray(header["space directions"], dtype=np.float64)
        sp = np.linalg.norm(np.nan_to_num(dirs), axis=1)
    else:
        return None
    # pynrrd lists spacing in the file's axis order (x fastest); drop non-spatial axes.
    sp = sp[-3:] if sp.size >= 3 else None
    if sp is None or not np.all(np.isfinite(sp)) or np.any(sp <= 0):
        return None
    return sp


def normalise(data, bits=None, value_range=None, source="volume"):
    """Map raw values to the normalised scalar s in [0, 1] (float32)."""
    if value_range is not None:
        lo, hi = value_range
        if not hi > lo:
            raise PreintError(f"range: needs lo < hi, got {lo:g} {hi:g}")
        s = (data.astype(np.float64) - lo) / (hi - lo)
    elif np.issubdtype(data.dtype, np.integer):
        if bits is not None:
            if not 1 <= bits <= 8 * data.dtype.itemsize:
                raise PreintError(f"bits: {bits} does not fit the {data.dtype} voxels of {source}")
            scale = float(2 ** bits - 1)
        elif data.dtype.kind == "u":
            scale = float(np.iinfo(data.dtype).max)
        else:  # signed: treat as the unsigned range of the same width (CT stored as int16)
            scale = float(2 ** (8 * data.dtype.itemsize - 1) - 1)
        s = data.astype(np.float64) / scale
    elif np.issubdtype(data.dtype, np.floating):
        s = data.astype(np.float64)
    else:
        raise PreintError(f"filename: {source} has unsupported voxel type {data.dtype}")
    return np.clip(s, 0.0, 1.0).astype(np.float32)


def load_volume(path, bits=None, value_range=None):
    """(s, spacing): normalised float32 volume (z, y, x) and voxel spacing (x, y, z) or None."""
    data, spacing = read_array(path)
    if data.ndim == 4 and data.shape[-1] == 1:
        data = data[..., 0]
    if data.ndim != 3:
        raise PreintError(f"filename: {path} is not a 3-D volume (shape {list(data.shape)})")
    if min(data.shape) < 1:
        raise PreintError(f"filename: {path} is empty (shape {list(data.shape)})")
    if np.issubdtype(data.dtype, np.floating) and not np.all(np.isfinite(data)):
        bad = int(np.count_nonzero(~np.isfinite(data)))
        raise PreintError(f"filename: {path} has {bad} NaN or infinite voxel(s)")
    return normalise(data, bits, value_range, source=path), spacing
