"""The interactive viewer, ``preint view`` and ``preint.view``: a trame page (``app.py``) over a
render session (``session.py``) with a TF editor (``editor.py``), behind a token (``auth.py``).

The renderer knows nothing of it: the viewer sits on ``volume_scene`` (the scene of a volume,
ParaView's way) and renders through ``mi.render`` like any user.
"""
import secrets
import threading


class Viewer:
    """A viewer served from a background thread (Python, Jupyter): ``_repr_html_`` shows the
    page inline; ``scene()``, ``image()`` and ``tf`` give its current state to Python."""

    def __init__(self, volume, host="127.0.0.1", port=0, save_dir=".", **options):
        """``volume``: a volume file (with ``volume_scene``'s options) or a scene file."""
        from .. import volume_scene
        from .app import ViewerApp
        from ..errors import PreintError
        from .scene_file import FileSession
        from .session import Session
        if not volume_scene.is_volume(str(volume)):
            if options:
                raise PreintError(f"{sorted(options)[0]}: applies to a volume file, not to the scene {volume} "
                                  f"(its own camera, film and TF are the viewer's start)")
            self.session = FileSession(str(volume))
        else:
            try:
                self.session = Session(volume_scene.options(volume, **options))
            except volume_scene.FlagError as e:
                raise PreintError(str(e)) from None
        self.app = ViewerApp(self.session, secrets.token_urlsafe(24), save_dir=save_dir, host=host, port=port)
        self.thread = threading.Thread(target=self.app.start, name="preint-view-server", daemon=True)
        self.thread.start()
        if not self.app.ready.wait(60):
            raise RuntimeError("preint.view: the viewer's server did not start within 60 s")

    @property
    def url(self):
        return self.app.url

    @property
    def tf(self):
        """The current TF as the renderer takes it (``preint.tf.TransferFunction``)."""
        return self.session.renderer_tf()

    def scene(self):
        """The current scene as Mitsuba XML text (an edited TF as a JSON file it names)."""
        return self.session.xml()

    def image(self):
        """The final frame of the current state (linear RGB, numpy): ``mi.render`` of ``scene()``."""
        return self.session.render_final().image

    def stop(self):
        import asyncio
        self.app.refiner.stop()
        if self.app.loop is not None:
            asyncio.run_coroutine_threadsafe(self.app.server.stop(), self.app.loop)
        self.thread.join(10)

    def _repr_html_(self):
        w, h = self.session.size()
        return (f'<iframe src="{self.url}" width="{w + 560}" height="{max(h, 420) + 60}" '
                f'style="border:0" title="preint view"></iframe>')

    def __repr__(self):
        return f"<preint view at {self.url}>"
