"""codegen: the compiled library against the symbolic CasADi Functions, the batch driver, the
rebuild logic, compiler errors, and the two linear solvers."""
from __future__ import annotations

import io
import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import codegen
from codegen.library import default_build_dir
from model import functions as mfn
from model.params import LAYOUT, Params
from runtime import load_model
from contract import manifest as mf
from contract import layouts
from contract.layouts import Feedback, LateRule

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def lib():
    """The repo's build (make test builds it first; this is a no-op then)."""
    codegen.build(default_build_dir(), output=io.StringIO())
    return load_model()


@pytest.fixture(scope="module")
def symbolic():
    return mfn.by_name("ldl")


@pytest.fixture(scope="module")
def qr_build(tmp_path_factory):
    """The qr variant built into its own folder, then checked for rebuild behaviour (test below)."""
    d = tmp_path_factory.mktemp("qr")
    out = io.StringIO()
    first = codegen.build(d, solver="qr", output=out)
    return d, first, out


def params_sets():
    nominal = np.array(Params().vector())
    rng = np.random.default_rng(3)
    perturbed = nominal * (1 + rng.uniform(-0.03, 0.03, nominal.size))
    return {"nominal": nominal, "perturbed": perturbed}


def random_inputs(f, rng, p, symbolic=None):
    """Inputs for any of the generated functions, by name, in plausible ranges
    (sized by the input shapes); a tick's seg from its segment function (`symbolic`) on the other
    inputs, as the runtime computes it."""
    out = []
    h = rng.uniform(0.2, 0.8)
    for i in range(f.n_in()):
        name, shape = f.name_in(i), f.size_in(i)
        n = shape[0] * shape[1]
        if name in ("p", "pc"):
            x = p
        elif name == "pp":
            x = p * (1 + rng.uniform(-0.03, 0.03, p.size))
        elif name in ("q", "v"):
            x = rng.uniform(-0.6, 0.6, 5)
        elif name in ("u", "u_hat", "u_end"):
            x = rng.uniform(-60, 60, 5)
        elif name in ("x", "xs", "xf"):
            x = rng.uniform(-0.6, 0.6, 10)
        elif name == "h":
            x = h if n == 1 else rng.uniform(0.2, 0.8, n)   # jstar_grid: several durations
        elif name == "t":
            x = rng.uniform(0, 1.2 * h, n)  # past h too: the late-landing branch
        elif name in ("dt", "hold"):
            x = rng.uniform(0, 2e-3, n)
        elif name == "w":
            x = rng.uniform(-0.02, 0.02, n)
        elif name == "fb":
            x = Feedback(replan=rng.choice([0.0, 0.05]), kp=rng.choice([0.0, 400.0]), kd=rng.choice([0.0, 40.0]),
                         guard=rng.choice([0.0, 0.9]), late=LateRule(rng.choice(list(LateRule))),
                         clamp=rng.choice([0.0, 0.85])).vector()
        elif name == "clearance":
            x = [rng.choice([0.0, 0.005]), rng.choice([0.0, 0.1])]
        elif name == "impulse":
            x = rng.uniform(-10, 10, 2)
        elif name == "s":
            x = rng.uniform(0, 1)
        elif name == "dp":   # the estimator's column scales: the estimated entries' nominal values
            x = rng.uniform(0.3, 20, n)
        elif name == "theta":
            x = rng.uniform(-0.05, 0.05, n)
        elif name == "scale":
            x = rng.uniform(1, 3)
        elif name == "R":
            a = rng.uniform(-1, 1, (5, 5))
            x = a @ a.T + np.eye(5)
        elif name == "terms":   # contact_<mode>'s: its contact_terms_<mode> on the point's inputs
            given = dict(zip((f.name_in(j) for j in range(i)), out))
            terms = mfn.by_name("ldl")["contact_terms_" + f.name()[-1]] if symbolic is None else \
                symbolic["contact_terms_" + f.name()[-1]]
            x = np.array(terms(given["q"], given["v"], given["u_hat"])).ravel()
        elif name == "seg" and symbolic is not None:
            segment = symbolic["segment_" + f.name()[len("tick_"):]]
            given = dict(zip((f.name_in(j) for j in range(i)), out))
            x = np.array(segment(*(given[segment.name_in(j)] for j in range(segment.n_in())))).ravel()
        else:
            raise AssertionError(f"no generator for input {name!r} of {f.name()}")
        x = np.asarray(x, float).reshape(shape, order="F")
        assert x.size == n, (f.name(), name)
        out.append(x.squeeze() if shape[1] == 1 else x)
    return out


