"""Numeric helpers shared by the model tests (pytest puts this folder on the import path)."""
from __future__ import annotations

import numpy as np


def ev(f, *args):
    """Evaluate a CasADi Function numerically; always a tuple of float arrays (vectors flattened)."""
    out = f(*args)
    if not isinstance(out, tuple):
        out = (out,)
    res = []
    for o in out:
        a = np.array(o, dtype=float)
        res.append(a.ravel() if 1 in a.shape else a)
    return tuple(res)


def assert_rel(actual, expected, rtol, what=""):
    """|actual - expected| <= rtol * max|expected| (element-wise), i.e. relative to the quantity's scale."""
    actual, expected = np.asarray(actual, float), np.asarray(expected, float)
    scale = max(float(np.max(np.abs(expected))), 1e-12)
    np.testing.assert_allclose(actual, expected, rtol=0, atol=rtol * scale, err_msg=what)
