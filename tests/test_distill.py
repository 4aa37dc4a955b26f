"""`dockxai distill`: the size-safety front and its choice on planted outcomes, the Pareto set
against brute force, candidate numbers and controller strings, the stage end to end (files,
confirmation, resume) and bad input."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from dockxai import ACTION_COLUMNS
from dockxai.catalogue import ModelName, parse_controller
from dockxai.distillation.candidates import Candidate, load_candidate
from dockxai.evaluation.depth_choice import Margins, Outcome
from dockxai.evaluation.front import Sailed, front_rows, pareto_optimal
from dockxai.evaluation.paired import paired_difference
from dockxai.layout import DataDir
from dockxai.stages import distill
from tests.synthetic_episodes import episodes_table, write_episodes

N = 2000


def planted(collide: list[int], fail_to_dock: list[int]) -> Outcome:
    """An outcome over N starts that collides on the starts `collide` and docks on all but `fail_to_dock`."""
    collided = np.zeros(N, dtype=bool)
    collided[collide] = True
    docked = np.ones(N, dtype=bool)
    docked[fail_to_dock] = False
    docked[collide] = False
    return Outcome(collided, docked)


AGENT = planted(list(range(10)), list(range(10, 20)))


def dominated(i: int, size: np.ndarray, risk: np.ndarray) -> bool:
    return any(size[j] <= size[i] and risk[j] <= risk[i] and (size[j] < size[i] or risk[j] < risk[i])
               for j in range(len(size)) if j != i)


def test_the_smallest_passing_candidate_is_chosen_and_the_front_is_the_pareto_set():
    """Planted outcomes paired with the agent's (10 collisions, 20 undocked in 2000 starts):
    `tiny` collides on 120 more starts (+6 pp: fails), `drifts` docks 200 fewer (-10 pp: fails),
    `twin` and `twin_worse` have the smallest passing size, `twin_worse` with 4 more collisions
    (its upper bound higher: the tie goes to `twin`, listed after it), `big` passes and never
    collides. The chosen row, `passes` and `on_front` are known by construction."""
    same = AGENT
    candidates = [
        Sailed("tiny", 20, planted(list(range(130)), list(range(130, 140)))),
        Sailed("drifts", 40, planted(list(range(10)), list(range(10, 220)))),
        Sailed("twin_worse", 70, planted(list(range(14)), list(range(14, 20)))),
        Sailed("twin", 70, same),
        Sailed("middle", 90, same),
        Sailed("big", 500, planted([], list(range(10, 20)))),
    ]
    margins = Margins(collision=0.01, docked=0.02)
    rows = pd.DataFrame(front_rows(candidates, AGENT, margins)).set_index("controller")
    assert rows["passes"].to_dict() == {"tiny": False, "drifts": False, "twin_worse": True, "twin": True,
                                        "middle": True, "big": True}
    assert rows.index[rows["chosen"]].tolist() == ["twin"]
    for name, sailed in zip(rows.index, candidates):  # the differences are the paired ones, the verdict the rule's
        expected = paired_difference(sailed.outcome.collided, AGENT.collided)
        assert rows.loc[name, "collision_diff_high"] == pytest.approx(expected["diff_high"])
        assert rows.loc[name, "passes"] == (rows.loc[name, "collision_diff_high"] <= margins.collision
                                            and rows.loc[name, "docked_diff_low"] >= -margins.docked)
    size, risk = rows["size"].to_numpy(), rows["collision_diff"].to_numpy()
    assert rows["on_front"].tolist() == [not dominated(i, size, risk) for i in range(len(rows))]
    assert rows.index[rows["on_front"]].tolist() == ["tiny", "drifts", "big"]  # drifts: as safe as the agent, 40


def test_nothing_is_chosen_when_nothing_passes():
    rows = front_rows([Sailed("a", 10, planted(list(range(200)), [])), Sailed("b", 20, planted(list(range(90)), []))],
                      AGENT)
    assert not any(row["passes"] or row["chosen"] for row in rows)
    assert [row["on_front"] for row in rows] == [True, True]


def test_pareto_set_against_brute_force_with_ties():
    rng = np.random.default_rng(0)
    for _ in range(200):
        n = int(rng.integers(1, 12))
        size, risk = rng.integers(0, 5, n).astype(float), rng.integers(0, 5, n) / 100.0
        assert pareto_optimal(size, risk).tolist() == [not dominated(i, size, risk) for i in range(n)]


def test_candidate_numbers_name_one_candidate_each_and_parse_as_controllers():
    grid = [Candidate(learner, depth=d, leaf_features=k) for learner in ("ort", "lmt") for d in range(1, 21)
            for k in range(10)] + [Candidate("sr", length=length) for length in range(3, 257)]
    numbers = [c.number for c in grid]
    assert len(set(numbers)) == len(grid) and all(1 <= n <= 9999 for n in numbers)
    for candidate in grid:
        assert Candidate.of(candidate.number) == candidate
        models = parse_controller(distill.controller_text(candidate.number))
        assert models == {a: ModelName("distill", a, candidate.number) for a in ACTION_COLUMNS}
    assert Candidate("ort", depth=2, leaf_features=3).number == 1023 and Candidate("sr", length=10).number == 3010
    assert Candidate("ort", depth=2, leaf_features=9).max_leaf_features is None
    for number in (5, 1005, 3002, 4000):
        with pytest.raises(ValueError, match="not the number of a distill candidate"):
            Candidate.of(number)


def test_the_grid_lists_each_learner_then_depth_then_leaf_features_or_length():
    config = distill.Config(learners=("sr", "ort"), depths=(2, 1), leaf_features=(9, 1), lengths=(9, 5))
    assert [c.number for c in config.candidates()] == [3005, 3009, 1011, 1019, 1021, 1029]


TINY = dict(learners=("ort", "sr"), depths=(1,), leaf_features=(1, 9), lengths=(7,), iterations=1, episodes=3,
            seconds=40, validation_seconds=60, dagger_validation_episodes=4, validation_episodes=6, confirm_episodes=8,
            weighting="none", sr_evaluations=400, jobs=1, collision_margin=0.5, docked_margin=0.5)


def tiny_sweep(folder, **options):
    if not DataDir(folder).episodes.exists():
        write_episodes(folder, episodes_table(rows_per_episode=120))
    return distill.run(distill.Config(**{**TINY, **options}), DataDir(folder), quiet=True)


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    folder = tmp_path_factory.mktemp("distill")
    return folder, tiny_sweep(folder)


def test_the_sweep_writes_the_front_its_models_and_the_confirmation(sweep, run_cli):
    """With margins of 50 pp on six starts every candidate passes, so the smallest is chosen."""
    folder, summary = sweep
    data = DataDir(folder)
    front = data.table("distill_front").read()
    assert front["candidate"].tolist() == [1011, 1019, 3007]
    assert front["controller"].tolist() == [f"all=distill:{n}" for n in (1011, 1019, 3007)]
    assert front["passes"].all() and front["chosen"].sum() == 1
    assert front.loc[front["chosen"], "size"].item() == front["size"].min()
    assert (front["collision_margin"] == 0.5).all() and (front["docked_margin"] == 0.5).all()
    assert (front["episodes"] == 6).all()
    provenance = data.table("distill_front").provenance()
    assert provenance["agent_size"] == 166_405 + 18 and provenance["parameters"]["validation_episodes"] == 6
    from dockxai.evaluation.models import ModelLibrary
    from dockxai.evaluation.size import configuration_size

    library = ModelLibrary(data)
    for row in front.itertuples():
        configuration = library.controller(row.controller)
        assert configuration_size(configuration) == row.size
        for action in ACTION_COLUMNS:
            path = data.model("distill", action, row.candidate)
            parameters = json.loads(path.read_text())["provenance"]["parameters"]
            assert parameters["candidate"] == row.candidate and parameters["learner"] == row.learner
            assert parameters["action"] == action and parameters["kept_iteration"] == row.kept_iteration
            assert load_candidate(path) is not None
    tree = library.controller("all=distill:1011").models["f1"].estimator
    assert tree.max_leaf_features == 1 and tree.max_depth == 1
    confirmation = data.table("distill_confirmation").read()
    assert confirmation["controller"].tolist() == front.loc[front["chosen"], "controller"].tolist()
    assert confirmation["episodes"].item() == 8 and confirmation["size"].item() == front["size"].min()
    printed = [line for line in summary.output() if isinstance(line, str) and line.startswith("chosen ")]
    assert len(printed) == 1
    assert printed[0].startswith(f"chosen {confirmation['controller'].item()} (size {front['size'].min():,}) on 8 ")
    chosen = confirmation["controller"].item()
    code, _, err = run_cli("--data-dir", str(folder), "simulate", "--episodes", "2", "--seconds", "20", "--replace", chosen)
    assert code == 0, err
    code, _, err = run_cli("--data-dir", str(folder), "export", chosen, "--format", "text", "--out",
                           str(folder / "chosen.txt"))
    assert code == 0, err and (folder / "chosen.txt").exists()


def test_an_interrupted_sweep_trains_only_the_candidates_it_had_not_finished(sweep, tmp_path, monkeypatch):
    folder, summary = sweep
    import shutil

    shutil.copyfile(DataDir(folder).episodes.path, DataDir(tmp_path).episodes.path)
    save = distill._Checkpoint.save_outcome

    def save_then_stop(self, part, outcome, detail):
        save(self, part, outcome, detail)
        if part == "1019":
            raise KeyboardInterrupt

    monkeypatch.setattr(distill._Checkpoint, "save_outcome", save_then_stop)
    with pytest.raises(KeyboardInterrupt):
        tiny_sweep(tmp_path)
    assert not DataDir(tmp_path).table("distill_front").exists()
    monkeypatch.setattr(distill._Checkpoint, "save_outcome", save)
    resumed = tiny_sweep(tmp_path)
    assert resumed.resumed == 2
    columns = [c for c in summary.front.columns if c != "dagger_seconds"]
    pd.testing.assert_frame_equal(resumed.front[columns], summary.front[columns])
    assert not (tmp_path / "distill" / "checkpoint").exists()


@pytest.mark.parametrize("arguments, message", [
    (("--learners", ""), "--learners is empty"),
    (("--depths", ""), "--depths is empty"),
    (("--learners", "sr", "--lengths", ""), "--lengths is empty"),
    (("--learners", "xgb"), "unknown --learners 'xgb'"),
    (("--depths", "1,x"), "--depths '1,x' is not a comma list of whole numbers"),
    (("--collision-margin", "1.5"), "--collision-margin must be a fraction in [0, 1)"),
    (("--docked-margin", "-0.1"), "--docked-margin must be a fraction in [0, 1)"),
    (("--learners", "sr", "--lengths", "2"), "a formula candidate needs a length of 3"),
    (("--leaf-features", "12"), "--depths or --leaf-features: a tree candidate needs 0 to 9 leaf features"),
])
def test_bad_input_is_one_line_and_a_non_zero_exit(run_cli, tmp_path, arguments, message):
    code, _, err = run_cli("--data-dir", str(tmp_path / "data"), "distill", *arguments)
    assert code != 0 and message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "data" / "distill").exists()


def test_the_report_shows_the_front_as_the_parquet_holds_it_and_the_chosen_controller_whole(sweep, run_cli):
    """Every cell of the report's front table against distill/front.parquet, the confirmation row
    against distill/confirmation.parquet, and the printed controller against `export --format text`."""
    from tests.test_report import _markdown_table

    folder, _ = sweep
    code, _, err = run_cli("--data-dir", str(folder), "report")
    assert code == 0, err
    markdown = (folder / "report" / "report.md").read_text()
    assert "## The smallest controller as safe as the agent (dockxai distill)" in markdown
    front = DataDir(folder).table("distill_front").read()
    cells = _markdown_table(markdown, "The size-safety front")
    assert [row["controller"] for row in cells] == front["controller"].tolist()
    for row, source in zip(cells, front.itertuples()):
        assert int(row["size"]) == source.size
        assert row["collisions [95 % CI]"] == (f"{100 * source.collision_rate:.1f} % [{100 * source.collision_low:.1f}, "
                                               f"{100 * source.collision_high:.1f}]")
        assert row["collisions - agent [paired 95 % CI]"] == (
            f"{100 * source.collision_diff:+.2f} pp [{100 * source.collision_diff_low:+.2f}, "
            f"{100 * source.collision_diff_high:+.2f}]")
        assert row["docked - agent [paired 95 % CI]"].startswith(f"{100 * source.docked_diff:+.2f} pp")
        assert row["as safe as the agent"] == ("yes" if source.passes else "no")
        assert (row["chosen"] == "chosen") == source.chosen and (row["on the front"] == "yes") == source.on_front
    confirmation = DataDir(folder).table("distill_confirmation").read().iloc[0]
    (shown,) = _markdown_table(markdown, "The chosen controller on confirmation starts")
    assert shown["controller"] == confirmation["controller"] and int(shown["starts"]) == confirmation["episodes"]
    assert shown["agent collisions"] == f"{100 * confirmation['agent_collision_rate']:.2f} %"
    verdict = "is as safe as the agent" if confirmation["passes"] else "is not as safe as the agent"
    assert f"the chosen controller ({int(confirmation['size']):,} numbers) {verdict}" in markdown
    assert (folder / "report" / "distill_front.png").stat().st_size > 5_000
    chosen = confirmation["controller"]
    code, _, err = run_cli("--data-dir", str(folder), "export", chosen, "--format", "text", "--out",
                           str(folder / "exported.txt"))
    assert code == 0, err
    exported = [line for line in (folder / "exported.txt").read_text().splitlines() if not line.startswith("Provenance:")]
    assert "\n".join(exported) in markdown
    assert len(exported) <= 60  # one screen


def test_every_candidate_explains(sweep, run_cli):
    folder, summary = sweep
    for number in summary.front["candidate"]:
        code, out, err = run_cli("--data-dir", str(folder), "explain", f"distill:all:{number}", "--episode", "0", "--t",
                                 "10", "--background", "10")
        assert code == 0, err
        assert all(f"{action}: distill:{action}:{number} gives" in out for action in ACTION_COLUMNS)


def test_a_constant_formula_explains_without_a_coefficient_table(tmp_path, run_cli):
    """A formula that is one constant (a front's shortest member, or a DAgger formula of an action
    the states hardly move) has no term per state: the explanation shows the constant alone."""
    from dockxai import STATE_COLUMNS
    from dockxai.storage import provenance
    from dockxai.symbolic import Expression, save_expression

    data = DataDir(tmp_path)
    save_expression(Expression.from_nodes([("const", -0.25)], STATE_COLUMNS), data.model("sr", "f1", 1),
                    provenance("fit-sr", seed=0))
    state = ",".join(f"{name}=0" for name in STATE_COLUMNS)
    code, out, err = run_cli("--data-dir", str(tmp_path), "explain", "sr:f1:1", "--state", state, "--background", "0")
    assert code == 0, err
    assert "f1: sr:f1:1 gives -0.25" in out and "constant" in out and "coefficient   contribution" not in out


def test_a_sweep_that_only_judges_differently_reuses_the_models(sweep, tmp_path):
    """Other margins and more validation starts: the five files of every candidate were trained by
    DAgger with the same settings, seed and inputs, so they are sailed again, not retrained; a
    changed DAgger setting (the iterations) retrains."""
    import shutil

    folder, summary = sweep
    copy = tmp_path / "data"
    shutil.copytree(folder, copy, ignore=shutil.ignore_patterns(".locks", "report"))
    before = {path: path.read_bytes() for path in (copy / "models" / "distill").rglob("*.json")}
    again = tiny_sweep(copy, validation_episodes=7, collision_margin=0.3, docked_margin=0.3)
    assert again.reused == 3 and again.resumed == 0
    assert {path: path.read_bytes() for path in (copy / "models" / "distill").rglob("*.json")} == before
    assert (again.front["episodes"] == 7).all() and (again.front["collision_margin"] == 0.3).all()
    assert again.front["kept_iteration"].tolist() == summary.front["kept_iteration"].tolist()
    np.testing.assert_allclose(again.front["dagger_seconds"], summary.front["dagger_seconds"])
    retrained = tiny_sweep(copy, learners=("ort",), leaf_features=(1,), iterations=0)
    assert retrained.reused == 0 and retrained.front["kept_iteration"].tolist() == [0]
