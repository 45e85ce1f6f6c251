"""Per-step cost of our compiled closed-loop tick against MuJoCo's mj_step for the same biped, in one run.

Ours: `run_L` (32 ticks per call, RK4 over each 1 ms tick with the level-1 control law inside), cost
per tick = call time / 32; and `tick_L` in pure C (bench/c_loop.c) when a C compiler is available.
MuJoCo: the biped of docs/conventions.md as MJCF (`mjcf()` below), standing on its left foot, `mj_step` with RK4
and with the default Euler, both at 1 ms; timed both as one C loop (`mj_step(m, d, nstep)`) and as
one Python call per step. Ratios are MuJoCo per step over ours per tick.

Fair: same robot, same 1 ms step, same integrator (RK4: four dynamics evaluations per step on both
sides), each side's natural calling path, medians of `repeats` trials in the same process and run.
Unfair to MuJoCo: it is a general 3D engine (9 dofs of spatial algebra where ours has 5 planar ones)
that runs collision detection and a soft-contact solve (here 2 contacts, pyramidal cone) in every
RK4 stage; ours pins the stance foot analytically (reduced coordinates, no contact solve, massless
feet) and is symbolic code specialised to this one robot. Unfair to ours: each tick also evaluates
the control law (trajectory, inverse dynamics), the ground force and the stance margins, while
MuJoCo applies only a joint PD servo plus constant feed-forward, computed inside mj_step.
The ratio is thus the price of a general contact simulator, not a like-for-like dynamics benchmark.
"""
from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import TextIO

import numpy as np

Q_STANCE = (0.0, 0.309121196, 0.439652459, -0.468041576, -0.723087919)  # the posture q of docs/conventions.md
HIP_HEIGHT = 0.776  # hip above the stance (left) ankle; the right ankle is then 3 cm up
M_FOOT, I_FOOT = 1e-3, 7.5e-6  # MuJoCo needs a mass: 1e-3 kg, m*0.3^2/12 for the 0.3 m sole
R_SOLE = 0.01  # sole capsule radius; its axis lies R_SOLE above the ankle: the sole is at ankle height
ARMATURE = 1e-3  # ankle armature (kg m^2): without it the ankle PD on the 1e-3 kg foot is too stiff
# for 1 ms explicit steps (RK4 diverges below ~3e-4)
JOINTS = ("hip_l", "hip_r", "knee_l", "knee_r", "ankle_l", "ankle_r")  # actuator order (our u order)
GAINS = {"hip_l": (1000.0, 20.0), "hip_r": (1000.0, 20.0), "knee_l": (1000.0, 20.0),
         "knee_r": (1000.0, 20.0), "ankle_l": (1000.0, 20.0), "ankle_r": (1.0, 0.02)}  # (kp, kd)
STEPS = 2000  # steps per trial
SETTLE = 500  # steps before timing, onto the contact's steady state
TICKS = 200  # ticks per chained call (about one edge)


def available() -> bool:
    try:
        import mujoco  # noqa: F401
    except ImportError:
        return False
    return True


def _rod(name: str, mass: float, length: float, up: bool) -> str:
    """A uniform slender rod from the body origin along +z (up) or -z: CoM at mid-length,
    m*l^2/12 about the pitch axis; 1e-6 about its own axis (MuJoCo wants it positive)."""
    s, i = (1.0 if up else -1.0), mass * length ** 2 / 12.0
    return (f'<inertial pos="0 0 {s * length / 2}" mass="{mass}" diaginertia="{i} {i} 1e-6"/>'
            f'<geom name="{name}" type="capsule" size="0.02" fromto="0 0 0 0 0 {s * length}" '
            f'contype="0" conaffinity="0"/>')


