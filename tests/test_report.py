"""The report builds from a tiny run of the whole pipeline, with every table and figure in it; its
HTML page is self-contained and works in a browser (headless Chromium, where installed)."""

from __future__ import annotations

import itertools
import json
import re
import shutil
from html.parser import HTMLParser

import numpy as np
import pytest

from dockxai import ACTION_COLUMNS, STATE_COLUMNS

SECTIONS = (
    "Dataset (thesis §3.3, Table 3.3, Figure 3.3)",
    "The agent alone (thesis §4.1)",
    "How the agent was trained",
    "Linear Model Tree (thesis §4.2, Table 4.2)",
    "Optimal Regression Trees (thesis §4.3, Tables 4.4–4.8)",
    "The depth-1 ORT for f3 (thesis Figure 4.12, Table 4.3)",
    "Tree explorer: every fitted tree",
    "ORTs chosen to replace the whole agent (thesis Table 4.9)",
    "Summary (thesis Table 4.10)",
    "Trees that learn on their own states (DAgger)",
    "Where the controllers fail",
    "Near-optimal Nonlinear Regression Trees (thesis §4.4, Figure 4.22)",
    "Symbolic regression: one formula per action (thesis §5.1, future work)",
    "Scenarios from the thesis' Table 4.1 pose (Figures 4.1–4.21)",
    "How this was made",
)


FALSIFIED = {"agent": "agent", "all=dagger-ort:1": "all-dagger-ort-1"}
"""The controllers the tiny study falsifies, with their names in file names."""


class _Images(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.sources: list[str] = []

    def handle_starttag(self, tag, attributes):
        if tag == "img":
            self.sources.append(dict(attributes)["src"])


@pytest.fixture(scope="module")
def tiny_study(tmp_path_factory):
    """train-agent (for its log; the shipped agent drives) -> collect -> fit-lmt -> fit-ort (all actions)
    -> fit-nnrt (f3) -> fit-sr (all actions) -> dagger -> evaluate -> falsify (the agent, DAgger's trees) -> report,
    all small."""
    from dockxai.cli import main

    data = tmp_path_factory.mktemp("study")

    def run(*arguments):
        try:
            main(["--quiet", "--data-dir", str(data), *arguments])
        except SystemExit as exit_:
            assert exit_.code in (0, None), f"dockxai {' '.join(arguments)} failed"

    run("train-agent", "--steps-scale", "0.0002", "--phases", "LP4", "--vessels", "8")  # a training log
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
    for controller in FALSIFIED:
        run("falsify", controller, "--budget", "24", "--design", "16", "--seconds", "150", "--baseline", "uniform",
            "--safety-map", "--map-positions", "4", "--map-headings", "2", "--map-surges", "1", "--jobs", "1")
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
                    "The Pareto front of f3", "The Pareto front of a2", "The shortest formula that drives like the agent",
                    "Each learning phase: its budget spent, promotions"):
        assert caption in markdown, caption
    figures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", markdown)
    for action in ("f1", "f2", "f3", "a1", "a2"):
        assert re.search(rf"^{action}: (the shortest formula whose single replacement passes|no formula of the front "
                         "passes)", markdown, flags=re.M), action
    for name in ("start_points.png", "ort_fit_time.png", "ort_f3_depth1.png", "nnrt_f3_loss.png", "sr_complexity.png",
                 "scenario_agent_trajectory.png", "scenario_ort_all_chosen_importance.png", "dagger_ort_1.png",
                 "dagger-ort_f3_1.png", "training.png", "falsify_agent_map.png", "falsify_all-dagger-ort-1_basins.png"):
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
    assert "Run `dockxai collect` to make it" in text
    assert "Run `dockxai fit-ort --action f3` to make it" in text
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
            "docked_diff_low": docked_diff - 0.03, "docked_diff_high": docked_diff + 0.03, "passes": passes,
            "look": 1, "stopped_early": False}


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


def page_data(study) -> dict:
    """The JSON data the page's scripts read."""
    text = (study / "report" / "index.html").read_text()
    found = re.search(r"<script type='application/json' id='dockxai-data'>(.*?)</script>", text, re.S)
    assert found, "the page has no data script"
    return json.loads(found.group(1))


def test_markdown_is_the_plain_twin_with_units_and_consistent_percentages(tiny_study):
    markdown = (tiny_study / "report" / "report.md").read_text()
    assert "<div" not in markdown and "<script" not in markdown
    assert "ort_f3_depth.png" in markdown  # the static twin of the interactive depth curves
    for raw in ("test_r2", "fit_seconds", "regression_lambda"):
        assert raw not in markdown, raw
    rows = [line for line in markdown.splitlines() if line.startswith("| ")]
    percentages = [p for line in rows for p in re.findall(r"(-?\d+(?:\.\d+)?) %", line.replace("95 %", ""))]
    assert percentages and all(re.fullmatch(r"-?\d+\.\d", p) for p in percentages), percentages
    nnrt = markdown[markdown.index("*Best NNRT per depth for f3"):].split("\n\n")[1]
    assert "fit time (s)" in nnrt and "collisions [95 % CI]" in nnrt
    assert re.search(r"\| 2\.0 % \[0\.6, 7\.0\] \|", markdown)  # the thesis' agent: 2 of 100 episodes


