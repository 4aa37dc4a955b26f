"""Optimal regression trees with lasso leaves (ORT-L, Bertsimas & Dunn) found by local search.

The tree minimizes, over univariate splits of depth at most `max_depth`,

    SSE / L_hat + regression_lambda * sum over leaves ||coef_leaf||_1 + cp * (number of splits)

with L_hat the SSE of predicting the training mean and one lasso model per leaf, intercept
unpenalized. The penalized coefficients are those of the features scaled to unit training
variance (glmnet's default; the thesis names glmnet's algorithm for the leaf fits): a penalty on
raw coefficients would depend on the units, and punish a coefficient on r (rad/s, spread 0.02)
20 000 times more than one on x_tilde (m, spread 400). Splits and the fitted tree are in raw units.

Each restart grows a greedy tree (restart 0 on all features, the others choosing each split among
a random subset of them) and then runs LOCALSEARCH: it visits the nodes in random order and, at
each, OPTIMIZE_NODE_PARALLEL tries the best new split of the node (keeping its two subtrees),
replacing the node by its lower child and by its upper child; a move is kept only if an exact
refit of every leaf it touches lowers the objective. Passes repeat until no node can improve. A
node is tried again only once its rows or a leaf below it have changed (else its answer would be
the same).

Speed comes from binning: thresholds are quantile bin edges, and the Gram statistics of every
bin (see `dockxai.trees.lasso`) give, by cumulative sums, the statistics of both children of every
threshold at once. Splits of a leaf, and of a node whose children are leaves, are screened by a
lower bound of each child's lasso objective (from lasso duality, tight for small lambda); only
the candidates whose bound beats the best lasso value found so far get a lasso fit, so the best
split is exact. Splits of a node with deeper subtrees are screened with the subtrees' leaf
models held fixed (an upper bound of the refit objective), and the best candidate is refit
exactly, routing anew only the rows that change sides and refitting only the leaves they change.

With `cp="auto"` the complexity parameter is tuned as in the thesis: each restart searches with
cp = 0, its tree is cost-complexity pruned, every tree of every pruning sequence is scored on the
validation data, and the best tree is searched again from where it stands with the cp of its
pruning interval.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any, ClassVar

import numpy as np
from joblib import Parallel, delayed
from numba import njit
from sklearn.base import BaseEstimator, RegressorMixin, _fit_context
from sklearn.utils import check_random_state
from sklearn.utils._param_validation import Interval, StrOptions
from sklearn.utils.validation import check_is_fitted, validate_data

from dockxai.trees.binning import bin_thresholds
from dockxai.trees.export import payload_count, payload_estimator, payload_header, payload_names
from dockxai.trees.lasso import lasso_gram, lasso_lower_bound, least_squares_gram
from dockxai.trees.structure import LEAF, TreeArrays

MIN_IMPROVEMENT = 1e-10
"""A move must lower the objective by more than this to be accepted."""

NO_PARENT = -1
"""The parent of the root."""

_PAYLOAD_KEYS = ("params", "n_features_in", "feature_names_in", "n_outputs", "output_names", "cp", "objective", "tree")

# ---------------------------------------------------------------------------------------------
# Binning


def quantile_bin_edges(X: np.ndarray, max_bins: int) -> list[np.ndarray]:
    """Per feature, the increasing candidate thresholds (see `dockxai.trees.lmt.bin_thresholds`).
    A row goes left at threshold k when x <= edges[k], i.e. when its bin index is at most k."""
    return [bin_thresholds(column, max_bins) for column in np.asarray(X, dtype=np.float64).T]


def bin_features(X: np.ndarray, edges: list[np.ndarray]) -> np.ndarray:
    """(n, p) uint8 bin index of every value: the number of edges strictly below it."""
    binned = np.empty(X.shape, dtype=np.uint8)
    for feature, cuts in enumerate(edges):
        binned[:, feature] = np.searchsorted(cuts, X[:, feature], side="left")
    return binned


# ---------------------------------------------------------------------------------------------
# Compiled kernels. They read contiguous slices of a search's own copy of the data, kept ordered
# so that every node's rows are adjacent. Features are standardized: z = (x - mean) / scale.


@njit(cache=True)
def _gram_products(Xs, y, row, z, products):
    """Packed upper triangle (row by row) of z z^T for z = [1, Xs[row], y[row]]."""
    p = Xs.shape[1]
    z[0] = 1.0
    for j in range(p):
        z[1 + j] = Xs[row, j]
    z[p + 1] = y[row]
    k = 0
    for a in range(p + 2):
        for b in range(a, p + 2):
            products[k] = z[a] * z[b]
            k += 1


@njit(cache=True)
def _unpack(packed, gram):
    """Symmetric (m, m) Gram matrix from its packed upper triangle."""
    m = gram.shape[0]
    k = 0
    for a in range(m):
        for b in range(a, m):
            gram[a, b] = packed[k]
            gram[b, a] = packed[k]
            k += 1


@njit(cache=True)
def _centered_statistics(prefix, total, complement, xx, xy):
    """Centered X^T X (lower triangle) and X^T y, into xx and xy, of the rows whose packed Gram
    statistics are `prefix`, or `total - prefix` if `complement`; returns (n, centered y^T y)."""
    p = xy.size
    m = p + 2
    offset = np.empty(m, dtype=np.int64)  # packed position of entry (a, a)
    for a in range(m):
        offset[a] = a * m - a * (a - 1) // 2
    sign = -1.0 if complement else 1.0
    base = 1.0 if complement else 0.0

    def entry(a, b):  # a <= b
        k = offset[a] + b - a
        return base * total[k] + sign * prefix[k]

    n = entry(0, 0)
    for j in range(p):
        sum_j = entry(0, 1 + j)
        for k in range(j, p):
            xx[k, j] = entry(1 + j, 1 + k) - sum_j * entry(0, 1 + k) / n
        xy[j] = entry(1 + j, m - 1) - sum_j * entry(0, m - 1) / n
    return n, max(entry(m - 1, m - 1) - entry(0, m - 1) ** 2 / n, 0.0)


@njit(cache=True)
def _fit_leaf(gram, penalty_weights, baseline_sse, coef):
    """Lasso leaf (coef warm-started in place); returns (intercept, objective share, penalty)."""
    intercept, sse = lasso_gram(gram, 0.5 * baseline_sse * penalty_weights, coef)
    penalty = np.sum(penalty_weights * np.abs(coef))
    return intercept, sse / baseline_sse + penalty, penalty


@njit(cache=True)
def _bin_histogram(Xs, y, Xb, features, n_bins_max):
    """(len(features), n_bins_max, m(m+1)/2) packed Gram statistics of the rows in each bin."""
    m = Xs.shape[1] + 2
    n_pairs = m * (m + 1) // 2
    histogram = np.zeros((features.size, n_bins_max, n_pairs))
    z = np.empty(m)
    products = np.empty(n_pairs)
    for row in range(Xs.shape[0]):
        _gram_products(Xs, y, row, z, products)
        for f in range(features.size):
            target = histogram[f, Xb[row, features[f]]]
            for k in range(n_pairs):
                target[k] += products[k]
    return histogram


@njit(cache=True)
def _best_split(histogram, features, n_bins, min_leaf, penalty_weights, baseline_sse):
    """Best threshold for a leaf over the histogram's features, both children fresh lasso leaves.

    Returns (index into features, bin, objective of the two children), (-1, -1, inf) if no
    threshold leaves `min_leaf` rows on each side. Exact: candidates are tried in increasing
    order of a lower bound of their lasso objective (`lasso_lower_bound`) until the bound passes
    the best lasso value found.
    """
    n_selected, n_bins_max, _ = histogram.shape
    m = penalty_weights.size + 2
    for f in range(n_selected):
        for b in range(1, n_bins_max):
            histogram[f, b] += histogram[f, b - 1]
    total = histogram[0, n_bins_max - 1]
    thresholds = 0.5 * baseline_sse * penalty_weights
    left = np.empty((m, m))
    xx = np.empty((m - 2, m - 2))
    xy = np.empty(m - 2)
    bounds = np.full(n_selected * n_bins_max, np.inf)
    for f in range(n_selected):
        for b in range(n_bins[features[f]] - 1):
            n_left = histogram[f, b, 0]
            if n_left < min_leaf or total[0] - n_left < min_leaf:
                continue
            if b > 0 and n_left == histogram[f, b - 1, 0]:
                continue  # bin b is empty: the same partition as threshold b - 1
            bound = 0.0
            for side in range(2):
                n, yy = _centered_statistics(histogram[f, b], total, side == 1, xx, xy)
                bound += lasso_lower_bound(xx, xy, yy, n, thresholds)
            bounds[f * n_bins_max + b] = bound / baseline_sse
    coef = np.empty(m - 2)
    best, best_feature, best_bin = np.inf, -1, -1
    for candidate in np.argsort(bounds, kind="mergesort"):
        if bounds[candidate] >= best:
            break
        f, b = candidate // n_bins_max, candidate % n_bins_max
        objective = 0.0
        for side in range(2):
            if side == 0:
                _unpack(histogram[f, b], left)
            else:
                _unpack(total - histogram[f, b], left)
            least_squares_gram(left, coef)
            objective += _fit_leaf(left, penalty_weights, baseline_sse, coef)[1]
        if objective < best:
            best, best_feature, best_bin = objective, f, b
    return best_feature, best_bin, best


@njit(cache=True)
def _descend(node, row, children_left, children_right, feature, threshold_bin, Xb):
    """The leaf a row reaches from `node`."""
    while children_left[node] != LEAF:
        if Xb[row, feature[node]] <= threshold_bin[node]:
            node = children_left[node]
        else:
            node = children_right[node]
    return node


@njit(cache=True)
def _leaf_loss(node, row, intercept, coef, Xs, y):
    """Squared error of one row under one node's model."""
    prediction = intercept[node]
    for j in range(Xs.shape[1]):
        prediction += coef[node, j] * Xs[row, j]
    return (y[row] - prediction) ** 2


