"""Figures of a closed-loop run (a SimResult): the paper's stick diagram (Fig. 8) and phase curves
(Figs. 9, 10), plus joint, torque and contact-margin plots and an animated GIF.

Only numpy and matplotlib (Agg, no pyplot): figures are drawn on private `Figure` objects, so nothing
here touches global plotting state and it runs headless. Every file goes through `atomic.target`, so an
interrupted run never leaves half a PNG or GIF. Each function returns the Path it wrote.

Drawing geometry (docs/conventions.md): the body rises BODY m from the hip along (-sin th_b, cos th_b); the knee
is hip + THIGH * down(th_b + th_hip), down(phi) = (sin phi, -cos phi); the shank is drawn to the logged
ankle, so a robot with slightly different leg lengths (model-error runs) still stands on its feet.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from contract.atomic import target
from contract.layouts import STANCE_MARGINS as SM

BODY, THIGH = 0.5, 0.4          # m, drawing lengths (paper Table 1)
W_DEFAULT = 0.15                # m, heel/toe length when the margins do not tell it
C_LEFT, C_RIGHT, C_BODY = "tab:blue", "tab:orange", "0.15"
C_FAIL = "red"


# ----------------------------------------------------------------------------- helpers

def _figure(width: float, height: float):
    """A pyplot-free figure with an Agg canvas (no global state, safe in threads and headless)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(width, height))
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path, dpi: int = 120) -> Path:
    path = Path(path)
    with target(path, suffix=path.suffix or ".png") as tmp:
        fig.savefig(tmp, dpi=dpi)
    return path


def _phase_of(result, t: float) -> Optional[str]:
    """The name of the graph active at time t: from result.phases, else from the edge segments
    (None when the run has neither). A time after the last phase counts as the last phase."""
    phases = list(result.phases or [])
    if phases:
        for ph in phases:
            if ph.start <= t < ph.end:
                return ph.graph
        return phases[-1].graph if t >= phases[-1].start else phases[0].graph
    name = None
    for seg in result.segments or []:
        if seg.t0 <= t:
            name = seg.graph
    return name


def _widths(result, w_heel=None, w_toe=None):
    """Heel and toe lengths (m). The margins carry them (toe_margin = w_toe - cop,
    heel_margin = cop + w_heel), so plots follow the plant's own feet without the parameter layout."""
    m = np.asarray(result.margins, float).reshape(-1, len(SM))
    with np.errstate(all="ignore"):
        toe = m[:, SM.toe_margin] + m[:, SM.cop]
        heel = m[:, SM.heel_margin] - m[:, SM.cop]

    def median(w):
        w = w[np.isfinite(w)]
        return float(np.median(w)) if w.size else W_DEFAULT
    return (median(heel) if w_heel is None else w_heel), (median(toe) if w_toe is None else w_toe)


def _skeleton(result, idx):
    """World points for rows idx: body top (n,2), hip (n,2), knees (n,2,2), ankles (n,2,2)."""
    idx = np.atleast_1d(idx)
    q = np.asarray(result.x, float)[idx, :5]
    hip = np.asarray(result.hip, float)[idx]
    th = q[:, 0]
    top = hip + BODY * np.stack([-np.sin(th), np.cos(th)], axis=1)
    phi = th[:, None] + q[:, 1:3]                                   # absolute thigh angles (n,2)
    knees = hip[:, None, :] + THIGH * np.stack([np.sin(phi), -np.cos(phi)], axis=2)
    return top, hip, knees, np.asarray(result.ankles, float)[idx]


def _wrap(text: str, width_in: float, fontsize: float) -> str:
    """Text broken into lines that fit width_in inches at fontsize points (a character ~0.55 em wide)."""
    import textwrap
    return textwrap.fill(str(text), width=max(12, int(width_in * 72 / (0.55 * fontsize))))


def _impact_rows(result) -> np.ndarray:
    """Index of the row just before each impact (the next row repeats its time)."""
    t = np.asarray(result.t, float)
    return np.flatnonzero(np.diff(t) == 0.0) if len(t) > 1 else np.array([], int)


