"""Per-call cost of the compiled model: runtime (checked, check=False, raw), the same CasADi
Function called from Python, and pure C (bench/c_loop.c); then the ldl vs qr solver in C.

Targets: runtime call within 2 us, >= 15x cheaper than the CasADi call, C near 0.2 us for F/G.
"""
from __future__ import annotations

import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import timeit
from pathlib import Path
from typing import TextIO

import numpy as np

import runtime
from contract import manifest as mf

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
C_LOOP = HERE / "c_loop.c"
TRIALS = 7


def _median_us(fn, number: int, trials: int = TRIALS) -> float:
    return statistics.median(timeit.repeat(fn, number=number, repeat=trials)) / number * 1e6


def _compile_c_loop(folder: Path) -> Path:
    cc = shlex.split(os.environ.get("CC") or "cc")
    exe = folder / "c_loop"
    cmd = cc + ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", str(C_LOOP), "-o", str(exe), "-ldl"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"command {shlex.join(cmd)} failed:\n{proc.stderr}")
    return exe


def c_cost_us(exe: Path, build_dir: Path, name: str, args, iterations: int = 200_000) -> float:
    """Median over trials of the C loop's ns per call, in us."""
    values = " ".join(repr(float(x)) for a in args for x in np.asarray(a, float).flatten(order="F"))
    lib = (build_dir / mf.LIBRARY_NAME).resolve()
    proc = subprocess.run([str(exe), str(lib), name, str(iterations), str(TRIALS)], input=values,
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"c_loop {name} failed ({proc.returncode}): {proc.stderr}")
    return statistics.median(float(x) for x in proc.stdout.split()) / 1000.0


def _ensure_qr(build_dir: Path, output: TextIO) -> None:
    cmd = [sys.executable, "-m", "codegen", "--solver", "qr", "--build-dir", str(build_dir)]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    if proc.returncode != 0:
        raise RuntimeError(f"command {shlex.join(cmd)} failed:\n{proc.stderr}")
    output.write(proc.stdout)


def run(output: TextIO) -> None:
    import casadi  # the comparison only; the runtime itself never imports it
    from model import functions as mfn

    m = runtime.load_model()
    if m.manifest["casadi_int"] != "long long int":  # c_loop.c declares casadi_int so
        raise RuntimeError(f"c_loop.c assumes casadi_int long long int, the library has "
                           f"{m.manifest['casadi_int']}")
    sym = mfn.by_name(m.manifest["solver"])
    rng = np.random.default_rng(0)
    q = np.array([0.05, 0.3, -0.25, -0.2, -0.1])
    v, u_hat = rng.uniform(-0.5, 0.5, 5), rng.uniform(-5, 5, 5)
    xs = np.r_[q, v]
    xf = np.r_[q[[0, 2, 1, 4, 3]], v]
    h, R, p = 0.4, np.eye(5), m.params
    cases = [
        ("F", "F_L", (q, p), lambda: m.F("L", q), lambda: m.F("L", q, check=False)),
        ("G", "G_L", (q, v, p), lambda: m.G("L", q, v), lambda: m.G("L", q, v, check=False)),
        ("inverse_dynamics", "inverse_dynamics_L", (q, v, u_hat, p),
         lambda: m.inverse_dynamics("L", q, v, u_hat),
         lambda: m.inverse_dynamics("L", q, v, u_hat, check=False)),
        ("jstar", "jstar_L", (xs, xf, h, R, p), lambda: m.jstar("L", xs, xf, h),
         lambda: m.jstar("L", xs, xf, h, check=False)),
    ]
    with tempfile.TemporaryDirectory(prefix="gbmpc-bench-") as tmp:
        exe = _compile_c_loop(Path(tmp))
        print(f"per-call cost in us, median of {TRIALS} trials (casadi {casadi.__version__}, "
              f"{m.manifest['compiler_version']}, flags {' '.join(m.manifest['flags'])})", file=output)
        print("load average %.2f %.2f %.2f on %d CPUs (other work inflates the medians)"
              % (os.getloadavg() + (os.cpu_count(),)), file=output)
        head = (f"{'function':<18}{'checked':>9}{'check=F':>9}{'raw':>9}{'casadi':>9}{'C':>8}"
                f"{'casadi/checked':>16}{'checked/C':>11}")
        print(head, file=output)
        print("-" * len(head), file=output)
        for label, name, args, checked, unchecked in cases:
            raw_fn, cas = m.function(name), sym[name]
            t_chk = _median_us(checked, 100_000)
            t_unc = _median_us(unchecked, 100_000)
            t_raw = _median_us(lambda: raw_fn(*args), 100_000)
            t_cas = _median_us(lambda: cas(*args), 5_000)
            t_c = c_cost_us(exe, m.build_dir, name, args)
            print(f"{label:<18}{t_chk:9.2f}{t_unc:9.2f}{t_raw:9.2f}{t_cas:9.2f}{t_c:8.3f}"
                  f"{t_cas / t_chk:15.1f}x{t_chk / t_c:10.1f}x", file=output)

        qr_dir = m.build_dir / "qr"
        _ensure_qr(qr_dir, output)
        u = rng.uniform(-20, 20, 5)
        print("\nC cost in us, ldl vs qr solver", file=output)
        head = f"{'function':<12}{'ldl':>9}{'qr':>9}{'qr/ldl':>9}"
        print(head, file=output)
        print("-" * len(head), file=output)
        for name, args in (("F_L", (q, p)), ("G_L", (q, v, p)), ("forward_L", (q, v, u, p)),
                           ("H_LR", (q, p))):
            a = c_cost_us(exe, m.build_dir, name, args)
            b = c_cost_us(exe, qr_dir, name, args)
            print(f"{name:<12}{a:9.3f}{b:9.3f}{b / a:8.2f}x", file=output)
