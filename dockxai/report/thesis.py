"""Reference results of the thesis (J. Løver, NTNU 2021), for side-by-side tables.

They come from the thesis' own agent and data: a reference, not a target to match digit by digit.
"""

from __future__ import annotations

from dockxai import ACTION_COLUMNS, STATE_COLUMNS

THESIS_EPISODES = 100
"""Episodes behind each closed-loop rate of the thesis (its Tables 4.2, 4.4 and 4.10)."""

DATASET_SPLIT = {"train": (193662, 0.7990), "validation": (11947, 0.0493), "test": (36775, 0.1517)}
"""Table 3.3: samples and fraction per split (242,384 samples in all)."""

LMT_R2 = {"f1": 0.9255, "f2": 0.8967, "f3": 0.8304, "a1": 0.7025, "a2": 0.7228, "all": 0.8156}
"""Table 4.2: test R^2 of the LMT per action ("all": their mean)."""
LMT_FAILURE = {"f1": 0.13, "f2": 0.08, "f3": 0.08, "a1": 0.09, "a2": 0.07, "all": 0.12}
"""Table 4.2: collision ("failure") rate when the LMT replaces the action, over 100 episodes."""

ORT_R2 = {
    "f3": (0.8742, 0.9151, 0.9454, 0.9667, 0.9677, 0.9798, 0.9794, 0.9849, 0.9778, 0.9680),
    "f1": (0.8509, 0.9209, 0.9631, 0.9711, 0.9843, 0.9861, 0.9850, 0.9887, 0.9869, 0.9863),
    "f2": (0.7923, 0.8960, 0.9322, 0.9526, 0.9690, 0.9740, 0.9816, 0.8567, 0.9744, 0.9817),
    "a1": (0.6673, 0.7404, 0.8144, 0.8626, 0.9000, 0.9222, 0.9442, 0.9318, 0.9637, 0.9438),
    "a2": (0.4771, 0.6214, 0.7350, 0.8282, 0.9060, 0.9255, 0.9054, 0.9449, 0.9532, 0.9444),
}
"""Tables 4.4-4.8: test R^2 of the best ORT per depth 1..10."""
ORT_F3_FAILURE = (1.00, 0.48, 0.37, 0.16, 0.10, 0.10, 0.09, 0.03, 0.09, 0.03)
"""Table 4.4: collision rate when the ORT of depth 1..10 replaces f3."""

CHOSEN_DEPTHS = {"f1": 8, "f2": 10, "f3": 8, "a1": 9, "a2": 10}
"""Table 4.9: the depths of the five ORTs that replaced the whole agent."""

SUMMARY = {
    "agent": {"failure": 0.02},
    "lmt": {"mae": 0.1187, "mse": 0.0473, "r2": 0.7703, "failure": 0.12},
    "five ORTs": {"mae": 0.0427, "mse": 0.0139, "r2": 0.9243, "failure": 0.10},
}
"""Table 4.10: pooled test metrics and collision rate of each controller."""

NNRT_F3 = {"r2": 0.7547, "mae": 0.1476}
"""Section 4.4: the best NNRT for f3 (it did not converge)."""

LMT_LEAVES = 681
"""Section 3.4.1: leaves of the thesis' LMT, one tree whose leaves predict all five actions."""


def _tree_size(splits: int, leaves: int, outputs: int = 1) -> int:
    """The size measure of `dockxai.evaluation.size` for a tree whose every leaf holds, per output,
    an intercept and a coefficient of each state: 2 per split, (1 + states) per leaf and output."""
    return 2 * splits + leaves * outputs * (1 + len(STATE_COLUMNS))


def front_points() -> list[dict]:
    """The thesis' two controllers of the whole agent as points of the size-safety figure: size,
    and the collision rate minus its agent's (Table 4.10) with Newcombe's interval for independent
    samples of THESIS_EPISODES episodes each (its controllers and its agent did not sail paired starts).

    The LMT's size assumes dense leaves (the thesis reports its leaves, not their nonzero
    coefficients); the five ORTs' size is a bound: full trees of the Table 4.9 depths with dense
    leaves (its leaves may be fewer, Table 4.3 shows a zero coefficient).
    """
    from dockxai.evaluation.metrics import independent_difference_interval

    agent = round(SUMMARY["agent"]["failure"] * THESIS_EPISODES)
    sizes = {"thesis LMT": _tree_size(LMT_LEAVES - 1, LMT_LEAVES, outputs=len(ACTION_COLUMNS)),
             "thesis five ORTs (size at most)": sum(_tree_size(2 ** d - 1, 2 ** d) for d in CHOSEN_DEPTHS.values())}
    points = []
    for (name, size), controller in zip(sizes.items(), ("lmt", "five ORTs")):
        collisions = round(SUMMARY[controller]["failure"] * THESIS_EPISODES)
        diff, low, high = independent_difference_interval(collisions, THESIS_EPISODES, agent, THESIS_EPISODES)
        points.append({"name": name, "size": size, "diff": diff, "low": low, "high": high, "note": name})
    return points