def test_page_is_one_self_contained_file(tiny_study):
    text = (tiny_study / "report" / "index.html").read_text()
    assert not re.search(r"<(script|link|iframe)[^>]*(src|href)=", text)
    assert text.count("* plotly.js v") == 1  # plotly's library once, however many figures
    assert text.count("<div class='plotly-lazy'") >= 5 + 4  # five depth curves, a view per scenario
    sources = re.findall(r"<img src='([^']+)'", text)
    assert sources and all("/" not in s and ":" not in s for s in sources)  # files beside the page


def test_explorer_lists_every_tree_as_the_model_files_hold_it(tiny_study):
    from dockxai.layout import DataDir
    from dockxai.trees import load_model

    data = page_data(tiny_study)
    refs = [r for r in DataDir(tiny_study).find_models() if r.kind not in ("nnrt", "sr")]  # trees only
    assert data["explorer"]["order"] == [r.label for r in refs]
    assert {"lmt", "ort:f3:1", "ort:a2:2"} <= set(data["explorer"]["order"])
    for ref in refs:
        model = load_model(ref.path)
        tree, shown = model.raw_tree(), data["trees"][ref.label]
        bounds = getattr(model, "output_bounds_", None)  # an ORT's clip to its training targets; the LMT has none
        assert (shown["bounds"] is None) == (bounds is None) and (bounds is None) == (ref.kind == "lmt")
        if bounds is not None:
            np.testing.assert_allclose(shown["bounds"], bounds, rtol=1e-5)
        np.testing.assert_array_equal(shown["left"], tree.children_left)
        np.testing.assert_array_equal(shown["feature"], tree.feature)
        np.testing.assert_array_equal(shown["samples"], tree.n_node_samples)
        inner = tree.children_left >= 0
        np.testing.assert_allclose(np.array(shown["threshold"], dtype=float)[inner], tree.threshold[inner], rtol=1e-5)
        for node in np.flatnonzero(~inner):
            model = np.array(shown["model"][node])
            np.testing.assert_allclose(model[:, 0], tree.intercept[node], rtol=1e-5, atol=1e-12)
            np.testing.assert_allclose(model[:, 1:], tree.coef[node], rtol=1e-5, atol=1e-12)


def _route(shown: dict, state) -> int:
    """The leaf a state falls in, walking the page's node arrays by hand."""
    node = 0
    while shown["left"][node] >= 0:
        node = shown["left"][node] if state[shown["feature"][node]] <= shown["threshold"][node] else shown["right"][node]
    return node


def test_each_scenario_shows_the_leaf_that_gave_the_action(tiny_study):
    from dockxai.simulation.vessel import physical_actions

    data = page_data(tiny_study)
    scenarios = data["scenarios"]
    assert {"agent", "lmt:all", "ort:all:chosen"} <= set(scenarios)
    assert not scenarios["agent"]["trees"] and set(scenarios["lmt:all"]["trees"]) == set(ACTION_COLUMNS)
    for name, scenario in scenarios.items():
        states = np.array(scenario["states"], dtype=float)
        assert states.shape == (len(scenario["t"]), len(STATE_COLUMNS))
        for action, driven in scenario["trees"].items():
            shown, column = data["trees"][driven["tree"]], driven["output"]
            assert driven["leaf"] == [_route(shown, state) for state in states], (name, action)
            model = np.array([shown["model"][leaf][column] for leaf in driven["leaf"]])
            low, high = shown["bounds"] or (-1, 1)
            normalized = np.clip(np.clip(model[:, 0] + (model[:, 1:] * states).sum(axis=1), low, high), -1, 1)
            expected = np.full((len(states), len(ACTION_COLUMNS)), np.nan)
            expected[:, ACTION_COLUMNS.index(action)] = normalized
            acted = np.array(scenario["controller"][action][:-1], dtype=float)  # the last state takes no action
            # the page rounds states, coefficients and actions to a few significant digits
            scale = max(float(np.abs(acted).max()), 1e-9)
            np.testing.assert_allclose(physical_actions(expected)[:-1, ACTION_COLUMNS.index(action)], acted,
                                       rtol=1e-3, atol=5e-3 * scale, err_msg=f"{name} {action}")


def test_configurations_name_the_trees_that_drive_them(tiny_study):
    from dockxai.layout import DataDir
    from dockxai.report.interactive import configuration_trees, tree_models

    trees = tree_models(DataDir(tiny_study))
    assert configuration_trees("agent", trees) == {}
    assert configuration_trees("lmt:all", trees) == {a: ("lmt", k) for k, a in enumerate(ACTION_COLUMNS)}
    assert configuration_trees("lmt:a1", trees) == {"a1": ("lmt", 3)}
    assert configuration_trees("ort:f3:2", trees) == {"f3": ("ort:f3:2", 0)}
    assert configuration_trees("ort:all:1", trees) == {a: (f"ort:{a}:1", 0) for a in ACTION_COLUMNS}
    assert configuration_trees("ort:all:chosen", trees, {"f1": 2, "f3": 1}) == {"f1": ("ort:f1:2", 0),
                                                                               "f3": ("ort:f3:1", 0)}
    assert configuration_trees("ort:f3:9", trees) == {}  # not fitted
    assert configuration_trees("nnrt:f3:1", trees) == {}  # no tree with axis splits and linear leaves
    assert configuration_trees("someone:else", trees) == {}


