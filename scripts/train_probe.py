"""Diagnostic: ``magwarp train`` with a heartbeat, to find where a training call stalls.

    python scripts/train_probe.py --resume run/checkpoints/last.pt --device cuda ...

Takes the arguments of ``magwarp train``. Every ``PROBE_EVERY`` env steps (default 24,
one rollout of the gpu preset) it prints the step count, the seconds since start and
the seconds per step since the last line, with the device synchronised first so that
the time is the GPU's. Every ``PROBE_DUMP_S`` seconds (default 60) it prints every
thread's Python stack (faulthandler), so a call that waits shows where.
"""

from __future__ import annotations

import faulthandler
import os
import sys
import time

import warp as wp
from magwarp.cli.app import main

from magwarp.env import ClimbEnv


def _install_heartbeat(every: int) -> None:
    step = ClimbEnv.step
    start = time.perf_counter()
    state = {"n": 0, "last": start}

    def probed(self, *args, **kwargs):
        out = step(self, *args, **kwargs)
        state["n"] += 1
        if state["n"] == 1 or state["n"] % every == 0:
            wp.synchronize_device(self.device)
            now = time.perf_counter()
            per = (now - state["last"]) / (1 if state["n"] == 1 else every)
            print(f"[probe] step {state['n']} worlds {self.num_worlds} t {now - start:.1f} s "
                  f"{per * 1e3:.1f} ms/step", file=sys.stderr, flush=True)  # fmt: skip
            state["last"] = now
        return out

    ClimbEnv.step = probed


if __name__ == "__main__":
    faulthandler.dump_traceback_later(float(os.environ.get("PROBE_DUMP_S", "60")), repeat=True)
    _install_heartbeat(int(os.environ.get("PROBE_EVERY", "24")))
    print(f"[probe] start {time.strftime('%H:%M:%S')}", file=sys.stderr, flush=True)
    main(["train", *sys.argv[1:]])
