"""The integrator's classifier, kept between renders: its tables are rebuilt only when what
they depend on changed (``ClassifierCache``), and the derivative pass's built afresh."""
from . import exact as exact_tf, tables
from .scattering import warn_once


class ClassifierCache:
    """The integrator's classifier (its tables), rebuilt only when what it depends on
    changed: the TF (and for modes that classify the voxels, the data), the table size and
    step, the lighting, isosurfaces, scattering and segment kind."""

    def __init__(self):
        self.current = None              # (key, classifier)

    @staticmethod
    def layout(settings, medium):
        """(N, d): the table size (automatic per TF unless set) and the length the tables
        are built for (segments="cubic": the parts of a step).  With the exact TF, N is the
        number of skipping's bins plus one (no table is built)."""
        d = settings.step_size * medium.voxel_size / settings.segments.parts(settings.cubic_parts)
        if settings.exact:
            return exact_tf.SKIP_BINS + 1, d
        n = settings.table_size or tables.auto_size(medium.tf, settings.mode.table_kind,
                                                    settings.max_table_bytes)
        return n, d

    def get(self, settings, medium, lit):
        """(classifier, key) for a render that shades the volume when ``lit``."""
        n, d = self.layout(settings, medium)
        mode = settings.mode
        scatter = settings.scattering.scatters and medium.tf.scatters
        if settings.scattering.scatters and not scatter:
            warn_once(("albedo", medium.tf.key), "scattering: the TF's albedo is zero everywhere; "
                      "single scattering adds nothing (give the TF an 'albedo')")
        cubic = settings.segments.cubic
        key = (medium.tf.key, settings.mode, n, d, lit, settings.iso, scatter, cubic, settings.exact,
               medium.data_key if mode.classifies_voxels else None)
        if self.current is None or self.current[0] != key:
            self.current = (key, mode(medium, n, d, settings.max_table_bytes, lit=lit or settings.iso is not None,
                                      iso=settings.iso, scatter=scatter, cubic=cubic, tf_eval=settings.tf_eval))
        return self.current[1], key

    def differentiable(self, settings, medium, ad):
        """A classifier of the leaves of ``ad`` (an ``adjoint.DiffTables``) for a derivative
        pass: built afresh, not kept."""
        n, d = self.layout(settings, medium)
        return settings.mode(medium, n, d, settings.max_table_bytes, ad=ad, tf_eval=settings.tf_eval)
