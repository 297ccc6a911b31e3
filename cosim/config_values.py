"""The value checks of configuration keys (``cosim.config.SCHEMA``): numbers (with arithmetic such as
``2*pi``), ranges, choices, vectors and matrices, the FMU's parameter values, reference terms; each takes
(key, value), returns the normalised value or raises ``ConfigError`` naming the key, the value and what
is allowed."""
from __future__ import annotations

import ast
import math
import operator
from typing import Any


class ConfigError(ValueError):
    """A configuration key or value is not acceptable."""


# -- value parsers ------------------------------------------------------------------------------
_OPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv,
        ast.USub: operator.neg, ast.UAdd: operator.pos, ast.Pow: operator.pow}


def _eval_number(text: str) -> float:
    """A number or a small arithmetic expression in numbers and ``pi`` ("2*pi", "pi/2")."""
    def ev(node):
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)):
            return float(node.value)
        if isinstance(node, ast.Name) and node.id == "pi":
            return math.pi
        if isinstance(node, ast.BinOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](ev(node.left), ev(node.right))
        if isinstance(node, ast.UnaryOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](ev(node.operand))
        raise ValueError(text)
    return ev(ast.parse(text.strip(), mode="eval"))


def _number(key, v):
    if isinstance(v, bool):
        raise ConfigError(f"{key} = {v!r}: expected a number")
    if isinstance(v, str):
        try:
            v = _eval_number(v)
        except (ValueError, SyntaxError, ZeroDivisionError):
            raise ConfigError(f"{key} = {v!r}: expected a number or an expression in numbers and pi "
                              f"such as \"2*pi\"") from None
    if not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(f"{key} = {v!r}: expected a finite number")
    return float(v)


def positive(key, v):
    v = _number(key, v)
    if v <= 0:
        raise ConfigError(f"{key} = {v!r}: must be > 0")
    return v


def nonnegative(key, v):
    v = _number(key, v)
    if v < 0:
        raise ConfigError(f"{key} = {v!r}: must be ≥ 0")
    return v


def probability(key, v):
    v = _number(key, v)
    if not 0.0 <= v <= 1.0:
        raise ConfigError(f"{key} = {v!r}: must be a probability in [0, 1]")
    return v


def integer(lo: int, hi: int | None = None):
    def check(key, v):
        if isinstance(v, bool) or not isinstance(v, int):
            if isinstance(v, float) and v.is_integer():
                v = int(v)
            else:
                raise ConfigError(f"{key} = {v!r}: expected an integer")
        if v < lo or (hi is not None and v > hi):
            allowed = f"≥ {lo}" if hi is None else f"in [{lo}, {hi}]"
            raise ConfigError(f"{key} = {v!r}: must be an integer {allowed}")
        return v
    return check


def choice(*options):
    def check(key, v):
        if v not in options:
            raise ConfigError(f"{key} = {v!r}: must be one of {', '.join(map(repr, options))}")
        return v
    return check


def _compute_time(key, v):
    if v == "measured":
        return v
    try:
        return nonnegative(key, v)
    except ConfigError:
        raise ConfigError(f"{key} = {v!r}: expected seconds ≥ 0 or \"measured\"") from None


def text(key, v):
    if not isinstance(v, str):
        raise ConfigError(f"{key} = {v!r}: expected a string")
    return v


def boolean(key, v):
    if not isinstance(v, bool):
        raise ConfigError(f"{key} = {v!r}: expected true or false")
    return v


def optional(check):
    def opt(key, v):
        return None if v is None or v == "" or v == "none" else check(key, v)
    return opt


def vector(key, v):
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        v = [v]
    if not isinstance(v, list):
        raise ConfigError(f"{key} = {v!r}: expected a list of numbers")
    return [_number(f"{key}[{i}]", e) for i, e in enumerate(v)]


def matrix(key, v):
    if not isinstance(v, list) or not v or not all(isinstance(r, list) for r in v):
        raise ConfigError(f"{key} = {v!r}: expected a square matrix as a list of rows, e.g. [[0, 1], [-50, -15]]")
    rows = [vector(f"{key}[{i}]", r) for i, r in enumerate(v)]
    if any(len(r) != len(rows) for r in rows):
        raise ConfigError(f"{key} = {v!r}: must be square ({len(rows)} rows of {len(rows)} numbers)")
    return rows


def _names(key, v):
    if not isinstance(v, list) or not all(isinstance(e, str) for e in v):
        raise ConfigError(f"{key} = {v!r}: expected a list of variable names, e.g. [\"x[1]\", \"x[2]\"]")
    return v


def _parameter_value(key, v):
    """plant.parameters.NAME: a number, a boolean or a (nested) list of numbers (FMI 3.0 arrays)."""
    if isinstance(v, bool):
        return v
    if isinstance(v, list):
        flat = []
        def walk(e, path):
            if isinstance(e, list):
                for i, x in enumerate(e):
                    walk(x, f"{path}[{i}]")
            else:
                flat.append(_number(path, e))
        walk(v, key)
        return v if flat else []
    return _number(key, v)


#: dotted keys under these prefixes are free-form (the FMU's own variable names)
DYNAMIC_PREFIXES = {"plant.parameters.": _parameter_value}


def harmonic_terms(key, v):
    """A list of [amplitude, omega] pairs."""
    if not isinstance(v, list) or not all(isinstance(t, list) and len(t) == 2 for t in v):
        raise ConfigError(f"{key} = {v!r}: expected a list of [amplitude, omega] pairs, e.g. [[1.0, 10.0]]")
    return [[_number(f"{key}[{i}][0]", a), _number(f"{key}[{i}][1]", w)] for i, (a, w) in enumerate(v)]
