"""Typed configuration: TOML files parsed once into frozen dataclasses, validated in one place.

Every field is declared with :func:`param`, which carries its documentation (with units) and its
allowed range. :func:`parse` walks a dataclass type and a raw mapping together and raises a
:class:`~lcpipe.errors.ConfigError` naming the file, the dotted key and the bad value for an
unknown key, a wrong type or an out-of-range value. Dotted overrides
(``traffic.departure_interval_s=[4,8]``) are applied to the raw mapping before validation, so
they are checked exactly like file values.

This module holds the machinery and the scenario (simulator) config; the training and evaluation
configs are declared beside their stages with the same machinery.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, TypeVar

import tomli_w

from lcpipe.errors import ConfigError

T = TypeVar("T")


def param(
    default: Any,
    doc: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    ordered: bool = False,
) -> Any:
    """Declare a config field: its default, its documentation (with units) and its range.

    ``lo``/``hi`` bound a number (or every element of a tuple) inclusively; ``ordered`` requires a
    tuple's elements to be non-decreasing (a ``[low, high]`` range).
    """
    metadata = {"doc": doc, "lo": lo, "hi": hi, "ordered": ordered}
    if isinstance(default, (list, dict)):
        raise TypeError("use a tuple for sequence defaults so configs stay immutable")
    return dataclasses.field(default=default, metadata=metadata)


# ---------------------------------------------------------------------------------------------
# Scenario config (the simulator stage)
# ---------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class CurveConfig:
    """A constant-radius arc of the road reference line."""

    start_m: float = param(0.0, "arc length where the curve begins [m]", lo=0.0)
    length_m: float = param(100.0, "arc length of the curve [m]", lo=0.0)
    radius_m: float = param(
        500.0, "signed radius [m]; positive turns left, negative turns right", lo=-1e6, hi=1e6
    )


@dataclasses.dataclass(frozen=True)
class RoadConfig:
    n_lanes: int = param(3, "number of lanes in one direction", lo=1, hi=8)
    length_m: float = param(1000.0, "length of the road segment [m]", lo=50.0, hi=100_000.0)
    lane_width_m: float = param(3.75, "lane width [m]", lo=2.0, hi=6.0)
    curves: tuple[CurveConfig, ...] = param(
        (), "constant-radius arcs; the road is straight elsewhere"
    )


@dataclasses.dataclass(frozen=True)
class TrafficConfig:
    departure_interval_s: tuple[float, float] = param(
        (5.0, 10.0), "per-lane departure interval, uniform in [low, high] [s]", lo=0.1, ordered=True
    )
    desired_speed_kmh: tuple[float, float] = param(
        (80.0, 120.0), "desired speed v0, uniform in [low, high] [km/h]", lo=1.0, ordered=True
    )
    initial_speed_kmh: tuple[float, float] = param(
        (60.0, 100.0),
        "speed at departure, uniform in [low, high], capped at v0 and at the safe speed [km/h]",
        lo=0.0,
        ordered=True,
    )
    vehicle_length_m: float = param(5.0, "vehicle length [m]", lo=1.0, hi=30.0)
    vehicle_width_m: float = param(1.8, "vehicle width [m]", lo=0.5, hi=3.0)


@dataclasses.dataclass(frozen=True)
class IdmConfig:
    """IDM parameters (Treiber, Hennecke, Helbing 2000) and the variant used."""

    model: Literal["idm", "idm_plus"] = param(
        "idm_plus",
        "car-following model: 'idm' (Treiber et al. 2000) or 'idm_plus' (Schakel et al. 2010)",
    )
    accel_max_mps2: float = param(1.4, "maximum acceleration a [m/s^2]", lo=0.01, hi=10.0)
    decel_comfort_mps2: float = param(2.0, "comfortable deceleration b [m/s^2]", lo=0.01, hi=10.0)
    time_headway_s: float = param(1.2, "safe time headway T [s]", lo=0.0, hi=10.0)
    min_gap_m: float = param(2.0, "jam distance s0 [m]", lo=0.0, hi=50.0)
    accel_exponent: float = param(4.0, "free-road exponent delta [-]", lo=1.0, hi=10.0)
    decel_max_mps2: float = param(
        9.0, "physical braking limit; IDM output is clipped to -decel_max [m/s^2]", lo=0.1, hi=15.0
    )


@dataclasses.dataclass(frozen=True)
class LaneChangeConfig:
    decision: Literal["random", "pass_slower"] = param(
        "random",
        "decision module: 'random' commands at a Poisson rate; 'pass_slower' commands a vehicle "
        "whose leader is slower than its desired speed",
    )
    command_rate_per_s: float = param(
        0.02, "rate of lane-change commands per eligible vehicle [1/s]", lo=0.0, hi=10.0
    )
    pass_speed_margin_mps: float = param(
        3.0, "'pass_slower': leader slower than v0 by this much [m/s]", lo=0.0
    )
    pass_lookahead_m: float = param(60.0, "'pass_slower': leader within this gap [m]", lo=0.0)
    command_wait_s: float = param(
        5.0, "how long a command waits for an acceptable gap before it expires [s]", lo=0.0
    )
    cooldown_s: float = param(
        5.0, "minimum time after a manoeuvre before a vehicle is commanded again [s]", lo=0.0
    )
    road_end_margin_m: float = param(
        200.0, "no command is issued nor manoeuvre started this close to the road end [m]", lo=0.0
    )
    gap_max_accel_mps2: float = param(
        1.5, "gap acceptance: acceleration allowed to absorb a speed difference [m/s^2]", lo=0.01
    )
    gap_max_decel_mps2: float = param(
        3.0, "gap acceptance: deceleration allowed to absorb a speed difference [m/s^2]", lo=0.01
    )
    gap_time_headway_s: float = param(
        0.8, "gap acceptance: minimum safe time gap at the current speed [s]", lo=0.0
    )
    gap_min_m: float = param(3.0, "gap acceptance: minimum bumper-to-bumper gap [m]", lo=0.0)
    max_duration_s: float = param(
        12.0, "a manoeuvre still running after this long is truncated [s]", lo=0.1
    )
    done_lateral_error_m: float = param(
        0.1, "completed when |lateral error| is below this [m]", lo=0.0
    )
    done_heading_rad: float = param(0.01, "... and |heading to lane| below this [rad]", lo=0.0)
    done_yaw_rate_radps: float = param(0.01, "... and |yaw rate - road rate| below [rad/s]", lo=0.0)
    yaw_accel_max_radps2: float = param(
        0.5, "action bound: |yaw acceleration| of a lateral controller [rad/s^2]", lo=0.001
    )


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """Per-step reward weights, paper eqs. (3)-(5).

    r = −w_acce·|a_yaw| − w_rate·|ω_yaw| − w_time·|Δd_lat|
    """

    w_acce: float = param(1.0, "weight of |yaw acceleration| [1/(rad/s^2)]", lo=0.0)
    w_rate: float = param(1.0, "weight of |yaw rate| [1/(rad/s)]", lo=0.0)
    w_time: float = param(0.05, "weight of |lateral deviation to target| [1/m]", lo=0.0)


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Gains of the baseline lateral controllers (cascade: lateral offset → heading → yaw rate)."""

    lateral_gain_per_s: float = param(
        0.6, "lateral velocity per metre of lateral error [1/s]", lo=0
    )
    lateral_speed_max_mps: float = param(
        1.2, "cap on the commanded lateral velocity [m/s]", lo=0.01
    )
    heading_gain_per_s: float = param(1.2, "yaw rate per radian of heading error [1/s]", lo=0.0)
    yaw_rate_gain_per_s: float = param(
        5.0, "yaw acceleration per rad/s of yaw-rate error [1/s]", lo=0
    )
    lateral_accel_max_mps2: float = param(
        2.0, "cap on the commanded lateral acceleration v·(yaw rate) [m/s^2]", lo=0.01
    )
    quintic_duration_s: float = param(
        4.0, "duration of the quintic-polynomial lane-change reference [s]", lo=0.5
    )