def close(a, b, rtol=1e-12):
    """Equal to rtol of the largest finite magnitude; infinities (a margin where lambda_y <= 0) must
    sit in the same places with the same sign."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    fin = np.isfinite(b)
    np.testing.assert_array_equal(a[~fin], b[~fin])
    scale = max(1.0, float(np.abs(b[fin]).max())) if fin.any() else 1.0
    np.testing.assert_allclose(a[fin], b[fin], rtol=rtol, atol=rtol * scale)


def as_numpy(dm, shape):
    return np.array(dm, dtype=float).reshape(shape) if shape else float(dm)


@pytest.mark.parametrize("pset", ["nominal", "perturbed"])
def test_library_equals_symbolic(lib, symbolic, pset):
    p = params_sets()[pset]
    rng = np.random.default_rng(11 if pset == "nominal" else 12)
    names = [f.name() for f in mfn.build("ldl")]
    assert list(lib.function_names) == names  # manifest order is the build order
    for name in names:
        f, c = symbolic[name], lib.function(name)
        for _ in range(20):
            args = random_inputs(f, rng, p, symbolic)
            want = f(*args)
            want = want if isinstance(want, tuple) else (want,)
            got = c(*args)
            got = got if isinstance(got, tuple) else (got,)
            assert len(got) == len(want) == f.n_out()
            for j, (g, w) in enumerate(zip(got, want)):
                close(g, as_numpy(w, c.out_shapes[j]))


def _call_lanes(lib, name, args, laned):
    """lib's lane variant of `name` on args (per input: LANES rows for a laned input, else one value),
    one call through gbmpc_map_grid; the outputs, each (LANES, size)."""
    import ctypes
    L = layouts.LANES
    f = lib.function(name)
    ins = []
    for n, a in zip(f.in_names, args):
        a = np.asarray(a, float)
        # laned: entry k of lane l at L k + l (column-major entries of each lane's value)
        ins.append(np.ascontiguousarray(a.reshape(L, -1, order="F").T if n in laned else a.ravel(order="F")))
    outs = [np.zeros(int(np.prod(sh)) * L if sh else L) for sh in f.out_shapes]
    it = lib.map_driver[1]
    vp = ctypes.c_void_p
    zeros = (it * len(ins))(*[0] * len(ins))
    rc = lib.map_grid_driver(vp(lib.lane_address(name)), it(1), it(1), it(len(ins)),
                             (vp * len(ins))(*[a.ctypes.data for a in ins]), zeros, zeros, it(len(outs)),
                             (vp * len(outs))(*[o.ctypes.data for o in outs]), (it * len(outs))(*[0] * len(outs)),
                             (it * len(outs))(*[0] * len(outs)), f._iw_p, f._w_p)
    assert rc == 0
    return [o.reshape(-1, L).T for o in outs]


@pytest.mark.parametrize("name", sorted(layouts.LANED))
def test_lane_variants_are_the_function_lane_by_lane(lib, symbolic, name):
    """<name>_x4 (codegen/lanes.py) gives each lane the compiled function's numbers bit for bit: lanes
    with their own parameters (a nominal robot, perturbed ones, a far one) and shared point inputs."""
    laned = layouts.LANED[name]
    L = layouts.LANES
    f, c = symbolic[name], lib.function(name)
    rng = np.random.default_rng(31)
    nominal = params_sets()["nominal"]
    for _ in range(25):
        base = random_inputs(f, rng, nominal, symbolic)
        lanes_p = [nominal * (1 + rng.uniform(-s, s, nominal.size)) for s in (0.0, 0.03, 0.1, 0.3)[:L]]
        args = [np.stack(lanes_p) if n in laned else a for n, a in zip(f.name_in(), base)]
        got = _call_lanes(lib, name, args, laned)
        for lane in range(L):
            one = [a[lane] if n in laned else a for n, a in zip(f.name_in(), args)]
            want = c(*one)
            want = want if isinstance(want, tuple) else (want,)
            for g, w in zip(got, want):
                np.testing.assert_array_equal(g[lane], np.ravel(w, order="F"))


@pytest.mark.parametrize("mode", layouts.MODES)
def test_contact_in_two_parts_is_the_inverse_dynamics(lib, symbolic, mode):
    """contact_<mode>(q, v, u_hat, contact_terms_<mode>(q, v, u_hat), p) is inverse_dynamics_<mode>'s
    ankle torque and ground force bit for bit, in CasADi's evaluation and in the library."""
    rng = np.random.default_rng(32)
    terms, contact, inv = (symbolic[n + mode] for n in ("contact_terms_", "contact_", "inverse_dynamics_"))
    for _ in range(30):
        q, v, uh = rng.uniform(-0.6, 0.6, 5), rng.uniform(-2, 2, 5), rng.uniform(-60, 60, 5)
        p = params_sets()["nominal"] * (1 + rng.uniform(-0.1, 0.1, len(LAYOUT)))
        u, lam = (np.array(a).ravel() for a in inv(q, v, uh, p))
        ankle, lam2 = (np.array(a).ravel() for a in contact(q, v, uh, terms(q, v, uh), p))
        np.testing.assert_array_equal(ankle, u[layouts.TORQUES.ankle])
        np.testing.assert_array_equal(lam2, lam)
        cu, clam = lib.function("inverse_dynamics_" + mode)(q, v, uh, p)
        ca_, cl = lib.function("contact_" + mode)(q, v, uh, lib.function("contact_terms_" + mode)(q, v, uh), p)
        assert ca_ == cu[layouts.TORQUES.ankle]
        np.testing.assert_array_equal(cl, clam)


