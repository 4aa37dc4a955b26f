"""Optimal regression trees with lasso leaves (ORT-L), found by local search.

Modules: `estimator` (OptimalTreeRegressor), `search` (the local search over one tree),
`pruning` (cost-complexity pruning on validation data), `kernels` (compiled inner loops).
"""

from dockxai.trees.ort.estimator import OptimalTreeRegressor

__all__ = ["OptimalTreeRegressor"]
