"""Make an engine's expression shorter and easier to read without changing what it says.

Engines such as Operon give every variable its own weight (`w * x`) and wrap the whole model in a
linear scaling `offset + scale * (...)`, so a formula like `0.5 * tanh(2 * u) - 0.3 * v * r` comes
back with half a dozen redundant constants. `simplify` folds them:

- a subtree of constants becomes one constant; `1 * e`, `e * 1`, `e / 1`, `e + 0`, `e - 0` become `e`;
- constants gather at the front of products: `c1 * (c2 * e)` -> `(c1 c2) * e`,
  `(c1 * a) * (c2 * b)` -> `(c1 c2) * (a * b)`, `c1 * a * b` -> `c1 * (a * b)`;
- division by a constant becomes multiplication by its inverse;
- a constant factor distributes over a sum in which at most one term lacks a constant factor:
  `s * (c1 * a - b)` -> `(s c1) * a - s * b` (two nodes fewer for each term that had a factor);
- signs move into the operator: `e + (-c)` -> `e - c`, `a + (-c) * b` -> `a - c * b` (and back
  for `-`); constants go last in sums.

Every rule holds exactly in real arithmetic; in floating point the regrouped products may differ
in the last bits (they are exact when the constants are powers of two). No rule lengthens the tree.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dockxai.symbolic.expression import FUNCTIONS, OPERATORS, Expression

# A node of the nested form: ("const", value), ("var", feature index) or (operator, *arguments).
Node = tuple[Any, ...]



def simplify(expression: Expression, *, max_passes: int = 4) -> Expression:
    """A shorter equivalent of `expression` (see the module docstring); never longer."""
    current = expression
    for _ in range(max_passes):
        simpler = _flatten(_rebuild(current), current.feature_names)
        if simpler == current or simpler.length > current.length:
            break
        current = simpler
    return current


def _rebuild(expression: Expression) -> Node:
    """The nested form of `expression`, each node simplified as it is built (bottom-up)."""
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
            stack.append(_make(op, *arguments))
    return stack[0]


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


def _is_const(node: Node) -> bool:
    return node[0] == "const"


def _factor(node: Node) -> tuple[float, Node] | None:
    """(c, e) when node is c * e with a constant c, else None."""
    if node[0] == "mul" and _is_const(node[1]) and not _is_const(node[2]):
        return node[1][1], node[2]
    return None


def _bare_terms(node: Node, depth: int = 0) -> int:
    """How many additive terms of node are neither a constant nor have a constant factor."""
    if _is_const(node) or _factor(node) is not None:
        return 0
    if node[0] in ("add", "sub") and depth < 64:
        return _bare_terms(node[1], depth + 1) + _bare_terms(node[2], depth + 1)
    return 1


def _scale(scale: float, node: Node, depth: int = 0) -> Node:
    """scale * node with the factor pushed into each additive term (as `_bare_terms` walks them)."""
    if _is_const(node):
        return _make_const(scale * node[1]) or ("mul", _const(scale), node)
    factor = _factor(node)
    if factor is not None:
        return _make("mul", _const(scale * factor[0]), factor[1])
    if node[0] in ("add", "sub") and depth < 64:
        return _make(node[0], _scale(scale, node[1], depth + 1), _scale(scale, node[2], depth + 1))
    return ("mul", _const(scale), node)


def _make_const(value: float) -> Node | None:
    return _const(value) if math.isfinite(value) else None


def _make(op: str, *arguments: Node) -> Node:
    """The node op(arguments), with the rules of the module docstring applied at its top."""
    if all(_is_const(argument) for argument in arguments):
        # The evaluator's own numpy function, so the folded constant is the value it would compute.
        with np.errstate(all="ignore"):
            folded = _make_const(float(FUNCTIONS[op](*(np.float64(argument[1]) for argument in arguments))))
        return folded if folded is not None else (op, *arguments)
    if op == "mul":
        return _make_product(*arguments)
    if op in ("add", "sub"):
        return _make_sum(op, *arguments)
    if op == "div" and _is_const(arguments[1]):
        inverse = 1.0 / arguments[1][1] if arguments[1][1] != 0.0 else math.inf
        if math.isfinite(inverse):
            return _make("mul", _const(inverse), arguments[0])
    return (op, *arguments)


def _make_product(left: Node, right: Node) -> Node:
    if _is_const(right):
        left, right = right, left  # the constant first (a * b == b * a exactly)
    if _is_const(left):
        value = left[1]
        if value == 1.0:
            return right
        inner = _factor(right)
        if inner is not None:
            merged = _make_const(value * inner[0])
            if merged is not None:
                return _make("mul", merged, inner[1])
        # Distributing costs two nodes per bare term and saves the two of `value *`.
        if right[0] in ("add", "sub") and _bare_terms(right) <= 1:
            return _scale(value, right)
        return ("mul", left, right)
    first, second = _factor(left), _factor(right)
    if first is not None and second is not None:
        merged = _make_const(first[0] * second[0])
        if merged is not None:
            return _make("mul", merged, _make("mul", first[1], second[1]))
    if first is not None:
        return _make("mul", _const(first[0]), _make("mul", first[1], right))
    if second is not None:
        return _make("mul", _const(second[0]), _make("mul", left, second[1]))
    return ("mul", left, right)


def _make_sum(op: str, left: Node, right: Node) -> Node:
    if op == "add" and _is_const(left):
        left, right = right, left  # the constant last (a + b == b + a exactly)
    if _is_const(right):
        if right[1] == 0.0:
            return left
        if right[1] < 0.0:
            return ("sub" if op == "add" else "add", left, _const(-right[1]))
        return (op, left, right)
    factor = _factor(right)
    if factor is not None and factor[0] < 0.0:
        # a + (-c) * b == a - c * b exactly: negating a double is exact.
        flipped = "sub" if op == "add" else "add"
        return (flipped, left, ("mul", _const(-factor[0]), factor[1]))
    return (op, left, right)
