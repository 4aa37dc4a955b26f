"""`dockxai explain` of one decision: where its time goes, and its wall time from the shell beside peers.

The command is `dockxai --data-dir DIR explain dagger-ort:f3:3 --episode 3 --t 120` (and `--json`).
`--data-dir` gives a data directory that holds that model; without it one is built in a temporary
folder: the synthetic stand-in's episodes (`synthetic.synthetic_episodes`, 500 episodes of 500 s,
250,000 rows) and a depth-3 ORT of f3 fitted on a share of its training rows, saved as
`models/dagger-ort/f3/depth_3.json`.

Printed, over `--repeats` fresh processes each (the machine is shared: the fastest run is the one
least disturbed, the median the typical one; the load average is printed before and after):
- the command's parts, timed inside a fresh process in the order the stage runs them: importing
  the command line (building every subcommand), the stage's own imports, loading the model, reading
  the episodes table, the state, the background, loading the agent, the agent's action, the Shapley
  values, the rest of the explanation and printing;
- the command's wall time from the shell (a subprocess, as a user runs it), text and `--json`;
- peers in the same run: `python -c "import numpy, pyarrow.parquet"` (a floor: the two libraries the
  answer needs), `dockxai --version` (the command line alone: importing and building every
  subcommand) and the same explanation through the full library path of the previous
  implementation (the estimator by `load_model`, the table by pandas, the agent by torch, the
  compiled tree), with its parts, whose output is checked to be the command's, byte for byte;
- CPU seconds (user + system) of the fastest run, which depend less on the load than the wall time.

    PYTHONPATH=. python bench/bench_explain.py [--data-dir DIR] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
MODEL, EPISODE, T = "dagger-ort:f3:3", 3, 120

TIMER = r'''
import json, sys, time
clock = time.perf_counter
marks = [("start", clock())]
def mark(name):
    marks.append((name, clock()))
'''
"""The opening of both timed scripts: `mark(name)` records the time since the last mark."""

PARTS = TIMER + r'''
import dockxai.cli
mark("import the command line")
import numpy as np
from dockxai.agent.weights import read_policy_arrays
from dockxai.evaluation.models import ModelLibrary
from dockxai.explanation import StateExplanation, as_explainable, exact_shapley, explain_state
from dockxai.layout import DataDir
from dockxai.stages import explain
from dockxai.trees import payloads
import pyarrow.parquet
mark("the stage's imports")
config = explain.Config(model=sys.argv[2], episode=int(sys.argv[3]), t=int(sys.argv[4]))
data = DataDir(sys.argv[1])
groups = explain._models(config.spec, ModelLibrary(data, raw_trees=True))
mark("load the model")
episodes = explain.read_episodes(data)
mark("read the episodes table")
state, source = explain._state(config, data, episodes)
mark("find the state")
background = explain._background(config, data, episodes)
mark("draw the background")
agent = explain.load_agent(config.agent)
mark("load the agent")
agent.policy.act(state[None])
mark("the agent's action")
(label, estimator, actions), = groups
exact_shapley(as_explainable(estimator, action=actions[0]).predict, state, background)
mark("Shapley values")
result = explain_state(estimator, state, background=background, agent=agent.policy.act, actions=actions, label=label)
mark("explain_state (Shapley and agent again)")
summary = explain.Summary(StateExplanation(model=str(config.spec), kind=config.spec.kind, feature_names=result.feature_names,
                                           state=result.state, actions=result.actions), source)
text = "\n".join(summary.output())
mark("render the text")
print(json.dumps([[name, b - a] for (_, a), (name, b) in zip(marks, marks[1:])]))
'''

LIBRARY = TIMER + r'''
from dataclasses import replace
import numpy as np
import pandas
import dockxai.cli, dockxai.dataset, dockxai.storage  # what the command line imported before, with every stage
mark("import the command line (pandas)")
from dockxai import STATE_COLUMNS
from dockxai.catalogue import ModelName
from dockxai.explanation import StateExplanation, background_sample, explain_state
from dockxai.layout import DataDir
from dockxai.stages.explain import Source, Summary
from dockxai.trees.export import load_model
mark("the stage's imports")
data = DataDir(sys.argv[1])
name = ModelName.parse(sys.argv[2])
episode, t = int(sys.argv[3]), int(sys.argv[4])
estimator = load_model(data.model(name.kind, name.action, name.depth))
mark("load the model (scikit-learn, numba)")
frame = data.episodes.read()
mark("read the episodes table (pandas)")
row = frame[(frame["episode"] == episode) & (frame["t"] == t)]
state = row[list(STATE_COLUMNS)].to_numpy(dtype=float)[0]
mark("find the state")
train = frame[frame["split"] == "train"]
background = background_sample(train[list(STATE_COLUMNS)].to_numpy(), 100, seed=0)
mark("draw the background")
from dockxai.agent.policy import load_policy, use_one_thread
agent = load_policy()
use_one_thread()
mark("load the agent (torch)")
result = explain_state(estimator, state, background=background, agent=agent.policy.act, actions=(name.action,),
                       label=str(name))
mark("explain_state (compiled tree)")
explanation = StateExplanation(model=str(name), kind=name.kind, feature_names=STATE_COLUMNS, state=tuple(state.tolist()),
                               actions=tuple(replace(a, kind=name.kind) for a in result.actions))
source = Source("episode", data.episodes.path, episode, t)
print("\n".join(Summary(explanation, source, "--json" in sys.argv).output()))
mark("render")
print(json.dumps([[name, b - a] for (_, a), (name, b) in zip(marks, marks[1:])]), file=sys.stderr)
'''


@dataclass
class Timing:
    """Runs of one command: the fastest wall time, the CPU seconds of that run, the median wall time,
    and the fastest run's stdout and stderr."""

    wall: float
    cpu: float
    median: float
    stdout: str
    stderr: str


