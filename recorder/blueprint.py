"""The default Rerun layout of a run: the recorder (recorder/session.py) sends it into
``run.rrd`` and to a live viewer, as the active and default blueprint, so that the viewer opens on a
ready layout.

Left: the 2-D map, y up like the world frame (world, robots, FOVs, trees, assignments; ``/truth``
is in the view but hidden by default, one click in the viewer shows it; the milestones' R labels
off, shown on hover), and below it the event log and each robot's mode.
Right, in tabs: Series (entropy H and information value V per target, each target in its own
colour in both charts), Progress (classified count; the score curve of confirmed and wrong targets,
which the launcher joins with the truth at the end of the run, so it appears in the finished
recording; η so far: the coordinator's ``metrics/classified_per_metre``, since the truth is unknown
during the run; team distance and the beliefs' summed entropy), the Beliefs view
(every target's belief as bars over the named classes on one 0–1 scale, recorder/beliefs.py), and
the Legend (what the map's labels and colours mean). The time panel opens on the ``tick`` timeline,
collapsed to its play bar; the selection and blueprint panels are collapsed, so that the views get
the room. The robot-modes table shows the body only: each line starts with its robot, ``r{id}``.

The recorder's ``send_blueprint(make_active=True, make_default=True)`` writes a blueprint store for
the application id "hysense" followed by its activation command, so ``run.rrd`` carries it as the
application's default blueprint (checked in tests/test_blueprint.py). :func:`write_blueprint` (a
``.rbl`` file) and :func:`send_blueprint` (to a viewer that is already running) are for use outside a
run.

Entity path filters: only a trailing ``/**`` is a wildcard in rerun 0.41 (``/robots/*/mode`` is not),
so per-robot paths are listed one by one.
"""

from __future__ import annotations

import socket
from pathlib import Path
from typing import Any

from hysense.runtime.recording import APP_ID, SIM_TIME, TICK
from hysense.runtime.scenario import Scenario


def map_contents(robots: int) -> list[str]:
    """Entity path filter of the map view: everything spatial, nothing textual."""
    rules = ["+ /world/**", "+ /robots/**", "+ /coordinator/assignments/**", "+ /truth/**"]
    rules += [f"- /robots/{i}/mode/**" for i in range(robots)]
    return rules


def map_overrides(rrb: Any, robots: int) -> dict[Any, Any]:  # entity path → behaviour or archetype
    """The map's overrides: ``/truth`` hidden (the whole subtree; one click shows it), and the
    milestones' labels (their R values) off, since a dozen overlapping numbers per robot bury the map
    (hovering a milestone still shows its R)."""
    import rerun as rr

    out: dict[Any, Any] = {"/truth": rrb.EntityBehavior(visible=False)}
    for i in range(robots):
        out[f"/robots/{i}/milestones"] = rr.Points2D.from_fields(show_labels=False)
    return out


TABS = ("series", "progress", "beliefs", "legend")


