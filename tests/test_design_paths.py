"""The gait and stop design's prepared paths give the general paths' numbers, bit for bit: the
two-edge margins with their batch built once (feasibility.EdgeMargins), the penalty's violation, and
the robust polish's sample probe (docs/performance.md, "The graph build")."""
from __future__ import annotations

import numpy as np
import pytest

from graphbuild import build, config, gaits, polish, stop
from graphbuild import feasibility as fz
from contract.layouts import TORQUES
from runtime.core.errors import InputError


def _edges(graphs, rng, n, spread):
    """n random edges near the graph's b1 -> c1, some far enough out that lambda_y changes sign."""
    xs0, xf0 = graphs.waypoints[graphs.index("b1")], graphs.waypoints[graphs.index("c1")]
    noise = lambda: np.r_[rng.normal(0, 0.02, 5), rng.normal(0, spread, 5)]
    xs = np.stack([xs0 + noise() for _ in range(n)])
    xf = np.stack([xf0 + noise() for _ in range(n)])
    return xs, xf, rng.uniform(0.1, 0.4, n)


@pytest.mark.parametrize("mode", ["L", "R"])
@pytest.mark.parametrize("clearance", [(0.0, 0.1), (0.01, 0.1), (0.005, 0.0)])
def test_edge_margins_prepared_are_edge_margins(model, graphs, mode, clearance, make_rng):
    rng = make_rng(11)
    s = fz.grid(20)
    # heel and toe of other lengths (the default sole's are equal)
    p = model.make_params(m_body=float(model.params[list(model.param_layout).index("m_body")]) * 1.04, w_toe=0.19)
    prepared = fz.EdgeMargins(model, mode, 2, s, p, clearance)
    seen_infeasible = False
    for k in range(40):
        xs, xf, h = _edges(graphs, rng, 2, 0.3 if k % 2 else 3.0)
        want = fz.edge_margins(model, mode, xs, xf, h, s, p, clearance)
        got = prepared(xs, xf, h)
        np.testing.assert_array_equal(got, want)
        seen_infeasible |= bool(np.isinf(want).any() or (want[:, fz.M.lambda_y_min] < 0).any())
    assert seen_infeasible        # edges where lambda_y leaves the ground's side were compared too


def test_edge_margins_prepared_refuses_what_edge_margins_refuses(model, graphs, make_rng):
    s = fz.grid(10)
    prepared = fz.EdgeMargins(model, "L", 2, s, model.params)
    xs, xf, h = _edges(graphs, make_rng(2), 2, 0.3)
    xs[1, 7] = np.nan
    with pytest.raises(InputError, match="finite"):
        prepared(xs, xf, h)
    # another number of edges is edge_margins' own call
    xs3, xf3, h3 = _edges(graphs, make_rng(3), 3, 0.3)
    np.testing.assert_array_equal(prepared(xs3, xf3, h3), fz.edge_margins(model, "L", xs3, xf3, h3, s, model.params))


def _violation_reference(m, limits):
    """The penalty's violation written out as its definition (docs/graph-build.md): each limit's
    excess over its scale, NaN and +inf counted as 1e6, summed per edge."""
    parts = np.stack([
        np.maximum(-m[:, fz.M.clearance_min], 0) / 0.01,
        np.maximum(limits.lambda_y_min - m[:, fz.M.lambda_y_min], 0) / (0.05 * max(limits.lambda_y_min, 1.0)),
        np.maximum(m[:, fz.M.cop_use_max] - limits.cop_fraction, 0) / 0.1,
        np.maximum(m[:, fz.M.friction_max] - limits.friction_max, 0) / 0.1,
    ], axis=1)
    return np.nan_to_num(parts, nan=1e6, posinf=1e6).sum(1)


def test_violation_is_its_definition(make_rng):
    rng = make_rng(5)
    limits = fz.Limits(lambda_y_min=40.0, cop_fraction=0.8, friction_max=0.6, clearance_min=0.01)
    m = np.column_stack([rng.normal(0.0, 0.01, 400), rng.normal(40, 30, 400),
                         rng.uniform(0, 1.5, 400), rng.uniform(0, 1.2, 400)])
    m[::7, fz.M.cop_use_max] = np.inf
    m[::11, fz.M.friction_max] = np.nan
    m[::13, fz.M.lambda_y_min] = -np.inf
    m[5] = 0.0
    got = fz.violation(m, limits)
    np.testing.assert_array_equal(got, _violation_reference(m, limits))
    assert (got == 0).any() and (got >= 1e6).any() and ((got > 0) & (got < 1e6)).any()
    np.testing.assert_array_equal(fz.violation(m[3], limits), _violation_reference(m[3:4], limits))