@dataclasses.dataclass(frozen=True)
class BehaviourConfig:
    """The lateral controller that drives lane-changing vehicles, and its exploration noise."""

    policy: str = param("pd", "'pd', 'quintic', or the path of a trained checkpoint")
    noise: Literal["none", "gaussian", "ou"] = param("none", "exploration noise kind")
    noise_std_radps2: float = param(0.0, "exploration noise std [rad/s^2]", lo=0.0)
    ou_theta_per_s: float = param(1.0, "Ornstein-Uhlenbeck mean reversion rate [1/s]", lo=0.0)


@dataclasses.dataclass(frozen=True)
class RunConfig:
    dt_s: float = param(0.1, "simulation time step [s]", lo=0.001, hi=1.0)
    worlds: int = param(1, "independent worlds simulated side by side in one set of arrays", lo=1)
    warmup_s: float = param(60.0, "simulated time before logging starts (road fills up) [s]", lo=0)
    duration_s: float = param(600.0, "simulated (logged) time per shard [s]", lo=0.0)


@dataclasses.dataclass(frozen=True)
class ScenarioConfig:
    """Everything that defines a simulated scenario; its resolved form is hashed into each shard."""

    run: RunConfig = RunConfig()
    road: RoadConfig = RoadConfig()
    traffic: TrafficConfig = TrafficConfig()
    idm: IdmConfig = IdmConfig()
    lane_change: LaneChangeConfig = LaneChangeConfig()
    reward: RewardConfig = RewardConfig()
    controller: ControllerConfig = ControllerConfig()
    behaviour: BehaviourConfig = BehaviourConfig()


# ---------------------------------------------------------------------------------------------
# Machinery
# ---------------------------------------------------------------------------------------------


def _fail(source: str, key: str, value: Any, why: str) -> ConfigError:
    return ConfigError(f"{source}: {key} = {value!r}: {why}")


