"""``preint view SCENE.xml``: a Mitsuba scene file as the viewer edits it.

The file is kept as its XML tree; what the page changes is written into a copy of it:

- the first sensor's ``to_world`` (as a matrix: the file's camera turned about the
  tfmedium's box centre, ParaView's azimuth then elevation, panned in box radii) and, for a
  perspective sensor, its field of view over the zoom;
- the tfmedium's TF (a picked preset by name, an edited TF as the project's JSON file) and
  its crop;
- a ``preint`` integrator's classification, blend and step, where the page changed them.

A ``<path>`` to the file's folder goes first, so the copy finds the file's volumes, TFs and
includes wherever it is saved: ``preint render`` of a saved scene is the final frame.
The rest of the file (lights, shading, other shapes, its integrator's other properties)
is the file's own; options that would change them are refused in the page.
"""
import copy
import math
import os
import re
import types
import xml.etree.ElementTree as ET

import mitsuba as mi
import numpy as np

from .. import volume_scene
from ..errors import PreintError
from ..scene import find_tfmedium
from .session import Session, check_choices, composites, preview_sensor

#: The sensors the viewer can turn (plugin types), and the integrator's whose options it sets
PERSPECTIVE, ORTHOGRAPHIC = "perspective", "orthographic"
SENSORS = (PERSPECTIVE, ORTHOGRAPHIC)
PREINT = "preint"
#: The tfmedium's properties that say what its TF is, and how a preset is placed on the data
TF_PROPS = ("transfer_function", "tf_preset", "tf_points", "tf_color", "tf_extinction", "tf_albedo")
PLACEMENT = ("tf_range", "rescale", "opacity_unit_distance")
#: A preint integrator's properties the page sets: option -> (property, XML tag, the integrator's default)
#: (an option set back to None leaves the property out: the integrator's default)
INTEGRATOR = {"classification": ("classification", "string", "preint"), "blend": ("blend", "string", "composite"),
              "step": ("step_size", "float", 1.0)}


def _children(el, name):
    return [c for c in el if c.get("name") == name]


def _value(el, name):
    found = _children(el, name)
    return found[-1].get("value") if found else None


def _set(el, tag, name, value):
    """``el``'s property ``name`` replaced by ``<tag name=... value=...>``."""
    for c in _children(el, name):
        el.remove(c)
    el.append(ET.Element(tag, {"name": name, "value": value}))


def _number(text):
    return repr(float(text))


