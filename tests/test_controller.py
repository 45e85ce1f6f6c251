"""The graph-following controller on its own: edges taken from the active graph, switches at the next
waypoint, the documented early/late landing rule, the step API, and its input checks."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import runtime
from runtime import Controller, ControllerError, InputError
from contract.layouts import FEEDBACK, LateRule
from runtime.core.controller import CLAMP
from runtime.sim import scenario as scm

REPO = Path(__file__).resolve().parent.parent


def name(g, i):
    return g.waypoint_names[i]


def test_takes_the_active_graphs_edge_and_switches_at_the_next_waypoint(model, graphs):
    g = graphs
    c = Controller(model, g, graph="stand", hold=1e-3)
    x0 = g.waypoints[g.index("a0")]
    seg = c.start(0.0, x0, "L", "a0")
    assert seg.edge == g.edge_of("stand", g.index("a0")) and name(g, seg.target) == "a0"
    c.set_graph("low")
    assert c.segment.graph == "stand"  # not before the next waypoint
    c.step(0.1, x0, "L")
    assert c.segment is seg
    c.step(seg.h + 1e-4, x0, "L")     # the self-loop's time is up: a waypoint, the switch applies
    seg2 = c.segment
    assert seg2.graph == "low" and seg2.t0 == pytest.approx(seg.h)
    assert seg2.edge == g.edge_of("low", g.index("a0"))
    np.testing.assert_array_equal(seg2.xs, x0)  # level 1: the measured state replaces xs


def test_level1_law_is_inverse_dynamics_of_the_cubic_from_the_measured_start(model, graphs):
    g = graphs
    c = Controller(model, g, graph="low", law="level1")   # hold 0: the continuous-time law
    a1 = np.array(g.waypoints[g.index("a1")])
    x_meas = a1 + 1e-3 * np.arange(10)
    seg = c.start(0.0, x_meas, "L", "a1")
    t = 0.3 * seg.h
    u = c.step(t, x_meas, "L")
    _, _, uh = model.trajectory(x_meas, seg.xf, seg.h, t)
    np.testing.assert_allclose(u, model.inverse_dynamics("L", x_meas[:5], x_meas[5:], uh), atol=1e-10)


def test_landing_rules(model, graphs):
    g = graphs
    c = Controller(model, g, graph="low")
    a1 = g.waypoints[g.index("a1")]
    seg = c.start(0.0, a1, "L", "a1")
    assert name(g, seg.target) == "b1" and not seg.impact
    # early: a landing on the way to an ordinary waypoint continues from the landing the path leads to
    node, how = c.landing_waypoint("R")
    assert (name(g, node), how) == ("d1", "land-early")
    x = g.waypoints[g.index("d1")]
    c.step(0.05, x, "R")
    seg2 = c.segment
    assert name(g, seg2.source) == "d1" and seg2.t0 == 0.05 and c.history[-1][2] == "land-early"
    # on an edge to an impact waypoint the landing continues from that waypoint's landing state
    seg3 = c.arrive(seg2.t0 + seg2.h, g.waypoints[seg2.target])
    assert seg3.impact and name(g, seg3.target) == "f1"
    node, how = c.landing_waypoint("L")
    assert (name(g, node), how) == ("a1", "land")
    # past h the controller keeps going (the late rule is the law's: u_hat holds its final value)
    u_late = c.step(seg3.t0 + seg3.h + 0.02, g.waypoints[seg3.target], "R")
    assert np.isfinite(u_late).all() and c.segment is seg3
    # a landing into a mode the expected waypoint does not have: the nearest one of that mode
    node, how = c.landing_waypoint("R")
    assert node == -1 and how == "land-nearest"


def test_input_checks(model, graphs):
    g = graphs
    with pytest.raises(InputError, match="unknown control law"):
        Controller(model, g, law="level9")
    c = Controller(model, g)
    with pytest.raises(InputError, match="no graph 'fast'"):
        c.set_graph("fast")
    with pytest.raises(InputError, match="impact waypoint"):
        c.start(0.0, g.waypoints[g.index("c1")], "L", "c1")
    with pytest.raises(InputError, match="mode R"):
        c.start(0.0, g.waypoints[g.index("a1")], "R", "a1")
    with pytest.raises(InputError, match="mode must be"):
        c.step(0.0, g.waypoints[0], "X")
    with pytest.raises(InputError, match=r"x must be finite; entries \[3\] are \[nan\]"):
        c.step(0.0, np.where(np.arange(10) == 3, np.nan, g.waypoints[0]), "L")
    with pytest.raises(InputError, match="10 numbers"):
        c.step(0.0, np.zeros(9), "L")
    for bad_t in (float("nan"), float("inf"), "0.1"):
        with pytest.raises(InputError, match="t must be a finite number"):
            c.step(bad_t, g.waypoints[0], "L")
    with pytest.raises(ControllerError, match="has not started"):
        c.arrive(0.0, g.waypoints[0])
    c.step(0.5, g.waypoints[0], "L")
    with pytest.raises(InputError, match="earlier than the previous step"):
        c.step(0.4, g.waypoints[0], "L")
    for name in ("guard", "clamp"):
        with pytest.raises(InputError, match=f"{name} must be a fraction of the sole"):
            Controller(model, g, **{name: 1.5})
    paper, default = Controller(model, g, law="level1"), Controller(model, g)
    assert paper.feedback.clamp == 0 and default.feedback.clamp > 0     # the paper's law: no clamp
    # The compiled selector carries each option at its layout's entry, by name.
    assert default.fb[FEEDBACK.clamp] == default.feedback.clamp == CLAMP
    assert default.fb[FEEDBACK.late] == LateRule.TORQUE and paper.fb[FEEDBACK.late] == LateRule.ACCELERATION


def test_the_shipped_paper_scenario_file_is_the_default():
    assert scm.load(REPO / "scenarios" / "paper.toml") == scm.PAPER
    assert runtime.PAPER is scm.PAPER
