"""Scalar volumes: read a file, normalise its values to [0, 1], report its voxel spacing.

Formats: ``.npy``; ``.nrrd`` / ``.nhdr`` (raw or gzip, via pynrrd; ``spacings`` or
``space directions``); Mitsuba's ``.vol`` grid (its bounding box gives the spacing);
headerless raw files, given ``RawLayout`` (dimensions, dtype, byte order).
Arrays are indexed (z, y, x) like Mitsuba's ``VolumeGrid``.

Integers are normalised by their type (uint8 / 255, uint16 / 65535, or ``bits``:
12 gives / 4095); floats are taken as already normalised unless ``value_range``
(lo, hi) maps [lo, hi] to [0, 1].  The data's own min/max is never used, so a
constant volume renders as that constant.
"""
import os
import struct
from dataclasses import dataclass

import numpy as np

from .errors import PreintError

SUFFIXES = (".npy", ".nrrd", ".nhdr", ".vol", ".raw")
RAW_DTYPES = ("uint8", "int8", "uint16", "int16", "uint32", "int32", "float32", "float64")


@dataclass
class RawLayout:
    """How to read a headerless raw file."""
    dimensions: tuple          # (x, y, z) voxels
    dtype: str = "uint8"       # one of RAW_DTYPES
    byte_order: str = "little"
    header_bytes: int = 0

    def numpy_dtype(self):
        if self.dtype not in RAW_DTYPES:
            raise PreintError(f"dtype: unknown raw voxel type '{self.dtype}' (one of {', '.join(RAW_DTYPES)})")
        if self.byte_order not in ("little", "big"):
            raise PreintError(f"byte_order: expected 'little' or 'big', got '{self.byte_order}'")
        return np.dtype(self.dtype).newbyteorder("<" if self.byte_order == "little" else ">")


def read_array(path, raw=None):
    """Raw array (z, y, x) and voxel spacing (x, y, z), or None when the file has none."""
    if not os.path.isfile(path):
        raise PreintError(f"filename: volume file not found: {path}")
    if not os.access(path, os.R_OK):
        raise PreintError(f"filename: volume file is not readable: {path}")
    ext = os.path.splitext(path)[1].lower()
    if raw is not None:
        return _read_raw(path, raw), None
    try:
        if ext == ".npy":
            return np.load(path, allow_pickle=False), None
        if ext in (".nrrd", ".nhdr"):
            import nrrd
            data, header = nrrd.read(path, index_order="C")
            return data, _nrrd_spacing(header)
        if ext == ".vol":
            return read_vol(path)
    except PreintError:
        raise
    except Exception as e:  # pynrrd / numpy raise many types for a bad file
        raise PreintError(f"filename: cannot read volume {path}: {e}")
    if ext == ".raw":
        raise PreintError(f"filename: {path} is a raw file: give its 'dimensions' (and 'dtype', 'byte_order')")
    raise PreintError(f"filename: unsupported volume format '{ext}' ({path}); "
                      f"supported: {', '.join(SUFFIXES)}")


def _read_raw(path, raw):
    dims = tuple(int(v) for v in raw.dimensions)
    if len(dims) != 3 or min(dims) < 1:
        raise PreintError(f"dimensions: expected three positive voxel counts \"x y z\", got {list(dims)}")
    dt = raw.numpy_dtype()
    expected = raw.header_bytes + dt.itemsize * dims[0] * dims[1] * dims[2]
    size = os.path.getsize(path)
    if size != expected:
        raise PreintError(
            f"filename: raw file {path} has {size} bytes, but dimensions {dims[0]} x {dims[1]} x {dims[2]} "
            f"of {raw.dtype}{' after a %d-byte header' % raw.header_bytes if raw.header_bytes else ''} "
            f"need {expected}")
    data = np.fromfile(path, dtype=dt, offset=raw.header_bytes)
    return data.reshape(dims[2], dims[1], dims[0]).astype(dt.newbyteorder("="))


def _nrrd_spacing(header):
    if "spacings" in header:
        sp = np.asarray(header["spacings"], dtype=np.float64)
    elif header.get("space directions") is not None:
        dirs = np.asarray(header["space directions"], dtype=np.float64)
        sp = np.linalg.norm(np.nan_to_num(dirs), axis=1)  # non-spatial axes are NaN rows
    else:
        return None
    sp = sp[-3:] if sp.size >= 3 else None  # pynrrd lists axes x fastest: (x, y, z)
    if sp is None or not np.all(np.isfinite(sp)) or np.any(sp <= 0):
        return None
    return sp