def _tree(children: dict[int, tuple[int, int]], n_nodes: int, seed: int = 0):
    """A tree of `n_nodes` whose inner nodes are `children`, every leaf linear in all nine states."""
    from dockxai.trees.structure import TreeArrays

    rng = np.random.default_rng(seed)
    left = np.full(n_nodes, -1)
    right = np.full(n_nodes, -1)
    for node, (a, b) in children.items():
        left[node], right[node] = a, b
    inner = left >= 0
    samples = np.zeros(n_nodes, dtype=np.int64)
    for node in reversed(range(n_nodes)):  # children have larger ids
        samples[node] = samples[left[node]] + samples[right[node]] if inner[node] else rng.integers(50, 5000)
    return TreeArrays(left, right, np.where(inner, rng.integers(0, 9, n_nodes), -1),
                      np.where(inner, rng.normal(0, 80, n_nodes), np.nan),
                      np.where(inner[:, None], 0.0, rng.normal(0, 1, (n_nodes, 1))),
                      np.where(inner[:, None, None], 0.0, rng.normal(0, 0.05, (n_nodes, 1, 9))), samples)


FULL_DEPTH_3 = ({n: (2 * n + 1, 2 * n + 2) for n in range(7)}, 15)
LOPSIDED_DEPTH_3 = ({0: (1, 2), 1: (3, 4), 3: (5, 6), 2: (7, 8), 8: (9, 10)}, 11)


@pytest.mark.parametrize("shape", [FULL_DEPTH_3, LOPSIDED_DEPTH_3], ids=["full", "lopsided"])
def test_tree_drawing_boxes_neither_overlap_nor_leave_the_figure(shape):
    from dockxai.trees.plotting import plt, tree_figure

    tree = _tree(*shape)
    assert tree.max_depth == 3
    figure = tree_figure(tree, list(STATE_COLUMNS))
    figure.canvas.draw()
    renderer = figure.canvas.get_renderer()
    boxes = [text.get_bbox_patch().get_window_extent(renderer) for text in figure.axes[0].texts
             if text.get_bbox_patch() is not None]
    assert len(boxes) == tree.n_nodes
    for first, second in itertools.combinations(boxes, 2):
        assert not first.overlaps(second), (first, second)
    page = figure.bbox
    assert all(page.x0 <= b.x0 and b.x1 <= page.x1 and page.y0 <= b.y0 and b.y1 <= page.y1 for b in boxes)
    leaves = [text for text in figure.axes[0].texts if text.get_text().startswith("leaf ")]
    assert len(leaves) == tree.n_leaves and all(text.get_text().count("x_tilde") == 1 for text in leaves)
    plt.close(figure)


def test_interactive_blocks_fall_back_in_markdown_and_share_one_copy_of_each_script():
    from dockxai.report.document import Document, Figure, Interactive, Paragraph, to_html, to_markdown

    document = Document("t")
    document.add(Paragraph("plain"),
                 Interactive("<div id='one'></div>", (Figure("one.png", "first"),), ("plotly",), {"trees": {"a": 1}}),
                 Interactive("<div id='two'></div>", (Paragraph("second"),), ("plotly", "explorer"),
                             {"trees": {"b": 2}}, fold_fallback=True))
    markdown, page = to_markdown(document), to_html(document)
    assert "![first](one.png)" in markdown and "second" in markdown and "<div" not in markdown
    assert "<div id='one'></div>" in page and "one.png" not in page  # a fallback is shown only when folded in
    assert "<details class='static'>" in page and page.count("* plotly.js v") == 1
    assert page.count("class='tree-explorer'") == 0 and page.count("TreeExplorer.prototype.render") == 1
    assert page.count("script.plotly-figure[data-for=") == 1  # the script drawing plotly's figures, once too
    assert '{"trees":{"a":1,"b":2}}' in page
    with pytest.raises(ValueError, match="unknown page scripts"):
        to_html(Document("t", [Interactive("", scripts=("d3",))]))


def _browser():
    """A headless Chromium driven by selenium that logs the console and every request, or a skip."""
    chromium = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None)
    chromedriver = shutil.which("chromedriver")
    if chromium is None or chromedriver is None:
        pytest.skip("Chromium or chromedriver is not installed (apt-get install chromium chromium-driver)")
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (pip install selenium)")
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    # Every host name resolves to nothing: a request to the network could only fail, and the
    # performance log below still records that it was sent.
    for argument in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                     "--window-size=1400,1000", "--host-resolver-rules=MAP * ~NOTFOUND"):
        options.add_argument(argument)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL", "performance": "ALL"})
    return webdriver.Chrome(service=Service(chromedriver), options=options)


