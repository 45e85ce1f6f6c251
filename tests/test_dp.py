"""Dynamic programming (graphbuild.dp): value iteration against exhaustive enumeration, and the analysis."""
import numpy as np
import pytest

from graphbuild import dp
from graphbuild.errors import GraphBuildError


def random_graph(rng, n_max=6, e_max=14, integer=True, n_impact_max=2):
    """A random small graph with impact waypoints; returns n, source, target, after_impact, cost."""
    n = int(rng.integers(2, n_max + 1))
    n_impact = int(rng.integers(0, min(n_impact_max, n - 1) + 1))
    impact = rng.choice(n, size=n_impact, replace=False)
    regular = np.setdiff1d(np.arange(n), impact)
    after = np.full(n, -1, dtype=np.int64)
    after[impact] = rng.choice(regular, size=n_impact)
    n_edges = int(rng.integers(0, e_max + 1))
    source = rng.choice(regular, size=n_edges)
    target = rng.integers(0, n, size=n_edges)
    if integer:
        # J* >= 0 and gamma * d on a half-integer grid: sums are exact, so ties are real ties.
        jstar = rng.integers(0, 5, size=n_edges).astype(float)
        gamma_d = 0.5 * rng.integers(0, 9, size=n_edges)
    else:
        jstar = rng.random(n_edges) * 3.0
        gamma_d = rng.random(n_edges) * 4.0
    return n, source, target, after, jstar - gamma_d


@pytest.mark.parametrize("seed", range(4))
def test_solve_equals_brute_force_integer_costs(seed):
    rng = np.random.default_rng(seed)
    for _ in range(100):
        n, source, target, after, cost = random_graph(rng)
        dest = dp.effective_targets(target, after)
        n_steps = int(rng.integers(1, 6))
        want_s, want_v = dp.brute_force(n, source, dest, cost, n_steps)
        for threads in (1, 2, 3):
            got_s, got_v = dp.solve(n, source, dest, cost, n_steps, threads=threads)
            np.testing.assert_array_equal(got_v, want_v)
            np.testing.assert_array_equal(got_s, want_s)


def test_solve_equals_brute_force_continuous_costs():
    rng = np.random.default_rng(10)
    for _ in range(300):
        n, source, target, after, cost = random_graph(rng, integer=False)
        dest = dp.effective_targets(target, after)
        n_steps = int(rng.integers(1, 6))
        want_s, want_v = dp.brute_force(n, source, dest, cost, n_steps)
        got_s, got_v = dp.solve(n, source, dest, cost, n_steps)
        np.testing.assert_allclose(got_v, want_v, rtol=0, atol=1e-12)
        # Ties remain (the same edges around a cycle in another order); both sum in the same order.
        np.testing.assert_array_equal(got_s, want_s)


@pytest.mark.parametrize("seed", range(2))
def test_one_plan_for_many_costs_is_brute_force(seed):
    """dp.Plan (the edges' layout made once, as the gamma scan uses it) solving one graph with many
    costs, terminal values and horizons: brute force's successors and values, and the impact rules
    and tail_value as without the plan."""
    rng = np.random.default_rng(20 + seed)
    for _ in range(60):
        n, source, target, after, cost = random_graph(rng)
        dest = dp.effective_targets(target, after)
        plan = dp.Plan(n, source, dest, threads=int(rng.integers(1, 3)))
        for _ in range(4):
            c = cost + 0.5 * rng.integers(-4, 5, size=cost.size)
            n_steps = int(rng.integers(1, 5))
            want_s, want_v = dp.brute_force(n, source, dest, c, n_steps)
            got_s, got_v = dp.solve(n, source, dest, c, n_steps, plan=plan)
            np.testing.assert_array_equal(got_v, want_v)
            np.testing.assert_array_equal(got_s, want_s)
            terminal = np.where(rng.random(n) < 0.2, np.inf, 0.5 * rng.integers(0, 6, size=n))
            for a, b in zip(dp.solve(n, source, dest, c, n_steps, terminal=terminal, after_impact=after, plan=plan),
                            dp.solve(n, source, dest, c, n_steps, terminal=terminal, after_impact=after)):
                np.testing.assert_array_equal(a, b)
            np.testing.assert_array_equal(dp.tail_value(n, source, dest, c, n_steps, window=4, plan=plan),
                                          dp.tail_value(n, source, dest, c, n_steps, window=4))
    with pytest.raises(GraphBuildError, match="cost has shape"):
        plan.solve(np.zeros(source.size + 1), 2)
    with pytest.raises(GraphBuildError, match="waypoints"):
        dp.solve(n + 1, source, dest, cost, 2, plan=plan)


