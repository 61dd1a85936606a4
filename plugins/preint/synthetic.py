"""Volumes generated in code, so the demo and tests need nothing but this repository."""
import os

import numpy as np

# Modified 3-D Shepp-Logan phantom (Shepp & Logan 1974; 3-D ellipsoids after Kak & Slaney,
# higher-contrast intensities after Toft): A, semi-axes (a, b, c), centre (x0, y0, z0),
# rotation phi (degrees) about z.
SHEPP_LOGAN_3D = [
    (1.0, 0.6900, 0.920, 0.810, 0.00, 0.0000, 0.00, 0),
    (-0.8, 0.6624, 0.874, 0.780, 0.00, -0.0184, 0.00, 0),
    (-0.2, 0.1100, 0.310, 0.220, 0.22, 0.0000, 0.00, -18),
    (-0.2, 0.1600, 0.410, 0.280, -0.22, 0.0000, 0.00, 18),
    (0.1, 0.2100, 0.250, 0.410, 0.00, 0.3500, -0.15, 0),
    (0.1, 0.0460, 0.046, 0.050, 0.00, 0.1000, 0.25, 0),
    (0.1, 0.0460, 0.046, 0.050, 0.00, -0.1000, 0.25, 0),
    (0.1, 0.0460, 0.023, 0.050, -0.08, -0.6050, 0.00, 0),
    (0.1, 0.0230, 0.023, 0.020, 0.00, -0.6060, 0.00, 0),
    (0.1, 0.0230, 0.046, 0.020, 0.06, -0.6050, 0.00, 0),
]


def _grid(n):
    """Voxel centres (i + 0.5) / n of [0, 1]^3 mapped to [-1, 1], as (z, y, x) arrays."""
    c = (np.arange(n) + 0.5) / n * 2.0 - 1.0
    return np.meshgrid(c, c, c, indexing="ij")


def shepp_logan(n=128, bits=12):
    """The phantom as unsigned integers with ``bits`` significant bits, indexed (z, y, x)."""
    z, y, x = _grid(n)
    v = np.zeros((n, n, n))
    for A, a, b, c, x0, y0, z0, phi in SHEPP_LOGAN_3D:
        p = np.deg2rad(phi)
        xr = (x - x0) * np.cos(p) + (y - y0) * np.sin(p)
        yr = -(x - x0) * np.sin(p) + (y - y0) * np.cos(p)
        v += A * (((xr / a) ** 2 + (yr / b) ** 2 + ((z - z0) / c) ** 2) <= 1.0)
    top = 2 ** bits - 1
    return np.clip(np.rint(v * top), 0, top).astype(np.uint16)


def marschner_lobb(n=41, f_m=6.0, a=0.25):
    """Marschner & Lobb (1994) test signal in [0, 1] on an n^3 grid, indexed (z, y, x)."""
    z, y, x = _grid(n)
    r = np.sqrt(x * x + y * y)
    rho_r = np.cos(2.0 * np.pi * f_m * np.cos(np.pi * r / 2.0))
    v = (1.0 - np.sin(np.pi * z / 2.0) + a * (1.0 + rho_r)) / (2.0 * (1.0 + a))
    return v.astype(np.float32)


def ramp_z(n=32, lo=0.0, hi=1.0):
    """s linear in z across the voxel centres: lo at the first slice, hi at the last."""
    s = np.linspace(lo, hi, n, dtype=np.float32)
    return np.broadcast_to(s[:, None, None], (n, n, n)).copy()


GENERATED = {
    "phantom.npy": lambda: shepp_logan(128, bits=12),
    "marschner_lobb.npy": lambda: marschner_lobb(64),
}


def ensure_generated(directory):
    """Write the scenes' generated volumes into ``directory`` (once); return their paths."""
    os.makedirs(directory, exist_ok=True)
    paths = {}
    for name, make in GENERATED.items():
        path = os.path.join(directory, name)
        if not os.path.isfile(path):
            tmp = path + ".tmp.npy"
            np.save(tmp, make())
            os.replace(tmp, path)
        paths[name] = path
    return paths
