"""The report's section on `dockxai distill`: the size-safety front and the chosen controller whole.

Shown only when `distill/front.parquet` exists (the sweep is not part of every study): the front as
a table and a figure (size on a log axis against the paired collision difference with its
interval; the agent at its size and difference 0, the plain-imitation and DAgger trees that
`evaluate` sailed, `ort:all:<d>` and `dagger-ort:all:<d>`, on its own evaluation starts, and the
thesis' LMT and five ORTs against the thesis' agent, `dockxai.report.thesis.front_points`), the
confirmation of the chosen candidate, and the chosen controller printed as `dockxai export ...
--format text` prints it (`dockxai.codegen.to_text`).
"""

from __future__ import annotations

import pandas as pd

from dockxai.catalogue import ALL, model_names
from dockxai.errors import DockxaiError
from dockxai.layout import DataDir
from dockxai.report.document import Code, Document, Figure, Heading, Paragraph, Table

HEADING = "The smallest controller as safe as the agent (dockxai distill)"


def _rate(rate: float, low: float, high: float) -> str:
    return f"{100 * rate:.1f} % [{100 * low:.1f}, {100 * high:.1f}]"


def _difference(value: float, low: float, high: float) -> str:
    return f"{100 * value:+.2f} pp [{100 * low:+.2f}, {100 * high:+.2f}]"


def _settings(row) -> str:
    if row["learner"] == "sr":
        return f"formulas of length {row['length']}"
    k = row["leaf_features"]
    states = "all states" if k == 9 else f"{k} state" if k == 1 else f"{k} states"
    return f"{row['learner'].upper()} depth {row['depth']}, {states} per leaf"


def front_frame(front: pd.DataFrame) -> pd.DataFrame:
    """The front as the report's table shows it (its cells are what the tests compare with the parquet)."""
    return pd.DataFrame({
        "controller": front["controller"], "candidate": [_settings(row) for _, row in front.iterrows()],
        "size": front["size"].astype(int),
        "collisions [95 % CI]": [_rate(r.collision_rate, r.collision_low, r.collision_high) for r in front.itertuples()],
        "docked [95 % CI]": [_rate(r.docked_rate, r.docked_low, r.docked_high) for r in front.itertuples()],
        "collisions - agent [paired 95 % CI]": [_difference(r.collision_diff, r.collision_diff_low, r.collision_diff_high)
                                                for r in front.itertuples()],
        "docked - agent [paired 95 % CI]": [_difference(r.docked_diff, r.docked_diff_low, r.docked_diff_high)
                                            for r in front.itertuples()],
        "as safe as the agent": front["passes"].map({True: "yes", False: "no"}),
        "chosen": front["chosen"].map({True: "chosen", False: ""}),
        "on the front": front["on_front"].map({True: "yes", False: ""}),
    })


def reference_points(data: DataDir, kinds: tuple[str, ...]) -> list[dict]:
    """`<kind>:all:<d>` of evaluate's closed loop (plain imitation `ort`, DAgger `dagger-ort`...): name, size (its
    model files) and paired collision difference with its interval."""
    from dockxai.evaluation.models import ModelLibrary
    from dockxai.evaluation.size import configuration_size

    closed = data.closed_loop.read_if_present()
    if closed is None:
        return []
    library = ModelLibrary(data)
    points = []
    for name in model_names(closed["configuration"], kinds=kinds, action=ALL):
        if name.depth is None:
            continue
        row = closed[closed["configuration"] == str(name)].iloc[0]
        try:
            size = configuration_size(library.controller(str(name)))
        except DockxaiError:  # its files were refitted away since evaluate ran
            continue
        points.append({"name": str(name), "size": int(size), "diff": row["collision_diff"],
                       "low": row["collision_diff_low"], "high": row["collision_diff_high"]})
    return points