def test_the_page_works_offline_in_headless_chromium(tiny_study):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
    from selenium.webdriver.support.ui import Select, WebDriverWait

    page = (tiny_study / "report" / "index.html").resolve()
    driver = _browser()
    try:
        driver.get(page.as_uri())
        errors = [entry for entry in driver.get_log("browser") if entry["level"] == "SEVERE"]
        assert not errors, errors

        explorer = driver.find_element(By.ID, "tree-explorer")
        Select(explorer.find_element(By.CSS_SELECTOR, ".te-kind")).select_by_value("lmt")
        visible = lambda: len(explorer.find_elements(By.CSS_SELECTOR, ".te-node"))  # noqa: E731
        root = lambda: explorer.find_element(By.CSS_SELECTOR, ".te-node[data-node='0']")  # noqa: E731
        unfolded = visible()
        assert unfolded > 1
        root().click()  # folds the whole tree into its root
        assert visible() == 1 and "folded" in root().get_attribute("class")
        root().click()  # and unfolds it again
        assert visible() == unfolded and "folded" not in root().get_attribute("class")
        action = Select(explorer.find_element(By.CSS_SELECTOR, ".te-action")).first_selected_option.text
        explorer.find_elements(By.CSS_SELECTOR, ".te-node.leaf")[0].click()
        assert explorer.find_element(By.CSS_SELECTOR, ".te-equation").text.startswith(f"{action} = ")

        curves = driver.find_element(By.ID, "depth-curves-f3")  # plotly draws a figure as it nears the screen
        driver.execute_script("arguments[0].scrollIntoView({block: 'center'})", curves)
        drawn = WebDriverWait(driver, 30).until(lambda _: curves.get_attribute("data-drawn") == "yes")
        assert drawn and curves.find_elements(By.CSS_SELECTOR, ".scatterlayer .trace")

        view = driver.find_element(By.CSS_SELECTOR, ".scenario-view[data-scenario='lmt:all']")
        hull = view.find_element(By.CSS_SELECTOR, ".sc-hull")
        slider = view.find_element(By.CSS_SELECTOR, ".sc-slider")
        actions = driver.find_element(By.ID, view.get_attribute("data-plot"))
        driver.execute_script("arguments[0].scrollIntoView({block: 'center'})", actions)
        WebDriverWait(driver, 30).until(lambda _: actions.get_attribute("data-drawn") == "yes")
        driver.execute_script("arguments[0].scrollIntoView({block: 'center'})", slider)
        start = hull.get_attribute("points")
        slider.send_keys(Keys.END)
        assert hull.get_attribute("points") != start
        last = int(slider.get_attribute("max"))
        assert view.find_element(By.CSS_SELECTOR, ".sc-time").text.startswith(f"t = {last} s")
        assert driver.execute_script("return arguments[0].layout.shapes.map(s => s.x0)", actions) == [last] * 5
        assert "leaf" in view.find_element(By.CSS_SELECTOR, ".sc-leaf-title").text

        from io import BytesIO

        from PIL import Image

        shot = np.asarray(Image.open(BytesIO(driver.get_screenshot_as_png())).convert("L"), dtype=float)
        assert shot.std() > 20, "the screenshot is blank"
        requests = [json.loads(entry["message"])["message"] for entry in driver.get_log("performance")]
        urls = {m["params"]["request"]["url"] for m in requests if m["method"] == "Network.requestWillBeSent"}
        assert page.as_uri() in urls  # the log does record requests
        leaving = sorted(u for u in urls if not u.startswith(("file:", "data:", "blob:", "about:")))
        assert not leaving, leaving
        errors = [entry for entry in driver.get_log("browser") if entry["level"] == "SEVERE"]
        assert not errors, errors
    finally:
        driver.quit()


def _training_log_rows():
    """A hand-made training log: LP1 promoted once at x0.50, LP4 validated on 500 starts, promoted twice on
    its full region (training goes on), two selections."""
    from dockxai.agent.train import TRAINING_LOG_COLUMNS

    rows = []
    plan = [("LP1", 0.5, "widened", 0), ("LP1", 1.0, "", 0), ("LP4", 1.0, "", 1), ("LP4", 1.0, "promoted", 2),
            ("LP4", 1.0, "promoted", 3)]
    for k, (phase, fraction, event, validated) in enumerate(plan):
        row = dict.fromkeys(TRAINING_LOG_COLUMNS, np.nan)
        steps = 500_000 * (k + 1)
        row.update(phase=phase, fraction=fraction, total_steps=steps, phase_steps=steps if phase == "LP1" else steps - 1_000_000,
                   wall_seconds=60.0 * (k + 1), steps_per_second=8000.0 + k, train_return=10.0 * k,
                   eval_episodes=200.0, eval_docked=0.9, eval_docked_low=0.85, eval_docked_high=0.94,
                   eval_collided=0.05, eval_collided_low=0.03, eval_collided_high=0.09,
                   promoted=event != "", event=event, selected=validated in (1, 3))
        if validated:
            row.update(val_episodes=500.0, val_docked=0.96, val_docked_low=0.94, val_docked_high=0.97,
                       val_collided=0.012 * validated, val_collided_low=0.005, val_collided_high=0.03)
        rows.append(row)
    return rows


