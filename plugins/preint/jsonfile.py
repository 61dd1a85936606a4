"""Reading the JSON files a user hands the package (TFs, presets): bounded in size and
nesting, numbers checked to be numbers.  The TF and preset modules both read through it."""
import json
import os

import numpy as np

from .errors import PreintError
from .files import check_file


MAX_JSON_BYTES = 64 * 2**20     # a TF or preset file larger than this is not a TF


def _no_repeated_keys(pairs, name, path):
    """A JSON object's dict, refusing a key given twice (json keeps the last without a word)."""
    seen = set()
    for k, _ in pairs:
        if k in seen:
            raise PreintError(f"{name}: {path} gives the key {json.dumps(k)[:40]} twice in one object")
        seen.add(k)
    return dict(pairs)


def read_json(path, name="transfer_function"):
    check_file(name, path)
    size = os.path.getsize(path)
    if size > MAX_JSON_BYTES:
        raise PreintError(f"{name}: {path} has {size} bytes, over the {MAX_JSON_BYTES >> 20} MiB "
                          f"a transfer-function file may have")
    try:
        with open(path) as f:
            return json.load(f, object_pairs_hook=lambda pairs: _no_repeated_keys(pairs, name, path))
    except (OSError, UnicodeDecodeError) as e:
        raise PreintError(f"{name}: cannot read {path}: {e}")
    except json.JSONDecodeError as e:
        raise PreintError(f"{name}: malformed JSON in {path}: {e}")
    except RecursionError:
        raise PreintError(f"{name}: {path} is nested too deeply to be a transfer function")
    except ValueError as e:   # e.g. an integer literal over Python's digit limit
        raise PreintError(f"{name}: malformed JSON in {path}: {e}")


def json_numbers(v, what):
    """A JSON value (nested lists) as a float64 array, refusing strings, booleans, null and
    numbers outside float64's range: a TF file holds numbers, never text that looks like one."""
    def check(x):
        if isinstance(x, list):
            for y in x:
                check(y)
        elif isinstance(x, bool) or not isinstance(x, (int, float)):
            raise PreintError(f"{what} must hold numbers, found {json.dumps(x)[:40]}")
        elif isinstance(x, int) and abs(x) > 1.7e308:
            raise PreintError(f"{what} holds a number beyond float range ({str(x)[:20]}...)")
    check(v)
    try:
        return np.asarray(v, dtype=np.float64)
    except ValueError as e:     # ragged lists
        raise PreintError(f"{what} must be a flat list of numbers or of [r, g, b] ({e})")
