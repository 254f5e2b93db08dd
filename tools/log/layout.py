"""A Foxglove / Lichtblick layout for a run: ``formation layout LOG|SCENARIO``.

``layout(facts)`` is a pure function from what a layout needs to know about a run
(``RunFacts``: the agents, D, how far the agents spread around their centroid and where
they went) to the layout file Foxglove's "Import from file" reads: {"configById",
"globalVariables", "userNodes", "playbackConfig", "layout"}, ``layout`` a tree of panel ids.

Every channel it names is one that does not depend on the run id (``/scene``, ``/tf``,
``/plots``, ``/realtime``, ``/events``), so the layout of a scenario serves all its runs,
simulated, launched, replayed or live. It depends on the number of agents (one series per
agent), on the spread (the camera's zoom), on the mode (realtime) and on how much a log holds:

- a 3D panel, top-down and orthographic, fixed in the frame "world" over the run's bounding
  box (every position of every agent with its D circle, every formation target), so the
  whole story stays in view: where the agents started, their trails, where they end. A run
  that spreads wider than the view its scene was drawn for (tools/log/scene.py, VIEW_SLACK)
  is followed instead: the panel follows the frame "formation" (at the agents' centroid),
  zoomed out to hold every agent with its D circle and every target at every moment. Its title
  says which, and the other is one setting away (the panel's display frame). On a 1 m grid that
  covers everywhere the agents went and the view around them; for a swarm, 60 % of the width;
  its title says when the log is partial;
- the smallest pairwise distance, with the run's d and D beside it (from /plots: the extremes
  of /diagnostics, thinned so Studio draws lines, tools/log/plots.py);
- the formation error max |ztilde_i|;
- each agent's |u_i|, in plots of at most ``PER_PLOT`` agents, one series per agent in its
  disc's colour; beyond ``PER_AGENT_MAX`` agents one series of max |u| over the agents;
- for a realtime run, its deadlines missed, late agents and worst p99 delay (/realtime);
- the breaches of d as they begin and end, in a Log panel (/events).
(Each agent's nearest-neighbour distance is in /diagnostics too, ``agents[:]{id==K}.nearest``,
but not plotted: mutual nearest neighbours draw the very same curve, one hiding the other.)

Legends sit beside the plots (never over them), without values, so labels are whole, and each
plot is high enough for all its entries at 1600 x 900.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tools.log.recorder import EVENTS_TOPIC, PLOTS_TOPIC, REALTIME_TOPIC, SCENE_TOPIC
from tools.log.scene import (
    ASPECT_MIN,
    ASPECT_MIN_SWARM,
    FOLLOW_FRAME,
    FRAME,
    MARGIN,
    PANEL_PX,
    SWARM,
    agent_rgb,
    largest_D,
    metres_per_px,
)
from tools.log.scene import view_height as view_height_of
from world.scenario import Scenario

PER_AGENT_MAX = SWARM  # more agents than this: plots of aggregates, not one series per agent
# series per plot: Foxglove draws the first on top, and with more, the last ones (quiet agents
# near zero) vanish under the others
PER_PLOT = 5
# the 3D panel's share of the width: more for a swarm, which has three plots and fills the
# view with its ring
# (a swarm's at 70 % left its plots 190 px wide, where Studio's darker points of the 61
# samples covered the d and D lines: the Studio check read 10 px of them; at 60 % the 3D panel
# is still 0.92 as wide as high, ASPECT_MIN_SWARM 0.9)
THREE_D_SHARE, THREE_D_SHARE_SWARM = 55, 60
LAYOUT_SUFFIX = ".layout.json"


class LayoutError(ValueError):
    """The layout cannot be made (unreadable log or scenario); str() is one line."""


@dataclass(frozen=True)
class RunFacts:
    """What a layout needs to know about a run."""

    ids: tuple[int, ...]
    D: float  # sensing distance [m]: the circles the view must hold
    spread: float  # the largest distance of an agent from the centroid, over the run [m]
    bounds: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax of every position [m]
    name: str = ""
    target_spread: float = 0.0  # the same for the formation targets z_i* (eq. 5) [m]
    realtime: bool = False  # a realtime run: the layout shows its deadlines and delays
    held: float | None = None  # a partial log: the sim time it holds [s] (None: all of it)
    duration: float = 0.0  # the run's sim time as the scenario says [s]
    # the height of the view the run's scene was drawn for (labels placed, discs sized) [m]
    drawn_for: float = math.inf


def facts(sc: Scenario, z: np.ndarray, *, realtime: bool = False,
          held: float | None = None) -> RunFacts:
    """The facts of a run of ``sc`` whose positions were z[k, i] = (x, y)."""
    z = np.asarray(z, dtype=float).reshape(-1, len(sc.ids), 2)
    centre = z.mean(axis=1, keepdims=True)
    targets = _targets(sc, z)
    spread = float(np.max(np.linalg.norm(z - centre, axis=2)))
    target_spread = float(np.max(np.linalg.norm(targets - centre, axis=2)))
    both = np.concatenate([z, targets], axis=1).reshape(-1, 2)
    lo, hi = both.min(axis=0), both.max(axis=0)
    return RunFacts(ids=tuple(sc.ids), D=largest_D(sc), spread=spread,
                    bounds=(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])),
                    name=sc.name, target_spread=target_spread, realtime=realtime,
                    held=held, duration=sc.steps * sc.dt,
                    drawn_for=metres_per_px(sc) * PANEL_PX)


def _targets(sc: Scenario, z: np.ndarray) -> np.ndarray:
    """z_i* = mean over N_i of (z_j + c_ji) at every step (an agent without neighbours: z_i)."""
    index = {a: k for k, a in enumerate(sc.ids)}
    out = z.copy()
    for i, a in enumerate(sc.ids):
        nb = sc.neighbours_of(a)
        if nb:
            out[:, i] = np.mean([z[:, index[j]] + np.asarray(c, dtype=float) for j, c in nb],
                                axis=0)
    return out


# --- the layout -----------------------------------------------------------------------------


def plot_colour(rgb: tuple[float, float, float]) -> str:
    """A series' colour: the line is drawn in it, between Studio's darker points (/plots has
    about two samples a second: tools/log/plots.py)."""
    return "#" + "".join(f"{round(255 * v):02x}" for v in rgb)


def _path(value: str, label: str, color: str) -> dict[str, Any]:
    return {"value": value, "enabled": True, "timestampMethod": "receiveTime", "label": label,
            "color": color}


def _plot(title: str, paths: list[dict], *, min_y: float | None = None) -> dict[str, Any]:
    cfg: dict[str, Any] = {
        "paths": paths, "showXAxisLabels": True, "showYAxisLabels": True, "showLegend": True,
        # beside the plot: a floating legend covers its top left and cuts the labels short
        "legendDisplay": "left", "showPlotValuesInLegend": False, "sidebarDimension": 160,
        "isSynced": True, "xAxisVal": "timestamp",
        "foxglovePanelTitle": title, "lichtblickPanelTitle": title}
    if min_y is not None:
        cfg["minYValue"] = min_y
    return cfg


def _agent(a: int) -> str:
    """A message path to agent a's entry of /plots.agents (found by id, not position)."""
    return f"{PLOTS_TOPIC}.agents[:]{{id=={a}}}"


