"""`dockxai dagger`: the files and their schemas, the model kinds everywhere a model is used,
same seed same files, resuming an interrupted run, bad options; `collect --until-docked` and
plain imitation on it (`fit-ort --episodes-table until-docked`)."""

from __future__ import annotations

import json
import shutil
from dataclasses import fields

import numpy as np
import pandas as pd
import pytest

from dockxai import ACTION_COLUMNS, STATE_COLUMNS
from dockxai.catalogue import MODEL_KINDS
from dockxai.errors import DockxaiError
from dockxai.evaluation.models import ModelLibrary
from dockxai.layout import DataDir
from dockxai.stages import collect, dagger, fit_ort
from dockxai.storage import file_hash, read_provenance
from dockxai.tables import TABLES
from tests.synthetic_episodes import episodes_table, write_episodes

DEPTH = 2
TINY = dict(depth=DEPTH, iterations=2, episodes=3, seconds=40, validation_seconds=60, validation_episodes=4, jobs=1,
            weighting="none")


def tiny_run(data_dir, **options):
    if not DataDir(data_dir).episodes.exists():  # rewritten, it would be a new input (its provenance's time)
        write_episodes(data_dir, episodes_table(rows_per_episode=120))
    return dagger.run(dagger.Config(**{**TINY, **options}), DataDir(data_dir), quiet=True)


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("dagger")
    return folder, tiny_run(folder)


def model_documents(data_dir, kind="dagger-ort", depth=DEPTH):
    """The model files of every action, their provenance's creation time dropped."""
    documents = {}
    for action in ACTION_COLUMNS:
        document = json.loads(DataDir(data_dir).model(kind, action, depth).read_text())
        document["provenance"].pop("created")
        documents[action] = document
    return documents


def test_the_stage_writes_the_trees_the_iteration_table_and_the_aggregate(first_run):
    folder, summary = first_run
    data = DataDir(folder)
    table = data.dagger_metrics("ort", DEPTH).read()  # checks every column and its kind
    assert list(table.columns) == list(TABLES["dagger_metrics"].schema)
    assert table["iteration"].tolist() == [0, 1, 2] and table["kept"].sum() == 1
    assert table.loc[table["kept"], "iteration"].item() == summary.kept
    np.testing.assert_allclose(table["expert_probability"], [0.0, 0.5, 0.25])
    assert (table["episodes"] == 4).all() and table["new_episodes"].tolist() == [0, 3, 3]
    assert np.isnan(table.loc[0, "rollout_seconds"]) and (table.loc[1:, "rollout_seconds"] > 0).all()
    assert ((table["collision_low"] <= table["collision_rate"]) & (table["collision_rate"] <= table["collision_high"])).all()
    assert (table[[f"n_leaves_{a}" for a in ACTION_COLUMNS]] <= 2**DEPTH).all().all()

    aggregate = data.dagger_episodes("ort", DEPTH).read()
    assert list(aggregate.columns) == list(TABLES["dagger_episodes"].schema)
    assert set(aggregate["source"]) == {"agent", "iteration 1", "iteration 2"}
    initial = data.episodes.read()
    agent_rows = aggregate[aggregate["source"] == "agent"]
    pd.testing.assert_frame_equal(agent_rows[list(initial.columns)].reset_index(drop=True), initial)
    new = aggregate[aggregate["source"] != "agent"]
    assert set(new["split"]) <= {"train", "validation"} and new.groupby("episode")["split"].nunique().max() == 1
    assert table["rows"].tolist()[-1] == len(aggregate) and aggregate["raw_weight"].isna().all()

    record = read_provenance(data.dagger_metrics("ort", DEPTH).path)
    assert record["stage"] == "dagger" and record["seed"] == 0
    assert record["parameters"]["fit"]["min_samples_leaf"] == fit_ort.Config.min_samples_leaf
    assert record["parameters"]["fit"]["max_bins"] == fit_ort.Config.max_bins
    assert record["parameters"]["kept_iteration"] == summary.kept
    assert record["inputs"]["episodes.parquet"] == file_hash(data.episodes.path)
    assert set(record["agent_validation"]) >= {"collision_rate", "docked_rate"}
    assert not data.dagger_checkpoint("ort", DEPTH).exists()  # removed once the run ended
    assert any("kept iteration" in line for line in summary.output() if isinstance(line, str))


