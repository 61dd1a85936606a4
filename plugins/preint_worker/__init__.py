"""A Dask worker's way into ``preint``: ``call(variant, "module:function", *args)`` sets
the Mitsuba variant, registers the plugins for it and calls the library function.

A task cannot name a function of ``preint`` directly: unpickling it would import
``preint`` on a worker before any variant is set (importing ``preint`` registers its
plugins for the variant set, and refuses when there is none).  This module imports nothing
of ``preint`` at import time, and nothing of the command line ever.
"""
import importlib


def call(variant, target, *args):
    """``target`` ("preint.module:function") called with ``args`` under ``variant``."""
    import mitsuba as mi
    if mi.variant() != variant:
        mi.set_variant(variant)
    preint = importlib.import_module("preint")
    if preint.registered_variant() != variant:
        preint.register()
    module, name = target.split(":")
    return getattr(importlib.import_module(module), name)(*args)


def call_caught(variant, target, *args):
    """(``call``'s result, None), or (None, the exception) when it raised: a task whose input
    is bad fails once, where a raised exception would be retried (retries are for lost
    workers)."""
    try:
        return call(variant, target, *args), None
    except Exception as e:            # noqa: BLE001  (returned to the client, which reports it)
        return None, e
