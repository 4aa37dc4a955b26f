"""The tables of a data directory: every Parquet file the stages hand to each other, its columns
and the command that writes it.

`TABLES` holds one `TableSpec` per table; `dockxai.layout.DataDir` names the files and reads and
writes them through these specs, so `docs/schemas.md` (generated from them by
`docs/generate_schemas.py`) is what the stages write. `TableSpec.empty()` is a table's empty frame
with its dtypes, so that no stage restates a schema.

Importing this module is cheap (no pandas).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

from dockxai import ACTION_COLUMNS, POSE_COLUMNS, STATE_COLUMNS

if TYPE_CHECKING:
    import pandas as pd

KINDS = ("float", "int", "bool", "str")
"""Column kinds a schema may name (see `dockxai.storage.read_table`)."""

DTYPES = {"float": "float64", "int": "int64", "bool": "bool", "str": "object"}
"""The pandas dtype of an empty column of each kind."""

SPLITS = ("train", "validation", "test")
"""The values of an episodes table's `split` (as `dockxai.dataset.SPLITS`)."""


@dataclass(frozen=True)
class Columns:
    """One column, or a group of columns of one kind and meaning (e.g. the nine states)."""

    names: tuple[str, ...]
    kind: str
    meaning: str
    label: str = ""
    """How docs/schemas.md names a group (e.g. `x_tilde ... psi_tilde`); empty: the names."""

    @property
    def title(self) -> str:
        return self.label or ", ".join(self.names)


def column(name: str, kind: str, meaning: str) -> Columns:
    """A single column of a schema."""
    return Columns((name,), kind, meaning)


@dataclass(frozen=True)
class TableSpec:
    """What one Parquet table of the data directory holds and which command writes it.

    `pattern` and `made_by` may hold `{action}`, filled in when the file is named.
    """

    pattern: str
    made_by: str
    about: str
    columns: tuple[Columns, ...]
    unique: tuple[str, ...] = ()
    """Columns whose values together name one row (a table where they repeat is refused on reading)."""
    choices: tuple[tuple[str, tuple[str, ...]], ...] = ()
    """(column, the values it may hold): a table holding another value is refused on reading."""

    @cached_property
    def schema(self) -> dict[str, str]:
        """Column name -> kind, in the order the table stores them."""
        return {name: group.kind for group in self.columns for name in group.names}

    @cached_property
    def dtypes(self) -> dict[str, str]:
        """Column name -> the pandas dtype of its kind."""
        return {name: DTYPES[kind] for name, kind in self.schema.items()}

    def empty(self) -> pd.DataFrame:
        """The table with no rows: its columns in order, each of its kind's dtype."""
        import pandas as pd

        return pd.DataFrame({name: pd.Series(dtype=dtype) for name, dtype in self.dtypes.items()})

    def frame(self, rows: list[dict]) -> pd.DataFrame:
        """The table of `rows` (dicts by column name), its columns in order and of their dtypes."""
        import pandas as pd

        return pd.DataFrame(rows, columns=list(self.schema)).astype(self.dtypes) if rows else self.empty()


EPISODES_TABLES = {"episodes": "episodes", "until-docked": "episodes_until_docked"}
"""The agent's episodes tables by their `fit-ort --episodes-table` name -> their name in TABLES."""

_STATES = Columns(STATE_COLUMNS, "float", "the nine observed states, raw units", "x_tilde ... psi_tilde")
_POSE = Columns(POSE_COLUMNS, "float", "pose in the harbour frame", "x, y, psi")
_ACTIONS = Columns(ACTION_COLUMNS, "float", "normalized actions in [-1, 1]", "f1 ... a2")
_SCORES = tuple(column(f"{split}_{score}", "float", f"{label} on the {split} split")
                for split in ("validation", "test") for score, label in (("mae", "MAE"), ("mse", "MSE"), ("r2", "R^2")))


def _scenario_columns() -> tuple[Columns, ...]:
    groups: list[Columns] = []
    for action in ACTION_COLUMNS:
        groups += [
            column(action, "float", f"the controller's {action} (NaN in the last state)"),
            column(f"agent_{action}", "float", f"the agent's {action} in the same state"),
            Columns(tuple(f"importance_{action}_{state}" for state in STATE_COLUMNS), "float",
                    f"feature importance of each state for {action} when a tree drives it (thesis eq. 2.29; "
                    "NaN where the agent drives it or the leaf is constant)", f"importance_{action}_<state>"),
        ]
    return tuple(groups)