def test_the_sample_probe_is_one_batch_per_robot(model, make_rng):
    """polish._SampleProbe (one batch, its buffers kept) against the probe called for each sample
    robot on its own."""
    cfg = config.from_mapping({"optimizer": {"robust": 0.05, "robust_samples": 5}})
    params = np.array(cfg.robot.vector())
    samples, _ = build.robust_samples(cfg, params, list(model.param_layout))
    s_grid = fz.grid(12)
    probe = polish._SampleProbe(model, samples, s_grid)
    s = np.concatenate([s_grid, [0.0, 1.0]])
    rng = make_rng(8)
    for _ in range(3):
        base = np.r_[0.0, 0.1, -0.1, -0.3, -0.2, rng.normal(0, 0.5, 5)]
        xs = np.stack([base, base + rng.normal(0, 0.05, 10)])
        xf = np.stack([xs[1], xs[1] + rng.normal(0, 0.05, 10)])
        h = rng.uniform(0.1, 0.3, 2)
        ua, lx, ly = probe(xs, xf, h)
        for r, p in enumerate(samples):
            for e in range(2):
                u, lam, _, _ = model.batch("probe_L", xs=xs[e], xf=xf[e], h=h[e], s=s, p=p)
                rows = slice((r * 2 + e) * s.size, (r * 2 + e + 1) * s.size)
                np.testing.assert_array_equal(ua[rows], u[:, TORQUES.ankle])
                np.testing.assert_array_equal(lx[rows], lam[:, 0])
                np.testing.assert_array_equal(ly[rows], lam[:, 1])


class _General:
    """An objective's check by the general path (EdgeMargins.general): numpy's margins and violation,
    one Model.jstar per edge, Model.impact_margins."""

    def __init__(self, check):
        self.check = check.general


def test_the_design_objectives_are_the_same_by_the_general_path(model, graphs, make_rng):
    """gaits._evaluate and stop._evaluate with their design check in C give the values and details of
    the general path, near the default build's low gait and its stop (feasible and infeasible points,
    on the ground and off it)."""
    cfg = config.load(None, {})
    params = np.array(cfg.robot.vector())
    lim = build.design_limits(build.limits_of(cfg, params, list(model.param_layout)), cfg.margins.design_slack)
    s_grid = fz.grid(cfg.check_points)
    gait_check = gaits.design_check(model, params, cfg.R, lim, s_grid)
    stop_check = stop.design_check(model, params, cfg.R, lim, s_grid)
    xb, xc = graphs.waypoints[graphs.index("b1")], graphs.waypoints[graphs.index("c1")]
    e = graphs.edges
    T1, T2 = (float(e.duration[graphs.edge_of("low", graphs.index(w))]) for w in ("a1", "b1"))
    xa, x0 = graphs.waypoints[graphs.index("a1")], graphs.waypoints[graphs.index("a0")]
    H = gaits.landing_map(model, params, xc[:5])
    rng = make_rng(9)
    values = []
    for k in range(16):
        z = np.r_[xb[5:], xc[5:], T1] + np.r_[rng.normal(0, 0.3 * (k % 3), 10), rng.normal(0, 0.01 * (k % 3))]
        for on_ground in (True, False):
            args = (model, params, cfg.R, lim, s_grid, xb[:5], xc[:5], T1 + T2, z, on_ground)
            a = gaits._evaluate(*args, check=_General(gait_check))
            b = gaits._evaluate(*args, check=gait_check, H=H)
            c = gaits._evaluate(*args)
            assert a[0] == b[0] == c[0]
            assert (a[1] is None) == (b[1] is None) == (c[1] is None)
            if a[1] is not None:
                for x, y in zip(a[1][1:], b[1][1:]):     # J, margins, impact margins
                    np.testing.assert_array_equal(x, y)
                for w in "abcdef":
                    np.testing.assert_array_equal(a[1][0][w], b[1][0][w])
            values.append(a[0])
        zs = np.r_[xb[1:5], xb[5:] * 0.3, 0.35, 0.45] + rng.normal(0, 0.05 * (k % 3), 11)
        a = stop._evaluate(model, params, cfg.R, lim, s_grid, xa, x0, zs, check=_General(stop_check))
        b = stop._evaluate(model, params, cfg.R, lim, s_grid, xa, x0, zs, check=stop_check)
        assert a[0] == b[0]
        if a[1] is not None:
            for x, y in zip(a[1], b[1]):
                np.testing.assert_array_equal(x, y)
        values.append(a[0])
    assert min(values) < gaits.PENALTY <= max(values)   # both sides of the penalty were compared


