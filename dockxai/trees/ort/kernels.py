"""Compiled kernels of the ORT search.

They read contiguous slices of a search's own copy of the data, kept ordered so that every
node's rows are adjacent. Features are standardized (Xs: z = (x - mean) / scale); every value
also carries its rank Xr (its index among all thresholds of its feature, see
`dockxai.trees.binning`) and its quantile bin Xb. A node splits on a threshold rank: a row goes
left when `Xr[row, feature] <= threshold_rank`, i.e. when its raw value is at most the threshold.
Gram statistics are packed: the upper triangle, row by row, of z z^T for z = [1, x, y].
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dockxai.trees.lasso import lasso_gram
from dockxai.trees.structure import LEAF

NO_PARENT = -1
"""The parent of the root."""


@njit(cache=True)
def gram_products(Xs, y, row, z, products):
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
def unpack(packed, gram):
    """Symmetric (m, m) Gram matrix from its packed upper triangle."""
    m = gram.shape[0]
    k = 0
    for a in range(m):
        for b in range(a, m):
            gram[a, b] = packed[k]
            gram[b, a] = packed[k]
            k += 1


@njit(cache=True)
def fit_leaf(gram, penalty_weights, baseline_sse, coef):
    """Lasso leaf (coef warm-started in place); returns (intercept, objective share, penalty)."""
    intercept, sse = lasso_gram(gram, 0.5 * baseline_sse * penalty_weights, coef)
    penalty = np.sum(penalty_weights * np.abs(coef))
    return intercept, sse / baseline_sse + penalty, penalty


@njit(cache=True)
def descend(node, row, children_left, children_right, feature, threshold_rank, Xr):
    """The leaf a row reaches from `node`."""
    while children_left[node] != LEAF:
        if Xr[row, feature[node]] <= threshold_rank[node]:
            node = children_left[node]
        else:
            node = children_right[node]
    return node


@njit(cache=True)
def leaf_loss(node, row, intercept, coef, Xs, y):
    """Squared error of one row under one node's model."""
    prediction = intercept[node]
    for j in range(Xs.shape[1]):
        prediction += coef[node, j] * Xs[row, j]
    return (y[row] - prediction) ** 2


@njit(cache=True)
def subtree_losses(node, children_left, children_right, feature, threshold_rank, intercept, coef, slot, Xs, y, Xr,
                   row_leaf, lower_end):
    """Where each row of internal `node` would land, and its loss there, through either subtree.

    Xs, y, Xr, row_leaf (the leaf holding each) are the node's rows, those before `lower_end` in
    its lower (left) subtree. Returns (lower_slot, upper_slot, lower_loss, upper_loss), each (n,):
    the slot (`slot` numbers the leaves of each subtree from 0) and squared error of every row
    sent through the lower and through the upper subtree, leaf models unchanged.
    """
    n = Xs.shape[0]
    lower_slot = np.empty(n, dtype=np.int64)
    upper_slot = np.empty(n, dtype=np.int64)
    lower_loss = np.empty(n)
    upper_loss = np.empty(n)
    for row in range(n):
        if row < lower_end:
            lower_leaf = row_leaf[row]
            upper_leaf = descend(children_right[node], row, children_left, children_right, feature, threshold_rank, Xr)
        else:
            lower_leaf = descend(children_left[node], row, children_left, children_right, feature, threshold_rank, Xr)
            upper_leaf = row_leaf[row]
        lower_slot[row], upper_slot[row] = slot[lower_leaf], slot[upper_leaf]
        lower_loss[row] = leaf_loss(lower_leaf, row, intercept, coef, Xs, y)
        upper_loss[row] = leaf_loss(upper_leaf, row, intercept, coef, Xs, y)
    return lower_slot, upper_slot, lower_loss, upper_loss


@njit(cache=True)
def fixed_leaf_grid(lower_slot, upper_slot, lower_loss, upper_loss, n_lower, n_upper, Xb, n_bins, min_leaf):
    """SSE of every new split at a bin edge of an internal node that keeps its subtrees and their
    leaf models (from `subtree_losses`): rows with bin <= b take the lower subtree, the others the
    upper one. Returns (p, n_bins_max), inf where a leaf of either subtree would keep fewer than
    `min_leaf` rows."""
    p = Xb.shape[1]
    n_bins_max = np.max(n_bins)
    difference = np.zeros((p, n_bins_max))
    lower_counts = np.zeros((n_lower, p, n_bins_max), dtype=np.int32)
    upper_counts = np.zeros((n_upper, p, n_bins_max), dtype=np.int32)
    through_upper = 0.0
    for row in range(Xb.shape[0]):
        through_upper += upper_loss[row]
        change = lower_loss[row] - upper_loss[row]
        lower, upper = lower_slot[row], upper_slot[row]
        for f in range(p):
            b = Xb[row, f]
            difference[f, b] += change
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
    return sse