_EPISODE_COLUMNS = (
    column("episode", "int", "episode number, 0..N-1"), column("t", "int", "second of the episode"),
    column("split", "str", "train, validation or test (whole episodes)"), _POSE, _STATES,
    Columns(ACTION_COLUMNS, "float", "the agent's deterministic action, normalized", "f1 ... a2"),
    column("collided", "bool", "the episode ended in a collision"),
    column("docked", "bool", "the episode ended docked (distance < 5 m, heading < 5 deg, speed < 0.1 m/s)"),
)
_ORT_LOG_COLUMNS = (
    column("action", "str", "the action imitated"), column("depth", "int", "maximum depth"),
    column("regression_lambda", "float", "lasso weight of the leaves"),
    column("cp", "float", "complexity parameter tuned on the validation split"),
    column("restarts", "int", "local-search restarts"),
    column("winning_restart", "int", "the restart the tree comes from (0: the plain greedy start)"),
    column("n_leaves", "int", "leaves of the tree"),
    column("training_objective", "float", "objective on the training split"), *_SCORES,
    column("test_r2_unbounded", "float", "test R^2 of the same tree without the clip of its predictions to the "
           "training range of the action (as the thesis' trees predicted)"),
    column("fit_seconds", "float", "time of the fit (s)"),
    column("chosen", "bool", "best validation R^2 of its depth"),
)


def _dagger_columns() -> tuple[Columns, ...]:
    per_action = tuple(
        Columns(tuple(f"test_{score}_{action}" for action in ACTION_COLUMNS), "float",
                f"{label} of each action's tree on the test split of `collect` (the same rows in every iteration)",
                f"test_{score}_f1 ... test_{score}_a2")
        for score, label in (("mae", "MAE"), ("mse", "MSE"), ("r2", "R^2")))
    return (
        column("iteration", "int", "0: plain imitation of the collected episodes; i >= 1: after i aggregations"),
        column("expert_probability", "float", "probability that the agent acted at a vessel-step of the iteration's "
                                              "new episodes (beta^i; 0 at iteration 0, which adds none)"),
        Columns(("rows", "train_rows", "validation_rows"), "int", "rows of the aggregate in all and in the train and "
                "validation splits the trees were fitted and tuned on", "rows, train_rows, validation_rows"),
        column("episodes_in_aggregate", "int", "episodes in the aggregate"),
        Columns(("new_episodes", "new_rows"), "int", "episodes and rows the iteration added (0 at iteration 0)"),
        column("expert_share", "float", "share of the new rows in which the agent acted (NaN at iteration 0)"),
        Columns(("mixture_collisions", "mixture_docked"), "int",
                "new episodes of the mixture policy that collided, that ended docked"),
        Columns(("adversarial_rollouts", "adversarial_failures", "adversarial_basins"), "int",
                "with `--adversarial`: rollouts of the iteration's failure search of the trees, the failing starts and "
                "basins it found (0 without)", "adversarial_rollouts, adversarial_failures, adversarial_basins"),
        *per_action,
        Columns(tuple(f"n_leaves_{action}" for action in ACTION_COLUMNS), "int", "leaves of each action's tree",
                "n_leaves_f1 ... n_leaves_a2"),
        column("episodes", "int", "closed-loop validation starts sailed by the five trees (the same every iteration)"),
        column("collisions", "int", "of them, episodes that hit land"),
        Columns(("collision_rate", "collision_low", "collision_high"), "float", "collision rate and its 95 % Wilson interval"),
        column("docked", "int", "episodes that ended docked"),
        Columns(("docked_rate", "docked_low", "docked_high"), "float", "docked rate and its 95 % Wilson interval"),
        column("mean_time_to_dock", "float", "mean time to dock over the docked validation episodes (s; NaN if none)"),
        Columns(("failure_episodes", "failure_collisions", "failure_docked"), "int",
                "with `--adversarial`: the starts near failures on which every iteration is judged as well (those its "
                "failure searches drew, and as many drawn by a search of the last iteration's trees), and of them the "
                "episodes that hit land and that ended docked (0 without)",
                "failure_episodes, failure_collisions, failure_docked"),
        Columns(("rollout_seconds", "label_seconds", "weight_seconds", "fit_seconds", "validation_seconds"), "float",
                "wall time of the mixture rollout, the agent's labels, the state weights, the five fits and the "
                "closed-loop validation (s; NaN where the iteration had no such step)",
                "rollout_seconds ... validation_seconds"),
        column("kept", "bool", "the iteration whose trees were saved: fewest collisions, then most docked, then "
                               "shortest mean time to dock, then the earliest; with `--adversarial`, most docked over "
                               "the validation and the failure starts together, then fewest collisions over both, then "
                               "as without"),
    )