@njit(cache=True)
def _fixed_leaf_losses(node, children_left, children_right, feature, threshold_bin, intercept, coef,
                       slot, n_lower, n_upper, Xs, y, Xb, row_leaf, lower_end, n_bins, min_leaf):
    """SSE of every new split of an internal node that keeps its subtrees and their leaf models.

    Xs, y, Xb, row_leaf (the leaf of each) are the node's rows, those before `lower_end` in its
    lower subtree. Rows with bin <= b take the lower subtree, the others the upper one. Returns
    (sse (p, n_bins_max), inf where a leaf of either subtree would keep fewer than `min_leaf`
    rows; SSE of all rows through the lower subtree; SSE of all rows through the upper subtree).
    `slot` numbers the leaves of each subtree from 0.
    """
    p = Xs.shape[1]
    n_bins_max = np.max(n_bins)
    difference = np.zeros((p, n_bins_max))
    lower_counts = np.zeros((n_lower, p, n_bins_max), dtype=np.int32)
    upper_counts = np.zeros((n_upper, p, n_bins_max), dtype=np.int32)
    through_lower, through_upper = 0.0, 0.0
    for row in range(Xs.shape[0]):
        if row < lower_end:
            lower_leaf = row_leaf[row]
            upper_leaf = _descend(children_right[node], row, children_left, children_right, feature, threshold_bin, Xb)
        else:
            lower_leaf = _descend(children_left[node], row, children_left, children_right, feature, threshold_bin, Xb)
            upper_leaf = row_leaf[row]
        lower_loss = _leaf_loss(lower_leaf, row, intercept, coef, Xs, y)
        upper_loss = _leaf_loss(upper_leaf, row, intercept, coef, Xs, y)
        through_lower += lower_loss
        through_upper += upper_loss
        lower, upper = slot[lower_leaf], slot[upper_leaf]
        for f in range(p):
            b = Xb[row, f]
            difference[f, b] += lower_loss - upper_loss
            lower_counts[lower, f, b] += 1
            upper_counts[upper, f, b] += 1
    sse = np.full((p, n_bins_max), np.inf)
    lower_seen = np.empty(n_lower, dtype=np.int64)
    upper_left = np.empty(n_upper, dtype=np.int64)
    for f in range(p):
        lower_seen[:] = 0
        for leaf in range(n_upper):
            upper_left[leaf] = np.sum(upper_counts[leaf, f])
        cumulative = 0.0
        for b in range(n_bins[f] - 1):
            cumulative += difference[f, b]
            for leaf in range(n_lower):
                lower_seen[leaf] += lower_counts[leaf, f, b]
            for leaf in range(n_upper):
                upper_left[leaf] -= upper_counts[leaf, f, b]
            if lower_seen.min() >= min_leaf and upper_left.min() >= min_leaf:
                sse[f, b] = through_upper + cumulative
    return sse, through_lower, through_upper


@njit(cache=True)
def _route(root, children_left, children_right, feature, threshold_bin, slot, Xb, leaf_of_row):
    """leaf_of_row[i] = slot of the leaf that row i reaches from `root`."""
    for row in range(Xb.shape[0]):
        leaf_of_row[row] = slot[_descend(root, row, children_left, children_right, feature, threshold_bin, Xb)]


@njit(cache=True)
def _reroute(node, new_feature, new_bin, children_left, children_right, feature, threshold_bin, slot, n_slots,
             Xb, row_leaf, lower_end, leaf_of_row):
    """leaf_of_row[i] = slot of row i's leaf if internal `node` split on (new_feature, new_bin),
    its subtrees unchanged; returns which slots that changes. Arguments are as for
    `_fixed_leaf_losses`: only the rows that switch sides are routed anew."""
    changed = np.zeros(n_slots, dtype=np.bool_)
    for row in range(Xb.shape[0]):
        lower = Xb[row, new_feature] <= new_bin
        leaf = row_leaf[row]
        if lower != (row < lower_end):
            start = children_left[node] if lower else children_right[node]
            leaf = _descend(start, row, children_left, children_right, feature, threshold_bin, Xb)
            changed[slot[leaf]] = True
            changed[slot[row_leaf[row]]] = True
        leaf_of_row[row] = slot[leaf]
    return changed


