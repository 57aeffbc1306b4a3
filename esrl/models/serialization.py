"""``model.json``: a symbolic V model as plain data.

Format (version 1)::

    {
      "format": "esrl.symbolic_v",
      "version": 1,
      "variables": ["alpha", "alpha_dot"],          # state variable names (identifiers)
      "nodes": [                                     # the expression graph, topological order
        {"op": "var", "index": 0},
        {"op": "const", "value": 1.5},
        {"op": "mul", "args": [0, 1]},               # a primitive of esrl.models.functions
        ...
      ],
      "features": [2, ...],                          # node ids of p_1..p_q
      "coef": [beta_0, beta_1, ..., beta_q],         # bias first
      "actions": [[-2.0], [0.0], [2.0]],             # optional: the action set U (M, m)
      "info": {...}                                  # optional: JSON metadata
    }

Loading never executes code: there is no eval/exec, no ``sympify``/``parse_expr`` of stored
strings and no pickle. Every field is checked and a ValueError names the offending one:

- ``op`` must be ``"var"``, ``"const"`` or a primitive known to
  :func:`esrl.models.functions.get` whose arity equals ``len(args)`` (at most
  :data:`~esrl.models.expression.MAX_ARITY`; ``bent_general_N`` must have N args);
- ``value``, ``coef`` and ``actions`` entries must be finite JSON numbers (no strings, bools,
  nulls, nested containers, NaN/Infinity);
- ``index`` and ``args`` must be integers, ``0 <= index < len(variables)``, every arg an
  earlier node id; ``features`` existing node ids;
- sizes are bounded: :data:`MAX_NODES` nodes, :data:`MAX_FILE_BYTES` per file, etc.;
- unknown keys (top level or in a node) are refused.

``info`` is arbitrary JSON data (it is never interpreted); non-finite floats in it are written as
the strings "NaN"/"Infinity"/"-Infinity" (the esrl.io.atomic convention) and read back as floats.
Entries of ``info`` that cannot be converted to JSON are dropped on save (their keys are listed
under ``info["_dropped"]``).

Writing is atomic (temporary file + rename), so a crash never leaves a half-written model.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from esrl.io.atomic import atomic_file, decode_nonfinite, to_jsonable
from esrl.models import functions
from esrl.models.expression import _BENT_RE, _NAME_RE, MAX_ARITY, ExpressionGraph, lookup_primitive

FORMAT = "esrl.symbolic_v"
VERSION = 1
MAX_NODES = 1_000_000
MAX_FEATURES = 1_000_000
MAX_VARIABLES = 10_000
MAX_ACTIONS = 10_000_000  # entries of the action array
MAX_FILE_BYTES = 512 * 1024 * 1024

_TOP_KEYS = {"format", "version", "variables", "nodes", "features", "coef", "actions", "info"}
_REQUIRED = ("format", "version", "variables", "nodes", "features", "coef")


# --- writing ----------------------------------------------------------------------------------
def _node_to_dict(node) -> dict[str, Any]:
    op, arg = node
    if op == "var":
        return {"op": "var", "index": int(arg)}
    if op == "const":
        return {"op": "const", "value": float(arg)}
    return {"op": op, "args": [int(c) for c in arg]}


def _jsonable_info(info: dict) -> dict:
    out, dropped = {}, []
    for k, v in info.items():
        try:
            out[str(k)] = to_jsonable(v)
        except (TypeError, ValueError):
            dropped.append(str(k))
    if dropped:
        out["_dropped"] = dropped
    return out


def symbolic_v_to_dict(model) -> dict[str, Any]:
    """The model.json content of a :class:`~esrl.models.symbolic.SymbolicV` (JSON-safe)."""
    g = model.graph
    d: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "variables": list(model.variable_names),
        "nodes": [_node_to_dict(n) for n in g.nodes],
        "features": [int(o) for o in g.outputs],
        "coef": [float(c) for c in model.coef],
    }
    if model.actions is not None:
        d["actions"] = np.asarray(model.actions, dtype=np.float64).tolist()
    if model.info:
        d["info"] = _jsonable_info(model.info)
    return d


def _dumps(d: dict[str, Any]) -> str:
    """JSON text with one node per line (readable and compact)."""
    parts = []
    for k, v in d.items():
        if k == "nodes":
            body = ",\n".join("    " + json.dumps(n, allow_nan=False) for n in v)
            text = "[\n" + body + "\n  ]" if v else "[]"
        else:
            text = json.dumps(v, allow_nan=False)
        parts.append(f"  {json.dumps(k)}: {text}")
    return "{\n" + ",\n".join(parts) + "\n}\n"


def save_symbolic_v(model, path: str | os.PathLike) -> Path:
    path = Path(path)
    text = _dumps(symbolic_v_to_dict(model))  # complete before the file system is touched
    with atomic_file(path, "w") as f:
        f.write(text)
    return path


# --- reading ----------------------------------------------------------------------------------
def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _int(v: Any, where: str, lo: int, hi: int) -> int:
    """An integer in [lo, hi)."""
    if not _is_int(v):
        raise ValueError(f"{where}: expected an integer, got {type(v).__name__} {v!r:.80}")
    if not lo <= v < hi:
        raise ValueError(f"{where}: {v} is out of range [{lo}, {hi})")
    return v


def _number(v: Any, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{where}: expected a finite number, got {type(v).__name__} {v!r:.80}")
    try:
        f = float(v)
    except OverflowError:
        raise ValueError(f"{where}: number {v!r:.40} is out of range") from None
    if not math.isfinite(f):
        raise ValueError(f"{where}: expected a finite number, got {f!r}")
    return f


def _list(v: Any, where: str, max_len: int) -> list:
    if not isinstance(v, list):
        raise ValueError(f"{where}: expected a list, got {type(v).__name__} {v!r:.80}")
    if len(v) > max_len:
        raise ValueError(f"{where}: {len(v)} entries exceed the limit of {max_len}")
    return v


def _check_op_name(op: str, where: str, known: frozenset[str]) -> None:
    """A known primitive name (checked before anything else is read from the node)."""
    ok = op in known or (_BENT_RE.fullmatch(op) is not None)
    if not ok or not _NAME_RE.fullmatch(op):
        raise ValueError(f"{where}: unknown function {op!r:.120}; available: "
                         f"{', '.join(functions.available())}, bent_general_N")


def _parse_node(k: int, node: Any, n_vars: int, known: frozenset[str]) -> tuple:
    where = f"nodes[{k}]"
    if not isinstance(node, dict):
        raise ValueError(f"{where}: expected an object {{\"op\": ...}}, got {type(node).__name__} {node!r:.80}")
    if "op" not in node:
        raise ValueError(f"{where}: missing field 'op'")
    op = node["op"]
    if not isinstance(op, str):
        raise ValueError(f"{where}.op: expected a string, got {type(op).__name__} {op!r:.80}")
    if op not in ("var", "const"):
        _check_op_name(op, f"{where}.op", known)
    expected = {"var": {"op", "index"}, "const": {"op", "value"}}.get(op, {"op", "args"})
    extra = set(node) - expected
    if extra:
        raise ValueError(f"{where}: unexpected field(s) {sorted(extra)!r:.120} for op {op!r}")
    missing = expected - set(node)
    if missing:
        raise ValueError(f"{where}: missing field {sorted(missing)[0]!r} (op {op!r})")
    if op == "var":
        return ("var", _int(node["index"], f"{where}.index", 0, n_vars))
    if op == "const":
        return ("const", _number(node["value"], f"{where}.value"))
    args = node["args"]
    args = _list(args, f"{where}.args", MAX_ARITY)
    lookup_primitive(op, len(args), f"{where}.op")
    children = tuple(_int(a, f"{where}.args[{j}]", 0, k) for j, a in enumerate(args))
    return (op, children)


def symbolic_v_from_dict(d: Any, source: str = "model.json"):
    """Build a SymbolicV from parsed model.json data; ValueError names the offending field."""
    from esrl.models.symbolic import SymbolicV, check_variable_names

    if not isinstance(d, dict):
        raise ValueError(f"{source}: expected a JSON object at the top level, got {type(d).__name__}")
    extra = set(d) - _TOP_KEYS
    if extra:
        raise ValueError(f"{source}: unknown field(s) {sorted(extra)!r:.200}")
    for k in _REQUIRED:
        if k not in d:
            raise ValueError(f"{source}: missing field {k!r}")
    if d["format"] != FORMAT:
        raise ValueError(f"{source}: format: expected {FORMAT!r}, got {d['format']!r:.80}")
    if not _is_int(d["version"]) or d["version"] != VERSION:
        raise ValueError(f"{source}: version: expected {VERSION}, got {d['version']!r:.80} (unsupported)")
    try:
        variables = _list(d["variables"], "variables", MAX_VARIABLES)
        if not variables:
            raise ValueError("variables: at least one state variable is needed")
        variables = check_variable_names(variables, len(variables), "variables")
        n_vars = len(variables)
        nodes_raw = _list(d["nodes"], "nodes", MAX_NODES)
        known = frozenset(functions.available())
        nodes = [_parse_node(k, node, n_vars, known) for k, node in enumerate(nodes_raw)]
        feats = _list(d["features"], "features", MAX_FEATURES)
        features = [_int(o, f"features[{j}]", 0, len(nodes)) for j, o in enumerate(feats)]
        coef_raw = _list(d["coef"], "coef", MAX_FEATURES + 1)
        coef = [_number(c, f"coef[{j}]") for j, c in enumerate(coef_raw)]
        if len(coef) != len(features) + 1:
            raise ValueError(f"coef: {len(coef)} entries; expected len(features) + 1 = {len(features) + 1}")
        actions = None
        if d.get("actions") is not None:
            rows = _list(d["actions"], "actions", MAX_ACTIONS)
            parsed = []
            width = None
            for i, row in enumerate(rows):
                row = _list(row, f"actions[{i}]", MAX_ACTIONS)
                if width is None:
                    width = len(row)
                    if width == 0 or width * len(rows) > MAX_ACTIONS:
                        raise ValueError(f"actions: bad size {len(rows)} x {width}")
                elif len(row) != width:
                    raise ValueError(f"actions[{i}]: {len(row)} entries; expected {width} (rectangular array)")
                parsed.append([_number(v, f"actions[{i}][{j}]") for j, v in enumerate(row)])
            actions = np.array(parsed, dtype=np.float64) if parsed else None
        info = d.get("info")
        if info is not None and not isinstance(info, dict):
            raise ValueError(f"info: expected an object, got {type(info).__name__}")
        info = decode_nonfinite(info) if info else {}
    except ValueError as e:
        raise ValueError(f"{source}: {e}") from None
    graph = ExpressionGraph(tuple(nodes), tuple(features), n_vars)
    return SymbolicV(graph, np.array(coef), variables, actions=actions, info=info)


def _reject_constant(name: str) -> Any:
    raise ValueError(f"non-standard JSON constant {name!r} (numbers must be finite)")


def load_symbolic_v(path: str | os.PathLike):
    """Read and validate a model.json (see the module docstring)."""
    path = Path(path)
    size = path.stat().st_size
    if size > MAX_FILE_BYTES:
        raise ValueError(f"{path}: {size} bytes exceed the model.json limit of {MAX_FILE_BYTES}")
    text = path.read_text(encoding="utf-8")
    try:
        data = json.loads(text, parse_constant=_reject_constant)
    except RecursionError:
        raise ValueError(f"{path}: JSON nested too deeply") from None
    except ValueError as e:  # json.JSONDecodeError is a ValueError
        raise ValueError(f"{path}: not valid model.json: {e}") from None
    return symbolic_v_from_dict(data, str(path))
