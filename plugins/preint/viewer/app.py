"""The viewer's page (trame): state and controller over a ``Session``.

The page only shows state and sends input; the ``Refiner`` thread renders.  Input (a drag,
a wheel step, a TF edit, an option) changes the session and pokes the refiner, which
renders a preview at once; when no input has come for IDLE_S it renders the final frame,
which a newer input cancels (no queue: only the latest state is ever rendered).  Every
message from the page is checked; a bad one is answered in the page's message line and the
server keeps running.
"""
import asyncio
import base64
import math
import os
import threading
import time

from .. import paraview
from ..errors import PreintError
from . import auth
from .session import BLENDS, CLASSIFICATIONS, Cancelled, encode

#: The page's names of the defaults: given as None (the integrator's own default)
AS_DEFAULT = {"composite": None, "preint": None}
#: Input stops for this long: the final frame starts
IDLE_S = 0.3
#: A drag across the view's width turns the camera by this many degrees (VTK's trackball: ~200)
DEGREES_PER_WIDTH = 200.0
#: Save PNG's sizes: the view's times these
PNG_SCALES = (1, 2, 4)


class Refiner(threading.Thread):
    """Renders the latest state: a preview after each input, the final frame once input
    stops; ``publish(frame)`` is called with each."""

    def __init__(self, session, publish, on_error):
        super().__init__(name="preint-view-render", daemon=True)
        self.session, self.publish, self.on_error = session, publish, on_error
        self.input = threading.Event()
        self.stopped = False
        self.final_of = None           # the generation whose final frame is shown
        self.last_input = time.monotonic()

    def poke(self):
        self.last_input = time.monotonic()
        self.input.set()

    def stop(self):
        self.stopped = True
        self.input.set()

    def run(self):
        while not self.stopped:
            if self.input.wait(timeout=0.05):
                self.input.clear()
                if self.stopped:
                    return
                self._guard(lambda: self.publish(self.session.render_preview()))
                continue
            idle = time.monotonic() - self.last_input
            if idle >= IDLE_S and self.final_of != self.session.generation:
                generation = self.session.generation
                try:
                    frame = self.session.render_final(cancel=self.input.is_set)
                except Cancelled:
                    continue
                except Exception as e:            # noqa: BLE001  (shown in the page)
                    self.final_of = generation
                    self.on_error(e)
                    continue
                self.final_of = frame.generation
                self.publish(frame)

    def _guard(self, work):
        try:
            work()
        except Exception as e:                    # noqa: BLE001
            self.on_error(e)


def message_of(e):
    """One line for the page: our own sentence (dug out of Mitsuba's loader wrapper, which
    holds it after 'PreintError: '), else the exception's first line."""
    full = str(e)
    mark = full.rfind(PreintError.MARK)
    text = full[mark + len(PreintError.MARK):].strip() if mark >= 0 else full
    text = text.splitlines()[0] if text else type(e).__name__
    text = text[len("preint: "):] if text.startswith("preint: ") else text
    return text if len(text) <= 500 else text[:440] + f"...({len(text) - 440} more characters)"


