"""The on-command criterion (runtime/command.py) on planted runs: a nominal run is on command; a limp
through the stop's waypoint, a step at the wrong speed and a failed run are not."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import runtime
from runtime.core.command import gait_of, on_command, tolerance_for


@pytest.fixture(scope="module")
def nominal(model, graphs):
    return runtime.simulate(model=model, graphs=graphs)


def test_the_graphs_gaits_and_their_speeds(graphs):
    low, high, stand = gait_of(graphs, "low"), gait_of(graphs, "high"), gait_of(graphs, "stand")
    assert (low.gait, high.gait) == ("low", "high")
    assert low.walking and high.walking and not stand.walking
    assert low.speed == pytest.approx(0.5, abs=1e-9) and high.speed == pytest.approx(0.8, abs=1e-9)
    names = {graphs.waypoint_names[i] for i in low.cycle}
    assert names == {"a1", "b1", "d1", "e1"}


def test_the_nominal_run_is_on_command(nominal, graphs):
    oc = on_command(nominal, graphs)
    assert oc.ok and oc.reason is None
    assert [p.graph for p in oc.phases] == ["low", "high", "low"]
    for p in oc.phases:
        assert p.on_gait and p.rel_error < 1e-4
        assert set(p.waypoints) <= {n for n, g in zip(graphs.waypoint_names, graphs.gaits) if g == p.gait}


def _with_segments(r, phase, edit):
    """r with the segments of `phase`'s last step changed by edit(list of segments)."""
    ph = r.phases[phase]
    ev = [e[0] for e in r.events if ph.start < e[0] <= ph.end + 1e-12]
    a = max(e[0] for e in r.events if e[0] < ev[-1] - 1e-12)
    segs = [list(s) for s in r.segments]
    step = [s for s in segs if a - 1e-12 <= s[0] < ev[-1] - 1e-12]
    edit(step)
    return dataclasses.replace(r, segments=[tuple(s) for s in segs])


def test_a_limp_through_the_stop_waypoint_is_not_on_command(nominal, graphs):
    def limp(step):
        step[0][3] = "s1"     # a1 -> s1 instead of a1 -> b1
    r = _with_segments(nominal, 1, limp)
    oc = on_command(r, graphs)
    assert not oc.ok and "s1" in oc.reason
    assert not oc.phases[0].on_gait and oc.phases[0].rel_error < 1e-4   # the speed alone would pass
    assert oc.phases[1].ok and oc.phases[2].ok


def test_a_step_at_the_wrong_speed_is_not_on_command(nominal, graphs):
    ph = nominal.phases[2]
    ev = [e[0] for e in nominal.events]
    b = max(e for e in ev if e <= ph.end + 1e-12)
    hip = nominal.hip.copy()
    hip[nominal.t >= b - 1e-12, 0] -= 0.03      # the last high step 3 cm short
    r = dataclasses.replace(nominal, hip=hip)
    oc = on_command(r, graphs)
    assert not oc.ok and "high" in oc.reason and not oc.phases[1].ok and oc.phases[1].on_gait
    assert oc.phases[1].rel_error > 0.05
    assert on_command(r, graphs, tol=0.5).ok


def test_a_failed_run_is_not_on_command(nominal, graphs):
    r = dataclasses.replace(nominal, success=False, failure=(3.0, "planted"))
    oc = on_command(r, graphs)
    assert not oc.ok and "planted" in oc.reason


def test_a_real_limp_is_caught(model, nelder_mead_graphs):
    """Seed 1 at +-3 % with the controller as it was (nominal model, any alternative) on the
    Nelder-Mead gaits (configs/nelder-mead.toml): it limps through the stop's waypoint."""
    graphs = nelder_mead_graphs
    r = runtime.simulate(model=model, graphs=graphs, model_error=0.03, seed=1,
                         controller_options={"estimate": False, "scope": "all"})
    assert r.success
    oc = on_command(r, graphs)
    assert not oc.ok and not oc.phases[0].on_gait and "s1" in oc.phases[0].waypoints
    assert oc.phases[0].speed < 0.3


def test_bad_input(nominal, graphs):
    from runtime.core.errors import InputError
    for tol in (0, 1, -0.1, float("nan"), True, "0.05"):
        with pytest.raises(InputError):
            on_command(nominal, graphs, tol=tol)
    with pytest.raises(InputError):
        on_command(object(), graphs)
    with pytest.raises(InputError):
        gait_of(graphs, "nope")
    assert tolerance_for(0.03) == 0.05 and tolerance_for(0.1) == 0.12


def test_every_run_carries_its_verdict(model, graphs):
    """simulate judges each run with the criterion at its model error's tolerance; summary() has it."""
    for kw in ({}, {"model_error": 0.1, "seed": 3}):
        r = runtime.simulate(model=model, graphs=graphs, **kw)
        want = on_command(r, graphs, tolerance_for(kw.get("model_error", 0.0)))
        assert r.command == want and r.on_command == want.ok
        assert r.summary()["on_command"] == want.ok and r.summary()["command"]["tolerance"] == want.tol
    assert tolerance_for(0.1) == 0.12 and tolerance_for(0.03) == 0.05


def test_every_waypoints_walk_settles_on_its_graphs_gait_cycle(graphs):
    """GraphSet.settled_cycle (the one walk both the criterion and the inspection command use): from
    every waypoint, a graph's walk ends on the same cycle, the one gait_of names."""
    for name in graphs.graphs:
        want = set(gait_of(graphs, name).cycle)
        for w in range(graphs.n_waypoints):
            assert set(graphs.settled_cycle(name, w)) == want, (name, graphs.waypoint_names[w])
