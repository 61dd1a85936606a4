"""Image error metrics: RMSE, relative RMSE, PSNR and ꟻLIP (NVIDIA's flip-evaluator).

RMSE, relative RMSE (RMSE / RMS of the reference) and PSNR (peak: the reference's
largest value) are computed on linear radiance; ꟻLIP in its LDR form on the sRGB
encoding of both images clipped to [0, 1], as they would be displayed.
"""
import os
import struct

import numpy as np

from .errors import PreintError


#: Largest image compared (pixels): 8 K x 4 K; each is held as float32 RGB (400 MiB), the
#: metrics read them in blocks and ꟻLIP in tiles (a compare of two such images peaks near
#: 1.1 GiB, with a heatmap 1.5 GiB)
MAX_IMAGE_PIXELS = 1 << 25
IMAGE_SUFFIXES = (".exr", ".png", ".jpg", ".jpeg")


def image_size(path, name="image"):
    """(width, height) from the file's header alone (EXR dataWindow, PNG IHDR, JPEG SOF),
    so that a header claiming 100000^2 pixels is refused before its decoder allocates."""
    with open(path, "rb") as f:
        head = f.read(1 << 20)
    bad = PreintError(f"{name}: {path} is not a readable EXR, PNG or JPEG image (its header)")
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        return struct.unpack(">II", head[16:24])
    if head[:2] == b"\xff\xd8":
        i = 2
        while i + 9 < len(head):
            if head[i] != 0xFF:
                raise bad
            marker, length = head[i + 1], struct.unpack(">H", head[i + 2:i + 4])[0]
            if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
                h, w = struct.unpack(">HH", head[i + 5:i + 9])
                return w, h
            i += 2 + length
        raise bad
    if head[:4] == b"\x76\x2f\x31\x01":
        i = 8
        while i < len(head) and head[i] != 0:
            end = head.find(b"\0", i)
            kind_end = head.find(b"\0", end + 1)
            if end < 0 or kind_end < 0 or kind_end + 4 > len(head):
                raise bad
            size = struct.unpack("<i", head[kind_end + 1:kind_end + 5])[0]
            if head[i:end] == b"dataWindow" and size == 16:
                x0, y0, x1, y1 = struct.unpack("<4i", head[kind_end + 5:kind_end + 21])
                return x1 - x0 + 1, y1 - y0 + 1
            if size < 0:
                raise bad
            i = kind_end + 5 + size
        raise bad
    raise bad


def read_image(path, name="image"):
    """Linear RGB (H, W, 3) float32 from EXR (linear) or PNG/JPEG (sRGB decoded)."""
    import mitsuba as mi
    if not os.path.isfile(path):
        raise PreintError(f"{name}: file not found: {path}")
    if os.path.splitext(path)[1].lower() not in IMAGE_SUFFIXES:
        raise PreintError(f"{name}: {path}: compare reads {', '.join(IMAGE_SUFFIXES)} images")
    w, h = image_size(path, name)
    if w < 1 or h < 1 or w * h > MAX_IMAGE_PIXELS:
        raise PreintError(f"{name}: {path} claims {w} x {h} pixels in its header; compare takes 1 to "
                          f"{MAX_IMAGE_PIXELS} (2^25) pixels")
    try:
        bmp = mi.Bitmap(path)
        bmp = bmp.convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.Float32, srgb_gamma=False)
    except Exception as e:
        raise PreintError(f"{name}: cannot read image {path}: {e}")
    return np.array(bmp, dtype=np.float32)


def srgb(linear):
    x = np.clip(linear, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def as_rgb(img):
    """(H, W, 3) of a grey or RGB(A) image, without a copy where it already is one."""
    img = np.asarray(img)
    if img.ndim == 2:
        img = img[..., None]
    return np.repeat(img, 3, axis=-1) if img.shape[-1] == 1 else img[..., :3]


#: Rows of an image a metric reads at once (its float64 temporaries stay ~ 100 MB)
ROWS_AT_ONCE = 1 << 22


def _row_blocks(img):
    rows = max(1, ROWS_AT_ONCE // max(1, img.shape[1] * img.shape[2]))
    return [slice(y, y + rows) for y in range(0, img.shape[0], rows)]


def _sum_sq(a, b=None):
    """sum (a - b)^2 (or a^2) in float64, a block of rows at a time."""
    total = 0.0
    for rows in _row_blocks(a):
        d = a[rows].astype(np.float64) if b is None else a[rows].astype(np.float64) - b[rows]
        d = d.ravel()
        total += float(np.dot(d, d))
    return total


def rmse(test, ref):
    test, ref = as_rgb(test), as_rgb(ref)
    return float(np.sqrt(_sum_sq(test, ref) / test.size))


def rel_rmse(test, ref):
    ref = as_rgb(ref)
    return rmse(test, ref) / max(float(np.sqrt(_sum_sq(ref) / ref.size)), 1e-30)


def psnr(test, ref):
    mse = rmse(test, ref) ** 2
    peak = max(float(as_rgb(ref).max()), 1e-30)
    return float("inf") if mse == 0 else float(10 * np.log10(peak * peak / mse))


#: ꟻLIP is evaluated in tiles of this side with this margin each side: its filters reach
#: fewer than 16 pixels at its default 67 pixels per degree, so the tiles' interiors are the
#: whole image's error, bit for bit (measured), and its ~110 bytes a pixel of buffers are a
#: tile's only
FLIP_TILE, FLIP_MARGIN = 1024, 32


def flip(test, ref, heatmap=True):
    """(mean ꟻLIP, error map (H, W, 3) with the magma colour map, or None unless ``heatmap``)."""
    import flip_evaluator
    test, ref = as_rgb(test), as_rgb(ref)
    H, W = ref.shape[:2]
    total = 0.0
    out = np.empty((H, W, 3), np.float32) if heatmap else None
    for y0 in range(0, H, FLIP_TILE):
        for x0 in range(0, W, FLIP_TILE):
            y1, x1 = min(y0 + FLIP_TILE, H), min(x0 + FLIP_TILE, W)
            ya, xa, yb, xb = max(0, y0 - FLIP_MARGIN), max(0, x0 - FLIP_MARGIN), min(H, y1 + FLIP_MARGIN), \
                min(W, x1 + FLIP_MARGIN)
            r, t = (srgb(im[ya:yb, xa:xb].astype(np.float64)).astype(np.float32) for im in (ref, test))
            inner = (slice(y0 - ya, y1 - ya), slice(x0 - xa, x1 - xa))
            error, _, _ = flip_evaluator.evaluate(r, t, "LDR", inputsRGB=True, applyMagma=False)
            total += float(np.asarray(error, np.float64)[inner].sum())
            if heatmap:
                coloured, _, _ = flip_evaluator.evaluate(r, t, "LDR", inputsRGB=True, applyMagma=True)
                out[y0:y1, x0:x1] = np.asarray(coloured)[inner]
    return total / (H * W), out


def compare(test, ref, with_flip=True):
    test, ref = as_rgb(test), as_rgb(ref)
    if test.shape != ref.shape:
        raise PreintError(f"compare: image sizes differ: {test.shape[1]}x{test.shape[0]} "
                          f"vs {ref.shape[1]}x{ref.shape[0]}")
    out = {"rmse": rmse(test, ref), "rel_rmse": rel_rmse(test, ref), "psnr": psnr(test, ref)}
    if with_flip:
        out["flip"] = flip(test, ref, heatmap=False)[0]
    return out
