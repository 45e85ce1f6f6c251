"""A plant the controller was not derived from: the biped in MuJoCo, the controller fed only what a
robot measures (docs/mujoco.md).

The project's own simulator pins the stance foot, has massless feet and an instantaneous inelastic
impact: the very model the controller inverts. Here the same robot (the same parameter vector, so
model error and `Model.make_params` apply) is a MuJoCo model with feet of mass and flat box soles on
a soft ground contact. The controller (`runtime.Controller.step`, at 1 kHz, its torque held over each
tick) sees only what a robot's sensors give: joint angles and rates (hips, knees), the body's
orientation and rate (an IMU), and which foot carries the load (foot force sensors). It is never told
the state after an impact, nor when an impact happens.

Mapping (docs/conventions.md): MuJoCo's x-z plane is the model's x-y plane; every hinge turns about
-y, so MuJoCo joint angles are counter-clockwise angles in the model's view and q = [pitch, hip_l,
hip_r, knee_l, knee_r] are joint positions as they are. The stance ankle's torque u[4] acts on the
shank with its reaction on the foot (docs/conventions.md); a MuJoCo joint torque acts on the child (the foot),
so the ankle motor gets -u[4]. The swing ankle, free in the model, is held by a local servo keeping
the sole parallel to the ground (a robot's ankle servo; its gains from the foot's inertia).

Contact (why these settings, docs/mujoco.md): friction 1 (a rubber sole on a floor; the graphs need
at most ~0.5), the soft-contact time constant `contact_time` (default 10 ms) critically damped
(dampratio 1): an impact then lasts a few ms with a peak of a few kN, as a stiff robot foot on a hard
floor; the friction dimensions on their own `friction_time` (2 ms; an elliptic cone, the one whose
friction MuJoCo gives its own time constant): on the normal contact's, MuJoCo's friction is a
viscous reference and a loaded sole creeps; timestep 0.2 ms (five per control tick; a time constant
must exceed two steps), Euler integration (MuJoCo's default, implicit in the contact's damping).

mujoco is imported lazily, here only: the rest of the runtime does not need it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from contract.layouts import STANCE_MARGINS, TORQUES

from ..core.controller import DEFAULT_LAW
from ..core.errors import InputError
from ..core.modes import Mode
from .result import Event, Failure, FailureKind, SimResult, WaypointVisit, _clean, kinetic_energy
from .simulator import SimConfig, Simulator, _PhaseMark, prepare, sim_config

SM = STANCE_MARGINS

FOOT_MASS = 0.05        # kg per foot (the model's feet are massless)
CONTACT_TIME = 0.01     # s: MuJoCo's soft-contact time constant (solref[0]), critically damped
TIMESTEP = 2e-4         # s: MuJoCo's step; five per 1 ms control tick
FRICTION = 1.0          # sole-ground friction coefficient
FRICTION_TIME = 0.002   # s: the friction dimensions' time constant (solreffriction), critically damped:
#                         a loaded sole does not creep (docs/mujoco.md, "Contact settings, and why")
SOLIMP = "0.9 0.95 0.001"     # MuJoCo's default impedance (docs/mujoco.md: harder tips light feet)
SOLE_THICKNESS = 0.02   # m: the box sole, its bottom at the ankle's height (docs/conventions.md: ankle on the sole)
SOLE_WIDTH = 0.10       # m: across the walking plane (out of the plane: no effect on the planar motion)
ANKLE_ARMATURE = 0.01   # kg m^2: the ankle motor's reflected rotor inertia (joint armature)
SWING_OMEGA = 60.0      # rad/s: the swing ankle servo's natural frequency (critically damped)
TILT_LIMIT = 0.35       # rad: a stance foot tilted more than this has tipped over (a fall)
LOAD_MARGIN = 0.1       # the loaded foot changes when the other carries this fraction of the weight more
LOAD_DWELL = 0.05       # s: and not within this long of the last change (a foot switch's debounce)
SLIDE_AFTER = 0.05      # s: a landing foot's slide is measured from its first contact to this after the load
LIFT_TIME = 0.03        # s: the loaded foot carrying no load this long: the robot is in the air (a fall)
# qpos/qvel indices of q = [pitch, hip_l, hip_r, knee_l, knee_r] (joint order of mjcf())
Q_IDX = np.array([2, 3, 6, 4, 7])
ANKLE_IDX = (5, 8)      # ankle_l, ankle_r
MOTORS = 6              # actuators 0..5: hip_l, hip_r, knee_l, knee_r, ankle_l, ankle_r (torque motors);
#                         6, 7: the ankle servos (gains switched per foot: on for the swing foot only)


def _mujoco():
    try:
        import mujoco
    except ImportError as exc:  # pragma: no cover - the tests install it
        raise ImportError("the MuJoCo plant needs the mujoco package: pip install 'mujoco>=3.1' "
                          "(or pip install -e '.[test]')") from exc
    return mujoco


def _positive(value, name, hi=None):
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {value!r}") from None
    if isinstance(value, bool) or not math.isfinite(x) or x <= 0 or (hi is not None and x > hi):
        raise InputError(f"{name} must be a finite number > 0{'' if hi is None else f' and <= {hi}'}, "
                         f"got {value!r}")
    return x


def _rod(name, mass, length, up):
    """A uniform slender rod from the body's origin along +z (up) or -z: CoM at mid-length, m l^2/12
    about the pitch axis (docs/conventions.md); a small positive value about its own axis (MuJoCo needs one)."""
    s, i = (1.0 if up else -1.0), mass * length ** 2 / 12.0
    return (f'<inertial pos="0 0 {s * length / 2!r}" mass="{mass!r}" diaginertia="{i!r} {i!r} 1e-6"/>'
            f'<geom name="{name}" type="capsule" size="0.02" fromto="0 0 0 0 0 {s * length!r}" '
            f'contype="0" conaffinity="0" mass="0"/>')


def foot_inertia(foot_mass, w_heel, w_toe):
    """(CoM x, CoM z, inertia about the CoM) of the foot as a uniform box sole (heel to toe,
    SOLE_THICKNESS thick, bottom at the ankle)."""
    L, hz = w_heel + w_toe, SOLE_THICKNESS / 2
    return (w_toe - w_heel) / 2, hz, foot_mass * (L ** 2 + SOLE_THICKNESS ** 2) / 12


def mjcf(params, layout, foot_mass=FOOT_MASS, contact_time=CONTACT_TIME, timestep=TIMESTEP,
         friction=FRICTION, armature=None, friction_time=FRICTION_TIME) -> str:
    """The MJCF of the biped for parameter vector `params` (layout `layout`, model.params.LAYOUT).
    Joint order: root_x, root_z (the hip's world position), root_pitch (theta_body), hip_l, knee_l,
    ankle_l, hip_r, knee_r, ankle_r. Each sole meets the ground through an explicit contact pair:
    the friction dimensions get their own time constant `friction_time` (MuJoCo's solreffriction,
    which only the elliptic cone honours; None: the normal contact's, with which a loaded foot
    creeps)."""
    P = {n: float(v) for n, v in zip(layout, params)}
    armature = ANKLE_ARMATURE if armature is None else float(armature)
    cx, cz, iy = foot_inertia(foot_mass, P["w_heel"], P["w_toe"])
    hx, hz = (P["w_heel"] + P["w_toe"]) / 2, SOLE_THICKNESS / 2
    solref = f'{contact_time!r} 1'
    solref_friction = "0 0" if friction_time is None else f'{float(friction_time)!r} 1'   # "0 0": solref's

    def leg(side):
        lt, ls = P["l_thigh_" + side], P["l_shank_" + side]
        return (f'<body name="thigh_{side}"><joint name="hip_{side}"/>'
                f'{_rod("thigh_" + side, P["m_thigh_" + side], lt, False)}'
                f'<body name="shank_{side}" pos="0 0 {-lt!r}"><joint name="knee_{side}"/>'
                f'{_rod("shank_" + side, P["m_shank_" + side], ls, False)}'
                f'<body name="foot_{side}" pos="0 0 {-ls!r}"><joint name="ankle_{side}" armature="{armature!r}"/>'
                f'<inertial pos="{cx!r} 0 {cz!r}" mass="{foot_mass!r}" diaginertia="{iy!r} {iy!r} {iy!r}"/>'
                f'<geom name="sole_{side}" type="box" size="{hx!r} {SOLE_WIDTH / 2!r} {hz!r}" '
                f'pos="{cx!r} 0 {hz!r}" contype="0" conaffinity="0" mass="0"/></body></body></body>')

    motors = "".join(f'<motor name="{j}" joint="{j}"/>' for j in
                     ("hip_l", "hip_r", "knee_l", "knee_r", "ankle_l", "ankle_r"))
    servos = "".join(f'<general name="servo_{s}" joint="ankle_{s}" gainprm="0" biastype="affine" '
                     f'biasprm="0 0 0"/>' for s in "lr")
    pairs = "".join(f'<pair geom1="sole_{s}" geom2="ground" condim="3" '
                    f'friction="{friction!r} {friction!r} 0.005 0.0001 0.0001" solref="{solref}" '
                    f'solreffriction="{solref_friction}" solimp="{SOLIMP}"/>' for s in "lr")
    return f"""<mujoco model="gbmpc_biped">
  <compiler angle="radian" autolimits="true" boundmass="0" boundinertia="0"/>
  <option timestep="{timestep!r}" integrator="Euler" cone="elliptic" gravity="0 0 {-P['g']!r}"/>
  <default><joint type="hinge" axis="0 -1 0" limited="false"/><motor ctrllimited="false"/>
    <general ctrllimited="false"/></default>
  <worldbody>
    <geom name="ground" type="plane" size="50 1 0.1" contype="0" conaffinity="0"/>
    <body name="torso">
      <joint name="root_x" type="slide" axis="1 0 0"/><joint name="root_z" type="slide" axis="0 0 1"/>
      <joint name="root_pitch"/>{_rod("torso", P["m_body"], P["l_body"], True)}
      {leg("l")}
      {leg("r")}
    </body>
  </worldbody>
  <contact>{pairs}</contact>
  <actuator>{motors}{servos}</actuator>
</mujoco>"""


class MujocoBiped:
    """The MuJoCo model and data of one robot, and the mapping to the model's coordinates."""

    def __init__(self, params, layout, foot_mass=FOOT_MASS, contact_time=CONTACT_TIME, timestep=TIMESTEP,
                 friction=FRICTION, armature=None, friction_time=FRICTION_TIME):
        mj = _mujoco()
        self.mj = mj
        self.layout = list(layout)
        self.P = {n: float(v) for n, v in zip(layout, params)}
        self.xml = mjcf(params, layout, foot_mass, contact_time, timestep, friction, armature, friction_time)
        self.model = mj.MjModel.from_xml_string(self.xml)
        self.data = mj.MjData(self.model)
        self.timestep = timestep
        self.foot_body = [self.model.body("foot_" + s).id for s in "lr"]
        self.sole = [self.model.geom("sole_" + s).id for s in "lr"]
        self.torso = self.model.body("torso").id
        cx, cz, iy = foot_inertia(foot_mass, self.P["w_heel"], self.P["w_toe"])
        i_ankle = iy + foot_mass * (cx ** 2 + cz ** 2) + float(self.model.dof_armature[ANKLE_IDX[0]])
        self.servo_kp, self.servo_kd = i_ankle * SWING_OMEGA ** 2, 2 * i_ankle * SWING_OMEGA
        self._f6 = np.zeros(6)

    # ---- state --------------------------------------------------------------------------------
    def set_state(self, q, v, stance: str, feet_rel) -> None:
        """The model's state (q, v) with the stance ankle at the origin on the ground, both feet flat
        (each foot's absolute angle 0). feet_rel: Model.feet(q), ankles relative to the hip."""
        d = self.data
        k = Mode(stance).leg
        d.qpos[:] = 0
        d.qvel[:] = 0
        d.qpos[0], d.qpos[1] = -feet_rel[k][0], -feet_rel[k][1]
        d.qpos[Q_IDX] = q
        d.qvel[Q_IDX] = v
        # the hip's velocity with the stance ankle fixed is set by the caller's v through the
        # kinematics: v_hip = -J v (computed numerically below)
        for s, (ih, ik) in enumerate(((1, 3), (2, 4))):
            d.qpos[ANKLE_IDX[s]] = -(q[0] + q[ih] + q[ik])
            d.qvel[ANKLE_IDX[s]] = -(v[0] + v[ih] + v[ik])
        self.mj.mj_forward(self.model, d)
        # hip velocity: the stance ankle's world velocity must be zero
        jp = np.zeros((3, self.model.nv))
        self.mj.mj_jacBody(self.model, d, jp, None, self.foot_body[k])
        vel = jp @ d.qvel
        d.qvel[0] -= vel[0]
        d.qvel[1] -= vel[2]
        self.mj.mj_forward(self.model, d)

    def measure(self) -> np.ndarray:
        """x = [q; v] as a robot measures it: joint encoders (hips, knees) and the IMU (pitch, rate)."""
        d = self.data
        return np.concatenate([d.qpos[Q_IDX], d.qvel[Q_IDX]])

    def hip(self) -> np.ndarray:
        return np.array([self.data.qpos[0], self.data.qpos[1]])

    def ankles(self) -> np.ndarray:
        """World ankle positions (2, 2), rows left, right (x forward, y up)."""
        xp = self.data.xpos
        return np.array([[xp[b][0], xp[b][2]] for b in self.foot_body])

    def foot_angles(self) -> np.ndarray:
        """Each foot's absolute angle (counter-clockwise, 0 flat)."""
        qp = self.data.qpos
        return np.array([qp[2] + qp[3] + qp[4] + qp[5], qp[2] + qp[6] + qp[7] + qp[8]])

    def foot_rates(self) -> np.ndarray:
        qv = self.data.qvel
        return np.array([qv[2] + qv[3] + qv[4] + qv[5], qv[2] + qv[6] + qv[7] + qv[8]])

    def contact(self):
        """Per foot: the ground's force on it in world axes (2, 2) [x, y], the centre of pressure's
        world x (2,) (nan without load), the deepest penetration (m) and contact count."""
        mj, m, d = self.mj, self.model, self.data
        force = np.zeros((2, 2))
        moment_x = np.zeros(2)
        depth = 0.0
        n = np.zeros(2, int)
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = c.geom1, c.geom2
            if g1 in self.sole:
                foot, sign = self.sole.index(g1), -1.0
            elif g2 in self.sole:
                foot, sign = self.sole.index(g2), 1.0
            else:
                continue
            mj.mj_contactForce(m, d, i, self._f6)
            fr = np.asarray(c.frame).reshape(3, 3)
            fw = sign * (fr.T @ self._f6[:3])   # the force on the foot, world
            force[foot, 0] += fw[0]
            force[foot, 1] += fw[2]
            moment_x[foot] += fw[2] * c.pos[0]
            depth = max(depth, -float(c.dist))
            n[foot] += 1
        with np.errstate(invalid="ignore", divide="ignore"):
            cop = np.where(force[:, 1] > 1e-9, moment_x / np.where(force[:, 1] > 1e-9, force[:, 1], 1), np.nan)
        return force, cop, depth, n

    def stance_velocity(self, foot: int) -> float:
        """Horizontal speed of a foot's ankle (m/s): slip while it is loaded."""
        jp = np.zeros((3, self.model.nv))
        self.mj.mj_jacBody(self.model, self.data, jp, None, self.foot_body[foot])
        return float((jp @ self.data.qvel)[0])

    # ---- actuation ----------------------------------------------------------------------------
    def actuate(self, u, stance: str) -> None:
        """u = u_I (hips, knees, stance ankle; docs/conventions.md signs); the swing ankle's servo keeps its sole
        parallel to the ground (setpoint and rate target from the measured angles, once per call)."""
        m, d = self.model, self.data
        k = Mode(stance).leg
        ctrl = d.ctrl
        ctrl[0:4] = u[:4]
        ctrl[4 + k] = -u[4]           # the ankle torque on the shank; MuJoCo's on the foot
        ctrl[4 + (1 - k)] = 0.0
        for s in (0, 1):
            on = s != k
            kp, kd = (self.servo_kp, self.servo_kd) if on else (0.0, 0.0)
            a = 6 + s
            m.actuator_gainprm[a, 0] = kp
            m.actuator_biasprm[a, 1] = -kp
            m.actuator_biasprm[a, 2] = -kd
            # the ankle angle and rate that make the foot's absolute angle and rate zero
            ja = ANKLE_IDX[s]
            rel = d.qpos[ja] - self.foot_angles()[s]
            rate = d.qvel[ja] - self.foot_rates()[s]
            ctrl[a] = rel + (kd / kp) * rate if on else 0.0

    def step(self, n: int = 1) -> None:
        self.mj.mj_step(self.model, self.data, n)

    def forward(self) -> None:
        self.mj.mj_forward(self.model, self.data)


@dataclass
class MujocoResult(SimResult):
    """A SimResult from the MuJoCo plant, with what only a soft-contact plant has (docs/mujoco.md).

    contact: touchdowns [(first contact time, load time)] of every landing foot; slides (m, the
    landing ankle's x from its first contact to SLIDE_AFTER after the load switch); largest
    penetration (m), stance-foot slip (m/s, largest |ankle speed| while loaded, outside the first
    `settle` s after each landing) and foot tilt (rad, while loaded); the largest normal force (N).
    foot_tilt (K,): the stance foot's absolute angle at every tick.
    """

    contact: dict = field(default_factory=dict)
    foot_tilt: Optional[np.ndarray] = None

    def summary(self) -> dict:
        out = super().summary()
        out["contact"] = _clean(self.contact)
        return out


class MujocoSimulator(Simulator):
    """One MuJoCo run: the scenario's bookkeeping of the project's simulator (phases, rest, strides,
    waypoints, segments, the per-phase numbers), the plant replaced. Use `simulate_mujoco()`."""

    def __init__(self, model, graphs, scenario, config: SimConfig, foot_mass=FOOT_MASS,
                 contact_time=CONTACT_TIME, timestep=TIMESTEP, friction=FRICTION, tilt_limit=TILT_LIMIT,
                 friction_time=FRICTION_TIME):
        # Not Simulator.__init__: no compiled tick loop here. The attributes its bookkeeping uses:
        self._plant_and_controller(model, graphs, scenario, config)   # the same robot and draws
        self.events, self.waypoints, self.segments = [], [], []
        self.phase_marks = []
        self.failure: Optional[Failure] = None
        self.tilt_limit = tilt_limit
        idx = {n: i for i, n in enumerate(graphs.param_layout)}
        self.w_toe, self.w_heel = self.pp[idx["w_toe"]], self.pp[idx["w_heel"]]
        self.substeps = int(round(config.dt / timestep))
        if self.substeps < 1 or abs(self.substeps * timestep - config.dt) > 1e-12:
            raise InputError(f"dt ({config.dt}) must be a whole number of MuJoCo timesteps ({timestep})")
        self._u_last = np.zeros(len(TORQUES))
        self.plant = MujocoBiped(self.pp, graphs.param_layout, foot_mass, contact_time, timestep, friction,
                                 friction_time=friction_time)
        self.weight = float(self.plant.model.body_subtreemass[self.plant.torso] * self.pp[idx["g"]])

    def run(self) -> "MujocoResult":
        self.execute()
        return self.judged(self.result())

    def execute(self):
        g, ctrl, pl, cfg = self.g, self.ctrl, self.plant, self.cfg
        dt = cfg.dt
        node = g.index(self.sc.start)
        x0 = np.array(g.waypoints[node], dtype=np.float64)
        self.mode = Mode(str(g.modes[node]))
        pl.set_state(x0[:5], x0[5:], self.mode, self.m.feet(x0[:5], self.pp))
        self.t, self.sx = 0.0, 0.0
        self.phase, self.phase_impacts, self.rest_since = 0, 0, None
        self.phase_marks.append(_PhaseMark(0, 0.0))
        seg = ctrl.start(0.0, x0, self.mode, node)
        self._note_segment(seg)
        self.waypoints.append(WaypointVisit(0.0, g.waypoint_names[node], 0.0))
        rows = {k: [] for k in ("t", "x", "mode", "u", "lam", "mar", "hip", "ankles", "tilt")}
        touch = {"first": [None, None], "list": [], "x0": [None, None], "slides": [], "pending": []}
        airborne = [self.mode is not Mode.L, self.mode is not Mode.R]
        unloaded_since = None
        last_landing = 0.0
        stats = {"penetration": 0.0, "slip": 0.0, "tilt": 0.0, "peak_force": 0.0}
        pushes, push_i, k = cfg.pushes, 0, 0
        settle = ctrl.landing_settle or 0.02
        log = lambda u=None: self._log(rows, t, x, u, force, cop_w, ank, hip, tilt)
        while True:
            t = k * dt
            self.t = t
            x = pl.measure()
            force, cop_w, depth, ncon = pl.contact()
            ank = pl.ankles()
            hip = pl.hip()
            tilt = pl.foot_angles()
            st = self.mode.leg
            other = 1 - st
            for f in (0, 1):
                if ncon[f] == 0:
                    airborne[f], touch["first"][f] = True, None
                elif airborne[f] and touch["first"][f] is None:
                    touch["first"][f], touch["x0"][f] = t, float(ank[f, 0])
            while touch["pending"] and t >= touch["pending"][0][0]:
                _, f, x_first = touch["pending"].pop(0)
                touch["slides"].append(float(ank[f, 0]) - x_first)
            # which foot carries the load (foot force sensors): the other one when it carries clearly
            # more, and not again within LOAD_DWELL of the last change
            landed = (force[other, 1] > force[st, 1] + LOAD_MARGIN * self.weight
                      and t - last_landing >= LOAD_DWELL)
            stats["penetration"] = max(stats["penetration"], depth)
            stats["peak_force"] = max(stats["peak_force"], float(force[:, 1].max()))
            if not np.isfinite(x).all():
                self._fail(FailureKind.NON_FINITE, t, "non-finite state (numerical failure)")
                break
            if landed:
                ev = self.mode.event
                self.events.append(Event(t, ev))
                first = touch["first"][other]
                touch["list"].append((first if first is not None else t, t))
                x_first = touch["x0"][other] if first is not None else float(ank[other, 0])
                touch["pending"].append((t + SLIDE_AFTER, other, x_first))
                touch["first"][other] = None
                airborne[other] = False
                last_landing = t
                self.mode = self.mode.other
                st, other = other, st
                self.phase_impacts += 1
                ph = self.sc.phases[self.phase]
                if ph.strides is not None and self.phase_impacts >= ph.strides:
                    if not self._next_phase():
                        log()
                        break
                if self._unsettled():
                    break
            # fall checks on what the plant does (not on what the controller sees)
            if hip[1] - max(0.0, ank[st, 1]) < cfg.hip_min:
                self._fail(FailureKind.HIP_LOW, t, f"the hip dropped below {cfg.hip_min} m above the stance ankle")
                break
            if abs(tilt[st]) > self.tilt_limit:
                kind = FailureKind.TOE if tilt[st] < 0 else FailureKind.HEEL
                self._fail(kind, t, f"the stance foot tipped over ({math.degrees(tilt[st]):+.1f} deg, "
                                    f"{'toe' if tilt[st] < 0 else 'heel'} down)")
                break
            if force[st, 1] <= 0:
                unloaded_since = t if unloaded_since is None else unloaded_since
                if t - unloaded_since > LIFT_TIME:
                    self._fail(FailureKind.LIFT_OFF, t,
                               f"no foot carries the robot for {LIFT_TIME} s (it left the ground)")
                    break
            else:
                unloaded_since = None
            if t - last_landing > settle and force[st, 1] > 0:
                stats["slip"] = max(stats["slip"], abs(pl.stance_velocity(st)))
                stats["tilt"] = max(stats["tilt"], abs(float(tilt[st])))
            seg = ctrl.segment
            if seg.impact and t - seg.t0 > seg.h + cfg.late_limit + 1e-9:
                self._fail(FailureKind.LATE, t,
                           f"no landing within {cfg.late_limit} s after the planned {seg.h:.4f} s edge "
                           f"{g.waypoint_names[seg.source]}->{g.waypoint_names[seg.target]}")
                break
            if t >= cfg.max_time:
                self._fail(FailureKind.MAX_TIME, t, f"the scenario did not finish within max_time = {cfg.max_time} s")
                break
            # an arrival at an ordinary waypoint: the scenario's rest logic first (as the project's
            # simulator: a switch takes effect at the waypoint)
            stop = False
            while not landed and not seg.impact and t - seg.t0 >= seg.h - 1e-12:
                if self._arrival(seg, x):
                    stop = True
                    break
                seg = ctrl.arrive(seg.t0 + seg.h, x)
                self._note_segment(seg)
            if stop or self.failure is not None:
                log()
                break
            prev = ctrl.segment
            u = ctrl.step(t, x, self.mode)
            seg = ctrl.segment
            if seg is not prev:
                self._note_segment(seg)
                if landed:
                    node = seg.source
                    self.waypoints.append(WaypointVisit(t, g.waypoint_names[node],
                                                        float(np.linalg.norm(seg.xs - g.waypoints[node]))))
            if cfg.noise > 0:
                u = u + np.linalg.norm(u) * self.rng.uniform(-cfg.noise, cfg.noise, size=len(TORQUES))
            log(u)
            pl.actuate(u, self.mode)
            n = self.substeps
            if push_i < len(pushes) and pushes[push_i].t < t + dt - 1e-12:
                p = pushes[push_i]
                push_i += 1
                # the impulse as a force over one MuJoCo step at the body's centre of mass
                pl.data.xfrc_applied[pl.torso, 0] = p.impulse_x / pl.timestep
                pl.data.xfrc_applied[pl.torso, 2] = p.impulse_y / pl.timestep
                pl.step(1)
                pl.data.xfrc_applied[pl.torso, :] = 0
                n -= 1
            pl.step(n)
            k += 1
        self.contact_stats = {
            "touchdowns": touch["list"],
            "load_delay_max": max((b - a for a, b in touch["list"]), default=0.0),
            "slides": touch["slides"],
            "slide_max": max((abs(v) for v in touch["slides"]), default=0.0),
            "penetration_max": stats["penetration"], "slip_max": stats["slip"],
            "tilt_max": stats["tilt"], "normal_force_max": stats["peak_force"],
        }
        self.rows = rows

    def _log(self, rows, t, x, ctrl_u, force, cop_w, ank, hip, tilt):
        st = self.mode.leg
        # the last row of a run (no new torque computed): the torque held from the tick before
        u = self._u_last if ctrl_u is None else ctrl_u
        self._u_last = np.array(u, float)
        lam = force[st]
        cop = cop_w[st] - ank[st, 0] if np.isfinite(cop_w[st]) else np.nan
        ly = lam[1]
        mar = np.zeros(len(SM))
        mar[SM.lambda_y], mar[SM.cop] = ly, cop
        mar[SM.toe_margin], mar[SM.heel_margin] = self.w_toe - cop, cop + self.w_heel
        mar[SM.clearance] = ank[1 - st, 1] - ank[st, 1]
        mar[SM.friction_ratio] = abs(lam[0]) / ly if ly > 0 else np.nan
        for key, val in (("t", t), ("x", x.copy()), ("mode", self.mode.value), ("u", np.array(u, float)),
                         ("lam", lam.copy()), ("mar", mar), ("hip", hip), ("ankles", ank), ("tilt", tilt[st])):
            rows[key].append(val)

    def result(self) -> "MujocoResult":
        R = self.rows
        t = np.array(R["t"], float)
        K = len(t)
        x = np.array(R["x"], float).reshape(K, 10)
        mode = np.array(R["mode"], dtype="<U1")
        u = np.array(R["u"], float).reshape(K, len(TORQUES))
        lam = np.array(R["lam"], float).reshape(K, 2)
        mar = np.array(R["mar"], float).reshape(K, len(SM))
        hip = np.array(R["hip"], float).reshape(K, 2)
        ankles = np.array(R["ankles"], float).reshape(K, 2, 2)
        m, pp = self.m, self.pp.copy()
        phases = self._phases(t, x, mode, u, mar, hip, ankles)
        return MujocoResult(t=t, x=x, mode=mode, u=u, lam=lam, margins=mar, hip=hip, ankles=ankles,
                            kinetic=lambda: kinetic_energy(m, x, mode, pp), events=list(self.events), waypoints=list(self.waypoints),
                            segments=list(self.segments), phases=phases, success=self.failure is None,
                            failure=self.failure, params_plant=self.pp.copy(),
                            params_controller=self.pc.copy(), settings=dict(self.settings),
                            contact=self.contact_stats, foot_tilt=np.array(R["tilt"], float))


def simulate_mujoco(scenario=None, noise: float = 0.0, model_error: float = 0.0, seed: int = 0, *,
                    model=None, graphs=None, dt: float = 1e-3, law: str = DEFAULT_LAW, plant_params=None,
                    pushes=(), late_limit: float = 0.15, hip_min: float = 0.35, max_time: float = 120.0,
                    controller_options: Optional[dict] = None, model_error_legs: str = "alike",
                    foot_mass: float = FOOT_MASS, contact_time: float = CONTACT_TIME,
                    timestep: float = TIMESTEP, friction: float = FRICTION,
                    tilt_limit: float = TILT_LIMIT, friction_time: Optional[float] = FRICTION_TIME,
                    config: Optional[SimConfig] = None) -> MujocoResult:
    """runtime.simulate's scenarios, laws, noise, model error and pushes on the MuJoCo plant (module
    doc; docs/mujoco.md); the same SimResult (a MujocoResult: plus `contact` and `foot_tilt`).

    Parameters
    ----------
    scenario, noise, model_error, seed, model, graphs, dt, law, plant_params, pushes, late_limit,
    hip_min, max_time, controller_options, model_error_legs, config
        As runtime.simulate (friction_limit does not apply: the friction is MuJoCo's). The controller
        options include the landing rule's (landing, landing_settle).
    foot_mass : float
        kg per foot, > 0.
    contact_time : float
        The soft contact's time constant (s), at least two MuJoCo timesteps.
    timestep : float
        MuJoCo's step (s); dt must be a whole number of them.
    friction : float
        The sole-ground friction coefficient.
    tilt_limit : float
        A stance foot tilted more than this (rad) has tipped over: a fall.
    friction_time : float or None
        The friction dimensions' time constant (s), at least two MuJoCo timesteps; None: the normal
        contact's (MuJoCo's default, with which a loaded sole creeps; docs/mujoco.md).

    A run fails (with its kind, time and cause) when the hip drops below hip_min above the stance
    ankle, the stance foot tips over, no foot carries the robot for LIFT_TIME, a heel strike does not
    land late_limit after its plan, a rest phase does not come to rest, or a number stops being
    finite. The contact itself is MuJoCo's: a CoP at the sole's edge is a foot that rolls, not a stop.

    Raises
    ------
    InputError
        Bad numbers (a foot mass <= 0, a contact faster than two steps, ...), an unknown option.
    """
    if config is None:
        # The online estimator fits the rigid model; here it would absorb the feet's mass and the
        # contact's compliance into the link parameters (docs/mujoco.md): off unless asked for.
        opts = {"estimate": False, **(controller_options or {})}
        config = sim_config(noise=noise, model_error=model_error, model_error_legs=model_error_legs, seed=seed,
                            dt=dt, law=law, plant_params=plant_params, pushes=pushes, late_limit=late_limit,
                            hip_min=hip_min, max_time=max_time, controller_options=opts)
    foot_mass = _positive(foot_mass, "foot_mass", 10.0)
    timestep = _positive(timestep, "timestep", 0.01)
    contact_time = _positive(contact_time, "contact_time", 1.0)
    if contact_time < 2 * timestep:
        raise InputError(f"contact_time ({contact_time} s) must be at least two MuJoCo timesteps "
                         f"({2 * timestep} s); MuJoCo stiffens a faster contact silently")
    friction = _positive(friction, "friction", 10.0)
    tilt_limit = _positive(tilt_limit, "tilt_limit", math.pi / 2)
    if friction_time is not None:
        friction_time = _positive(friction_time, "friction_time", 1.0)
        if friction_time < 2 * timestep:
            raise InputError(f"friction_time ({friction_time} s) must be at least two MuJoCo timesteps "
                             f"({2 * timestep} s), or None for the normal contact's")
    model, graphs, sc = prepare(model, graphs, scenario, config)
    sim = MujocoSimulator(model, graphs, sc, config, foot_mass, contact_time, timestep, friction, tilt_limit,
                          friction_time)
    sim.settings = dict(config.settings(sc.name), plant="mujoco", foot_mass=foot_mass,
                        contact_time=contact_time, timestep=timestep, friction=friction,
                        tilt_limit=tilt_limit, friction_time=friction_time, landing=config.controller.landing,
                        landing_settle=config.controller.landing_settle)
    return sim.run()


__all__ = ["simulate_mujoco", "MujocoBiped", "MujocoResult", "MujocoSimulator", "mjcf", "FOOT_MASS",
           "CONTACT_TIME", "TIMESTEP"]
