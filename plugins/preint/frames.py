"""What changes between the frames of an animation, and a frame rendered from a scene's
source: the camera's ``to_world`` or the TF's control points, through ``mi.traverse``.

A scene travels as its *source*, ``(kind, value, defines)``: ``("file", path, {name:
value})`` or ``("xml", text, {})``, so that another process (a Dask worker) loads the
same scene.  A change is a dict: ``{"to_world": 4x4 list}`` or ``{"tf": (points, color,
extinction, albedo)}``.
"""
import os
import threading
import xml.etree.ElementTree as ET

import mitsuba as mi
import numpy as np

from .errors import PreintError

#: Brick loads of files swap Mitsuba's file resolver (process-wide in 3.9) one at a time
_RESOLVER = threading.Lock()


def load_source(source, brick=None):
    """The scene of ``source`` (kind, value, defines); with ``brick`` (bricks.BrickSpec) its
    tfmedium holds that brick's voxels only: the brick is written into the scene's XML as the
    medium's ``brick`` property (``with_brick``), so that it reaches that medium and no other
    load's."""
    kind, value, defines = source
    if brick is None:
        return mi.load_file(value, **defines) if kind == "file" else mi.load_string(value)
    if kind != "file":
        return mi.load_string(with_brick(value, brick, "the scene"))
    try:
        with open(value, encoding="utf-8") as f:
            text = with_brick(f.read(), brick, value)
    except OSError as e:
        raise PreintError(f"bricks: cannot read the scene {value}: {e.strerror or e}") from None
    # as mi.load_file does: the scene's folder resolves its relative paths during the load
    with _RESOLVER:
        saved = mi.file_resolver()
        fr = mi.FileResolver(saved)
        fr.append(os.path.dirname(os.path.abspath(value)))
        mi.set_file_resolver(fr)
        try:
            return mi.load_string(text, **defines)
        finally:
            mi.set_file_resolver(saved)


def with_brick(xml, brick, where):
    """The scene XML ``xml`` with ``brick`` (bricks.BrickSpec) as the ``brick`` property of
    each of its tfmedium elements (one in an included file is not reached: refused)."""
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as e:
        raise PreintError(f"bricks: {where} is not XML Mitsuba can read ({e})") from None
    media = [el for el in root.iter("medium") if el.get("type") == "tfmedium"]
    if not media:
        raise PreintError(f"bricks: {where} holds no <medium type=\"tfmedium\"> element to give the brick "
                          f"(one in an included file is not reached)")
    for el in media:
        for old in [c for c in el if c.get("name") == "brick"]:
            el.remove(old)
        ET.SubElement(el, "string", name="brick", value=brick.to_property())
    return ET.tostring(root, encoding="unicode")


def as_transform(matrix):
    """A 4x4 list as the sensor's transform; its inverse is computed from it, so a frame is
    the same bits in every process."""
    return mi.ScalarTransform4f(mi.ScalarMatrix4f(np.array(matrix, dtype=np.float32)))


#: An emitter with this id is placed relative to the camera (``preint render VOLUME``'s
#: headlight or ``--light``): it turns with the sensor from frame to frame
HEADLIGHT = "headlight"


def _rotation(M):
    """The rotation of a 4x4 transform (its 3x3 block's columns normalised: a sensor's
    to_world may scale its axes)."""
    R = np.array(M, dtype=np.float64).reshape(4, 4)[:3, :3]
    return R / np.linalg.norm(R, axis=0, keepdims=True)


class FrameParams:
    """What changes between frames, through mi.traverse: the first sensor's to_world (and the
    headlight's, turned with it), or the tfmedium's tf_points / tf_color / tf_extinction /
    tf_albedo."""

    def __init__(self, scene):
        self.sensor = mi.traverse(scene.sensors()[0])
        self.scene = mi.traverse(scene)
        self.tf_prefix = next((k[:-len("tf_points")] for k in self.scene.keys() if k.endswith("tf_points")), None)
        key = HEADLIGHT + ".to_world"
        self.light = None
        if key in self.scene.keys() and "to_world" in self.sensor.keys():
            self.light = (key, np.array(self.scene[key].matrix, np.float64).reshape(4, 4),
                          _rotation(self.sensor["to_world"].matrix))

    def apply(self, change):
        if "to_world" in change:
            self.sensor["to_world"] = as_transform(change["to_world"])
            self.sensor.update()
            if self.light is not None:        # the camera's turn since the first frame, applied to the light
                key, L0, R0 = self.light
                T = np.eye(4)
                T[:3, :3] = _rotation(change["to_world"]) @ R0.T
                self.scene[key] = as_transform((T @ L0).tolist())
                self.scene.update()
        tf = change.get("tf")
        if tf is not None:
            for name, v in zip(("tf_points", "tf_color", "tf_extinction", "tf_albedo"), tf):
                self.scene[self.tf_prefix + name] = mi.TensorXf(np.asarray(v, dtype=np.float32))
            self.scene.update()


class _Loaded:
    """A process's scenes by source, with their FrameParams: a worker loads a scene once
    for all the frames it renders (the most recent few kept)."""
    KEEP = 4

    def __init__(self):
        self.scenes = {}

    def get(self, source):
        key = (source[0], source[1], tuple(sorted(source[2].items())), mi.variant())
        if key not in self.scenes:
            while len(self.scenes) >= self.KEEP:
                self.scenes.pop(next(iter(self.scenes)))
            scene = load_source(source)
            self.scenes[key] = (scene, FrameParams(scene))
        return self.scenes[key]


LOADED = _Loaded()


def render_frame(source, spp, k, change):
    """Frame ``k`` of the scene of ``source`` with ``change`` applied, as ``mi.render`` with
    seed k gives it (numpy, float32): what a Dask worker runs for ``preint animate``."""
    scene, params = LOADED.get(source)
    params.apply(change)
    return np.array(mi.render(scene, spp=spp or 0, seed=k), dtype=np.float32)
