"""YAML configuration: safe loading and schema validation, in one place.

A schema is a nested ``dict`` mapping each allowed key to either a :class:`Field` or a
nested schema (a sub-section). Unknown keys, wrong types and out-of-range values raise
:class:`ConfigError` naming the dotted key (``sky.noise.f090.white_uk_arcmin``), before
any work starts. Defaults fill in missing keys.

:func:`validate_config` turns the validated mapping into a frozen, typed dataclass read
by attribute (``cfg.sims.n_rdn0``): one class per schema section, made once from the
schema, lists frozen to tuples and free-form mappings to read-only mappings.
:func:`as_dict` gives the plain mapping back (for output files and cache keys; its
:func:`config_hash` equals the dict's). The shared schema pieces — :func:`positive`,
:func:`at_least`, :func:`increasing_edges` — are defined here once (``docs/conventions.md``,
"Configuration objects").
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
import types
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import yaml

__all__ = [
    "ConfigError", "Field", "load_yaml", "validate", "validate_config", "as_dict", "freeze",
    "config_hash", "merge", "positive", "at_least", "increasing_edges", "is_increasing_edges",
]


class ConfigError(ValueError):
    """A configuration problem; the message names the offending key."""


_NO_DEFAULT = object()


@dataclass(frozen=True)
class Field:
    """One configuration value.

    ``kind``: a type or tuple of types (``float`` accepts ints; ``bool`` is never taken
    for a number). ``check``: optional predicate, with ``why`` the message if it fails.
    ``choices``: allowed values. ``default``: used when the key is missing (required if
    not given). ``nullable``: None allowed. Numbers must be finite — a NaN or ±inf, also
    inside a list or mapping value, is refused; ``allow_inf``: ±inf accepted (NaN never).
    """

    kind: type | tuple = object
    default: Any = _NO_DEFAULT
    check: Callable[[Any], bool] | None = None
    why: str = "invalid value"
    choices: tuple | None = None
    nullable: bool = False
    doc: str = ""
    allow_inf: bool = False

    @property
    def required(self) -> bool:
        return self.default is _NO_DEFAULT


def _type_ok(value, kind) -> bool:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if isinstance(value, bool) and bool not in kinds:
        return False
    if float in kinds and isinstance(value, int):
        return True
    return isinstance(value, kinds)


def _non_finite(value, allow_inf: bool):
    """The first non-finite float in ``value`` (a number, or plain lists, tuples and
    mappings of them; arrays are not searched), or None."""
    if isinstance(value, float):
        bad = math.isnan(value) or (math.isinf(value) and not allow_inf)
        return value if bad else None
    if isinstance(value, dict):
        value = list(value.values())
    if isinstance(value, (list, tuple)):
        for v in value:
            bad = _non_finite(v, allow_inf)
            if bad is not None:
                return bad
    return None


def load_yaml(path) -> dict:
    """Read a YAML mapping with ``yaml.safe_load``; ConfigError naming the file when it is
    missing, a folder, unreadable, not text, not valid YAML or not a mapping."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"config file {path} is a folder, not a file")
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file {path} is not valid YAML: {exc}") from exc
    except UnicodeDecodeError as exc:
        why = f"{exc.reason} at byte {exc.start}"
        raise ConfigError(f"config file {path} is not a text file ({why})") from exc
    except OSError as exc:
        raise ConfigError(f"config file {path} cannot be read: {exc.strerror or exc}") from exc
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a mapping at the top level")
    return data


def validate(cfg: dict | None, schema: dict, prefix: str = "") -> dict:
    """Return a validated copy of ``cfg`` with defaults filled in (see module doc)."""
    cfg = {} if cfg is None else cfg
    if not isinstance(cfg, dict):
        raise ConfigError(f"{prefix.rstrip('.') or 'config'} must be a mapping, got {type(cfg).__name__}")
    unknown = sorted(set(cfg) - set(schema))
    if unknown:
        import difflib

        bad = str(unknown[0])
        near = difflib.get_close_matches(bad, [str(k) for k in schema], n=1, cutoff=0.6)
        hint = f" (did you mean {prefix}{near[0]}?)" if near else ""
        raise ConfigError(
            f"unknown config key {prefix}{bad}{hint}; allowed here: {', '.join(sorted(map(str, schema)))}"
        )
    out = {}
    for key, spec in schema.items():
        name = f"{prefix}{key}"
        if isinstance(spec, dict):
            out[key] = validate(cfg.get(key), spec, prefix=f"{name}.")
            continue
        if key not in cfg:
            if spec.required:
                raise ConfigError(f"missing required config key {name}")
            out[key] = copy.deepcopy(spec.default)
            continue
        value = cfg[key]
        if value is None and spec.nullable:
            out[key] = None
            continue
        if not _type_ok(value, spec.kind):
            kinds = spec.kind if isinstance(spec.kind, tuple) else (spec.kind,)
            raise ConfigError(
                f"config key {name} must be {' or '.join(k.__name__ for k in kinds)}, got {value!r}"
            )
        bad = _non_finite(value, spec.allow_inf)
        if bad is not None:
            what = "be finite" if isinstance(value, float) else "hold finite numbers only"
            raise ConfigError(f"config key {name} must {what}, got {bad!r}")
        if spec.choices is not None and value not in spec.choices:
            raise ConfigError(f"config key {name} must be one of {list(spec.choices)}, got {value!r}")
        if spec.check is not None and not spec.check(value):
            raise ConfigError(f"config key {name}: {spec.why}, got {value!r}")
        out[key] = float(value) if spec.kind is float else copy.deepcopy(value)
    return out