def view_height(f: RunFacts) -> float:
    """How many metres the 3D panel shows top to bottom: the whole run's bounding box when it
    fits the view the scene was drawn for, else the view that follows the centroid."""
    whole = whole_view(f)
    return whole if whole <= f.drawn_for else follow_view(f)


def follow_view(f: RunFacts) -> float:
    """The height of a view that follows the centroid (tools/log/scene.py says what it holds)."""
    return view_height_of(f.spread, f.target_spread, f.D, len(f.ids))


def whole_view(f: RunFacts) -> float:
    """The height of a view that holds the run's bounding box with every D circle, for a panel
    at least ASPECT_MIN (ASPECT_MIN_SWARM) as wide as it is high."""
    x0, y0, x1, y1 = f.bounds
    rim = 2 * (f.D + MARGIN)
    aspect = ASPECT_MIN if len(f.ids) <= SWARM else ASPECT_MIN_SWARM
    return max(y1 - y0 + rim, (x1 - x0 + rim) / aspect)


def is_fixed(f: RunFacts) -> bool:
    """Whether the layout's camera is fixed over the whole run (else it follows the centroid)."""
    return whole_view(f) <= f.drawn_for


def _three_d(f: RunFacts) -> dict[str, Any]:
    height = view_height(f)
    x0, y0, x1, y1 = f.bounds
    # the grid covers everywhere the agents went and the view around them (up to a panel
    # twice as wide as it is high)
    size = int(math.ceil(max(x1 - x0, y1 - y0) + 2 * height))
    size += size % 2  # even: grid lines on whole metres
    centre = [float(round((x0 + x1) / 2)), float(round((y0 + y1) / 2)), 0.0]
    n = len(f.ids)
    fixed = is_fixed(f)
    if fixed:
        what = "run" if f.held is None else "log"  # a partial log: all of what it holds
        title = f"{n} agents, the whole {what} in view (frame {FRAME}), top-down"
        middle = [round((x0 + x1) / 2, 3), round((y0 + y1) / 2, 3), 0]
    else:
        title = f"{n} agents, following their centroid (frame {FOLLOW_FRAME}), top-down"
        middle = [0, 0, 0]
    if f.held is not None:  # a partial log says so where a user looks first
        title = f"PARTIAL LOG: {f.held:.1f} of {f.duration:g} s; " + title
    return {
        "cameraState": {"perspective": False, "distance": round(height, 2), "phi": 0.01,
                        "thetaOffset": 0, "targetOffset": middle, "target": middle,
                        "targetOrientation": [0, 0, 0, 1], "fovy": 45, "near": 0.01,
                        "far": 5000},
        # fixed: the camera stays over the box in "world" (which never moves); following: it
        # moves with the frame at the centroid
        "followMode": "follow-pose" if fixed else "follow-position",
        "followTf": FRAME if fixed else FOLLOW_FRAME,
        "scene": {"enableStats": False, "transforms": {"showLabel": False}},
        # no axes drawn at the frames' origins: they would cover the agents
        "transforms": {f"frame:{FRAME}": {"visible": False},
                       f"frame:{FOLLOW_FRAME}": {"visible": False}},
        "topics": {SCENE_TOPIC: {"visible": True}},
        "layers": {"grid": {
            "visible": True, "frameLocked": True, "label": "Grid (1 m)", "instanceId": "grid",
            "layerId": "foxglove.Grid", "frameId": FRAME, "size": size, "divisions": size,
            "lineWidth": 1, "color": "#248eff40", "position": centre, "rotation": [0, 0, 0],
            "order": 1}},
        "imageMode": {},
        "foxglovePanelTitle": title, "lichtblickPanelTitle": title}


