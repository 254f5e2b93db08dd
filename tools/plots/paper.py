"""The figures of the paper's Section 4, drawn from one run.

``write_figures(traj, scenario, out_dir)`` writes, for any number of agents:

- trajectories.png    Figures 1, 6 and 7: paths in the x-y plane, agents drawn as circles of
                      ``agent_radius`` at start, a quarter of the run, closest approach and end.
- relative_plane.png  Figure 2: the p_ij - q_ij plane (p = x_j - x_i, q = y_j - y_i) of the pair
                      that came closest, with the sensing circle D (red) and safety circle d
                      (magenta).
- s_sdot.png          Figure 3: S = p^2 + q^2 - d^2 against dS/dt = 2 (p r + q s) for that pair,
                      with S = D^2 - d^2 (where the RVF switches on) and S = 0 marked.
- position_errors.png Figures 4 and 8: the x and y components of ztilde (eq. 6) over time, with
                      the convergence tolerance and the convergence time marked.
- control_inputs.png  Figures 5 and 10: u_x and u_y over time, with +-a_max.
- distances.png       Figure 9: every pairwise distance over time, with d and D (beyond ten
                      pairs, the five closest in colour, the others grey).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from world import metrics  # noqa: E402
from world.scenario import Scenario  # noqa: E402
from world.trajectory import Trajectory  # noqa: E402

FIGSIZE = (7.0, 5.0)
DPI = 120
MAX_LEGEND_AGENTS = 12
MAX_LEGEND_PAIRS = 10


def write_figures(traj: Trajectory, scenario: Scenario, out_dir: str | Path) -> list[Path]:
    """Write the six PNG figures into ``out_dir`` (created if needed); return their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pair = _closest_pair(traj)
    drawings = {
        "trajectories.png": lambda: _trajectories(traj, scenario, pair),
        "relative_plane.png": lambda: _relative_plane(traj, scenario, pair),
        "s_sdot.png": lambda: _s_sdot(traj, scenario, pair),
        "position_errors.png": lambda: _position_errors(traj, scenario),
        "control_inputs.png": lambda: _control_inputs(traj, scenario),
        "distances.png": lambda: _distances(traj, scenario),
    }
    written = []
    for name, draw in drawings.items():
        fig = draw()
        try:
            fig.savefig(out / name, dpi=DPI)
        finally:
            plt.close(fig)
        written.append(out / name)
    return written


# --------------------------------------------------------------------------------------------
# Helpers.


def _closest_pair(traj: Trajectory) -> tuple[int, int, int] | None:
    """(i, j, k): agent indices i < j of the pair that reached the minimum distance, at step k."""
    dist = metrics.pairwise_distances(traj.z)
    if dist.shape[1] == 0:
        return None
    k, q = np.unravel_index(int(np.argmin(dist)), dist.shape)
    i, j = metrics.pairs(traj.z.shape[1])[q]
    return i, j, int(k)


def _colours(n: int) -> list:
    cmap = plt.get_cmap("tab10" if n <= 10 else "turbo")
    return [cmap(i) if n <= 10 else cmap(i / max(n - 1, 1)) for i in range(n)]


def _title(scenario: Scenario, what: str) -> str:
    return f"{what} — {scenario.name} ({scenario.control.method})"


def _legend(fig, ax, n_agents: int) -> None:
    """Agents' lines are labelled only up to MAX_LEGEND_AGENTS agents: then the legend goes
    outside on the right; with more, only the reference lines (if any) get an inner legend."""
    handles, labels = ax.get_legend_handles_labels()
    if not handles:
        return
    if n_agents <= MAX_LEGEND_AGENTS:
        fig.legend(handles, labels, loc="outside right center", fontsize="small",
                   ncol=1 if len(handles) <= 14 else 2)
    else:
        ax.legend(fontsize="small", loc="upper right")


def _agent_label(agent_id: int, n: int) -> str | None:
    return f"agent {agent_id}" if n <= MAX_LEGEND_AGENTS else None


def _new(rows: int = 1):
    fig, axes = plt.subplots(rows, 1, figsize=FIGSIZE, sharex=rows > 1, layout="constrained")
    return fig, axes


def _no_pair(ax, scenario: Scenario, what: str):
    ax.text(0.5, 0.5, "a single agent: no pair to show", ha="center", va="center",
            transform=ax.transAxes)
    ax.set_axis_off()
    ax.set_title(_title(scenario, what))
    return ax.figure


def _relative(traj: Trajectory, i: int, j: int) -> tuple[np.ndarray, np.ndarray]:
    """(p, q) and (r, s) of pair (i, j): agent j relative to agent i, over steps 0..K."""
    return traj.z[:, j] - traj.z[:, i], traj.v[:, j] - traj.v[:, i]


# --------------------------------------------------------------------------------------------
# The figures.