@njit(cache=True)
def _slot_grams(Xs, y, leaf_of_row, wanted):
    """(n_slots, m(m+1)/2) packed Gram statistics of the rows of each slot marked in `wanted`."""
    m = Xs.shape[1] + 2
    n_pairs = m * (m + 1) // 2
    packed = np.zeros((wanted.size, n_pairs))
    z = np.empty(m)
    products = np.empty(n_pairs)
    for row in range(Xs.shape[0]):
        leaf = leaf_of_row[row]
        if wanted[leaf]:
            _gram_products(Xs, y, row, z, products)
            target = packed[leaf]
            for k in range(n_pairs):
                target[k] += products[k]
    return packed


@njit(cache=True)
def _fit_leaves(packed, refit, warm_coef, penalty_weights, baseline_sse, min_leaf, intercept, coef, objective, penalty):
    """Lasso model, from its packed Gram statistics, of every leaf (slot) marked in `refit`,
    written per slot (coef starts from warm_coef); the other slots keep what the out arrays hold.
    Returns the sum of all objective shares, inf if a refit leaf has fewer than min_leaf rows."""
    n_slots, m = packed.shape[0], penalty_weights.size + 2
    gram = np.empty((m, m))
    total = 0.0
    for leaf in range(n_slots):
        if refit[leaf]:
            if packed[leaf, 0] < min_leaf:
                return np.inf
            _unpack(packed[leaf], gram)
            coef[leaf] = warm_coef[leaf]
            intercept[leaf], objective[leaf], penalty[leaf] = _fit_leaf(gram, penalty_weights, baseline_sse, coef[leaf])
        total += objective[leaf]
    return total


@njit(cache=True)
def _group_rows(leaf_of_row, n_slots, Xs, y, Xb, rows):
    """Stable counting sort of the rows (Xs, y, Xb and rows, in place) by leaf slot; returns
    the number of rows of each slot."""
    counts = np.zeros(n_slots, dtype=np.int64)
    for leaf in leaf_of_row:
        counts[leaf] += 1
    position = np.zeros(n_slots, dtype=np.int64)
    for leaf in range(1, n_slots):
        position[leaf] = position[leaf - 1] + counts[leaf - 1]
    destination = np.empty(leaf_of_row.size, dtype=np.int64)
    for row in range(leaf_of_row.size):
        destination[row] = position[leaf_of_row[row]]
        position[leaf_of_row[row]] += 1
    Xs_old, y_old, Xb_old, rows_old = Xs.copy(), y.copy(), Xb.copy(), rows.copy()
    for row in range(leaf_of_row.size):
        to = destination[row]
        Xs[to] = Xs_old[row]
        y[to] = y_old[row]
        Xb[to] = Xb_old[row]
        rows[to] = rows_old[row]
    return counts


@njit(cache=True)
def _subtree_nodes(root, children_left, children_right):
    """Node ids of the subtree at `root`, breadth first (parents before children)."""
    order = [root]
    at = 0
    while at < len(order):
        node = order[at]
        if children_left[node] != LEAF:
            order.append(children_left[node])
            order.append(children_right[node])
        at += 1
    return np.array(order, dtype=np.int64)


@njit(cache=True)
def _subtree_leaves(root, children_left, children_right):
    """Leaves of the subtree at `root`, left to right."""
    leaves = []
    stack = [root]
    while len(stack) > 0:
        node = stack.pop()
        if children_left[node] == LEAF:
            leaves.append(node)
        else:
            stack.append(children_right[node])
            stack.append(children_left[node])
    return np.array(leaves, dtype=np.int64)


@njit(cache=True)
def _set_ranges(root, children_left, children_right, leaves, bounds, start, end):
    """Rows [bounds[k], bounds[k+1]) to the k-th leaf from the left, and to each internal node
    of the subtree at `root` the union of its children's."""
    for k in range(leaves.size):
        start[leaves[k]] = bounds[k]
        end[leaves[k]] = bounds[k + 1]
    nodes = _subtree_nodes(root, children_left, children_right)
    for k in range(nodes.size - 1, -1, -1):
        node = nodes[k]
        if children_left[node] != LEAF:
            start[node] = start[children_left[node]]
            end[node] = end[children_right[node]]


@njit(cache=True)
def _row_fingerprints(leaf_of_row, rows, n_slots):
    """(n_slots, 2) sums of the training row ids of each slot and of their squares (wrapping
    int64): equal fingerprints mean, for all practical purposes, the same set of rows."""
    fingerprint = np.zeros((n_slots, 2), dtype=np.int64)
    for position in range(rows.size):
        fingerprint[leaf_of_row[position], 0] += rows[position]
        fingerprint[leaf_of_row[position], 1] += rows[position] * rows[position]
    return fingerprint


@njit(cache=True)
def _mark_with_ancestors(nodes, parent, dirty):
    """Set dirty on the nodes and on every ancestor of theirs."""
    for node in nodes:
        while node != NO_PARENT:
            dirty[node] = True
            node = parent[node]


@njit(cache=True)
def _path_sse(root, children_left, children_right, feature, threshold_bin, intercept, coef, Xs, y, Xb, sse):
    """Add to sse[node], for every node on each row's path, the row's squared error under that
    node's model (internal nodes hold the model they would have as a leaf)."""
    for row in range(Xs.shape[0]):
        node = root
        while True:
            sse[node] += _leaf_loss(node, row, intercept, coef, Xs, y)
            if children_left[node] == LEAF:
                break
            if Xb[row, feature[node]] <= threshold_bin[node]:
                node = children_left[node]
            else:
                node = children_right[node]


# ---------------------------------------------------------------------------------------------
# The search