TABLES: dict[str, TableSpec] = {
    "episodes": TableSpec(
        "episodes.parquet", "dockxai collect",
        "One row per second in which the agent acted (the state of a collision has no action and no row). "
        "Provenance also records `samples_per_split` and the agent file's SHA-256 (`parameters.agent_sha256`). "
        "The start pose of an episode is its row `t == 0`.",
        _EPISODE_COLUMNS, unique=("episode", "t"), choices=(("split", SPLITS),),
    ),
    "episodes_until_docked": TableSpec(
        "episodes_until_docked.parquet", "dockxai collect --until-docked",
        "The same episodes as `episodes.parquet` would hold for the same options, each cut where the docking "
        "criterion first holds (the thesis' heuristic of section 5.1): an episode that docks at second T has rows "
        "t = 0..T-1, the docked state at T has none; `docked` is True for it. Episodes that never dock run the "
        "full `--seconds`. Fit plain imitation on it with `dockxai fit-ort --episodes-table until-docked`.",
        _EPISODE_COLUMNS, unique=("episode", "t"), choices=(("split", SPLITS),),
    ),
    "dagger_episodes": TableSpec(
        "dagger/{model}_{depth}_episodes.parquet", "dockxai dagger --model {model} --depth {depth}",
        "The DAgger aggregate: the collected episodes (source `agent`) and the episodes every iteration added "
        "(source `iteration i`), each of its states labelled with the agent's deterministic action. New episodes go "
        "to train or validation whole; the test split stays the collected one. Provenance also records the agent's "
        "closed-loop rates on the validation starts (`agent_validation`).",
        (*_EPISODE_COLUMNS[:-2],
         column("collided", "bool", "the episode ended in a collision (for new episodes: under the mixture policy)"),
         column("docked", "bool", "the episode ended docked (for new episodes: under the mixture policy)"),
         column("source", "str", "`agent` (the collected episodes) or `iteration i`"),
         column("expert_acted", "bool", "the agent drove this second (always True for source `agent`)"),
         column("failure_start", "bool", "with `--adversarial`: the episode started near a failure that its iteration's "
                                         "search found (False for every other episode)"),
         column("raw_weight", "float", "the state's raw importance under `--weighting` (criticality or proximity); "
                                       "NaN with `--weighting none`")),
    ),
    "dagger_metrics": TableSpec(
        "metrics/dagger_{model}_{depth}.parquet", "dockxai dagger --model {model} --depth {depth}",
        "One row per DAgger iteration; the kept iteration's trees are `models/dagger-<model>/<action>/depth_<d>.json`.",
        _dagger_columns(),
    ),
    "simulate_trace": TableSpec(
        "simulate/trace.parquet", "dockxai simulate",
        "One episode from one pose, one row per second; the last row is the final state (no action). "
        "Plots beside it: `trajectory.png`, `actions.png`, `states.png`.",
        (column("t", "int", "second of the episode"), _POSE, _STATES, _ACTIONS,
         Columns(("f1_kN", "f2_kN", "f3_kN", "a1_rad", "a2_rad"), "float", "the actions in physical units",
                 "f1_kN ... a2_rad"),
         column("reward", "float", "reward of the step into this state (NaN at t = 0)")),
    ),
    "simulate_episodes": TableSpec(
        "simulate/episodes.parquet", "dockxai simulate --episodes N",
        "One row per random start.",
        (column("episode", "int", "episode number"),
         Columns(("x0", "y0", "psi0", "u0"), "float", "start pose (m, m, rad) and surge speed (m/s)"),
         column("collided", "bool", "the hull touched land"), column("docked", "bool", "the episode ended docked"),
         column("time_to_dock", "float", "second from which the vessel stayed docked to the end (NaN if it did not)"),
         column("least_d_obs", "float", "least distance to the shore (m)")),
    ),
    "training_log": TableSpec(
        "agent/training_log.parquet", "dockxai train-agent",
        "One row per evaluation of `dockxai train-agent`, after each training chunk (written by `dockxai.agent.train`).",
        (column("phase", "str", "learning phase"), column("fraction", "float", "fraction of the phase's start region"),
         Columns(("total_steps", "phase_steps"), "int", "environment steps in all and in this phase"),
         column("wall_seconds", "float", "training time so far (s)"),
         column("steps_per_second", "float", "training speed over the last chunk"),
         Columns(("learning_rate", "clip_range"), "float", "PPO's learning rate and clip range in the chunk"),
         column("log_std", "float", "mean log standard deviation of the exploration noise"),
         column("train_return", "float", "mean return of the training episodes"),
         Columns(("train_collided", "train_docked"), "float", "rates over the training episodes"),
         column("eval_episodes", "float", "fixed starts of the current region the deterministic policy sailed"),
         Columns(("eval_docked", "eval_docked_low", "eval_docked_high", "eval_collided", "eval_collided_low",
                  "eval_collided_high"), "float", "its docked and collision rates with 95 % Wilson bounds",
                 "eval_docked, eval_docked_low/high, eval_collided, eval_collided_low/high"),
         column("val_episodes", "float", "validation starts sailed (NaN unless validation is on)"),
         Columns(("val_docked", "val_docked_low", "val_docked_high", "val_collided", "val_collided_low",
                  "val_collided_high"), "float", "the same on the validation starts (NaN unless validation is on)",
                 "val_docked, val_docked_low/high, val_collided, val_collided_low/high"),
         column("promoted", "bool", "the promotion rule held"),
         column("event", "str", "`widened`, `phase done`, `promoted` or empty"),
         column("selected", "bool", "this policy became the one to export")),
    ),
    "lmt_metrics": TableSpec(
        "metrics/lmt.parquet", "dockxai fit-lmt",
        "`all` pools the five actions: MAE and MSE over every entry, R^2 as 1 - total squared error / total variance.",
        (column("model", "str", "`lmt`"), column("action", "str", "f1 ... a2, or `all`"),
         column("split", "str", "validation or test"),
         Columns(("mae", "mse", "r2"), "float", "regression scores of the split"),
         column("n_leaves", "int", "leaves of the tree"), column("max_depth", "int", "depth of the deepest leaf"),
         column("fit_seconds", "float", "time to grow the tree (s)")),
    ),
    "ort_log": TableSpec(
        "metrics/ort_{action}.parquet", "dockxai fit-ort --action {action}",
        "The ORT search log of one action: one row per (depth, lambda) fit; the chosen fit of each depth "
        "is saved as `models/ort/<action>/depth_<d>.json`.",
        _ORT_LOG_COLUMNS,
    ),
    "ort_untildocked_log": TableSpec(
        "metrics/ort-untildocked_{action}.parquet", "dockxai fit-ort --episodes-table until-docked --action {action}",
        "The same search log for the ORTs fitted on `episodes_until_docked.parquet`; the chosen fit of each depth "
        "is saved as `models/ort-untildocked/<action>/depth_<d>.json`.",
        _ORT_LOG_COLUMNS,
    ),
    "nnrt_metrics": TableSpec(
        "metrics/nnrt_{action}.parquet", "dockxai fit-nnrt --action {action}",
        "The NNRT fits of one action: one row per (depth, lambda) fit; the chosen fit of each depth is saved "
        "as `models/nnrt/<action>/depth_<d>.json`.",
        (column("action", "str", "the action imitated"), column("depth", "int", "depth"),
         column("regression_lambda", "float", "ridge weight of the leaves"), *_SCORES,
         column("fit_seconds", "float", "time of the fit (s)"), column("epochs", "int", "epochs run after annealing"),
         column("chosen", "bool", "best validation R^2 of its depth")),
    ),
    "sr_front": TableSpec(
        "metrics/sr_{action}.parquet", "dockxai fit-sr --action {action}",
        "The Pareto front of the symbolic regression of one action: one row per member, by increasing length, the "
        "best expression found at that length (each strictly better on the training split than every shorter one); "
        "each is saved as `models/sr/<action>/length_<L>.json`.",
        (column("action", "str", "the action imitated"),
         column("length", "int", "nodes of the expression (constants, variables, operators)"),
         column("depth", "int", "depth of the expression tree (0: a single constant or variable)"),
         column("infix", "str", "the expression, constants to 4 significant digits (exact in the model file)"),
         *(column(f"train_{score}", "float", f"{label} on the training split")
           for score, label in (("mae", "MAE"), ("mse", "MSE"), ("r2", "R^2"))), *_SCORES,
         column("best", "bool", "the shortest member within the tolerance of the highest validation R^2 (`sr:best`)"),
         column("fit_seconds", "float", "time of the action's whole search (s), the same on every row")),
    ),
    "nnrt_loss": TableSpec(
        "metrics/nnrt_{action}_loss.parquet", "dockxai fit-nnrt --action {action}",
        "Loss curves of every NNRT fit of one action (thesis Figure 4.22).",
        (column("depth", "int", "depth"), column("regression_lambda", "float", "ridge weight"),
         column("epoch", "int", "epoch, 0 before the first"),
         Columns(("train_loss", "validation_loss"), "float", "mean squared error on each split")),
    ),
    "closed_loop": TableSpec(
        "evaluation/closed_loop.parquet", "dockxai evaluate",
        "One row per configuration (`agent`, `lmt:f1` ... `lmt:all`, `ort:f3:8`, `nnrt:a1:2`, `sr:f3:14` (the formula "
        "of length 14 of f3's front), `ort:all:4` (the ORTs of one depth driving all five actions), `sr:all:best` (each "
        "action's `sr:best` formula driving it), `ort:all:chosen` (the five at the jointly chosen depths)); every "
        "configuration sails the agent's evaluation starts, so each difference to the agent is paired.",
        (column("configuration", "str", "who drives"), column("kind", "str", "model kinds driving, `+`-joined, or `agent`"),
         column("replaced", "str", "replaced actions: none, all or e.g. f3"),
         column("depth", "int", "depth of the trees (length of the formulas) when they share one, else -1"),
         column("episodes", "int", "starts sailed"), column("collisions", "int", "episodes that hit land"),
         Columns(("collision_rate", "collision_low", "collision_high"), "float", "collision rate and its 95 % Wilson interval"),
         column("dockings", "int", "episodes that ended docked"),
         Columns(("docked_rate", "docked_low", "docked_high"), "float", "docked rate and its 95 % Wilson interval"),
         Columns(("mean_time_to_dock", "median_time_to_dock"), "float", "over the docked episodes (s)"),
         column("least_d_obs", "float", "least distance to the shore over all episodes (m)"),
         column("mean_least_d_obs", "float", "mean over episodes of each one's least distance to the shore (m)"),
         Columns(("collision_diff", "collision_diff_low", "collision_diff_high"), "float",
                 "collision rate minus the agent's on the same starts, with Newcombe's paired 95 % interval"),
         Columns(("docked_diff", "docked_diff_low", "docked_diff_high"), "float",
                 "docked rate minus the agent's, with its paired 95 % interval"),
         column("passes", "bool", "as safe as the agent: collision_diff_high <= the collision margin and "
                                  "docked_diff_low >= minus the docked margin"),
         column("look", "int", "the look (1-based) of the sequential test at which `passes` was decided; the last "
                               "look when the configuration sailed every start (dockxai.evaluation.sequential)"),
         column("stopped_early", "bool", "the verdict was reached before the last look, on `episodes` starts only")),
    ),
    "outcomes": TableSpec(
        "evaluation/outcomes.parquet", "dockxai evaluate",
        "One row per configuration and evaluation start: the paired outcomes behind `closed_loop.parquet`.",
        (column("configuration", "str", "who drives"), column("episode", "int", "start, the same for every configuration"),
         Columns(("collided", "docked"), "bool", "the episode hit land / ended docked"),
         column("time_to_dock", "float", "second from which the vessel stayed docked to the end (NaN if it did not)"),
         column("least_d_obs", "float", "least distance to the shore over the episode (m)")),
    ),
    "chosen_depths": TableSpec(
        "evaluation/chosen_depths.parquet", "dockxai evaluate",
        "Per action, the ORT depth of the five-tree controller, chosen on validation starts: the shallowest depth whose "
        "single replacement passes the paired test (`single_depth`), then one-action moves until the five pass together; "
        "the set must then pass on confirmation starts too, else the shallowest uniform depth that passes there is taken.",
        (column("action", "str", "action"), column("depth", "int", "chosen depth for the five-tree controller"),
         column("single_depth", "int", "the per-action start of the joint search"),
         Columns(("single_collision_rate", "single_docked_rate"), "float",
                 "rates of that depth replacing its action alone, on the validation starts"),
         column("joint_passed", "bool", "the chosen five passed the paired test on the confirmation starts"),
         column("validation_episodes", "int", "validation starts sailed"),
         column("fitted_depths", "str", "comma list of the fitted depths")),
    ),
    "depth_search": TableSpec(
        "evaluation/depth_search.parquet", "dockxai evaluate",
        "Every five-ORT depth set sailed by the joint depth search on the validation starts: round 0 is the "
        "per-action start, each later round tries every one-action move and accepts the best if it improves; the "
        "last round's rows (action `confirm`) are the confirmation starts: the searched set, and the uniform depths "
        "if it failed there, the chosen one `accepted`.",
        (column("round", "int", "search round"),
         column("action", "str", "the action moved (empty in round 0; `confirm` on the confirmation starts)"),
         column("depth", "int", "its new depth (-1 in round 0 and on the confirmation starts)"),
         Columns(tuple(f"depth_{a}" for a in ACTION_COLUMNS), "int", "the depth of each action's tree in the set",
                 "depth_f1 ... depth_a2"),
         column("episodes", "int", "validation (or confirmation) starts"),
         Columns(("collisions", "dockings"), "int", "episodes"),
         Columns(("collision_diff", "collision_diff_low", "collision_diff_high", "docked_diff", "docked_diff_low",
                  "docked_diff_high"), "float", "paired differences to the agent with 95 % intervals",
                 "collision_diff, _low, _high, docked_diff, _low, _high"),
         column("passes", "bool", "the set passed the paired test"),
         column("accepted", "bool", "the search moved to this set")),
    ),
    "offline": TableSpec(
        "evaluation/offline.parquet", "dockxai evaluate",
        "Scores on the test split of every model (as a controller applies it: clipped to [-1, 1], a formula's "
        "non-finite value as 0), and over all actions of the LMT, the five chosen ORTs and the five `sr:best` formulas.",
        (column("model", "str", "a model kind (lmt, ort, nnrt, sr, ...), `ort-five` (the five chosen ORTs) or `sr-best` "
                                "(the five `sr:best` formulas)"),
         column("action", "str", "action, or `all`"),
         column("depth", "int", "depth (length for sr), -1 where none"),
         Columns(("mae", "mse", "r2"), "float", "test-split scores")),
    ),
    "scenarios": TableSpec(
        "evaluation/scenarios.parquet", "dockxai evaluate",
        "Per traced configuration and second, from the thesis' Table 4.1 pose.",
        (column("configuration", "str", "who drives"), column("t", "int", "second"), _POSE, _STATES,
         *_scenario_columns(), column("collided", "bool", "the episode hit land"),
         column("docked", "bool", "the episode ended docked")),
    ),
}
"""Every table of the data directory by name, in the order of docs/schemas.md."""