def _trajectories(traj: Trajectory, scenario: Scenario, pair) -> plt.Figure:
    fig, ax = _new()
    n, steps = len(traj.ids), traj.steps
    colours = _colours(n)
    instants = sorted({0, steps // 4, pair[2] if pair else steps // 2, steps})
    for a, agent_id in enumerate(traj.ids):
        c = colours[a]
        path = traj.z[:, a]
        ax.plot(path[:, 0], path[:, 1], color=c, lw=1.2, label=_agent_label(agent_id, n))
        ax.plot(*path[0], "o", color=c, ms=5)
        ax.plot(*path[-1], "s", color=c, ms=5)
        ax.annotate(str(agent_id), path[0], textcoords="offset points", xytext=(4, 4),
                    fontsize="small", color=c)
        for rank, k in enumerate(instants):
            fade = 0.12 + 0.33 * rank / max(len(instants) - 1, 1)
            ax.add_patch(Circle(tuple(traj.z[k, a]), scenario.agent_radius, facecolor=c,
                                edgecolor=c, alpha=fade, lw=0.8))
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    times = ", ".join(f"{k * traj.dt:g}" for k in instants)
    ax.set_title(_title(scenario, "Trajectories") + f"\no start, \u25a1 end; circles at t = "
                 f"{times} s", fontsize="medium")
    ax.grid(True, alpha=0.3)
    _legend(fig, ax, n)
    return fig


def _circle(ax, radius: float, colour: str, label: str) -> None:
    th = np.linspace(0.0, 2.0 * np.pi, 200)
    ax.plot(radius * np.cos(th), radius * np.sin(th), color=colour, lw=1.2, label=label)


def _relative_plane(traj: Trajectory, scenario: Scenario, pair) -> plt.Figure:
    fig, ax = _new()
    what = "Relative plane"
    if pair is None:
        return _no_pair(ax, scenario, what)
    i, j, _ = pair
    ni, nj = traj.ids[i], traj.ids[j]
    (pq, _rs), p = _relative(traj, i, j), scenario.control
    ax.plot(pq[:, 0], pq[:, 1], color="tab:blue", lw=1.2, label=f"$(p_{{{ni}{nj}}}, "
            f"q_{{{ni}{nj}}})$")
    ax.plot(*pq[0], "o", color="tab:blue", ms=5, label="start")
    ax.plot(*pq[-1], "s", color="tab:blue", ms=5, label="end")
    _circle(ax, p.D, "red", f"D = {p.D:g} m")
    _circle(ax, p.d, "magenta", f"d = {p.d:g} m")
    ax.plot(0.0, 0.0, "k+", ms=8)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(f"$p_{{{ni}{nj}}} = x_{{{nj}}} - x_{{{ni}}}$ [m]")
    ax.set_ylabel(f"$q_{{{ni}{nj}}} = y_{{{nj}}} - y_{{{ni}}}$ [m]")
    ax.set_title(_title(scenario, f"{what}, agents {ni}-{nj}"))
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small", loc="upper right")
    return fig


def _s_sdot(traj: Trajectory, scenario: Scenario, pair) -> plt.Figure:
    """Left: the whole run. Right: zoom on the encounter, S in [min S, 3 (D^2 - d^2)]."""
    what = "S - dS/dt plane"
    if pair is None:
        fig, ax = _new()
        return _no_pair(ax, scenario, what)
    fig, axes = plt.subplots(1, 2, figsize=FIGSIZE, layout="constrained")
    i, j, _ = pair
    ni, nj = traj.ids[i], traj.ids[j]
    (pq, rs), p = _relative(traj, i, j), scenario.control
    s = pq[:, 0] ** 2 + pq[:, 1] ** 2 - p.d ** 2
    s_dot = 2.0 * (pq[:, 0] * rs[:, 0] + pq[:, 1] * rs[:, 1])
    on = p.D ** 2 - p.d ** 2
    for ax in axes:
        ax.plot(s, s_dot, color="tab:blue", lw=1.0, label=f"agents {ni}-{nj}")
        ax.plot(s[0], s_dot[0], "o", color="tab:blue", ms=5, label="start")
        ax.plot(s[-1], s_dot[-1], "s", color="tab:blue", ms=5, label="end")
        ax.axvline(on, color="red", ls="--", lw=1.2, label=f"$S = D^2 - d^2 = {on:g}$")
        ax.axvline(0.0, color="magenta", ls="--", lw=1.2, label="$S = 0$ (distance d)")
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xlabel("$S = p^2 + q^2 - d^2$ [m$^2$]")
        ax.grid(True, alpha=0.3)
    lo, hi = min(float(s.min()), 0.0) - 0.1 * on, 3.0 * on
    near = s_dot[(s >= lo) & (s <= hi)]
    axes[1].set_xlim(lo, hi)
    if near.size:
        pad = 0.1 * max(float(np.ptp(near)), 1e-3)
        axes[1].set_ylim(float(near.min()) - pad, float(near.max()) + pad)
    axes[1].set_title("near the encounter", fontsize="medium")
    axes[0].set_title("whole run", fontsize="medium")
    axes[0].set_ylabel(r"$\dot S = 2(p r + q s)$ [m$^2$/s]")
    fig.suptitle(_title(scenario, f"{what}, agents {ni}-{nj}"))
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center", ncol=3,
               fontsize="small")
    return fig


def _per_agent(axes, t: np.ndarray, values: np.ndarray, ids, ylabels) -> None:
    """One line per agent on each axis; values (len(t), n, 2)."""
    colours = _colours(len(ids))
    for c, ax in enumerate(axes):
        for a, agent_id in enumerate(ids):
            ax.plot(t, values[:, a, c], color=colours[a], lw=0.9,
                    label=_agent_label(agent_id, len(ids)))
        ax.set_ylabel(ylabels[c])
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t [s]")


def _position_errors(traj: Trajectory, scenario: Scenario) -> plt.Figure:
    fig, axes = _new(2)
    t = traj.t
    err = metrics.position_errors(traj, scenario)
    _per_agent(axes, t, err, traj.ids, [r"$\tilde x_i$ [m]", r"$\tilde y_i$ [m]"])
    tol = scenario.convergence_tol
    conv = metrics.convergence_time(metrics.formation_error(traj, scenario), tol, traj.dt)
    for ax in axes:
        ax.axhline(tol, color="k", ls=":", lw=1.0, label=f"$\\pm$tol = {tol:g} m")
        ax.axhline(-tol, color="k", ls=":", lw=1.0)
        if conv is not None:
            ax.axvline(conv, color="green", ls="--", lw=1.0, label=f"converged, t = {conv:g} s")
    status = "converged" if conv is not None else "not converged"
    axes[0].set_title(_title(scenario, f"Position error ({status})"))
    _legend(fig, axes[0], len(traj.ids))
    return fig


def _control_inputs(traj: Trajectory, scenario: Scenario) -> plt.Figure:
    fig, axes = _new(2)
    t = traj.t[:-1]
    _per_agent(axes, t, traj.u, traj.ids, ["$u_x$ [m/s$^2$]", "$u_y$ [m/s$^2$]"])
    p = scenario.control
    note = "" if p.a_max_enabled else " (bound off)"
    for ax in axes:
        ax.axhline(p.a_max, color="k", ls="--", lw=1.0, label=f"$\\pm a_{{max}}$ = {p.a_max:g}"
                   + note)
        ax.axhline(-p.a_max, color="k", ls="--", lw=1.0)
    axes[0].set_title(_title(scenario, "Control inputs"))
    _legend(fig, axes[0], len(traj.ids))
    return fig


CLOSEST_PAIRS = 5  # drawn in colour, beyond MAX_LEGEND_PAIRS pairs; the others in grey


def _distances(traj: Trajectory, scenario: Scenario) -> plt.Figure:
    """Every pair's distance; beyond MAX_LEGEND_PAIRS pairs (ten agents have 45 curves that
    look alike) the CLOSEST_PAIRS that came closest in colour, named with their minimum,
    the others thin and grey. d and D are thick black dash-dot lines named on the plot, so
    that neither can be taken for a pair."""
    fig, ax = _new()
    t, ids, p = traj.t, traj.ids, scenario.control
    dist = metrics.pairwise_distances(traj.z)
    prs = metrics.pairs(len(ids))
    labelled = len(prs) <= MAX_LEGEND_PAIRS
    lows = dist.min(axis=0) if dist.size else np.zeros(len(prs))
    shown = range(len(prs)) if labelled else \
        sorted(np.argsort(lows, kind="stable")[:CLOSEST_PAIRS], key=lambda q: lows[q])
    if not labelled:
        ax.plot(t, dist, color="0.75", lw=0.5, zorder=1)
        ax.plot([], [], color="0.75", lw=0.5, label=f"the other {len(prs) - len(shown)} pairs")
    cmap = plt.get_cmap("tab10")
    for c, q in enumerate(shown):
        a, b = prs[q]
        ax.plot(t, dist[:, q], color=cmap(c % 10), lw=0.9 if labelled else 1.4, zorder=2,
                label=f"{ids[a]}-{ids[b]}" + ("" if labelled else f" (min {lows[q]:.3f} m)"))
    for value, name in ((p.D, "D"), (p.d, "d")):
        ax.axhline(value, color="black", ls="-.", lw=2.0, zorder=3)
        ax.annotate(f"{name} = {value:g} m", (0.995, value), xycoords=("axes fraction", "data"),
                    xytext=(0, 3), textcoords="offset points", fontsize="small",
                    fontweight="bold", ha="right")  # at the end, where the pairs have settled
    ax.set_ylim(bottom=0.0)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("$d_{ij}$ [m]")
    low = f", min {dist.min():.3g} m" if dist.size else ""
    ax.set_title(_title(scenario, f"Distances among agents{low}"))
    ax.grid(True, alpha=0.3)
    if prs:  # one agent: no pair to name
        ax.legend(fontsize="small", ncol=1 if labelled and len(prs) <= 4 else 2,
                  loc="upper right")
    return fig
