"""The default Rerun layout of a run (DESIGN §9): written as ``DIR/blueprint.rbl`` and merged into
``run.rrd`` so that the viewer opens on a ready layout.

Map on the left (world, robots, FOVs, trees, assignments; the truth hidden by default), time series
on the right (entropy and V per target, η so far, classified count), the event log and each robot's
mode below.
"""

from __future__ import annotations

from pathlib import Path

from runtime.recording import APP_ID
from runtime.scenario import Scenario


def make_blueprint(scenario: Scenario):  # -> rrb.Blueprint
    import rerun.blueprint as rrb

    robots = range(scenario.robots.count)
    map_view = rrb.Spatial2DView(
        name="Map", origin="/",
        contents=["+ /world/**", "+ /robots/**", "+ /coordinator/assignments/**", "+ /truth/**",
                  "- /robots/*/mode/**"],
        overrides={"/truth": rrb.EntityBehavior(visible=False)} if hasattr(rrb, "EntityBehavior") else None,
    )
    series = rrb.Vertical(
        rrb.TimeSeriesView(name="Entropy H(X) per target", origin="/coordinator/entropy"),
        rrb.TimeSeriesView(name="Information value V per target", origin="/coordinator/value"),
        rrb.TimeSeriesView(name="Classified and η", origin="/metrics"),
    )
    bottom = rrb.Horizontal(
        rrb.TextLogView(name="Events", origin="/events"),
        *[rrb.TextLogView(name=f"Robot {i} mode", origin=f"/robots/{i}/mode") for i in robots][:8],
    )
    return rrb.Blueprint(rrb.Vertical(rrb.Horizontal(map_view, series, column_shares=[3, 2]), bottom,
                                      row_shares=[4, 1]),
                         collapse_panels=False)


def write_blueprint(out: Path, run_id: str, scenario: Scenario) -> Path | None:
    """Save the blueprint next to the recordings; None if rerun cannot make one."""
    path = out / "blueprint.rbl"
    try:
        make_blueprint(scenario).save(APP_ID, str(path))
    except Exception:  # never fail a run for a layout
        return None
    return path if path.exists() else None