# The plots' column on a 1600 x 900 screen with Studio's side bar open: how much height there is
# and what a legend beside a plot needs (measured on Studio 1.48 screenshots), so that every
# legend entry shows (tests/test_views.py).
COLUMN_PX = 820  # [px] the column's height (measured: 822)
EVENTS_PX, EVENTS_MIN_PX = 110, 70  # [px] the events' panel at its foot: three lines, or two
TITLE_PX, LEGEND_ROW_PX, LEGEND_PAD_PX = 28, 28, 16  # [px]


PLOT_MIN_PX = 110  # [px] below this the chart itself is a sliver


def legend_px(n_series: int) -> int:
    """The height a plot needs for its legend of n series (and a chart to read)."""
    return max(TITLE_PX + LEGEND_PAD_PX + LEGEND_ROW_PX * n_series, PLOT_MIN_PX)


def _column(ids: list[str], weights: list[float]) -> Any:
    """Panels one above the other, heights in proportion to the weights."""
    if len(ids) == 1:
        return ids[0]
    share = 100 * weights[0] / sum(weights)
    return {"direction": "column", "first": ids[0], "second": _column(ids[1:], weights[1:]),
            "splitPercentage": round(share, 2)}


def _column_weights(plots: dict[str, dict]) -> list[float]:
    """Each plot's height, then the events': what each legend needs, the rest shared out."""
    need = [legend_px(len(c["paths"])) for c in plots.values()]
    events = min(EVENTS_PX, max(COLUMN_PX - sum(need), EVENTS_MIN_PX))
    spare = max(COLUMN_PX - events - sum(need), 0) / len(need)
    return [n + spare for n in need] + [events]


