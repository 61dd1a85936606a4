"""What a loaded volume holds, as a user of CT or MRI files needs to know it before looking
at a render: the voxel type, the raw range, with an absolute (3D Slicer) preset the data
values it reads (``rescale`` applied), and how many voxels its TF makes visible, with a
warning where that is nearly all of them (an opaque block: CT stored as HU + 1024 read
without ``rescale 1 -1024``) or nearly none (data already in HU, shifted by a rescale)."""
import os
from dataclasses import dataclass
from typing import Optional

import numpy as np

#: Voxels read for the visible fraction: at most about this many (a strided sample)
SAMPLE = 1 << 24
#: A voxel is visible where its extinction is above this share of the TF's largest
VISIBLE = 1e-5
#: Warn where the TF makes at least this share of the voxels visible, or at most the other
ALMOST_ALL, ALMOST_NONE = 0.98, 0.001


@dataclass(frozen=True)
class VolumeInfo:
    name: str
    dtype: str
    shape: tuple                  # (x, y, z) voxels
    raw_range: tuple
    preset: Optional[str]         # an absolute (Slicer) preset's name, else None
    rescale: tuple                # (slope, intercept): data value = slope raw + intercept
    visible: float                # the share of voxels visible (extinction > VISIBLE of the largest)

    @property
    def data_range(self):
        a, b = self.rescale
        return a * self.raw_range[0] + b, a * self.raw_range[1] + b

    def line(self, option=lambda name: name):
        """One line: what the volume is and what its TF sees."""
        x, y, z = self.shape
        text = f"{self.name}: {self.dtype} {x}x{y}x{z}, raw values {self.raw_range[0]:g}..{self.raw_range[1]:g}"
        if self.preset is not None:
            lo, hi = self.data_range
            text += (f"; {self.preset} reads data values {lo:g}..{hi:g} ({option('rescale')} {self.rescale[0]:g} "
                     f"{self.rescale[1]:g})")
        return text + f"; {100 * self.visible:.3g} % of the voxels visible"

    def warning(self, option=lambda name: name):
        """A line when the TF and the data barely meet (None when they do); ``option(name)``
        writes an option's name (the command line's: ``--rescale``)."""
        if self.preset is None:
            return None
        lo, hi = self.data_range
        if self.visible >= ALMOST_ALL:
            return (f"{self.preset} makes {100 * self.visible:.3g} % of the voxels visible (data values {lo:g}..{hi:g}): "
                    f"the volume renders as an opaque block. Its values are absolute (HU for CT); CT stored as "
                    f"HU + 1024 needs {option('rescale')} 1 -1024")
        if self.visible <= ALMOST_NONE:
            return (f"{self.preset} makes only {100 * self.visible:.2g} % of the voxels visible (data values "
                    f"{lo:g}..{hi:g}): are the data in its units (HU for CT)? Data already in HU need no {option('rescale')}")
        return None


def describe(vol):
    """The VolumeInfo of a loaded tfmedium."""
    from . import paraview
    field = vol.field
    sample, k = field.sampled_texels(SAMPLE)
    if field.layout == "float32":
        counts, edges = np.histogram(sample, bins=4096, range=(0.0, 1.0))
        s = 0.5 * (edges[1:] + edges[:-1])
    else:
        counts = np.bincount(sample.ravel().astype(np.int64))
        s = np.arange(len(counts)) * k
    kappa, _ = vol.tf(s)
    # (a preset's extinction has a floor, 1e-7 of its largest, where its opacity is 0)
    visible = float(counts[kappa > VISIBLE * vol.tf.max_extinction].sum() / max(counts.sum(), 1))
    raw = vol.tf_placement["raw_of_s"](np.array(field.s_range()))
    preset = vol.preset if vol.preset in paraview.library() and paraview.library()[vol.preset].get("Absolute") \
        else None
    return VolumeInfo(os.path.basename(vol.filename), vol.raw_dtype, tuple(field.shape[::-1]),
                      (float(raw[0]), float(raw[1])), preset, tuple(vol.rescale), visible)
