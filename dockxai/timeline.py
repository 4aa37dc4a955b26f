"""When each stage of `make all` ran, drawn as a Gantt chart, beside the machine's speed that day.

`python -m dockxai.timeline run LOG NAME RUN -- COMMAND...` runs COMMAND and appends one line to
LOG (its name, start and end in seconds since the epoch, exit status, and RUN, the make run's
start time), keeping COMMAND's exit status. `python -m dockxai.timeline show LOG RUN` prints one
bar per stage of that run on a common time axis, the wall time and how busy make's job slots
were. `python -m dockxai.timeline calibrate` prints the machine's rate on a fixed small benchmark
(the shipped agent's batched closed loop, in vessel-steps per second on one thread), so that
times measured on different days can be compared.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

WIDTH = 60
"""Characters of the time axis."""


def record(log: Path, name: str, command: list[str], run: str = "") -> int:
    """Run `command`, append its entry to `log` (tagged with `run`, the make run it belongs to),
    return its exit status."""
    started = time.time()
    status = subprocess.call(command)
    entry = {"name": name, "start": started, "end": time.time(), "status": status, "run": run}
    log.parent.mkdir(parents=True, exist_ok=True)
    handle = os.open(log, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(handle, (json.dumps(entry) + "\n").encode())  # one write: lines of two jobs never interleave
    finally:
        os.close(handle)
    return status


def entries(log: Path, run: str | None = None) -> list[dict]:
    """The log's entries (of make run `run` only, when given) in start order; lines that do not parse are skipped."""
    found = []
    for line in log.read_text().splitlines() if log.is_file() else []:
        try:
            entry = json.loads(line)
            if run is not None and str(entry.get("run", "")) != run:
                continue
            found.append({"name": str(entry["name"]), "start": float(entry["start"]), "end": float(entry["end"]),
                          "status": int(entry.get("status", 0))})
        except (ValueError, KeyError, TypeError, AttributeError):
            continue
    return sorted(found, key=lambda e: e["start"])


def busy_slots(items: list[dict]) -> float:
    """Mean number of stages running at once over the span of `items` (make's slots in use)."""
    if not items:
        return 0.0
    span = max(e["end"] for e in items) - min(e["start"] for e in items)
    return sum(e["end"] - e["start"] for e in items) / span if span > 0 else float(len(items))


def gantt(items: list[dict], width: int = WIDTH) -> str:
    """One line per stage: name, start and end (min:s from the first start), duration, bar."""
    if not items:
        return "timeline: no stages recorded"
    origin = min(e["start"] for e in items)
    span = max(max(e["end"] for e in items) - origin, 1e-9)
    label = max(len(e["name"]) for e in items)
    lines = []
    for e in items:
        left = int(round((e["start"] - origin) / span * width))
        right = max(left + 1, int(round((e["end"] - origin) / span * width)))
        bar = " " * left + "#" * (right - left) + " " * (width - right)
        failed = "" if e["status"] == 0 else f"  exit {e['status']}"
        lines.append(f"{e['name']:<{label}}  {_clock(e['start'] - origin)}-{_clock(e['end'] - origin)}  "
                     f"{_clock(e['end'] - e['start']):>7}  |{bar}|{failed}")
    lines.append(f"wall {_clock(span)}, {busy_slots(items):.2f} stages running at once on average")
    return "\n".join(lines)


def _clock(seconds: float) -> str:
    minutes, rest = divmod(int(round(seconds)), 60)
    return f"{minutes}:{rest:02d}"


CALIBRATION_REPEATS = 5
"""Timed rollouts of the calibration, the fastest reported: one lasts a fraction of a second, and a
single one read 20 % low at the end of a `make all` on an idle machine."""


def calibrate(vessels: int = 1000, seconds: int = 60, repeats: int = CALIBRATION_REPEATS) -> float:
    """Vessel-steps per second of the shipped agent sailing `vessels` LP4 starts for `seconds` s on one
    thread: the fastest of `repeats` rollouts."""
    import numpy as np

    from dockxai.agent.policy import load_policy, use_one_thread
    from dockxai.simulation.phases import start_region
    from dockxai.simulation.rollout import rollout

    agent = load_policy()
    use_one_thread()
    eta, nu, target = start_region("LP4").sample(np.random.default_rng(0), vessels)
    rollout(agent.policy.act, eta[:50], nu[:50], target[:50], 5, record=False)  # warm the compiled kernels
    fastest = math.inf
    for _ in range(repeats):
        started = time.perf_counter()
        rollout(agent.policy.act, eta, nu, target, seconds, record=False)
        fastest = min(fastest, time.perf_counter() - started)
    return vessels * seconds / fastest


def main(arguments: list[str]) -> int:
    if arguments[:1] == ["run"] and "--" in arguments and arguments.index("--") in (3, 4):
        split = arguments.index("--")
        log, name, *run = arguments[1:split]
        return record(Path(log), name, arguments[split + 1:], run[0] if run else "")
    if arguments[:1] == ["show"] and len(arguments) in (2, 3):
        run = arguments[2] if len(arguments) == 3 else None
        items = entries(Path(arguments[1]), run)
        print(gantt(items) if items else "timeline: no stage was run (every target was up to date)")
        if run is not None and run.isdigit():
            print(f"make wall time: {_clock(time.time() - int(run))}")
        return 0
    if arguments == ["calibrate"]:
        print(f"calibration: the shipped agent sails {calibrate():,.0f} vessel-steps/s on one thread "
              f"(1000 LP4 vessels, 60 s, fastest of {CALIBRATION_REPEATS})")
        return 0
    print("usage: python -m dockxai.timeline run LOG NAME [RUN] -- COMMAND... | show LOG [RUN] | calibrate",
          file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