def test_the_training_section_follows_the_training_log(tmp_path):
    import pandas as pd

    from dockxai.layout import DataDir
    from dockxai.stages import report
    from dockxai.storage import provenance

    data = DataDir(tmp_path)
    text = report.run(report.Config(), data).markdown.read_text()
    assert "Run `make agent (or dockxai train-agent)` to make it" in text  # no log, no episodes of the shipped agent
    data.training_log.write(pd.DataFrame(_training_log_rows()), provenance("train-agent", seed=0))
    text = report.run(report.Config(), data).markdown.read_text()
    section = text.split("## How the agent was trained")[1].split("\n## ")[0]
    assert "2.5 M vessel-steps in 5 min" in section and "also sails 500 fixed validation starts" in section
    phases = [line for line in section.splitlines() if line.startswith("| LP")]
    assert [line.split(" | ")[1] for line in phases] == ["2", "3"]  # evaluations per phase
    assert "x0.50 at 0.5 M" in phases[0] and phases[0].count(" at ") == 1
    # Promotions on the full region that do not end the phase are counted, not listed.
    assert "x1.00 met 2 times (training went on), first at 2.0 M" in phases[1] and phases[1].count(" at ") == 1
    # The exported policy is the last selected one (2.5 M steps), judged on its validation rates.
    assert "after 2.50 M vessel-steps (LP4), with collisions 3.6 % [" in section
    assert (data.report_dir / "training.png").stat().st_size > 5_000


# ---------------------------------------------------------------------------------------------
# The numbers: closed_loop.parquet recomputed from outcomes.parquet, and the report's cells from the tables


def test_every_closed_loop_row_follows_from_the_outcomes(tiny_study):
    """Counts, Wilson intervals (statsmodels), the paired differences and their intervals (the independent
    derivation of tests/paired_reference.py) and `passes` (evaluate's margins applied here) of every row,
    from the per-episode outcomes paired by episode with the agent's."""
    import pandas as pd
    from statsmodels.stats.proportion import proportion_confint

    from dockxai.stages.evaluate import Config
    from tests.paired_reference import newcombe_paired

    closed = pd.read_parquet(tiny_study / "evaluation" / "closed_loop.parquet")
    outcomes = pd.read_parquet(tiny_study / "evaluation" / "outcomes.parquet")
    assert set(closed["configuration"]) == set(outcomes["configuration"]) and len(closed) > 20
    agent = outcomes[outcomes["configuration"] == "agent"].set_index("episode")
    collision_margin, docked_margin = Config().collision_margin, Config().docked_margin
    differing = 0
    for row in closed.itertuples(index=False):
        mine = outcomes[outcomes["configuration"] == row.configuration].set_index("episode")
        assert sorted(mine.index) == sorted(agent.index) and mine.index.is_unique
        pair = mine.merge(agent, left_index=True, right_index=True, suffixes=("", "_agent"))
        n = len(pair)
        assert (row.episodes, row.collisions, row.dockings) == (n, pair["collided"].sum(), pair["docked"].sum())
        verdict = {}
        for what, column in (("collision", "collided"), ("docked", "docked")):
            events = int(pair[column].sum())
            low, high = proportion_confint(events, n, method="wilson")
            assert getattr(row, f"{what}_rate") == pytest.approx(events / n, abs=1e-15)
            assert getattr(row, f"{what}_low") == pytest.approx(low, abs=1e-12)
            assert getattr(row, f"{what}_high") == pytest.approx(high, abs=1e-12)
            first, second = pair[column].to_numpy(bool), pair[f"{column}_agent"].to_numpy(bool)
            cells = [int(np.sum(first & second)), int(np.sum(first & ~second)), int(np.sum(~first & second)),
                     int(np.sum(~first & ~second))]
            verdict[what] = [float(v) for v in newcombe_paired(*cells)]
            for suffix, value in zip(("diff", "diff_low", "diff_high"), verdict[what]):
                assert getattr(row, f"{what}_{suffix}") == pytest.approx(value, abs=1e-12), (row.configuration, what)
            differing += cells[1] + cells[2]
        assert row.passes == (verdict["collision"][2] <= collision_margin and verdict["docked"][1] >= -docked_margin)
        docked_times = pair.loc[pair["docked"], "time_to_dock"]
        assert row.least_d_obs == pair["least_d_obs"].min() and row.mean_least_d_obs == pytest.approx(pair["least_d_obs"].mean())
        assert (np.isnan(row.mean_time_to_dock) if docked_times.empty
                else row.mean_time_to_dock == pytest.approx(docked_times.mean()))
    assert differing > 0  # some configuration's episodes differ from the agent's: the differences are not all zero