def _shade_phases(ax, result, label: bool = True):
    """Alternating grey bands per phase, graph name on top; thin lines at impacts; failure in red."""
    for i, ph in enumerate(result.phases or []):
        if i % 2:
            ax.axvspan(ph.start, ph.end, color="0.92", zorder=0, lw=0)
        if label:
            ax.text(ph.start, 1.01, " " + str(ph.graph), transform=ax.get_xaxis_transform(),
                    fontsize=8, va="bottom", ha="left", color="0.3", clip_on=False)
    for te, _ in result.events or []:
        ax.axvline(te, color="0.6", lw=0.5, zorder=0.5)
    if result.failure is not None:
        ax.axvline(result.failure.t, color=C_FAIL, lw=1.2)


def _fail_note(fig, result):
    """The failure's time and cause in red, bottom left of the figure (clear of data and title)."""
    if result.failure is not None:
        fig.text(0.01, 0.005, _wrap(f"failed at {result.failure.t:.2f} s: {result.failure.detail}",
                                    fig.get_figwidth() - 0.3, 8), ha="left", va="bottom", fontsize=8, color=C_FAIL)


def _label(result) -> str:
    """A short legend label from the run's settings: nominal / noise / model error."""
    s = result.settings or {}
    parts = [f"{k.replace('_', ' ')} {_fmt(s[k])}" for k in ("noise", "model_error") if s.get(k)]
    return ", ".join(parts) or "nominal"


def _fmt(v) -> str:
    return f"{v:g}" if isinstance(v, (int, float)) else str(v)


# ----------------------------------------------------------------------------- figures

def stick_diagram(result, path, every: float = 0.1, title: Optional[str] = None) -> Path:
    """Paper Fig. 8: the robot drawn every `every` s, overlaid along x, on the ground line; phase
    boundaries as thin vertical lines with the graph name; a failed run's end as a red X at the hip."""
    t = np.asarray(result.t, float)
    if len(t) == 0 or not every > 0:
        raise ValueError(f"stick_diagram: needs rows and every > 0 (got {len(t)} rows, every={every})")
    w_heel, w_toe = _widths(result)
    times = np.arange(t[0], t[-1] + 1e-9, every)
    idx = np.unique(np.append(np.minimum(np.searchsorted(t, times), len(t) - 1), len(t) - 1))
    top, hip, knees, ankles = _skeleton(result, idx)
    pts = np.concatenate([top, hip, knees.reshape(-1, 2), ankles.reshape(-1, 2)])
    x0, x1 = pts[:, 0].min() - w_heel - 0.1, pts[:, 0].max() + w_toe + 0.1
    y0, y1 = min(0.0, pts[:, 1].min()) - 0.05, pts[:, 1].max() + 0.3    # room for the phase names
    pad = max(0.0, 5.0 / 2.1 * (y1 - y0) - (x1 - x0)) / 2    # a short run still fills 6 in
    x0, x1 = x0 - pad, x1 + pad
    width = float(np.clip(2.1 * (x1 - x0) / (y1 - y0) + 1.0, 6.0, 24.0))   # axes ~2.1 in high
    fig = _figure(width, 3.0)
    ax = fig.add_subplot()
    ax.axhline(0.0, color="0.4", lw=1.0)
    for j in range(len(idx)):
        for leg, c in ((1, C_RIGHT), (0, C_LEFT)):          # left drawn last, on top
            a = ankles[j, leg]
            ax.plot([hip[j, 0], knees[j, leg, 0], a[0]], [hip[j, 1], knees[j, leg, 1], a[1]],
                    color=c, lw=0.8, alpha=0.8)
            ax.plot([a[0] - w_heel, a[0] + w_toe], [a[1], a[1]], color=c, lw=0.8, alpha=0.8)
        ax.plot([hip[j, 0], top[j, 0]], [hip[j, 1], top[j, 1]], color=C_BODY, lw=0.9)
    hx = np.asarray(result.hip, float)[:, 0]
    char = 0.08 * (x1 - x0) / (width - 1.0)                  # m of x per character at 8 pt
    # Phases that begin where the previous one began (a stand phase covers no ground) share one
    # boundary and one label, "stand, low", instead of two labels on one line.
    marks = []
    for ph in result.phases or []:
        k = min(int(np.searchsorted(t, ph.start)), len(t) - 1)
        if marks and abs(hx[k] - marks[-1][0]) < 2 * char:
            marks[-1][1].append(str(ph.graph))
        else:
            marks.append((hx[k], [str(ph.graph)]))
    free = [-np.inf] * 3                                     # label rows: x where each is free again
    for xk, names in marks:
        text = ", ".join(names)
        ax.axvline(xk, color="0.5", lw=0.6, ls="--")
        row = next((i for i, f in enumerate(free) if xk >= f), int(np.argmin(free)))
        free[row] = xk + char * (len(text) + 2)
        ax.text(xk, y1 - row * 0.1 * (y1 - y0), " " + text, fontsize=8, va="top",
                ha="left", color="0.3", bbox=dict(fc="white", ec="none", alpha=0.8, pad=0.3))
    if result.failure is not None:
        k = min(int(np.searchsorted(t, result.failure.t)), len(t) - 1)
        h = np.asarray(result.hip, float)[k]
        ax.plot(h[0], h[1], "x", color=C_FAIL, ms=12, mew=2.5)
        # The note stays inside the axes: it runs away from the nearer edge, wrapped to the room there.
        left = h[0] < (x0 + x1) / 2
        room = ((x1 - h[0]) if left else (h[0] - x0)) / (x1 - x0) * (width - 1.0)
        ax.text(h[0], h[1] + 0.08, _wrap(f"fell: {result.failure.detail}", max(room - 0.2, 1.5), 8),
                color=C_FAIL, fontsize=8, ha="left" if left else "right", va="bottom",
                bbox=dict(fc="white", ec="none", alpha=0.8, pad=0.3), clip_on=True)
    ax.plot([], [], color=C_LEFT, label="left leg")
    ax.plot([], [], color=C_RIGHT, label="right leg")
    # Legend below the axes, so a long (wrapped) title above never runs under it.
    ax.legend(loc="upper right", bbox_to_anchor=(1.0, -0.12), fontsize=7, frameon=False, ncol=2,
              borderaxespad=0.1)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(_wrap(title or f"Gait, every {every:g} s ({result.duration:.1f} s, {len(result.events)} steps)",
                       width - 0.8, 10), fontsize=10, loc="left")
    fig.tight_layout()
    return _save(fig, path, dpi=150)


