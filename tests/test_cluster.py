"""The parallel stages through `--scheduler` on a Dask cluster give the files they give here.

A `LocalCluster` of two worker processes on the loopback address stands in for a cluster. The
clocks the files record (the provenance's `created`, each fit's `fit_seconds`) are frozen in this
process and on every worker, so that whole files can be compared byte for byte. One worker is
killed while fit-ort runs: Dask runs its task again elsewhere and the files stay the same.
"""

from __future__ import annotations

import importlib
import os
import shutil
import time
import types
from collections.abc import Callable, Iterator
from pathlib import Path

import pandas as pd
import pytest

distributed = pytest.importorskip("distributed", reason="Dask's distributed scheduler is not installed "
                                                        "(pip install dockxai[cluster])")

from distributed import Client, LocalCluster, WorkerPlugin  # noqa: E402

from dockxai import ACTION_COLUMNS  # noqa: E402
from dockxai.stages._fitting import ActionSplits  # noqa: E402
from tests.synthetic_episodes import episodes_table  # noqa: E402
from tests.synthetic_formulas import write_front  # noqa: E402

COLLECT = ("collect", "--episodes", "8", "--seconds", "40", "--split", "50/25/25")
FIT_ORT = ("fit-ort", "--action", "f3", "--max-depth", "3", "--lambdas", "1e-4,1e-3", "--restarts", "1", "--jobs", "1")
EVALUATE = ("evaluate", "--episodes", "20", "--seconds", "40", "--validation-episodes", "10", "--jobs", "1")
OTHERS = (  # the other stages that take --scheduler, at tiny sizes
    ("fit-lmt", "--max-leaves", "4", "--min-samples-leaf", "10"),
    ("fit-nnrt", "--action", "f3", "--max-depth", "1", "--lambdas", "1e-3,1e-2", "--inits", "2", "--routing-steps", "5",
     "--max-epochs", "5"),
    ("simulate", "--episodes", "9", "--seconds", "50", "--replace", "f3=ort:2"),
    ("dagger", "--model", "ort", "--depth", "1", "--iterations", "1", "--episodes", "2", "--seconds", "20",
     "--validation-episodes", "9", "--validation-seconds", "30", "--jobs", "1"),
)
pytestmark = pytest.mark.filterwarnings("ignore:Port 8787 is already in use")  # a second cluster's status page

FORMULAS = ("0.05", "0.5 * tanh(u)", "0.5 * tanh(u) - 0.001 * x_tilde")
"""Each action's formula front: evaluate sails formulas too."""
EPISODES_PER_TASK = 7
"""Chunks of starts this small give every configuration of the closed loops several tasks."""


CLOCKED = ("dockxai.storage", "dockxai.stages.fit_lmt", "dockxai.stages.fit_ort", "dockxai.stages.fit_nnrt",
           "dockxai.stages.dagger", "dockxai.distillation.dagger")
"""The modules whose clock readings end up in files: provenance dates, fit and step seconds."""


def frozen_time() -> types.ModuleType:
    """The `time` module with a clock that stands at 0 (1970-01-01 for dates)."""
    frozen = types.ModuleType("frozen_time")
    frozen.__dict__.update(vars(time))
    frozen.perf_counter = lambda: 0.0
    frozen.gmtime = lambda seconds=None: time.gmtime(0 if seconds is None else seconds)
    return frozen


def freeze_clocks() -> None:
    """Every clock that dockxai writes into a file reads 0, in this process."""
    frozen = frozen_time()
    for name in CLOCKED:
        importlib.import_module(name).time = frozen


class FrozenClocks(WorkerPlugin):
    """`freeze_clocks` on every worker, those that replace a lost one included."""

    def setup(self, worker) -> None:
        freeze_clocks()


class KillOnce(WorkerPlugin):
    """Ends its worker's process the first time any worker starts a task whose key begins with
    `prefix` (the marker file tells the workers that it happened)."""

    def __init__(self, marker: Path, prefix: str) -> None:
        self.marker, self.prefix = marker, prefix

    def transition(self, key, start, finish, **kwargs) -> None:
        if finish == "executing" and str(key).startswith(self.prefix):
            try:
                self.marker.touch(exist_ok=False)
            except FileExistsError:
                return
            os._exit(1)


def local_cluster() -> LocalCluster:
    return LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None)


def dockxai(root: Path, *arguments: str, scheduler: str | None = None) -> int:
    """Run `dockxai --data-dir ROOT [--scheduler ADDRESS] ARGS` here; its exit status."""
    from dockxai.cli import main

    options = ["--quiet", "--seed", "2", "--data-dir", str(root)] + (["--scheduler", scheduler] if scheduler else [])
    try:
        main([*options, *arguments])
    except SystemExit as exit_:
        return exit_.code if isinstance(exit_.code, int) else 1
    return 0


