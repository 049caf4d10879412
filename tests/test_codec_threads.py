"""Decoding on several threads at once from a process's first message on, as an agent does (its
observations, plans and maps arrive on Zenoh's threads): no crash. msgspec works out a type's
decoding information when a decoder of it is first made; runtime.codec.prepare makes every decoder
at import so that no thread makes one while another decodes (without it, the second or third
process of this test dies of a segmentation fault). The child switches threads every microsecond,
as often as a loaded machine does."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from tests import messagekit as mk

REPO = Path(__file__).resolve().parent.parent

CHILD = r"""
import pickle, sys, threading
sys.setswitchinterval(1e-6)  # switch threads as often as a loaded machine does
sys.path.insert(0, sys.argv[1])
import hysense.runtime.messages as m
payloads = pickle.loads(sys.stdin.buffer.read())
kinds = {c.__name__: c for c in m.ALL_MESSAGES}
names = sorted(payloads)
go = threading.Event()

def work(i):
    go.wait()
    for _ in range(30):
        for n in names[i % len(names):] + names[:i % len(names)]:
            for p in payloads[n]:
                kinds[n].decode(p, "k").encode()

threads = [threading.Thread(target=work, args=(i,)) for i in range(6)]
for t in threads:
    t.start()
go.set()
for t in threads:
    t.join()
print("ok")
"""


def test_fresh_processes_decode_every_kind_on_six_threads_without_crashing() -> None:
    import pickle

    rng = np.random.default_rng(3)
    payloads = {c.__name__: [mk.instance(c, rng).encode() for _ in range(3)] for c in mk.KINDS}
    blob = pickle.dumps(payloads)
    for i in range(24):
        r = subprocess.run([sys.executable, "-X", "faulthandler", "-c", CHILD, str(REPO)], input=blob,
                           capture_output=True, timeout=60)
        assert r.returncode == 0 and r.stdout.strip() == b"ok", (i, r.returncode, r.stderr.decode()[-2000:])