def phase_curve(results, path, labels: Optional[Sequence[str]] = None, title: Optional[str] = None,
                frame: str = "lr") -> Path:
    """Paper Figs. 9/10: the state projected on (foot x, foot y, kinetic energy). frame="swing": the
    swing foot (the non-stance one) relative to the hip, so every step traces the same arc; frame="lr":
    the right ankle relative to the left one, as in the paper. Impacts are dots at the landing (the
    line is broken there; in "lr" the energy drop is dotted); a failed run's end is a red X. Several
    results overlay (Fig. 10), labelled from their settings unless `labels` is given."""
    from mpl_toolkits.mplot3d import Axes3D  # noqa: F401  (registers the 3-d projection)
    if frame not in ("swing", "lr"):
        raise ValueError(f"phase_curve: frame must be 'swing' or 'lr', got {frame!r}")
    results = [results] if not isinstance(results, (list, tuple)) else list(results)
    labels = list(labels) if labels is not None else [_label(r) for r in results]
    if len(labels) != len(results):
        raise ValueError(f"phase_curve: {len(labels)} labels for {len(results)} results")
    # Several runs side by side on the same axis limits (overlaid they hide each other: the runs
    # differ by a few per cent), up to three per row.
    runs = [(r, lab) for r, lab in zip(results, labels) if len(r.t)]
    ncol = min(3, max(1, len(runs)))
    nrow = -(-max(1, len(runs)) // ncol)
    fig = _figure(7.0 if ncol == 1 else 4.6 * ncol, 5.5 if ncol == 1 else 4.6 * nrow + 0.6)
    colors = ["tab:blue", "tab:green", "tab:purple", "tab:brown", "tab:olive", "tab:cyan"]
    curves = []
    for i, (r, lab) in enumerate(runs):
        an, hip = np.asarray(r.ankles, float), np.asarray(r.hip, float)
        if frame == "swing":
            swing = np.where(np.asarray(r.mode) == "L", 1, 0)
            p = an[np.arange(len(an)), swing] - hip
        else:
            p = an[:, 1] - an[:, 0]
        curves.append((r, lab, colors[i % len(colors)], p, np.asarray(r.kinetic, float)))
    if curves:
        allp = np.concatenate([c[3] for c in curves])
        allk = np.concatenate([c[4] for c in curves])
        lims = [(float(np.nanmin(v)), float(np.nanmax(v))) for v in (allp[:, 0], allp[:, 1], allk)]
    name = "swing foot - hip" if frame == "swing" else "right - left ankle"
    from matplotlib.lines import Line2D
    for i, (r, lab, c, p, ke) in enumerate(curves or [(None, None, None, None, None)]):
        ax = fig.add_subplot(nrow, ncol, i + 1, projection="3d")
        if r is not None:
            pre = _impact_rows(r)
            cuts = np.concatenate([[0], pre + 1, [len(ke)]])
            for a_, b_ in zip(cuts[:-1], cuts[1:]):
                ax.plot(p[a_:b_, 0], p[a_:b_, 1], ke[a_:b_], color=c, lw=1.0)
            for k in pre if frame == "lr" else ():   # in "swing" the jump is a relabelling of feet
                ax.plot(p[[k, k + 1], 0], p[[k, k + 1], 1], ke[[k, k + 1]], color=c, lw=0.6, ls=":")
            if len(pre):
                ax.scatter(p[pre, 0], p[pre, 1], ke[pre], color=c, s=10, depthshade=False)
            handles = [Line2D([], [], color=c, lw=1.0, label=lab),
                       Line2D([], [], color=c, marker="o", ls="none", ms=4, label="just before an impact")]
            if frame == "lr":
                handles.append(Line2D([], [], color=c, lw=0.6, ls=":", label="the impact's energy jump"))
            if r.failure is not None:
                ax.scatter([p[-1, 0]], [p[-1, 1]], [ke[-1]], color=C_FAIL, marker="x", s=80,
                           linewidths=2.5, depthshade=False)
                handles.append(Line2D([], [], color=C_FAIL, marker="x", ls="none", ms=8, mew=2.5,
                                      label=_wrap(f"failed: {r.failure.detail}", 3.5, 7)))
            ax.legend(handles=handles, fontsize=7, loc="upper left")
            for setlim, (lo, hi) in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), lims):
                pad = 0.03 * (hi - lo) or 0.01
                setlim(lo - pad, hi + pad)
        ax.set_xlabel(f"foot_x (m)\n{name}", fontsize=8)
        ax.set_ylabel("foot_y (m)", fontsize=8)
        ax.set_zlabel("kinetic energy (J)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.view_init(elev=22, azim=-60)
        if ncol == 1:
            ax.set_title(_wrap(title or "Phase curve", 6.5, 10), fontsize=10)
    if ncol == 1:
        fig.subplots_adjust(left=0.0, right=0.95, bottom=0.05, top=0.93)
    else:
        fig.suptitle(_wrap(title or "Phase curves", fig.get_figwidth() - 0.5, 10), fontsize=10)
        fig.subplots_adjust(left=0.0, right=0.97, bottom=0.04, top=1 - 0.6 / fig.get_figheight(), wspace=0.12)
    return _save(fig, path, dpi=130)


def joints(result, path, title: Optional[str] = None) -> Path:
    """Joint angles (deg) and plant torques (N*m) over time, on grey bands per phase (graph name on top),
    impacts as thin lines, failure in red. Left joints blue, right orange; hips solid, knees dashed."""
    t = np.asarray(result.t, float)
    x, u = np.asarray(result.x, float), np.asarray(result.u, float)
    fig = _figure(10.0, 6.0)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    styles = [("body", C_BODY, "-"), ("hip l", C_LEFT, "-"), ("hip r", C_RIGHT, "-"),
              ("knee l", C_LEFT, "--"), ("knee r", C_RIGHT, "--")]
    for j, (name, c, ls) in enumerate(styles):
        ax1.plot(t, np.degrees(x[:, j]), color=c, ls=ls, lw=1.0, label=name)
    tstyles = styles[1:] + [("ankle (stance)", "tab:green", "-")]
    for j, (name, c, ls) in enumerate(tstyles):
        ax2.step(t, u[:, j], where="post", color=c, ls=ls, lw=0.9, label=name)
    for ax in (ax1, ax2):
        _shade_phases(ax, result, label=ax is ax1)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=6, loc="upper right", framealpha=0.8)
    ax1.set_ylabel("joint angle (deg)")
    ax2.set_ylabel("torque (N m)")
    ax2.set_xlabel("t (s)")
    if len(t) and t[-1] > t[0]:
        ax2.set_xlim(t[0], t[-1])
    _fail_note(fig, result)
    fig.suptitle(_wrap(title or "Joint angles and torques", fig.get_figwidth() - 0.5, 10), fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def margins(result, path, w_heel: Optional[float] = None, w_toe: Optional[float] = None,
            title: Optional[str] = None) -> Path:
    """Contact margins over time: lambda_y (> 0), signed CoP use (cop/w_toe ahead, cop/w_heel behind,
    within +-1), friction ratio |lambda_x|/lambda_y (no bound in the paper: its peak is reported) and
    swing-foot clearance (> 0 between impacts). Violated samples are red. w_heel, w_toe default to the
    plant's, read off the margins."""
    t = np.asarray(result.t, float)
    m = np.asarray(result.margins, float)
    w_heel, w_toe = _widths(result, w_heel, w_toe)
    cop = m[:, SM.cop]
    use = np.where(cop > 0, cop / w_toe, cop / w_heel)
    lam = m[:, SM.lambda_y]
    fr = m[:, SM.friction_ratio]
    clr = m[:, SM.clearance]
    fig = _figure(10.0, 7.0)
    axs = fig.subplots(4, 1, sharex=True)
    with np.errstate(invalid="ignore"):
        panels = [
            (lam, "$\\lambda_y$ (N)", [0.0], lam <= 0),
            (use, "CoP use\n(+toe, -heel)", [-1.0, 1.0], np.abs(use) > 1),
            (fr, "$|\\lambda_x|/\\lambda_y$", [], np.zeros(len(t), bool)),
            (clr * 100, "swing clearance\n(cm)", [0.0], clr < -1e-4),
        ]
    for ax, (y, name, limits, bad) in zip(axs, panels):
        ax.plot(t, y, color="0.2", lw=0.9)
        for lim in limits:
            ax.axhline(lim, color=C_FAIL, lw=0.8, ls="--")
        bad = bad & np.isfinite(y)
        if bad.any():
            ax.plot(t[bad], y[bad], ".", color=C_FAIL, ms=4, label=f"violated ({bad.sum()} rows)")
            ax.legend(fontsize=7, loc="upper right")
        _shade_phases(ax, result, label=ax is axs[0])
        ax.set_ylabel(name, fontsize=9)
        ax.grid(alpha=0.3)
    if np.isfinite(fr).any():
        k = int(np.argmax(np.where(np.isfinite(fr), fr, -np.inf)))
        late = t[k] > t[0] + 0.8 * (t[-1] - t[0])
        axs[2].annotate(f"max {fr[k]:.2f}", (t[k], fr[k]), fontsize=7, xytext=(-4 if late else 4, -2),
                        textcoords="offset points", va="top", ha="right" if late else "left")
    fin = use[np.isfinite(use)]
    if fin.size:
        axs[1].set_ylim(min(-1.2, fin.min() - 0.1), max(1.2, fin.max() + 0.1))
    if len(t) and t[-1] > t[0]:
        axs[-1].set_xlim(t[0], t[-1])
    axs[-1].set_xlabel("t (s)")
    _fail_note(fig, result)
    fig.suptitle(_wrap(title or f"Contact margins (heel {w_heel:.3g} m, toe {w_toe:.3g} m)",
                       fig.get_figwidth() - 0.5, 10), fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def animation(result, path, fps: int = 25, speed: float = 1.0, follow: bool = True,
              title: Optional[str] = None) -> Path:
    """An animated GIF of the walking robot, one frame per 1/fps s of video (speed x real time), with
    time and active graph in the corner. follow=True: the camera tracks the hip (ground ticks show the
    motion); False: a fixed view of the whole run. The last frame is held 1 s (a failure shows there)."""
    from matplotlib.animation import PillowWriter
    if not (int(fps) == fps and fps >= 1 and speed > 0):
        raise ValueError(f"animation: fps must be a positive integer and speed positive, got {fps}, {speed}")
    fps = int(fps)
    t = np.asarray(result.t, float)
    if len(t) == 0:
        raise ValueError("animation: the result has no rows")
    w_heel, w_toe = _widths(result)
    times = np.arange(t[0], t[-1] + 1e-9, speed / fps)
    idx = np.minimum(np.searchsorted(t, times), len(t) - 1)
    idx = np.concatenate([idx, np.full(fps, len(t) - 1)])
    top, hip, knees, ankles = _skeleton(result, idx)
    fig = _figure(6.0, 3.0)
    ax = fig.add_axes([0.02, 0.04, 0.96, 0.86])
    half = 1.7                                  # m each side of the hip: fills the 6x3 in frame
    if follow:
        gx = np.arange(np.floor(hip[:, 0].min() - half - 1), hip[:, 0].max() + half + 1, 0.25)
    else:
        xs = np.concatenate([ankles[..., 0].ravel(), top[:, 0]])
        gx = np.arange(np.floor(xs.min() - 1), xs.max() + 1, 0.25)
        ax.set_xlim(xs.min() - 0.4, xs.max() + 0.4)
    ax.set_ylim(-0.1, 1.45)
    ax.set_aspect("equal", adjustable="datalim" if not follow else "box")
    ax.set_axis_off()
    ground, = ax.plot([], [], color="0.4", lw=1.0)
    ticks, = ax.plot([], [], color="0.6", lw=0.8)
    legs = [ax.plot([], [], color=c, lw=2.5, solid_capstyle="round")[0] for c in (C_LEFT, C_RIGHT)]
    feet = [ax.plot([], [], color=c, lw=2.5)[0] for c in (C_LEFT, C_RIGHT)]
    body, = ax.plot([], [], color=C_BODY, lw=3.5, solid_capstyle="round")
    fail, = ax.plot([], [], "x", color=C_FAIL, ms=14, mew=3)
    text = ax.text(0.01, 0.98, "", transform=ax.transAxes, va="top", fontsize=9, family="monospace")
    fig.suptitle(title or "", fontsize=9)
    tk = np.stack([gx, gx - 0.06, np.full_like(gx, np.nan)], 1).ravel()
    tky = np.tile([0.0, -0.06, np.nan], len(gx))
    ticks.set_data(tk, tky)
    ground.set_data([gx[0], gx[-1]], [0.0, 0.0])
    failed = result.failure is not None          # shown on the frames of the last row
    with target(path, suffix=".gif") as tmp:
        writer = PillowWriter(fps=fps)
        with writer.saving(fig, str(tmp), dpi=80):
            for j, k in enumerate(idx):
                h = hip[j]
                if follow:
                    ax.set_xlim(h[0] - half, h[0] + half)
                for leg in (0, 1):
                    a = ankles[j, leg]
                    legs[leg].set_data([h[0], knees[j, leg, 0], a[0]], [h[1], knees[j, leg, 1], a[1]])
                    feet[leg].set_data([a[0] - w_heel, a[0] + w_toe], [a[1], a[1]])
                body.set_data([h[0], top[j, 0]], [h[1], top[j, 1]])
                tt = t[k]
                label = f"t = {tt:5.2f} s   {_phase_of(result, tt) or ''}"
                if failed and k == len(t) - 1:
                    fail.set_data([h[0]], [h[1]])
                    label += f"\nfailed: {result.failure.detail}"
                    text.set_color(C_FAIL)
                text.set_text(label)
                writer.grab_frame()
    return Path(path)
