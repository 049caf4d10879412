"""The default blueprint: made by ``recorder.blueprint``, sent into ``run.rrd`` by the recorder
(``recorder.session.render``), and read back from that file with rerun.chunk.RrdReader."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from hysense.recorder.blueprint import map_contents, write_blueprint
from hysense.recorder.inspect import inspect_rrd
from hysense.recorder.session import render
from hysense.runtime.recording import close_recording, open_recording
from hysense.runtime.records import AgentPose
from hysense.runtime.scenario import load_scenario
from tests.helpers import REPO, rerun_exe, run_id

PAPER = REPO / "scenarios" / "paper.toml"


@pytest.fixture(scope="module")
def merged(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("bp")
    run = run_id("bp")
    rec = open_recording(run, "agent", "0", 1, out)
    rec.write_all(AgentPose(k, 0.1 * k, 0, float(k), 0.0, "explore") for k in range(3))
    close_recording(rec)
    load_scenario(PAPER, seed=2).write_json(out / "scenario.json")  # what the launcher leaves in DIR
    summary = render(out, run)
    assert summary["files"] == 1 and not summary["refused"], summary
    return out / "run.rrd", run


def _blueprint_chunks(rrd: Path) -> list:
    from rerun.chunk import RrdReader

    reader = RrdReader(str(rrd))
    stores = reader.blueprints()
    assert [s.application_id for s in stores] == ["hysense"], stores
    return list(reader.stream(store=stores[0]).to_chunks())


def test_merged_file_carries_a_blueprint_store_for_hysense(merged: tuple[Path, str]) -> None:
    from rerun.chunk import RrdReader

    rrd, run = merged
    reader = RrdReader(str(rrd))
    assert [(r.application_id, r.recording_id) for r in reader.recordings()] == [("hysense", run)]
    assert [b.kind for b in reader.blueprints()] == ["blueprint"]
    paths = {str(c.entity_path) for c in _blueprint_chunks(rrd)}
    assert "/viewport" in paths and "/time_panel" in paths


def test_blueprint_is_the_default_one(merged: tuple[Path, str]) -> None:
    """RrdReader lists stores, not the activation command that follows a blueprint; ``rerun rrd
    print`` shows it: the merged file makes the blueprint active and the application's default."""
    rrd, _ = merged
    r = subprocess.run([rerun_exe(), "rrd", "print", str(rrd)], capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, CI="true"))
    assert r.returncode == 0, r.stderr[-2000:]
    cmds = [ln for ln in r.stdout.splitlines() if ln.startswith("BlueprintActivationCommand")]
    assert len(cmds) == 1, cmds
    assert '"hysense"' in cmds[0] and "make_default: true" in cmds[0] and "make_active: true" in cmds[0]


def test_truth_is_hidden_by_default_in_the_map(merged: tuple[Path, str]) -> None:
    rrd, _ = merged
    hidden = []
    for ch in _blueprint_chunks(rrd):
        path = str(ch.entity_path)
        if path.endswith("/ViewContents/overrides/truth/visualizers"):
            rb = ch.to_record_batch()
            hidden.append((path.split("/")[2], rb.column(rb.schema.get_field_index("EntityBehavior:visible"))
                           .to_pylist()))
    assert len(hidden) == 1 and hidden[0][1] == [[False]], hidden
    info = inspect_rrd(rrd)
    views = info["blueprint"]["views"]
    (map_view,) = [v for v in views if v["name"] == "Map"]
    assert map_view["class"] == "2D" and map_view["origin"] == "/"
    assert info["blueprint"]["hidden"] == ["/truth"]
    # the truth is in the map's contents (one click shows it), only hidden
    assert "+ /truth/**" in map_contents(3)


def test_views_cover_map_series_events_and_modes(merged: tuple[Path, str]) -> None:
    rrd, _ = merged
    views = {(v["class"], v["origin"]) for v in inspect_rrd(rrd)["blueprint"]["views"]}
    for want in [("2D", "/"), ("TimeSeries", "/coordinator/entropy"), ("TimeSeries", "/coordinator/value"),
                 ("TimeSeries", "/metrics"), ("TextLog", "/events"), ("TextLog", "/robots"),
                 ("2D", "/coordinator/belief_bars"), ("TextDocument", "/legend")]:
        assert want in views, (want, sorted(views))
    names = {v["name"] for v in inspect_rrd(rrd)["blueprint"]["views"]}
    assert {"Classified targets", "Robot modes", "Events", "Beliefs", "Legend"} <= names


def test_entity_filters_use_only_supported_wildcards() -> None:
    """rerun 0.41 entity path filters support ``/**`` at the end only; a ``*`` elsewhere matches
    nothing (the mode text would leak into the map)."""
    for n in (1, 3, 20):
        rules = map_contents(n)
        assert sum(r.startswith("- /robots/") and r.endswith("/mode/**") for r in rules) == n
        for r in rules:
            op, path = r.split(" ", 1)
            assert op in "+-" and "*" not in path.removesuffix("/**"), r