def test_lane_variants_refuse_what_they_cannot_write():
    import casadi as ca
    from codegen import lanes
    from codegen.errors import CodegenError
    x, p = ca.SX.sym("x", 2), ca.SX.sym("p")
    fn = lambda name, out: ca.Function(name, [x, p], [out], ["x", "p"], ["y"])
    ok = fn("ok", x[0] * p - x[1] / p + 2 * x[0] ** 2)
    assert "ok_x4" in lanes.function_source(ok, ("p",))
    with pytest.raises(CodegenError, match="OP_SIN"):
        lanes.function_source(fn("trig", ca.sin(x[0]) * p), ("p",))
    with pytest.raises(CodegenError, match="has no input r"):
        lanes.function_source(ok, ("r",))
    with pytest.raises(CodegenError, match="finite constants"):
        lanes.function_source(fn("big", x[0] * ca.inf), ("p",))


def test_matrix_layout_is_row_column(lib, symbolic):
    """F is not symmetric: a transposed read of CasADi's column-major buffer would show."""
    q = np.array([0.1, 0.3, -0.2, -0.4, -0.1])
    F = lib.function("F_L")(q, lib.params)
    want = np.array(symbolic["F_L"](q, lib.params))
    assert not np.allclose(want, want.T)
    close(F, want)


def test_batch_equals_single_calls(lib, symbolic):
    rng = np.random.default_rng(5)
    n = 9
    p = params_sets()["perturbed"]
    for name in ("F_R", "FG_L", "jstar_L", "probe_R", "impact_LR", "trajectory", "energy_R"):
        f = symbolic[name]
        per_call = [random_inputs(f, rng, p) for _ in range(n)]
        # Alternate stacked and broadcast inputs: even inputs stacked, odd ones the first call's.
        inputs, singles = {}, []
        for i in range(f.n_in()):
            stack = np.array([args[i] for args in per_call])
            if i % 2 == 0:
                inputs[f.name_in(i)] = stack
            else:
                inputs[f.name_in(i)] = stack[0]
        for k in range(n):
            singles.append([per_call[k][i] if i % 2 == 0 else per_call[0][i] for i in range(f.n_in())])
        out = lib.batch(name, **inputs)
        assert len(out) == f.n_out()
        for k in range(n):
            one = lib.function(name)(*singles[k])
            one = one if isinstance(one, tuple) else (one,)
            for j in range(f.n_out()):
                assert out[j].shape == (n,) + lib.function(name).out_shapes[j]
                np.testing.assert_array_equal(out[j][k], one[j])


@pytest.mark.slow
def test_codegen_reuses_and_rebuilds(qr_build):
    d, first, out = qr_build
    assert first.built and "built" in out.getvalue()
    lib = d / mf.LIBRARY_NAME
    before = (lib.stat().st_mtime_ns, mf.sha256_file(lib))
    out2 = io.StringIO()
    again = codegen.build(d, solver="qr", output=out2)
    assert not again.built and "up to date" in out2.getvalue()
    assert (lib.stat().st_mtime_ns, mf.sha256_file(lib)) == before
    # A manifest whose source hash differs (sources changed since) makes it rebuild.
    man = d / mf.MANIFEST_NAME
    data = json.loads(man.read_text())
    data["source_hash"] = "0" * 64
    man.write_text(json.dumps(data))
    third = codegen.build(d, solver="qr", output=io.StringIO())
    assert third.built and third.reason == "source hash changed"
    assert json.loads(man.read_text())["source_hash"] == first.source_hash
    assert mf.sha256_file(lib) == json.loads(man.read_text())["library_sha256"]
    assert not list(d.glob(".codegen-*"))  # no temp folders left behind