class SceneFile:
    """The XML of a scene file, and copies of it with the viewer's changes."""

    def __init__(self, path):
        self.path = os.path.abspath(path)
        self.folder = os.path.dirname(self.path)
        try:
            self.root = ET.parse(self.path).getroot()
        except ET.ParseError as e:
            raise PreintError(f"scene: {self.path} is not XML ({e})") from None
        if self.root.tag != "scene":
            raise PreintError(f"scene: {self.path}: the root element is <{self.root.tag}>, not <scene>")
        sensors = self.root.findall("sensor")
        if not sensors:
            raise PreintError(f"scene: {self.path} has no <sensor> of its own to view from")
        if sensors[0].get("type") not in SENSORS:
            raise PreintError(f"sensor: preint view turns a {' or '.join(SENSORS)} sensor, got "
                              f"'{str(sensors[0].get('type'))[:30]}' ({self.path})")
        self.sensor_type = sensors[0].get("type")
        media = [m for m in self.root.iter("medium") if m.get("type") == "tfmedium"]
        if len(media) != 1:
            raise PreintError(f"scene: preint view edits the tfmedium written in {self.path} (found {len(media)}; "
                              f"one inside an <include> is not edited)")
        self.medium_index = list(self.root.iter()).index(media[0])
        #: the file's <default name=... value=...>: what its $name references are
        self.defaults = {d.get("name"): d.get("value") for d in self.root.findall("default") if d.get("name")}
        integrators = self.root.findall("integrator")
        self.integrator_type = integrators[0].get("type") if integrators else None
        self.medium = media[0]

    def resolved(self, value):
        """``value`` with its $name references replaced by the file's defaults."""
        return None if value is None else re.sub(r"\$(\w+)", lambda m: self.defaults.get(m.group(1), m.group(0)), value)

    def medium_value(self, name):
        return self.resolved(_value(self.medium, name))

    def integrator_props(self):
        """The preint integrator's simple properties as a dict (for the preview's integrator)."""
        el = self.root.find("integrator")
        out = {}
        if el is None or el.get("type") != PREINT:
            return out
        for c in el:
            name, value = c.get("name"), self.resolved(c.get("value"))
            if name is None or value is None or "$" in value:
                continue
            try:
                out[name] = {"float": float, "integer": int, "string": str,
                             "boolean": lambda v: v.lower() == "true"}[c.tag](value)
            except (KeyError, ValueError):
                continue
        return out

    def text(self, to_world=None, y_fov=None, tf=None, crop=None, integrator=None, size=None):
        """The file's XML with these changes (None: the file's own): the sensor's ``to_world``
        (4x4) and perspective vertical ``y_fov`` (degrees); ``tf`` ("preset", name) or ("json", path);
        ``crop`` (6 numbers); ``integrator`` {property: (tag, value)}; ``size`` (w, h)."""
        root = copy.deepcopy(self.root)
        medium = list(root.iter())[self.medium_index]            # (found before the copy changes)
        root.insert(0, ET.Element("path", {"value": self.folder}))
        sensor = root.find("sensor")
        if to_world is not None:
            for c in [c for c in sensor if c.tag == "transform" and c.get("name") == "to_world"]:
                sensor.remove(c)
            t = ET.SubElement(sensor, "transform", {"name": "to_world"})
            ET.SubElement(t, "matrix", {"value": " ".join(repr(float(v)) for v in np.ravel(to_world))})
        if y_fov is not None:
            for name in ("fov", "fov_axis", "focal_length"):
                for c in _children(sensor, name):
                    sensor.remove(c)
            _set(sensor, "float", "fov", repr(float(y_fov)))
            _set(sensor, "string", "fov_axis", "y")
        if size is not None:
            film = sensor.find("film")
            for name, v in zip(("width", "height"), size):
                _set(film, "integer", name, str(int(v)))
        if tf is not None:
            kind, value = tf
            for name in TF_PROPS + (PLACEMENT if kind == "json" else ()):
                for c in _children(medium, name):
                    medium.remove(c)
            _set(medium, "string", "tf_preset" if kind == "preset" else "transfer_function", value)
        if crop is not None:
            _set(medium, "string", "crop", " ".join(repr(float(v)) for v in crop))
        if integrator:
            el = root.find("integrator")
            for name, (tag, value) in integrator.items():
                if value is None:
                    for c in _children(el, name):
                        el.remove(c)
                else:
                    _set(el, tag, name, value)
        ET.indent(root)
        return ET.tostring(root, encoding="unicode") + "\n"


def options(path):
    """The viewer's options for a scene file: the camera as the file's (azimuth, elevation,
    zoom, pan relative to it), the integrator's own classification, blend and step."""
    f = SceneFile(path)
    props = f.integrator_props()
    tf = f.medium_value("transfer_function")
    if tf is not None and not os.path.isabs(tf):
        tf = os.path.join(f.folder, tf)
    return types.SimpleNamespace(
        scene=f.path, spp=None, define=None, save_scene=None, azimuth=0.0, elevation=0.0, zoom=1.0, pan=None,
        ortho=f.sensor_type == ORTHOGRAPHIC, step=float(props.get("step_size", INTEGRATOR["step"][2])),
        classification=props.get("classification"), blend=props.get("blend"),
        shading=props.get("shading", "none"), lit=props.get("shading", "none") != "none", light=None,
        light_angles=None, crop=None, clip=None, preset=f.medium_value("tf_preset"), tf=tf, range=None, rescale=None,
        opacity_unit_distance=None, size_wh=None), f