def _leg(side: str, armature: float) -> str:
    return (f'<body name="thigh_{side}"><joint name="hip_{side}"/>{_rod("thigh_" + side, 10, 0.4, False)}'
            f'<body name="shank_{side}" pos="0 0 -0.4"><joint name="knee_{side}"/>'
            f'{_rod("shank_" + side, 10, 0.4, False)}'
            f'<body name="foot_{side}" pos="0 0 -0.4"><joint name="ankle_{side}" armature="{armature}"/>'
            f'<inertial pos="0 0 0" mass="{M_FOOT}" diaginertia="1e-6 {I_FOOT} {I_FOOT}"/>'
            f'<geom name="sole_{side}" type="capsule" size="{R_SOLE}" contype="1" conaffinity="0" '
            f'fromto="-0.15 0 {R_SOLE} 0.15 0 {R_SOLE}"/></body></body></body>')


def _actuator(joint: str, gain) -> str:
    if gain is None:
        return f'<motor name="{joint}" joint="{joint}"/>'
    kp, kd = gain  # torque = kp*ctrl - kp*q - kd*qdot: a PD servo, ctrl = q_ref + tau_ff/kp
    return f'<general name="{joint}" joint="{joint}" gainprm="{kp}" biastype="affine" biasprm="0 {-kp} {-kd}"/>'


def mjcf(integrator: str = "RK4", timestep: float = 1e-3, gains=GAINS, armature: float = ARMATURE) -> str:
    """The biped in MuJoCo's x-z plane (z up). Every hinge turns about -y, so positive angles are
    counter-clockwise in the x-y view of docs/conventions.md and its q are MuJoCo joint angles. Keyframe 0:
    the posture, left sole flat on the ground under the hip at 0.776 m, right foot flat 3 cm up.
    gains None: plain motors (constant torque: the robot then collapses within ~0.5 s)."""
    tb, hl, hr, kl, kr = Q_STANCE
    qpos = [0, 0, tb, hl, kl, -(tb + hl + kl), hr, kr, -(tb + hr + kr)]  # x, z, pitch, left, right leg
    return f"""<mujoco model="gbmpc_biped">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep}" integrator="{integrator}" gravity="0 0 -9.81"/>
  <default><joint type="hinge" axis="0 -1 0"/><motor ctrllimited="false"/></default>
  <worldbody>
    <geom name="ground" type="plane" size="5 1 0.1" contype="0" conaffinity="1"/>
    <body name="torso" pos="0 0 {HIP_HEIGHT}">
      <joint name="root_x" type="slide" axis="1 0 0"/><joint name="root_z" type="slide" axis="0 0 1"/>
      <joint name="root_pitch"/>{_rod("torso", 20, 0.5, True)}
      {_leg("l", armature)}
      {_leg("r", armature)}
    </body>
  </worldbody>
  <actuator>{"".join(_actuator(j, (gains or {}).get(j)) for j in JOINTS)}</actuator>
  <keyframe><key name="stance" qpos="{" ".join(repr(float(a)) for a in qpos)}"/></keyframe>
</mujoco>"""


def static_torques(model, data) -> np.ndarray:
    """Joint torques (actuator order) that hold keyframe 0 at rest with the left foot fixed:
    generalized gravity = S^T tau + J_foot^T f, solved for tau and the foot's planar wrench f.
    Equals our control law's u_L at rest to ~1e-3 N m (the feet's 1e-3 kg)."""
    import mujoco
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_forward(model, data)
    jp, jr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    mujoco.mj_jacBody(model, data, jp, jr, model.body("foot_l").id)
    s = np.zeros((model.nu, model.nv))
    for k in range(model.nu):
        s[k, model.jnt_dofadr[model.actuator_trnid[k, 0]]] = 1.0
    return np.linalg.solve(np.hstack([s.T, jp[[0, 2]].T, jr[[1]].T]), data.qfrc_bias.copy())[:model.nu]


def standing(integrator: str = "RK4"):
    """(model, data) standing on the left foot after SETTLE steps under PD + gravity feed-forward."""
    import mujoco
    model = mujoco.MjModel.from_xml_string(mjcf(integrator))
    data = mujoco.MjData(model)
    tau = static_torques(model, data)  # also resets data to the keyframe
    kp = model.actuator_gainprm[:, 0]
    data.ctrl[:] = np.where(model.actuator_biastype == 1, data.qpos[model.jnt_qposadr[model.actuator_trnid[:, 0]]]
                            + tau / kp, tau)
    mujoco.mj_step(model, data, SETTLE)
    return model, data


