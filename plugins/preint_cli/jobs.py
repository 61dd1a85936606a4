"""Dask tasks of bricked renders (``preint.distributed``): a worker unpickles these by name,
and this module imports nothing of ``preint`` until the variant is set (importing ``preint``
registers its plugins for the variant set)."""


def _preint(variant):
    import mitsuba as mi
    if mi.variant() != variant:
        mi.set_variant(variant)
    import preint  # noqa: F401  (registers the plugins)
    from preint import distributed
    return distributed


def brick_job(plan_id, source, variant, spec, *rest):
    """distributed.brick_task, ``spec`` a tuple of BrickSpec's fields."""
    return _preint(variant).brick_task(plan_id, source, variant, spec, *rest)


def range_job(variant, reader, block, owned=None):
    """distributed.range_task: a brick's range of s (and its clipped voxels)."""
    return _preint(variant).range_task(variant, reader, block, owned)