def layout(f: RunFacts) -> dict[str, Any]:
    """The layout of a run with these facts (a JSON-ready dict)."""
    n = len(f.ids)
    per_agent = n <= PER_AGENT_MAX
    plots: dict[str, dict] = {}
    # d and D come from the log, not from the layout: one layout fits any values
    # the constant lines first: Foxglove draws the first series on top, and a swarm's min
    # distance runs along D for most of the run (it hid the D line)
    plots["Plot!distance"] = _plot("Smallest distance between two agents [m] over t [s]", [
        _path(f"{PLOTS_TOPIC}.safety_distance", "d (safety)",
              plot_colour((0.85, 0.05, 0.05))),
        _path(f"{PLOTS_TOPIC}.sensing_distance", "D (sensing)",
              plot_colour((0.9, 0.5, 0.0))),
        _path(f"{PLOTS_TOPIC}.min_distance", "min distance",
              plot_colour((0.1, 0.35, 0.9)))], min_y=0)
    plots["Plot!formation"] = _plot("Formation error max |ztilde_i| [m] over t [s]", [
        _path(f"{PLOTS_TOPIC}.formation_error", "max |ztilde_i|",
              plot_colour((0.1, 0.6, 0.15)))], min_y=0)
    if per_agent:
        # |u_i|: one plot per PER_PLOT agents (u_x and u_y apart took twice the plots, whose
        # legends then had no room); the last agent first, so agent 1 does not cover the rest
        groups = [list(enumerate(f.ids))[g:g + PER_PLOT] for g in range(0, n, PER_PLOT)]
        for g, group in enumerate(groups):
            who = f", agents {group[0][1]}-{group[-1][1]}" if len(groups) > 1 else " per agent"
            plots["Plot!u" + (f"{g + 1}" if len(groups) > 1 else "")] = _plot(
                f"Applied input |u_i|{who} [m/s^2] over t [s]",
                [_path(f"{_agent(a)}.u_norm", f"agent {a}", plot_colour(agent_rgb(k)))
                 for k, a in group], min_y=0)
    else:
        # short: a swarm's plots are narrower (its 3D panel takes 60 % of the width)
        plots["Plot!umax"] = _plot(f"Largest |u_x|, |u_y| of {n} agents [m/s^2] over t [s]", [
            _path(f"{PLOTS_TOPIC}.max_abs_u", "max |u_x|, |u_y|",
                  plot_colour((0.5, 0.3, 0.75)))], min_y=0)
    if f.realtime:  # what makes a realtime run one (tools/log/recorder.py, /realtime)
        plots["Plot!realtime"] = _plot(
            "Realtime: deadlines missed [%], late agents, delay, over t [s]", [
            _path(f"{REALTIME_TOPIC}.missed_share", "missed [%]",
                  plot_colour((0.85, 0.05, 0.05))),
            _path(f"{REALTIME_TOPIC}.late_agents", "late agents", plot_colour((0.9, 0.5, 0.0))),
            _path(f"{REALTIME_TOPIC}.delay_p99", "delay p99 [ms]",
                  plot_colour((0.1, 0.35, 0.9)))], min_y=0)
    # the breaches of d as they begin and end (tools/log/breaches.py); a click on one seeks
    log_panel = {"topicToRender": EVENTS_TOPIC, "minLogLevel": 1, "searchTerms": [],
                 "nameFilter": {}, "foxglovePanelTitle": "Breaches of d (events)",
                 "lichtblickPanelTitle": "Breaches of d (events)"}
    config = {"3D!formation": _three_d(f), **plots, "RosOut!events": log_panel}
    return {
        "configById": config,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": {"direction": "row", "first": "3D!formation",
                   "second": _column([*plots, "RosOut!events"], _column_weights(plots)),
                   "splitPercentage": THREE_D_SHARE if per_agent else THREE_D_SHARE_SWARM},
    }