def _mujoco_rows(repeats: int) -> list:
    import mujoco
    rows = []
    for integ in ("RK4", "Euler"):
        model, data = standing(integ)
        for how in ("C loop", "Python loop"):
            times = []
            for _ in range(repeats):  # the robot stands still: trials continue from the last state
                t0 = time.perf_counter()
                if how == "C loop":
                    mujoco.mj_step(model, data, STEPS)
                else:
                    for _ in range(STEPS):
                        mujoco.mj_step(model, data)
                times.append((time.perf_counter() - t0) / STEPS * 1e6)
            rows.append({"name": f"mujoco mj_step {integ}, {how}", "us_per_step": statistics.median(times),
                         "ncon": int(data.ncon), "hip_height": float(data.qpos[1] + HIP_HEIGHT)})
    return rows


def _ours_rows(repeats: int) -> list:
    import runtime
    from runtime.sim.loop import TickLoop
    from contract.layouts import Feedback
    m = runtime.load_model()
    level1 = np.array(Feedback().vector())   # the paper's level 1: every feedback term off
    p, x0 = m.params, np.r_[Q_STANCE, np.zeros(5)]
    loop = TickLoop(m, "L")
    loop.set_segment(xs=x0, xf=x0, h=0.27, fb=level1, pc=p, pp=p, u_end=m.function("final_torque_L")(x0, x0, 0.27, p))
    loop.reserve(TICKS)
    loop.per["t"][:TICKS] = np.arange(TICKS) * 1e-3
    loop.per["dt"][:TICKS] = 1e-3
    loop.per["hold"][:TICKS] = 1e-3
    calls, times = STEPS // TICKS, []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            loop.run(x0, TICKS)
        times.append((time.perf_counter() - t0) / (calls * TICKS) * 1e6)
    rows = [{"name": f"ours, chained ticks ({TICKS}/call)", "us_per_step": statistics.median(times)}]
    try:  # pure C through bench/c_loop.c: needs a C compiler
        from bench import model as bm
        with tempfile.TemporaryDirectory(prefix="gbmpc-bench-") as tmp:
            exe = bm._compile_c_loop(Path(tmp))
            u_end = m.function("final_torque_L")(x0, x0, 0.27, p)
            seg = m.function("segment_L")(x0, x0, 0.27, level1, p, p, u_end)
            args = (x0, x0, x0, 0.27, 0.0, 1e-3, 1e-3, np.zeros(5), level1, p, p, u_end, seg)
            rows.append({"name": "ours tick_L, pure C",
                         "us_per_step": bm.c_cost_us(exe, m.build_dir, "tick_L", args, iterations=20_000)})
    except Exception as exc:  # noqa: BLE001 - the row is optional
        print(f"(pure-C tick_L skipped: {exc})", file=sys.stderr)
    return rows


def run(output: TextIO = sys.stdout, repeats: int = 7) -> list:
    if not available():
        print("mujoco is not installed: benchmark skipped (install it with `pip install -e .[bench]` "
              "or `pip install mujoco`)", file=output)
        return []
    import mujoco
    ours = _ours_rows(repeats)
    rows = ours + _mujoco_rows(repeats)
    ref, c_ref = ours[0]["us_per_step"], (ours[1]["us_per_step"] if len(ours) > 1 else None)
    print(f"per-step cost in us, 1 ms steps, median of {repeats} trials x {STEPS} steps "
          f"(mujoco {mujoco.__version__})", file=output)
    head = f"{'name':<40}{'us/step':>9}{'vs ours':>10}{'vs C':>8}"
    print(head + "\n" + "-" * len(head), file=output)
    for r in rows:
        r["ratio"] = r["us_per_step"] / ref
        r["ratio_c"] = r["us_per_step"] / c_ref if c_ref else None
        c = f"{r['ratio_c']:7.1f}x" if c_ref else f"{'-':>8}"
        print(f"{r['name']:<40}{r['us_per_step']:9.3f}{r['ratio']:9.1f}x{c}", file=output)
    return rows


if __name__ == "__main__":
    run()
