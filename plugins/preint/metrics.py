"""Image error metrics: RMSE, relative RMSE, PSNR and ꟻLIP (NVIDIA's flip-evaluator).

RMSE, relative RMSE (RMSE / RMS of the reference) and PSNR (peak: the reference's
largest value) are computed on linear radiance; ꟻLIP in its LDR form on the sRGB
encoding of both images clipped to [0, 1], as they would be displayed.
"""
import os

import numpy as np

from .errors import PreintError


def read_image(path, name="image"):
    """Linear RGB (H, W, 3) float64 from EXR (linear) or PNG/JPEG (sRGB decoded)."""
    import mitsuba as mi
    if not os.path.isfile(path):
        raise PreintError(f"{name}: file not found: {path}")
    try:
        bmp = mi.Bitmap(path)
        bmp = bmp.convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.Float32, srgb_gamma=False)
    except Exception as e:
        raise PreintError(f"{name}: cannot read image {path}: {e}")
    return np.array(bmp, dtype=np.float64)


def srgb(linear):
    x = np.clip(linear, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def as_rgb(img):
    img = np.asarray(img, dtype=np.float64)
    if img.ndim == 2:
        img = img[..., None]
    return np.repeat(img, 3, axis=-1) if img.shape[-1] == 1 else img[..., :3]


def rmse(test, ref):
    return float(np.sqrt(np.mean((as_rgb(test) - as_rgb(ref)) ** 2)))


def rel_rmse(test, ref):
    return rmse(test, ref) / max(float(np.sqrt(np.mean(as_rgb(ref) ** 2))), 1e-30)


def psnr(test, ref):
    mse = rmse(test, ref) ** 2
    peak = max(float(as_rgb(ref).max()), 1e-30)
    return float("inf") if mse == 0 else float(10 * np.log10(peak * peak / mse))


def flip(test, ref):
    """(mean ꟻLIP, error map (H, W, 3) with the magma colour map)."""
    import flip_evaluator
    error_map, mean, _ = flip_evaluator.evaluate(
        srgb(as_rgb(ref)).astype(np.float32), srgb(as_rgb(test)).astype(np.float32), "LDR",
        inputsRGB=True, applyMagma=True)
    return float(mean), np.asarray(error_map)


def compare(test, ref, with_flip=True):
    test, ref = as_rgb(test), as_rgb(ref)
    if test.shape != ref.shape:
        raise PreintError(f"compare: image sizes differ: {test.shape[1]}x{test.shape[0]} "
                          f"vs {ref.shape[1]}x{ref.shape[0]}")
    out = {"rmse": rmse(test, ref), "rel_rmse": rel_rmse(test, ref), "psnr": psnr(test, ref)}
    if with_flip:
        out["flip"] = flip(test, ref)[0]
    return out