@njit(cache=True)
def refine_fixed_leaf_split(lower_slot, upper_slot, lower_loss, upper_loss, n_lower, n_upper, Xr, feature, low, high,
                            min_leaf):
    """The threshold rank t in [low, high) of `feature` whose fixed-leaf split (see
    `fixed_leaf_grid`) has the least SSE with at least `min_leaf` rows in every leaf; -1 if none.

    Every rank of the range is tried, so a split chosen among bin edges can be refined to the
    exact best threshold between its neighbouring edges.
    """
    n = Xr.shape[0]
    lower_count = np.zeros(n_lower, dtype=np.int64)
    upper_count = np.zeros(n_upper, dtype=np.int64)
    inside = np.empty(n, dtype=np.int64)
    n_inside = 0
    for row in range(n):
        rank = Xr[row, feature]
        if rank <= low:
            lower_count[lower_slot[row]] += 1
        else:
            upper_count[upper_slot[row]] += 1
            if rank < high:
                inside[n_inside] = row
                n_inside += 1
    inside = inside[:n_inside]
    ranks = np.empty(n_inside, dtype=np.int64)
    for k in range(n_inside):
        ranks[k] = Xr[inside[k], feature]
    order = np.argsort(ranks, kind="mergesort")
    best_rank, best_change = -1, np.inf
    if lower_count.min() >= min_leaf and upper_count.min() >= min_leaf:
        best_rank, best_change = low, 0.0
    change = 0.0
    for k in range(n_inside):
        row = inside[order[k]]
        change += lower_loss[row] - upper_loss[row]
        lower_count[lower_slot[row]] += 1
        upper_count[upper_slot[row]] -= 1
        if k + 1 < n_inside and ranks[order[k + 1]] == ranks[order[k]]:
            continue
        if change < best_change and lower_count.min() >= min_leaf and upper_count.min() >= min_leaf:
            best_rank, best_change = ranks[order[k]], change
    return best_rank


@njit(cache=True)
def route(root, children_left, children_right, feature, threshold_rank, slot, Xr, leaf_of_row):
    """leaf_of_row[i] = slot of the leaf that row i reaches from `root`."""
    for row in range(Xr.shape[0]):
        leaf_of_row[row] = slot[descend(root, row, children_left, children_right, feature, threshold_rank, Xr)]


@njit(cache=True)
def reroute(node, new_feature, new_rank, children_left, children_right, feature, threshold_rank, slot, n_slots,
            Xr, row_leaf, lower_end, leaf_of_row):
    """leaf_of_row[i] = slot of row i's leaf if internal `node` split on (new_feature, new_rank),
    its subtrees unchanged; returns which slots that changes. Arguments are as for
    `subtree_losses`: only the rows that switch sides are routed anew."""
    changed = np.zeros(n_slots, dtype=np.bool_)
    for row in range(Xr.shape[0]):
        lower = Xr[row, new_feature] <= new_rank
        leaf = row_leaf[row]
        if lower != (row < lower_end):
            start = children_left[node] if lower else children_right[node]
            leaf = descend(start, row, children_left, children_right, feature, threshold_rank, Xr)
            changed[slot[leaf]] = True
            changed[slot[row_leaf[row]]] = True
        leaf_of_row[row] = slot[leaf]
    return changed


@njit(cache=True)
def grouped_grams(Xs, y, group, n_groups, out):
    """Add to out[g] (packed upper triangle, as `gram_products`) the sum of z z^T over the rows of
    group g, z = [1, Xs[row], y[row]]; rows with group < 0 are skipped. The rows of each group are
    gathered into one block and multiplied by BLAS: summing row by row costs several times more."""
    n, p = Xs.shape
    m = p + 2
    counts = np.zeros(n_groups + 1, dtype=np.int64)
    for row in range(n):
        if group[row] >= 0:
            counts[group[row] + 1] += 1
    for g in range(n_groups):
        counts[g + 1] += counts[g]
    block = np.empty((counts[n_groups], m))
    position = counts[:n_groups].copy()
    for row in range(n):
        g = group[row]
        if g >= 0:
            target = block[position[g]]
            target[0] = 1.0
            for j in range(p):
                target[1 + j] = Xs[row, j]
            target[m - 1] = y[row]
            position[g] += 1
    for g in range(n_groups):
        start, end = counts[g], counts[g + 1]
        if end > start:
            rows = block[start:end]
            gram = np.dot(rows.T, rows)
            k = 0
            for a in range(m):
                for b in range(a, m):
                    out[g, k] += gram[a, b]
                    k += 1