_START = Columns(("x", "y", "psi", "u"), "float", "start pose (m, m, rad) and surge speed (m/s); v = r = 0")
_SCORE = column("score", "float", "robustness score: negative exactly when the episode failed")
_CLEARANCE = column("clearance", "float", "least clearance to land over the episode, in clearance tolerances")
_FAILED = column("failed", "bool", "collision, or (failure `any`) not docked at the end")
_COLLIDED = column("collided", "bool", "the hull touched land")
_DOCKED = column("docked", "bool", "the episode ended docked")
_UNIT_POINT = Columns(("z0", "z1", "z2", "z3"), "float", "the start as a point of the unit cube (along, off, heading, surge)")

_FALSIFY_TABLES: dict[str, TableSpec] = {
    "falsify_rollouts": TableSpec(
        "falsify/{controller}.parquet", "dockxai falsify {controller}",
        "One row per rollout of the search (and of `--estimate`), in the order they were sailed.",
        (column("rollout", "int", "rollout number"), column("step", "int", "batch it was sailed in (one rollout each)"),
         column("phase", "str", "what proposed it: design, explore, cmaes, bridge or estimate"),
         column("run", "int", "CMA-ES run (bridge: the run after which it was checked); -1 for Sobol and estimate draws"),
         _START,
         _SCORE,
         _CLEARANCE,
         column("docking", "float", "docking term of the final state (1 - error in tolerances; -ln error past 1)"),
         _FAILED,
         _COLLIDED, _DOCKED,
         column("basin", "int", "failure basin, -1 for a passing start (estimate draws: the basin within its radius)"),
         column("weight", "float", "importance weight p / q of an estimate draw; NaN for the search's rollouts"),
         _UNIT_POINT),
        unique=("rollout",), choices=(("phase", ("design", "explore", "cmaes", "bridge", "estimate")),),
    ),
    "falsify_summary": TableSpec(
        "falsify/{controller}_summary.parquet", "dockxai falsify {controller}",
        "One row: what the search found, the estimate and the safety map (NaN or -1 where not asked for).",
        (column("controller", "str", "the controller, as `--replace` names it (`agent` alone: the agent)"),
         column("phase", "str", "learning phase of the start box"), column("widen", "float", "factor of the box"),
         column("failure", "str", "`any` or `collision`"), column("seconds", "int", "episode length (s)"),
         Columns(("budget", "rollouts"), "int", "rollouts allowed and sailed by the search"),
         Columns(("failures", "basins"), "int", "failing rollouts of the search and their basins"),
         column("least_score", "float", "the least score found"),
         column("first_failure", "int", "rollouts up to and including the first failing one; -1 for none"),
         Columns(("estimate_rollouts", "estimate_failures"), "int", "importance-sampling draws and failing ones"),
         Columns(("failure_probability", "probability_low", "probability_high", "probability_error"), "float",
                 "P(failure) over the start distribution, its 95 % interval and standard error"),
         column("map_cells", "int", "safety-map cells (0: no map)"),
         Columns(("map_failure_rate", "map_agent_failure_rate"), "float", "share of cells failing for each"),
         Columns(("map_controller_only", "map_agent_only"), "int", "cells failing for one of the two only"),
         Columns(("map_diff", "map_diff_low", "map_diff_high"), "float",
                 "paired difference of the grid's failure rates (controller - agent), Newcombe 95 %"),
         Columns(("uniform_rollouts", "uniform_failures", "uniform_basins"), "int",
                 "`--baseline uniform`: uniform random starts sailed (as many as the search; 0: no baseline), the "
                 "failing ones and their basins"),
         column("uniform_least_score", "float", "the baseline's least score (NaN: no baseline)"),
         column("uniform_first_failure", "int", "the baseline's rollouts up to and including its first failing one; -1 "
                                                "for none")),
    ),
    "falsify_uniform": TableSpec(
        "falsify/{controller}_uniform.parquet", "dockxai falsify {controller} --baseline uniform",
        "The baseline: one row per uniform random start (as many as the search sailed), on the search's score.",
        (column("rollout", "int", "rollout number"), column("step", "int", "batch it was sailed in"),
         column("phase", "str", "random"), column("run", "int", "-1"), _START,
         _SCORE,
         _CLEARANCE,
         column("docking", "float", "docking term of the final state"),
         _FAILED,
         _COLLIDED, _DOCKED,
         column("basin", "int", "failure basin of the baseline's own failures (the search's clustering), -1 passing"),
         _UNIT_POINT),
        unique=("rollout",), choices=(("phase", ("random",)),),
    ),
    "falsify_basins": TableSpec(
        "falsify/{controller}_basins.parquet", "dockxai falsify {controller}",
        "One row per failure basin: its representative (lowest-scoring) failing start.",
        (column("basin", "int", "basin number"), column("rollout", "int", "the representative's rollout"), _START,
         column("score", "float", "its score"), column("collided", "bool", "it collided"),
         column("members", "int", "failing rollouts of the search in the basin"),
         column("t_gap", "int", "second where the controller's action differs most from the agent's on the same state"),
         column("gap", "float", "that largest difference (normalized action units; 0 for the agent)"),
         column("divergence_t", "int", "first second where the controller departs most from the agent: the largest "
                                       "difference of an action as a share of its actuator's range (clipped); -1 "
                                       "where they never differ or without the agent's actions"),
         column("divergence", "float", "that share (0: the same command, 1: one end of the range against the other)"),
         column("divergence_action", "str", "the action of that share (empty without the agent's actions)")),
        unique=("basin",),
    ),
    "falsify_traces": TableSpec(
        "falsify/{controller}_traces.parquet", "dockxai falsify {controller}",
        "Each basin representative's episode, one row per second (the last row: the final state, no action).",
        (column("basin", "int", "basin number"), column("t", "int", "second"),
         Columns(POSE_COLUMNS, "float", "pose in the harbour frame", "x, y, psi"),
         Columns(STATE_COLUMNS, "float", "the nine observed states, raw units", "x_tilde ... psi_tilde"),
         Columns(ACTION_COLUMNS, "float", "the controller's normalized actions", "f1 ... a2"),
         Columns(tuple(f"agent_{a}" for a in ACTION_COLUMNS), "float", "the agent's actions on the same state",
                 "agent_f1 ... agent_a2"),
         column("action_gap", "float", "largest |controller - agent| over the five actions"),
         column("divergence", "float", "largest difference of the five actions as a share of its actuator's range "
                                       "(after the clip)")),
        unique=("basin", "t"),
    ),
    "falsify_map": TableSpec(
        "falsify/{controller}_map.parquet", "dockxai falsify {controller} --safety-map",
        "One row per feasible cell of the safety map's grid: the agent's and the controller's outcomes.",
        (column("cell", "int", "cell number"),
         Columns(("i_along", "i_off", "i_heading", "i_surge"), "int", "grid indices"), _START,
         Columns(("agent_score",), "float", "the agent's score"),
         Columns(("agent_failed", "agent_collided", "agent_docked"), "bool", "the agent's outcome"),
         column("score", "float", "the controller's score"),
         Columns(("failed", "collided", "docked"), "bool", "the controller's outcome"),
         Columns(("controller_only", "agent_only"), "bool", "fails for one of the two only")),
        unique=("cell",),
    ),
}
TABLES.update(_FALSIFY_TABLES)

