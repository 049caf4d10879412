"""``python -m hysense.bench.search_distance SWEEP_DIR CONDITION…``: how much of a run's distance went on finding
the targets it needed.

For every run of the named conditions in a sweep directory, from the agents' persisted logs
(``state/agent-{id}.msgpack``: every measurement with its tick, and the robot's pose at every tick):

- ``k_found``: the tick at which the mission's goal number of distinct targets (``coordinator.goal``)
  had had a measurement of any kind, i.e. had been seen by some robot (with targets known a priori,
  the wide FOV's first reading of a target is still its first measurement);
- ``D_found``: the team's distance up to that tick (summed pose-to-pose distances of every robot);
- ``D``: the team's distance over the whole run (the same sum, over every logged pose);

and per condition the means, with ``D_found / D``. What is left after ``k_found`` is the cost of
measuring the targets once found, which is the whole of an ``info-known`` run's task.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import msgpack
import numpy as np

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from hysense.runtime.agentlog import LOG_GLOB  # noqa: E402
from hysense.runtime.messages import AgentLog, MessageError  # noqa: E402


def read_log(path: Path) -> list[AgentLog]:
    """The records of an agent's persisted log, read only (agents.log's format; a cut-short tail is
    left out, and the file is not touched)."""
    up = msgpack.Unpacker(raw=False, strict_map_key=False)
    up.feed(path.read_bytes())
    out = []
    try:
        for obj in up:
            out.append(AgentLog.decode(msgpack.packb(obj, use_bin_type=True)))
    except (MessageError, ValueError, msgpack.exceptions.ExtraData):
        pass
    return out


def run_figures(run_dir: Path, goal: int) -> dict[str, float] | None:
    logs = sorted((run_dir / "state").glob(LOG_GLOB))
    if not logs:
        return None
    first: dict[int, int] = {}
    tracks = []
    for path in logs:
        poses: dict[int, tuple[float, float]] = {}
        for rec in read_log(path):
            for m in rec.measurements:
                first[m.target] = min(first.get(m.target, m.k), m.k)
            poses.update((int(p[0]), (p[1], p[2])) for p in rec.poses)
        ks = sorted(poses)
        xy = np.array([poses[k] for k in ks]).reshape(-1, 2)
        tracks.append((np.asarray(ks), xy))
    seen = sorted(first.values())
    k_found = seen[goal - 1] if len(seen) >= goal else None

    def dist(until: int | None) -> float:
        total = 0.0
        for ks, xy in tracks:
            sel = xy[ks <= until] if until is not None else xy
            if len(sel) > 1:
                total += float(np.hypot(*np.diff(sel, axis=0).T).sum())
        return total

    d = dist(None)
    return {"k_found": float(k_found) if k_found is not None else float("nan"),
            "D_found": dist(k_found) if k_found is not None else float("nan"), "D": d}


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("sweep_dir")
    ap.add_argument("conditions", nargs="+")
    a = ap.parse_args()
    for cond in a.conditions:
        rows = []
        for rd in sorted(Path(a.sweep_dir, "runs", cond).glob("s*")):
            sc = json.loads((rd / "scenario.json").read_text())
            goal = int(sc.get("coordinator", {}).get("goal", 6))
            r = run_figures(rd, goal)
            if r is not None:
                rows.append(r)
        if not rows:
            print(f"{cond}: no runs")
            continue
        kf = np.array([r["k_found"] for r in rows])
        df = np.array([r["D_found"] for r in rows])
        d = np.array([r["D"] for r in rows])
        print(f"{cond}: {len(rows)} runs, goal found at tick {np.nanmean(kf):.0f} on average, "
              f"D_found {np.nanmean(df):.1f} m of D {d.mean():.1f} m ({100 * np.nanmean(df / d):.0f} %), "
              f"D after {np.nanmean(d - df):.1f} m")


if __name__ == "__main__":
    main()
