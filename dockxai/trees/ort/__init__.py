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

The package reads top down: `estimator` (the public `OptimalTreeRegressor` and its restarts),
`search` (one tree under local search), `pruning` (the cp tuning) and `kernels` (binning and the
compiled statistics).
"""

from dockxai.trees.ort.estimator import OptimalTreeRegressor
from dockxai.trees.ort.kernels import bin_features, quantile_bin_edges

__all__ = ["OptimalTreeRegressor", "bin_features", "quantile_bin_edges"]