def test_the_dagger_trees_load_as_a_model_kind_and_drive_every_action(first_run, run_cli):
    from dockxai.evaluation.models import ModelLibrary

    folder, _ = first_run
    data = DataDir(folder)
    library = ModelLibrary(data)
    assert [r.label for r in library.refs if r.kind == "dagger-ort"] == [f"dagger-ort:{a}:{DEPTH}" for a in ACTION_COLUMNS]
    configuration = library.controller(f"all=dagger-ort:{DEPTH}")
    assert configuration.replaced == "all"
    states = data.episodes.read()[list(STATE_COLUMNS)].to_numpy()[:50]
    model = configuration.models["f3"]
    expected = model.estimator.predict(pd.DataFrame(states, columns=list(STATE_COLUMNS)))
    np.testing.assert_allclose(model.predict(states), np.clip(expected, -1, 1))
    code, out, err = run_cli("--quiet", "--data-dir", str(folder), "simulate", "--episodes", "2", "--seconds", "20",
                             "--replace", f"all=dagger-ort:{DEPTH}")
    assert code == 0, err
    code, _, err = run_cli("--data-dir", str(folder), "simulate", "--replace", "all=dagger-ort:best")
    assert code != 0 and "give the depth" in err and len(err.strip().splitlines()) == 1


def test_same_seed_same_files_and_an_interrupted_run_resumes(first_run, tmp_path, monkeypatch):
    folder, summary = first_run
    save = dagger._Checkpoint.save

    def save_then_stop(self, state):
        save(self, state)
        if state.iteration == 1:
            raise KeyboardInterrupt

    monkeypatch.setattr(dagger._Checkpoint, "save", save_then_stop)
    data = DataDir(tmp_path)
    shutil.copyfile(DataDir(folder).episodes.path, data.episodes.path)  # the same input, byte for byte
    with pytest.raises(KeyboardInterrupt):
        tiny_run(tmp_path)
    assert not data.dagger_metrics("ort", DEPTH).exists() and not data.model("dagger-ort", "f1", DEPTH).exists()
    assert (data.dagger_checkpoint("ort", DEPTH) / "iteration_1" / "record.json").exists()

    monkeypatch.setattr(dagger._Checkpoint, "save", save)
    resumed = tiny_run(tmp_path)
    assert resumed.resumed_after == 1
    assert model_documents(tmp_path) == model_documents(folder)
    timing = [c for c in summary.table.columns if c.endswith("_seconds")]
    pd.testing.assert_frame_equal(resumed.table.drop(columns=timing), summary.table.drop(columns=timing))
    pd.testing.assert_frame_equal(data.dagger_episodes("ort", DEPTH).read(),
                                  DataDir(folder).dagger_episodes("ort", DEPTH).read())


def test_lmt_trees_of_the_given_depth_one_per_action(tmp_path):
    summary = tiny_run(tmp_path, model="lmt", iterations=1, weighting="proximity")
    data = DataDir(tmp_path)
    from dockxai.evaluation.models import ModelLibrary

    library = ModelLibrary(data)
    for action in ACTION_COLUMNS:
        model = library.get("dagger-lmt", action, DEPTH).estimator
        assert model.tree_.max_depth <= DEPTH and model.tree_.n_leaves <= 2**DEPTH
    aggregate = data.dagger_episodes("lmt", DEPTH).read()
    assert (aggregate["raw_weight"] > 0).all()  # proximity of every state
    np.testing.assert_allclose(aggregate["raw_weight"], np.exp(-np.maximum(aggregate["d_obs"], 0) / 20.0))
    assert summary.table["iteration"].tolist() == [0, 1]