def _markdown_table(markdown: str, caption: str) -> list[dict[str, str]]:
    """The rows (header -> cell) of the table under the caption line starting with `*caption`."""
    lines = markdown.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"*{caption}"))
    table = []
    for line in lines[start + 1:]:
        if line.startswith("|"):
            table.append([cell.strip() for cell in line.strip("|").split("|")])
        elif table:
            break
    header, _, *rows = table
    return [dict(zip(header, row)) for row in rows]


def _shows(cell: str, value: float, decimals: int = 4) -> bool:
    """Whether `cell` shows `value` rounded to `decimals` (or a dash for a missing value)."""
    if value is None or (isinstance(value, float) and np.isnan(value)):
        return cell == "–"
    return abs(float(cell) - value) <= 0.5 * 10**-decimals + 1e-12


def _shows_rate(cell: str, row, what: str) -> bool:
    """'25.0 % [4.6, 69.9]' against a closed-loop row's rate and Wilson interval (percent, one decimal)."""
    numbers = re.fullmatch(r"(-?\d+\.\d) % \[(-?\d+\.\d), (-?\d+\.\d)\]", cell)
    values = (row[f"{what}_rate"], row[f"{what}_low"], row[f"{what}_high"])
    return bool(numbers) and all(abs(float(n) - 100 * v) <= 0.05 + 1e-9 for n, v in zip(numbers.groups(), values))


def _shows_difference(cell: str, row, what: str) -> bool:
    """'+25.0 pp [-28.1, +69.9]' against a closed-loop row's paired difference and interval."""
    numbers = re.fullmatch(r"([+-]\d+\.\d) pp \[([+-]\d+\.\d), ([+-]\d+\.\d)\]", cell)
    values = (row[f"{what}_diff"], row[f"{what}_diff_low"], row[f"{what}_diff_high"])
    return bool(numbers) and all(abs(float(n) - 100 * v) <= 0.05 + 1e-9 for n, v in zip(numbers.groups(), values))


def _shows_closed_loop(cells: dict[str, str], row) -> None:
    assert _shows_rate(cells["collisions [95 % CI]"], row, "collision"), (cells, row["configuration"])
    assert _shows_rate(cells["docked [95 % CI]"], row, "docked"), (cells, row["configuration"])
    assert _shows_difference(cells["collisions - agent [paired 95 % CI]"], row, "collision"), row["configuration"]
    assert _shows_difference(cells["docked - agent [paired 95 % CI]"], row, "docked"), row["configuration"]
    assert cells["as safe as the agent"] == ("yes" if row["passes"] else "no")


def test_the_reports_tables_show_the_values_of_the_tables_they_come_from(tiny_study):
    """Cells of report.md against the parquet values, at the report's rounding: the agent alone, the LMT
    table (fit-lmt's test metrics), every ORT table (each fit-ort log's chosen rows), the summary's pooled
    metrics (evaluate's offline table) and every closed-loop cell of those tables (closed_loop.parquet)."""
    import pandas as pd

    markdown = (tiny_study / "report" / "report.md").read_text()
    closed = pd.read_parquet(tiny_study / "evaluation" / "closed_loop.parquet").set_index("configuration", drop=False)
    offline = pd.read_parquet(tiny_study / "evaluation" / "offline.parquet")

    (alone,) = _markdown_table(markdown, "The PPO agent over the evaluation starts")
    agent = closed.loc["agent"]
    assert (int(alone["episodes"]), int(alone["collisions"])) == (agent["episodes"], agent["collisions"])
    assert _shows_rate(alone["collision rate [95 % CI]"], agent, "collision")
    assert _shows_rate(alone["docked [95 % CI]"], agent, "docked")

    metrics = pd.read_parquet(tiny_study / "metrics" / "lmt.parquet").query("split == 'test'").set_index("action")
    lmt = _markdown_table(markdown, "LMT on the test split")
    assert [cells["action"] for cells in lmt] == [*ACTION_COLUMNS, "all"]
    for cells in lmt:
        source = metrics.loc[cells["action"]]
        assert all(_shows(cells[name], source[column]) for name, column in (("MAE", "mae"), ("MSE", "mse"), ("R²", "r2")))
        _shows_closed_loop(cells, closed.loc[f"lmt:{cells['action']}"])

    shown = 0
    for action in ACTION_COLUMNS:
        log = pd.read_parquet(tiny_study / "metrics" / f"ort_{action}.parquet")
        chosen = log[log["chosen"]].set_index("depth")
        table = _markdown_table(markdown, f"Best ORT per depth for {action}")
        assert [int(cells["depth"]) for cells in table] == sorted(chosen.index)
        for cells in table:
            source = chosen.loc[int(cells["depth"])]
            assert _shows(cells["MAE"], source["test_mae"]) and _shows(cells["MSE"], source["test_mse"])
            assert _shows(cells["R²"], source["test_r2"]) and _shows(cells["R² unclipped"], source["test_r2_unbounded"])
            _shows_closed_loop(cells, closed.loc[f"ort:{action}:{cells['depth']}"])
            shown += 1
    assert shown == 10

    summary = {cells["controller"]: cells for cells in _markdown_table(markdown, "Pooled test metrics over the five actions")}
    pooled = offline[offline["action"] == "all"].set_index("model")
    for controller, model, configuration in (("LMT (all actions)", "lmt", "lmt:all"),
                                             ("five ORTs, jointly chosen depths", "ort-five", "ort:all:chosen")):
        cells, source = summary[controller], pooled.loc[model]
        assert all(_shows(cells[name], source[column]) for name, column in (("MAE", "mae"), ("MSE", "mse"), ("R²", "r2")))
        _shows_closed_loop(cells, closed.loc[configuration])
    _shows_closed_loop(summary["PPO agent"], agent)