def dumps(d: dict[str, Any]) -> str:
    return json.dumps(d, indent=2) + "\n"


# --- facts from a log or a scenario -----------------------------------------------------------


def facts_of_log(path: str | Path) -> RunFacts:
    """The facts of a logged run, from its world states (a log cut short gives what it has)."""
    from mcap.exceptions import McapError

    from tools.log import reader as logread

    try:
        log = logread.open_log(path)
    except logread.LogError as exc:
        raise LayoutError(str(exc)) from None
    sc = log.scenario
    index = {a: k for k, a in enumerate(sc.ids)}
    rows, last_step = [], -1
    try:
        from mcap.reader import make_reader

        with open(log.path, "rb") as fh:
            for schema, _ch, message in make_reader(fh).iter_messages():
                if schema is None or schema.name != "formation.WorldState":
                    continue
                row = np.zeros((len(sc.ids), 2))
                state = json.loads(message.data)
                last_step = max(last_step, int(state.get("step", -1)))
                for a in state["agents"]:
                    if a["id"] in index:
                        row[index[a["id"]]] = (a["position"]["x"], a["position"]["y"])
                rows.append(row)
    except (McapError, ValueError, KeyError, OSError) as exc:
        raise LayoutError(f"{log.path}: unreadable MCAP: {exc}") from None
    if not rows:
        raise LayoutError(f"{log.path}: no world state in the log: nothing to frame")
    held = None if last_step >= sc.steps else max(last_step, 0) * sc.dt
    return facts(sc, np.array(rows), realtime=log.meta.get("mode") == "realtime", held=held)


def facts_of_scenario(sc: Scenario) -> RunFacts:
    """The facts of a scenario, from its run on the reference simulator (a few seconds at
    most for the shipped ones); a distributed run of it spreads the same, up to latency."""
    from world import simulator

    return facts(sc, simulator.simulate(sc).z)


def layout_path_for(log: str | Path) -> Path:
    """Where the layout of a log goes: beside it, ``<log name>.layout.json``."""
    log = Path(log)
    return log.with_name(log.stem + LAYOUT_SUFFIX)


def write_beside(log: str | Path) -> Path:
    """Write the layout of a log beside it; returns its path."""
    out = layout_path_for(log)
    try:
        out.write_text(dumps(layout(facts_of_log(log))))
    except OSError as exc:
        raise LayoutError(f"{out}: cannot write: {exc.strerror}") from None
    return out


def command(source: str, overrides: list[str], out: str | None) -> str:
    """``formation layout``: what to print (the layout, or where it was written)."""
    from world import scenario as scenario_mod

    if source.endswith(".mcap"):
        if overrides:
            raise LayoutError("--set applies to a scenario, not to a log")
        f = facts_of_log(source)
    else:
        try:
            f = facts_of_scenario(scenario_mod.load(source, overrides))
        except scenario_mod.ScenarioError as exc:
            raise LayoutError(str(exc)) from None
    d = layout(f)
    if out is None:
        return dumps(d)
    try:
        Path(out).write_text(dumps(d))
    except OSError as exc:
        raise LayoutError(f"--out {out}: cannot write: {exc.strerror}") from None
    view = d["configById"]["3D!formation"]["cameraState"]["distance"]
    return f"layout: {len(f.ids)} agents, a view {view:g} m high, written to {out}\n"