# -- Mitsuba's .vol grid (format 3, float32) ---------------------------------------
def read_vol(path):
    with open(path, "rb") as f:
        head = f.read(48)
        if len(head) < 48 or head[:3] != b"VOL" or head[3] != 3:
            raise PreintError(f"filename: {path} is not a Mitsuba .vol grid (version 3)")
        encoding, xr, yr, zr, ch = struct.unpack("<5i", head[4:24])
        bbox = np.array(struct.unpack("<6f", head[24:48]), dtype=np.float64)
        if encoding != 1:
            raise PreintError(f"filename: {path}: only float32 .vol grids are supported (encoding {encoding})")
        if ch != 1:
            raise PreintError(f"filename: {path} has {ch} channels; a scalar volume needs 1")
        data = np.fromfile(f, dtype="<f4")
    if data.size != xr * yr * zr:
        raise PreintError(f"filename: {path} holds {data.size} values, its header says {xr} x {yr} x {zr}")
    extent = bbox[3:] - bbox[:3]
    spacing = extent / np.array([xr, yr, zr]) if np.all(extent > 0) else None
    return data.reshape(zr, yr, xr), spacing


def write_vol(path, data, bbox=((0, 0, 0), (1, 1, 1))):
    """Write a (z, y, x) float volume as a Mitsuba .vol grid (readable by ``gridvolume``)."""
    data = np.asarray(data, dtype="<f4")
    zr, yr, xr = data.shape
    with open(path, "wb") as f:
        f.write(b"VOL" + bytes([3]) + struct.pack("<5i", 1, xr, yr, zr, 1)
                + struct.pack("<6f", *bbox[0], *bbox[1]))
        f.write(np.ascontiguousarray(data).tobytes())


# -- normalisation -----------------------------------------------------------------
def normaliser(dtype, bits=None, value_range=None, source="volume"):
    """The map raw value -> s (unclipped) for voxels of this type; used for TF ranges too."""
    dtype = np.dtype(dtype)
    if value_range is not None:
        lo, hi = value_range
        if not hi > lo:
            raise PreintError(f"range: needs lo < hi, got {lo:g} {hi:g}")
        return lambda v: (np.asarray(v, np.float64) - lo) / (hi - lo)
    if np.issubdtype(dtype, np.integer):
        if bits is not None:
            if not 1 <= bits <= 8 * dtype.itemsize:
                raise PreintError(f"bits: {bits} does not fit the {dtype} voxels of {source}")
            scale = float(2 ** bits - 1)
        elif dtype.kind == "u":
            scale = float(np.iinfo(dtype).max)
        else:  # signed: the positive range of the same width (CT stored as int16)
            scale = float(2 ** (8 * dtype.itemsize - 1) - 1)
        return lambda v: np.asarray(v, np.float64) / scale
    if np.issubdtype(dtype, np.floating):
        return lambda v: np.asarray(v, np.float64)
    raise PreintError(f"filename: {source} has unsupported voxel type {dtype}")


def load_volume(path, bits=None, value_range=None, raw=None):
    """(s, spacing, to_s): normalised float32 volume (z, y, x), voxel spacing (x, y, z)
    or None, and the raw-value -> s map."""
    data, spacing = read_array(path, raw)
    if data.ndim == 4 and data.shape[-1] == 1:
        data = data[..., 0]
    if data.ndim != 3:
        raise PreintError(f"filename: {path} is not a 3-D volume (shape {list(data.shape)})")
    if min(data.shape) < 1:
        raise PreintError(f"filename: {path} is empty (shape {list(data.shape)})")
    if np.issubdtype(data.dtype, np.floating) and not np.all(np.isfinite(data)):
        bad = int(np.count_nonzero(~np.isfinite(data)))
        raise PreintError(f"filename: {path} has {bad} NaN or infinite voxel(s)")
    to_s = normaliser(data.dtype, bits, value_range, source=path)
    s = to_s(data)
    outside = np.count_nonzero((s < -1e-6) | (s > 1 + 1e-6))
    if outside:  # clipped, not refused: but say so, it usually means a missing `range`
        import mitsuba as mi
        mi.Log(mi.LogLevel.Warn, f"tfmedium: {outside} voxel(s) of {path} map outside [0, 1] "
               f"(values {float(data.min()):g} .. {float(data.max()):g}) and are clipped; "
               f"give 'range' (\"lo hi\") or 'bits' to normalise them")
    return np.clip(s, 0.0, 1.0).astype(np.float32), spacing, to_s
