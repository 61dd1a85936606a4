"""Scalar volumes: read a file, normalise its values to [0, 1], report its voxel spacing.

Formats: ``.npy``; ``.nrrd`` / ``.nhdr`` (raw, ascii, gzip or bzip2: the header by pynrrd,
the data read here within what the header's sizes and type need; ``spacings`` or
``space directions``); Mitsuba's ``.vol`` grid (its bounding box gives the spacing);
headerless raw files, given ``RawLayout`` (dimensions, dtype, byte order).
Arrays are indexed (z, y, x) like Mitsuba's ``VolumeGrid``.

Integers are normalised by their type (uint8 / 255, uint16 / 65535, or ``bits``:
12 gives / 4095); floats are taken as already normalised unless ``value_range``
(lo, hi) maps [lo, hi] to [0, 1].  The data's own min/max is never used, so a
constant volume renders as that constant.
"""
import bz2
import os
import struct
import zlib
from dataclasses import dataclass

import numpy as np

from .errors import PreintError
from .files import not_regular

SUFFIXES = (".npy", ".nrrd", ".nhdr", ".vol", ".raw")
#: Bytes a voxel costs while it is loaded and rendered besides the file's own values and
#: its stored texels (texture.py: 4 float32, 1 or 2 bytes): a margin for the slabs in flight
#: and the macro grid (measured at 512^3: 1.14 GiB peak for a 256 MiB uint16 file stored as
#: float32, i.e. ~2 + 4 + 2.5 bytes a voxel).
WORK_BYTES_PER_VOXEL = 2
MAX_DIMENSION = 1 << 15       # voxels along one axis
RAW_DTYPES = ("uint8", "int8", "uint16", "int16", "uint32", "int32", "float32", "float64")


@dataclass
class RawLayout:
    """How to read a headerless raw file."""
    dimensions: tuple          # (x, y, z) voxels
    dtype: str = "uint8"       # one of RAW_DTYPES
    byte_order: str = "little"
    header_bytes: int = 0

    def __post_init__(self):
        dims = tuple(self.dimensions)
        if len(dims) != 3 or min(dims) < 1 or max(dims) > MAX_DIMENSION:
            raise PreintError(f"dimensions: expected three voxel counts in [1, {MAX_DIMENSION}] "
                              f"\"x y z\", got {' '.join(map(str, dims))}")
        if self.header_bytes < 0:
            raise PreintError(f"header_bytes: must be >= 0, got {self.header_bytes}")
        self.numpy_dtype()

    def numpy_dtype(self):
        if self.dtype not in RAW_DTYPES:
            raise PreintError(f"dtype: unknown raw voxel type '{self.dtype}' (one of {', '.join(RAW_DTYPES)})")
        if self.byte_order not in ("little", "big"):
            raise PreintError(f"byte_order: expected 'little' or 'big', got '{self.byte_order}'")
        return np.dtype(self.dtype).newbyteorder("<" if self.byte_order == "little" else ">")


