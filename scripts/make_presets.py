"""Write the colour-map presets shipped with the package (plugins/preint/presets/colormaps.json).

    python scripts/make_presets.py

Each map comes from its definition, not from another program's preset file:
Grayscale and X Ray (linear ramps), Jet (MATLAB's formula: channel c at x is
clip(1.5 - |4x - k_c|, 0, 1), k = 3, 2, 1, piecewise linear with nodes at 0, 1/8, 3/8,
5/8, 7/8, 1), Cool to Warm (the endpoints of Moreland 2009, table 1, interpolated in his
Diverging space), and Viridis, Plasma, Inferno, Magma (the 256 colours matplotlib ships,
CC0; matplotlib is the figures extra).  The file is regenerated, never edited by hand.
"""
import json
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "plugins", "preint", "presets", "colormaps.json")


def rgb_points(x, rgb):
    return [round(float(v), 6) for xi, c in zip(x, rgb) for v in (xi, *c)]


def jet():
    x = np.array([0, 1 / 8, 3 / 8, 5 / 8, 7 / 8, 1])
    rgb = np.clip(1.5 - np.abs(4 * x[:, None] - np.array([3, 2, 1])[None, :]), 0, 1)
    return rgb_points(x, rgb)


def main():
    presets = [
        {"Name": "Cool to Warm", "ColorSpace": "Diverging", "Source": "Moreland 2009, table 1 endpoints",
         "RGBPoints": [0, 0.230, 0.299, 0.754, 1, 0.706, 0.016, 0.150]},
        {"Name": "Grayscale", "ColorSpace": "RGB", "Source": "linear ramp", "RGBPoints": [0, 0, 0, 0, 1, 1, 1, 1]},
        {"Name": "X Ray", "ColorSpace": "RGB", "Source": "inverted linear ramp", "RGBPoints": [0, 1, 1, 1, 1, 0, 0, 0]},
        {"Name": "Jet", "ColorSpace": "RGB", "Source": "MATLAB's jet formula", "RGBPoints": jet()},
    ]
    try:
        import matplotlib
    except ImportError:
        print("make_presets: needs matplotlib (pip install -e '.[figures]')", file=sys.stderr)
        return 2
    for name in ("viridis", "plasma", "inferno", "magma"):
        cmap = matplotlib.colormaps[name]
        x = np.linspace(0, 1, cmap.N)
        presets.append({"Name": name.capitalize(), "ColorSpace": "Lab",
                        "Source": f"matplotlib {matplotlib.__version__} '{name}' (CC0), {cmap.N} colours",
                        "RGBPoints": rgb_points(x, cmap(x)[:, :3])})
    os.makedirs(os.path.dirname(OUT), exist_ok=True)
    with open(OUT, "w") as f:
        json.dump(presets, f, indent=0)
    print(f"make_presets: {len(presets)} presets in {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
