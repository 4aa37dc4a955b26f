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


def _missing(value) -> bool:
    return value is None or (isinstance(value, float) and np.isnan(value))


def _rate(row, what: str) -> str:
    """'1.9 % [1.2, 2.9]': a closed-loop rate (`collision` or `docked`) with its 95 % Wilson interval."""
    if row is None:
        return "–"
    value, low, high = row[f"{what}_rate"], row[f"{what}_low"], row[f"{what}_high"]
    return "–" if _missing(value) else f"{100 * value:.1f} % [{100 * low:.1f}, {100 * high:.1f}]"


def _difference(row, what: str) -> str:
    """'+0.4 pp [-0.3, +1.1]': a rate minus the agent's on the same starts, with the paired 95 % interval."""
    if row is None or _missing(row[f"{what}_diff"]):
        return "–"
    return f"{100 * row[f'{what}_diff']:+.1f} pp [{100 * row[f'{what}_diff_low']:+.1f}, {100 * row[f'{what}_diff_high']:+.1f}]"


def _closed_loop(data: DataDir) -> dict[str, pd.Series]:
    """Closed-loop rows by configuration name (empty when evaluate has not run)."""
    results = data.closed_loop.read_if_present()
    return {} if results is None else {row["configuration"]: row for _, row in results.iterrows()}


def _closed_loop_columns(row) -> dict[str, str]:
    """The closed-loop cells every table shows for a configuration."""
    return {"collisions [95 % CI]": _rate(row, "collision"), "docked [95 % CI]": _rate(row, "docked"),
            "collisions - agent [paired 95 % CI]": _difference(row, "collision"),
            "docked - agent [paired 95 % CI]": _difference(row, "docked"),
            "as safe as the agent": "–" if row is None else ("yes" if row["passes"] else "no")}


CLOSED_LOOP_NOTE = ("Closed-loop rates are over the evaluation starts, the same for every configuration; "
                    "each difference to the agent is paired on those starts (Newcombe's interval). "
                    "'As safe as the agent': the upper bound of the collision difference is at most the "
                    "collision margin and the lower bound of the docked difference at least minus the docked "
                    "margin (`dockxai evaluate --help`).")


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
    rows = _closed_loop(data)
    if not rows:
        document.add(Missing("closed-loop results", "dockxai evaluate"))
        return
    row = rows.get("agent")
    if row is None:
        document.add(Missing("the agent's own closed-loop run", "dockxai evaluate --only agent"))
        return
    document.add(Table(pd.DataFrame([{
        "episodes": int(row["episodes"]), "collisions": int(row["collisions"]),
        "collision rate [95 % CI]": _rate(row, "collision"), "docked [95 % CI]": _rate(row, "docked"),
        "mean time to dock (s)": row["mean_time_to_dock"], "median time to dock (s)": row["median_time_to_dock"],
        "thesis collision rate": _percent(thesis.SUMMARY["agent"]["failure"]),
    }]), "The PPO agent over the evaluation starts (thesis: 100 episodes)", digits=0))


def lmt_section(document: Document, data: DataDir) -> None:
    document.add(Heading("Linear Model Tree (thesis §4.2, Table 4.2)"))
    metrics = data.lmt_metrics.read_if_present()
    if metrics is None:
        document.add(Missing("the LMT and its metrics", "dockxai fit-lmt"))
        return
    closed = _closed_loop(data)
    test = metrics[metrics["split"] == "test"].set_index("action")
    rows = [{"action": a, "MAE": test.loc[a, "mae"], "MSE": test.loc[a, "mse"], "R2": test.loc[a, "r2"],
             "thesis R2": thesis.LMT_R2[a], **_closed_loop_columns(closed.get(f"lmt:{a}")),
             "thesis collisions": _percent(thesis.LMT_FAILURE[a])} for a in (*ACTION_COLUMNS, "all")]
    first = metrics.iloc[0]
    document.add(
        Paragraph(f"One tree for all five actions: {int(first['n_leaves'])} leaves, depth {int(first['max_depth'])}, "
                  f"fitted in {first['fit_seconds']:.1f} s. 'all' pools the five actions (R2 variance-weighted; the "
                  "thesis' 'all' R2 is the mean of the five) and replaces all five in closed loop."),
        Table(pd.DataFrame(rows), "LMT on the test split, and in closed loop when it replaces the action"),
    )
    if not closed:
        document.add(Missing("LMT closed-loop rates", "dockxai evaluate"))


