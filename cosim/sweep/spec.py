"""A sweep spec: a base configuration and axes over any configuration keys, expanded into points.

A spec is a TOML file::

    name = "mu-bits"                        # optional: the runs' config source is "<name>#<point>"
    record = [0, {"control.mu" = 0.002}]    # optional: points that also write a rerun recording, by point
                                            # number or by axis values (top-level keys come before tables)
    [base]
    config = "paper"                        # a preset, or a config file (relative to the spec's folder)
    set = {"plant.model" = "exact", "sim.periods" = 50}

    [axes]                                  # the Cartesian product of these axes and of every [[zip]] group
    "control.mu" = {logspace = [1e-4, 1e-1, 7]}
    "sim.seed" = {range = [1, 5]}

    [[zip]]                                 # one factor of the product: the i-th point takes each axis' i-th value
    "channel.value_coding" = ["float32", "uniform", "uniform"]
    "channel.value_bits" = [12, 8, 4]

An axis is any key of ``cosim keys`` (``channel.*`` and ``plant.parameters.*`` too), quoted or as dotted
TOML keys, and its values are one of

* a list: each element is one value (a list-valued key such as ``plant.x0`` takes a list of lists);
* ``{linspace = [a, b, n]}``: n values from a to b, evenly spaced;
* ``{logspace = [a, b, n]}``: n values from a to b, evenly spaced in log — a and b are the end *values*
  (1e-4, not −4), as in ``numpy.geomspace``;
* ``{range = [a, b]}`` or ``{range = [a, b, step]}``: the integers a..b, both included (seeds);
* ``{values = [...]}``: the same as a plain list.

Paths in configuration values (``plant.fmu``, ``channel.signing_key_file``) are read as ``cosim run`` reads
them, from the current directory.  A point already in the results table does not run again, so a ``record``
entry added later records only once its row is deleted.  Computed values are rounded to 15 significant
digits (0.30000000000000004 → 0.3), so a ``record`` entry can name them.  Points are numbered from 0 in the
order of the factors as written ([axes] in file order, then each [[zip]] group), the first factor varying
slowest.

``expand`` checks everything before anything runs — unknown keys and entries, bad values, empty axes, zip
groups of unequal lengths, a key on two axes, every point's whole configuration through
``cosim.config.resolve`` (cross-key rules such as K ≤ N), points that come out as the same configuration,
``record`` entries that match no point — and raises one ``SpecError`` naming the file, the axis, the key and
the point.
"""
from __future__ import annotations

import itertools
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..config import DYNAMIC_PREFIXES, PRESETS, SCHEMA, Config, ConfigError, check_known, flatten, resolve
from .table import config_hash

#: the spec's own entries
ENTRIES = ("name", "record", "base", "axes", "zip")
#: the range forms of an axis
RANGES = ("linspace", "logspace", "range", "values")
FORMS = "[v1, v2, ...], {linspace = [a, b, n]}, {logspace = [a, b, n]}, {range = [a, b]} or {range = [a, b, step]}"
#: more points than this is a mistake in the spec, not a sweep
MAX_POINTS = 1_000_000


class SpecError(ConfigError):
    """A sweep spec that cannot run as written (raised before the first run)."""


@dataclass(frozen=True)
class Axis:
    """One swept key and its values as written (or computed from a range)."""
    key: str
    values: tuple
    where: str                          # "[axes]" or "[[zip]] 2"


@dataclass
class Spec:
    """A parsed spec: the base configuration and the factors of the product (one axis, or a zip group)."""
    origin: str                         # the file, for messages
    name: str
    base: Config
    factors: list[list[Axis]]
    record: list = field(default_factory=list)

    @property
    def axes(self) -> list[Axis]:
        return [a for f in self.factors for a in f]

    def size(self) -> int:
        return math.prod(len(f[0].values) for f in self.factors)


@dataclass(frozen=True)
class Point:
    """One run of the sweep: its number, its axis values (resolved), the whole configuration and its hash."""
    index: int
    axes: dict[str, Any]
    config: Config
    hash: str
    record: bool = False

    def describe(self) -> str:
        return ", ".join(f"{k} = {v!r}" for k, v in self.axes.items()) or "the base"


def read_spec(path: str | Path) -> Spec:
    """Parse a spec file (shapes only; ``expand`` checks the values)."""
    p = Path(path)
    if not p.is_file():
        raise SpecError(f"sweep spec {str(p)!r} does not exist")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"sweep spec {str(p)!r} is not valid TOML: {e}") from None
    return spec_from_dict(data, origin=str(p), root=p.parent)


