"""``hysense bench faults``: how fast a lost agent is noticed (the targets: SIGKILL ≤ 100 ms,
SIGSTOP ≤ 2 s). ``hysense bench faults --gaps …``: the RTF under lost messages (bench/bench_gaps.py).

Ours: ``hysense run`` of the paper scenario with ``kill:agent:1@5`` or ``stop:agent:1@5+3``; the
launcher's ``faults[].detect_latency_s`` is the wall time from its signal to the moment the agent's
liveliness token vanished in the launcher's session (the same event the world and the coordinator
act on). Baseline in the same run: a bare Zenoh session in a child process with the same 1 s lease,
killed or stopped the same way, watched by a bare liveliness subscriber (no hysense code).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

_CHILD = """
import sys, time, zenoh
c = zenoh.Config()
c.insert_json5("mode", '"client"')
c.insert_json5("connect/endpoints", '["%s"]')
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("transport/link/tx/lease", "1000")
c.insert_json5("transport/link/tx/keep_alive", "4")
s = zenoh.open(c)
t = s.liveliness().declare_token("bench/alive/victim")
print("ready", flush=True)
while True:
    time.sleep(1)
"""


def ours(kind: str, seed: int, tmp: Path) -> float | None:
    spec = "kill:agent:1@5" if kind == "kill" else "stop:agent:1@5+3"
    out = tmp / f"{kind}-{seed}"
    subprocess.run([sys.executable, "-m", "hysense.launch", "run", str(REPO / "scenarios" / "paper.toml"), "--seed",
                    str(seed), "--quiet", "--no-record", "--fault", spec, "--out", str(out)], cwd=REPO,
                   capture_output=True, timeout=600, env=dict(os.environ, PYTHONPATH=str(REPO)))
    res = json.loads((out / "result.json").read_text())
    return res["faults"][0].get("detect_latency_s")


def baseline(kind: str) -> float:
    import zenoh

    from hysense.launch.run import free_port

    ep = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen([sys.executable, "-m", "hysense.runtime.router", "--listen", ep], cwd=REPO,
                              stdout=subprocess.PIPE, env=dict(os.environ, PYTHONPATH=str(REPO)))
    child = None
    try:
        assert router.stdout is not None
        router.stdout.readline()
        c = zenoh.Config()
        c.insert_json5("mode", '"client"')
        c.insert_json5("connect/endpoints", f'["{ep}"]')
        c.insert_json5("scouting/multicast/enabled", "false")
        s = zenoh.open(c)
        gone = threading.Event()
        seen: list[float] = []

        def on(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.DELETE:
                seen.append(time.monotonic())
                gone.set()

        sub = s.liveliness().declare_subscriber("bench/alive/**", on, history=True)
        child = subprocess.Popen([sys.executable, "-c", _CHILD % ep], stdout=subprocess.PIPE)
        assert child.stdout is not None
        child.stdout.readline()
        time.sleep(0.5)
        t0 = time.monotonic()
        os.kill(child.pid, signal.SIGKILL if kind == "kill" else signal.SIGSTOP)
        gone.wait(10.0)
        sub.undeclare()
        s.close()
        return seen[0] - t0 if seen else float("nan")
    finally:
        if child is not None:
            os.kill(child.pid, signal.SIGKILL)
            child.wait()
        router.terminate()
        router.wait(10)


def run(json_out: bool = False, argv: list[str] | None = None) -> dict:
    if argv and argv[0] == "--gaps":  # lost messages and the RTF: bench/bench_gaps.py
        from hysense.bench import bench_gaps
        return bench_gaps.run(json_out, argv[1:])
    ap = argparse.ArgumentParser(prog="hysense bench faults")
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args(argv or [])
    out: dict = {"date": time.strftime("%Y-%m-%d"), "load1": os.getloadavg()[0], "cpus": os.cpu_count()}
    with tempfile.TemporaryDirectory(prefix="hs-faults-") as tmp:
        for kind in ("kill", "stop"):
            runs = [ours(kind, s, Path(tmp)) for s in range(1, a.repeats + 1)]
            b = [baseline(kind) for _ in range(a.repeats)]
            o = [x for x in runs if x is not None]
            out[kind] = {"ours_s": o, "ours_median_s": statistics.median(o) if o else None,
                         "raw_zenoh_s": b, "raw_zenoh_median_s": statistics.median(b)}
    out["targets"] = {"kill_s": 0.1, "stop_s": 2.0}
    return out


if __name__ == "__main__":
    print(json.dumps(run(argv=[x for x in sys.argv[1:] if x != "--json"]), indent=None if "--json" in sys.argv
                     else 1))
