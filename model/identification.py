"""The online estimator's per-sample normal equations (runtime/core/estimation.py, docs/robustness.md).

A sample is a measured state (q, v), the tick's mean acceleration u_hat and the torque u applied over
it. Inverse dynamics at parameters p must reproduce u; its residual, scaled by `scale` (N m), is linear
in the masses and smooth in the lengths. The unknowns theta are relative deviations of the estimated
entries (contract.layouts.estimated: p_j = nominal_j (1 + theta_j)); the residual's Jacobian in them is
the exact derivative of inverse dynamics (its closed form, stance.inverse_chain, the control law's)
times dp_j = nominal_j. Linearized at theta0 (the estimate p
stands for), r(theta) = r0 + J (theta - theta0), and a sample adds H = J^T J and b = J^T (J theta0 - r0)
to the Gauss-Newton normal equations H theta = b.
"""
from __future__ import annotations

import casadi as ca

from contract.layouts import estimated

from . import stance
from .params import LAYOUT

ESTIMATED = tuple(LAYOUT.index(n) for n in estimated(LAYOUT))


def normal_rows(q, v, uhat, u, p, dp, theta, scale, mode):
    """(H, b, sq) of one sample (module doc); sq: the squared torque residual in (N m)^2."""
    # Differentiate with respect to the estimated entries alone (the others' derivatives cost as much
    # again and nobody reads them), then put p's entries back in their place.
    pe = ca.SX.sym("pe", len(ESTIMATED))
    pp = ca.vertcat(*[pe[ESTIMATED.index(i)] if i in ESTIMATED else p[i] for i in range(len(LAYOUT))])
    u_id, _ = stance.inverse_chain(q, v, uhat, pp, mode)
    e = u_id - u
    J = ca.mtimes(ca.jacobian(u_id, pe), ca.diag(dp)) / scale
    r0 = e / scale
    H = ca.mtimes(J.T, J)
    b = ca.mtimes(J.T, ca.mtimes(J, theta) - r0)
    out = ca.substitute([H, b, ca.sumsqr(e)], [pe], [ca.vertcat(*[p[i] for i in ESTIMATED])])
    return out[0], out[1], out[2]