def distill_section(document: Document, data: DataDir) -> None:
    """The front, its figure, the confirmation and the chosen controller whole; nothing without the front."""
    from dockxai.report import figures, thesis

    table = data.table("distill_front")
    if not table.exists():
        return
    front, record = table.read(), table.provenance()
    parameters = record.get("parameters", {})
    agent_size = record.get("agent_size")
    document.add(Heading(HEADING))
    margins = (f"+{100 * front['collision_margin'].iloc[0]:g} pp / -{100 * front['docked_margin'].iloc[0]:g} pp"
               if len(front) else "–")
    agent_numbers = "?" if agent_size is None else f"{agent_size:,}"
    document.add(Paragraph(
        f"{len(front)} candidates, each trained by DAgger (iterations after plain imitation: "
        f"{parameters.get('iterations', '?')}) and sailed on {parameters.get('validation_episodes', '?')} validation "
        "starts of their own, paired with the agent. Size counts the numbers a reader holds: 2 per split, per leaf "
        f"its intercept and nonzero coefficients, a formula's nodes (the agent: {agent_numbers} weights and "
        "normalisation numbers). A candidate is as safe as the agent when the upper 95 % bound of its collision "
        "difference is at most the collision margin and the lower bound of its docked difference at least minus the "
        f"docked margin ({margins}); the chosen one is the smallest that is."))
    document.add(Table(front_frame(front), "The size-safety front (distill/front.parquet)", digits=0))
    references = {"plain imitation (ort:all:d)": reference_points(data, ("ort",)),
                  "DAgger, all states per leaf (dagger-ort:all:d)": reference_points(data, ("dagger-ort",)),
                  "the thesis against its agent (unpaired, 100 episodes each)": thesis.front_points()}
    path = figures.size_front(front, agent_size, references, data.report_figure("distill_front"))
    document.add(Figure(path.name, "Size (log axis) against the paired collision difference to the agent, with its 95 % "
                                   "interval; the candidates on the validation starts, plain imitation (ort:all:d) and "
                                   "the DAgger trees of `dockxai dagger` (dagger-ort:all:d) on evaluate's starts; the "
                                   "thesis' LMT and five ORTs (Table 4.10; the ORTs' size is the bound of full trees of "
                                   "the Table 4.9 depths) against the thesis' agent, unpaired"))
    confirmation = data.table("distill_confirmation").read_if_present()
    chosen = front[front["chosen"]]
    if chosen.empty:
        document.add(Paragraph("No candidate passes on the validation starts: nothing was chosen or confirmed."))
        return
    if confirmation is not None and len(confirmation):
        row = confirmation.iloc[0]
        document.add(Table(pd.DataFrame([{
            "controller": row["controller"], "size": int(row["size"]), "starts": int(row["episodes"]),
            "collisions [95 % CI]": _rate(row["collision_rate"], row["collision_low"], row["collision_high"]),
            "agent collisions": f"{100 * row['agent_collision_rate']:.2f} %",
            "collisions - agent [paired 95 % CI]": _difference(row["collision_diff"], row["collision_diff_low"],
                                                               row["collision_diff_high"]),
            "docked [95 % CI]": _rate(row["docked_rate"], row["docked_low"], row["docked_high"]),
            "agent docked": f"{100 * row['agent_docked_rate']:.2f} %",
            "docked - agent [paired 95 % CI]": _difference(row["docked_diff"], row["docked_diff_low"],
                                                           row["docked_diff_high"]),
            "as safe as the agent": "yes" if row["passes"] else "no"}]),
            "The chosen controller on confirmation starts of a seed stream of their own (distill/confirmation.parquet)",
            digits=0))
        document.add(Paragraph(
            f"On the confirmation starts the chosen controller ({int(row['size']):,} numbers) is as safe as the agent: "
            "its claim holds on starts that chose nothing." if row["passes"] else
            f"On the confirmation starts the chosen controller ({int(row['size']):,} numbers) is not as safe as the "
            "agent: it passed on the validation starts, as the smallest of the candidates that did, but its claim does "
            "not hold on starts that chose nothing. Read the front as the sizes where safety comes close, not as a "
            "controller to ship."))
    controller = str(chosen["controller"].iloc[0])
    text = controller_text(data, controller)
    if text is not None:
        document.add(Code(text, f"The chosen controller {controller} whole, in physical units "
                                f"(as `dockxai export {controller} --format text` prints it)"))


def controller_text(data: DataDir, controller: str) -> str | None:
    """The controller printed by `dockxai.codegen.to_text`, or None when its files are gone."""
    from dockxai import codegen
    from dockxai.evaluation.models import ModelLibrary

    try:
        models = ModelLibrary(data).controller(controller, where="CONTROLLER").models
    except DockxaiError:
        return None
    return codegen.to_text(models)
