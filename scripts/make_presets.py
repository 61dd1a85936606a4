"""Write the preset library shipped with the package (plugins/preint/presets/) from the
published preset files in ../shared/data/presets/.

    python scripts/make_presets.py [--shared DIR] [--out DIR]

* ``paraview.json``: every colour map of ParaView's ``ColorMaps.json`` (Kitware/ParaView,
  ``Remoting/Views/ColorMaps.json``, BSD-3-Clause; a map that names its own licence or
  creator keeps them).  The file ends with a trailing comma before its closing bracket,
  which Python's json refuses: it is removed before parsing.  A map given only as
  ``IndexedColors`` (a categorical palette) becomes n equal bands over its range, as
  ParaView spreads such a palette in interval mode.  A second map of a name already seen
  is dropped (the first wins, as ParaView's preset lookup does).
* ``slicer.json``: every volume-rendering preset of 3D Slicer's ``presets.xml``
  (Slicer/Slicer, ``Modules/Loadable/VolumeRendering/Resources/presets.xml``, 3D Slicer
  licence): scalar opacity, colour transfer (RGB) and gradient opacity as piecewise-linear
  nodes at absolute scalar values (Hounsfield units for CT: ``Absolute``, never rescaled
  to the data's range), and the shading coefficients.

Both licences are copied beside the data.  The files are regenerated, never edited by
hand; the tests check that they come out of this script byte for byte.
"""
import argparse
import json
import os
import re
import shutil
import sys
import xml.etree.ElementTree as ET

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data", "presets")
OUT = os.path.join(ROOT, "plugins", "preint", "presets")
PARAVIEW_SOURCE = "ParaView ColorMaps.json (Kitware/ParaView 72df957f2c)"
PARAVIEW_LICENSE = "BSD-3-Clause (LICENSE.paraview.txt)"
SLICER_SOURCE = "3D Slicer presets.xml (Slicer/Slicer 583e9b37d5)"
SLICER_LICENSE = "3D Slicer licence, BSD style (LICENSE.slicer.txt)"


def paraview_maps(path):
    with open(path, encoding="utf-8") as f:
        text = f.read()
    text = re.sub(r",\s*\]\s*$", "]", text)          # the snapshot's trailing comma
    out, seen = [], set()
    for m in json.loads(text):
        name = m["Name"]
        if name in seen:
            continue
        seen.add(name)
        p = {"Name": name, "Kind": "colour map"}
        if "RGBPoints" in m:
            p["ColorSpace"] = m.get("ColorSpace", "RGB")
            p["RGBPoints"] = m["RGBPoints"]
        else:                                        # a palette: n equal bands
            c = m["IndexedColors"]
            n = len(c) // 3
            pts = []
            for i in range(n):
                for x in (i / n, (i + 1) / n):
                    pts += [round(x, 9), *c[3 * i:3 * i + 3]]
            p["ColorSpace"] = "RGB"
            p["RGBPoints"] = pts
            p["Bands"] = n
        if "Points" in m:
            p["Points"] = m["Points"]
        if m.get("UseLogScale"):
            p["UseLogScale"] = True
        p["Source"] = PARAVIEW_SOURCE + (f", by {m['Creator']}" if m.get("Creator") else "")
        p["License"] = m.get("License", PARAVIEW_LICENSE)
        out.append(p)
    return out


def _counted(text, per, what, name):
    """'n v1 v2 ...' -> the n values, checked to come in groups of ``per``."""
    v = [float(t) for t in text.split()]
    n = int(v[0])
    if n != len(v) - 1 or n % per:
        raise ValueError(f"{name}: {what} announces {n} values, has {len(v) - 1}")
    return [round(x, 9) for x in v[1:]]


def slicer_presets(path):
    out = []
    for node in ET.parse(path).getroot().iter("VolumeProperty"):
        a = node.attrib
        name = a["name"]
        op = _counted(a["scalarOpacity"], 2, "scalarOpacity", name)
        rgb = _counted(a["colorTransfer"], 4, "colorTransfer", name)
        grad = _counted(a["gradientOpacity"], 2, "gradientOpacity", name)
        points = []
        for x, o in zip(op[0::2], op[1::2]):
            points += [x, o, 0.5, 0.0]               # Slicer's nodes: linear (midpoint 1/2, sharpness 0)
        out.append({
            "Name": name, "Kind": "volume preset", "Absolute": True, "ColorSpace": "RGB", "RGBPoints": rgb,
            "Points": points, "GradientOpacity": grad,
            "Shading": {"ambient": float(a["ambient"]), "diffuse": float(a["diffuse"]),
                        "specular": float(a["specular"]), "specular_power": float(a["specularPower"])},
            "Source": SLICER_SOURCE, "License": SLICER_LICENSE})
    return out


def write(path, presets):
    with open(path, "w", encoding="ascii") as f:
        json.dump(presets, f, indent=0, ensure_ascii=True)
        f.write("\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", default=SHARED, help="folder of the published preset files")
    ap.add_argument("--out", default=OUT)
    args = ap.parse_args(argv)
    sources = {k: os.path.join(args.shared, k) for k in
               ("paraview_ColorMaps.json", "slicer_presets.xml", "LICENSE.paraview.txt", "LICENSE.slicer.txt")}
    missing = [p for p in sources.values() if not os.path.isfile(p)]
    if missing:
        print(f"make_presets: missing {missing[0]} (the published preset files, ../shared/data/presets); "
              f"nothing written", file=sys.stderr)
        return 2
    maps = paraview_maps(sources["paraview_ColorMaps.json"])
    vols = slicer_presets(sources["slicer_presets.xml"])
    os.makedirs(args.out, exist_ok=True)
    write(os.path.join(args.out, "paraview.json"), maps)
    write(os.path.join(args.out, "slicer.json"), vols)
    for k in ("LICENSE.paraview.txt", "LICENSE.slicer.txt"):
        shutil.copyfile(sources[k], os.path.join(args.out, k))
    old = os.path.join(args.out, "colormaps.json")       # the earlier hand-picked maps: in ParaView's now
    if os.path.exists(old):
        os.remove(old)
    print(f"make_presets: {len(maps)} colour maps, {len(vols)} volume presets in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