@pytest.mark.parametrize("arguments, message", [
    (("--model", "xgb"), "unknown --model 'xgb'"),
    (("--depth", "0"), "--depth must be between 1 and"),
    (("--beta", "1.5"), "--beta must be between 0 and 1"),
    (("--beta", "-0.1"), "--beta must be between 0 and 1"),
    (("--weighting", "heavy"), "unknown --weighting 'heavy'"),
    (("--adversarial", "1.2"), "--adversarial must be a share between 0 and 1"),
    (("--max-rows", "-5"), "--max-rows must be at least 0"),
    ((), "episodes.parquet: file not found; run `dockxai collect` first"),
])
def test_bad_options_give_one_line_and_a_non_zero_exit(run_cli, tmp_path, arguments, message):
    code, out, err = run_cli("--data-dir", str(tmp_path / "empty"), "dagger", *arguments)
    assert code != 0
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "empty" / "metrics").exists()


def test_a_dataset_without_test_episodes_is_one_line(run_cli, tmp_path):
    write_episodes(tmp_path, episodes_table(splits=("train",) * 4 + ("validation",)))
    code, _, err = run_cli("--data-dir", str(tmp_path), "dagger")
    assert code != 0 and "no 'test' rows" in err and len(err.strip().splitlines()) == 1


def test_the_stage_defaults_are_the_librarys():
    from dockxai.distillation import DaggerConfig

    for name in ("iterations", "episodes", "beta"):
        assert getattr(dagger.Config, name) == getattr(DaggerConfig, name), name
    # The docking stage weights by criticality; the library's default stays plain DAgger.
    assert dagger.Config.weighting == "criticality" and DaggerConfig.weighting == "none"
    assert dagger.Config.seconds == collect.Config.seconds  # new episodes as long as collect's
    assert dagger.Config().dagger_config().judged_seconds == dagger.Config.validation_seconds == 1000
    assert dagger.Config.regression_lambda in fit_ort.Config.lambdas
    assert {f.name for f in fields(dagger.Config)} >= {"model", "depth", "validation_episodes", "jobs"}
    assert dagger.Config(model="lmt", depth=3).fit_settings()["max_leaves"] == 8
    assert set(dagger.MODELS) == {"ort", "lmt", "sr"} and {"dagger-ort", "dagger-lmt", "dagger-sr"} <= set(MODEL_KINDS)


def test_leaf_features_reach_both_tree_families_and_unlimited_runs_record_what_they_did():
    for model in ("ort", "lmt"):
        assert "max_leaf_features" not in dagger.Config(model=model).fit_settings()
        limited = dagger.Config(model=model, leaf_features=3)
        assert limited.fit_settings()["max_leaf_features"] == 3
        assert dagger._learner(limited).make("f3").max_leaf_features == 3
    with pytest.raises(DockxaiError, match="--leaf-features must be between 0 and 9"):
        dagger.Config(leaf_features=-1)


# ---------------------------------------------------------------------------------------------
# The until-docked arm


def test_collect_until_docked_ends_each_episode_at_the_docking_second(tmp_path):
    """The rows of an episode that docks stop at the second the criterion first holds; the
    rollout of the same starts by the same agent docks there and stays (its time_to_dock)."""
    from dockxai.agent.policy import load_policy, use_one_thread
    from dockxai.dataset import assign_splits
    from dockxai.simulation.phases import start_region
    from dockxai.simulation.rollout import rollout

    config = collect.Config(episodes=6, seconds=400, until_docked=True, seed=3)
    summary = collect.run(config, DataDir(tmp_path), quiet=True)
    assert summary.path == DataDir(tmp_path).episodes_until_docked.path and not DataDir(tmp_path).episodes.exists()
    frame = DataDir(tmp_path).episodes_until_docked.read()
    assert list(frame.columns) == list(TABLES["episodes_until_docked"].schema)
    assert read_provenance(summary.path)["parameters"]["until_docked"] is True

    use_one_thread()
    rng = np.random.default_rng(3)
    eta, nu, target = start_region("LP4").sample(rng, 6)
    splits = assign_splits(6, config.split, rng)
    result = rollout(load_policy().policy.act, eta, nu, target, 400)
    lengths = frame.groupby("episode")["t"].agg(["count", "max"])
    outcome = frame.groupby("episode")[["docked", "collided", "split"]].first()
    assert outcome["split"].tolist() == list(splits)
    assert lengths["count"].tolist() == (lengths["max"] + 1).tolist()
    assert result.docked.sum() >= 3  # the shipped agent docks from most starts within 400 s
    for episode in range(6):
        if result.docked[episode]:
            assert outcome.loc[episode, "docked"] and not outcome.loc[episode, "collided"]
            assert lengths.loc[episode, "count"] == result.time_to_dock[episode]
        elif not outcome.loc[episode, "docked"]:  # never docked: every second it acted in
            assert lengths.loc[episode, "count"] == result.alive[:400, episode].sum()