class FileSession(Session):
    """The viewer's session of a scene file (``Session``'s frames, this file's XML)."""

    RELOAD = ("crop", "preset")

    def __init__(self, path):
        opts, self.file = options(path)
        self.initial = copy.copy(opts)
        super().__init__(opts)        # loads the preview scene: the file's own sensor, film and medium
        sensor = self.scene.sensors()[0]
        self.opts.size_wh = tuple(int(v) for v in sensor.film().size())
        params = mi.traverse(sensor)
        self.to_world0 = np.array(params["to_world"].matrix, np.float64).reshape(4, 4)
        self.y_fov0 = None
        if "x_fov" in params.keys():           # the vertical view angle (ParaView's, which zoom divides)
            x_fov = math.radians(float(params["x_fov"][0]))
            w, h = self.opts.size_wh
            self.y_fov0 = math.degrees(2 * math.atan(math.tan(x_fov / 2) * h / w))
        box = find_tfmedium(self.scene, "scene").bbox
        self.centre = np.array(box.center(), np.float64)
        self.radius = 0.5 * float(np.linalg.norm(np.array(box.max, np.float64) - np.array(box.min, np.float64)))

    # -- the scene -----------------------------------------------------------------------
    def _check(self, o):
        try:
            volume_scene.check_camera(o)
        except volume_scene.FlagError as e:
            raise PreintError(str(e)) from None
        if o.crop is not None and not (len(o.crop) == 6 and all(math.isfinite(v) for v in o.crop)):
            raise PreintError("crop: needs 6 finite numbers")
        # (the page sends its light angles with shading on: 0,0 until they are edited)
        if (o.shading or "none") != (self.initial.shading or "none") or o.light not in (None, "0,0"):
            raise PreintError("shading: a scene file's shading and lights are its own (edit the file, or view a volume)")
        changed = [k for k in INTEGRATOR if getattr(o, k) != getattr(self.initial, k)]
        if changed and self.file.integrator_type != PREINT:
            raise PreintError(f"{changed[0]}: the scene's integrator is '{self.file.integrator_type}'; the page sets "
                              f"a preint integrator's options only")
        check_choices(o)

    def _camera(self):
        """(to_world 4x4, perspective vertical fov or None): the file's camera turned, zoomed and panned."""
        o = self.opts
        M = self.to_world0.copy()
        up = M[:3, 1] / np.linalg.norm(M[:3, 1])
        view = M[:3, 2] / np.linalg.norm(M[:3, 2])
        R = volume_scene.rotation(up, o.azimuth)              # about the view up, through the centre
        view, up2 = R @ view, R @ up
        right = np.cross(view, up2)
        R = volume_scene.rotation(-right, o.elevation) @ R    # vtkCamera::Elevation: about -(camera x)
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = self.centre - R @ self.centre
        if o.pan is not None and any(o.pan):
            up3, view3 = R @ up, R @ (M[:3, 2] / np.linalg.norm(M[:3, 2]))
            right3 = np.cross(view3, up3)
            T[:3, 3] += self.radius * (o.pan[0] * right3 / np.linalg.norm(right3) + o.pan[1] * up3)
        M = T @ M
        y_fov = None
        if self.sensor_type == ORTHOGRAPHIC:
            M = M @ np.diag([1.0 / o.zoom, 1.0 / o.zoom, 1.0, 1.0])
        elif o.zoom != 1.0:
            y_fov = self.y_fov0 / o.zoom                     # vtkCamera::Zoom divides the view angle
        return M, y_fov

    @property
    def sensor_type(self):
        return self.file.sensor_type

    def _changes(self, tf=None, size=None):
        o, o0 = self.opts, self.initial
        moved = any(getattr(o, k) != getattr(o0, k) for k in ("azimuth", "elevation", "zoom", "pan"))
        M, y_fov = self._camera() if moved else (None, None)
        integrator = {}
        for k, (prop, tag, default) in INTEGRATOR.items():
            if getattr(o, k) != getattr(o0, k):      # None: the integrator's default (the property left out)
                v = getattr(o, k)
                integrator[prop] = (tag, None if v is None else repr(float(v)) if tag == "float" else str(v))
        if tf is None and o.preset != o0.preset and o.preset:
            tf = ("preset", o.preset)
        return dict(to_world=M, y_fov=y_fov, tf=tf, crop=o.crop, integrator=integrator, size=size)

    def xml(self, for_saving=None, size_wh=None):
        tf = None
        if self.edited:
            path = for_saving or os.path.join(self.tmp, "tf-" + self.tf_key() + ".json")
            if not os.path.exists(path) or for_saving:
                self.renderer_tf().save(path)
            tf = ("json", os.path.abspath(path))
        return self.file.text(**self._changes(tf, size_wh))

    def _preview_xml(self):
        c = self._changes()
        return self.file.text(tf=c["tf"], crop=c["crop"])

    def _sensor(self, w, h):
        M, y_fov = self._camera()
        d = {"type": self.sensor_type, "to_world": mi.ScalarTransform4f(mi.ScalarMatrix4f(M.astype(np.float32)))}
        if self.sensor_type == PERSPECTIVE:
            d.update(fov=y_fov or self.y_fov0, fov_axis="y")
        return preview_sensor(d, w, h), d["to_world"]

    def _integrator_dict(self, preview):
        d = dict(self.file.integrator_props(), type=PREINT)
        for k, (prop, _, _) in INTEGRATOR.items():
            v = getattr(self.opts, k)
            if v is not None:
                d[prop] = float(v) if prop == "step_size" else v
            elif getattr(self.initial, k) is not None:      # set back to the default: left out
                d.pop(prop, None)
        if preview:                 # (a blend other than composite takes no segment kind: its own pieces)
            d.update(tf_eval="table")
            if composites(d.get("blend")):
                d["segments"] = "even"
            else:
                d.pop("segments", None)
        return d

    def _initial_preset(self):
        return super()._initial_preset() if self.opts.tf or self.opts.preset else None