class ViewerApp:
    """The trame server of one session: ``start()`` serves it (blocking), ``url`` says where."""

    def __init__(self, session, token, save_dir=".", host="127.0.0.1", port=0, name=None):
        from trame.app import get_server
        self.session, self.token, self.save_dir, self.host, self.port = session, token, save_dir, host, port
        self.server = get_server(name or f"preint-view-{id(self)}", client_type="vue3")
        self.state, self.ctrl = self.server.state, self.server.controller
        self.loop = None
        self.ready = threading.Event()
        self.saved = 0
        self.last_final = None
        self._argv = None
        self.refiner = Refiner(session, self._publish, self._error)
        self._init_state()
        self._build_ui()
        self.ctrl.on_server_bind.add(lambda wslink_server: auth.protect(wslink_server, lambda: token))
        self.ctrl.on_server_ready.add(self._on_ready)

    # -- state --------------------------------------------------------------------------
    def _init_state(self):
        s, o = self.session, self.session.opts
        st = self.state
        st.image = ""
        st.status = "starting"
        st.frame = 0                   # frames shown so far (the page's tests wait on it)
        st.message = ""
        st.presets = list(paraview.library())
        st.preset = o.preset or ("" if o.tf else "Cool to Warm")
        st.blend = o.blend or "composite"
        st.blends = list(BLENDS)
        st.classification = o.classification or "preint"
        st.classifications = list(CLASSIFICATIONS)
        st.shading = bool(o.lit)
        st.light_az, st.light_el = (o.light_angles or (0.0, 0.0))
        st.step = o.step
        st.crop = list(o.crop) if o.crop else [0, 0, 0, 1, 1, 1]
        st.histogram = s.histogram()
        st.scalar_range = list(s.raw_range())
        self._show_tf()
        st.point = 0
        st.png_scale = 1

    def _show_tf(self):
        c, op = self.session.tf.widget_nodes(self.session.raw_of_s)
        self._shown_nodes = (c, op)
        self.state.color_nodes, self.state.opacity_nodes = c, op

    # -- the page -----------------------------------------------------------------------
    def _build_ui(self):
        from trame.ui.html import DivLayout
        from trame.widgets import color_opacity_editor, html
        with DivLayout(self.server) as layout:
            layout.root.style = "display:flex;gap:12px;font-family:sans-serif;padding:8px"
            with html.Div(style="flex:0 0 auto"):
                html.Img(src=("image",), style="display:block;background:#333;cursor:grab;user-select:none",
                         raw_attrs=['aria-label="Volume view"', 'draggable="false"', 'role="img"',
                                    ':width="size[0]"', ':height="size[1]"',
                                    '@mousemove="$event.buttons && trigger(\'drag\', [$event.movementX, '
                                    '$event.movementY, $event.shiftKey, $event.target.clientWidth, '
                                    '$event.target.clientHeight])"',
                                    '@wheel.prevent="trigger(\'wheel\', [$event.deltaY])"'])
                html.Div("{{ status }}", raw_attrs=['aria-label="Render status"', 'role="status"',
                                                    ':data-frame="frame"'])
                html.Div("{{ message }}", style="color:#b00",
                         raw_attrs=['aria-label="Viewer message"', 'role="alert"'])
            with html.Div(style="flex:1 1 auto;min-width:320px;display:flex;flex-direction:column;gap:6px"):
                color_opacity_editor.ColorOpacityEditor(
                    colorNodes=("color_nodes",), opacityNodes=("opacity_nodes",),
                    histograms=("histogram",), scalar_range=("scalar_range",), show_histograms=True,
                    background_shape="histograms", style="height:160px;width:100%",
                    update_colorNodes="color_nodes = $event", update_opacityNodes="opacity_nodes = $event",
                    raw_attrs=['aria-label="Transfer function editor"'])
                with html.Div():
                    html.Label("Point ")
                    html.Input(type="number", v_model_number=("point",), min=0,
                               raw_attrs=['aria-label="Point index"', 'style="width:4em"'])
                    html.Input(type="number", step="any", raw_attrs=[
                        'aria-label="Point value"', 'style="width:7em"',
                        ':value="opacity_nodes[point] ? opacity_nodes[point][0] : \'\'"',
                        '@change="trigger(\'edit_point\', [point, Number($event.target.value), null, null])"'])
                    html.Input(type="number", step="any", min=0, max=1, raw_attrs=[
                        'aria-label="Point opacity"', 'style="width:5em"',
                        ':value="opacity_nodes[point] ? opacity_nodes[point][1] : \'\'"',
                        '@change="trigger(\'edit_point\', [point, null, Number($event.target.value), null])"'])
                    html.Input(type="color", raw_attrs=[
                        'aria-label="Point color"',
                        '@change="trigger(\'edit_point\', [point, null, null, $event.target.value])"'])
                    html.Button("Add point", click=(self.add_point,), raw_attrs=['aria-label="Add point"'])
                    html.Button("Delete point", click=(self.delete_point,), raw_attrs=['aria-label="Delete point"'])
                with html.Div():
                    html.Label("Preset ")
                    with html.Select(v_model=("preset",), raw_attrs=['aria-label="Preset"']):
                        html.Option("(edited)", value="", disabled=True)
                        html.Option("{{ p }}", v_for="p in presets", raw_attrs=[':value="p"'])
                with html.Div():
                    html.Label("Blend ")
                    with html.Select(v_model=("blend",), raw_attrs=['aria-label="Blend mode"']):
                        html.Option("{{ b }}", v_for="b in blends", raw_attrs=[':value="b"'])
                    html.Label(" Classification ")
                    with html.Select(v_model=("classification",), raw_attrs=['aria-label="Classification"']):
                        html.Option("{{ c }}", v_for="c in classifications", raw_attrs=[':value="c"'])
                with html.Div():
                    html.Input(type="checkbox", v_model=("shading",), raw_attrs=['aria-label="Shading"'])
                    html.Label(" Shading, light azimuth ")
                    html.Input(type="number", v_model_number=("light_az",), raw_attrs=[
                        'aria-label="Light azimuth"', 'style="width:5em"'])
                    html.Label(" elevation ")
                    html.Input(type="number", v_model_number=("light_el",), raw_attrs=[
                        'aria-label="Light elevation"', 'style="width:5em"'])
                with html.Div():
                    html.Label("Step (voxels) ")
                    html.Input(type="number", step="any", v_model_number=("step",), raw_attrs=[
                        'aria-label="Step size"', 'style="width:5em"'])
                with html.Div():
                    html.Label("Crop ")
                    for k, axis in enumerate(("x0", "y0", "z0", "x1", "y1", "z1")):
                        html.Input(type="number", step="0.05", min=0, max=1, raw_attrs=[
                            f'aria-label="Crop {axis}"', 'style="width:4em"', f':value="crop[{k}]"',
                            f'@change="trigger(\'set_crop\', [{k}, Number($event.target.value)])"'])
                with html.Div():
                    html.Button("Save PNG", click=(self.save_png,), raw_attrs=['aria-label="Save PNG"'])
                    html.Label(" at ")
                    with html.Select(v_model_number=("png_scale",), raw_attrs=['aria-label="PNG scale"']):
                        for k in PNG_SCALES:
                            html.Option(f"{k}x", value=k)
                    html.Button("Save scene", click=(self.save_scene,), raw_attrs=['aria-label="Save scene"'])
        self.state.size = list(self.session.size())
        self.ctrl.trigger("drag")(self.drag)
        self.ctrl.trigger("wheel")(self.wheel)
        self.ctrl.trigger("edit_point")(self.edit_point)
        self.ctrl.trigger("set_crop")(self.set_crop)
        self.state.change("color_nodes", "opacity_nodes")(self._on_tf)
        self.state.change("preset")(self._on_preset)
        self.state.change("blend", "classification", "step", "shading", "light_az", "light_el")(self._on_options)

    # -- input --------------------------------------------------------------------------
    def _checked(self, work):
        """Run an input handler: a bad message is shown in the page, nothing changes."""
        try:
            work()
        except (PreintError, ValueError, TypeError, IndexError, KeyError) as e:
            self.state.message = message_of(e)
            return
        self.state.message = ""
        self.refiner.poke()

    def drag(self, dx, dy, shift, width, height):
        def work():
            ddx, ddy, w, h = (_finite(v, "drag") for v in (dx, dy, width, height))
            w, h = max(w, 1.0), max(h, 1.0)
            o = self.session.opts
            if shift:   # pan: the drag's fraction of the view, in box radii, over the zoom
                pan = o.pan or (0.0, 0.0)
                k = 2.0 / (h * o.zoom)
                self.session.update(pan=(pan[0] - ddx * k, pan[1] + ddy * k))
            else:
                self.session.update(azimuth=(o.azimuth - DEGREES_PER_WIDTH * ddx / w) % 360.0,
                                    elevation=max(-89.0, min(89.0, o.elevation + DEGREES_PER_WIDTH * ddy / h)))
        self._checked(work)

    def wheel(self, delta):
        def work():
            d = max(-1000.0, min(1000.0, _finite(delta, "wheel")))
            zoom = self.session.opts.zoom * 1.1 ** (-d / 100.0)
            self.session.update(zoom=max(1e-3, min(1e3, zoom)))
        self._checked(work)

    def _on_tf(self, color_nodes, opacity_nodes, **_):
        if (color_nodes, opacity_nodes) == self._shown_nodes:   # the nodes this server sent
            return

        def work():
            self.session.set_tf(self.session.tf.with_widget_nodes(color_nodes, opacity_nodes, self.session.s_of_raw))
            self.state.preset = ""
        self._checked(work)

    def edit_point(self, i, value, opacity, color):
        def work():
            c, op = [list(n) for n in self.state.color_nodes], [list(n) for n in self.state.opacity_nodes]
            k = int(i)
            if not 0 <= k < len(op):
                raise PreintError(f"point: no opacity node {k} (have {len(op)})")
            if value is not None:
                op[k][0] = _finite(value, "point value")
            if opacity is not None:
                op[k][1] = _finite(opacity, "point opacity")
            if color is not None:
                rgb = _hex(color)
                x = op[k][0]
                j = min(range(len(c)), key=lambda j: abs(c[j][0] - x))
                if abs(c[j][0] - x) < 1e-9 * max(1.0, abs(x)):
                    c[j][1] = rgb
                else:
                    c.append([x, rgb])
                    c.sort(key=lambda n: n[0])
            op.sort(key=lambda n: n[0])
            self._set_nodes(c, op)
        self._checked(work)

    def add_point(self):
        def work():
            op = [list(n) for n in self.state.opacity_nodes]
            gaps = [op[j + 1][0] - op[j][0] for j in range(len(op) - 1)]
            j = max(range(len(gaps)), key=gaps.__getitem__)
            op.insert(j + 1, [0.5 * (op[j][0] + op[j + 1][0]), 0.5 * (op[j][1] + op[j + 1][1])])
            self._set_nodes([list(n) for n in self.state.color_nodes], op)
            self.state.point = j + 1
        self._checked(work)

    def delete_point(self):
        def work():
            op = [list(n) for n in self.state.opacity_nodes]
            k = int(self.state.point)
            if len(op) <= 2 or not 0 <= k < len(op):
                raise PreintError("point: the TF keeps at least 2 opacity nodes")
            op.pop(k)
            self._set_nodes([list(n) for n in self.state.color_nodes], op)
            self.state.point = min(k, len(op) - 1)
        self._checked(work)

    def _set_nodes(self, c, op):
        self.session.set_tf(self.session.tf.with_widget_nodes(c, op, self.session.s_of_raw))
        self.state.preset = ""
        self._show_tf()

    def _on_preset(self, preset, **_):
        if not preset:
            return
        self._checked(lambda: (self.session.update(preset=str(preset)), self._show_tf()))

    def _on_options(self, blend, classification, step, shading, light_az, light_el, **_):
        def work():
            light = f"{_finite(light_az, 'light azimuth'):g},{_finite(light_el, 'light elevation'):g}" \
                if shading else None
            self.session.update(blend=AS_DEFAULT.get(blend, blend), classification=AS_DEFAULT.get(classification,
                                                                                                classification),
                                step=_finite(step, "step"), shading="phong" if shading else "none", light=light)
        self._checked(work)

    def set_crop(self, k, value):
        def work():
            crop = [float(v) for v in self.state.crop]
            crop[int(k)] = _finite(value, "crop")
            self.session.update(crop=crop)
            self.state.crop = crop
        self._checked(work)

    def save_scene(self):
        def work():
            path = self._next_name(".xml")
            self.session.save_scene(path)
            self.state.message = ""
            self.state.status = f"saved {os.path.basename(path)}"
        try:
            work()
        except Exception as e:        # noqa: BLE001
            self.state.message = message_of(e)

    def save_png(self):
        try:
            scale = self.state.png_scale
            if scale not in PNG_SCALES:
                raise PreintError(f"PNG scale: one of {', '.join(map(str, PNG_SCALES))}, got {str(scale)[:20]}")
            path = self._next_name(".png")
            self.session.save_png(path, scale=int(scale))
            self.state.status = f"saved {os.path.basename(path)}"
        except Exception as e:        # noqa: BLE001
            self.state.message = message_of(e)

    def _next_name(self, ext):
        while True:
            self.saved += 1
            path = os.path.join(self.save_dir, f"preint-view-{self.saved:03d}{ext}")
            if not os.path.exists(path):
                return path

    # -- output -------------------------------------------------------------------------
    def _publish(self, frame):
        data = base64.b64encode(encode(frame.image, "png" if frame.kind == "final" else "jpeg")).decode()
        mime = "png" if frame.kind == "final" else "jpeg"
        if frame.kind == "final":
            self.last_final = frame

        def show():
            with self.state:
                self.state.image = f"data:image/{mime};base64,{data}"
                self.state.status = frame.status
                self.state.frame += 1
        self._in_loop(show)

    def _error(self, e):
        def show():
            with self.state:
                self.state.message = message_of(e)
        self._in_loop(show)

    def _in_loop(self, fn):
        if self.loop is not None:
            self.loop.call_soon_threadsafe(fn)

    # -- serving ------------------------------------------------------------------------
    @property
    def url(self):
        return f"http://{self.host}:{self.server.port}/?token={self.token}"

    def _on_ready(self, **_):
        import sys
        if self._argv is not None:                  # trame has read its flags
            sys.argv, self._argv = self._argv, None
        self.loop = asyncio.get_event_loop()
        self.ready.set()
        self.refiner.start()
        self.refiner.poke()

    def start(self, on_ready=None, open_browser=False):
        """Serve until stopped (blocking; call from the thread that should run the loop)."""
        import sys
        if on_ready is not None:
            self.ctrl.on_server_ready.add(lambda **_: on_ready(self))
        self._argv = sys.argv
        sys.argv = [sys.argv[0] if sys.argv else "preint", "--authKey", self.token]  # trame reads its flags here
        try:
            self.server.start(port=self.port, host=self.host, thread=True, open_browser=open_browser,
                              show_connection_info=False, disable_logging=True, timeout=0)
        finally:
            if self._argv is not None:
                sys.argv, self._argv = self._argv, None
            self.refiner.stop()


def _finite(v, what):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise PreintError(f"{what}: expected a finite number, got {str(v)[:40]}")
    return float(v)


def _hex(color):
    if not (isinstance(color, str) and len(color) == 7 and color[0] == "#"):
        raise PreintError(f"point color: expected #rrggbb, got {str(color)[:20]}")
    try:
        return [int(color[k:k + 2], 16) / 255.0 for k in (1, 3, 5)]
    except ValueError:
        raise PreintError(f"point color: expected #rrggbb, got {color[:20]}")