def _check_range(source: str, key: str, value: float, meta: Mapping[str, Any]) -> None:
    lo, hi = meta.get("lo"), meta.get("hi")
    if value != value:  # NaN
        raise _fail(source, key, value, "must be a number, not NaN")
    if lo is not None and value < lo:
        raise _fail(source, key, value, f"must be >= {lo}")
    if hi is not None and value > hi:
        raise _fail(source, key, value, f"must be <= {hi}")


def _parse_value(tp: Any, value: Any, source: str, key: str, meta: Mapping[str, Any]) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise _fail(source, key, value, "must be a table")
        return _parse_dataclass(tp, value, source, key)
    if origin is Literal:
        allowed = typing.get_args(tp)
        if value not in allowed:
            raise _fail(source, key, value, f"must be one of {', '.join(map(repr, allowed))}")
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, Sequence) or isinstance(value, str):
            raise _fail(source, key, value, "must be a list")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(
                _parse_value(args[0], v, source, f"{key}[{i}]", meta) for i, v in enumerate(value)
            )
        if len(value) != len(args):
            raise _fail(source, key, value, f"must be a list of {len(args)} values")
        items = tuple(
            _parse_value(a, v, source, key, meta) for a, v in zip(args, value, strict=True)
        )
        if meta.get("ordered") and any(a > b for a, b in itertools.pairwise(items)):
            raise _fail(source, key, list(value), "lower bound must not exceed upper bound")
        return items
    if tp is bool:
        if not isinstance(value, bool):
            raise _fail(source, key, value, "must be true or false")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _fail(source, key, value, "must be an integer")
        _check_range(source, key, value, meta)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _fail(source, key, value, "must be a number")
        _check_range(source, key, float(value), meta)
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise _fail(source, key, value, "must be a string")
        return value
    if origin in (types.UnionType, typing.Union):
        raise TypeError(f"unions are not supported in config fields ({key})")
    raise TypeError(f"unsupported config field type {tp!r} ({key})")


def _parse_dataclass(cls: type[T], data: Mapping[str, Any], source: str, prefix: str) -> T:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    for name in data:
        if name not in fields:
            key = f"{prefix}.{name}" if prefix else name
            known = ", ".join(sorted(fields))
            raise _fail(source, key, data[name], f"unknown key (known here: {known})")
    kwargs = {}
    for name, f in fields.items():
        if name in data:
            key = f"{prefix}.{name}" if prefix else name
            kwargs[name] = _parse_value(hints[name], data[name], source, key, f.metadata)
    return cls(**kwargs)


def parse(cls: type[T], data: Mapping[str, Any], source: str = "<config>") -> T:
    """Build the dataclass ``cls`` from a raw mapping, validating every key and value."""
    return _parse_dataclass(cls, data, source, "")


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``"a.b.c=VALUE"`` into a key path and a TOML-parsed value (a bare word is a string)."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected KEY=VALUE, for example traffic.worlds=8")
    key, raw = text.split("=", 1)
    path = key.strip().split(".")
    if not all(path):
        raise ConfigError(f"--set {text!r}: empty key component")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return path, value


def apply_overrides(data: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Return a copy of ``data`` with each ``KEY=VALUE`` override set at its dotted path."""
    result = json.loads(json.dumps(data))
    for text in overrides:
        path, value = parse_override(text)
        node = result
        for part in path[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"--set {text!r}: {part} is not a table")
            node = child
        node[path[-1]] = value
    return result


def read_toml(path: Path) -> dict[str, Any]:
    """Read a TOML file, turning a missing file or a syntax error into a one-line ConfigError."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None


def load(cls: type[T], path: Path | None, overrides: Sequence[str] = ()) -> T:
    """Load ``cls`` from a TOML file (or its defaults when ``path`` is None) plus overrides."""
    data = read_toml(path) if path is not None else {}
    source = str(path) if path is not None else "<defaults>"
    if overrides:
        source += " (with --set)"
    return parse(cls, apply_overrides(data, overrides), source)


def to_dict(cfg: Any) -> dict[str, Any]:
    """The resolved config as plain TOML/JSON-compatible data (tuples become lists)."""

    def convert(value: Any) -> Any:
        if dataclasses.is_dataclass(value):
            return {f.name: convert(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, tuple):
            return [convert(v) for v in value]
        return value

    return convert(cfg)


def flatten_dotted(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested tables → ``{"road.n_lanes": 3, ...}`` (lists stay values); for config diffs."""
    out: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, Mapping):
            out.update(flatten_dotted(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def to_toml(cfg: Any) -> str:
    """The resolved config as TOML text, loadable again with :func:`load`."""
    return tomli_w.dumps(to_dict(cfg))


def to_json(cfg: Any) -> str:
    """Canonical JSON of the resolved config (sorted keys), the form that is hashed."""
    return json.dumps(to_dict(cfg), sort_keys=True, separators=(",", ":"))


def config_hash(cfg: Any) -> str:
    """sha256 of the canonical JSON of the resolved config."""
    return hashlib.sha256(to_json(cfg).encode()).hexdigest()