@dataclass(frozen=True)
class _Problem:
    """Training data and constants shared by every restart (standardized features, bins)."""

    Xs: np.ndarray  # (n, p) standardized features
    y: np.ndarray  # (n,)
    Xb: np.ndarray  # (n, p) uint8 bins
    n_bins: np.ndarray  # (p,) bins per feature
    penalty_weights: np.ndarray  # (p,) L1 weight of each standardized coefficient: regression_lambda
    baseline_sse: float
    max_depth: int
    min_leaf: int
    edges: list[np.ndarray]  # per feature, the raw threshold of each bin boundary
    mean: np.ndarray  # (p,) raw = Xs * scale + mean
    scale: np.ndarray  # (p,)

    def prepare(self, X: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(standardized X, y, bins) of other rows, e.g. validation data."""
        return np.ascontiguousarray((X - self.mean) / self.scale), np.ascontiguousarray(y), bin_features(X, self.edges)


@dataclass(frozen=True)
class _Structure:
    """Splits of a tree without leaf models, nodes numbered breadth first from the root 0."""

    children_left: np.ndarray
    children_right: np.ndarray
    feature: np.ndarray
    threshold_bin: np.ndarray

    def pruned(self, nodes: np.ndarray) -> _Structure:
        """The same tree with each of `nodes` turned into a leaf, renumbered."""
        left, right = self.children_left.copy(), self.children_right.copy()
        left[nodes], right[nodes] = LEAF, LEAF
        return _Structure.renumbered(_subtree_nodes(0, left, right), left, right, self.feature, self.threshold_bin)

    @staticmethod
    def renumbered(order: np.ndarray, left: np.ndarray, right: np.ndarray, feature: np.ndarray,
                   threshold_bin: np.ndarray) -> _Structure:
        """The nodes `order` (breadth first from the root) of pointer arrays, renumbered 0.."""
        index = np.full(left.size, -1, dtype=np.int64)
        index[order] = np.arange(order.size)
        internal = left[order] != LEAF
        return _Structure(
            children_left=np.where(internal, index[left[order]], LEAF),
            children_right=np.where(internal, index[right[order]], LEAF),
            feature=np.where(internal, feature[order], LEAF),
            threshold_bin=np.where(internal, threshold_bin[order], LEAF),
        )


@dataclass(frozen=True)
class _Refit:
    """Lasso models of the leaves of a subtree refit on a range of rows (not yet stored)."""

    root: int
    start: int
    end: int
    leaves: np.ndarray  # left to right; position = slot
    intercept: np.ndarray  # (n_leaves,)
    coef: np.ndarray  # (n_leaves, p)
    objective_share: np.ndarray  # (n_leaves,)
    penalty: np.ndarray  # (n_leaves,)
    share: float  # sum of objective_share, inf if a leaf would be smaller than min_samples_leaf


class _LocalSearch:
    """One tree under local search: pointer arrays with room to grow over a private copy of the
    training data, kept ordered so that every node owns the contiguous rows [start, end).

    Leaves hold their lasso model in standardized units.
    """

    def __init__(self, problem: _Problem, cp: float, random_state: int):
        self.problem = problem
        self.cp = cp
        self.rng = np.random.default_rng(random_state)
        self.Xs, self.y, self.Xb = problem.Xs.copy(), problem.y.copy(), problem.Xb.copy()
        n, p = self.Xs.shape
        self.rows = np.arange(n, dtype=np.int64)  # training row of each position
        self.row_leaf = np.empty(n, dtype=np.int64)  # leaf holding each row
        self.leaf_of_row = np.empty(n, dtype=np.int64)  # slot of each row's leaf in the last refit
        self.size = 0
        self._allocate(64, p)
        self.root = self._new_node(parent=NO_PARENT, depth=0, warm_coef=np.zeros(p))
        self.start[self.root], self.end[self.root] = 0, n
        self._commit(self._refit(self.root, 0, n))
        self.objective = self.subtree_objective(self.root)

    # -- node storage --------------------------------------------------------------------------

    def _allocate(self, capacity: int, p: int) -> None:
        fields = {
            **dict.fromkeys(("left", "right", "feature", "threshold_bin"), (np.int64, LEAF)),
            "parent": (np.int64, NO_PARENT),
            **dict.fromkeys(("depth", "start", "end"), (np.int64, 0)),
            **dict.fromkeys(("intercept", "objective_share", "penalty"), (np.float64, 0.0)),
            **dict.fromkeys(("alive", "dirty"), (np.bool_, False)),
        }
        for name, (dtype, fill) in fields.items():
            grown = np.full(capacity, fill, dtype=dtype)
            if self.size:
                grown[: self.size] = getattr(self, name)[: self.size]
            setattr(self, name, grown)
        for name, width, dtype in (("coef", p, np.float64), ("fingerprint", 2, np.int64)):
            grown = np.zeros((capacity, width), dtype=dtype)
            if self.size:
                grown[: self.size] = getattr(self, name)[: self.size]
            setattr(self, name, grown)

    def _new_node(self, parent: int, depth: int, warm_coef: np.ndarray) -> int:
        if self.size == self.left.size:
            self._allocate(2 * self.size, self.coef.shape[1])
        node = self.size
        self.size += 1
        self.left[node] = self.right[node] = self.feature[node] = self.threshold_bin[node] = LEAF
        self.parent[node], self.depth[node] = parent, depth
        self.coef[node] = warm_coef
        self.fingerprint[node] = np.iinfo(np.int64).min  # matches no set of rows
        self.alive[node], self.dirty[node] = True, True
        return node

    def is_leaf(self, node: int) -> bool:
        return self.left[node] == LEAF

    def subtree(self, node: int) -> np.ndarray:
        """Node ids of the subtree at `node`, breadth first."""
        return _subtree_nodes(node, self.left, self.right)

    def leaves(self, node: int) -> np.ndarray:
        """Leaves of the subtree at `node`, left to right."""
        return _subtree_leaves(node, self.left, self.right)

    def n_splits(self, node: int) -> int:
        return self.subtree(node).size // 2

    def subtree_objective(self, node: int) -> float:
        """Leaves' objective shares plus cp per split, over the subtree at `node`."""
        leaves = self.leaves(node)
        return float(self.objective_share[leaves].sum()) + self.cp * (leaves.size - 1)

    # -- exact refits and moves ----------------------------------------------------------------

    def _refit(self, root: int, start: int, end: int) -> _Refit:
        """Lasso models for the leaves of the subtree at `root` given the rows [start, end)."""
        leaves = self.leaves(root)
        every = np.ones(leaves.size, dtype=bool)
        _route(root, self.left, self.right, self.feature, self.threshold_bin, self.slots(leaves), self.Xb[start:end],
               self.leaf_of_row[start:end])
        packed = _slot_grams(self.Xs[start:end], self.y[start:end], self.leaf_of_row[start:end], every)
        return self._fit(root, start, end, leaves, packed, every)

    def _refit_split(self, node: int, feature: int, threshold_bin: int) -> _Refit:
        """Lasso models for the leaves of internal `node` split on (feature, bin) instead, its
        subtrees kept; leaves whose rows stay the same keep their models."""
        leaves = self.leaves(node)
        slot = self.slots(leaves)
        start, end = self.start[node], self.end[node]
        changed = _reroute(node, feature, threshold_bin, self.left, self.right, self.feature, self.threshold_bin, slot,
                           leaves.size, self.Xb[start:end], self.row_leaf[start:end], self.end[self.left[node]] - start,
                           self.leaf_of_row[start:end])
        packed = _slot_grams(self.Xs[start:end], self.y[start:end], self.leaf_of_row[start:end], changed)
        return self._fit(node, start, end, leaves, packed, changed)

    def slots(self, leaves: np.ndarray) -> np.ndarray:
        """(size,) position of each of `leaves` in the list, -1 elsewhere."""
        slot = np.full(self.size, -1, dtype=np.int64)
        slot[leaves] = np.arange(leaves.size)
        return slot

    def _fit(self, root: int, start: int, end: int, leaves: np.ndarray, packed: np.ndarray,
             refit: np.ndarray) -> _Refit:
        problem = self.problem
        intercept, coef = self.intercept[leaves], self.coef[leaves]  # copies, kept where not refit
        objective_share, penalty = self.objective_share[leaves], self.penalty[leaves]
        share = _fit_leaves(packed, refit, self.coef[leaves], problem.penalty_weights, problem.baseline_sse,
                            problem.min_leaf, intercept, coef, objective_share, penalty)
        return _Refit(root, start, end, leaves, intercept, coef, objective_share, penalty, share)

    def _commit(self, refit: _Refit) -> np.ndarray:
        """Store a refit: regroup its rows by leaf (the refit must be the last one computed).
        Returns the leaves whose set of rows changed."""
        start, end = refit.start, refit.end
        leaves = refit.leaves
        fingerprint = _row_fingerprints(self.leaf_of_row[start:end], self.rows[start:end], leaves.size)
        changed = leaves[np.any(fingerprint != self.fingerprint[leaves], axis=1)]
        self.fingerprint[leaves] = fingerprint
        counts = _group_rows(self.leaf_of_row[start:end], len(refit.leaves), self.Xs[start:end], self.y[start:end],
                             self.Xb[start:end], self.rows[start:end])
        bounds = start + np.concatenate([[0], np.cumsum(counts)])
        self.row_leaf[start:end] = np.repeat(leaves, counts)
        _set_ranges(refit.root, self.left, self.right, leaves, bounds, self.start, self.end)
        self.intercept[leaves], self.coef[leaves] = refit.intercept, refit.coef
        self.objective_share[leaves], self.penalty[leaves] = refit.objective_share, refit.penalty
        return changed

    def _try_split(self, node: int, feature: int, threshold_bin: int) -> bool:
        """Give `node` the split (feature, bin), keeping its subtrees (a leaf gets two new leaves)."""
        before = self.subtree_objective(node)
        was_leaf = self.is_leaf(node)
        if was_leaf:
            for side in ("left", "right"):
                getattr(self, side)[node] = self._new_node(node, self.depth[node] + 1, self.coef[node])
            self.feature[node], self.threshold_bin[node] = feature, threshold_bin
            refit = self._refit(node, self.start[node], self.end[node])
        else:
            refit = self._refit_split(node, feature, threshold_bin)
        after = refit.share + self.cp * self.n_splits(node)
        if after < before - MIN_IMPROVEMENT:
            self.feature[node], self.threshold_bin[node] = feature, threshold_bin
            # Depths are unchanged: only nodes above a leaf whose rows changed can answer differently.
            self._accept(node, after - before, self._commit(refit))
            return True
        if was_leaf:
            self.left[node] = self.right[node] = self.feature[node] = self.threshold_bin[node] = LEAF
            self.size -= 2
        return False

    def _try_replace(self, node: int, child: int) -> bool:
        """Replace `node` by its child subtree `child`, which then takes all the node's rows."""
        before = self.subtree_objective(node)
        refit = self._refit(child, self.start[node], self.end[node])
        after = refit.share + self.cp * self.n_splits(child)
        if not after < before - MIN_IMPROVEMENT:
            return False
        sibling = self.right[node] if child == self.left[node] else self.left[node]
        self.alive[self.subtree(sibling)] = False
        self.alive[node] = False
        parent = self.parent[node]
        self.parent[child] = parent
        if parent == NO_PARENT:
            self.root = child
        elif self.left[parent] == node:
            self.left[parent] = child
        else:
            self.right[parent] = child
        self.depth[self.subtree(child)] -= 1
        self._commit(refit)
        self._accept(child, after - before, self.subtree(child))  # every depth changed
        return True

    def _accept(self, node: int, change: float, changed: np.ndarray) -> None:
        """Bookkeeping of an accepted move whose new subtree is rooted at `node`: the nodes whose
        answer may differ now are `changed`, `node` and all their ancestors."""
        self.objective += change
        _mark_with_ancestors(np.append(changed, node), self.parent, self.dirty)

    # -- OPTIMIZE_NODE_PARALLEL ----------------------------------------------------------------

    def _best_leaf_split(self, node: int, features: np.ndarray) -> tuple[int, int]:
        """Best (feature, bin) for the rows of `node` split into two fresh leaves; (-1, -1) if none."""
        problem = self.problem
        start, end = self.start[node], self.end[node]
        if end - start < 2 * problem.min_leaf:
            return -1, -1
        histogram = _bin_histogram(self.Xs[start:end], self.y[start:end], self.Xb[start:end], features,
                                   int(problem.n_bins.max()))
        chosen, threshold_bin, _ = _best_split(histogram, features, problem.n_bins, problem.min_leaf,
                                               problem.penalty_weights, problem.baseline_sse)
        return (-1, -1) if chosen < 0 else (int(features[chosen]), int(threshold_bin))

    def _optimize_node(self, node: int) -> bool:
        """Try the moves of OPTIMIZE_NODE_PARALLEL at `node`; True if one was accepted."""
        all_features = np.arange(self.Xs.shape[1])
        if self.is_leaf(node):
            if self.depth[node] >= self.problem.max_depth:
                return False
            feature, threshold_bin = self._best_leaf_split(node, all_features)
            return feature >= 0 and self._try_split(node, feature, threshold_bin)
        left, right = self.left[node], self.right[node]
        if self.is_leaf(left) and self.is_leaf(right):
            # Both subtrees are leaves, refit anyway: the exact best split is the best leaf split.
            feature, threshold_bin = self._best_leaf_split(node, all_features)
            current = (self.feature[node], self.threshold_bin[node])
            if feature >= 0 and (feature, threshold_bin) != current and self._try_split(node, feature, threshold_bin):
                return True
            return self._try_replace(node, left)
        return self._try_screened_move(node)

    def _try_screened_move(self, node: int) -> bool:
        """New split keeping the subtrees, or replacement by a child: screened with the subtrees'
        leaf models fixed (an upper bound of the refit), then the most promising move is refit."""
        problem = self.problem
        left, right = self.left[node], self.right[node]
        lower_leaves, upper_leaves = self.leaves(left), self.leaves(right)
        slot = np.full(self.size, -1, dtype=np.int64)
        slot[lower_leaves] = np.arange(len(lower_leaves))
        slot[upper_leaves] = np.arange(len(upper_leaves))
        start, end = self.start[node], self.end[node]
        sse, through_lower, through_upper = _fixed_leaf_losses(
            node, self.left, self.right, self.feature, self.threshold_bin, self.intercept, self.coef, slot,
            lower_leaves.size, upper_leaves.size, self.Xs[start:end], self.y[start:end], self.Xb[start:end],
            self.row_leaf[start:end], self.end[left] - start, problem.n_bins, problem.min_leaf)
        sse[self.feature[node], self.threshold_bin[node]] = np.inf  # the current split is no move
        lower_penalty = self.penalty[lower_leaves].sum() + self.cp * self.n_splits(left)
        upper_penalty = self.penalty[upper_leaves].sum() + self.cp * self.n_splits(right)
        feature, threshold_bin = np.unravel_index(np.argmin(sse), sse.shape)
        bounds = {
            "split": sse[feature, threshold_bin] / problem.baseline_sse + lower_penalty + upper_penalty + self.cp,
            "lower": through_lower / problem.baseline_sse + lower_penalty,
            "upper": through_upper / problem.baseline_sse + upper_penalty,
        }
        move = min(bounds, key=bounds.get)
        if move == "split":
            return self._try_split(node, int(feature), int(threshold_bin))
        return self._try_replace(node, left if move == "lower" else right)

    # -- LOCALSEARCH ---------------------------------------------------------------------------

    def grow_greedy(self, features_per_split: int) -> None:
        """Grow from the root leaf: split each leaf by its best split among `features_per_split`
        random features while that lowers the objective, to at most max_depth."""
        p = self.Xs.shape[1]
        stack = [self.root]
        while stack:
            node = stack.pop()
            if self.depth[node] >= self.problem.max_depth:
                continue
            features = np.sort(self.rng.choice(p, size=features_per_split, replace=False))
            feature, threshold_bin = self._best_leaf_split(node, features)
            if feature >= 0 and self._try_split(node, feature, threshold_bin):
                stack += [int(self.right[node]), int(self.left[node])]

    def run(self) -> None:
        """Visit the nodes in random order until a whole pass accepts no move."""
        while True:
            order = self.rng.permutation(np.flatnonzero(self.alive[: self.size]))
            todo = order[self.dirty[order]]
            if todo.size == 0:
                self.objective = self.subtree_objective(self.root)  # drop the rounding of the updates
                return
            for node in todo:
                if self.alive[node] and self.dirty[node]:
                    self.dirty[node] = False
                    self._optimize_node(int(node))

    # -- results -------------------------------------------------------------------------------

    def structure(self) -> _Structure:
        """The current splits, renumbered breadth first."""
        return _Structure.renumbered(self.subtree(self.root), self.left, self.right, self.feature, self.threshold_bin)

    def training_leaves(self) -> np.ndarray:
        """(n,) breadth-first id (as in `structure`) of the leaf each training row is stored in."""
        assignment = np.empty(self.rows.size, dtype=np.int64)
        for index, node in enumerate(self.subtree(self.root)):
            if self.is_leaf(node):
                assignment[self.rows[self.start[node] : self.end[node]]] = index
        return assignment

    def tree_arrays(self) -> TreeArrays:
        """The tree in raw input units (thresholds are bin edges; leaf models unstandardized)."""
        problem = self.problem
        order = self.subtree(self.root)
        structure = self.structure()
        internal = structure.children_left != LEAF
        threshold = np.full(order.size, np.nan)
        for index in np.flatnonzero(internal):
            threshold[index] = problem.edges[structure.feature[index]][structure.threshold_bin[index]]
        coef = np.where(internal[:, None], 0.0, self.coef[order] / problem.scale)
        intercept = np.where(internal, 0.0, self.intercept[order] - coef @ problem.mean)
        return TreeArrays(
            children_left=structure.children_left,
            children_right=structure.children_right,
            feature=structure.feature,
            threshold=threshold,
            intercept=intercept[:, None],
            coef=coef[:, None, :],
            n_node_samples=(self.end[order] - self.start[order]).astype(np.int64),
        )

    @classmethod
    def from_structure(cls, problem: _Problem, cp: float, random_state: int, structure: _Structure) -> _LocalSearch:
        """A search positioned at the given splits, every leaf refit on the training rows."""
        search = cls(problem, cp, random_state)
        ids = {0: search.root}
        for index in np.flatnonzero(structure.children_left != LEAF):
            node = ids[index]
            search.feature[node], search.threshold_bin[node] = structure.feature[index], structure.threshold_bin[index]
            for side, child in (("left", structure.children_left[index]), ("right", structure.children_right[index])):
                new = search._new_node(node, search.depth[node] + 1, search.coef[node])
                ids[int(child)] = getattr(search, side)[node] = new
        search._commit(search._refit(search.root, 0, search.rows.size))
        search.objective = search.subtree_objective(search.root)
        return search


# ---------------------------------------------------------------------------------------------
# Complexity pruning


@dataclass(frozen=True)
class _PruningPath:
    """Cost-complexity pruning sequence of one tree: entry k prunes `pruned[:k]`."""

    structure: _Structure
    cp: np.ndarray  # (K + 1,) cp at which each tree becomes optimal (increasing; entry 0 is 0)
    n_splits: np.ndarray  # (K + 1,)
    validation_sse: np.ndarray  # (K + 1,)
    pruned: np.ndarray  # (K,) breadth-first ids of the nodes pruned one by one

    def representative_cp(self, k: int) -> float:
        """A cp inside the interval where tree k is optimal: its midpoint (the lower end for the last)."""
        return float(self.cp[k]) if k + 1 == self.cp.size else float(self.cp[k] + self.cp[k + 1]) / 2


def _pruning_path(search: _LocalSearch, validation: tuple[np.ndarray, np.ndarray, np.ndarray]) -> _PruningPath:
    """Weakest-link pruning of the search's tree, with the validation SSE of every tree on the way."""
    problem = search.problem
    order = search.subtree(search.root)
    structure = search.structure()
    left, right = structure.children_left, structure.children_right
    n_nodes, p = len(order), problem.Xs.shape[1]
    # Every node's model as a leaf: Gram statistics of the leaves (one pass), summed upwards.
    leaves = search.leaves(search.root)
    slot = search.slots(leaves)
    _route(search.root, search.left, search.right, search.feature, search.threshold_bin, slot, search.Xb,
           search.leaf_of_row)
    packed = _slot_grams(search.Xs, search.y, search.leaf_of_row, np.ones(leaves.size, dtype=bool))
    gram = np.zeros((n_nodes, p + 2, p + 2))
    intercept, coef = np.zeros(n_nodes), np.zeros((n_nodes, p))
    as_leaf = np.zeros(n_nodes)
    for index in range(n_nodes - 1, -1, -1):
        node = order[index]
        if left[index] == LEAF:
            _unpack(packed[slot[node]], gram[index])
            intercept[index], coef[index] = search.intercept[node], search.coef[node]
            as_leaf[index] = search.objective_share[node]
        else:
            gram[index] = gram[left[index]] + gram[right[index]]
            coef[index] = coef[left[index]]
            intercept[index], as_leaf[index], _ = _fit_leaf(gram[index], problem.penalty_weights,
                                                            problem.baseline_sse, coef[index])
    Xs_val, y_val, Xb_val = validation
    node_validation = np.zeros(n_nodes)
    _path_sse(0, left, right, structure.feature, structure.threshold_bin, intercept, coef, Xs_val, y_val, Xb_val,
              node_validation)
    # Subtree sums, then repeatedly collapse the node that costs least objective per split removed.
    parent = np.full(n_nodes, NO_PARENT)
    internal = left != LEAF
    parent[left[internal]], parent[right[internal]] = np.flatnonzero(internal), np.flatnonzero(internal)
    subtree_share, subtree_validation = as_leaf.copy(), node_validation.copy()
    splits = np.zeros(n_nodes, dtype=np.int64)
    for index in range(n_nodes - 1, -1, -1):
        if internal[index]:
            subtree_share[index] = subtree_share[left[index]] + subtree_share[right[index]]
            subtree_validation[index] = subtree_validation[left[index]] + subtree_validation[right[index]]
            splits[index] = splits[left[index]] + splits[right[index]] + 1
    active = internal.copy()
    cps, n_splits, validation_sse, pruned = [0.0], [splits[0]], [subtree_validation[0]], []
    while active[0]:
        link = np.where(active, (as_leaf - subtree_share) / np.maximum(splits, 1), np.inf)
        weakest = int(np.argmin(link))
        share_change = as_leaf[weakest] - subtree_share[weakest]
        validation_change = node_validation[weakest] - subtree_validation[weakest]
        split_change = splits[weakest]
        for below in _subtree_nodes(weakest, left, right):
            active[below] = False
        ancestor = weakest
        while ancestor != NO_PARENT:
            subtree_share[ancestor] += share_change
            subtree_validation[ancestor] += validation_change
            splits[ancestor] -= split_change
            ancestor = parent[ancestor]
        cps.append(max(cps[-1], float(link[weakest])))
        n_splits.append(splits[0])
        validation_sse.append(subtree_validation[0])
        pruned.append(weakest)
    return _PruningPath(structure, np.array(cps), np.array(n_splits), np.array(validation_sse),
                        np.array(pruned, dtype=np.int64))


# ---------------------------------------------------------------------------------------------
# One restart (runs in a worker process when n_jobs > 1)


@dataclass(frozen=True)
class _RestartResult:
    """A restart's locally optimal tree, its objective, and its pruning path (with validation)."""

    structure: _Structure
    objective: float
    path: _PruningPath | None


def _restart(problem: _Problem, cp: float, seed: int, features_per_split: int,
             validation: tuple[np.ndarray, np.ndarray, np.ndarray] | None) -> _RestartResult:
    """Grow a randomized greedy tree, run the local search on it, prune it if validating."""
    search = _LocalSearch(problem, cp, seed)
    search.grow_greedy(features_per_split)
    search.run()
    path = None if validation is None else _pruning_path(search, validation)
    return _RestartResult(search.structure(), search.objective, path)


# ---------------------------------------------------------------------------------------------
# The estimator


class OptimalTreeRegressor(RegressorMixin, BaseEstimator):
    """Optimal regression tree with univariate splits and lasso leaves (ORT-L), by local search.

    Parameters
    ----------
    max_depth : int, default=4
        Largest depth of a leaf (the root has depth 0).
    min_samples_leaf : int, default=20
        Fewest training rows a leaf may hold.
    cp : float or "auto", default="auto"
        Complexity parameter: objective cost of one split. "auto" tunes it on validation data by
        complexity pruning across restarts (pass `X_val`, `y_val` to `fit`, else a
        `validation_fraction` of the rows is held out for it and the tree is fit on the rest).
    regression_lambda : float, default=1e-4
        Weight in the objective of the L1 norm of each leaf's coefficients, taken on the features
        scaled to unit training variance (so that it does not depend on their units).
    n_restarts : int, default=10
        Restarts of the local search. Restart 0 starts from the plain greedy tree, the others
        from greedy trees that choose each split among k random features (k drawn from 1..p-1
        per restart). The best tree is then searched once more at `cp_`.
    max_bins : int, default=64
        Thresholds per feature (quantile bin edges), at most 255.
    validation_fraction : float, default=0.2
        Share of the rows held out to tune cp when cp="auto" and no validation data is passed.
    random_state : int, RandomState or None, default=None
        Seed of the start trees, node orders and hold-out; the fit is the same for every n_jobs.
    n_jobs : int or None, default=None
        Restarts run in parallel over this many processes (joblib; -1: all cores).

    Attributes
    ----------
    tree_ : TreeArrays
        The fitted tree in raw input units (the model trains on raw units, so `raw_tree()` is it).
    cp_ : float
        The cp the tree was finally searched with.
    objective_ : float
        Training objective of the fitted tree at `cp_`.
    baseline_sse_ : float
        L_hat: training SSE of the mean predictor.
    restart_objectives_ : ndarray of shape (n_restarts,)
        Objective of each restart's locally optimal tree at its search cp (0 when cp="auto").
    cp_path_, validation_r2_path_ : ndarray
        With cp="auto": the pruning sequence of the chosen restart, the cp at which each of its
        trees becomes optimal and that tree's validation R^2.
    bin_edges_ : list of ndarray
        The candidate thresholds of each feature.
    n_features_in_, feature_names_in_, n_outputs_, output_names_
        As in scikit-learn; `output_names_` is [y.name] for a named pandas Series, else None.
    """

    model_kind: ClassVar[str] = "ort"
    _parameter_constraints: ClassVar[dict[str, list[Any]]] = {
        "max_depth": [Interval(Integral, 1, 30, closed="both")],
        "min_samples_leaf": [Interval(Integral, 1, None, closed="left")],
        "cp": [StrOptions({"auto"}), Interval(Real, 0, None, closed="left")],
        "regression_lambda": [Interval(Real, 0, None, closed="left")],
        "n_restarts": [Interval(Integral, 1, None, closed="left")],
        "max_bins": [Interval(Integral, 2, 255, closed="both")],
        "validation_fraction": [Interval(Real, 0, 1, closed="neither")],
        "random_state": ["random_state"],
        "n_jobs": [Integral, None],
    }

    def __init__(
        self,
        *,
        max_depth: int = 4,
        min_samples_leaf: int = 20,
        cp: float | str = "auto",
        regression_lambda: float = 1e-4,
        n_restarts: int = 10,
        max_bins: int = 64,
        validation_fraction: float = 0.2,
        random_state: int | np.random.RandomState | None = None,
        n_jobs: int | None = None,
    ):
        self.max_depth = max_depth
        self.min_samples_leaf = min_samples_leaf
        self.cp = cp
        self.regression_lambda = regression_lambda
        self.n_restarts = n_restarts
        self.max_bins = max_bins
        self.validation_fraction = validation_fraction
        self.random_state = random_state
        self.n_jobs = n_jobs

    @_fit_context(prefer_skip_nested_validation=True)
    def fit(self, X: Any, y: Any, X_val: Any = None, y_val: Any = None) -> OptimalTreeRegressor:
        """Fit on raw features X (n, p) and target y (n,); X_val, y_val tune cp when cp="auto"."""
        output_name = getattr(y, "name", None)
        X, y = validate_data(self, X, y, y_numeric=True, dtype=np.float64, ensure_min_samples=2)
        rng = check_random_state(self.random_state)
        if self.cp == "auto":
            X, y, X_val, y_val = self._validation_split(X, y, X_val, y_val, rng)
        elif X_val is not None or y_val is not None:
            raise ValueError("X_val, y_val tune cp; pass them only with cp='auto'")
        self.n_outputs_ = 1
        self.output_names_ = None if output_name is None else [str(output_name)]
        problem = self._problem(X, y)
        validation = None if X_val is None else problem.prepare(X_val, y_val)
        search_cp = 0.0 if self.cp == "auto" else float(self.cp)
        seeds = rng.randint(np.iinfo(np.int32).max, size=self.n_restarts + 1)
        p = X.shape[1]
        start_features = [p, *rng.randint(1, max(p, 2), size=self.n_restarts - 1)]
        results = Parallel(n_jobs=self.n_jobs)(
            delayed(_restart)(problem, search_cp, int(seed), features, validation)
            for seed, features in zip(seeds[:-1], start_features)
        )
        self.restart_objectives_ = np.array([result.objective for result in results])
        if validation is None:
            self.cp_ = search_cp
            structure = results[int(np.argmin(self.restart_objectives_))].structure
        else:
            structure = self._choose_pruned_tree(results, validation[1])
        final = _LocalSearch.from_structure(problem, self.cp_, int(seeds[-1]), structure)
        final.run()
        self.objective_ = final.objective
        self.tree_ = final.tree_arrays()
        return self

    def _validation_split(self, X: np.ndarray, y: np.ndarray, X_val: Any, y_val: Any,
                          rng: np.random.RandomState) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(X, y, X_val, y_val): the given validation data checked, or a held-out share of X."""
        if (X_val is None) != (y_val is None):
            raise ValueError("pass both X_val and y_val, or neither (then a validation_fraction is held out)")
        if X_val is not None:
            return (X, y, *validate_data(self, X_val, y_val, y_numeric=True, dtype=np.float64, reset=False))
        order = rng.permutation(X.shape[0])
        n_val = int(round(self.validation_fraction * X.shape[0]))
        if not 1 <= n_val < X.shape[0]:
            raise ValueError(f"{X.shape[0]} rows are too few to hold out a validation_fraction of "
                             f"{self.validation_fraction}; pass X_val, y_val")
        train, val = order[n_val:], order[:n_val]
        return X[train], y[train], X[val], y[val]

    def _problem(self, X: np.ndarray, y: np.ndarray) -> _Problem:
        """Bins and standardized copies of the training data; sets bin_edges_ and baseline_sse_."""
        self.bin_edges_ = quantile_bin_edges(X, self.max_bins)
        self.baseline_sse_ = float(np.sum((y - y.mean()) ** 2))
        mean, scale = X.mean(axis=0), X.std(axis=0)
        scale[scale == 0] = 1.0
        return _Problem(
            Xs=np.ascontiguousarray((X - mean) / scale),
            y=np.ascontiguousarray(y),
            Xb=bin_features(X, self.bin_edges_),
            n_bins=np.array([cuts.size + 1 for cuts in self.bin_edges_], dtype=np.int64),
            penalty_weights=np.full(X.shape[1], float(self.regression_lambda)),
            baseline_sse=self.baseline_sse_ if self.baseline_sse_ > 0 else 1.0,
            max_depth=self.max_depth,
            min_leaf=self.min_samples_leaf,
            edges=self.bin_edges_,
            mean=mean,
            scale=scale,
        )

    def _choose_pruned_tree(self, results: list[_RestartResult], y_val: np.ndarray) -> _Structure:
        """Across all restarts' pruning sequences, the tree with the least validation SSE (ties:
        fewer splits, then the earlier restart); sets cp_ and the chosen path's attributes."""
        candidates = [
            (float(path.validation_sse[k]), int(path.n_splits[k]), restart, k)
            for restart, path in enumerate(result.path for result in results)
            for k in range(path.cp.size)
        ]
        _, _, restart, k = min(candidates)
        path = results[restart].path
        self.cp_ = path.representative_cp(k)
        self.cp_path_ = path.cp
        total = float(np.sum((y_val - y_val.mean()) ** 2))
        self.validation_r2_path_ = 1.0 - path.validation_sse / (total if total > 0 else 1.0)
        return path.structure.pruned(path.pruned[:k])

    def predict(self, X: Any) -> np.ndarray:
        """(n,) predictions for raw features X (n, p)."""
        check_is_fitted(self, "tree_")
        X = validate_data(self, X, reset=False, dtype=np.float64)
        return self.tree_.predict(X)[:, 0]

    def raw_tree(self) -> TreeArrays:
        """The tree in raw input units: `tree_` itself, since the model trains on raw units."""
        check_is_fitted(self, "tree_")
        return self.tree_

    def raw_tree_(self) -> TreeArrays:
        """Deprecated alias of `raw_tree()`."""
        warnings.warn("raw_tree_() is deprecated; call raw_tree()", DeprecationWarning, stacklevel=2)
        return self.raw_tree()

    def to_payload(self) -> dict[str, Any]:
        """JSON-able dict with everything needed to predict (see dockxai.trees.export)."""
        check_is_fitted(self, "tree_")
        return {
            **payload_header(self),
            "n_outputs": 1,
            "output_names": self.output_names_,
            "cp": float(self.cp_),
            "objective": float(self.objective_),
            "tree": self.tree_.to_dict(),
        }

    @classmethod
    def from_payload(cls, payload: dict[str, Any]) -> OptimalTreeRegressor:
        """A fitted estimator from `to_payload` output; ValueError if the payload is malformed."""
        model = payload_estimator(cls, payload, _PAYLOAD_KEYS)
        model._validate_params()
        n_features = payload_count(payload, "n_features_in")
        if payload_count(payload, "n_outputs") != 1:
            raise ValueError("payload field 'n_outputs' must be 1: an ORT predicts one output")
        feature_names = payload_names(payload, "feature_names_in", n_features)
        for name in ("cp", "objective"):
            value = payload[name]
            if not isinstance(value, Real) or isinstance(value, bool) or not math.isfinite(value):
                raise ValueError(f"payload field {name!r} must be a finite number, got {value!r}")
        tree = TreeArrays.from_dict(payload["tree"])
        if (tree.n_features, tree.n_outputs) != (n_features, 1):
            raise ValueError(f"tree reads {tree.n_features} features into {tree.n_outputs} outputs, "
                             f"payload says {n_features} into 1")
        model.n_features_in_ = n_features
        if feature_names is not None:
            model.feature_names_in_ = np.asarray(feature_names, dtype=object)
        model.n_outputs_ = 1
        model.output_names_ = payload_names(payload, "output_names", 1)
        model.cp_ = float(payload["cp"])
        model.objective_ = float(payload["objective"])
        model.tree_ = tree
        return model
