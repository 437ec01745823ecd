"""`pbf sweep`: the cartesian product of --set KEY=V1,V2,... over a base scene, as scene files.

Each value is read as a TOML value (2, 0.01, true, "cubic", [0.0, -9.81]); a bare word that is
not TOML is taken as a string. Every generated scene is parsed and checked exactly like
`pbf validate`, so a key the schema does not know or a value of the wrong type is refused with the
scene parser's one-line error, before any file is written.
"""

from __future__ import annotations

import copy
import itertools
import json
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import SceneError
from ..scene.parse import parse_scene
from ..scene.schema import Scene


class SweepError(ValueError):
    """A bad --set or base scene (exit code 2)."""


@dataclass
class Axis:
    key: str  # dotted TOML key path, e.g. solver.iterations
    values: list[Any]
    texts: list[str]  # the values as given, for file names


def parse_set(spec: str) -> Axis:
    key, sep, rest = spec.partition("=")
    key = key.strip()
    if not sep or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)+", key):
        raise SweepError(f"--set {spec!r}: expected TABLE.KEY=VALUE[,VALUE...], e.g. "
                         f"solver.iterations=2,4,8")
    texts = _split_values(rest)
    if not texts or any(not t for t in texts):
        raise SweepError(f"--set {spec!r}: expected one or more comma-separated values")
    return Axis(key, [_value(t) for t in texts], texts)


def _split_values(text: str) -> list[str]:
    """Split on commas outside [...] and quotes."""
    out, depth, quote, cur = [], 0, None, ""
    for ch in text:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append(cur.strip())
            cur = ""
            continue
        cur += ch
    out.append(cur.strip())
    return out


def _value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word: a string (the parser says if the key wants something else)


def _set(d: dict, key: str, value: Any) -> None:
    parts = key.split(".")
    for p in parts[:-1]:
        nxt = d.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise SweepError(f"--set {key}: {p} is not a table in the base scene")
        d = nxt
    d[parts[-1]] = value


def sweep(base_path: Path, axes: list[Axis]) -> list[tuple[str, str, Scene]]:
    """[(file name, TOML text, parsed scene)] for every combination; SceneError / SweepError on
    a bad base or a bad combination."""
    try:
        base = tomllib.loads(Path(base_path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SweepError(f"{base_path}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise SweepError(f"{base_path}: cannot read the scene ({e})") from None
    except tomllib.TOMLDecodeError as e:
        raise SweepError(f"{base_path}: TOML syntax error: {e}") from None
    keys = [a.key for a in axes]
    if len(set(keys)) != len(keys):
        raise SweepError(f"--set: a key is given twice ({sorted(k for k in keys if keys.count(k) > 1)[0]})")
    leaves = [k.rsplit(".", 1)[-1] for k in keys]
    labels = [leaf if leaves.count(leaf) == 1 else k.replace(".", "-")
              for leaf, k in zip(leaves, keys)]
    stem = Path(base_path).stem
    out = []
    for combo in itertools.product(*[range(len(a.values)) for a in axes]):
        d = copy.deepcopy(base)
        parts = []
        for a, label, i in zip(axes, labels, combo):
            _set(d, a.key, a.values[i])
            parts.append(f"{label}-{_safe(a.texts[i])}")
        name = "__".join([stem, *parts])
        d.setdefault("scene", {})
        if isinstance(d["scene"], dict):
            d["scene"]["name"] = name
        text = to_toml(d)
        where = f"{name}.toml (--set {', '.join(f'{a.key}={a.texts[i]}' for a, i in zip(axes, combo))})"
        try:
            sc = parse_scene(text, where)
        except SceneError as e:
            raise SceneError(where, e.key, e.message) from None
        out.append((f"{name}.toml", text, sc))
    return out


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.+-]+", "_", text.strip("\"'")).strip("_") or "_"


# --------------------------------------------------------------------------- TOML out


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def to_toml(d: dict, prefix: str = "") -> str:
    """A parsed TOML document written back: keys first, then [tables] and [[arrays of tables]]."""
    tables = lambda v: isinstance(v, list) and v and all(isinstance(x, dict) for x in v)  # noqa: E731
    lines = [f"{k} = {_toml_value(v)}" for k, v in d.items()
             if not isinstance(v, dict) and not tables(v)]
    for k, v in d.items():
        name = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            lines.append(f"\n[{name}]")
            lines.append(to_toml(v, name))
        elif tables(v):
            for item in v:
                lines.append(f"\n[[{name}]]")
                lines.append(to_toml(item, name))
    return "\n".join(x for x in lines if x) + "\n"