def default_budget_gib():
    """Half the machine's physical memory: the default of ``max_volume_gib``."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2 / 2**30
    except (ValueError, OSError, AttributeError):
        return 8.0


def need_gib(shape, bytes_per_voxel):
    """Memory (GiB) a volume of this shape needs: ``bytes_per_voxel`` of its own (the file's
    values, or a derived structure) beside the ~WORK_BYTES_PER_VOXEL a render works with."""
    return float(np.prod(np.asarray(shape, dtype=np.float64))) * (bytes_per_voxel + WORK_BYTES_PER_VOXEL) / 2**30


def check_budget(shape, itemsize, budget_gib, path, block=None):
    """Refuse, before anything is read, a volume whose load would pass the memory budget."""
    shape = [int(v) for v in shape]
    if len(shape) < 3 or any(v < 1 for v in shape):
        raise PreintError(f"filename: {path} is not a 3-D volume (shape {shape})")
    if max(shape) > MAX_DIMENSION:
        raise PreintError(f"filename: {path} has {max(shape)} voxels along an axis, over {MAX_DIMENSION}")
    part = shape if block is None else [b - a for a, b in block]
    need = need_gib(part, itemsize)
    if need > budget_gib:
        dims = " x ".join(map(str, part[::-1])) + ("" if block is None else " (a brick's)")
        raise PreintError(f"filename: {path} holds {dims} voxels, which need about {need:.3g} GiB "
                          f"to load and render, over max_volume_gib = {budget_gib:.3g}")


def _peek(path, ext, raw):
    """(shape, dtype) from the header alone, or None for formats read whole anyway."""
    if raw is not None:
        return tuple(raw.dimensions[::-1]), raw.numpy_dtype()
    if ext == ".npy":
        fmt = np.lib.format
        with open(path, "rb") as f:                          # the header only
            version = fmt.read_magic(f)
            read = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
            shape, _, dtype = read(f)
        if dtype.hasobject:
            raise PreintError(f"filename: {path} holds Python objects, not voxels")
        return shape, dtype
    if ext in (".nrrd", ".nhdr"):
        import nrrd
        check_nrrd_fields(path)
        header = nrrd.read_header(path)
        dt = np.dtype(nrrd.reader._determine_datatype(header))
        return tuple(int(v) for v in header["sizes"])[::-1], dt
    if ext == ".vol":
        with open(path, "rb") as f:
            head = f.read(24)
        if len(head) == 24 and head[:3] == b"VOL":
            xr, yr, zr = struct.unpack("<3i", head[8:20])
            return (zr, yr, xr), np.dtype("<f4")
    return None


def check_regular(path, what="volume file"):
    """A file that exists, is readable and is a regular file: a FIFO would block and a
    device (/dev/zero) never end."""
    kind = not_regular(path)
    if kind == "missing":
        raise PreintError(f"filename: {what} not found: {path}")
    if kind is not None:
        raise PreintError(f"filename: {what} {path} is {kind}, not a regular file")
    if not os.access(path, os.R_OK):
        raise PreintError(f"filename: {what} is not readable: {path}")


#: A NRRD header's text is read at most this far (a header is a few hundred bytes)
MAX_NRRD_HEADER = 1 << 20
#: Bytes a compressed NRRD's 'byte skip' may skip in the inflated stream (it is inflated to
#: skip them: without a bound, a header could make it inflate gigabytes before any check)
MAX_NRRD_BYTE_SKIP = 1 << 26


def nrrd_fields(path):
    """The NRRD header's fields as written ({field: text}, field names lower case): pynrrd
    reads 'sizes: 16.5 16 16' as 16 16 16, and takes a 'dimension' the sizes contradict."""
    fields = {}
    with open(path, "rb") as f:
        lines = f.read(MAX_NRRD_HEADER).split(b"\n")
    if not lines[0].startswith(b"NRRD"):
        return None                                    # not a NRRD file: pynrrd says so
    for line in lines[1:]:
        text = line.decode("latin-1").strip()
        if not text:
            break
        if text.startswith("#") or ":=" in text:          # comments, key/value pairs
            continue
        key, sep, value = text.partition(":")
        if sep:
            fields[key.strip().lower()] = value.strip()
    return fields


def check_nrrd_fields(path):
    """Refuse, naming the field, sizes that are not whole positive numbers, a dimension the
    sizes do not have, and per-axis fields (spacings) of another count."""
    fields = nrrd_fields(path)
    if fields is None:
        return
    sizes = fields.get("sizes", "").split()
    if not sizes or not all(s.isdigit() and int(s) > 0 for s in sizes):
        raise PreintError(f"filename: {path}: NRRD 'sizes: {fields.get('sizes', '')[:60]}' must be whole numbers > 0")
    if any(int(s) > MAX_DIMENSION for s in sizes):        # (before numpy's int64 wraps 2^63 - 1)
        raise PreintError(f"filename: {path}: NRRD 'sizes: {fields['sizes'][:60]}': at most {MAX_DIMENSION} "
                          f"voxels an axis")
    dim = fields.get("dimension", "")
    if not dim.isdigit() or int(dim) != len(sizes):
        raise PreintError(f"filename: {path}: NRRD 'dimension: {dim[:20]}' but {len(sizes)} sizes "
                          f"('sizes: {fields['sizes'][:60]}')")
    for key in ("spacings", "thicknesses", "kinds", "centerings"):
        if key in fields and len(fields[key].split()) != len(sizes):
            raise PreintError(f"filename: {path}: NRRD '{key}' has {len(fields[key].split())} entries for "
                              f"{len(sizes)} axes")


_NRRD_CODECS = {"gzip": "gzip", "gz": "gzip", "bzip2": "bzip2", "bz2": "bzip2"}
_NRRD_TEXT = ("ascii", "text", "txt")


def _read_nrrd(path, need_spacing):
    """(data (z, y, x), spacing) of a NRRD file: the header by pynrrd, the data here, so
    that what is read is bounded by the header's sizes and type (pynrrd inflates a
    compressed stream whole: a 32^3 header over a 2 GiB stream took 2.2 GB before failing)
    and a detached 'data file' must be a regular file."""
    import nrrd
    with open(path, "rb") as fh:
        header = nrrd.read_header(fh)
        dtype = np.dtype(nrrd.reader._determine_datatype(header))
        sizes = tuple(int(v) for v in header["sizes"])
        count = int(np.prod(sizes, dtype=np.int64))
        need = count * dtype.itemsize
        enc = str(header.get("encoding", "raw")).lower()
        if enc != "raw" and enc not in _NRRD_CODECS and enc not in _NRRD_TEXT:
            raise PreintError(f"filename: {path}: NRRD encoding '{header.get('encoding')}' is not supported "
                              f"(raw, ascii, gzip, bzip2)")
        line_skip = int(header.get("lineskip", header.get("line skip", 0)))
        byte_skip = int(header.get("byteskip", header.get("byte skip", 0)))
        if line_skip < 0 or byte_skip < -1:
            raise PreintError(f"filename: {path}: NRRD line skip {line_skip} / byte skip {byte_skip}: "
                              f"need >= 0 / >= -1")
        name = header.get("datafile", header.get("data file"))
        if name is None:
            data = _nrrd_data(fh, path, enc, dtype, count, need, line_skip, byte_skip)
        else:
            name = str(name)
            if name.upper().startswith("LIST") or len(name.split()) > 1:
                raise PreintError(f"filename: {path}: 'data file: {name[:60]}' (several files) is not supported")
            data_path = name if os.path.isabs(name) else os.path.join(os.path.dirname(path), name)
            check_regular(data_path, f"{os.path.basename(path)}'s 'data file'")
            with open(data_path, "rb") as df:
                data = _nrrd_data(df, data_path, enc, dtype, count, need, line_skip, byte_skip)
    return data.reshape(sizes[::-1]), _nrrd_spacing(header, path, need_spacing)


def _nrrd_data(f, path, enc, dtype, count, need, line_skip, byte_skip):
    for k in range(line_skip):
        if not f.readline(1 << 20):
            raise PreintError(f"filename: {path}: NRRD 'line skip: {line_skip}' passes the end of the file "
                              f"after {k} lines")
    if enc in _NRRD_CODECS:            # skips count in the inflated stream
        head = max(byte_skip, 0)
        if head > MAX_NRRD_BYTE_SKIP:
            raise PreintError(f"filename: {path}: NRRD 'byte skip: {byte_skip}' of a {enc} stream is over the "
                              f"{MAX_NRRD_BYTE_SKIP >> 20} MiB it may skip (they are inflated to be skipped)")
        raw = _inflate(f, _NRRD_CODECS[enc], head + need, path)
        raw = raw[-need:] if byte_skip == -1 else raw[head:]
        data = np.frombuffer(bytes(raw[:need]), dtype)
    elif enc in _NRRD_TEXT:
        data = _nrrd_text(f, path, dtype, count)
    else:
        if byte_skip == -1:
            f.seek(-need, os.SEEK_END)
        else:
            f.seek(byte_skip, os.SEEK_CUR)
        offset = f.tell()
        if os.path.getsize(path) - offset < need:
            raise PreintError(f"filename: {path} holds {(os.path.getsize(path) - offset) // dtype.itemsize} values "
                              f"where its header's sizes give {count}")
        # memory-mapped: a brick reads its part only, normalisation the rest slab by slab
        return np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=(count,))
    if data.size != count:
        raise PreintError(f"filename: {path} holds {data.size} values where its header's sizes give {count}")
    return data


def _nrrd_text(f, path, dtype, count):
    """ASCII voxels, read as numbers and refused where the type cannot hold them (numpy's
    text reader wraps: uchar 300 came out 44)."""
    v = np.fromfile(f, np.float64, count=count, sep=" ")
    if np.issubdtype(dtype, np.integer):
        info = np.iinfo(dtype)
        bad = ~np.isfinite(v) | (v < info.min) | (v > info.max) | (v != np.round(v))
        if np.any(bad):
            raise PreintError(f"filename: {path}: ASCII value {v[np.argmax(bad)]:g} (value {int(np.argmax(bad))}) "
                              f"is not a {dtype.name} (whole, {info.min} to {info.max})")
    return v.astype(dtype)


def _inflate(f, codec, limit, path):
    """The decompressed stream, refused as soon as it passes ``limit`` bytes.  A gzip or
    bzip2 file may hold several members one after another (``cat a.gz b.gz``, parallel
    compressors): each is inflated in turn; other bytes after the last are left alone."""
    new = (lambda: zlib.decompressobj(zlib.MAX_WBITS | 32)) if codec == "gzip" else bz2.BZ2Decompressor
    magic = b"\x1f\x8b" if codec == "gzip" else b"BZh"
    d, out, pending = new(), bytearray(), b""
    while len(out) <= limit:
        chunk = pending or f.read(1 << 20)
        pending = b""
        if not chunk:
            break
        try:
            out += d.decompress(chunk, limit + 1 - len(out))
        except (zlib.error, OSError, EOFError) as e:
            raise PreintError(f"filename: {path}: corrupt {codec} stream ({e})")
        if d.eof:                                   # a member ends: another may follow
            pending = d.unused_data
            if len(pending) < len(magic):
                pending += f.read(1 << 20)
            if not pending.startswith(magic):
                break
            d = new()
    if len(out) > limit:
        raise PreintError(f"filename: {path}: its {codec} stream inflates beyond the {limit} bytes that its "
                          f"header's sizes and type need")
    return out


def read_array(path, raw=None, budget_gib=None, need_spacing=True, storage=lambda dtype: 4, block=None):
    """Raw array (z, y, x) and voxel spacing (x, y, z), or None when the file has none.
    The header is read first: a volume over ``budget_gib`` is refused before its data.
    ``need_spacing``: the file's spacing will be used (no ``spacing`` property overrides it):
    one that is not finite and > 0 is then refused, as the property's would be.
    ``storage``: bytes a voxel of this dtype is stored as; ``block``: the part that will be
    read (a brick's), which the budget is then for."""
    check_regular(path)
    ext = os.path.splitext(path)[1].lower()
    budget_gib = default_budget_gib() if budget_gib is None else budget_gib
    try:
        peek = _peek(path, ext, raw)
    except PreintError:
        raise
    except Exception as e:
        raise PreintError(f"filename: cannot read volume {path}: {e}")
    if peek is not None:
        shape, dtype = peek
        compressed = ext in (".nrrd", ".nhdr")    # a gzip stream is inflated whole (else memory-mapped)
        check_budget(shape, (dtype.itemsize if compressed else 0) + storage(dtype), budget_gib, path, block)
    if raw is not None:
        return _read_raw(path, raw), None
    try:
        if ext == ".npy":
            return np.load(path, allow_pickle=False, mmap_mode="r"), None
        if ext in (".nrrd", ".nhdr"):
            return _read_nrrd(path, need_spacing)
        if ext == ".vol":
            return read_vol(path, need_spacing)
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
    dt = raw.numpy_dtype()
    expected = raw.header_bytes + dt.itemsize * dims[0] * dims[1] * dims[2]
    size = os.path.getsize(path)
    if size != expected:
        raise PreintError(
            f"filename: raw file {path} has {size} bytes, but dimensions {dims[0]} x {dims[1]} x {dims[2]} "
            f"of {raw.dtype}{' after a %d-byte header' % raw.header_bytes if raw.header_bytes else ''} "
            f"need {expected}")
    # memory-mapped: normalisation reads it slab by slab, no second raw copy
    return np.memmap(path, dtype=dt, mode="r", offset=raw.header_bytes,
                     shape=(dims[2], dims[1], dims[0]))


def _bad_spacing(path, field, sp, need):
    """Refuse a file's spacing that is not finite and > 0 (when it would be used)."""
    if need:
        raise PreintError(f"filename: {path}: its {field} give the voxel spacing "
                          f"{' '.join(f'{v:g}' for v in np.ravel(sp))}, not finite and > 0; fix the header, "
                          f"or give the 'spacing' property (it overrides the file's) or honor_spacing false")
    return None


def _nrrd_spacing(header, path="", need=True):
    if "spacings" in header:
        field = "NRRD 'spacings'"
        sp = np.asarray(header["spacings"], dtype=np.float64)
    elif header.get("space directions") is not None:
        field = "NRRD 'space directions'"
        dirs = np.asarray(header["space directions"], dtype=np.float64)
        rows = [r for r in np.atleast_2d(dirs) if not np.all(np.isnan(r))]     # non-spatial axes are NaN rows
        sp = np.linalg.norm(np.array(rows), axis=1) if rows else np.zeros(0)
    else:
        return None
    if sp.size < 3:
        return None
    sp = sp[-3:]                            # pynrrd lists axes x fastest: (x, y, z)
    if not np.all(np.isfinite(sp)) or np.any(sp <= 0) or np.any(sp > 1e30):
        return _bad_spacing(path, field, sp, need)
    return sp


# -- Mitsuba's .vol grid (format 3, float32) ---------------------------------------
def read_vol(path, need_spacing=True):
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
    count = (os.path.getsize(path) - 48) // 4
    data = np.memmap(path, dtype="<f4", mode="r", offset=48, shape=(count,)) if count > 0 else np.zeros(0, "<f4")
    if data.size != xr * yr * zr:
        raise PreintError(f"filename: {path} holds {data.size} values, its header says {xr} x {yr} x {zr}")
    extent = bbox[3:] - bbox[:3]
    if not np.all(np.isfinite(bbox)) or np.any(extent <= 0):
        return data.reshape(zr, yr, xr), _bad_spacing(path, f".vol bounding box {' '.join(f'{v:g}' for v in bbox)}",
                                                      extent / np.array([xr, yr, zr]), need_spacing)
    return data.reshape(zr, yr, xr), extent / np.array([xr, yr, zr])


def write_vol(path, data, bbox=((0, 0, 0), (1, 1, 1))):
    """Write a (z, y, x) float volume as a Mitsuba .vol grid (readable by ``gridvolume``)."""
    data = np.asarray(data, dtype="<f4")
    zr, yr, xr = data.shape
    with open(path, "wb") as f:
        f.write(b"VOL" + bytes([3]) + struct.pack("<5i", 1, xr, yr, zr, 1)
                + struct.pack("<6f", *bbox[0], *bbox[1]))
        f.write(np.ascontiguousarray(data).tobytes())


# -- normalisation -----------------------------------------------------------------
def affine_normaliser(dtype, bits=None, value_range=None, source="volume"):
    """(a, b) with s = (v - a) / b for voxels of this type: `range` lo, hi - lo; integers
    0 and 2^bits - 1 (unsigned: the type's maximum; signed: the positive range of the same
    width, CT stored as int16); floats 0 and 1."""
    dtype = np.dtype(dtype)
    if value_range is not None:
        lo, hi = value_range
        if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo and np.isfinite(hi - lo)):
            raise PreintError(f"range: needs finite lo < hi, got {lo:g} {hi:g}")
        return float(lo), float(hi - lo)
    if np.issubdtype(dtype, np.integer):
        if bits is not None:
            if not 1 <= bits <= 8 * dtype.itemsize:
                raise PreintError(f"bits: {bits} does not fit the {dtype} voxels of {source}")
            return 0.0, float(2 ** bits - 1)
        if dtype.kind == "u":
            return 0.0, float(np.iinfo(dtype).max)
        return 0.0, float(2 ** (8 * dtype.itemsize - 1) - 1)
    if np.issubdtype(dtype, np.floating):
        return 0.0, 1.0
    raise PreintError(f"filename: {source} has unsupported voxel type {dtype}")