@pytest.mark.parametrize("mode,event", [("L", "LR"), ("R", "RL")])
@pytest.mark.parametrize("clearance", [(0.0, 0.1), (0.01, 0.1), (0.005, 0.0)])
def test_the_edge_check_in_c_is_the_general_path(model, graphs, mode, event, clearance, make_rng):
    """EdgeMargins.check (codegen/batch.c gbmpc_edge_check) against EdgeMargins.general, bit for bit:
    J*, margins, the violation with the impact's floors, the impact margins; 1 to 3 edges, edges far
    out (lambda_y of either sign, the CoP past the sole), and edges whose numbers overflow to inf and
    NaN on the way (numpy's minimum and maximum keep a NaN, C's fmin and fmax would drop it)."""
    rng = make_rng(21)
    s = fz.grid(15)
    p = model.make_params(m_body=float(model.params[list(model.param_layout).index("m_body")]) * 1.04, w_toe=0.19)
    lim = fz.Limits(lambda_y_min=30.0, cop_fraction=0.8, friction_max=0.6, clearance_min=clearance[0],
                    clearance_ramp=clearance[1], lift_off=0.05, impulse=0.5)
    R = np.diag(rng.uniform(0.5, 2.0, 5))
    R[0, 1] = R[1, 0] = 0.1
    seen = dict(feasible=False, infeasible=False, nan=False, floors=False)
    for E in (1, 2, 3):
        checks = [fz.EdgeMargins(model, mode, E, s, p, clearance, limits=lim, R=R, impact=event),
                  fz.EdgeMargins(model, mode, E, s, p, clearance, limits=lim, R=R),
                  fz.EdgeMargins(model, mode, E, s, p, clearance)]
        for k in range(12):
            xs, xf, h = _edges(graphs, rng, E, (0.3, 3.0, 30.0)[k % 3])
            if k == 0:    # the graph's own edge b1 -> c1: within the limits
                xs[0], xf[0] = graphs.waypoints[graphs.index("b1")], graphs.waypoints[graphs.index("c1")]
                h[0] = graphs.edges.duration[graphs.edge_of("low", graphs.index("b1"))]
                if mode == "R":
                    xs[0], xf[0] = gaits.mirror(xs[0]), gaits.mirror(xf[0])
            if k == 11:
                xs[0, 5:] *= 1e200     # finite, but the probe's products overflow to inf and NaN
            for c in checks:
                with np.errstate(all="ignore"):      # the overflowing edge's numpy side
                    got, want = c.check(xs, xf, h), c.general(xs, xf, h)
                for g, w in zip(got, want):
                    assert (g is None) == (w is None)
                    if g is not None:
                        np.testing.assert_array_equal(g, w)
                np.testing.assert_array_equal(c(xs, xf, h), want[1])
            J, mg, bad, imp = checks[0].check(xs, xf, h)
            seen["feasible"] |= bool(checks[1].check(xs, xf, h)[2] == 0)
            seen["infeasible"] |= bool(0 < bad < 1e6)
            seen["nan"] |= bool(np.isnan(mg).any())
            seen["floors"] |= bool(fz.impact_floors(imp, lim) > 0)
    assert all(seen.values()), seen


def test_the_edge_check_refuses_what_the_general_path_refuses(model, graphs, make_rng):
    s = fz.grid(10)
    lim = fz.Limits(lambda_y_min=30.0, cop_fraction=0.8, friction_max=0.6, clearance_min=0.01)
    check = fz.EdgeMargins(model, "L", 2, s, model.params, limits=lim, R=np.eye(5), impact="LR")
    xs, xf, h = _edges(graphs, make_rng(4), 2, 0.3)
    for bad in (np.nan, np.inf):
        x = xs.copy()
        x[1, 3] = bad
        with pytest.raises(InputError, match="finite"):
            check.check(x, xf, h)
    with pytest.raises(InputError, match="at most 7 edges"):
        fz.EdgeMargins(model, "L", 8, s, model.params, limits=lim)
    many = fz.EdgeMargins(model, "L", 9, s, model.params)     # margins alone: any number of edges
    xs9, xf9, h9 = _edges(graphs, make_rng(6), 9, 0.3)
    np.testing.assert_array_equal(many(xs9, xf9, h9), fz.edge_margins(model, "L", xs9, xf9, h9, s, model.params))
    with pytest.raises(InputError, match="R must be 5 x 5"):
        fz.EdgeMargins(model, "L", 2, s, model.params, R=np.eye(4))
    with pytest.raises(InputError, match="positive"):
        fz.EdgeMargins(model, "L", 2, s, -model.params)