def pipeline(root: Path, scheduler: str | None = None) -> None:
    """collect, a formula front per action (hand-written), fit-ort up to depth 3, evaluate and the
    other parallel stages, into `root`."""
    assert dockxai(root, *COLLECT, scheduler=scheduler) == 0
    for action in ACTION_COLUMNS:
        write_front(root, action, FORMULAS)
    for command in (FIT_ORT, EVALUATE, *OTHERS):
        assert dockxai(root, *command, scheduler=scheduler) == 0, command


def files(root: Path) -> dict[str, bytes]:
    """Every file a run left (its locks aside), by path."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and ".locks" not in p.parts}


@pytest.fixture(scope="module")
def patched():
    from dockxai.evaluation import closed_loop

    with pytest.MonkeyPatch.context() as monkeypatch:
        for name in CLOCKED:
            monkeypatch.setattr(importlib.import_module(name), "time", time)  # restored when the module's tests end
        freeze_clocks()
        monkeypatch.setattr(closed_loop, "EPISODES_PER_TASK", EPISODES_PER_TASK)
        dagger = importlib.import_module("dockxai.distillation.dagger")  # the package exports a function of that name
        monkeypatch.setattr(dagger, "EPISODES_PER_TASK", EPISODES_PER_TASK)
        yield


@pytest.fixture(scope="module")
def cluster(patched) -> Iterator[types.SimpleNamespace]:
    """The cluster's scheduler `address` and a `client` of it."""
    with local_cluster() as cluster, Client(cluster) as client:
        client.register_plugin(FrozenClocks(), name="frozen-clocks")
        yield types.SimpleNamespace(address=cluster.scheduler_address, client=client)


@pytest.fixture(scope="module")
def local_run(tmp_path_factory, patched) -> Path:
    """`pipeline` here."""
    root = tmp_path_factory.mktemp("local")
    pipeline(root)
    return root


def test_the_cluster_gives_the_files_of_a_local_run(local_run, cluster, tmp_path):
    root = tmp_path / "cluster"
    pipeline(root, cluster.address)
    local, remote = files(local_run), files(root)
    assert sorted(remote) == sorted(local)
    assert {"models/ort/f3/depth_3.json", "metrics/ort_f3.parquet", "evaluation/closed_loop.parquet",
            "evaluation/outcomes.parquet", "models/lmt.json", "metrics/nnrt_f3.parquet", "simulate/episodes.parquet",
            "metrics/dagger_ort_1.parquet", "models/dagger-ort/f1/depth_1.json"} <= set(local)
    assert "sr:all:best" in set(pd.read_parquet(root / "evaluation" / "closed_loop.parquet")["configuration"])
    assert [name for name in local if remote[name] != local[name]] == []


def test_a_worker_lost_during_fit_ort_changes_no_file(local_run, cluster, tmp_path):
    root = tmp_path / "lost-worker"
    root.mkdir()
    shutil.copy(local_run / "episodes.parquet", root / "episodes.parquet")
    marker = tmp_path / "killed"
    cluster.client.register_plugin(KillOnce(marker, "fit-ort-"), name="kill-once")
    try:
        assert dockxai(root, *FIT_ORT, scheduler=cluster.address) == 0
    finally:
        cluster.client.unregister_worker_plugin("kill-once")
    assert marker.exists()  # a worker did die in a task
    made = files(root)
    expected = {name: content for name, content in files(local_run).items()
                if name.startswith(("models/ort/", "metrics/ort_")) or name == "episodes.parquet"}
    assert sorted(made) == sorted(expected)
    assert [name for name in expected if made[name] != expected[name]] == []


def test_an_interrupted_client_leaves_no_file_and_no_task(local_run, cluster, tmp_path, monkeypatch):
    from dockxai.evaluation import closed_loop

    root = tmp_path / "interrupted"
    shutil.copytree(local_run, root, ignore=shutil.ignore_patterns("evaluation", ".locks"))

    class Interrupting:  # a progress bar whose first finished task is Ctrl-C
        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def add_task(self, *args, **kwargs):
            return 0

        def advance(self, task):
            raise KeyboardInterrupt

    monkeypatch.setattr(closed_loop, "progress_bar", lambda quiet: Interrupting())
    assert dockxai(root, *EVALUATE, scheduler=cluster.address) == 130
    assert not (root / "evaluation").exists() or not list((root / "evaluation").iterdir())
    assert wait_for(lambda: cluster.client.run_on_scheduler(scheduled_tasks) == 0)  # the stage's tasks were cancelled


def scheduled_tasks(dask_scheduler) -> int:
    return len(dask_scheduler.tasks)


def wait_for(condition: Callable[[], bool], seconds: float = 60) -> bool:
    """Whether `condition` holds within `seconds` (polled)."""
    deadline = time.monotonic() + seconds
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def slow_for_the_first(shared: list[int], k: int, n: int) -> int:
    time.sleep(0.05 * (n - k))  # the first tasks finish last
    return shared[0] * 100 + k