def merge(base: dict, override: dict) -> dict:
    """Recursive dict merge (override wins); neither input is modified."""
    out = copy.deepcopy(base)
    for k, v in (override or {}).items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _canonical(obj):
    """A JSON-able form of ``obj`` in which arrays are represented by a digest of their
    bytes, dtype and shape (never by numpy's abbreviated printing)."""
    import numpy as np

    if dataclasses.is_dataclass(obj) and not isinstance(obj, type) or isinstance(obj, types.MappingProxyType):
        obj = as_dict(obj)
    if isinstance(obj, dict):
        return {str(k): _canonical(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_canonical(v) for v in obj]
    if isinstance(obj, np.ndarray) or isinstance(obj, np.generic) and not isinstance(obj, np.bool_):
        a = np.ascontiguousarray(obj)
        h = hashlib.sha256()
        h.update(str(a.dtype.str).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
        return {"__array__": h.hexdigest()}
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, Path):
        return str(obj)
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    raise TypeError(f"cannot hash a config value of type {type(obj).__name__}: {obj!r}")


def config_hash(cfg) -> str:
    """Stable short hash of a config (nested dicts/lists of scalars, strings, paths and
    numpy arrays), for cache keys. Arrays are hashed by their bytes, dtype and shape."""
    blob = json.dumps(_canonical(cfg), sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


# ------------------------------------------------------------------ shared schema pieces
def is_increasing_edges(v, positive_start: bool = True) -> bool:
    """A list of ≥ 2 real numbers, strictly increasing (and starting above 0)."""
    return (isinstance(v, (list, tuple)) and len(v) >= 2
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
            and all(b > a for a, b in zip(v, v[1:]))
            and (not positive_start or v[0] > 0))


def increasing_edges(default, positive_start: bool = True, **kw) -> Field:
    """Bin edges in multipole: an increasing list (of positive multipoles)."""
    why = "must be an increasing list of positive multipoles" if positive_start \
        else "must be an increasing list of at least two numbers"
    return Field(list, default=default, check=lambda v: is_increasing_edges(v, positive_start),
                 why=why, **kw)


def positive(kind=float, **kw) -> Field:
    """A number > 0."""
    return Field(kind, check=lambda v: v > 0, why="must be > 0", **kw)


def at_least(minimum, kind=int, **kw) -> Field:
    """A number ≥ ``minimum``."""
    return Field(kind, check=lambda v, m=minimum: v >= m, why=f"must be ≥ {minimum}", **kw)


# ------------------------------------------------------------------ config objects
_CLASSES: dict = {}


def _annotation(spec: Field):
    kinds = spec.kind if isinstance(spec.kind, tuple) else (spec.kind,)
    kinds = tuple(tuple if k is list else (types.MappingProxyType if k is dict else k) for k in kinds)
    ann = kinds[0] if len(kinds) == 1 else kinds
    return ann


def _section_class(schema: dict, name: str):
    """The frozen dataclass of one schema section (made once per schema object)."""
    key = (id(schema), name)
    cls = _CLASSES.get(key)
    if cls is None:
        fields = []
        for k, spec in schema.items():
            if not str(k).isidentifier():
                raise TypeError(f"schema key {k!r} of {name} is not an attribute name")
            sub = _section_class(spec, f"{name}_{k}") if isinstance(spec, dict) else None
            fields.append((k, sub if sub is not None else _annotation(spec)))
        cls = dataclasses.make_dataclass(name, fields, frozen=True)
        cls.__doc__ = f"Validated configuration section {name} (attributes: {', '.join(schema)})."
        _CLASSES[key] = (cls, schema)  # keep the schema alive so its id stays unique
        return cls
    return cls[0]


def freeze(value):
    """Lists → tuples and mappings → read-only mappings, recursively."""
    if isinstance(value, dict):
        return types.MappingProxyType({k: freeze(v) for k, v in value.items()})
    if isinstance(value, (list, tuple)):
        return tuple(freeze(v) for v in value)
    return value


def _build(validated: dict, schema: dict, name: str):
    cls = _section_class(schema, name)
    kw = {k: _build(validated[k], spec, f"{name}_{k}") if isinstance(spec, dict) else freeze(validated[k])
          for k, spec in schema.items()}
    return cls(**kw)


def validate_config(cfg: dict | None, schema: dict, name: str = "Config", prefix: str = ""):
    """Validate ``cfg`` against ``schema`` (as :func:`validate`) and return it as a frozen
    dataclass named ``name`` (nested sections are nested frozen dataclasses)."""
    if dataclasses.is_dataclass(cfg) and not isinstance(cfg, type):
        cfg = as_dict(cfg)
    return _build(validate(cfg, schema, prefix=prefix), schema, name)


def as_dict(obj):
    """The plain form of a config object: dataclasses and read-only mappings → dicts,
    tuples → lists (recursively); other values unchanged."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: as_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (dict, types.MappingProxyType)):
        return {k: as_dict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [as_dict(v) for v in obj]
    return obj