def test_solve_graph_fills_impact_waypoints():
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(200):
        n, source, target, after, cost = random_graph(rng)
        n_steps = int(rng.integers(1, 5))
        succ, value = dp.solve_graph(n, source, target, after, cost, n_steps)
        want_s, want_v = dp.brute_force(n, source, dp.effective_targets(target, after), cost, n_steps)
        impact = after >= 0
        np.testing.assert_array_equal(succ[~impact], want_s[~impact])
        np.testing.assert_array_equal(value[~impact], want_v[~impact])
        assert np.all(succ[impact] == -1)
        np.testing.assert_array_equal(value[impact], want_v[after[impact]])
        checked += int(impact.sum())
    assert checked > 50


def test_solve_with_after_impact_equals_solve_graph():
    rng = np.random.default_rng(8)
    for _ in range(50):
        n, source, target, after, cost = random_graph(rng)
        dest = dp.effective_targets(target, after)
        got = dp.solve(n, source, dest, cost, 3, after_impact=after)
        want = dp.solve_graph(n, source, target, after, cost, 3)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
    with pytest.raises(GraphBuildError, match="impact waypoint as dest"):
        dp.solve(2, [0], [1], [1.0], 3, after_impact=[-1, 0])


def test_successor_is_first_edge_of_an_optimal_path():
    """V_N(x) = cost[succ] + V_{N-1}(dest[succ]); following the successors (receding horizon) never beats V_N."""
    rng = np.random.default_rng(4)
    for _ in range(100):
        n, source, target, after, cost = random_graph(rng, n_max=8, e_max=30, integer=False, n_impact_max=0)
        dest = target
        n_steps = int(rng.integers(2, 8))
        succ, value = dp.solve(n, source, dest, cost, n_steps)
        _, value_prev = dp.solve(n, source, dest, cost, n_steps - 1)
        ok = succ >= 0
        np.testing.assert_allclose(cost[succ[ok]] + value_prev[dest[succ[ok]]], value[ok], atol=1e-12)
        assert np.all(np.isinf(value[~ok]))
        for w in np.flatnonzero(ok):
            x, total, steps = int(w), 0.0, 0
            while steps < n_steps and succ[x] >= 0:
                total += cost[succ[x]]
                x = int(dest[succ[x]])
                steps += 1
            if steps == n_steps:
                assert total >= value[w] - 1e-9


def test_receding_horizon_path_differs_from_optimal_path():
    """Documented semantics: following the successors is not the N-step optimal path in general."""
    # N = 2. From 0 the best 2-step path is 0 -> 1 -> 2 (cost 0); but from 1 the best 2-step path is
    # 1 -> 3 -> 3 (cost 1), since 1 -> 2 -> 4 costs 100. So the successor walk from 0 is 0 -> 1 -> 3.
    source = np.array([0, 1, 1, 2, 3, 4])
    dest = np.array([1, 2, 3, 4, 3, 4])
    cost = np.array([0.0, 0.0, 1.0, 100.0, 0.0, 0.0])
    succ, value = dp.solve(5, source, dest, cost, 2)
    np.testing.assert_array_equal((succ, value), dp.brute_force(5, source, dest, cost, 2))
    assert succ[0] == 0 and value[0] == 0.0
    assert succ[1] == 2 and value[1] == 1.0
    assert dp.follow(succ, dest, 0, 2) == [0, 1, 3]
    assert cost[succ[0]] + cost[succ[1]] == 1.0 > value[0]


