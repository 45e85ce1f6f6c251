"""The estimator's linearizations on a second thread (runtime/sim/worker.py, codegen/batch.c
gbmpc_worker_*): the same runs bit for bit as in line, whatever the queue's size, in a forked child
too; a failure the queue reports is raised where the estimate is read."""
import ctypes
import multiprocessing
import threading

import numpy as np
import pytest

import runtime
from runtime.core.errors import EvaluationError
from runtime.sim import worker
from runtime.sim.simulator import Simulator, prepare, sim_config

CASES = {
    "level2-model-error": dict(law="level2", model_error=0.03, seed=1),
    "level3-noise": dict(law="level3", noise=0.05, seed=4),
    "level2-push": dict(law="level2", pushes=(runtime.Push(2.0, 15.0),), noise=0.01, seed=2),
    "level2-fall": dict(law="level2", model_error=0.10, model_error_legs="apart", friction_limit=0.25, seed=0),
}


@pytest.fixture
def two_cpus(monkeypatch):
    """The thread is used on any machine the tests run on (it needs two CPUs to be worth it)."""
    monkeypatch.setattr(worker, "cpus", lambda: 2)
    monkeypatch.setattr(worker, "enabled", True)


def _run(model, graphs, kw):
    m, g, sc = prepare(model, graphs, None, sim_config(**kw))
    sim = Simulator(m, g, sc, sim_config(**kw))
    return sim.run(), sim


def _jobs(model, sim):
    return int(model.worker_jobs_driver(sim._worker, ctypes.c_int(0))) if sim._worker is not None else 0


def _assert_same(a, b):
    (r0, s0), (r1, s1) = a, b
    for f in ("t", "x", "u", "lam", "margins", "mode", "hip", "ankles"):
        assert np.array_equal(np.asarray(getattr(r0, f)), np.asarray(getattr(r1, f))), f
    for f in ("events", "segments", "waypoints", "phases", "failure"):
        assert repr(getattr(r0, f)) == repr(getattr(r1, f)), f
    assert s0.ctrl.history == s1.ctrl.history
    e0, e1 = s0.ctrl.estimator, s1.ctrl.estimator
    assert e0.n_samples == e1.n_samples > 0
    assert np.array_equal(e0.theta, e1.theta)
    for x, y in zip(e0.information(), e1.information()):
        assert np.array_equal(x, y)
    assert e0.residual_rms() == e1.residual_rms()
    assert np.array_equal(e0._qva, e1._qva) and np.array_equal(e0._HBi, e1._HBi)


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_thread_gives_the_in_line_run(model, graphs, case, two_cpus):
    with worker.threads_off():
        ref = _run(model, graphs, CASES[case])
    assert ref[1]._worker is None
    run = _run(model, graphs, CASES[case])
    before = _jobs(model, run[1])
    assert run[1]._worker is not None
    _assert_same(ref, run)
    again = _run(model, graphs, CASES[case])   # the same thread again, from where it stood
    assert again[1]._worker.value == run[1]._worker.value and _jobs(model, again[1]) > before > 0
    _assert_same(ref, again)


def test_a_small_queue_runs_large_blocks_in_line_after_it(model, graphs, two_cpus, monkeypatch):
    """A queue of one block of at most 9 samples: most blocks (10 samples) run in line once the queue is
    empty, the others wait for the one before. The same run; the thread of another Python thread is its own."""
    kw = CASES["level2-model-error"]
    with worker.threads_off():
        ref = _run(model, graphs, kw)
    monkeypatch.setattr(worker, "JOBS", 1)
    monkeypatch.setattr(worker, "ROWS", 9)
    monkeypatch.setattr(model, "_estimator_threads", {}, raising=False)   # new workers (a thread's id is reused)
    out = {}

    def go():
        try:
            out["run"] = _run(model, graphs, kw)
        except BaseException as exc:   # pragma: no cover - reported below
            out["error"] = exc

    th = threading.Thread(target=go)
    th.start()
    th.join(120)
    assert not th.is_alive() and "error" not in out, out.get("error")
    run = out["run"]
    assert 0 < _jobs(model, run[1]) and run[1]._worker.value != worker.estimator_thread(model, 1).value
    _assert_same(ref, run)


def test_with_no_thread_the_caller_runs_the_queue_when_it_waits(model, graphs, two_cpus, monkeypatch):
    """A worker the machine gives no CPU delays nothing but itself: without its thread (START
    False) the simulating thread runs every queued block itself, when the queue is full or it waits
    for it, in order. The same run."""
    kw = CASES["level3-noise"]
    with worker.threads_off():
        ref = _run(model, graphs, kw)
    monkeypatch.setattr(worker, "START", False)
    monkeypatch.setattr(worker, "JOBS", 2)
    monkeypatch.setattr(model, "_estimator_threads", {}, raising=False)
    out = {}
    th = threading.Thread(target=lambda: out.update(run=_run(model, graphs, kw)))   # a worker of its own
    th.start()
    th.join(120)
    run = out["run"]
    queued, by_caller = (int(model.worker_jobs_driver(run[1]._worker, ctypes.c_int(i))) for i in (0, 1))
    assert queued == by_caller > 100
    _assert_same(ref, run)


def _child(q, model, graphs):
    """In the forked child: the parent's model, whose thread this process does not have."""
    r, sim = _run(model, graphs, CASES["level2-model-error"])
    q.put((sim._worker is not None, sim.ctrl.estimator.theta.tolist(), r.x[-1].tolist()))


def test_a_forked_child_starts_its_own_thread(model, graphs, two_cpus):
    r, sim = _run(model, graphs, CASES["level2-model-error"])   # this process' thread exists
    assert sim._worker is not None
    ctx = multiprocessing.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_child, args=(q, model, graphs))   # a fork: nothing pickled
    p.start()
    used, theta, x_end = q.get(timeout=120)
    p.join(30)
    assert p.exitcode == 0 and used
    assert theta == sim.ctrl.estimator.theta.tolist() and x_end == r.x[-1].tolist()


def test_a_failure_the_queue_reports_is_raised_where_the_estimate_is_read(model, graphs, two_cpus, monkeypatch):
    _, sim = _run(model, graphs, CASES["level2-model-error"])
    est = sim.ctrl.estimator
    assert est._in_flight is None   # the run's end waited for its queue
    monkeypatch.setattr(model, "worker_wait_driver", lambda w: 3)
    est._in_flight = sim._worker
    est.release()   # the run's end: no raise
    with pytest.raises(EvaluationError, match="evaluation 2 of a queued block failed"):
        est.estimate()
    monkeypatch.undo()
    assert np.isfinite(est.estimate()).all()   # reported once


def test_sweeps_runs_take_no_thread(model, graphs, default_build, two_cpus, monkeypatch):
    """A sweep's processes already take every core (runtime.analysis.sweep.run_task)."""
    from runtime.analysis import sweep
    made = []
    real = worker.estimator_thread
    monkeypatch.setattr(worker, "estimator_thread", lambda *a: made.append(worker.enabled) or real(*a))
    out = sweep.run_task(sweep.Task("noise", 0.01, 0, "level2", None, str(default_build[1]), sweep.FRICTION_LIMIT,
                                    None, 1.0))
    assert out["success"] and made == [False] and worker.enabled