def normaliser(dtype, bits=None, value_range=None, source="volume"):
    """The map raw value -> s (unclipped, float64) for voxels of this type; for TF ranges."""
    a, b = affine_normaliser(dtype, bits, value_range, source)
    return lambda v: (np.asarray(v, np.float64) - a) / b


def _as_3d(data, source, name):
    if data.ndim == 4 and data.shape[-1] == 1:
        data = data[..., 0]
    if data.ndim != 3:
        raise PreintError(f"{name}: {source} is not a 3-D volume (shape {list(data.shape)})")
    if min(data.shape) < 1:
        raise PreintError(f"{name}: {source} is empty (shape {list(data.shape)})")
    return data


def bytes_layout(dtype, bits=None, value_range=None, source="volume"):
    """(channels, a, b) when voxels of this type keep 1 or 2 bytes a voxel (texture.py's
    ``bytes`` layout: 8- and 16-bit integers, a normaliser whose zero a and top a + b are
    whole raw values), else None (float32)."""
    dtype = np.dtype(dtype)
    if not np.issubdtype(dtype, np.integer) or dtype.itemsize > 2:
        return None
    a, b = affine_normaliser(dtype, bits, value_range, source)
    if a != int(a) or b != int(b) or not 1 <= b <= 65535:
        return None
    return (1 if b <= 255 else 2), int(a), int(b)