_PAIRED_COLUMNS = (
    column("episodes", "int", "starts sailed, the same for the agent (paired)"),
    column("collisions", "int", "episodes that hit land"),
    Columns(("collision_rate", "collision_low", "collision_high"), "float", "collision rate and its 95 % Wilson interval"),
    column("dockings", "int", "episodes that ended docked"),
    Columns(("docked_rate", "docked_low", "docked_high"), "float", "docked rate and its 95 % Wilson interval"),
    Columns(("agent_collision_rate", "agent_docked_rate"), "float", "the agent's rates on the same starts"),
    Columns(("collision_diff", "collision_diff_low", "collision_diff_high"), "float",
            "collision rate minus the agent's on the same starts, with Newcombe's paired 95 % interval"),
    Columns(("docked_diff", "docked_diff_low", "docked_diff_high"), "float",
            "docked rate minus the agent's, with its paired 95 % interval"),
    Columns(("collision_margin", "docked_margin"), "float", "the margins of the paired test (--collision-margin, "
            "--docked-margin; fractions of episodes)"),
    column("passes", "bool", "as safe as the agent: collision_diff_high <= collision_margin and "
                             "docked_diff_low >= -docked_margin"),
)

TABLES.update({
    "distill_front": TableSpec(
        "distill/front.parquet", "dockxai distill",
        "The size-safety front of `dockxai distill`: one row per candidate (five DAgger-trained trees of one learner, "
        "depth and leaf sparsity, or five formulas of one length), sailed on the sweep's validation starts paired with "
        "the agent. Its models are `models/distill/<action>/candidate_<n>.json`. Provenance also records the agent's "
        "size (`agent_size`) and the sweep's settings.",
        (column("controller", "str", "the controller as `simulate --replace` and `export` take it (`all=distill:<n>`)"),
         column("candidate", "int", "the candidate's number n (dockxai.distillation.candidates: it encodes the "
                                    "settings below)"),
         column("learner", "str", "ort, lmt or sr"),
         Columns(("depth", "leaf_features"), "int", "depth of the trees and states each leaf may use (9: all); -1 "
                 "for formulas", "depth, leaf_features"),
         column("length", "int", "longest formula in nodes; -1 for trees"),
         column("size", "int", "numbers of the five models together (dockxai.evaluation.size)"),
         column("kept_iteration", "int", "the DAgger iteration whose models were kept"),
         *_PAIRED_COLUMNS,
         column("chosen", "bool", "the smallest passing candidate (ties: lower collision_diff_high, then higher "
                                  "docked_diff_low, then the earlier row); no row when none passes"),
         column("on_front", "bool", "Pareto-optimal in size against collision_diff: no other candidate is at most as "
                                    "large and at most as collision-prone, and better in one"),
         column("dagger_seconds", "float", "wall time of the candidate's DAgger run (s)")),
        unique=("candidate",), choices=(("learner", ("ort", "lmt", "sr")),),
    ),
    "distill_confirmation": TableSpec(
        "distill/confirmation.parquet", "dockxai distill",
        "The chosen candidate of `distill/front.parquet` sailed again on `--confirm-episodes` starts of a seed stream "
        "of their own (neither DAgger's nor the sweep's validation starts), paired with the agent; no row when no "
        "candidate passed.",
        (column("controller", "str", "the chosen controller (`all=distill:<n>`)"),
         column("candidate", "int", "its number"), column("size", "int", "its size"), *_PAIRED_COLUMNS),
    ),
})

