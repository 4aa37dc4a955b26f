"""Exact subproblems of the ORT: the best split of some rows into two lasso leaves over every
threshold (depth 1), and the best tree of depth 2 by dynamic programming over root splits.

Depth 1. Quantile bins screen the thresholds: from per-bin Gram statistics, a cumulative sum
gives both sides of every bin edge, and lasso duality (`lasso_lower_bound`) a lower bound of each
side's lasso objective. A threshold inside bin b sends left a superset of the rows left of edge
b - 1 and right a superset of those right of edge b; as adding rows never lowers a lasso
objective, the sum of those two bounds bounds every threshold inside the bin. Candidates (edges
and bin interiors) are taken in increasing order of their bound; an edge gets two lasso fits, a
bin interior a sorted scan of its rows that bounds and then fits its thresholds the same way.
The search stops when the next bound passes the best objective found, so the answer is the best
split over all distinct thresholds, at the cost of the binned screen plus a few bins.

Depth 2 (the structure of MurTree / STreeD). For a root split (f, edge b), each child is either a
leaf or its exact depth-1 split: D2 = cp + D1(left) + D1(right), D1(A) = min(leaf(A), cp +
split(A)). The Gram statistics of every child of every root edge of f come from one pass (per
root bin of f, the histogram of the other features), so bounds of D1 are cheap; root edges are
tried in increasing order of cp + bound(D1 left) + bound(D1 right), across features, until the
bound passes the best tree found. Root thresholds are the bin edges (all distinct thresholds of
a feature with at most `max_bins` values); the children's are exact.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dockxai.trees.lasso import lasso_lower_bound, least_squares_gram
from dockxai.trees.ort.kernels import fit_leaf, gram_products, grouped_grams, unpack


@njit(cache=True)
def bin_histogram(Xs, y, Xb, member, features, n_bins_max):
    """(len(features), n_bins_max, m(m+1)/2) packed Gram statistics of the member rows in each bin."""
    m = Xs.shape[1] + 2
    histogram = np.zeros((features.size, n_bins_max, m * (m + 1) // 2))
    group = np.empty(Xs.shape[0], dtype=np.int64)
    for f in range(features.size):
        for row in range(Xs.shape[0]):
            group[row] = Xb[row, features[f]] if member[row] else -1
        grouped_grams(Xs, y, group, n_bins_max, histogram[f])
    return histogram


@njit(cache=True)
def centered_statistics(prefix, total, complement, xx, xy):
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
def side_bound(prefix, total, complement, thresholds, baseline_sse, xx, xy):
    """Lower bound of the lasso objective share of the rows `prefix` (or `total - prefix`); 0 if none."""
    n = total[0] - prefix[0] if complement else prefix[0]
    if n < 0.5:
        return 0.0
    n, yy = centered_statistics(prefix, total, complement, xx, xy)
    return lasso_lower_bound(xx, xy, yy, n, thresholds) / baseline_sse


@njit(cache=True)
def leaf_objective(packed, penalty_weights, baseline_sse, gram, coef):
    """Lasso objective share of the rows with packed statistics `packed` (least squares warm start)."""
    unpack(packed, gram)
    least_squares_gram(gram, coef)
    return fit_leaf(gram, penalty_weights, baseline_sse, coef)[1]


@njit(cache=True)
def split_bounds(cumulative, features, n_bins, edge_rank, min_leaf, penalty_weights, baseline_sse, interiors=True):
    """(bounds (F * nb * 2,), inf where infeasible) of every candidate of `best_split`: entry
    2 (f nb + b) is the edge b of features[f], entry 2 (f nb + b) + 1 the inside of bin b (a
    candidate only if `interiors` and the bin holds several distinct training values)."""
    n_selected, n_bins_max, _ = cumulative.shape
    p = penalty_weights.size
    total = cumulative[0, n_bins_max - 1]
    n_total = total[0]
    thresholds = 0.5 * baseline_sse * penalty_weights
    xx = np.empty((p, p))
    xy = np.empty(p)
    lower = np.zeros((n_selected, n_bins_max))  # bound of the rows in bins <= b
    upper = np.zeros((n_selected, n_bins_max))  # bound of the rows in bins > b
    for f in range(n_selected):
        for b in range(n_bins[features[f]] - 1):
            lower[f, b] = side_bound(cumulative[f, b], total, False, thresholds, baseline_sse, xx, xy)
            upper[f, b] = side_bound(cumulative[f, b], total, True, thresholds, baseline_sse, xx, xy)
    bounds = np.full(n_selected * n_bins_max * 2, np.inf)
    for f in range(n_selected):
        last = n_bins[features[f]] - 1
        for b in range(last + 1):
            n_upto = cumulative[f, b, 0]
            n_before = cumulative[f, b - 1, 0] if b > 0 else 0.0
            index = 2 * (f * n_bins_max + b)
            if b < last and n_upto > n_before and min_leaf <= n_upto <= n_total - min_leaf:
                bounds[index] = lower[f, b] + upper[f, b]
            inside = edge_rank[features[f], b] - (edge_rank[features[f], b - 1] if b > 0 else -1) - 1
            if (interiors and inside > 0 and n_upto - n_before >= 2
                    and max(n_before + 1, min_leaf) <= min(n_upto - 1, n_total - min_leaf)):
                bounds[index + 1] = (lower[f, b - 1] if b > 0 else 0.0) + (upper[f, b] if b < last else 0.0)
    return bounds


@njit(cache=True)
def best_split(cumulative, Xs, y, Xr, Xb, member, features, n_bins, edge_rank, min_leaf, penalty_weights,
               baseline_sse, cutoff, interiors=True):
    """Best threshold, over every distinct value, for the member rows split into two lasso leaves.

    `cumulative` (F, nb, P) holds, per feature of `features` and bin b, the packed Gram statistics
    of the member rows in bins <= b. Returns (index into features, threshold rank, objective share
    of the two leaves), or (-1, -1, cutoff) if no split with `min_leaf` rows on each side has an
    objective below `cutoff` (pass inf for the plain best split). With `interiors` False only the
    bin edges are tried (the binned screen alone).
    """
    n_selected, n_bins_max, n_pairs = cumulative.shape
    m = penalty_weights.size + 2
    total = cumulative[0, n_bins_max - 1]
    bounds = split_bounds(cumulative, features, n_bins, edge_rank, min_leaf, penalty_weights, baseline_sse, interiors)
    gram = np.empty((m, m))
    coef = np.empty(m - 2)
    n_members = int(total[0] + 0.5)
    bucket_rows = np.empty((n_selected, n_members), dtype=np.int64)  # member rows ordered by bin, built lazily
    built = np.zeros(n_selected, dtype=np.bool_)
    best, best_feature, best_rank = cutoff, -1, -1
    for candidate in np.argsort(bounds, kind="mergesort"):
        if bounds[candidate] >= best:
            break
        f, b = (candidate // 2) // n_bins_max, (candidate // 2) % n_bins_max
        feature = features[f]
        if candidate % 2 == 0:
            objective = (leaf_objective(cumulative[f, b], penalty_weights, baseline_sse, gram, coef)
                         + leaf_objective(total - cumulative[f, b], penalty_weights, baseline_sse, gram, coef))
            if objective < best:
                best, best_feature, best_rank = objective, f, edge_rank[feature, b]
            continue
        if not built[f]:
            _fill_buckets(cumulative[f], Xb, member, feature, bucket_rows[f])
            built[f] = True
        start = int(cumulative[f, b - 1, 0] + 0.5) if b > 0 else 0
        end = int(cumulative[f, b, 0] + 0.5)
        before = cumulative[f, b - 1] if b > 0 else np.zeros(n_pairs)
        objective, rank = _scan_bin(bucket_rows[f, start:end], before, total, Xs, y, Xr, feature, min_leaf,
                                    penalty_weights, baseline_sse, best)
        if objective < best:
            best, best_feature, best_rank = objective, f, rank
    return best_feature, best_rank, best


@njit(cache=True)
def _fill_buckets(cumulative, Xb, member, feature, out):
    """out[:n_members] = the member rows, grouped by their bin of `feature` in increasing order."""
    position = np.empty(cumulative.shape[0], dtype=np.int64)
    position[0] = 0
    for b in range(1, cumulative.shape[0]):
        position[b] = int(cumulative[b - 1, 0] + 0.5)
    for row in range(Xb.shape[0]):
        if member[row]:
            b = Xb[row, feature]
            out[position[b]] = row
            position[b] += 1


@njit(cache=True)
def _scan_bin(rows, before, total, Xs, y, Xr, feature, min_leaf, penalty_weights, baseline_sse, cutoff):
    """(objective, rank) of the best threshold strictly inside one bin, (cutoff, -1) if none beats cutoff.

    `rows` are the bin's rows and `before` the statistics of the rows left of the bin. Every
    distinct rank but the last (the bin's own edge) is a threshold. They are screened like the
    bins: bounds at every s-th threshold (s about the square root of their number) bound the
    thresholds between, so only the promising stretches get a bound each and then lasso fits.
    """
    n_pairs = total.size
    m = penalty_weights.size + 2
    n_total = total[0]
    thresholds = 0.5 * baseline_sse * penalty_weights
    xx, xy = np.empty((m - 2, m - 2)), np.empty(m - 2)
    gram, coef = np.empty((m, m)), np.empty(m - 2)
    z, products = np.empty(m), np.empty(n_pairs)
    count = rows.size
    ranks = np.empty(count, dtype=np.int64)
    for k in range(count):
        ranks[k] = Xr[rows[k], feature]
    order = np.argsort(ranks, kind="mergesort")
    # Statistics left of every threshold (after each distinct rank but the last).
    statistics = np.empty((count, n_pairs))
    threshold_rank = np.empty(count, dtype=np.int64)
    running = before.copy()
    n_thresholds = 0
    for k in range(count - 1):
        gram_products(Xs, y, rows[order[k]], z, products)
        running += products
        if ranks[order[k + 1]] != ranks[order[k]]:
            statistics[n_thresholds] = running
            threshold_rank[n_thresholds] = ranks[order[k]]
            n_thresholds += 1
    if count > 0:
        gram_products(Xs, y, rows[order[count - 1]], z, products)
        running += products  # now the rows left of the bin's own edge
    feasible = np.empty(n_thresholds, dtype=np.bool_)
    for k in range(n_thresholds):
        feasible[k] = min_leaf <= statistics[k, 0] <= n_total - min_leaf
    # Coarse screen: bounds of both sides at the sub-edges k = s - 1, 2 s - 1, ...; the stretch
    # between two sub-edges is bounded by the left bound of the lower and the right of the upper.
    step = max(1, int(np.sqrt(n_thresholds)))
    edges = np.arange(step - 1, n_thresholds, step)
    left_bound = np.empty(edges.size)
    right_bound = np.empty(edges.size)
    for e in range(edges.size):
        left_bound[e] = side_bound(statistics[edges[e]], total, False, thresholds, baseline_sse, xx, xy)
        right_bound[e] = side_bound(statistics[edges[e]], total, True, thresholds, baseline_sse, xx, xy)
    base_left = side_bound(before, total, False, thresholds, baseline_sse, xx, xy)
    base_right = side_bound(running, total, True, thresholds, baseline_sse, xx, xy)
    # Candidates: 2 e for sub-edge e, 2 e + 1 for the stretch below sub-edge e (e = edges.size: above the last).
    bounds = np.full(2 * edges.size + 2, np.inf)
    for e in range(edges.size + 1):
        low = edges[e - 1] + 1 if e > 0 else 0
        high = edges[e] if e < edges.size else n_thresholds
        if e < edges.size and feasible[edges[e]]:
            bounds[2 * e] = left_bound[e] + right_bound[e]
        if high > low:
            bounds[2 * e + 1] = (left_bound[e - 1] if e > 0 else base_left) + (right_bound[e] if e < edges.size else base_right)
    best, best_rank = cutoff, -1
    inner = np.empty(step)
    for candidate in np.argsort(bounds, kind="mergesort"):
        if bounds[candidate] >= best:
            break
        e = candidate // 2
        if candidate % 2 == 0:
            k = edges[e]
            objective = (leaf_objective(statistics[k], penalty_weights, baseline_sse, gram, coef)
                         + leaf_objective(total - statistics[k], penalty_weights, baseline_sse, gram, coef))
            if objective < best:
                best, best_rank = objective, threshold_rank[k]
            continue
        low = edges[e - 1] + 1 if e > 0 else 0
        high = edges[e] if e < edges.size else n_thresholds
        for k in range(low, high):
            inner[k - low] = np.inf
            if feasible[k]:
                inner[k - low] = (side_bound(statistics[k], total, False, thresholds, baseline_sse, xx, xy)
                                  + side_bound(statistics[k], total, True, thresholds, baseline_sse, xx, xy))
        for j in np.argsort(inner[: high - low], kind="mergesort"):
            if inner[j] >= best:
                break
            k = low + j
            objective = (leaf_objective(statistics[k], penalty_weights, baseline_sse, gram, coef)
                         + leaf_objective(total - statistics[k], penalty_weights, baseline_sse, gram, coef))
            if objective < best:
                best, best_rank = objective, threshold_rank[k]
    return best, best_rank


@njit(cache=True)
def cumulate(histogram):
    """Cumulative sums over the bins (axis 1) of a (F, nb, P) histogram, in place; returns it."""
    for f in range(histogram.shape[0]):
        for b in range(1, histogram.shape[1]):
            histogram[f, b] += histogram[f, b - 1]
    return histogram


@njit(cache=True)
def depth1_bound(cumulative, features, n_bins, edge_rank, min_leaf, penalty_weights, baseline_sse, cp):
    """Lower bound of min(leaf, cp + best split) of the rows of `cumulative` (as for `best_split`)."""
    m = penalty_weights.size + 2
    xx = np.empty((m - 2, m - 2))
    xy = np.empty(m - 2)
    total = cumulative[0, cumulative.shape[1] - 1]
    thresholds = 0.5 * baseline_sse * penalty_weights
    leaf = side_bound(total, total, False, thresholds, baseline_sse, xx, xy)
    split = np.min(split_bounds(cumulative, features, n_bins, edge_rank, min_leaf, penalty_weights, baseline_sse))
    return min(leaf, cp + split)


@njit(cache=True)
def root_bin_histograms(Xs, y, Xb, feature, n_bins_root, n_bins_max):
    """(n_bins_root, p, n_bins_max, P): per bin of the root feature, the histogram of its rows."""
    p = Xs.shape[1]
    m = p + 2
    n_pairs = m * (m + 1) // 2
    histogram = np.zeros((n_bins_root, p, n_bins_max, n_pairs))
    group = np.empty(Xs.shape[0], dtype=np.int64)
    for g in range(p):
        for row in range(Xs.shape[0]):
            group[row] = Xb[row, feature] * n_bins_max + Xb[row, g]
        flat = np.zeros((n_bins_root * n_bins_max, n_pairs))
        grouped_grams(Xs, y, group, n_bins_root * n_bins_max, flat)
        for b in range(n_bins_root):
            histogram[b, g] = flat[b * n_bins_max : (b + 1) * n_bins_max]
    return histogram


def best_depth2(Xs: np.ndarray, y: np.ndarray, Xr: np.ndarray, Xb: np.ndarray, n_bins: np.ndarray,
                edge_rank: np.ndarray, min_leaf: int, penalty_weights: np.ndarray, baseline_sse: float,
                cp: float) -> tuple[float, list[tuple[int, int] | None]]:
    """The best tree of depth <= 2 of all rows, leaves exact lasso fits: (objective, splits).

    `splits` lists (feature, threshold rank) or None (a leaf) for the root, then its left and
    right children; a leaf root has [None]. The objective counts cp per split.
    """
    n, p = Xs.shape
    n_bins_max = int(n_bins.max())
    features = np.arange(p)
    everyone = np.ones(n, dtype=np.bool_)
    m = p + 2
    gram, coef = np.empty((m, m)), np.empty(p)
    solve = (Xs, y, Xr, Xb, features, n_bins, edge_rank, min_leaf, penalty_weights, baseline_sse, cp, gram, coef)
    whole = bin_histogram(Xs, y, Xb, everyone, features, n_bins_max)
    best, root_split, _ = _depth1(cumulate(whole.copy()), everyone, np.inf, *solve)
    splits: list[tuple[int, int] | None] = [root_split, None, None] if root_split else [None]
    # Bounds of every root edge; then the edges in increasing order of bound, one root feature at a
    # time in order of its best bound (its children's histograms are rebuilt when its turn comes).
    by_feature = {}
    for feature in range(p):
        bounds = _root_edge_bounds(feature, Xs, y, Xb, whole, n_bins, edge_rank, n_bins_max, features, min_leaf,
                                   penalty_weights, baseline_sse, cp)
        if bounds:
            by_feature[feature] = sorted(bounds)
    for feature in sorted(by_feature, key=lambda f: by_feature[f][0]):
        if by_feature[feature][0][0] >= best:
            continue
        children = np.cumsum(root_bin_histograms(Xs, y, Xb, feature, n_bins[feature], n_bins_max), axis=0)
        for bound, b, right_bound in by_feature[feature]:
            if bound >= best:
                break
            left_member = Xb[:, feature] <= b
            left, left_split, complete = _depth1(cumulate(children[b].copy()), left_member,
                                                 best - cp - right_bound, *solve)
            if not complete:
                continue
            right, right_split, complete = _depth1(cumulate(whole - children[b]), ~left_member, best - cp - left,
                                                   *solve)
            if complete and cp + left + right < best:
                best = cp + left + right
                splits = [(feature, int(edge_rank[feature, b])), left_split, right_split]
    return best, splits


def _depth1(cumulative, member, limit, Xs, y, Xr, Xb, features, n_bins, edge_rank, min_leaf, penalty_weights,
            baseline_sse, cp, gram, coef) -> tuple[float, tuple[int, int] | None, bool]:
    """(D1 = min(leaf, cp + best split) of the member rows, the split or None, complete).

    Only a value below `limit` matters to the caller: when D1 >= limit is certain without
    computing it, complete is False (and the value meaningless).
    """
    leaf = leaf_objective(cumulative[0, cumulative.shape[1] - 1], penalty_weights, baseline_sse, gram, coef)
    cutoff = min(leaf, limit) - cp
    index, rank, objective = best_split(cumulative, Xs, y, Xr, Xb, member, features, n_bins, edge_rank, min_leaf,
                                        penalty_weights, baseline_sse, cutoff)
    if index >= 0:
        return cp + objective, (int(features[index]), int(rank)), True
    return leaf, None, leaf <= limit


def _root_edge_bounds(feature, Xs, y, Xb, whole, n_bins, edge_rank, n_bins_max, features, min_leaf,
                      penalty_weights, baseline_sse, cp) -> list[tuple[float, int, float]]:
    """(lower bound of the depth-2 objective, bin edge, bound of the right child's D1) of every
    feasible root split on `feature`."""
    children = np.cumsum(root_bin_histograms(Xs, y, Xb, feature, n_bins[feature], n_bins_max), axis=0)
    n_total = whole[0, :, 0].sum()
    bounds = []
    previous = 0.0
    for b in range(n_bins[feature] - 1):
        n_left = children[b, 0, :, 0].sum()
        if n_left > previous and min_leaf <= n_left <= n_total - min_leaf:
            left = depth1_bound(cumulate(children[b].copy()), features, n_bins, edge_rank, min_leaf,
                                penalty_weights, baseline_sse, cp)
            right = depth1_bound(cumulate(whole - children[b]), features, n_bins, edge_rank, min_leaf,
                                 penalty_weights, baseline_sse, cp)
            bounds.append((cp + left + right, b, right))
        previous = n_left
    return bounds