def test_tampered_library_rebuilds(tmp_path, qr_build):
    d, first, _ = qr_build
    tmp = tmp_path / "b"
    tmp.mkdir()
    for name in (mf.LIBRARY_NAME, mf.MANIFEST_NAME):
        (tmp / name).write_bytes((d / name).read_bytes())
    with open(tmp / mf.LIBRARY_NAME, "ab") as fh:
        fh.write(b"\0")
    from codegen.library import stale_reason
    assert stale_reason(tmp, first.source_hash) == "library bytes differ from the manifest"
    assert stale_reason(d, first.source_hash) is None
    assert stale_reason(tmp_path / "nothing", first.source_hash) == "no library yet"


def _own_seg(model, name, args):
    """A tick's inputs with its seg from this library's own segment function (the solvers' ticks
    split their work differently); other functions' inputs as they are."""
    f = model.function(name)
    if "seg" not in f.in_names:
        return args
    given = dict(zip(f.in_names, args))
    segment = model.function("segment_" + name[len("tick_"):])
    given["seg"] = segment(*(given[n] for n in segment.in_names))
    return [given[n] for n in f.in_names]


@pytest.mark.slow
def test_solvers_agree(lib, qr_build):
    d, _, _ = qr_build
    qr = load_model(d)
    assert qr.manifest["solver"] == "qr" and lib.manifest["solver"] == "ldl"
    assert qr.manifest["source_hash"] != lib.manifest["source_hash"]
    rng = np.random.default_rng(8)
    sym = mfn.by_name("ldl")
    for pset in params_sets().values():
        for name in lib.function_names:
            if name.startswith("segment_"):
                continue   # a tick's intermediate values: each solver's own (_own_seg)
            for _ in range(5):
                args = random_inputs(sym[name], rng, pset, sym)
                a, b = lib.function(name)(*args), qr.function(name)(*_own_seg(qr, name, args))
                a, b = (a, b) if isinstance(a, tuple) else ((a,), (b,))
                for x, y in zip(a, b):
                    close(x, y, rtol=1e-9)


def test_missing_compiler(tmp_path):
    with pytest.raises(codegen.CompilerNotFound, match="/nonexistent"):
        codegen.build(tmp_path, cc="/nonexistent", output=io.StringIO())
    assert not (tmp_path / mf.LIBRARY_NAME).exists()


def test_failing_compile_names_command_and_stderr(tmp_path):
    with pytest.raises(codegen.CompileError) as info:
        codegen.build(tmp_path, cc="cc -fno-such-flag-gbmpc", output=io.StringIO())
    msg = str(info.value)
    assert "cc -fno-such-flag-gbmpc" in msg and "-O3" in msg   # the command
    assert "stderr:" in msg and "no-such-flag-gbmpc" in msg.split("stderr:")[1]
    assert not (tmp_path / mf.LIBRARY_NAME).exists() and not list(tmp_path.glob(".codegen-*"))


