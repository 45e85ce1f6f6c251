"""runtime.Model: the public contract, input checks, and refusing missing or stale libraries."""
from __future__ import annotations

import io
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from contract.layouts import IMPACT_MARGINS, STANCE_MARGINS
import runtime
from runtime import InputError, LibraryMismatch, LibraryMissing
from contract import manifest as mf

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def m():
    import codegen  # the tests may use the build stage; the runtime itself never does
    codegen.build(output=io.StringIO())  # a no-op when `make test` built it already
    return runtime.load_model()


@pytest.fixture(scope="module")
def sym():
    from model import functions as mfn
    return mfn.by_name("ldl")


@pytest.fixture
def rng():
    return np.random.default_rng(2024)


@pytest.fixture
def copied_build(m, tmp_path):
    d = tmp_path / "build"
    d.mkdir()
    for name in (mf.LIBRARY_NAME, mf.MANIFEST_NAME):
        shutil.copy2(m.build_dir / name, d / name)
    return d


def state(rng):
    return rng.uniform(-0.5, 0.5, 5), rng.uniform(-0.5, 0.5, 5), rng.uniform(-50, 50, 5)


def np_(dm):
    a = np.array(dm, dtype=float)
    return a.item() if a.size == 1 else a.reshape(a.shape[0]) if a.shape[1] == 1 else a


# ---- parameters -----------------------------------------------------------------------------

def test_params_and_layout(m):
    from model.params import LAYOUT, Params
    assert m.param_layout == LAYOUT
    np.testing.assert_array_equal(m.params, Params().vector())
    p = m.params
    p[0] = -1.0
    assert m.params[0] == 20.0  # a copy


def test_make_params(m):
    from model.params import Params
    p = m.make_params(m_thigh=11.0, l_shank_r=0.42, g=9.8)
    want = Params.from_fields(m_thigh=11.0, l_shank_r=0.42, g=9.8).vector()
    np.testing.assert_array_equal(p, want)
    i = m.param_layout.index
    assert p[i("m_thigh_l")] == p[i("m_thigh_r")] == 11.0 and p[i("l_shank_l")] == 0.4
    with pytest.raises(InputError, match="unknown parameter field 'm_tigh'"):
        m.make_params(m_tigh=3.0)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(InputError, match="'l_body' must be finite and positive"):
            m.make_params(l_body=bad)
    with pytest.raises(InputError, match="'w_toe' must be a number"):
        m.make_params(w_toe="wide")


# ---- the methods against the symbolic functions and against each other ----------------------

