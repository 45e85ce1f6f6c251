"""Closed-form inter-waypoint control (paper eqs. 10-14, docs/method.md, 'Inter-waypoint control').

Between xs = [qs; vs] and xf = [qf; vf] in time h the double integrator dv/dt = u_hat follows a
cubic Hermite curve, u_hat*(t) = a + b t. The cost J* uses F_I and G_I frozen at the midpoint
state. F_I^-1 is never formed: inverse dynamics is affine in u_hat, u_I = A u_hat + c with
A = F_I^-1 and c = -F_I^-1 G_I, so the integrand |F^-1 (u_hat - G)|_R^2 = |A u_hat + c|_R^2.
"""
from __future__ import annotations

import casadi as ca

from . import stance
from .params import LAYOUT


def coefficients(xs, xf, h):
    """(a, b) of u_hat*(t) = a + b t."""
    qs, vs, qf, vf = xs[:5], xs[5:], xf[:5], xf[5:]
    a = (6 * (qf - qs) - 2 * h * (2 * vs + vf)) / h**2
    b = (12 * (qs - qf) + 6 * h * (vs + vf)) / h**3
    return a, b


def trajectory(xs, xf, h, t):
    """(q*, v*, u_hat*) at time t in [0, h]."""
    qs, vs, qf, vf = xs[:5], xs[5:], xf[:5], xf[5:]
    s = t / h
    q = ((2 * s**3 - 3 * s**2 + 1) * qs + (s**3 - 2 * s**2 + s) * h * vs
         + (-2 * s**3 + 3 * s**2) * qf + (s**3 - s**2) * h * vf)
    v = ((6 * s**2 - 6 * s) / h * qs + (3 * s**2 - 4 * s + 1) * vs
         + (-6 * s**2 + 6 * s) / h * qf + (3 * s**2 - 2 * s) * vf)
    a, b = coefficients(xs, xf, h)
    return q, v, a + b * t


def jstar(xs, xf, h, R, p, mode):
    """J*(xs, xf, h) = h e'Re + h^2 e'Rb + h^3/3 b'Rb in u_I space (docs/method.md, eq. 14)."""
    qm = (xs[:5] + xf[:5]) / 2
    vm = (xs[5:] + xf[5:]) / 2
    a, b = coefficients(xs, xf, h)
    A, c = _affine_inverse_dynamics(mode)(qm, vm, p)
    return _jstar_of(a, b, h, R, A, c)


def jstar_affine(xs, xf, h, R, A, c):
    """jstar with the midpoint's u_I = A u_hat + c given (model.closed_loop.jstar_grid: A, c once for
    many durations); the same expression."""
    a, b = coefficients(xs, xf, h)
    return _jstar_of(a, b, h, R, A, c)


def _jstar_of(a, b, h, R, A, c):
    R = (R + R.T) / 2  # the closed form's cross term assumes a symmetric weight
    e = A @ a + c
    bt = A @ b
    return h * ca.bilin(R, e, e) + h**2 * ca.bilin(R, e, bt) + h**3 / 3 * ca.bilin(R, bt, bt)


_AFFINE = {}


def _affine_inverse_dynamics(mode):
    """Function (q, v, p) -> (A, c) with u_I = A u_hat + c; built once per mode."""
    if mode not in _AFFINE:
        q, v, w = ca.SX.sym("q", 5), ca.SX.sym("v", 5), ca.SX.sym("w", 5)
        p = ca.SX.sym("p", len(LAYOUT))
        u, _ = stance.inverse_dynamics(q, v, w, p, mode)
        A = ca.jacobian(u, w)
        c = ca.substitute(u, w, ca.SX.zeros(5))
        _AFFINE[mode] = ca.Function("affine_id_" + mode, [q, v, p], [A, c], ["q", "v", "p"], ["A", "c"])
    return _AFFINE[mode]