def make_blueprint(scenario: Scenario, tab: str = "series", at_end: bool = False) -> Any:  # -> rrb.Blueprint
    """The layout for ``scenario``; ``tab``: the right-hand tab shown first; ``at_end``: open on the
    recording's last tick (following it) instead of the viewer's default (for screenshots)."""
    import rerun.blueprint as rrb

    n = scenario.robots.count
    w, h = scenario.world.size
    map_view = rrb.Spatial2DView(
        name="Map", origin="/", contents=map_contents(n),
        overrides=map_overrides(rrb, n),
        # (the view's frame is the map's mirrored, y up: recorder/render.py, orient)
        visual_bounds=rrb.VisualBounds2D(x_range=[-1.0, w + 1.0], y_range=[-(h + 1.0), 1.0]),
    )
    events = rrb.TextLogView(name="Events", origin="/events",
                             **_text_columns(rrb, entity=False, level=True))
    modes = rrb.TextLogView(name="Robot modes", origin="/robots",
                            contents=[f"+ /robots/{i}/mode/**" for i in range(n)],
                            **_text_columns(rrb, entity=False, level=False))
    left = rrb.Vertical(map_view, rrb.Horizontal(events, modes, column_shares=[3, 2]), row_shares=[3, 1])
    legend = rrb.PlotLegend(corner="RightTop", visible=True)
    series = rrb.Vertical(  # (two per-target charts only: each tall enough for a legend of every target)
        rrb.TimeSeriesView(name="Entropy H(X) per target, bits", origin="/coordinator/entropy", plot_legend=legend),
        rrb.TimeSeriesView(name="Information value V per target, bits", origin="/coordinator/value",
                           plot_legend=legend),
        name="Series",
    )
    progress = rrb.Vertical(
        rrb.TimeSeriesView(name="Classified targets", origin="/metrics", contents=["+ /metrics/classified/**"]),
        rrb.TimeSeriesView(name="Score, confirmed and wrong (joined with the truth at the end of the run)",
                           origin="/metrics", contents=["+ /metrics/score/**", "+ /metrics/confirmed/**",
                                                        "+ /metrics/wrong/**"]),
        rrb.TimeSeriesView(name="η so far (classified per metre; truth unknown during the run)",
                           origin="/metrics", contents=["+ /metrics/classified_per_metre/**", "+ /metrics/eta/**"]),
        rrb.TimeSeriesView(name="Team distance (m) and summed entropy (bits)", origin="/metrics",
                           contents=["+ /metrics/team_distance/**", "+ /metrics/entropy/**"]),
        name="Progress",
    )
    tabs: list[Any] = [series, progress]
    if scenario.targets:
        tabs.append(rrb.Spatial2DView(name="Beliefs", origin="/coordinator/belief_bars",
                                      contents=["+ /coordinator/belief_bars/**"]))
    tabs.append(rrb.TextDocumentView(name="Legend", origin="/legend"))
    names = ["series", "progress"] + (["beliefs"] if scenario.targets else []) + ["legend"]
    right = rrb.Tabs(*tabs, active_tab=names.index(tab) if tab in names else 0)
    return rrb.Blueprint(rrb.Horizontal(left, right, column_shares=[3, 2]),
                         rrb.TimePanel(timeline=TICK, state="collapsed", play_state="following" if at_end else None),
                         rrb.SelectionPanel(state="collapsed"), rrb.BlueprintPanel(state="collapsed"),
                         collapse_panels=False)


def _text_columns(rrb: Any, entity: bool, level: bool) -> dict[str, Any]:
    """Columns of a text log view: the sim time, the entity path and level if asked, the text. The
    ``tick`` column is hidden: rerun 0.41 sizes it to its header, so that a tick of two digits or
    more shows as "#…"; the sim time (k·dt) is read in full. The column API is marked unstable in
    rerun 0.41: without it the view keeps its default columns (the layout never fails for it)."""
    try:
        comps = rrb.components
        cols = rrb.TextLogColumns(
            timeline_columns=[comps.TimelineColumn(SIM_TIME), comps.TimelineColumn(TICK, visible=False),
                              comps.TimelineColumn("log_time", visible=False)],
            text_log_columns=[comps.TextLogColumn("EntityPath", visible=entity),
                              comps.TextLogColumn("LogLevel", visible=level),
                              comps.TextLogColumn("Body")])
    except Exception:
        return {}
    return {"columns": cols}


def write_blueprint(out: Path, run_id: str, scenario: Scenario) -> Path | None:
    """Save the blueprint as ``out/blueprint.rbl`` (``rerun rrd merge`` joins it with recordings);
    None if rerun cannot make one."""
    path = Path(out) / "blueprint.rbl"
    try:
        make_blueprint(scenario).save(APP_ID, str(path))
    except Exception:
        return None
    return path if path.exists() else None


def send_blueprint(url: str, scenario: Scenario) -> bool:
    """Send the blueprint to a live viewer at ``url`` as the application's default and active one
    (a run's recorder sends it on its own stream). False if nothing listens there (checked first: rerun would
    otherwise block about 10 s retrying) or it could not be sent; never fails a run."""
    from urllib.parse import urlparse

    try:
        u = urlparse(url)
        with socket.create_connection((u.hostname or "127.0.0.1", u.port or 9876), timeout=1.0):
            pass
        make_blueprint(scenario).connect_grpc(APP_ID, url=url, make_active=True, make_default=True)
    except Exception:
        return False
    return True