def test_ties_take_the_lowest_edge_index():
    # From 1: edges 0 and 4 are duplicates; from 0: edges 1 and 3 are.
    source = np.array([1, 0, 0, 0, 1])
    dest = np.array([1, 1, 0, 1, 1])
    cost = np.array([1.0, 2.0, 3.0, 2.0, 1.0])
    succ, value = dp.solve(2, source, dest, cost, 3)
    np.testing.assert_array_equal((succ, value), dp.brute_force(2, source, dest, cost, 3))
    np.testing.assert_array_equal(succ, [1, 0])
    np.testing.assert_array_equal(value, [4.0, 3.0])
    reordered = dp.solve(2, source[::-1], dest[::-1], cost[::-1], 3)[0]
    np.testing.assert_array_equal(reordered, [1, 0])  # now edges 1 and 0 of the reversed list


def test_dead_ends_give_inf_and_minus_one():
    # 0 -> 1 -> 2, 2 has no edge; 3 -> 3 self-loop.
    source = np.array([0, 1, 3])
    dest = np.array([1, 2, 3])
    cost = np.array([1.0, 1.0, -1.0])
    succ, value = dp.solve(4, source, dest, cost, 1)
    np.testing.assert_array_equal(succ, [0, 1, -1, 2])
    np.testing.assert_array_equal(value, [1.0, 1.0, np.inf, -1.0])
    succ, value = dp.solve(4, source, dest, cost, 2)
    np.testing.assert_array_equal(succ, [0, -1, -1, 2])  # 0 -> 1 -> 2 has two edges; 1 -> 2 only one
    np.testing.assert_array_equal(value, [2.0, np.inf, np.inf, -2.0])
    succ, value = dp.solve(4, source, dest, cost, 3)
    np.testing.assert_array_equal(succ, [-1, -1, -1, 2])
    np.testing.assert_array_equal(value, [np.inf, np.inf, np.inf, -3.0])


def test_pieces_and_threads_do_not_change_the_result(monkeypatch):
    rng = np.random.default_rng(5)
    n, n_edges = 500, 20_000
    source = rng.integers(0, n - 3, n_edges)  # the last three waypoints have no edges
    dest = rng.integers(0, n, n_edges)
    cost = rng.integers(0, 3, n_edges) - 1.5 * rng.integers(0, 2, n_edges)  # many ties
    want = dp.solve(n, source, dest, cost, 30, threads=1)
    assert np.all(want[0][-3:] == -1) and np.all(np.isinf(want[1][-3:]))
    for chunk in (1, 37, 1000):
        monkeypatch.setattr(dp, "_CHUNK_EDGES", chunk)
        for threads in (1, 2, 5):
            got = dp.solve(n, source, dest, cost, 30, threads=threads)
            np.testing.assert_array_equal(got[0], want[0])
            np.testing.assert_array_equal(got[1], want[1])
    # and the pieces against exhaustive enumeration on small graphs
    monkeypatch.setattr(dp, "_CHUNK_EDGES", 3)
    for _ in range(100):
        n, source, target, after, cost = random_graph(rng)
        dest = dp.effective_targets(target, after)
        got = dp.solve(n, source, dest, cost, 4, threads=2)
        want = dp.brute_force(n, source, dest, cost, 4)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])


def test_solve_rejects_bad_input():
    with pytest.raises(GraphBuildError, match="dest out of range"):
        dp.solve(2, [0], [2], [1.0], 3)
    with pytest.raises(GraphBuildError, match="non-finite"):
        dp.solve(2, [0], [1], [np.nan], 3)
    with pytest.raises(GraphBuildError, match="n_steps"):
        dp.solve(2, [0], [1], [1.0], 0)
    with pytest.raises(GraphBuildError, match="leave impact waypoints"):
        dp.solve_graph(2, [1], [0], [-1, 0], [1.0], 3)
    with pytest.raises(GraphBuildError, match="land on impact waypoints"):
        dp.effective_targets([0], [1, 0])


