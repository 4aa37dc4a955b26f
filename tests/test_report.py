"""The report builds from a tiny run of the whole pipeline, with every table and figure in it."""

from __future__ import annotations

import re
from html.parser import HTMLParser

import pytest

SECTIONS = (
    "Dataset (thesis §3.3, Table 3.3, Figure 3.3)",
    "The agent alone (thesis §4.1)",
    "Linear Model Tree (thesis §4.2, Table 4.2)",
    "Optimal Regression Trees (thesis §4.3, Tables 4.4–4.8)",
    "The depth-1 ORT for f3 (thesis Figure 4.12, Table 4.3)",
    "ORTs chosen to replace the whole agent (thesis Table 4.9)",
    "Summary (thesis Table 4.10)",
    "Trees that learn on their own states (DAgger)",
    "Near-optimal Nonlinear Regression Trees (thesis §4.4, Figure 4.22)",
    "Symbolic regression: one formula per action (thesis §5.1, future work)",
    "Scenarios from the thesis' Table 4.1 pose (Figures 4.1–4.21)",
    "How this was made",
)


class _Images(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.sources: list[str] = []

    def handle_starttag(self, tag, attributes):
        if tag == "img":
            self.sources.append(dict(attributes)["src"])


@pytest.fixture(scope="module")
def tiny_study(tmp_path_factory):
    """collect -> fit-lmt -> fit-ort (all actions) -> fit-nnrt (f3) -> fit-sr (all actions) -> dagger -> evaluate
    -> report, all small."""
    from dockxai.cli import main

    data = tmp_path_factory.mktemp("study")

    def run(*arguments):
        try:
            main(["--quiet", "--data-dir", str(data), *arguments])
        except SystemExit as exit_:
            assert exit_.code in (0, None), f"dockxai {' '.join(arguments)} failed"

    run("collect", "--episodes", "16", "--seconds", "150")
    run("fit-lmt", "--max-leaves", "12")
    run("fit-ort", "--action", "all", "--max-depth", "2", "--lambdas", "1e-4", "--restarts", "1")
    run("fit-nnrt", "--action", "f3", "--max-depth", "1", "--lambdas", "1e-6", "--inits", "2", "--routing-steps", "20",
        "--max-epochs", "3")
    run("fit-sr", "--action", "all", "--jobs", "1", "--evaluations", "500",
        "--max-length", "8", "--max-samples", "300")
    run("dagger", "--model", "ort", "--depth", "1", "--iterations", "1", "--episodes", "4", "--seconds", "100",
        "--validation-episodes", "4", "--validation-seconds", "100", "--jobs", "1")
    run("evaluate", "--episodes", "4", "--seconds", "150", "--validation-episodes", "4")
    run("report")
    return data


def test_every_section_table_and_figure_is_there(tiny_study):
    markdown = (tiny_study / "report" / "report.md").read_text()
    for section in SECTIONS:
        assert f"## {section}" in markdown
    assert "Missing" not in markdown  # every input exists in a full run
    for caption in ("Samples per split", "The PPO agent over the evaluation starts", "LMT on the test split",
                    "Best ORT per depth for f3", "Best ORT per depth for a2", "Leaf coefficients of the depth-1 ORT",
                    "Chosen depth per action", "Pooled test metrics", "Best NNRT per depth for f3", "Provenance",
                    "Each iteration's five trees on 4 validation starts", "plain imitation beside DAgger",
                    "The five chosen formulas", "The five formulas replacing the whole agent (sr:all:best)",
                    "The Pareto front of f3", "The Pareto front of a2", "The shortest formula that drives like the agent"):
        assert caption in markdown, caption
    figures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", markdown)
    for action in ("f1", "f2", "f3", "a1", "a2"):
        assert re.search(rf"^{action}: (the shortest formula whose single replacement passes|no formula of the front "
                         "passes)", markdown, flags=re.M), action
    for name in ("start_points.png", "ort_fit_time.png", "ort_f3_depth1.png", "nnrt_f3_loss.png", "sr_complexity.png",
                 "scenario_agent_trajectory.png", "scenario_ort_all_chosen_importance.png", "dagger_ort_1.png",
                 "dagger-ort_f3_1.png"):
        assert name in figures, name


def test_html_has_no_broken_image_links(tiny_study):
    page = tiny_study / "report" / "index.html"
    parser = _Images()
    parser.feed(page.read_text())
    assert len(parser.sources) >= 15
    for source in parser.sources:
        assert (page.parent / source).stat().st_size > 5_000, source


def test_missing_inputs_are_named_with_their_command(tmp_path):
    from dockxai.layout import DataDir
    from dockxai.stages import report

    text = report.run(report.Config(), DataDir(tmp_path)).markdown.read_text()
    assert "Run `dockxai collect --episodes 500` to make it" in text
    assert "Run `dockxai fit-ort --action f3 --max-depth 10` to make it" in text
    assert "Run `dockxai evaluate` to make it" in text


def closed_loop_row(name, kind, replaced, depth, collisions, dockings, passes, episodes=100):
    """A row of `closed_loop.parquet` with the given counts and verdict (the agent: 2 and 95 of 100)."""
    from dockxai.evaluation.metrics import rate_summary

    collided = rate_summary([True] * collisions + [False] * (episodes - collisions))
    docked = rate_summary([True] * dockings + [False] * (episodes - dockings))
    collision_diff, docked_diff = (collisions - 2) / episodes, (dockings - 95) / episodes
    return {"configuration": name, "kind": kind, "replaced": replaced, "depth": depth, "episodes": episodes,
            "collisions": collisions, "collision_rate": collided["rate"], "collision_low": collided["low"],
            "collision_high": collided["high"], "dockings": dockings, "docked_rate": docked["rate"],
            "docked_low": docked["low"], "docked_high": docked["high"], "mean_time_to_dock": 300.0,
            "median_time_to_dock": 290.0, "least_d_obs": 1.0, "mean_least_d_obs": 5.0,
            "collision_diff": collision_diff, "collision_diff_low": collision_diff - 0.02,
            "collision_diff_high": collision_diff + 0.02, "docked_diff": docked_diff,
            "docked_diff_low": docked_diff - 0.03, "docked_diff_high": docked_diff + 0.03, "passes": passes}


def test_the_formula_section_names_the_shortest_passing_formula_or_the_best_one(tmp_path):
    """f3: lengths 1 and 4 fail, 8 and 12 pass -> 8. a1: none passes; the best is the fewest collisions."""
    import pandas as pd

    from dockxai.layout import DataDir
    from dockxai.report.build import formula_sections
    from dockxai.report.document import Document, Paragraph, to_markdown
    from dockxai.storage import provenance
    from tests.synthetic_episodes import episodes_table, write_episodes
    from tests.synthetic_formulas import write_front

    write_episodes(tmp_path, episodes_table(rows_per_episode=30))
    write_front(tmp_path, "f3", ["0.05", "0.5 * tanh(u)", "0.5 * tanh(u) - 0.001 * x_tilde",
                                 "0.5 * tanh(u) - 0.001 * x_tilde + 0.01 * v"], best=2)
    write_front(tmp_path, "a1", ["0.0", "0.3 * tanh(r)", "0.3 * tanh(r) + 0.01 * u"])
    rows = [closed_loop_row("agent", "agent", "none", -1, 2, 95, False),
            closed_loop_row("sr:f3:1", "sr", "f3", 1, 30, 40, False),
            closed_loop_row("sr:f3:4", "sr", "f3", 4, 3, 95, False),
            closed_loop_row("sr:f3:8", "sr", "f3", 8, 2, 96, True),
            closed_loop_row("sr:f3:12", "sr", "f3", 12, 1, 97, True),
            closed_loop_row("sr:a1:1", "sr", "a1", 1, 20, 60, False),
            closed_loop_row("sr:a1:4", "sr", "a1", 4, 6, 90, False),
            closed_loop_row("sr:a1:8", "sr", "a1", 8, 6, 91, False),
            closed_loop_row("ort:a1:2", "ort", "a1", 2, 0, 99, True)]  # another kind: not a formula
    data = DataDir(tmp_path)
    data.closed_loop.write(pd.DataFrame(rows), provenance("evaluate", seed=0))
    data.create(data.report_dir)
    document = Document("test")
    formula_sections(document, data)
    paragraphs = [block.text for block in document.blocks if isinstance(block, Paragraph)]
    f3 = next(text for text in paragraphs if text.startswith("f3: "))
    assert "passes the paired test has length 8 (4 of the front's 4 formulas sailed)" in f3
    assert "collisions 2.0 % [" in f3 and "docked 96.0 % [" in f3
    a1 = next(text for text in paragraphs if text.startswith("a1: "))
    assert "no formula of the front passes the paired test when it replaces a1 alone (3 of the front's 3" in a1
    assert "the best, length 8, had collisions 6.0 % [" in a1 and "docked 91.0 % [" in a1
    markdown = to_markdown(document)
    assert "| 8 | 0.3 * tanh(r) + 0.01 * u |" in markdown
    assert "a1 = pi/2 o rad" in markdown and "f3 = 50 o kN" in markdown and "x_tilde in m, u in m/s" in markdown
    assert "searched each action's formulas with hand-written 1 (seed 0) over" in markdown
    assert "Run `dockxai evaluate` to make it" not in markdown  # both fronts were sailed
    assert (data.report_dir / "sr_complexity.png").stat().st_size > 5_000