def test_plain_imitation_on_the_until_docked_table_is_its_own_model_kind(tmp_path, run_cli):
    from dockxai.storage import provenance

    data = DataDir(tmp_path)
    data.episodes_until_docked.write(episodes_table(rows_per_episode=100), provenance("collect", seed=0))
    code, out, err = run_cli("--quiet", "--data-dir", str(tmp_path), "fit-ort", "--action", "f3", "--max-depth", "2",
                             "--lambdas", "1e-4", "--restarts", "1", "--jobs", "1", "--episodes-table", "until-docked")
    assert code == 0, err
    assert "ORT-UNTILDOCKED f3" in out
    assert not data.ort_log("f3").exists() and not data.model("ort", "f3", 1).exists()
    log = data.model_log("ort-untildocked", "f3").read()
    assert log["depth"].tolist() == [1, 2] and log["chosen"].all()
    record = read_provenance(data.model_log("ort-untildocked", "f3").path)
    assert record["inputs"] == {"episodes_until_docked.parquet": file_hash(data.episodes_until_docked.path)}
    assert [r.label for r in data.find_models()] == ["ort-untildocked:f3:1", "ort-untildocked:f3:2"]
    assert ModelLibrary(data).best_number("ort-untildocked", "f3") in (1, 2)
    code, _, err = run_cli("--data-dir", str(tmp_path), "fit-ort", "--episodes-table", "docked")
    assert code != 0 and "unknown --episodes-table 'docked'" in err


def test_an_adversarial_run_is_its_own_model_kind_and_records_its_searches(tmp_path, run_cli):
    summary = tiny_run(tmp_path, adversarial=0.5, adversarial_budget=8, iterations=1)
    data = DataDir(tmp_path)
    table = data.dagger_metrics("adv-ort", DEPTH).read()
    assert table.loc[table["iteration"] == 1, "adversarial_rollouts"].item() == 8
    assert table.loc[table["iteration"] == 0, ["adversarial_rollouts", "adversarial_failures"]].to_numpy().sum() == 0
    assert summary.config.kind == "dagger-adv-ort" and not data.dagger_metrics("ort", DEPTH).exists()
    aggregate = data.dagger_episodes("adv-ort", DEPTH).read()
    assert aggregate.loc[aggregate["source"] == "iteration 1", "episode"].nunique() == TINY["episodes"]
    drawn = round(0.5 * TINY["episodes"])  # near failures, of iteration 1's episodes
    assert aggregate.loc[aggregate["failure_start"], "episode"].nunique() == drawn
    assert (table["failure_episodes"] == 2 * drawn).all()  # those, and as many from a search of the last trees
    assert table["kept"].sum() == 1
    assert f"near failures: collided / docked of {2 * drawn}" in " ".join(summary.output()[0].columns)
    provenance = json.loads(data.model("dagger-adv-ort", "f3", DEPTH).read_text())["provenance"]
    assert provenance["parameters"]["adversarial"] == 0.5
    code, out, err = run_cli("--data-dir", str(tmp_path), "simulate", "--episodes", "2", "--seconds", "30",
                             "--replace", f"all=dagger-adv-ort:{DEPTH}")
    assert code == 0, err