def test_fake_compiler_stderr_and_cli_exit_status(tmp_path):
    cc = tmp_path / "fakecc"
    cc.write_text("#!/bin/sh\nif [ \"$1\" = --version ]; then echo fakecc 1.0; exit 0; fi\n"
                  "echo 'fakecc: internal error: out of cheese' >&2\nexit 3\n")
    cc.chmod(cc.stat().st_mode | stat.S_IEXEC)
    with pytest.raises(codegen.CompileError, match="out of cheese") as info:
        codegen.build(tmp_path / "b", cc=str(cc), output=io.StringIO())
    assert "exit status 3" in str(info.value)
    proc = subprocess.run([sys.executable, "-m", "codegen", "--build-dir", str(tmp_path / "b"),
                           "--cc", str(cc)], capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 1
    assert "out of cheese" in proc.stderr and str(cc) in proc.stderr
    assert "Traceback" not in proc.stderr


def test_manifest_contents(lib):
    man = lib.manifest
    assert man["schema_version"] == mf.SCHEMA_VERSION
    assert man["param_layout"] == list(LAYOUT)
    assert man["param_defaults"] == Params().vector()
    fs = mfn.build(man["solver"])
    assert [e["name"] for e in man["functions"]] == [f.name() for f in fs]
    for e, f in zip(man["functions"], fs):
        assert [i["name"] for i in e["inputs"]] == f.name_in()
        assert [list(i["shape"]) for i in e["inputs"]] == [list(f.size_in(k)) for k in range(f.n_in())]
        assert [o["name"] for o in e["outputs"]] == f.name_out()
        assert [list(o["shape"]) for o in e["outputs"]] == [list(f.size_out(k)) for k in range(f.n_out())]
    assert man["library_sha256"] == mf.sha256_file(lib.build_dir / mf.LIBRARY_NAME)
    import casadi
    assert man["casadi_version"] == casadi.__version__
    assert man["compiler_version"] and "-Werror" in man["flags"]
    assert man["layouts"] == layouts.manifest()
    # The manifest's functions are exactly the contract's signatures: the runtime reads them by name.
    sig = layouts.signatures(LAYOUT)
    assert {e["name"] for e in man["functions"]} == set(sig)


def test_codegen_refuses_a_function_off_the_contract():
    import casadi as ca
    from codegen.errors import CodegenError
    from codegen.library import check_signatures
    fs = mfn.build("ldl")
    check_signatures(fs, LAYOUT)
    renamed = [f if f.name() != "feet" else ca.Function("feet", [ca.SX.sym("q", 5), ca.SX.sym("p", len(LAYOUT))],
                                                           [ca.SX.zeros(2, 2)], ["q_typo", "p"], ["feet"])
               for f in fs]
    with pytest.raises(CodegenError, match="function 'feet' has inputs/outputs.*contract"):
        check_signatures(renamed, LAYOUT)
    with pytest.raises(CodegenError, match="missing \\['feet'\\]"):
        check_signatures([f for f in fs if f.name() != "feet"], LAYOUT)


def test_source_hash_covers_sources(tmp_path):
    """The hash changes with any byte of the modules the library is generated from, and with the tool
    versions."""
    for d in ("model", "codegen", "contract"):
        (tmp_path / d).mkdir()
        for f in (REPO / d).glob("*.py"):
            (tmp_path / d / f.name).write_bytes(f.read_bytes())
    kw = dict(casadi_version="3.8.2", compiler_version="cc 12", flags=["-O3"], solver="ldl")
    base = mf.source_hash(tmp_path, **kw)
    assert base == mf.source_hash(tmp_path, **kw)
    assert base != mf.source_hash(tmp_path, **{**kw, "compiler_version": "cc 13"})
    assert base != mf.source_hash(tmp_path, **{**kw, "flags": ["-O2"]})
    assert base != mf.source_hash(tmp_path, **{**kw, "solver": "qr"})
    with open(tmp_path / "model" / "stance.py", "a") as fh:
        fh.write("\n# edited\n")
    assert base != mf.source_hash(tmp_path, **kw)


def test_instruction_set_target(lib, monkeypatch, tmp_path):
    """The library is built for x86-64-v3 exactly when this CPU has every feature it needs (or as
    $GBMPC_ISA says); the manifest records the target beside its flag, and the flag is hashed."""
    from codegen import compiler
    from codegen.errors import CompileError
    from contract import isa
    man = lib.manifest
    assert man["isa"] in isa.TARGETS and isa.missing(man["isa"]) == ()
    assert all(f in man["flags"] for f in isa.FLAGS[man["isa"]])
    assert (man["isa"] == isa.V3) == (not isa.missing(isa.V3) and os.environ.get(isa.ENV, "") in ("", isa.V3))
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx avx2 fma\n")
    if isa.cpu_features() is not None:   # an x86-64 Linux machine
        assert isa.cpu_features(cpuinfo) == frozenset({"fpu", "sse2", "avx", "avx2", "fma"})
        assert isa.missing(isa.V3, isa.cpu_features(cpuinfo)) == ("bmi1", "bmi2", "f16c", "abm", "movbe", "xsave")
    assert isa.missing(isa.BASELINE, frozenset()) == ()
    with monkeypatch.context() as mp:   # a CPU whose features cannot be read gets the baseline
        mp.setattr(isa, "cpu_features", lambda cpuinfo=isa.CPUINFO: None)
        mp.delenv(isa.ENV, raising=False)
        assert isa.missing(isa.V3) == isa.FEATURES[isa.V3] and isa.choose() == isa.BASELINE
    monkeypatch.setenv(isa.ENV, "baseline")
    assert compiler.target(compiler.compiler_command()) == isa.BASELINE
    assert compiler.flags(isa.BASELINE) != compiler.flags(isa.V3)
    monkeypatch.setenv(isa.ENV, "avx9000")
    with pytest.raises(CompileError, match="GBMPC_ISA='avx9000'.*expected one of baseline, x86-64-v3"):
        compiler.target(compiler.compiler_command())