@pytest.mark.parametrize("mode", ["L", "R"])
def test_mode_methods(m, sym, rng, mode):
    p = m.make_params(m_body=21.0, l_thigh_l=0.41)
    for _ in range(5):
        q, v, u = state(rng)
        F, G = m.F(mode, q, p), m.G(mode, q, v, p)
        assert F.shape == (5, 5) and G.shape == (5,)
        np.testing.assert_allclose(F, np_(sym["F_" + mode](q, p)), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(G, np_(sym["G_" + mode](q, v, p)), rtol=1e-12, atol=1e-10)
        vdot, lam = m.forward(mode, q, v, u, p)
        assert vdot.shape == (5,) and lam.shape == (2,)
        np.testing.assert_allclose(vdot, F @ u + G, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(m.ground_force(mode, q, v, u, p), lam, rtol=1e-12, atol=1e-10)
        u_hat = rng.uniform(-5, 5, 5)
        u_I = m.inverse_dynamics(mode, q, v, u_hat, p)
        assert u_I.shape == (5,)
        np.testing.assert_allclose(F @ u_I + G, u_hat, rtol=1e-9, atol=1e-9)
        kin, pot = m.energy(mode, q, v, p)
        assert isinstance(kin, float) and isinstance(pot, float) and kin >= 0
        k2, p2 = (np_(x) for x in sym["energy_" + mode](q, v, p))
        assert kin == pytest.approx(k2, rel=1e-12) and pot == pytest.approx(p2, rel=1e-12)
        margins = m.stance_margins(mode, q, v, u, p)
        assert margins.shape == (len(STANCE_MARGINS),)
        assert margins[STANCE_MARGINS.lambda_y] == pytest.approx(lam[1], rel=1e-12)
        xs, xf = rng.uniform(-0.5, 0.5, (2, 10))
        J = m.jstar(mode, xs, xf, 0.4, params=p)
        assert isinstance(J, float)
        assert J == pytest.approx(np_(sym["jstar_" + mode](xs, xf, 0.4, np.eye(5), p)), rel=1e-12)
        R = np.diag([1.0, 2.0, 3.0, 4.0, 5.0])
        assert m.jstar(mode, xs, xf, 0.4, R, p) == pytest.approx(
            np_(sym["jstar_" + mode](xs, xf, 0.4, R, p)), rel=1e-12)
        x = rng.uniform(-0.5, 0.5, 10)
        uc = m.control(mode, x, xs, xf, 0.4, 0.1, p)
        np.testing.assert_allclose(uc, np_(sym["control_" + mode](x, xs, xf, 0.4, 0.1, p)), rtol=1e-12,
                                   atol=1e-10)


@pytest.mark.parametrize("event", ["LR", "RL"])
def test_event_methods(m, sym, rng, event):
    for _ in range(5):
        q, v, _ = state(rng)
        H = m.H(event, q)
        assert H.shape == (5, 5)
        np.testing.assert_allclose(H, np_(sym["H_" + event](q, m.params)), rtol=1e-12, atol=1e-12)
        v_plus, impulse = m.impact(event, q, v)
        assert v_plus.shape == (5,) and impulse.shape == (2,)
        np.testing.assert_allclose(v_plus, H @ v, rtol=1e-9, atol=1e-12)
        mg = m.impact_margins(event, q, v)
        assert mg.shape == (len(IMPACT_MARGINS),)
        assert mg[IMPACT_MARGINS.impulse_y] == pytest.approx(impulse[1], rel=1e-12)


def test_kinematics_and_trajectory(m, sym, rng):
    q, v, _ = state(rng)
    feet = m.feet(q)
    assert feet.shape == (2, 2)
    np.testing.assert_allclose(feet, np_(sym["feet"](q, m.params)), rtol=1e-12, atol=1e-15)
    # Straight legs hanging from an upright body: both ankles straight below the hip.
    down = m.feet(np.zeros(5))
    np.testing.assert_allclose(down, [[0.0, -0.8], [0.0, -0.8]], atol=1e-15)
    fv = m.feet_velocity(q, v)
    assert fv.shape == (2, 2)
    eps = 1e-6  # d/dt feet(q + t v) at t = 0
    np.testing.assert_allclose(fv, (m.feet(q + eps * v) - m.feet(q - eps * v)) / (2 * eps), atol=1e-8)
    xs, xf = rng.uniform(-0.5, 0.5, (2, 10))
    q0, v0, uh = m.trajectory(xs, xf, 0.5, 0.0)
    assert q0.shape == v0.shape == uh.shape == (5,)
    np.testing.assert_allclose(np.r_[q0, v0], xs, atol=1e-12)
    q1, v1, _ = m.trajectory(xs, xf, 0.5, 0.5)
    np.testing.assert_allclose(np.r_[q1, v1], xf, atol=1e-12)


def test_check_false_gives_the_same(m, rng):
    q, v, u = state(rng)
    xs, xf = rng.uniform(-0.5, 0.5, (2, 10))
    np.testing.assert_array_equal(m.F("L", q), m.F("L", q, check=False))
    np.testing.assert_array_equal(m.G("R", q, v), m.G("R", q, v, check=False))
    np.testing.assert_array_equal(m.inverse_dynamics("L", q, v, u),
                                  m.inverse_dynamics("L", q, v, u, check=False))
    assert m.jstar("R", xs, xf, 0.3) == m.jstar("R", xs, xf, 0.3, check=False)
    for a, b in zip(m.trajectory(xs, xf, 0.3, 0.1), m.trajectory(xs, xf, 0.3, 0.1, check=False)):
        np.testing.assert_array_equal(a, b)


def test_results_are_copies(m, rng):
    q, v, _ = state(rng)
    F1 = m.F("L", q)
    F1[:] = 0.0
    assert np.abs(m.F("L", q)).max() > 0
    a = m.G("L", q, v)
    b = m.G("L", -q, v)
    assert not np.array_equal(a, b)  # the first result was not overwritten by the second call


def test_inputs_accept_lists_and_ints(m, rng):
    q, v, _ = state(rng)
    np.testing.assert_array_equal(m.F("L", list(q)), m.F("L", q))
    np.testing.assert_array_equal(m.feet([0, 0, 0, 0, 0]), m.feet(np.zeros(5)))
    xs, xf = rng.uniform(-0.5, 0.5, (2, 10))
    assert m.jstar("L", xs, xf, np.float64(0.4)) == m.jstar("L", xs, xf, 0.4) == m.jstar("L", xs, xf,
                                                                                        np.array([0.4]))


def test_raw_function(m, rng):
    q, v, _ = state(rng)
    f = m.function("FG_L")
    assert f.in_names == ("q", "v", "p") and f.out_names == ("F", "G")
    F, G = f(q, v, m.params)
    np.testing.assert_array_equal(F, m.F("L", q))
    np.testing.assert_array_equal(G, m.G("L", q, v))
    with pytest.raises(InputError, match="unknown function 'F_X'"):
        m.function("F_X")


def test_a_call_on_a_callers_arrays(m, rng):
    """CFunction.on_buffers: the function reads and writes the caller's arrays in place (a second
    call sees what was written into them since), and refuses arrays it could not call on."""
    q, v, _ = state(rng)
    f = m.function("FG_L")
    arrays = dict(q=q.copy(), v=v.copy(), p=m.params.copy(), F=np.zeros(25), G=np.zeros(5))
    call = f.on_buffers(**arrays)
    call()
    F, G = f(q, v, m.params)
    np.testing.assert_array_equal(arrays["F"].reshape(5, 5, order="F"), F)
    np.testing.assert_array_equal(arrays["G"], G)
    arrays["v"][...] = 0.0
    call()
    np.testing.assert_array_equal(arrays["G"], f(q, np.zeros(5), m.params)[1])
    with pytest.raises(InputError, match=r"FG_L.on_buffers: missing v \(it takes q, v, p, F, G\)"):
        f.on_buffers(**{k: a for k, a in arrays.items() if k != "v"})
    with pytest.raises(InputError, match="no input or output u"):
        f.on_buffers(**arrays, u=np.zeros(5))
    with pytest.raises(InputError, match="G must be a C-contiguous float64 array of 5 entries"):
        f.on_buffers(**dict(arrays, G=np.zeros(4)))
    with pytest.raises(InputError, match="q must be a C-contiguous float64"):
        f.on_buffers(**dict(arrays, q=np.zeros(10)[::2]))


def test_batch(m, rng):
    n = 6
    q = rng.uniform(-0.5, 0.5, (n, 5))
    v = rng.uniform(-0.5, 0.5, (n, 5))
    F, G = m.batch("FG_R", q=q, v=v)
    assert F.shape == (n, 5, 5) and G.shape == (n, 5)
    for k in range(n):
        np.testing.assert_array_equal(F[k], m.F("R", q[k]))
        np.testing.assert_array_equal(G[k], m.G("R", q[k], v[k]))
    # A stack of non-symmetric matrices R goes in column-major correctly.
    R = rng.uniform(0.5, 2.0, (n, 5, 5))
    xs, xf = rng.uniform(-0.5, 0.5, (2, n, 10))
    J, = m.batch("jstar_L", xs=xs, xf=xf[0], h=0.4, R=R)
    assert J.shape == (n,)
    for k in range(n):
        assert J[k] == m.jstar("L", xs[k], xf[0], 0.4, R[k])
    # Everything broadcast: n = 1.
    H, = m.batch("H_LR", q=q[0])
    np.testing.assert_array_equal(H, m.H("LR", q[0])[None])
    p = np.array([m.make_params(m_body=x) for x in (18.0, 20.0, 22.0)])
    lam, = m.batch("ground_force_L", q=q[0], v=v[0], u=np.ones(5), p=p)
    assert lam.shape == (3, 2) and not np.allclose(lam[0], lam[2])
    np.testing.assert_array_equal(lam[1], m.ground_force("L", q[0], v[0], np.ones(5)))


def test_batch_bad_inputs(m, rng):
    q = rng.uniform(-0.5, 0.5, (4, 5))
    with pytest.raises(InputError, match="has 3 rows, another input has 4"):
        m.batch("G_L", q=q, v=q[:3])
    with pytest.raises(InputError, match=r"'q' must have shape \(5,\) .* got \(4, 4\)"):
        m.batch("F_L", q=q[:, :4])
    with pytest.raises(InputError, match="missing: v"):
        m.batch("G_L", q=q)
    with pytest.raises(InputError, match="unknown: w"):
        m.batch("F_L", q=q, w=q)
    q[2, 1] = np.nan
    with pytest.raises(InputError, match="'q' must be finite"):
        m.batch("F_L", q=q)


# ---- input checks ---------------------------------------------------------------------------

def test_bad_inputs(m, rng):
    q, v, u = state(rng)
    with pytest.raises(InputError, match=r"q must have shape \(5,\), got shape \(4,\)"):
        m.F("L", q[:4])
    with pytest.raises(InputError, match=r"v must have shape \(5,\), got shape \(5, 1\)"):
        m.G("L", q, v[:, None])
    with pytest.raises(InputError, match="mode must be one of 'L', 'R', got 'S'"):
        m.G("S", q, v)
    with pytest.raises(InputError, match="event must be one of 'LR', 'RL', got 'LL'"):
        m.H("LL", q)
    with pytest.raises(InputError, match="event must be one of"):
        m.impact("L", q, v)
    bad = q.copy()
    bad[3] = np.nan
    with pytest.raises(InputError, match="input 'q' must be finite, got .*nan"):
        m.F("R", bad)
    vi = v.copy()
    vi[0] = np.inf
    with pytest.raises(InputError, match="input 'v' must be finite"):
        m.forward("L", q, vi, u)
    with pytest.raises(InputError, match="input 'h' must be finite"):
        m.jstar("L", np.zeros(10), np.zeros(10), float("nan"))
    with pytest.raises(InputError, match=r"R must have shape \(5, 5\)"):
        m.jstar("L", np.zeros(10), np.zeros(10), 0.4, R=np.eye(4))
    with pytest.raises(InputError, match=r"params must have shape \(13,\)"):
        m.F("L", q, params=np.ones(12))
    p = m.params
    p[2] = -1.0
    with pytest.raises(InputError, match="params must be positive and finite; bad: m_thigh_l=-1.0"):
        m.F("L", q, params=p)
    p[2] = np.nan
    with pytest.raises(InputError, match="bad: m_thigh_l=nan"):
        m.F("L", q, params=p)
    with pytest.raises(InputError, match="real numbers"):
        m.F("L", np.array(["a"] * 5))
    with pytest.raises(InputError, match="real numbers"):
        m.F("L", q + 1j)
    # After a refused call the buffers hold the bad values; the next good call must not care.
    np.testing.assert_array_equal(m.F("R", q), m.F("R", q, check=False))


# ---- refusing missing and stale libraries ---------------------------------------------------

def test_missing_library(tmp_path, monkeypatch):
    with pytest.raises(LibraryMissing, match="make codegen") as info:
        runtime.load_model(tmp_path)
    assert isinstance(info.value, FileNotFoundError) and str(tmp_path) in str(info.value)
    monkeypatch.setenv("GBMPC_BUILD", str(tmp_path / "elsewhere"))
    with pytest.raises(LibraryMissing, match="elsewhere.*make codegen"):
        runtime.load_model()


def test_build_dir_from_environment(copied_build, monkeypatch):
    monkeypatch.setenv("GBMPC_BUILD", str(copied_build))
    assert runtime.load_model().build_dir == copied_build


def _edit_manifest(d, fn):
    path = d / mf.MANIFEST_NAME
    data = json.loads(path.read_text())
    fn(data)
    path.write_text(json.dumps(data))


def test_other_layouts_are_refused(copied_build):
    """A library generated with another feedback layout (or margins, contact limits) than this
    runtime's contract would have its inputs read at the wrong entries: refused."""
    _edit_manifest(copied_build, lambda d: d["layouts"]["vectors"]["feedback"].reverse())
    with pytest.raises(LibraryMismatch, match="other layouts.*make codegen"):
        runtime.load_model(copied_build)


def test_tampered_library_bytes(copied_build):
    lib = copied_build / mf.LIBRARY_NAME
    data = bytearray(lib.read_bytes())
    data[len(data) // 2] ^= 0xFF
    lib.write_bytes(bytes(data))
    with pytest.raises(LibraryMismatch, match="sha256 differs.*make codegen"):
        runtime.load_model(copied_build)


def test_edited_manifest_library_hash(copied_build):
    _edit_manifest(copied_build, lambda d: d.update(library_sha256="ab" * 32))
    with pytest.raises(LibraryMismatch, match="sha256 differs.*make codegen"):
        runtime.load_model(copied_build)


def test_source_hash_mismatch(copied_build):
    _edit_manifest(copied_build, lambda d: d.update(source_hash="cd" * 32))
    with pytest.raises(LibraryMismatch, match="built from other sources.*make codegen"):
        runtime.load_model(copied_build)


def test_edited_source_is_detected(m, copied_build, tmp_path):
    """Sources next to the runtime that differ from those the library was built from."""
    root = tmp_path / "repo"
    for d in ("model", "codegen", "contract"):
        shutil.copytree(REPO / d, root / d, ignore=shutil.ignore_patterns("__pycache__"))
    assert runtime.load_model(copied_build, source_root=root).manifest_hash == m.manifest_hash
    # A test-only module is not what the library is generated from: editing it refuses nothing.
    with open(root / "model" / "pinned.py", "a") as fh:
        fh.write("\n# a comment in the tests' second derivation\n")
    assert runtime.load_model(copied_build, source_root=root).manifest_hash == m.manifest_hash
    for edited in ("model/params.py", "contract/layouts.py"):
        shutil.copy(REPO / edited, root / edited)
        with open(root / edited, "a") as fh:
            fh.write("\n# a changed model\n")
        with pytest.raises(LibraryMismatch, match="built from other sources.*make codegen"):
            runtime.load_model(copied_build, source_root=root)
        shutil.copy(REPO / edited, root / edited)
    # Without the sources (an installed runtime) there is nothing to compare with.
    assert runtime.load_model(copied_build, source_root=tmp_path / "none").manifest_hash == m.manifest_hash


def test_unknown_schema(copied_build):
    _edit_manifest(copied_build, lambda d: d.update(schema_version=99))
    with pytest.raises(LibraryMismatch, match="schema version 99.*make codegen"):
        runtime.load_model(copied_build)


def test_missing_or_reshaped_function(copied_build, tmp_path):
    other = tmp_path / "other"
    shutil.copytree(copied_build, other)
    _edit_manifest(copied_build, lambda d: d.update(
        functions=[f for f in d["functions"] if f["name"] != "jstar_R"]))
    with pytest.raises(LibraryMismatch, match="no function 'jstar_R'.*make codegen"):
        runtime.load_model(copied_build)

    def reshape(d):
        for f in d["functions"]:
            if f["name"] == "G_L":
                f["outputs"][0]["shape"] = [6, 1]
    _edit_manifest(other, reshape)
    with pytest.raises(LibraryMismatch, match="'G_L' has inputs/outputs.*make codegen"):
        runtime.load_model(other)


def test_unreadable_manifest(copied_build):
    (copied_build / mf.MANIFEST_NAME).write_text("{not json")
    with pytest.raises(LibraryMismatch, match="manifest unreadable.*make codegen"):
        runtime.load_model(copied_build)


# ---- the runtime's own imports --------------------------------------------------------------

def test_runtime_imports_no_build_stage(m):
    code = ("import sys, runtime\n"
            "m = runtime.load_model()\n"
            "m.F('L', [0.1] * 5); m.batch('F_R', q=[[0.1] * 5] * 3)\n"
            "bad = [k for k in sys.modules if k.split('.')[0] in ('casadi', 'model', 'codegen', 'graphbuild')]\n"
            "assert not bad, bad\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 0, proc.stderr


def test_runtime_sources_import_no_build_stage():
    pattern = re.compile(r"^\s*(import|from)\s+(casadi|model|codegen|graphbuild)\b", re.M)
    files = sorted((REPO / "runtime").rglob("*.py"))
    assert files
    for f in files:
        assert not pattern.search(f.read_text()), f"{f} imports a build stage"


def test_library_for_another_cpu_is_refused(copied_build, monkeypatch):
    """A library built for x86-64-v3 on a CPU without AVX2 would die on its first instruction:
    refused before it is loaded, naming both ways to rebuild."""
    from contract import isa
    _edit_manifest(copied_build, lambda d: d.update(isa=isa.V3))
    monkeypatch.setattr(isa, "cpu_features", lambda cpuinfo=isa.CPUINFO: frozenset({"sse2", "avx"}))
    with pytest.raises(LibraryMismatch, match="built for x86-64-v3.*lacks avx2, bmi1.*make codegen.*"
                                              "GBMPC_ISA=baseline make codegen"):
        runtime.load_model(copied_build)
    monkeypatch.setattr(isa, "cpu_features", lambda cpuinfo=isa.CPUINFO: frozenset(isa.FEATURES[isa.V3]))
    assert runtime.load_model(copied_build).manifest["isa"] == isa.V3
    _edit_manifest(copied_build, lambda d: d.update(isa="x86-64-v9"))
    with pytest.raises(LibraryMismatch, match="unknown instruction set 'x86-64-v9'.*make codegen"):
        runtime.load_model(copied_build)


def test_pool_keeps_given_back_objects_per_kind_and_owner():
    """runtime.core.pool.Pool: at most `keep` per kind, never one object twice, the last given back
    first, only objects that fit, and an owner's objects go with it."""
    import gc
    import weakref

    from runtime.core.pool import Pool

    class Owner:
        pass

    pool, built = Pool(keep=2), []

    def build():
        built.append(object())
        return built[-1]

    a, b, c = build(), build(), build()
    for obj in (a, a, b, c):
        pool.give_back("k", obj)
    assert pool.free("k") == [a, b]   # a once, c over the limit
    assert pool.take("k", build) is b and pool.take("k", build, fits=lambda o: o is not a) is not a
    assert len(built) == 4 and pool.free("k") == []   # a did not fit: dropped, a new one built
    owner = Owner()
    pool.give_back("k", c, owner=owner)
    assert pool.free("k") == [] and pool.free("k", owner=owner) == [c]
    ref = weakref.ref(owner)
    del owner
    gc.collect()
    assert ref() is None and not pool._owned