def test_edge_costs_and_effective_targets():
    np.testing.assert_array_equal(dp.edge_costs([1.0, 2.0], [0.5, -1.0], 2.0), [0.0, 4.0])
    np.testing.assert_array_equal(dp.effective_targets([0, 1, 2, 3], [-1, -1, 0, 1]), [0, 1, 0, 1])


# ------------------------------------------------------------------------------------------------------
# Analysis on constructed graphs. Edge e is listed as (source, dest); successor picks edges.

def test_follow_and_settled_cycle():
    #        edge:  0       1       2       3       4       5
    edges = [(0, 1), (1, 2), (2, 3), (3, 1), (4, 5), (6, 6)]
    dest = np.array([d for _, d in edges])
    succ = np.array([0, 1, 2, 3, 4, -1, 5])  # 5 is a dead end
    assert dp.follow(succ, dest, 0, 6) == [0, 1, 2, 3, 1, 2, 3]
    assert dp.follow(succ, dest, 4, 10) == [4, 5]
    assert dp.settled_cycle(succ, dest, 0) == [1, 2, 3]
    assert dp.settled_cycle(succ, dest, 3) == [1, 2, 3]  # canonical rotation: smallest index first
    assert dp.settled_cycle(succ, dest, 6) == [6]
    assert dp.settled_cycle(succ, dest, 4) is None


def test_settled_cycle_passes_impacts():
    # Walking-like: a=0 -> b=1 -> c=2 (impact, lands on d=3) -> e=4 -> f=5 (impact, lands on a=0).
    after = np.array([-1, -1, 3, -1, -1, 0])
    target = np.array([1, 2, 4, 5])  # edges a->b, b->c, d->e, e->f
    dest = dp.effective_targets(target, after)
    succ = np.array([0, 1, -1, 2, 3, -1])
    assert dp.settled_cycle(succ, dest, 0, after_impact=after) == [0, 1, 3, 4]
    assert dp.settled_cycle(succ, dest, 2, after_impact=after) == [0, 1, 3, 4]
    assert dp.follow(succ, dest, 5, 3, after_impact=after) == [5, 0, 1, 3]
    assert dp.settled_cycle(succ, dest, 2) is None  # without after_impact, an impact waypoint stops


def test_entries_on_a_constructed_graph():
    # Cycle A = (5, 6) entered from 7 via 8; cycle B = (2,) self-loop entered from 0 via 1; 3 -> 4 dead end.
    nxt = {0: 1, 1: 2, 2: 2, 3: 4, 4: None, 5: 6, 6: 5, 7: 8, 8: 6, 9: 7}
    dest = np.array([nxt[w] for w in range(10) if nxt[w] is not None])
    succ = np.full(10, -1)
    e = 0
    for w in range(10):
        if nxt[w] is not None:
            succ[w] = e
            e += 1
    res = dp.entries(succ, dest)
    assert res.cycles == ((2,), (5, 6))
    np.testing.assert_array_equal(res.cycle_of, [0, 0, 0, -1, -1, 1, 1, 1, 1, 1])
    np.testing.assert_array_equal(res.entry, [2, 2, 2, -1, -1, 5, 6, 6, 6, 6])
    np.testing.assert_array_equal(res.steps, [2, 1, 0, -1, -1, 0, 0, 2, 1, 3])


def test_entries_agree_with_settled_cycle_and_follow_on_random_functions():
    rng = np.random.default_rng(7)
    for _ in range(100):
        n = int(rng.integers(1, 30))
        nxt = rng.integers(-1, n, n)  # -1: dead end
        succ = np.where(nxt >= 0, np.arange(n), -1)
        dest = np.where(nxt >= 0, nxt, 0)
        res = dp.entries(succ, dest)
        for w in range(n):
            cyc = dp.settled_cycle(succ, dest, w)
            if cyc is None:
                assert res.cycle_of[w] == -1 and res.entry[w] == -1
                continue
            assert list(res.cycles[res.cycle_of[w]]) == cyc
            path = dp.follow(succ, dest, w, res.steps[w])
            assert path[-1] == res.entry[w]
            assert all(p not in cyc for p in path[:-1])