def check_bits(dtype, bits, source):
    if bits is not None and not np.issubdtype(dtype, np.integer):
        raise PreintError(f"bits: applies to integer voxels, but {source} holds {dtype} "
                          f"(give 'range' \"lo hi\" for float data)")


def warn_clipped(outside, lo, hi, source):
    if outside:  # clipped, not refused: but say so, it usually means a missing `range`
        import mitsuba as mi
        mi.Log(mi.LogLevel.Warn, f"tfmedium: {outside} voxel(s) of {source} map outside [0, 1] "
               f"(values {lo:g} .. {hi:g}) and are clipped; "
               f"give 'range' (\"lo hi\") or 'bits' to normalise them")


def normalise(data, bits=None, value_range=None, source="volume", name="filename", out=None, warn=True):
    """(s, to_s): raw values (z, y, x) as the normalised float32 field, clipped to [0, 1]
    (with a warning saying how many were clipped, unless not ``warn``), in slabs so that no
    float64 copy of the whole volume exists (written into ``out`` when given); and the
    raw-value -> s map."""
    data = _as_3d(data, source, name)
    is_float = np.issubdtype(data.dtype, np.floating)
    check_bits(data.dtype, bits, source)
    to_s = normaliser(data.dtype, bits, value_range, source=source)
    a, b = affine_normaliser(data.dtype, bits, value_range, source=source)
    # float32 arithmetic where it is exact enough (values of 16 bits or fewer, float32 data)
    # and a, b are far inside float32's range (a range such as "0 3.4e38" overflows it):
    # a correctly rounded division of exactly represented values
    small = data.dtype.itemsize <= 2 or data.dtype == np.float32
    work = np.float32 if small and abs(a) < 1e30 and 1e-30 < b < 1e30 else np.float64
    s = np.empty(data.shape, np.float32) if out is None else out
    outside = bad = 0
    lo, hi = np.inf, -np.inf
    slab = max(1, (1 << 22) // (data.shape[1] * data.shape[2]))
    for z in range(0, data.shape[0], slab):
        v = np.asarray(data[z:z + slab])
        if is_float:
            bad += int(np.count_nonzero(~np.isfinite(v)))
            if bad:
                continue
        v_lo, v_hi = float(v.min()), float(v.max())
        lo, hi = min(lo, v_lo), max(hi, v_hi)
        sv = v.astype(work)
        with np.errstate(over="ignore"):   # float32 data beyond +-1e38 in float32: inf, clipped
            if a:
                np.subtract(sv, work(a), out=sv)
            if b != 1.0:
                np.divide(sv, work(b), out=sv)
        if (v_lo - a) / b < -1e-6 or (v_hi - a) / b > 1 + 1e-6:    # rare: clip, and count
            outside += int(np.count_nonzero((sv < -1e-6) | (sv > 1 + 1e-6)))
        s[z:z + slab] = np.clip(sv, 0.0, 1.0)
        drop_pages(data[z:z + slab])
    if bad:
        raise PreintError(f"{name}: {source} has {bad} NaN or infinite voxel(s)")
    if warn:
        warn_clipped(outside, lo, hi, source)
    return s, to_s


def quantise(data, out, a, b, source="volume", warn=True):
    """q = clip(v, a, a + b) - a of raw integers (z, y, x), slab by slab, into ``out``
    (uint8 or big-endian uint16, (z, y, x)): the bytes layout's texels (s = q / b)."""
    data = _as_3d(data, source, "filename")
    outside = 0
    lo, hi = np.inf, -np.inf
    slab = max(1, (1 << 22) // (data.shape[1] * data.shape[2]))
    for z in range(0, data.shape[0], slab):
        v = np.asarray(data[z:z + slab])
        v_lo, v_hi = int(v.min()), int(v.max())
        lo, hi = min(lo, v_lo), max(hi, v_hi)
        if v_lo < a or v_hi > a + b:
            outside += int(np.count_nonzero((v < a) | (v > a + b)))
            v = np.clip(v, a, a + b)
        out[z:z + slab] = v - a if a else v
        drop_pages(data[z:z + slab])
    if warn:
        warn_clipped(outside, lo, hi, source)


def drop_pages(v):
    """Give back the pages a memory-mapped slab ``v`` was read through (they are the file's:
    read again if needed), so that reading a volume slab by slab keeps one slab resident,
    not the whole file (a 1 GiB volume's pages otherwise stay in the process's memory)."""
    mm = getattr(v, "_mmap", None)
    if mm is None or v.size == 0:
        return
    import mmap
    base = np.frombuffer(mm, np.uint8).__array_interface__["data"][0]
    lo, hi = np.lib.array_utils.byte_bounds(v)
    page = mmap.PAGESIZE
    start = (lo - base) // page * page
    try:
        mm.madvise(mmap.MADV_DONTNEED, start, min(hi - base, len(mm)) - start)
    except (OSError, ValueError, AttributeError):
        pass                                  # an advice only


def block_of(data, block):
    """The part ``block`` ((z0, z1), (y0, y1), (x0, x1)) of a 3-D array (z, y, x): a view of
    a memory map reads only what is used."""
    if block is None:
        return data
    return data[tuple(slice(int(a), int(b)) for a, b in block)]


def load_field(data, path, bits=None, value_range=None, layout="auto", block=None):
    """(field, to_s): the voxels of ``data`` (read_array's, (z, y, x); only ``block`` of
    them, ((z0, z1), (y0, y1), (x0, x1)), when given: a brick with its ghost voxels) as a
    texture.Field, 1 or 2 bytes a voxel where the data allow (``bytes_layout``) unless
    ``layout`` is float32; and the raw-value -> s map.  A brick's load does not warn of
    clipped voxels: its plan does, once for the volume (``bricks.brick_range`` counts)."""
    from . import texture
    data = _as_3d(data, path, "filename")
    full = data.shape
    part = block_of(data, block)
    origin = (0, 0, 0) if block is None else (block[2][0], block[1][0], block[0][0])
    check_bits(data.dtype, bits, path)                 # before the texels are allocated
    packed = bytes_layout(data.dtype, bits, value_range, path) if layout == "auto" else None
    if packed is None:
        tensor, view = texture.empty_float(part.shape)
        _, to_s = normalise(part, bits, value_range, source=path, out=view, warn=block is None)
        return texture.Field(tensor, "float32", shape=full, origin=origin), to_s
    channels, a, b = packed
    tensor, view = texture.empty_bytes(part.shape, channels)
    quantise(part, view.view(">u2")[..., 0] if channels == 2 else view[..., 0], a, b, path, warn=block is None)
    to_s = normaliser(data.dtype, bits, value_range, source=path)
    return texture.Field(tensor, "bytes", scale=1.0 / b, shape=full, origin=origin), to_s