def _view_queries(rbl: Path) -> dict[str, list[str]]:
    """View name -> its entity path filter, read back from a blueprint file."""
    from rerun.chunk import RrdReader

    reader = RrdReader(str(rbl))
    names: dict[str, str] = {}
    queries: dict[str, list[str]] = {}
    for ch in reader.stream(store=reader.blueprints()[0]).to_chunks():
        parts = str(ch.entity_path).split("/")
        rb = ch.to_record_batch()
        if len(parts) == 3 and parts[1] == "view":
            names[parts[2]] = rb.column(rb.schema.get_field_index("ViewBlueprint:display_name")).to_pylist()[0][0]
        elif len(parts) == 4 and parts[1] == "view" and parts[3] == "ViewContents":
            queries[parts[2]] = rb.column(rb.schema.get_field_index("ViewContents:query")).to_pylist()[0]
    return {names[k]: v for k, v in queries.items()}


@pytest.mark.parametrize("robots", [1, 5])
def test_layout_follows_the_scenario(tmp_path: Path, robots: int) -> None:
    scen = load_scenario(PAPER, seed=1, overrides=[f"robots.count={robots}"])
    q = _view_queries(write_blueprint(tmp_path, "r", scen))
    assert q["Robot modes"] == [f"+ /robots/{i}/mode/**" for i in range(robots)]
    assert q["Map"] == map_contents(robots)
    assert q["Beliefs"] == ["+ /coordinator/belief_bars/**"]


def test_blueprint_reaches_a_live_viewer(tmp_path: Path) -> None:
    """``send_blueprint``: the layout pushed to a viewer that is already running; checked against a
    headless gRPC server that saves what it receives."""

    from hysense.recorder.blueprint import send_blueprint
    from tests.helpers import Children, free_port, serve_grpc, wait_until

    scen = load_scenario(PAPER, seed=1)
    assert send_blueprint(f"rerun+http://127.0.0.1:{free_port()}/proxy", scen) is False  # nobody there
    port = free_port()
    saved = tmp_path / "received.rrd"
    with Children() as kids:
        srv = serve_grpc(kids, port, saved)
        assert send_blueprint(f"rerun+http://127.0.0.1:{port}/proxy", scen) is True

        def received() -> bool:
            try:
                bp = inspect_rrd(saved)["blueprint"]
            except Exception:
                return False
            return bp is not None and bp.get("hidden") == ["/truth"]

        assert wait_until(received, timeout=20, interval=0.1), kids.stderr(srv)


def test_milestone_labels_are_off_in_the_map(merged: tuple[Path, str]) -> None:
    """Every robot's milestones are drawn without their R labels (a dozen numbers per robot bury
    the map); the truth stays the only entity hidden."""
    rrd, _ = merged
    off = set()
    for ch in _blueprint_chunks(rrd):
        parts = str(ch.entity_path).split("/")
        rb = ch.to_record_batch()
        i = rb.schema.get_field_index("Points2D:show_labels")
        if i >= 0 and "overrides" in parts and rb.column(i).to_pylist() == [[False]]:
            at = parts.index("overrides")
            off.add("/" + "/".join(parts[at + 1:parts.index("visualizers")]))
    robots = load_scenario(PAPER, seed=2).robots.count
    assert off == {f"/robots/{i}/milestones" for i in range(robots)}
    assert inspect_rrd(rrd)["blueprint"]["hidden"] == ["/truth"]


def test_the_map_is_drawn_y_up(merged: tuple[Path, str]) -> None:
    """Rerun's 2-D view draws y down; every tree of the map carries one static transform mirroring y,
    and the map's visual bounds are those of the mirrored workspace, so that the map has y up as the
    world frame (and hysense report's paths.png) has: a point at (x, y) is drawn at (x, −y)."""
    from hysense.recorder.render import MAP_ROOTS
    from hysense.recorder.rrd import open_rrd

    rrd, _ = merged
    scales = {}
    for ch in open_rrd(rrd).chunks():
        rb = ch.to_record_batch()
        i = rb.schema.get_field_index("Transform3D:scale")
        if i >= 0 and ch.is_static:
            scales[str(ch.entity_path).lstrip("/")] = rb.column(i).to_pylist()
    assert {p: scales.get(p) for p in MAP_ROOTS} == {p: [[[1.0, -1.0, 1.0]]] for p in MAP_ROOTS}
    # every entity the map view shows lies under one of them
    assert all(r.split()[1].lstrip("/").split("/**")[0] in MAP_ROOTS or r.startswith("-")
               for r in map_contents(3))
    h = load_scenario(PAPER, seed=2).world.size[1]
    ranges = []
    for ch in _blueprint_chunks(rrd):
        rb = ch.to_record_batch()
        i = rb.schema.get_field_index("VisualBounds2D:range")
        if i >= 0:
            ranges += rb.column(i).to_pylist()
    assert ranges, "the map view has visual bounds"
    (y0, y1) = (ranges[0][0]["y_range"] if isinstance(ranges[0][0], dict) else ranges[0][0][1])
    assert y0 == pytest.approx(-(h + 1.0)) and y1 == pytest.approx(1.0)
