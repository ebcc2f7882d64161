"""Canal networks as data, and the linear model (4.1)–(4.7) built from them.

The file format — every field, its unit, default and validation — is documented in
``docs/networks.md``. In short, a network file (TOML) lists pools and gates::

    name = "my-canal"
    units = "si"                       # or "abstract" (the default: the thesis' values)
    dimension = 1                      # robots move on a line (1) or in the plane (2)
    robot_starts = [[1.25, 0.0]]       # one entry per robot that a scenario may use
    robot_bounds = [[-10, 0], [10, 0]] # optional: lower and upper corner, default bbox

    [[pools]]
    name = "P1"
    position = [-10.0, 0.0]
    # optional: area, reference, max, min (a lower limit: the chance constraint and
    #   the violation measures then cover both sides), level0, measurement = [x, y]
    #   (default: the pool's position), disturbance_scale and
    #   disturbance_variance_scale (multiply the settings' regime values, default 1)
    #   or disturbance_mean and
    #   disturbance_variance (this pool's own values, level units per s and level²
    #   per s, replacing the settings'), offtake (a constant withdrawal, flow units),
    #   offtake_schedule = [[t0, q0], [t1, q1], ...] (known withdrawals q_k from t_k
    #   on, added to offtake), delay (s: the pool's inflow reaches its level later)

    [[gates]]
    name = "inflow"
    from = "outside"                   # or a pool name
    to = "P1"                          # or "outside"
    # optional: flow_min, flow_max, rate_max (largest flow change per s), actuation = [x, y]

**The model.** The thesis' Appendix A (its matrices) is not available, so the
model is built from this description. Each pool is an integrator of its net
inflow: with ``q_j`` the flow through gate ``j`` and ``A_i`` the pool's surface
area, ``A_i ẋ_i = Σ_{j into i} q_j − Σ_{j out of i} q_j + w_i``. In the form of
(4.4): ``A_p = 0`` (no self-dynamics; the connection states of (4.3) are not
modelled, flows act at once, unless a pool has a delay), ``B_p[i, j] = ±1 / A_i``
(the signed incidence matrix scaled by area) and ``F_p = I`` (disturbances are
given in level units per second, so their mean and variance apply to the levels
directly).
A gate's actuation point defaults to its upstream pool (its downstream pool for
an inflow from outside).

A pool's ``offtake`` and ``offtake_schedule`` are known withdrawals in flow units:
they add ``−(offtake + schedule(t)) / A_i`` to the pool's mean level rate, beside
the disturbance mean. A pool's ``delay`` ``τ_i`` makes it an integrator-delay pool
(Litrico & Fromion 2004): ``A_i ẋ_i(t) = Σ_{j into i} q_j(t − τ_i) − Σ_{j out of i}
q_j(t) + w_i``; :mod:`.model` and :mod:`.plant` say how controller and plant treat
both.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from mpcbench.errors import ConfigError, validation_message
from mpcbench.formulations.canal.defaults import GATE_DEFAULTS, POOL_DEFAULTS
from mpcbench.formulations.canal.schedule import Schedules

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

OUTSIDE = "outside"
#: a pool's, gate's or network's name: it appears in messages, reports and column
#: names, so it must be non-empty and free of control characters (newlines, tabs, …)
def _plain_name(value: str) -> str:
    if not value or any(ord(c) < 32 or ord(c) == 127 for c in value):
        raise ValueError(f"name {value!r} must be non-empty and without control characters "
                         "(newlines, tabs, …); use letters, digits, spaces or punctuation")
    return value


Name = Annotated[str, AfterValidator(_plain_name)]
Point = Annotated[list[float], Field(min_length=2, max_length=2)]
#: one entry ``[t, q]`` of an offtake schedule: from time t (s) on, withdraw q
ScheduleEntry = Annotated[list[float], Field(min_length=2, max_length=2)]


class PoolSpec(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)
    name: Name
    position: Point
    #: plan area; the gate flows enter the levels divided by it (4.4), so its inverse
    #: must be a finite number
    area: float = Field(POOL_DEFAULTS["area"], gt=0)
    reference: float = POOL_DEFAULTS["reference"]
    max: float = POOL_DEFAULTS["max"]
    #: lower level limit (none by default): the chance constraint (4.29)–(4.30) then asks
    #: for ``min ≤ level ≤ max`` and the metrics measure violations below it too
    min: float | None = None
    level0: float = POOL_DEFAULTS["level0"]
    #: multiplies the settings' (the regime's) disturbance mean in this pool
    disturbance_scale: float = Field(POOL_DEFAULTS["disturbance_scale"], ge=0)
    #: multiplies the settings' disturbance variance rate in this pool
    disturbance_variance_scale: float = Field(POOL_DEFAULTS["disturbance_variance_scale"], ge=0)
    #: this pool's own disturbance mean (level units per s), replacing the settings'
    disturbance_mean: float | None = None
    #: this pool's own variance rate (level² per s), replacing the settings'
    disturbance_variance: float | None = Field(None, ge=0)
    measurement: Point | None = None
    #: constant withdrawal from the pool in flow units (m³/s for si); enters the mean
    #: level rate as −offtake / area beside the disturbance mean
    offtake: float = Field(POOL_DEFAULTS["offtake"], ge=0)
    #: known withdrawals ``[[t0, q0], [t1, q1], ...]``: q_k (flow units, ≥ 0) from
    #: t_k (s of closed-loop time, ≥ 0, strictly increasing) on, none before t0;
    #: added to ``offtake``
    offtake_schedule: list[ScheduleEntry] | None = Field(None, min_length=1)
    #: transport delay (s) of the flow entering the pool through its upstream gates
    delay: float = Field(POOL_DEFAULTS["delay"], ge=0)

    @field_validator("offtake_schedule")
    @classmethod
    def _schedule_ordered(cls, v: list[list[float]] | None) -> list[list[float]] | None:
        for k, (t, q) in enumerate(v or []):
            if t < 0 or q < 0:
                what = "time" if t < 0 else "withdrawal"
                raise ValueError(f"entry {k} = [{t}, {q}]: the {what} must be >= 0")
            if k and t <= v[k - 1][0]:
                raise ValueError(f"entry {k}: times must increase strictly, got {t} "
                                 f"after {v[k - 1][0]}")
        return v

    @field_validator("area")
    @classmethod
    def _area_invertible(cls, v: float) -> float:
        if not math.isfinite(1.0 / v):
            raise ValueError(f"{v!r} is too small: the level change per unit flow, 1/area, "
                             "overflows; give the area in units where it is at least 1e-300")
        return v

    @model_validator(mode="after")
    def _reference_below_max(self) -> PoolSpec:
        if self.reference >= self.max:
            raise ValueError(f"reference {self.reference} must be below max {self.max}")
        if self.min is not None and self.min >= self.reference:
            raise ValueError(f"min {self.min} must be below reference {self.reference}")
        return self


class GateSpec(BaseModel):
    model_config = ConfigDict(extra="forbid", populate_by_name=True, allow_inf_nan=False,
                              strict=True)
    name: Name
    from_: Name = Field(alias="from")
    to: Name
    flow_min: float = GATE_DEFAULTS["flow_min"]
    flow_max: float = GATE_DEFAULTS["flow_max"]
    #: largest change of the gate's flow per second (flow units per s); the controller
    #: keeps each step's change within ``rate_max · dt``; ``None``: no limit
    rate_max: float | None = Field(None, gt=0)
    actuation: Point | None = None

    @model_validator(mode="after")
    def _check(self) -> GateSpec:
        if self.flow_min > self.flow_max:
            raise ValueError(f"flow_min {self.flow_min} exceeds flow_max {self.flow_max}")
        if self.from_ == self.to:
            raise ValueError(f"gate connects {self.to!r} to itself")
        return self


class NetworkSpec(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)
    name: Name
    description: str = ""
    #: "si" (lengths and levels m, flows m³/s, areas m², time s) or "abstract" (the
    #: thesis' unitless values; files without the field are abstract)
    units: Literal["abstract", "si"] = "abstract"
    dimension: Literal[1, 2]
    robot_starts: list[Point] = Field(min_length=1)
    robot_bounds: list[Point] | None = Field(None, min_length=2, max_length=2)
    pools: list[PoolSpec] = Field(min_length=1)
    gates: list[GateSpec] = Field(min_length=1)


@dataclass(frozen=True)
class Network:
    """A validated canal network (see the module docstring for the file format)."""

    spec: NetworkSpec

    # ----------------------------------------------------------- construction
    @classmethod
    def from_dict(cls, data: dict, source: str = "network") -> Network:
        try:
            spec = NetworkSpec.model_validate(data)
        except ValidationError as exc:
            raise ConfigError(validation_message(exc, source)) from None
        net = cls(spec)
        net._validate(source)
        return net

    @classmethod
    def from_file(cls, path: str | Path) -> Network:
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"network file {path} does not exist")
        try:
            data = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{path}: not valid TOML ({exc})") from None
        return cls.from_dict(data, source=str(path))

    @classmethod
    def preset(cls, name: str) -> Network:
        """A shipped network: ``"1d"`` (§4.1.1) or ``"2d"`` (§4.1.2)."""
        names = preset_names()
        if name not in names:
            raise ConfigError(f"unknown network preset {name!r}; shipped: {', '.join(names)}")
        text = resources.files("mpcbench.formulations.canal").joinpath("networks", f"{name}.toml")
        return cls.from_dict(tomllib.loads(text.read_text()), source=f"preset {name}")

    @classmethod
    def load(cls, name_or_path: str | Path) -> Network:
        """A preset by name, or a network file by path."""
        if str(name_or_path) in preset_names():
            return cls.preset(str(name_or_path))
        if not Path(name_or_path).is_file():
            raise ConfigError(
                f"unknown network {str(name_or_path)!r}: neither a preset "
                f"({', '.join(preset_names())}) nor an existing TOML file"
            )
        return cls.from_file(name_or_path)

    def _validate(self, source: str) -> None:
        names = [p.name for p in self.spec.pools]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ConfigError(f"{source}: pools: duplicate pool name(s) {sorted(dup)}")
        gnames = [g.name for g in self.spec.gates]
        gdup = {n for n in gnames if gnames.count(n) > 1}
        if gdup:
            raise ConfigError(f"{source}: gates: duplicate gate name(s) {sorted(gdup)}")
        known = set(names) | {OUTSIDE}
        for i, gate in enumerate(self.spec.gates):
            for end, pool in (("from", gate.from_), ("to", gate.to)):
                if pool not in known:
                    raise ConfigError(
                        f"{source}: gates[{i}] ({gate.name}).{end}: unknown pool {pool!r}; "
                        f"use one of {', '.join(names)} or {OUTSIDE!r}"
                    )
        # every pool must be reachable from every other through gates (undirected)
        adj = {n: set() for n in known}
        for gate in self.spec.gates:
            adj[gate.from_].add(gate.to)
            adj[gate.to].add(gate.from_)
        seen, todo = {names[0]}, [names[0]]
        while todo:
            for nxt in adj[todo.pop()] - seen:
                seen.add(nxt)
                todo.append(nxt)
        cut_off = [n for n in names if n not in seen]
        if cut_off:
            raise ConfigError(
                f"{source}: pools: {', '.join(cut_off)} not connected to {names[0]} by any "
                "gate; add a gate or remove the pool"
            )
        lo, hi = self.robot_bounds
        for j, start in enumerate(self.spec.robot_starts):
            s = np.array(start[: self.dimension])
            if np.any(s < lo) or np.any(s > hi):
                raise ConfigError(
                    f"{source}: robot_starts[{j}] = {start} lies outside robot_bounds "
                    f"{lo.tolist()}..{hi.tolist()}"
                )

    # ------------------------------------------------------------- properties
    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def dimension(self) -> int:
        return self.spec.dimension

    @property
    def n_pools(self) -> int:
        return len(self.spec.pools)

    @property
    def n_gates(self) -> int:
        return len(self.spec.gates)

    @property
    def pool_names(self) -> list[str]:
        return [p.name for p in self.spec.pools]

    @property
    def gate_names(self) -> list[str]:
        return [g.name for g in self.spec.gates]

    @property
    def units(self) -> str:
        """``"si"`` or ``"abstract"`` (``docs/networks.md``)."""
        return self.spec.units

    @property
    def level_unit(self) -> str:
        """The unit of a level for axes and tables: ``"m"`` for si, ``""`` (none) else."""
        return "m" if self.units == "si" else ""

    def fingerprint(self) -> dict[str, Any]:
        """The network as JSON data, for run ids; fields added to the format later
        (:data:`LATER_FIELDS`) appear only when they differ from their default, so a
        file that does not use them keeps the fingerprint it had before they existed."""
        data = self.spec.model_dump(mode="json", by_alias=True)
        models = {"network": NetworkSpec, "pools": PoolSpec, "gates": GateSpec}
        for where, names in LATER_FIELDS.items():
            model = models[where]
            items = [data] if where == "network" else data[where]
            for item in items:
                for name in names:
                    if item.get(name) == model.model_fields[name].default:
                        del item[name]
        return data

    def pool_array(self, field: str) -> np.ndarray:
        return np.array([getattr(p, field) for p in self.spec.pools], dtype=float)

    @property
    def lower_limits(self) -> np.ndarray | None:
        """Each pool's ``min`` (``-inf`` where it has none), or ``None`` if no pool has one."""
        mins = [p.min for p in self.spec.pools]
        if all(m is None for m in mins):
            return None
        return np.array([-np.inf if m is None else m for m in mins], dtype=float)

    def disturbances(self, mean: float, variance: float) -> tuple[np.ndarray, np.ndarray]:
        """Per-pool mean and variance rate of ``w`` in (4.1) for the settings' values.

        A pool's own ``disturbance_mean`` / ``disturbance_variance`` win; otherwise
        the settings' value times the pool's scale.
        """
        mu = [p.disturbance_mean if p.disturbance_mean is not None
              else mean * p.disturbance_scale for p in self.spec.pools]
        var = [p.disturbance_variance if p.disturbance_variance is not None
               else variance * p.disturbance_variance_scale for p in self.spec.pools]
        return np.array(mu, dtype=float), np.array(var, dtype=float)

    @cached_property
    def offtake_rates(self) -> np.ndarray:
        """Each pool's constant ``offtake / area``: the level rate it withdraws (per s)."""
        return self.pool_array("offtake") / self.pool_array("area")

    @cached_property
    def schedules(self) -> Schedules:
        """The pools' offtake schedules in level units per s (:mod:`.schedule`)."""
        return Schedules([p.offtake_schedule for p in self.spec.pools], self.pool_array("area"))

    @property
    def delays(self) -> np.ndarray:
        """Each pool's inflow delay ``τ_i`` (s)."""
        return self.pool_array("delay")

    @cached_property
    def positions(self) -> np.ndarray:
        """Pool positions, shape (n_pools, 2)."""
        return np.array([p.position for p in self.spec.pools], dtype=float)

    @cached_property
    def measurement_points(self) -> np.ndarray:
        """Measurement points in robot coordinates, shape (n_pools, dimension)."""
        pts = [p.measurement or p.position for p in self.spec.pools]
        return np.array(pts, dtype=float)[:, : self.dimension]

    @cached_property
    def actuation_points(self) -> np.ndarray:
        """Gate actuation points in robot coordinates, shape (n_gates, dimension)."""
        where = {p.name: p.position for p in self.spec.pools}
        pts = []
        for g in self.spec.gates:
            if g.actuation is not None:
                pts.append(g.actuation)
            else:
                pts.append(where[g.from_] if g.from_ != OUTSIDE else where[g.to])
        return np.array(pts, dtype=float)[:, : self.dimension]

    @cached_property
    def robot_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corner of the robots' workspace (default: the pools' bbox)."""
        if self.spec.robot_bounds is not None:
            lo, hi = (np.array(b, dtype=float)[: self.dimension] for b in self.spec.robot_bounds)
        else:
            pts = self.measurement_points
            lo, hi = pts.min(axis=0), pts.max(axis=0)
        return lo, hi

    @property
    def robot_starts(self) -> np.ndarray:
        return np.array(self.spec.robot_starts, dtype=float)[:, : self.dimension]

    @cached_property
    def B(self) -> np.ndarray:
        """Input matrix ``B_p`` of (4.4): signed gate-pool incidence divided by area."""
        index = {n: i for i, n in enumerate(self.pool_names)}
        area = self.pool_array("area")
        B = np.zeros((self.n_pools, self.n_gates))
        for j, g in enumerate(self.spec.gates):
            if g.from_ != OUTSIDE:
                B[index[g.from_], j] -= 1.0 / area[index[g.from_]]
            if g.to != OUTSIDE:
                B[index[g.to], j] += 1.0 / area[index[g.to]]
        return B

    @cached_property
    def inflow_incidence(self) -> np.ndarray:
        """``1`` where gate ``j`` feeds pool ``i`` (the flow a pool's delay holds back)."""
        index = {n: i for i, n in enumerate(self.pool_names)}
        E = np.zeros((self.n_pools, self.n_gates))
        for j, g in enumerate(self.spec.gates):
            if g.to != OUTSIDE:
                E[index[g.to], j] = 1.0
        return E

    @property
    def A(self) -> np.ndarray:
        """State matrix ``A_p`` of (4.4): zero, pools are pure integrators."""
        return np.zeros((self.n_pools, self.n_pools))

    def links(self) -> list[tuple[int, int]]:
        """Each gate as ``(from pool index, to pool index)``, ``-1`` for outside."""
        index = {n: i for i, n in enumerate(self.pool_names)}
        return [(index.get(g.from_, -1), index.get(g.to, -1)) for g in self.spec.gates]

    @property
    def rate_limits(self) -> np.ndarray:
        """Each gate's ``rate_max`` (flow units per s), ``inf`` where it has none."""
        return np.array([np.inf if g.rate_max is None else g.rate_max
                         for g in self.spec.gates], dtype=float)

    @property
    def flow_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo = np.array([g.flow_min for g in self.spec.gates], dtype=float)
        hi = np.array([g.flow_max for g in self.spec.gates], dtype=float)
        return lo, hi


#: fields added to the network format after its first version, by where they live
#: (``"network"``: top level, ``"pools"``: each pool, ``"gates"``: each gate); see
#: :meth:`Network.fingerprint`
LATER_FIELDS: dict[str, tuple[str, ...]] = {
    "network": ("units",), "pools": ("min", "offtake", "offtake_schedule", "delay"),
    "gates": ("rate_max",)}


def chain_network(n_pools: int, robots: int = 1, spacing: float = 2.5,
                  name: str | None = None) -> dict:
    """A 1D series canal of ``n_pools`` pools (inflow, links, outflow) as network data.

    Used for scaling studies; robots start spread evenly along the canal.
    """
    if n_pools < 1 or robots < 1:
        raise ConfigError("chain_network needs at least one pool and one robot")
    xs = [spacing * (i - (n_pools - 1) / 2) for i in range(n_pools)]
    pools = [{"name": f"P{i + 1}", "position": [x, 0.0]} for i, x in enumerate(xs)]
    gates = [{"name": "inflow", "from": "outside", "to": "P1"}]
    gates += [{"name": f"P{i}-P{i + 1}", "from": f"P{i}", "to": f"P{i + 1}"}
              for i in range(1, n_pools)]
    gates.append({"name": "outflow", "from": f"P{n_pools}", "to": "outside"})
    span = xs[-1] - xs[0]
    starts = [[xs[0] + span * (j + 0.5) / robots, 0.0] for j in range(robots)]
    return {"name": name or f"chain{n_pools}", "dimension": 1, "robot_starts": starts,
            "pools": pools, "gates": gates}


def preset_names() -> list[str]:
    folder = resources.files("mpcbench.formulations.canal").joinpath("networks")
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir()
                  if p.name.endswith(".toml"))