def spec_from_dict(data: dict[str, Any], origin: str = "<spec>", root: Path = Path(".")) -> Spec:
    """A spec from its TOML tables as a dict (studies build one in code the same way)."""
    unknown = [k for k in data if k not in ENTRIES]
    if unknown:
        raise SpecError(f"{origin}: unknown entry {unknown[0]!r} (a spec has {', '.join(ENTRIES)}; "
                        "configuration keys go in [base] set or [axes])")
    base = _base(data.get("base", {}), origin, root)
    axes_table = data.get("axes", {})
    zips = data.get("zip", [])
    if not isinstance(axes_table, dict):
        raise SpecError(f"{origin}: axes must be a table ([axes] with key = values lines)")
    if isinstance(zips, dict):
        zips = [zips]
    if not isinstance(zips, list) or not all(isinstance(z, dict) for z in zips):
        raise SpecError(f"{origin}: zip must be tables ([[zip]] groups of key = values lines)")
    factors = [[a] for a in _axes(axes_table, "[axes]", origin)]
    for g, z in enumerate(zips, 1):
        group = _axes(z, f"[[zip]] {g}", origin)
        if not group:
            raise SpecError(f"{origin}: [[zip]] {g} has no axes")
        first = group[0]
        for a in group[1:]:
            if len(a.values) != len(first.values):
                raise SpecError(f"{origin}: [[zip]] {g}: axis {a.key!r} has {len(a.values)} values but "
                                f"{first.key!r} has {len(first.values)}: the axes of a zip group change together "
                                "and need equal lengths")
        factors.append(group)
    seen: dict[str, str] = {}
    for a in (a for f in factors for a in f):
        if a.key in seen:
            raise SpecError(f"{origin}: key {a.key!r} is an axis in {seen[a.key]} and in {a.where}")
        seen[a.key] = a.where
    record = data.get("record", [])
    if not isinstance(record, list):
        record = [record]
    name = data.get("name", Path(origin).stem if origin != "<spec>" else "sweep")
    if not isinstance(name, str) or not name:
        raise SpecError(f"{origin}: name = {name!r}: expected a non-empty string")
    spec = Spec(origin, name, base, factors, record)
    if spec.size() > MAX_POINTS:
        raise SpecError(f"{origin}: {spec.size()} points: more than {MAX_POINTS} (check the ranges' n)")
    return spec


def _base(table: Any, origin: str, root: Path) -> Config:
    if not isinstance(table, dict):
        raise SpecError(f"{origin}: base must be a table ([base] with config = ... and set = {{...}})")
    extra = [k for k in table if k not in ("config", "set")]
    if extra:
        raise SpecError(f"{origin}: [base] {extra[0]!r}: [base] has config (a preset or a config file) and set "
                        "(a table of key = value)")
    source = table.get("config", "paper")
    overrides = table.get("set", {})
    if not isinstance(overrides, dict):
        raise SpecError(f"{origin}: [base] set = {overrides!r}: expected a table, "
                        "e.g. set = {\"plant.model\" = \"exact\"}")
    try:
        if not isinstance(source, str):
            raise ConfigError(f"config = {source!r}: expected a preset name or a config file path")
        if source in PRESETS:
            return resolve(source, overrides=flatten(overrides), source=source)
        path = Path(source) if Path(source).is_absolute() else root / source
        if not path.is_file():
            raise ConfigError(f"config = {source!r}: neither a preset ({', '.join(PRESETS)}) nor a config file "
                              f"(no file {str(path)!r})")
        return resolve(None, file=path, overrides=flatten(overrides))
    except ConfigError as e:
        raise SpecError(f"{origin}: [base]: {e}") from None


def _check_value(key: str, value: Any) -> Any:
    """``value`` through the check of ``key`` alone (the cross-key rules need the whole point)."""
    if key in SCHEMA:
        return SCHEMA[key].check(key, value)
    prefix = next(p for p in DYNAMIC_PREFIXES if key.startswith(p))
    return DYNAMIC_PREFIXES[prefix](key, value)


def _known(key: str) -> bool:
    try:
        check_known(key)
        return True
    except ConfigError:
        return False


def _axes(table: dict[str, Any], where: str, origin: str, prefix: str = "") -> list[Axis]:
    """The axes of a table, dotted TOML keys flattened down to a configuration key."""
    out = []
    for k, raw in table.items():
        key = prefix + k
        if isinstance(raw, dict) and not _known(key):
            word = next(iter(raw)) if len(raw) == 1 else None
            if word in RANGES and not _known(f"{key}.{word}"):   # a range under a key that does not exist
                _check_key(key, where, origin)
            out += _axes(raw, where, origin, key + ".")
            continue
        _check_key(key, where, origin)
        out.append(Axis(key, tuple(_values(key, raw, f"{origin}: {where}: axis {key!r}")), where))
    return out


def _check_key(key: str, where: str, origin: str) -> None:
    try:
        check_known(key)
    except ConfigError as e:
        raise SpecError(f"{origin}: {where}: axis {key!r}: {e}") from None


def _values(key: str, raw: Any, at: str) -> list:
    if isinstance(raw, dict):
        if len(raw) != 1 or next(iter(raw)) not in RANGES:
            raise SpecError(f"{at} = {raw!r}: expected {FORMS}")
        form, arg = next(iter(raw.items()))
        values = _range(form, arg, at)
    elif isinstance(raw, list):
        values = list(raw)
    else:
        raise SpecError(f"{at} = {raw!r}: expected {FORMS} (a single value belongs in [base] set)")
    if not values:
        raise SpecError(f"{at} has no values")
    return values


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _round(v: float) -> float:
    return float(f"{v:.15g}")