def timed(command: list[str], repeats: int, env: dict[str, str]) -> Timing:
    """`repeats` runs of `command` from the shell."""
    runs = []
    for _ in range(repeats):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        done = subprocess.run(command, capture_output=True, text=True, env=env, cwd=ROOT)
        wall = time.perf_counter() - start
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if done.returncode != 0:
            raise SystemExit(f"{' '.join(command)} failed:\n{done.stderr}")
        cpu = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
        runs.append((wall, cpu, done.stdout, done.stderr))
    fastest = min(runs)
    return Timing(fastest[0], fastest[1], statistics.median(run[0] for run in runs), fastest[2], fastest[3])


def show_parts(title: str, parts: dict[str, float]) -> None:
    print(f"\n{title}")
    for name, seconds in parts.items():
        print(f"  {name:40s} {1000 * seconds:8.1f} ms")
    print(f"  {'sum':40s} {1000 * sum(parts.values()):8.1f} ms")


def build_data(root: Path) -> None:
    """The synthetic episodes (500 x 500 s) and a depth-3 ORT of f3 as `models/dagger-ort/f3/depth_3.json`."""
    sys.path.insert(0, str(Path(__file__).parent))
    from synthetic import synthetic_episodes

    from dockxai import STATE_COLUMNS
    from dockxai.layout import DataDir
    from dockxai.storage import provenance
    from dockxai.trees import OptimalTreeRegressor, save_model

    data = DataDir(root)
    frame = synthetic_episodes(250_000, 500)
    data.episodes.write(frame, provenance("bench", seed=0))
    train = frame[frame["split"] == "train"].iloc[::20]
    model = OptimalTreeRegressor(max_depth=3, n_restarts=1, cp=0.0, random_state=0)
    model.fit(train[list(STATE_COLUMNS)], train["f3"])
    path = data.model("dagger-ort", "f3", 3)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_model(model, path, provenance={"bench": "bench_explain.py"})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-dir", type=Path, help="a data directory holding dagger-ort:f3:3 and episodes.parquet")
    parser.add_argument("--repeats", type=int, default=5, help="fresh processes per figure (the fastest is printed)")
    options = parser.parse_args()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    with tempfile.TemporaryDirectory() as folder:
        data_dir = options.data_dir
        if data_dir is None:
            data_dir = Path(folder) / "data"
            print("building a data directory (synthetic episodes, a depth-3 ORT of f3) ...", flush=True)
            build_data(data_dir)
        arguments = [str(data_dir), MODEL, str(EPISODE), str(T)]
        command = [PYTHON, "-m", "dockxai", "--data-dir", str(data_dir), "explain", MODEL, "--episode", str(EPISODE),
                   "--t", str(T)]
        print(f"load before: {os.getloadavg()[0]:.2f} (1-minute average, {os.cpu_count()} cores)")

        parts: dict[str, float] = {}
        for _ in range(options.repeats):
            run = json.loads(subprocess.run([PYTHON, "-c", PARTS, *arguments], capture_output=True, text=True, env=env,
                                            cwd=ROOT, check=True).stdout)
            for name, seconds in run:
                parts[name] = min(parts.get(name, float("inf")), seconds)
        show_parts(f"parts of one explanation in a fresh process (fastest of {options.repeats}):", parts)

        floor = timed([PYTHON, "-c", "import numpy, pyarrow.parquet"], options.repeats, env)
        version = timed([PYTHON, "-m", "dockxai", "--version"], options.repeats, env)
        text = timed(command, options.repeats, env)
        as_json = timed([*command, "--json"], options.repeats, env)
        library = timed([PYTHON, "-c", LIBRARY, *arguments], options.repeats, env)
        library_json = timed([PYTHON, "-c", LIBRARY, *arguments, "--json"], 1, env)
        show_parts("the full library path (previous implementation), parts of its fastest run:",
                   dict(json.loads(library.stderr.splitlines()[-1])))
        rows = [("dockxai explain (text)", text), ("dockxai explain --json", as_json),
                ("floor: import numpy, pyarrow.parquet", floor), ("dockxai --version (the command line alone)", version),
                ("full library path (previous)", library)]
        print(f"\nwall time from the shell ({options.repeats} runs each: fastest, median; CPU seconds of the fastest):")
        for name, timing in rows:
            print(f"  {name:44s} {timing.wall:6.3f} s  median {timing.median:6.3f} s  {timing.cpu:6.3f} s CPU")
        print(f"  explain / floor: {text.wall / floor.wall:.2f} x (fastest), {text.median / floor.median:.2f} x (median)")
        print(f"  full library path / explain: {library.wall / text.wall:.1f} x (fastest), "
              f"{library.median / text.median:.1f} x (median)")
        same = text.stdout == library.stdout and as_json.stdout == library_json.stdout
        print(f"  output of the command == output of the full library path (text and --json): {'yes' if same else 'NO'}")
        print(f"load after: {os.getloadavg()[0]:.2f}")
        if not same:
            raise SystemExit("the command's output differs from the full library path's")


if __name__ == "__main__":
    main()
