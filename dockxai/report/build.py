"""The report's sections: tables and figures of the whole study, from the stage outputs only.

`build_document(data)` reads the tables that `dockxai.layout.DataDir` names, draws the figures
into the report folder and returns the document; nothing is refitted, and a section whose inputs
are missing says which command makes them. `dockxai.stages.report` writes it as HTML and Markdown.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd

from dockxai import ACTION_COLUMNS, STATE_COLUMNS, __version__, figures
from dockxai.layout import DataDir
from dockxai.report import thesis
from dockxai.report.document import Document, Figure, Heading, Missing, Paragraph, Table


def _percent(value: float) -> str:
    return "–" if value is None or (isinstance(value, float) and np.isnan(value)) else f"{100 * value:.0f} %"


def dataset_section(document: Document, data: DataDir) -> None:
    document.add(Heading("Dataset (thesis §3.3, Table 3.3, Figure 3.3)"))
    episodes = data.episodes.read_if_present()
    if episodes is None:
        document.add(Missing("the episodes table", "dockxai collect --episodes 500"))
        return
    rows = []
    for split in ("train", "validation", "test"):
        mine = episodes[episodes["split"] == split]
        thesis_samples, thesis_fraction = thesis.DATASET_SPLIT[split]
        rows.append({"split": split, "episodes": mine["episode"].nunique(), "samples": len(mine),
                     "fraction": f"{len(mine) / len(episodes):.2%}", "thesis samples": thesis_samples,
                     "thesis fraction": f"{thesis_fraction:.2%}"})
    per_episode = episodes.groupby("episode").first()
    document.add(
        Table(pd.DataFrame(rows), "Samples per split (this run beside the thesis' 242,384 samples)"),
        Paragraph(f"{len(per_episode)} episodes, {len(episodes)} samples at 1 Hz; "
                  f"{int(per_episode['collided'].sum())} episodes ended in a collision, "
                  f"{int(per_episode['docked'].sum())} ended docked."),
        Figure(figures.start_points(episodes, data.report_figure("start_points")).name,
               "Start points of the episodes in the harbour (thesis Figure 3.3)"),
    )


def agent_section(document: Document, data: DataDir) -> None:
    document.add(Heading("The agent alone (thesis §4.1)"))
    results = data.closed_loop.read_if_present()
    if results is None:
        document.add(Missing("closed-loop results", "dockxai evaluate"))
        return
    agent = results[results["configuration"] == "agent"]
    if agent.empty:
        document.add(Missing("the agent's own closed-loop run", "dockxai evaluate --only agent"))
        return
    row = agent.iloc[0]
    document.add(Table(pd.DataFrame([{
        "episodes": int(row["episodes"]), "collisions": int(row["collisions"]),
        "collision rate [95 % CI]":
            f"{_percent(row['collision_rate'])} [{_percent(row['collision_low'])}, {_percent(row['collision_high'])}]",
        "docked": _percent(row["docked_rate"]), "mean time to dock (s)": row["mean_time_to_dock"],
        "thesis collision rate": _percent(thesis.SUMMARY["agent"]["failure"]),
    }]), "The PPO agent over the evaluation starts", digits=0))


def _closed_loop_rates(results: pd.DataFrame | None) -> dict[str, float]:
    if results is None:
        return {}
    return dict(zip(results["configuration"], results["collision_rate"]))


def lmt_section(document: Document, data: DataDir) -> None:
    document.add(Heading("Linear Model Tree (thesis §4.2, Table 4.2)"))
    metrics = data.lmt_metrics.read_if_present()
    if metrics is None:
        document.add(Missing("the LMT and its metrics", "dockxai fit-lmt"))
        return
    rates = _closed_loop_rates(data.closed_loop.read_if_present())
    test = metrics[metrics["split"] == "test"].set_index("action")
    rows = [{"action": a, "MAE": test.loc[a, "mae"], "MSE": test.loc[a, "mse"], "R2": test.loc[a, "r2"],
             "thesis R2": thesis.LMT_R2[a], "collision rate": _percent(rates.get(f"lmt:{a}", np.nan)),
             "thesis collision rate": _percent(thesis.LMT_FAILURE[a])} for a in (*ACTION_COLUMNS, "all")]
    first = metrics.iloc[0]
    document.add(
        Paragraph(f"One tree for all five actions: {int(first['n_leaves'])} leaves, depth {int(first['max_depth'])}, "
                  f"fitted in {first['fit_seconds']:.1f} s. 'all' pools the five actions (R2 variance-weighted; the "
                  "thesis' 'all' R2 is the mean of the five)."),
        Table(pd.DataFrame(rows), "LMT on the test split, and the collision rate when it replaces the action"),
    )
    if not rates:
        document.add(Missing("LMT closed-loop rates", "dockxai evaluate"))


def ort_sections(document: Document, data: DataDir) -> None:
    document.add(Heading("Optimal Regression Trees (thesis §4.3, Tables 4.4–4.8)"))
    rates = _closed_loop_rates(data.closed_loop.read_if_present())
    logs = {a: data.ort_log(a).read_if_present() for a in ACTION_COLUMNS}
    for action in ("f3", "f1", "f2", "a1", "a2"):
        log = logs[action]
        document.add(Heading(f"ORT for {action}", level=3))
        if log is None:
            document.add(Missing(f"ORTs for {action}", f"dockxai fit-ort --action {action} --max-depth 10"))
            continue
        best = log[log["chosen"]].sort_values("depth")
        rows = []
        for row in best.itertuples(index=False):
            reference = thesis.ORT_R2[action]
            rows.append({"depth": int(row.depth), "lambda": f"{row.regression_lambda:g}",
                         "MAE": row.test_mae, "MSE": row.test_mse,
                         "R2": row.test_r2, "thesis R2": reference[row.depth - 1] if row.depth <= len(reference) else np.nan,
                         "collision rate": _percent(rates.get(f"ort:{action}:{int(row.depth)}", np.nan)),
                         **({"thesis collision rate": _percent(thesis.ORT_F3_FAILURE[row.depth - 1])}
                            if action == "f3" and row.depth <= 10 else {})})
        document.add(Table(pd.DataFrame(rows),
                           f"Best ORT per depth for {action} (test split) and its closed-loop collision rate"))
    available = {a: log for a, log in logs.items() if log is not None}
    if available:
        document.add(Figure(figures.fit_time(available, data.report_figure("ort_fit_time")).name,
                            "Fit time of the ORT search against depth, summed over lambdas (thesis Figure 4.8)"))


def depth_one_tree_section(document: Document, data: DataDir) -> None:
    document.add(Heading("The depth-1 ORT for f3 (thesis Figure 4.12, Table 4.3)"))
    path = data.model("ort", "f3", 1)
    if not path.exists():
        document.add(Missing("the depth-1 ORT for f3", "dockxai fit-ort --action f3 --max-depth 10"))
        return
    from dockxai.evaluation.models import raw_tree
    from dockxai.trees.export import export_text, load_model

    model = load_model(path)
    tree = raw_tree(model)
    document.add(Figure(figures.tree_drawing(tree, list(STATE_COLUMNS), data.report_figure("ort_f3_depth1")).name,
                        "The depth-1 ORT for f3: its split and the linear model of each leaf"))
    leaves = np.flatnonzero(tree.children_left < 0)
    rows = [{"leaf": int(n), "samples": int(tree.n_node_samples[n]), "intercept": tree.intercept[n, 0],
             **{s: tree.coef[n, 0, j] for j, s in enumerate(STATE_COLUMNS)}} for n in leaves]
    document.add(Table(pd.DataFrame(rows), "Leaf coefficients of the depth-1 ORT for f3 (raw units)", digits=5),
                 Paragraph("Rules: " + " / ".join(export_text(model, feature_names=list(STATE_COLUMNS)).splitlines())))


def chosen_section(document: Document, data: DataDir) -> None:
    document.add(Heading("ORTs chosen to replace the whole agent (thesis Table 4.9)"))
    chosen = data.chosen_depths.read_if_present()
    if chosen is None or chosen.empty:
        document.add(Missing("the chosen depths", "dockxai fit-ort --action all && dockxai evaluate"))
        return
    chosen = chosen.assign(**{"collision rate": chosen["collision_rate"].map(_percent),
                              "thesis depth": chosen["action"].map(thesis.CHOSEN_DEPTHS)})
    document.add(Paragraph("Rule: per action, the depth with the lowest collision rate when it alone replaces the action; "
                           "ties go to the shallower tree."),
                 Table(chosen[["action", "depth", "collision rate", "thesis depth"]], "Chosen depth per action", digits=0))


def summary_section(document: Document, data: DataDir) -> None:
    document.add(Heading("Summary (thesis Table 4.10)"))
    offline, results = data.offline.read_if_present(), data.closed_loop.read_if_present()
    if offline is None or results is None:
        document.add(Missing("offline and closed-loop results", "dockxai evaluate"))
        return
    rates = _closed_loop_rates(results)
    pooled = offline[offline["action"] == "all"].set_index("model")
    rows = [{"controller": "PPO agent", "MAE": np.nan, "MSE": np.nan, "R2": np.nan,
             "collision rate": _percent(rates.get("agent", np.nan)),
             "thesis": f"collisions {_percent(thesis.SUMMARY['agent']['failure'])}"}]
    controllers = (("lmt", "LMT (all actions)", "lmt", "lmt:all"), ("ort-five", "five ORTs", "five ORTs", "ort:all:chosen"))
    for model, name, key, config in controllers:
        if model in pooled.index:
            reference = thesis.SUMMARY[key]
            rows.append({"controller": name, "MAE": pooled.loc[model, "mae"], "MSE": pooled.loc[model, "mse"],
                         "R2": pooled.loc[model, "r2"], "collision rate": _percent(rates.get(config, np.nan)),
                         "thesis": f"MAE {reference['mae']}, MSE {reference['mse']}, R2 {reference['r2']}, "
                                   f"collisions {_percent(reference['failure'])}"})
    document.add(Table(pd.DataFrame(rows), "Pooled test metrics over the five actions and collision rates"))
    nnrt = results[results["configuration"].str.startswith("nnrt:")]
    if len(nnrt):
        document.add(Table(nnrt[["configuration", "collisions", "collision_rate", "docked_rate"]],
                           "NNRTs replacing their action in closed loop", digits=2))


def nnrt_section(document: Document, data: DataDir) -> None:
    document.add(Heading("Near-optimal Nonlinear Regression Trees (thesis §4.4, Figure 4.22)"))
    found = False
    for action in ACTION_COLUMNS:
        metrics = data.nnrt_metrics(action).read_if_present()
        if metrics is None:
            continue
        found = True
        best = metrics[metrics["chosen"]].sort_values("depth")
        table = best[["depth", "regression_lambda", "test_mae", "test_mse", "test_r2", "fit_seconds"]].assign(
            regression_lambda=best["regression_lambda"].map("{:g}".format))
        caption = f"Best NNRT per depth for {action} (test split)"
        if action == "f3":
            caption += f"; the thesis' best: R2 {thesis.NNRT_F3['r2']}, MAE {thesis.NNRT_F3['mae']}"
        document.add(Table(table, caption))
        loss = data.nnrt_loss(action).read_if_present()
        if loss is not None and len(loss):
            document.add(Figure(figures.loss_curves(loss, best, data.report_figure(f"nnrt_{action}_loss")).name,
                                f"Training and validation loss of the chosen NNRTs for {action} (thesis Figure 4.22)"))
    if not found:
        document.add(Missing("NNRTs", "dockxai fit-nnrt --action all --max-depth 4"))


def scenario_sections(document: Document, data: DataDir) -> None:
    document.add(Heading("Scenarios from the thesis' Table 4.1 pose (Figures 4.1–4.21)"))
    traces = data.scenarios.read_if_present()
    if traces is None:
        document.add(Missing("scenario traces", "dockxai evaluate"))
        return
    for name, trace in traces.groupby("configuration", sort=False):
        slug = name.replace(":", "_")
        outcome = ("collided" if trace["collided"].iloc[0]
                   else "docked" if trace["docked"].iloc[0] else "neither docked nor collided")
        document.add(Heading(f"{name}: {outcome} after {int(trace['t'].iloc[-1])} s", level=3))
        document.add(Figure(figures.scenario_trajectory(trace, name, data.report_figure(f"scenario_{slug}_trajectory")).name,
                            f"Trajectory ({name})"))
        document.add(Figure(figures.scenario_actions(trace, name, data.report_figure(f"scenario_{slug}_actions")).name,
                            f"Actions of the controller beside the agent's ({name})"))
        document.add(Figure(figures.scenario_states(trace, name, data.report_figure(f"scenario_{slug}_states")).name,
                            f"States ({name})"))
        importance = figures.scenario_importance(trace, name, data.report_figure(f"scenario_{slug}_importance"))
        if importance is not None:
            document.add(Figure(importance.name,
                                f"Feature importance of each tree-driven action (eq. 2.29; gaps: constant leaf) ({name})"))


def provenance_section(document: Document, data: DataDir) -> None:
    document.add(Heading("How this was made"))
    rows = []
    tables = [data.episodes, data.lmt_metrics, *[data.ort_log(a) for a in ACTION_COLUMNS],
              *[data.nnrt_metrics(a) for a in ACTION_COLUMNS], data.closed_loop]
    for table in tables:
        if not table.exists():
            continue
        record = table.provenance()
        parameters = json.dumps(record.get("parameters", {}), sort_keys=True, default=str)
        rows.append({"file": table.path.relative_to(data.root).as_posix(), "stage": record.get("stage"),
                     "seed": record.get("seed"),
                     "dockxai": record.get("dockxai_version"), "created": record.get("created"),
                     "parameters": parameters if len(parameters) < 160 else parameters[:157] + "..."})
    if rows:
        document.add(Table(pd.DataFrame(rows), "Provenance recorded in each stage's file"))
    document.add(Paragraph(f"Report written by dockxai {__version__} from the files above; no fit was rerun."))


def build_document(data: DataDir) -> Document:
    """The whole report, its figures drawn into `data.report_dir` (which must exist)."""
    document = Document("dockxai: explaining a docking agent with regression trees")
    document.add(Paragraph("Each table stands beside the thesis' values (J. Løver, NTNU 2021) where it has them; "
                           "those come from its own agent and data, so they are a reference, not a target."))
    dataset_section(document, data)
    agent_section(document, data)
    lmt_section(document, data)
    ort_sections(document, data)
    depth_one_tree_section(document, data)
    chosen_section(document, data)
    summary_section(document, data)
    nnrt_section(document, data)
    scenario_sections(document, data)
    provenance_section(document, data)
    return document
