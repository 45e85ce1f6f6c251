"""Gait postures as small inverse-kinematics problems (paper section 3.3: q_b, q_c, stand-still).

Posture choices the paper leaves open, fixed here and documented in docs/graph-build.md:
- the body is upright (theta_body = 0) at every designed waypoint;
- knees bend forward (negative knee angle), like a human's;
- hip height is set by a leg extension ratio: the hip-to-ankle distance of the most extended
  stance leg is `extension` times the leg length (a slightly bent knee keeps the leg away from the
  kinematic singularity, where inverse dynamics and J* blow up);
- at heel strike the hip sits midway between the ankles (+ an optional offset), at mid-swing
  above the stance ankle (+ offset) with the swing ankle under the hip;
- the stand-still posture puts the centre of mass over the stance ankle (zero static ankle torque),
  the swing foot lifted beside it.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from .errors import GraphBuildError


def _solve(residual, x0, what):
    sol = least_squares(residual, x0, xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=2000)
    if np.max(np.abs(sol.fun)) > 1e-10:
        raise GraphBuildError(f"{what}: the posture is out of the legs' reach "
                              f"(inverse kinematics residual {np.max(np.abs(sol.fun)):.2e} m)")
    return sol.x


def _knees_forward(q, what):
    if q[3] >= 0 or q[4] >= 0:
        raise GraphBuildError(f"{what}: inverse kinematics found a knee bent backwards (q = {q})")
    return q


def leg_lengths(model, params):
    lay = list(model.param_layout)
    P = dict(zip(lay, params))
    return P["l_thigh_l"] + P["l_shank_l"], P["l_thigh_r"] + P["l_shank_r"]


def heel_strike(model, params, stride, hip_height, hip_offset=0.0, what="heel strike"):
    """q_c in mode L: left ankle behind, right ankle ahead, both on the ground `stride` apart."""
    target = np.array([[-stride / 2 - hip_offset, -hip_height], [stride / 2 - hip_offset, -hip_height]])

    def res(z):
        q = np.r_[0.0, z]
        return (model.feet(q, params) - target).ravel()

    z = _solve(res, np.array([0.3, 0.3, -0.6, -0.6]) * np.array([-1, 1, 1, 1]), what)
    return _knees_forward(np.r_[0.0, z], what)


def mid_swing(model, params, hip_height, clearance, hip_offset=0.0, swing_x=0.0, what="mid-swing"):
    """q_b in mode L: hip above the left (stance) ankle, right ankle under the hip at `clearance`."""
    target = np.array([[-hip_offset, -hip_height], [swing_x, -hip_height + clearance]])

    def res(z):
        return (model.feet(np.r_[0.0, z], params) - target).ravel()

    z = _solve(res, np.array([0.1, 0.3, -0.4, -0.8]), what)
    return _knees_forward(np.r_[0.0, z], what)


def stand_still(model, params, hip_height, lift, what="stand-still"):
    """x_a0's posture in mode L: centre of mass over the left ankle, right foot `lift` up beside it.

    The unknowns are the four leg angles and the hip's offset d ahead of the stance ankle; the fifth
    equation asks for zero static ankle torque (the centre of pressure at the ankle).
    """
    zero = np.zeros(5)

    def res(z):
        q = np.r_[0.0, z[:4]]
        d = z[4]
        target = np.array([[-d, -hip_height], [-d, -hip_height + lift]])
        torque = model.inverse_dynamics("L", q, zero, zero, params)[4]
        return np.r_[(model.feet(q, params) - target).ravel(), torque / 100.0]

    z = _solve(res, np.array([0.1, 0.3, -0.3, -0.6, 0.0]), what)
    return _knees_forward(np.r_[0.0, z[:4]], what)
