"""The benchmark cases, one module per family; ``scripts/bench.py`` runs them and writes the
report.  Importing a family sets the Mitsuba variant (``common``)."""
from . import common  # noqa: F401  (first: the variant, before a family imports preint)