def ort_sections(document: Document, data: DataDir) -> None:
    document.add(Heading("Optimal Regression Trees (thesis §4.3, Tables 4.4–4.8)"))
    closed = _closed_loop(data)
    if closed:
        document.add(Paragraph(CLOSED_LOOP_NOTE))
    logs = {a: data.ort_log(a).read_if_present() for a in ACTION_COLUMNS}
    for action in ("f3", "f1", "f2", "a1", "a2"):
        log = logs[action]
        document.add(Heading(f"ORT for {action}", level=3))
        if log is None:
            document.add(Missing(f"ORTs for {action}", f"dockxai fit-ort --action {action} --max-depth 10"))
            continue
        best = log[log["chosen"]].sort_values("depth")
        rows = []
        reference = thesis.ORT_R2[action]
        for row in best.itertuples(index=False):
            depth = int(row.depth)
            rows.append({"depth": depth, "lambda": f"{row.regression_lambda:g}", "leaves": int(row.n_leaves),
                         "MAE": row.test_mae, "MSE": row.test_mse, "R2": row.test_r2,
                         "thesis R2": reference[depth - 1] if depth <= len(reference) else np.nan,
                         **_closed_loop_columns(closed.get(f"ort:{action}:{depth}")),
                         **({"thesis collisions": _percent(thesis.ORT_F3_FAILURE[depth - 1])}
                            if action == "f3" and depth <= 10 else {})})
        document.add(Table(pd.DataFrame(rows),
                           f"Best ORT per depth for {action}: test split, and in closed loop replacing {action}"))
        curves = figures.depth_curves(best, closed, action, reference,
                                      thesis.ORT_F3_FAILURE if action == "f3" else None,
                                      data.report_figure(f"ort_{action}_depth"))
        document.add(Figure(curves.name, f"ORT for {action}: test R2 and closed-loop collision rate (95 % band) "
                                         "against depth, beside the thesis"))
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

    try:
        model = load_model(path)
    except ValueError as error:
        from dockxai.errors import DockxaiError

        raise DockxaiError(f"{error}; refit it with `dockxai fit-ort --action f3`") from None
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
    episodes = int(chosen["validation_episodes"].iloc[0])
    passed = bool(chosen["joint_passed"].iloc[0])
    table = pd.DataFrame({
        "action": chosen["action"], "single-action choice": chosen["single_depth"],
        "its collisions alone": chosen["single_collision_rate"].map(lambda v: f"{100 * v:.1f} %"),
        "its docked alone": chosen["single_docked_rate"].map(lambda v: f"{100 * v:.1f} %"),
        "joint choice": chosen["depth"], "thesis depth": chosen["action"].map(thesis.CHOSEN_DEPTHS)})
    document.add(
        Paragraph(f"The depths are chosen on {episodes} validation starts, apart from the evaluation starts on which "
                  "every rate of this report is measured. Per action, the start is the shallowest depth whose single "
                  "replacement passes the paired test against the agent; then, while the five together fail, every "
                  "move of one action to another fitted depth is sailed and the best (fewest collisions, then most "
                  "docked, then shallowest) is taken if it improves. The thesis picked each action's depth alone "
                  "(the lowest single-action collision rate) and then ran the five together."),
        Table(table, f"Chosen depth per action (the joint set {'passed' if passed else 'did not pass'} the paired test "
                     "on the validation starts)", digits=0))
    search = data.depth_search.read_if_present()
    if search is not None and len(search):
        steps = search[(search["round"] == 0) | search["accepted"]]
        shown = pd.DataFrame({
            "round": steps["round"], "move": [("start" if r == 0 else f"{a} to depth {d}")
                                              for r, a, d in zip(steps["round"], steps["action"], steps["depth"])],
            "depths f1 f2 f3 a1 a2": [" ".join(str(int(row[f"depth_{a}"])) for a in ACTION_COLUMNS)
                                       for _, row in steps.iterrows()],
            "collisions": steps["collisions"], "docked": steps["dockings"],
            "collisions - agent": [_difference(row, "collision") for _, row in steps.iterrows()],
            "docked - agent": [_difference(row, "docked") for _, row in steps.iterrows()],
            "passes": steps["passes"].map({True: "yes", False: "no"})})
        document.add(Table(shown, f"Steps of the joint search ({len(search)} sets sailed on the validation starts; "
                                  "the accepted ones shown)", digits=0))


def summary_section(document: Document, data: DataDir) -> None:
    document.add(Heading("Summary (thesis Table 4.10)"))
    offline, closed = data.offline.read_if_present(), _closed_loop(data)
    if offline is None or not closed:
        document.add(Missing("offline and closed-loop results", "dockxai evaluate"))
        return
    pooled = offline[offline["action"] == "all"].set_index("model")
    rows = [{"controller": "PPO agent", "MAE": np.nan, "MSE": np.nan, "R2": np.nan, **_closed_loop_columns(closed.get("agent")),
             "thesis": f"collisions {_percent(thesis.SUMMARY['agent']['failure'])}"}]
    controllers = [("lmt", "LMT (all actions)", "lmt", "lmt:all"),
                   ("ort-five", "five ORTs, jointly chosen depths", "five ORTs", "ort:all:chosen")]
    for model, name, key, configuration in controllers:
        if model in pooled.index or configuration in closed:
            reference = thesis.SUMMARY[key]
            metrics = pooled.loc[model] if model in pooled.index else None
            rows.append({"controller": name, "MAE": np.nan if metrics is None else metrics["mae"],
                         "MSE": np.nan if metrics is None else metrics["mse"],
                         "R2": np.nan if metrics is None else metrics["r2"],
                         **_closed_loop_columns(closed.get(configuration)),
                         "thesis": f"MAE {reference['mae']}, MSE {reference['mse']}, R2 {reference['r2']}, "
                                   f"collisions {_percent(reference['failure'])}"})
    uniform = sorted((n for n in closed if n.startswith("ort:all:") and n.split(":")[2].isdigit()),
                     key=lambda n: int(n.split(":")[2]))
    for name in uniform:
        rows.append({"controller": f"five ORTs of depth {name.split(':')[2]}", "MAE": np.nan, "MSE": np.nan,
                     "R2": np.nan, **_closed_loop_columns(closed[name]), "thesis": ""})
    document.add(Paragraph(CLOSED_LOOP_NOTE),
                 Table(pd.DataFrame(rows), "Pooled test metrics over the five actions and closed-loop rates"))
    nnrt = [name for name in closed if name.startswith("nnrt:")]
    if nnrt:
        document.add(Table(pd.DataFrame([{"configuration": n, **_closed_loop_columns(closed[n])} for n in nnrt]),
                           "NNRTs replacing their action in closed loop"))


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
