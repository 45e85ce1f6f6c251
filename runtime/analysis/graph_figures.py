"""Figures of a graph file (a GraphSet): the waypoint set projected on the left-to-right ankle vector
(the paper's Fig. 4), each graph's successor edges over it with its cycle bold (Figs. 5-6), and the
margins every edge keeps (docs/inspect.md).

Like figures.py: numpy and matplotlib on private Agg figures, every file written through
`contract.atomic.target`, each function returns the Path it wrote. The ankles come from the file's own
parameters (docs/conventions.md: ankle = hip + l_thigh d(theta_b + theta_hip) + l_shank d(... + theta_knee),
d(phi) = (sin phi, -cos phi)), so no compiled library is needed.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from contract.graphfile import GraphSet

from .figures import _figure, _save
from .graphs import cycle, ordered

GAIT_COLOURS = ("0.35", "tab:blue", "tab:red", "tab:green", "tab:purple", "tab:brown", "tab:pink", "tab:olive",
                "tab:cyan", "tab:orange")
LANDING_SHIFT = 0.012   # m: a landing waypoint has its impact waypoint's posture; drawn this much lower


def _down(phi):
    return np.stack([np.sin(phi), -np.cos(phi)], axis=-1)


def ankles(gs: GraphSet) -> np.ndarray:
    """(n, 2, 2) ankle positions relative to the hip, rows left, right; columns x, y."""
    P = dict(zip(gs.param_layout, gs.params))
    q = np.asarray(gs.waypoints[:, :5], float)
    out = []
    for hip, knee, side in ((1, 3, "l"), (2, 4, "r")):
        a = q[:, 0] + q[:, hip]
        out.append(P[f"l_thigh_{side}"] * _down(a) + P[f"l_shank_{side}"] * _down(a + q[:, knee]))
    return np.stack(out, axis=1)


def projection(gs: GraphSet) -> np.ndarray:
    """(n, 2): the vector from the left ankle to the right ankle (the paper's Fig. 4); a landing
    waypoint, which shares its impact waypoint's posture, shifted down by LANDING_SHIFT."""
    a = ankles(gs)
    p = a[:, 1] - a[:, 0]
    landing = np.zeros(gs.n_waypoints, bool)
    landing[gs.after_impact[gs.after_impact >= 0]] = True
    p[landing, 1] -= LANDING_SHIFT
    return p


def _gait_colours(gs: GraphSet) -> dict:
    gaits = list(dict.fromkeys(["stand", *gs.gaits]))
    return {g: GAIT_COLOURS[i % len(GAIT_COLOURS)] for i, g in enumerate(gaits)}


def _waypoints(ax, gs: GraphSet, p, colours, labels=True, alpha=1.0):
    for g, c in colours.items():
        sel = [i for i, x in enumerate(gs.gaits) if x == g]
        if not sel:
            continue
        impact = [i for i in sel if gs.after_impact[i] >= 0]
        plain = [i for i in sel if gs.after_impact[i] < 0]
        ax.scatter(p[plain, 0], p[plain, 1], s=36, color=c, alpha=alpha, label=g, zorder=3)
        if impact:
            ax.scatter(p[impact, 0], p[impact, 1], s=36, facecolors="white", edgecolors=c, alpha=alpha, zorder=3,
                       linewidths=1.5)
    if labels:
        for i, nm in enumerate(gs.waypoint_names):
            # a waypoint drawn on an earlier one (a0 and b1: the same ankle vector) is labelled on the left
            twin = any(np.hypot(*(p[i] - p[j])) < 2e-3 for j in range(i))
            ax.annotate(nm, p[i], textcoords="offset points", xytext=(-14, 4) if twin else (4, 4), fontsize=8,
                        zorder=4)
    ax.set_xlabel("right ankle - left ankle, x (m)")
    ax.set_ylabel("right ankle - left ankle, y (m)")
    ax.grid(True, alpha=0.3)


def fig4_waypoints(gs: GraphSet, path, title: str = "") -> Path:
    """The waypoint set X on the left-to-right ankle vector, coloured by gait (paper Fig. 4)."""
    p = projection(gs)
    fig = _figure(7.5, 5.5)
    ax = fig.add_subplot(1, 1, 1)
    _waypoints(ax, gs, p, _gait_colours(gs))
    ax.legend(fontsize=8, loc="best", title="gait (open: heel strike)", title_fontsize=8)
    ax.set_title(title or f"Fig. 4: the {gs.n_waypoints} waypoints (landings drawn "
                          f"{LANDING_SHIFT * 1000:.0f} mm below their heel strike)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def _graph_axes(ax, gs: GraphSet, graph: str, p, colours):
    _waypoints(ax, gs, p, colours, alpha=0.8)
    succ = gs.graphs[graph].successor
    cyc = cycle(gs, graph)
    on = set(cyc)
    nxt = {w: int(gs.edges.dest[succ[w]]) for w in range(gs.n_waypoints) if succ[w] >= 0}
    cyc_edges = {(w, nxt[w]) for w in cyc}
    for w in range(gs.n_waypoints):
        e = int(succ[w])
        if e < 0:
            continue
        tg, dst = int(gs.edges.target[e]), int(gs.edges.dest[e])
        bold = (w, dst) in cyc_edges
        colour = "black" if bold else "0.45"
        if w == tg:  # a self-loop: a ring to the right of the waypoint, joined to it
            ring = p[w] + [0.045, 0.0]
            ax.plot([p[w, 0], ring[0]], [p[w, 1], ring[1]], color=colour, lw=2.5 if bold else 1.0, zorder=2)
            ax.scatter([ring[0]], [ring[1]], s=200, facecolors="white", edgecolors=colour,
                       linewidths=2.5 if bold else 1.0, zorder=2)
            ax.annotate("self-loop", ring, textcoords="offset points", xytext=(9, -3), fontsize=7, color=colour)
            continue
        ax.annotate("", xy=p[tg], xytext=p[w], zorder=2,
                    arrowprops=dict(arrowstyle="-|>", color=colour, lw=2.6 if bold else 0.9,
                                    shrinkA=5, shrinkB=5, connectionstyle="arc3,rad=0.12"))
        if dst != tg:  # the impact: at no time, to the landing waypoint
            ax.annotate("", xy=p[dst], xytext=p[tg], zorder=2,
                        arrowprops=dict(arrowstyle="-|>", color=colour, lw=1.6 if bold else 0.7,
                                        linestyle=":", shrinkA=4, shrinkB=4))
    names = " -> ".join(gs.waypoint_names[w] for w in cyc) if cyc else "none"
    ax.set_title(f"graph {graph} (gamma {gs.graphs[graph].gamma:g}): cycle {names}", fontsize=9)
    return on


def fig5_graph(gs: GraphSet, graph: str, path) -> Path:
    """One graph's successor edges on the Fig. 4 layout, its cycle bold, impacts dotted (Figs. 5-6)."""
    p = projection(gs)
    fig = _figure(7.5, 5.5)
    ax = fig.add_subplot(1, 1, 1)
    _graph_axes(ax, gs, graph, p, _gait_colours(gs))
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return _save(fig, path)


def fig6_graphs(gs: GraphSet, path) -> Path:
    """Every graph side by side on the Fig. 4 layout (the edge sets E_i of the paper's Figs. 5-6)."""
    p = projection(gs)
    names = ordered(gs)
    fig = _figure(5.2 * len(names), 4.8)
    colours = _gait_colours(gs)
    for k, g in enumerate(names):
        ax = fig.add_subplot(1, len(names), k + 1)
        _graph_axes(ax, gs, g, p, colours)
        if k == 0:
            ax.legend(fontsize=7, loc="best")
    fig.suptitle("Each graph's successor edges (bold: its cycle; dotted: an impact to the landing waypoint)",
                 fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


MARGIN_PANELS = (  # column, label, scale, limit from the config (None: none drawn), weak end
    ("clearance_min", "swing clearance above profile (mm)", 1000.0, "min"),
    ("lambda_y_min", "smallest lambda_y (N)", 1.0, "min"),
    ("cop_use_max", "largest CoP use (fraction of heel/toe)", 1.0, "max"),
    ("friction_max", "largest friction ratio", 1.0, "max"),
    ("absorbed_error", "absorbed state error (level 1)", 1.0, "min"),
)


def _limits(gs: GraphSet) -> dict:
    """The edge check's limits from the stored build configuration (absent keys: none drawn)."""
    import tomllib
    try:
        m = tomllib.loads(gs.config).get("margins", {})
    except tomllib.TOMLDecodeError:
        return {}
    P = dict(zip(gs.param_layout, gs.params))
    weight = sum(P.get(k, 0.0) for k in ("m_body", "m_thigh_l", "m_thigh_r", "m_shank_l", "m_shank_r")) * P.get("g", 9.81)
    out = {}
    if "lambda_y" in m:
        out["lambda_y_min"] = m["lambda_y"] * weight
    if "cop" in m:
        out["cop_use_max"] = m["cop"]
    if "friction" in m:
        out["friction_max"] = m["friction"]
    out["clearance_min"] = 0.0
    return out


def fig_margins(gs: GraphSet, path, n_label: int = 3) -> Path:
    """Per feasible edge, each margin it keeps (dots; filled: an edge some graph takes), the check's
    limit (red line) and the weakest taken edges named, so weak edges stand out."""
    E = gs.edges
    names = list(E.margin_names)
    order = np.lexsort((E.target, E.source))
    used = np.zeros(len(E), bool)
    for g in gs.graphs.values():
        used[g.successor[g.successor >= 0]] = True
    panels = [pn for pn in MARGIN_PANELS if pn[0] in names]
    lim = _limits(gs)
    fig = _figure(11, 2.1 * len(panels) + 0.8)
    x = np.arange(len(E))
    wn = gs.waypoint_names
    for k, (col, label, scale, weak) in enumerate(panels):
        ax = fig.add_subplot(len(panels), 1, k + 1)
        v = E.margins[order, names.index(col)] * scale
        u = used[order]
        ax.scatter(x[~u], v[~u], s=10, color="0.6", label="not taken by a graph")
        ax.scatter(x[u], v[u], s=16, color="tab:blue", label="taken by a graph")
        if col in lim:
            ax.axhline(lim[col] * scale, color="red", lw=1, label="edge check's limit")
        idx = np.flatnonzero(u)
        worst = idx[np.argsort(v[idx] if weak == "min" else -v[idx])][:n_label]
        for j, i in enumerate(worst):
            e = order[i]
            ax.annotate(f"{wn[E.source[e]]}->{wn[E.target[e]]} {E.duration[e]:.2f}s", (x[i], v[i]), fontsize=7,
                        textcoords="offset points", xytext=(4, 6 + 11 * j), color="tab:blue",
                        arrowprops=dict(arrowstyle="-", color="tab:blue", lw=0.5))
        if col == "absorbed_error" and np.all(v > 0):
            ax.set_yscale("log")
        ax.set_ylabel(label, fontsize=8)
        ax.grid(True, alpha=0.3)
        ax.set_xlim(-1, len(E))
        if k == 0:
            ax.legend(fontsize=7, loc="upper right", ncol=3)
        if k < len(panels) - 1:
            ax.set_xticklabels([])
    # the sources along the x axis
    ax.set_xticks([i for i in range(len(E)) if i == 0 or E.source[order[i]] != E.source[order[i - 1]]])
    ax.set_xticklabels([wn[E.source[order[i]]] for i in ax.get_xticks().astype(int)], fontsize=7)
    ax.set_xlabel("feasible edges, grouped by source waypoint")
    fig.suptitle(f"Edge margins: {len(E)} feasible edges, {int(used.sum())} taken by some graph "
                 "(named: the weakest taken ones)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def all_figures(gs: GraphSet, out) -> list:
    """Fig. 4, one Fig. 5 per graph, the graphs side by side, the edge margins: into folder `out`."""
    out = Path(out)
    paths = [fig4_waypoints(gs, out / "fig4_waypoints.png")]
    paths += [fig5_graph(gs, g, out / f"fig5_{g}.png") for g in ordered(gs)]
    paths.append(fig6_graphs(gs, out / "fig6_graphs.png"))
    paths.append(fig_margins(gs, out / "edge_margins.png"))
    return paths
