"""Coordinator bench: η of the assignment rules in the offline mission model, and the cost of the math.

    /work/venv-probe/bin/python bench/bench_coordinator.py [--seeds 20] [--betas 0.02,0.04,0.06,0.08]
        [--priors all,none] [--skip-eta] [--skip-timing]

Part 1 runs every (policy, rule, β) on the same seeds of scenarios/paper.toml in
``coordinator.offline`` (the real Coordinator, toy robots: straight lines, no obstacles; see that
module) and prints mean η (30) with its standard error, the group distance, wrong classifications and
how many runs reached the goal. Paired seeds: every row uses the same maps, starts, classes and λ.
The figures compare rules with each other, not with the paper's absolute η (no obstacles here).

Part 2 times the coordinator's work per tick and per event (make_plan, assignment, fusion, V) with
perf_counter, median of repeats; figures for BENCHMARKS.md, never asserted anywhere.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from hysense.coordinator import assign as asg  # noqa: E402
from hysense.coordinator import info  # noqa: E402
from hysense.coordinator.core import Coordinator  # noqa: E402
from hysense.coordinator.offline import OfflineResult, configure, simulate  # noqa: E402
from hysense.runtime.messages import Measurement, Report  # noqa: E402
from hysense.runtime.scenario import Scenario, load_scenario  # noqa: E402
from hysense.runtime.sections import PriorCfg  # noqa: E402
from hysense.runtime.sensor_model import SensorModel  # noqa: E402

PAPER = REPO / "scenarios" / "paper.toml"


def scenario(seed: int, prior: str) -> Scenario:
    s = load_scenario(PAPER, seed=seed)
    return dataclasses.replace(s, prior=PriorCfg(targets=prior, obstacles="all"))


def row(label: str, rs: list[OfflineResult], rand: list[OfflineResult] | None,
        paper: list[OfflineResult] | None) -> str:
    e = np.array([r.eta for r in rs])
    se = e.std(ddof=1) / np.sqrt(len(e)) if len(e) > 1 else 0.0
    ratio = f"{e.mean() / np.mean([r.eta for r in rand]):.2f}" if rand else "-"
    if paper is not None and paper is not rs:
        d = e - np.array([r.eta for r in paper])
        diff = f"{d.mean():+.4f} ± {d.std(ddof=1) / np.sqrt(len(d)):.4f}"
    else:
        diff = "-"
    return (f"| {label} | {e.mean():.4f} ± {se:.4f} | {ratio} | {diff} | {np.mean([r.distance for r in rs]):6.1f} | "
            f"{sum(r.wrong for r in rs)} | {sum(r.reason == 'goal' for r in rs)}/{len(rs)} |")


def eta_part(seeds: list[int], betas: list[float], priors: list[str]) -> None:
    for prior in priors:
        base = {s: scenario(s, prior) for s in seeds}
        print(f"\n### prior targets = {prior!r}, {len(seeds)} seeds (paper.toml, 3 robots, goal 6)\n")
        print("| policy / rule | η ± s.e. | η / η(random) | paired η − η(paper, same β) | distance (m) | wrong "
              "| goal |")
        print("|---|---|---|---|---|---|---|")
        rand = [simulate(configure(base[s], "random")) for s in seeds]
        paper_at: dict[float, list[OfflineResult]] = {}
        for rule in ("paper", "hungarian"):
            for b in betas:
                rs = [simulate(configure(base[s], "info", rule, beta=b)) for s in seeds]
                if rule == "paper":
                    paper_at[b] = rs
                print(row(f"info {rule} β={b}", rs, rand, paper_at.get(b)), flush=True)
        print(row("random", rand, rand, None))
        greedy = [simulate(configure(base[s], "greedy-nearest")) for s in seeds]
        print(row("greedy-nearest", greedy, rand, None), flush=True)


def median_time(fn: Callable[[], object], repeats: int = 7, number: int = 1) -> float:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        out.append((time.perf_counter() - t0) / number)
    return statistics.median(out)


def time_assignment(n_r: int, n_t: int, rng: np.random.Generator) -> tuple[float, float]:
    d = rng.uniform(0, 60, size=(n_r, n_t))
    v0 = rng.uniform(0.3, 1.6, size=n_t)
    sv = np.stack([v0 * f for f in (1.0, 0.6, 0.3, 0.1)], axis=1)
    robots, targets = list(range(n_r)), list(range(n_t))
    th = median_time(lambda: asg.assign_hungarian(robots, targets, d, sv, 0.04, 2), number=20)
    tp = median_time(lambda: asg.assign_paper(robots, targets, d, v0, 0.04, 2), number=20)
    return th, tp


def time_tick(sc: Scenario, n_r: int, rule: str, rng: np.random.Generator) -> tuple[float, Coordinator]:
    """One report per robot with one accurate measurement each (every one an event), then a plan."""
    sc_n = dataclasses.replace(sc, robots=dataclasses.replace(sc.robots, count=n_r),
                               starts=tuple((5.0 + i, 5.0, 0.0) for i in range(n_r)))
    c = Coordinator(configure(sc_n, "info", rule), incarnation=1)
    for r in range(n_r):
        c.on_robot_joined(r, 1)
    k = [0]

    def tick() -> None:
        k[0] += 1
        for r in range(n_r):
            m = Measurement(id=(r, k[0]), robot=r, target=(r + k[0]) % 12, sensor="accurate",
                            z=int(rng.integers(3)), condition=0, k=k[0], t=0.1 * k[0])
            c.on_report(Report(k=k[0], robot=r, incarnation=1, pose=(5.0 + r, 5.0 + 0.01 * k[0], 0.0),
                               vel=(1.0, 0.0), mode="exploit", distance=0.1 * k[0], new_obstacles=[],
                               new_targets=[], measurements=[m]))
        c.make_plan(k[0]).encode()
        c.drain_events()

    return median_time(tick, repeats=5, number=20), c


def timing_part() -> None:
    sc = load_scenario(PAPER, seed=0)
    model = SensorModel.from_cfg(sc.sensor_model)
    print("\n### cost of the coordinator's math (median of 7)\n")
    print("| what | time |")
    print("|---|---|")
    b = np.array([0.5, 0.3, 0.2])
    tab = model.table("accurate")
    tv = median_time(lambda: info.info_value(b, tab, None, model.cond_prior), number=2000)
    ts = median_time(lambda: info.slot_values(b, tab, 0, model.cond_prior, 4), number=200)
    print(f"| info_value, one target (λ unknown) | {tv * 1e6:.1f} µs |")
    print(f"| slot_values, 4 slots (λ known) | {ts * 1e6:.1f} µs |")
    rng = np.random.default_rng(0)
    for n_r in (3, 10, 100):
        th, tp = time_assignment(n_r, 12, rng)
        print(f"| assignment, {n_r} robots × 12 targets: hungarian / paper | {th * 1e3:.2f} / {tp * 1e3:.2f} ms |")
    c = None
    for n_r in (3, 30):
        for rule in ("paper", "hungarian"):
            t, c = time_tick(sc, n_r, rule, rng)
            print(f"| tick with {n_r} reports (1 measurement each) + plan, {rule} | {t * 1e3:.2f} ms |")
    assert c is not None
    quiet = c
    tq = median_time(lambda: quiet.make_plan(10**6).encode(), number=200)
    print(f"| plan without events (12 targets), encode included | {tq * 1e6:.0f} µs |")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--betas", default="0.02,0.04,0.06,0.08")
    ap.add_argument("--priors", default="all,none")
    ap.add_argument("--skip-eta", action="store_true")
    ap.add_argument("--skip-timing", action="store_true")
    a = ap.parse_args()
    if not a.skip_eta:
        eta_part(list(range(a.seeds)), [float(b) for b in a.betas.split(",")], a.priors.split(","))
    if not a.skip_timing:
        timing_part()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