def test_check_connectivity_passes_on_a_good_graph():
    after = np.array([-1, -1, 3, -1, -1, 0, -1])  # 6 = stand-still waypoint
    source = np.array([0, 1, 3, 4, 6, 6, 0])
    target = np.array([1, 2, 4, 5, 6, 0, 6])
    dest = dp.effective_targets(target, after)
    dp.check_connectivity(7, source, dest, after_impact=after, cycle=[0, 1, 3, 4])
    dp.check_connectivity(7, source, dest, after_impact=after, cycle=[6])
    dp.check_connectivity(7, source, dest, after_impact=after)


def test_check_connectivity_names_the_bad_waypoints():
    names = ["a1", "b1", "c1", "d1", "e1", "f1", "a0", "x"]
    after = np.array([-1, -1, 3, -1, -1, 0, -1, -1])
    # e1 has no outgoing edge; x only loops on itself, so it cannot reach the cycle.
    source = np.array([0, 1, 3, 6, 7, 0])
    target = np.array([1, 2, 4, 0, 7, 6])
    dest = dp.effective_targets(target, after)
    with pytest.raises(GraphBuildError) as info:
        dp.check_connectivity(8, source, dest, after_impact=after, cycle=[0, 1, 3, 4], names=names)
    msg = str(info.value)
    assert "without an outgoing edge: e1" in msg
    assert "without a path into the cycle [a1, b1, d1, e1]: x" in msg
    assert "no edge e1 -> a1" in msg
    assert info.value.no_outgoing == (4,)
    assert info.value.unreachable == (7,)  # a0 reaches the cycle through a0 -> a1


def test_check_connectivity_flags_impact_sources_and_raw_targets():
    after = np.array([-1, 0])
    with pytest.raises(GraphBuildError, match="impact waypoints with outgoing edges: 1"):
        dp.check_connectivity(2, [0, 1], [0, 0], after_impact=after)
    with pytest.raises(GraphBuildError, match="dest is an impact waypoint"):
        dp.check_connectivity(2, [0], [1], after_impact=after)


def test_terminal_value_equals_brute_force():
    rng = np.random.default_rng(7)
    for _ in range(200):
        n = int(rng.integers(2, 6))
        E = int(rng.integers(n, 3 * n))
        src = rng.integers(0, n, E)
        dst = rng.integers(0, n, E)
        cost = rng.integers(-5, 10, E).astype(float)
        term = rng.integers(0, 20, n).astype(float)
        N = int(rng.integers(1, 5))
        s1, v1 = dp.solve(n, src, dst, cost, N, terminal=term)
        s2, v2 = dp.brute_force(n, src, dst, cost, N, terminal=term)
        np.testing.assert_array_equal(s1, s2)
        np.testing.assert_array_equal(v1, v2)


def test_tail_value_removes_the_horizon_parity_artifact():
    # Waypoint 0 stands (self-loop cost 10); walking alternates 1 -> 2 (cost 18) and 2 -> 1 (cost -2),
    # 8 per edge on average, so walking is better. With V_0 = 0 an even horizon pays one more
    # stand to end on the cheap edge, and the first edge from 0 is the self-loop: never walks.
    src = np.array([0, 0, 1, 2])
    dst = np.array([0, 1, 2, 1])
    cost = np.array([10.0, 18.0, 18.0, -2.0])
    succ, _ = dp.solve(3, src, dst, cost, 100)
    assert succ[0] == 0  # the artifact, as the paper's recursion has it
    tail = dp.tail_value(3, src, dst, cost, 100)
    for N in (99, 100, 101, 102):
        succ, _ = dp.solve(3, src, dst, cost, N, terminal=tail)
        assert succ[0] == 1, N
