"""Make an engine's expression shorter and easier to read without changing what it says.

Engines such as Operon give every variable its own weight (`w * x`) and wrap the whole model in a
linear scaling `offset + scale * (...)`, so a formula like `0.5 * tanh(2 * u) - 0.3 * v * r` comes
back with half a dozen redundant constants. `simplify` folds them:

- a subtree of constants becomes one constant; `1 * e`, `e * 1`, `e + 0`, `e - 0` become `e`;
- division by a constant becomes multiplication by its inverse;
- constants gather at the front of products: `c1 * (c2 * e)` -> `(c1 c2) * e`,
  `(c1 * a) * (c2 * b)` -> `(c1 c2) * (a * b)`, `(c1 * a) * b` -> `c1 * (a * b)`;
- a constant factor distributes over a sum in which at most one term lacks a constant factor:
  `s * (c1 * a - b)` -> `(s c1) * a - s * b` (two nodes fewer for each term that had a factor);
- signs move into the operator: `e + (-c)` -> `e - c`, `a + (-c) * b` -> `a - c * b` (and back
  for `-`); in sums the constant goes last;
- with `regroup_sums` (the default), sums read left to right: `a + (b - c)` -> `a + b - c`,
  constants move to the end of a sum and merge: `(a + 0.3) + (b - 0.1)` -> `a + b + 0.2`.

Every rule holds exactly in real arithmetic; in floating point a regrouped sum or product may
differ in the last bits (without `regroup_sums`, and with power-of-two constants, the values stay
bit for bit the same). No rule lengthens the tree.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dockxai.symbolic.expression import FUNCTIONS, OPERATORS, Expression

# A node of the nested form: ("const", value), ("var", feature index) or (operator, *arguments).
Node = tuple[Any, ...]

_FLIP = {"add": "sub", "sub": "add"}


def simplify(expression: Expression, *, regroup_sums: bool = True, max_passes: int = 4) -> Expression:
    """A shorter or equally long equivalent of `expression` (see the module docstring)."""
    rules = _Rules(regroup_sums)
    current = expression
    for _ in range(max_passes):
        simpler = _flatten(rules.rebuild(current), current.feature_names)
        if simpler == current or simpler.length > current.length:
            break
        current = simpler
    return current


def _flatten(root: Node, feature_names: tuple[str, ...]) -> Expression:
    """Postfix arrays of a nested node, without recursion."""
    ops: list[str] = []
    values: list[float] = []
    features: list[int] = []
    pending: list[tuple[Node, bool]] = [(root, False)]
    while pending:
        node, expanded = pending.pop()
        if node[0] in ("const", "var") or expanded:
            ops.append(node[0])
            values.append(node[1] if node[0] == "const" else 0.0)
            features.append(node[1] if node[0] == "var" else -1)
            continue
        pending.append((node, True))
        pending.extend((argument, False) for argument in reversed(node[1:]))
    return Expression(tuple(ops), np.array(values), np.array(features, dtype=np.int64), feature_names)


def _const(value: float) -> Node:
    return ("const", float(value))


def _finite_const(value: float) -> Node | None:
    return _const(value) if math.isfinite(value) else None


def _is_const(node: Node) -> bool:
    return node[0] == "const"


def _is_sum(node: Node) -> bool:
    return node[0] in ("add", "sub")


def _factor(node: Node) -> tuple[float, Node] | None:
    """(c, e) when node is c * e with a constant c, else None."""
    if node[0] == "mul" and _is_const(node[1]) and not _is_const(node[2]):
        return node[1][1], node[2]
    return None


def _bare_terms(node: Node, depth: int = 0) -> int:
    """How many additive terms of node are neither a constant nor have a constant factor."""
    if _is_const(node) or _factor(node) is not None:
        return 0
    if _is_sum(node) and depth < 64:
        return _bare_terms(node[1], depth + 1) + _bare_terms(node[2], depth + 1)
    return 1


class _Rules:
    """The rewrite rules, applied at the top of each node as it is built bottom-up."""

    def __init__(self, regroup_sums: bool) -> None:
        self.regroup_sums = regroup_sums

    def rebuild(self, expression: Expression) -> Node:
        """The nested form of `expression`, each node simplified as it is built."""
        stack: list[Node] = []
        for op, value, feature in zip(expression.ops, expression.values.tolist(), expression.features.tolist()):
            if op == "const":
                stack.append(("const", value))
            elif op == "var":
                stack.append(("var", feature))
            else:
                arity = OPERATORS[op]
                arguments = stack[len(stack) - arity:]
                del stack[len(stack) - arity:]
                stack.append(self.make(op, *arguments))
        return stack[0]

    def make(self, op: str, *arguments: Node) -> Node:
        """The node op(arguments), simplified at its top."""
        if all(_is_const(argument) for argument in arguments):
            # The evaluator's own numpy function, so the folded constant is the value it would compute.
            with np.errstate(all="ignore"):
                folded = _finite_const(float(FUNCTIONS[op](*(np.float64(argument[1]) for argument in arguments))))
            return folded if folded is not None else (op, *arguments)
        if op == "mul":
            return self.product(*arguments)
        if op in ("add", "sub"):
            return self.sum(op, *arguments)
        if op == "div" and _is_const(arguments[1]):
            inverse = 1.0 / arguments[1][1] if arguments[1][1] != 0.0 else math.inf
            if math.isfinite(inverse):
                return self.make("mul", _const(inverse), arguments[0])
        return (op, *arguments)

    def product(self, left: Node, right: Node) -> Node:
        if _is_const(right):
            left, right = right, left  # the constant first (a * b == b * a exactly)
        if _is_const(left):
            value = left[1]
            if value == 1.0:
                return right
            inner = _factor(right)
            if inner is not None:
                merged = _finite_const(value * inner[0])
                if merged is not None:
                    return self.make("mul", merged, inner[1])
            # Distributing costs two nodes per bare term and saves the two of `value *`.
            if _is_sum(right) and _bare_terms(right) <= 1:
                return self.scale(value, right)
            return ("mul", left, right)
        first, second = _factor(left), _factor(right)
        if first is not None and second is not None:
            merged = _finite_const(first[0] * second[0])
            if merged is not None:
                return self.make("mul", merged, self.make("mul", first[1], second[1]))
        if first is not None:
            return self.make("mul", _const(first[0]), self.make("mul", first[1], right))
        if second is not None:
            return self.make("mul", _const(second[0]), self.make("mul", left, second[1]))
        return ("mul", left, right)

    def scale(self, scale: float, node: Node, depth: int = 0) -> Node:
        """scale * node with the factor pushed into each additive term (as `_bare_terms` walks them)."""
        if _is_const(node):
            return _finite_const(scale * node[1]) or ("mul", _const(scale), node)
        factor = _factor(node)
        if factor is not None:
            return self.make("mul", _const(scale * factor[0]), factor[1])
        if _is_sum(node) and depth < 64:
            return self.make(node[0], self.scale(scale, node[1], depth + 1), self.scale(scale, node[2], depth + 1))
        return ("mul", _const(scale), node)

    def sum(self, op: str, left: Node, right: Node) -> Node:
        if op == "add" and _is_const(left):
            left, right = right, left  # the constant last (a + b == b + a exactly)
        if _is_const(right):
            if right[1] == 0.0:
                return left
            if self.regroup_sums and _is_sum(left) and _is_const(left[2]):
                # (a +- c1) +- c2 -> a + (+-c1 +- c2)
                total = (left[2][1] if left[0] == "add" else -left[2][1]) + (right[1] if op == "add" else -right[1])
                if math.isfinite(total):
                    return self.make("add", left[1], _const(total))
            if right[1] < 0.0:
                return (_FLIP[op], left, _const(-right[1]))  # negating a double is exact
            return (op, left, right)
        if self.regroup_sums and _is_sum(right):
            # a + (b +- c) -> (a + b) +- c;  a - (b +- c) -> (a - b) -+ c
            inner = right[0] if op == "add" else _FLIP[right[0]]
            return self.make(inner, self.make(op, left, right[1]), right[2])
        if self.regroup_sums and _is_sum(left) and _is_const(left[2]):
            # (a +- c) +- b -> (a +- b) +- c: the constant to the end
            return self.make(left[0], self.make(op, left[1], right), left[2])
        factor = _factor(right)
        if factor is not None and factor[0] < 0.0:
            # a + (-c) * b == a - c * b exactly.
            return (_FLIP[op], left, ("mul", _const(-factor[0]), factor[1]))
        return (op, left, right)