def test_results_come_back_in_task_order_with_the_shared_inputs(cluster):
    from dockxai.parallel import ClusterTasks, Tasks

    arguments = [(k, 6) for k in range(6)]
    expected = [700 + k for k in range(6)]
    assert list(ClusterTasks(cluster.client, cluster.address).map(slow_for_the_first, arguments, shared=([7],))) == expected
    assert sorted(ClusterTasks(cluster.client, cluster.address).unordered(slow_for_the_first, arguments, shared=([7],))) \
        == list(enumerate(expected))
    assert list(Tasks(1).map(slow_for_the_first, arguments, shared=([7],))) == expected
    assert list(Tasks(1).unordered(slow_for_the_first, arguments, shared=([7],))) == list(enumerate(expected))


def ort_payload(splits: ActionSplits) -> dict:
    from dockxai.stages import fit_ort

    _, model = fit_ort._fit_one(splits, "f3", 2, 1e-5, fit_ort.Config(restarts=1))
    return model.to_payload()


def test_a_fit_on_a_worker_is_the_fit_here(cluster):
    """Thousands of rows, as Dask would hand them to a worker unaligned: the tree is the same to the
    last bit (its arrays reach the task as aligned copies)."""
    from dockxai.parallel import ClusterTasks

    splits = ActionSplits.of(episodes_table(rows_per_episode=2000), "f3")
    [remote] = ClusterTasks(cluster.client, cluster.address).map(ort_payload, [()], shared=(splits,))
    assert remote == ort_payload(splits)


def test_tasks_whose_scattered_inputs_died_with_a_worker_run_again(cluster, monkeypatch):
    """The only worker that holds the scattered inputs is lost before any task ran: the tasks are
    cancelled by Dask, and submitted again with the inputs scattered anew."""
    from dockxai.parallel import ClusterTasks, _pack

    client = cluster.client
    scattered = []
    real = ClusterTasks._scatter

    def scatter_then_lose(self, shared):
        if scattered:
            scattered.append("again")
            return real(self, shared)
        holder = sorted(client.scheduler_info()["workers"])[0]
        handles = client.scatter([_pack(shared)], workers=[holder], hash=False)
        client.run(os._exit, 1, workers=[holder], on_error="ignore")
        assert wait_for(lambda: holder not in client.scheduler_info()["workers"])
        scattered.append("lost")
        return handles

    monkeypatch.setattr(ClusterTasks, "_scatter", scatter_then_lose)
    arguments = [(k, 4) for k in range(4)]
    assert list(ClusterTasks(client, cluster.address).map(slow_for_the_first, arguments, shared=([3],))) \
        == [300 + k for k in range(4)]
    assert scattered == ["lost", "again"]
    assert wait_for(lambda: len(client.scheduler_info()["workers"]) == 2)  # the nanny restarted the worker


def test_a_scheduler_that_cannot_be_reached_is_one_line(tmp_path, run_cli, monkeypatch):
    import socket

    from dockxai import parallel

    with socket.socket() as probe:  # a port of this machine that nothing listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    monkeypatch.setattr(parallel, "CONNECT_SECONDS", 1)
    code, _, err = run_cli("--data-dir", str(tmp_path), "--scheduler", f"tcp://127.0.0.1:{port}", "simulate",
                           "--episodes", "2", "--seconds", "5")
    assert code == 1
    assert err.startswith(f"dockxai: error: cannot reach the Dask scheduler at tcp://127.0.0.1:{port}")
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "simulate").exists()


def test_without_distributed_the_scheduler_option_names_the_extra(tmp_path, run_cli, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed fails
    monkeypatch.setenv("DOCKXAI_SCHEDULER", "tcp://127.0.0.1:8786")
    code, _, err = run_cli("--data-dir", str(tmp_path), "simulate", "--episodes", "2", "--seconds", "5")
    assert code == 1
    assert "pip install dockxai[cluster]" in err and len(err.strip().splitlines()) == 1


def test_a_worker_of_another_version_is_one_line(cluster, monkeypatch):
    import dockxai
    from dockxai.errors import DockxaiError
    from dockxai.parallel import ClusterTasks

    monkeypatch.setattr(dockxai, "__version__", "0.0.0-other")  # the client's version, as the tasks see it
    with pytest.raises(DockxaiError, match=r"a Dask worker runs dockxai .*, this client 0\.0\.0-other: install"):
        list(ClusterTasks(cluster.client, cluster.address).map(slow_for_the_first, [(0, 1)], shared=([1],)))


def end_the_worker() -> None:
    os._exit(1)


def test_a_task_that_ends_its_workers_stops_the_stage_in_one_line():
    import dask

    from dockxai.errors import DockxaiError
    from dockxai.parallel import ClusterTasks

    with dask.config.set({"distributed.scheduler.allowed-failures": 0}), local_cluster() as cluster, \
            Client(cluster) as client:
        with pytest.raises(DockxaiError, match="a task ended the Dask worker running it again and again"):
            list(ClusterTasks(client, cluster.scheduler_address).map(end_the_worker, [()], name="fit-ort"))
