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
    """collect -> fit-lmt -> fit-ort (all actions) -> fit-nnrt (f3) -> dagger -> evaluate -> report, all small."""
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
                    "Each iteration's five trees on 4 validation starts", "plain imitation beside DAgger"):
        assert caption in markdown, caption
    figures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", markdown)
    for name in ("start_points.png", "ort_fit_time.png", "ort_f3_depth1.png", "nnrt_f3_loss.png",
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