def test_the_falsify_section_shows_the_falsify_tables(tiny_study, run_cli):
    """The section "Where the controllers fail" against the falsify tables: the summary beside uniform
    sampling, the safety maps' counts, each basin's divergence second and the decision there against
    `dockxai explain --falsified`, and the sentence on basins the agent lacks recomputed by brute force."""
    import pandas as pd

    from dockxai.evaluation.metrics import wilson_interval

    markdown = (tiny_study / "report" / "report.md").read_text()
    folder = tiny_study / "falsify"
    read = {(slug, name): pd.read_parquet(folder / f"{slug}_{name}.parquet")
            for slug in FALSIFIED.values() for name in ("summary", "basins", "traces", "map", "uniform")}
    shown = {cells["controller"]: cells for cells in _markdown_table(markdown, "Each controller's search beside uniform")}
    assert set(shown) == set(FALSIFIED)
    explained = 0
    for controller, slug in FALSIFIED.items():
        summary, cells = read[slug, "summary"].iloc[0], shown[controller]
        rollouts = pd.read_parquet(folder / f"{slug}.parquet")
        search = rollouts[rollouts["phase"] != "estimate"]
        assert int(cells["rollouts"]) == summary["rollouts"] == len(search)
        assert int(cells["failures found"]) == search["failed"].sum() and int(cells["basins"]) == len(read[slug, "basins"])
        assert _shows(cells["least score"], search["score"].min(), 3)
        failing = np.flatnonzero(search["failed"].to_numpy())
        assert cells["first failing rollout"] == (str(failing[0] + 1) if len(failing) else "–")
        uniform = read[slug, "uniform"]
        assert int(cells["uniform: rollouts"]) == len(uniform) == len(search)
        assert int(cells["uniform: failures"]) == uniform["failed"].sum()
        assert int(cells["uniform: basins"]) == uniform["basin"].max() + 1
        assert _shows(cells["uniform: least score"], uniform["score"].min(), 3)
        failing = np.flatnonzero(uniform["failed"].to_numpy())
        assert cells["uniform: first failing rollout"] == (str(failing[0] + 1) if len(failing) else "–")

        grid = read[slug, "map"]
        (mapped,) = _markdown_table(markdown, f"Safety map of {controller}:")
        for column, failed in ((f"failing for {controller}", grid["failed"]), ("failing for the agent", grid["agent_failed"])):
            count = int(failed.sum())
            low, high = wilson_interval(count, len(grid))
            assert mapped[column] == f"{count} ({100 * count / len(grid):.1f} % [{100 * low:.1f}, {100 * high:.1f}])"
        assert int(mapped[f"for {controller} only"]) == (grid["failed"] & ~grid["agent_failed"]).sum()
        assert int(mapped["for the agent only"]) == (grid["agent_failed"] & ~grid["failed"]).sum()
        assert _shows_difference(mapped[f"{controller} - agent [paired 95 %]"], summary, "map")

        basins, traces = read[slug, "basins"], read[slug, "traces"]
        rows = _markdown_table(markdown, f"Basins of {controller}:")
        assert [int(r["basin"]) for r in rows] == basins["basin"].tolist()
        for r, basin in zip(rows, basins.itertuples(index=False)):
            assert r["divergence second (s)"] == ("–" if basin.divergence_t < 0 else str(basin.divergence_t))
            assert int(r["members"]) == basin.members and _shows(r["score"], basin.score, 3)
            if controller == "agent":
                assert basin.divergence_t == -1 and r["decision"] == "the same commands as the agent all along"
                continue
            assert r["action"] == basin.divergence_action and _shows(r["share of its range"], basin.divergence, 3)
            model = f"dagger-ort:{basin.divergence_action}:1"
            assert r["model"] == model
            code, out, err = run_cli("--data-dir", str(tiny_study), "explain", model, "--falsified", str(basin.basin),
                                     "--controller", controller, "--json", "--background", "0")
            assert code == 0, err
            (decision,) = json.loads(out)["actions"]
            assert json.loads(out)["source"]["t"] == basin.divergence_t
            assert r["leaf"].startswith(f"leaf {decision['leaf']['node']} ({decision['leaf']['n_samples']} samples)")
            assert f"; {basin.divergence_action} = {decision['prediction']:.3g}" in r["leaf"]
            steps = r["splits"].split(" / ")
            if not decision["path"]:
                assert steps == ["no splits"]  # a tree of one leaf
            else:
                assert len(steps) == len(decision["path"])
                for text, step in zip(steps, decision["path"]):
                    assert text.startswith(f"{step['feature']} = ") and text.endswith(
                        "-> left" if step["went_left"] else "-> right")
                    assert f"{'<=' if step['went_left'] else '>'} {step['threshold']:.4g}" in text
            agent = traces.loc[(traces["basin"] == basin.basin) & (traces["t"] == basin.divergence_t),
                               f"agent_{basin.divergence_action}"].iloc[0]
            assert _shows(r["agent's action"], agent, 3) and decision["agent_action"] == pytest.approx(agent, abs=1e-6)
            explained += 1

    # Basins the agent lacks: no failing start of the agent within 0.1 (unit cube) of any member, by brute force.
    def grid_cube(grid, parameters):
        counts = np.array([parameters["map_positions"], max(2, parameters["map_positions"] // 2),
                           parameters["map_headings"], parameters["map_surges"]])
        return (grid[["i_along", "i_off", "i_heading", "i_surge"]].to_numpy() + 0.5) / counts

    from dockxai.storage import read_provenance

    cube = ["z0", "z1", "z2", "z3"]
    agent_runs = pd.read_parquet(folder / "agent.parquet")
    parameters = {slug: read_provenance(folder / f"{slug}_map.parquet")["parameters"] for slug in FALSIFIED.values()}
    agent_map, tree_map = read["agent", "map"], read["all-dagger-ort-1", "map"]
    agent_failing = np.vstack([agent_runs.loc[agent_runs["failed"], cube].to_numpy(),
                               read["agent", "uniform"].loc[lambda f: f["failed"], cube].to_numpy(),
                               grid_cube(agent_map[agent_map["failed"]], parameters["agent"]),
                               grid_cube(agent_map[agent_map["agent_failed"]], parameters["agent"]),
                               grid_cube(tree_map[tree_map["agent_failed"]], parameters["all-dagger-ort-1"])])
    trees = pd.read_parquet(folder / "all-dagger-ort-1.parquet")
    members = trees[trees["basin"] >= 0]
    shared = [bool(len(agent_failing)) and np.sqrt(((members.loc[members["basin"] == b, cube].to_numpy()[:, None]
                                                      - agent_failing[None]) ** 2).sum(axis=2)).min() <= 0.1
              for b in range(members["basin"].max() + 1 if len(members) else 0)]
    sentence = next(line for line in markdown.splitlines() if line.startswith("all=dagger-ort:1: of its "))
    assert sentence.startswith(f"all=dagger-ort:1: of its {len(shared)} basins, {sum(shared)} lie where the agent fails "
                               f"too (one of the {len(agent_failing)} failing starts of the agent")
    assert f"and {len(shared) - sum(shared)} where none does" in sentence
    assert ("all=dagger-ort:1 has basins the agent lacks" if not all(shared)
            else "all=dagger-ort:1 has no basin the agent lacks") in sentence
    assert explained == len(read["all-dagger-ort-1", "basins"]) > 0


def _dense_tree(leaves: int, outputs: int):
    """A tree of `leaves` leaves (a chain: each split's right child splits again) whose leaves use
    every state for every output."""
    from dockxai.trees.structure import LEAF, TreeArrays

    n = 2 * leaves - 1
    left, right = np.full(n, LEAF), np.full(n, LEAF)
    splits = np.arange(0, n - 1, 2)
    left[splits], right[splits] = splits + 1, splits + 2
    return TreeArrays(children_left=left, children_right=right, feature=np.where(left == LEAF, LEAF, 0),
                      threshold=np.where(left == LEAF, np.nan, 0.0), intercept=np.ones((n, outputs)),
                      coef=np.ones((n, outputs, len(STATE_COLUMNS))), n_node_samples=np.ones(n, dtype=int))


def test_thesis_front_points_follow_the_size_measure_and_table_4_10():
    """The thesis' LMT (681 leaves for five actions) and five full ORTs of the Table 4.9 depths, counted
    by the size measure every controller gets; their differences to the thesis' agent as statsmodels
    gives Newcombe's unpaired interval."""
    from statsmodels.stats.proportion import confint_proportions_2indep

    from dockxai.report import thesis
    from dockxai.trees.size import tree_size

    lmt, orts = thesis.front_points()
    assert lmt["size"] == tree_size(_dense_tree(681, 5))
    assert orts["size"] == sum(tree_size(_dense_tree(2 ** d, 1)) for d in thesis.CHOSEN_DEPTHS.values())
    for point, collisions in ((lmt, 12), (orts, 10)):
        low, high = confint_proportions_2indep(collisions, 100, 2, 100, method="newcomb", compare="diff")
        assert point["diff"] == pytest.approx((collisions - 2) / 100)
        assert (point["low"], point["high"]) == pytest.approx((low, high), abs=1e-12)