OTHER_FILES: tuple[tuple[str, str, str], ...] = (
    ("models/lmt.json", "dockxai fit-lmt", "the LMT (one tree for all five actions); see models.md"),
    ("models/<kind>/<action>/depth_<d>.json", "dockxai fit-ort / fit-nnrt / dagger",
     "the chosen tree of each depth for one action (kinds `ort`, `ort-untildocked`, `nnrt`, `dagger-ort`, "
     "`dagger-lmt`); see models.md"),
    ("models/sr/<action>/length_<L>.json", "dockxai fit-sr",
     "each formula of the action's symbolic-regression front (kind `sr`); see models.md"),
    ("models/dagger-sr/<action>/length_<L>.json", "dockxai dagger --model sr",
     "the kept DAgger formula of the action, at most L nodes (kind `dagger-sr`); see models.md"),
    ("models/distill/<action>/candidate_<n>.json", "dockxai distill",
     "candidate n of the size sweep, a tree or a formula (kind `distill`; n encodes its settings); see models.md"),
    ("distill/checkpoint/", "dockxai distill",
     "the finished candidates of a running `distill` (outcomes on the validation starts and details; removed when "
     "it ends): a rerun with the same options and inputs trains only the others"),
    ("dagger/<model>_<d>_checkpoint/", "dockxai dagger",
     "the finished iterations of a running `dagger` (rows, table row and trees of each; removed when it ends): "
     "a rerun with the same options and inputs resumes after the last finished iteration"),
    ("simulate/trajectory.png, actions.png, states.png", "dockxai simulate", "plots of the one-pose episode"),
    ("agent/agent.pt, checkpoint files", "dockxai train-agent", "the trained agent (weights only; see models.md)"),
    ("report/index.html, report/report.md, report/*.png", "dockxai report", "the report and its figures"),
    (".locks/", "every command but explain", "the data directory's locks (`<resource>.lock`, kept) and who holds them "
     "(`<pid>.json`, removed when the command ends); see faults.md"),
)
"""Files that are not tables: (path, command, what it is), for docs/schemas.md."""