def _range(form: str, arg: Any, at: str) -> list:
    if form == "values":
        if not isinstance(arg, list):
            raise SpecError(f"{at}: values = {arg!r}: expected a list")
        return list(arg)
    if form == "range":
        if (not isinstance(arg, list) or len(arg) not in (2, 3)
                or not all(isinstance(v, int) and not isinstance(v, bool) for v in arg)):
            raise SpecError(f"{at}: range = {arg!r}: expected [a, b] or [a, b, step] in integers (a..b, both included)")
        a, b, step = (*arg, 1) if len(arg) == 2 else arg
        if step == 0:
            raise SpecError(f"{at}: range = {arg!r}: the step must not be 0")
        values = list(range(a, b + (1 if step > 0 else -1), step))
        if not values:
            raise SpecError(f"{at}: range = {arg!r} is empty (a step of -1 counts down)")
        return values
    if not isinstance(arg, list) or len(arg) != 3 or not _number(arg[0]) or not _number(arg[1]) \
            or not isinstance(arg[2], int) or isinstance(arg[2], bool) or arg[2] < 1:
        raise SpecError(f"{at}: {form} = {arg!r}: expected [a, b, n]: two numbers and a count n ≥ 1")
    a, b, n = float(arg[0]), float(arg[1]), arg[2]
    if form == "logspace":
        if a <= 0 or b <= 0:
            raise SpecError(f"{at}: logspace = {arg!r}: a and b are the end values and must be > 0 (they are "
                            "values, not exponents: write 1e-4, not -4)")
        la, lb = math.log(a), math.log(b)
        inner = [_round(math.exp(la + (lb - la) * i / (n - 1))) for i in range(1, n - 1)]
    else:
        inner = [_round(a + (b - a) * i / (n - 1)) for i in range(1, n - 1)]
    return [arg[0]] if n == 1 else [arg[0], *inner, arg[1]]


def expand(spec: Spec) -> list[Point]:
    """Every point of ``spec``, each configuration resolved and hashed; the first problem as a ``SpecError``."""
    origin, base = spec.origin, spec.base.values
    for a in spec.axes:                  # each value through its key's own check: a problem here is this axis'
        for i, v in enumerate(a.values):
            try:
                _check_value(a.key, v)
            except ConfigError as e:
                raise SpecError(f"{origin}: {a.where}: axis {a.key!r}, value {i + 1} of {len(a.values)} ({v!r}): "
                                f"{e}") from None
    points: list[Point] = []
    first_error, failures = None, 0
    factors = [range(len(f[0].values)) for f in spec.factors]
    for index, choice in enumerate(itertools.product(*factors)):
        raw = {a.key: a.values[i] for f, i in zip(spec.factors, choice) for a in f}
        try:
            cfg = resolve(None, overrides={**base, **raw}, source=f"{spec.name}#{index}")
        except ConfigError as e:
            failures += 1
            if first_error is None:
                named = [k for k in raw if k in str(e)]
                where = ", ".join(f"{k} = {v!r}" for k, v in raw.items())
                first_error = (f"{origin}: point {index} ({where}; points 0..{spec.size() - 1}): {e}"
                               + (f" (ax{'es' if len(named) > 1 else 'is'} {', '.join(map(repr, named))})"
                                  if named else ""))
            continue
        points.append(Point(index, {k: cfg[k] for k in raw}, cfg, config_hash(cfg)))
    if first_error:
        more = f" (and {failures - 1} more points fail)" if failures > 1 else ""
        raise SpecError(first_error + more)
    seen: dict[str, Point] = {}
    for p in points:
        if p.hash in seen:
            q = seen[p.hash]
            raise SpecError(f"{origin}: points {q.index} ({q.describe()}) and {p.index} ({p.describe()}) are the "
                            "same configuration: an axis repeats a value")
        seen[p.hash] = p
    chosen = _recorded(spec, points)
    return [Point(p.index, p.axes, p.config, p.hash, p.index in chosen) for p in points]


def _recorded(spec: Spec, points: list[Point]) -> set[int]:
    """The point numbers ``record`` names: numbers, or tables of axis values every chosen point has."""
    chosen: set[int] = set()
    keys = {a.key for a in spec.axes}
    for j, entry in enumerate(spec.record):
        at = f"{spec.origin}: record[{j}] = {entry!r}"
        if isinstance(entry, int) and not isinstance(entry, bool):
            if not 0 <= entry < len(points):
                raise SpecError(f"{at}: no such point (points are numbered 0..{len(points) - 1})")
            chosen.add(entry)
        elif isinstance(entry, dict) and entry:
            entry = flatten(entry)
            for k in entry:
                if k not in keys:
                    raise SpecError(f"{at}: {k!r} is not an axis (axes: {', '.join(sorted(keys))})")
            match = {p.index for p in points if all(p.axes[k] == v for k, v in entry.items())}
            if not match:
                raise SpecError(f"{at}: matches no point")
            chosen |= match
        else:
            raise SpecError(f"{at}: expected a point number or a table of axis values, e.g. {{\"sim.seed\" = 1}}")
    return chosen
