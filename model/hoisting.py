"""Work taken out of a function into a part evaluated less often (CasADi's extract_parametric).

A function whose inputs split into ones that change rarely (a tick's segment, a probe's planned
point) and ones that change every call computes the subexpressions of the rare ones in a part of its
own: the same operations split in two, so the pair gives the function's numbers bit for bit.
"""
from __future__ import annotations

import casadi as ca


def hoist(expr: ca.SX, of: ca.SX, size: int, name: str, what: str):
    """(rest, symbol, values): `expr` with its subexpressions of `of` alone replaced by the entries
    of the new symbol `name` (size entries), and those subexpressions as a size-vector (the unused
    tail zero). `what` names the function for the error when size is too small."""
    rest, symbols, parametric = ca.extract_parametric(expr, of)
    n = len(symbols)
    if n > size:
        raise ValueError(f"{what} has {n} subexpressions to hoist into {name!r}, which holds {size}; "
                         f"raise its size in contract/layouts.py")
    sym = ca.SX.sym(name, size)
    if n:
        rest = ca.substitute(rest, ca.vertcat(*symbols), sym[:n])
    return rest, sym, ca.vertcat(*parametric, ca.SX.zeros(size - n))