@njit(cache=True)
def slot_grams(Xs, y, leaf_of_row, wanted):
    """(n_slots, m(m+1)/2) packed Gram statistics of the rows of each slot marked in `wanted`."""
    m = Xs.shape[1] + 2
    packed = np.zeros((wanted.size, m * (m + 1) // 2))
    group = np.empty(Xs.shape[0], dtype=np.int64)
    for row in range(Xs.shape[0]):
        group[row] = leaf_of_row[row] if wanted[leaf_of_row[row]] else -1
    grouped_grams(Xs, y, group, wanted.size, packed)
    return packed


@njit(cache=True)
def fit_leaves(packed, refit, warm_coef, penalty_weights, baseline_sse, min_leaf, intercept, coef, objective, penalty):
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
            unpack(packed[leaf], gram)
            coef[leaf] = warm_coef[leaf]
            intercept[leaf], objective[leaf], penalty[leaf] = fit_leaf(gram, penalty_weights, baseline_sse, coef[leaf])
        total += objective[leaf]
    return total


@njit(cache=True)
def group_rows(leaf_of_row, n_slots, Xs, y, Xr, Xb, rows):
    """Stable counting sort of the rows (Xs, y, Xr, Xb and rows, in place) by leaf slot; returns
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
    Xs_old, y_old, Xr_old, Xb_old, rows_old = Xs.copy(), y.copy(), Xr.copy(), Xb.copy(), rows.copy()
    for row in range(leaf_of_row.size):
        to = destination[row]
        Xs[to] = Xs_old[row]
        y[to] = y_old[row]
        Xr[to] = Xr_old[row]
        Xb[to] = Xb_old[row]
        rows[to] = rows_old[row]
    return counts


@njit(cache=True)
def subtree_nodes(root, children_left, children_right):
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
def subtree_leaves(root, children_left, children_right):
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
def set_ranges(root, children_left, children_right, leaves, bounds, start, end):
    """Rows [bounds[k], bounds[k+1]) to the k-th leaf from the left, and to each internal node
    of the subtree at `root` the union of its children's."""
    for k in range(leaves.size):
        start[leaves[k]] = bounds[k]
        end[leaves[k]] = bounds[k + 1]
    nodes = subtree_nodes(root, children_left, children_right)
    for k in range(nodes.size - 1, -1, -1):
        node = nodes[k]
        if children_left[node] != LEAF:
            start[node] = start[children_left[node]]
            end[node] = end[children_right[node]]


@njit(cache=True)
def row_fingerprints(leaf_of_row, rows, n_slots):
    """(n_slots, 2) sums of the training row ids of each slot and of their squares (wrapping
    int64): equal fingerprints mean, for all practical purposes, the same set of rows."""
    fingerprint = np.zeros((n_slots, 2), dtype=np.int64)
    for position in range(rows.size):
        fingerprint[leaf_of_row[position], 0] += rows[position]
        fingerprint[leaf_of_row[position], 1] += rows[position] * rows[position]
    return fingerprint


@njit(cache=True)
def mark_with_ancestors(nodes, parent, dirty):
    """Set dirty on the nodes and on every ancestor of theirs."""
    for node in nodes:
        while node != NO_PARENT:
            dirty[node] = True
            node = parent[node]


@njit(cache=True)
def path_sse(root, children_left, children_right, feature, threshold_rank, intercept, coef, Xs, y, Xr, sse):
    """Add to sse[node], for every node on each row's path, the row's squared error under that
    node's model (internal nodes hold the model they would have as a leaf)."""
    for row in range(Xs.shape[0]):
        node = root
        while True:
            sse[node] += leaf_loss(node, row, intercept, coef, Xs, y)
            if children_left[node] == LEAF:
                break
            if Xr[row, feature[node]] <= threshold_rank[node]:
                node = children_left[node]
            else:
                node = children_right[node]
