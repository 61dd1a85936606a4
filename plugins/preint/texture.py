"""The scalar field as the march reads it: the voxels' storage, and trilinear lookups of s.

Two layouts (``Field.layout``):

* ``float32``: s itself, a ``Texture3f`` over the published ``data`` tensor (float data,
  in-memory data, 32-bit integers, or a ``range`` whose ends are not whole raw values);
* ``bytes``: 8- and 16-bit integer data stay 1 or 2 bytes a voxel in a ``Texture3f8u``.  A
  texel holds q = clip(v, a, a + b) - a (the raw value above the normaliser's zero, s = q / b);
  16-bit q as two channels, high byte and low byte: interpolation is linear, so
  256 lerp(hi) + lerp(lo) = lerp(q) -- one fetch reads both, and s is exact to float32
  rounding.  Not half floats: their 11-bit significand holds 8-bit values exactly, not 12-
  or 16-bit ones; and Dr.Jit 1.5 has no 16-bit integer array to interpolate by hand.

A brick (``bricks.py``) stores only its block of texels, ``origin`` (x, y, z) in the whole
volume's texels, with its ghost voxels; lookups take whole-volume unit-cube points p and read
the block at q = (p N - origin) / n, so the segments and their samples stay the global ones.
"""
import hashlib

import drjit as dr
import mitsuba as mi
import numpy as np

LAYOUTS = ("auto", "float32")       # the medium's ``voxel_storage``: auto = bytes where it applies


class Field:
    """The stored texels and what s is of them; ``shape`` (nz, ny, nx) is the whole
    volume's, ``local_shape`` the stored block's."""

    def __init__(self, tensor, layout, scale=1.0, shape=None, origin=(0, 0, 0)):
        self.tensor, self.layout, self.scale = tensor, layout, float(scale)
        self.local_shape = tuple(int(v) for v in tensor.shape[:3])
        self.channels = int(tensor.shape[3])
        self.shape = tuple(shape) if shape is not None else self.local_shape
        self.origin = tuple(int(v) for v in origin)
        if self.shape == self.local_shape and self.origin == (0, 0, 0):
            self.affine = None
        else:
            N, n = np.array(self.shape[::-1], float), np.array(self.local_shape[::-1], float)
            self.affine = (mi.Vector3f(*[float(v) for v in N / n]),
                           mi.Vector3f(*[float(v) for v in -np.array(self.origin) / n]))
        tex_t = mi.Texture3f if layout == "float32" else mi.Texture3f8u
        self.tex = tex_t(tensor, filter_mode=dr.FilterMode.Linear, wrap_mode=dr.WrapMode.Clamp)
        #: s per 8-bit texture unit (Texture3f8u returns q / 255 per channel)
        self.k = self.scale * 255.0

    def local(self, p):
        """The stored block's texture coordinate of whole-volume unit-cube points p (for
        every texture over the stored voxels: pre's classified volume, the gradients)."""
        if self.affine is None:
            return p
        a, b = self.affine
        return dr.fma(p, a, b)

    @property
    def texels(self):
        """The stored values as numpy (z, y, x), a view of their memory: float32 s, or q as
        uint8 / big-endian uint16 (s = q * scale)."""
        v = np.asarray(self.tensor.array).reshape(self.local_shape + (self.channels,))
        return v.view(">u2")[..., 0] if self.channels == 2 else v[..., 0]

    @property
    def nbytes(self):
        return int(np.prod(self.local_shape)) * self.channels * (4 if self.layout == "float32" else 1)

    def key(self):
        """A hash of the stored values, their layout and placement (~1.5 GB/s)."""
        h = hashlib.sha1(memoryview(np.ascontiguousarray(self.texels)).cast("B"))
        return h.hexdigest() + str((self.layout, self.scale, self.shape, self.origin, self.local_shape))

    def _s(self, v):
        """s from one lookup's channels."""
        if self.layout == "float32":
            return v[0]
        if self.channels == 1:
            return v[0] * self.k if self.k != 1.0 else v[0]
        return dr.fma(v[0], self.k * 256.0, v[1] * self.k)

    def eval(self, p):
        """s(p), trilinear, at whole-volume unit-cube points p."""
        return self._s(self.tex.eval(self.local(p)))

    def eval_fetch(self, p, active=True):
        """s at the 8 voxels of the cell around p (bit 0 of a corner's index is x, bit 1 y,
        bit 2 z): what one trilinear lookup reads (none where not ``active``)."""
        return [self._s(v) for v in self.tex.eval_fetch(self.local(p), active)]

    def gather(self, idx):
        """s at flat indices (z, y, x order) of the stored block's voxels."""
        if self.layout == "float32":
            return dr.gather(mi.Float, self.tensor.array, idx)
        a = self.tensor.array
        if self.channels == 1:
            return mi.Float(dr.gather(mi.UInt8, a, idx)) * self.scale
        hi, lo = mi.Float(dr.gather(mi.UInt8, a, 2 * idx)), mi.Float(dr.gather(mi.UInt8, a, 2 * idx + 1))
        return dr.fma(hi, 256.0, lo) * self.scale

    def s_numpy(self):
        """s as a float32 numpy (z, y, x) array: the view itself for float32, else a copy
        (4 bytes a voxel: for references and checks, not the render)."""
        t = self.texels
        return t if self.layout == "float32" else (t.astype(np.float32) * np.float32(self.scale))

    def sampled_texels(self, limit=1 << 24):
        """(texels, k): about ``limit`` of the stored texels, every n-th along each axis (a
        view, no copy), and s per texel unit (1 for float32)."""
        t = self.texels
        step = max(1, int(np.ceil((t.size / limit) ** (1 / 3))))
        return t[::step, ::step, ::step], 1.0 if self.layout == "float32" else self.scale

    def s_range(self):
        """(min, max) of the stored s."""
        t, k = self.texels, 1.0 if self.layout == "float32" else self.scale
        return float(t.min()) * k, float(t.max()) * k


def empty_bytes(shape, channels):
    """(tensor, numpy view): an uninitialised (nz, ny, nx, channels) uint8 tensor whose
    memory the view writes (Dr.Jit's LLVM arrays are host memory): the texels are read
    into it slab by slab, with no second copy of the volume."""
    n = int(np.prod(shape)) * channels
    tensor = mi.TensorXu8(dr.empty(mi.UInt8, n), shape=tuple(shape) + (channels,))
    dr.eval(tensor)
    return tensor, _view(tensor, tuple(shape) + (channels,))


def empty_float(shape):
    """(tensor, numpy view) of an uninitialised (nz, ny, nx, 1) float32 tensor."""
    tensor = mi.TensorXf(dr.empty(mi.Float, int(np.prod(shape))), shape=tuple(shape) + (1,))
    dr.eval(tensor)
    return tensor, _view(tensor, tuple(shape))


def _view(tensor, shape):
    """A writable numpy view of an evaluated tensor's memory (checked: a copy would leave
    the tensor unwritten)."""
    view = np.asarray(tensor.array).reshape(shape)
    if not view.flags.writeable or not np.shares_memory(view, np.asarray(tensor.array)):
        raise RuntimeError("texture: Dr.Jit gave no writable view of a tensor's memory")
    return view
