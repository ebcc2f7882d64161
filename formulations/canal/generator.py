"""Generated canal networks: seeded series and branching canals as network data.

The thesis' networks are the seven-pool series canal of §4.1.1 and the seven-pool
bifurcating canal of §4.1.2; larger ones, for scaling studies, come from here. Both
functions return the data dict :meth:`Network.from_dict
<mpcbench.formulations.canal.network.Network.from_dict>` reads (the network file
format of :mod:`mpcbench.formulations.canal.network`), so a generated network is
written to TOML unchanged (``mpcbench network``) and runs like a preset.

**Series** (:func:`series_network`, ``dimension = 1``): pools ``P1 … Pn`` on the x
axis, centred on 0; an ``inflow`` gate from outside into ``P1``, a gate ``Pi-Pi+1``
per link, an ``outflow`` gate from ``Pn`` to outside (the layout of §4.1.1).

**Branching** (:func:`branching_network`, ``dimension = 2``): a main canal ``M1 …
Mm`` on the x axis with laterals branching off at division pools, a tree. Lateral
``k`` leaves its division pool ``Md`` at a right angle to the main axis (alternately
up and down, so laterals never cross) with pools ``LkP1 …``; the gates are
``inflow`` (outside into ``M1``), one per link (``Mi-Mi+1``, ``Md-LkP1``,
``LkPi-LkPi+1``), ``outflow`` (``Mm`` to outside) and ``outflow-Lk`` at the tail of
every lateral. A division pool therefore has two downstream gates, as the
bifurcation pool of §4.1.2 has.

**What is drawn** (one :func:`numpy.random.default_rng` from ``seed``: the same
arguments give the identical dict). With ``spread = s``, every pool spacing is drawn
uniformly in ``SPACING · [1 − s, 1 + s]`` (``SPACING`` = 2.5, the presets' spacing
in the middle of the 1D canal, §4.1.1) and every pool area uniformly in
``AREA · [1 − s, 1 + s]`` (``AREA`` = 1, the network files' default); positions and
areas are rounded to 0.001. The default ``s = 0.2`` gives spacings in [2.0, 3.0] and
areas in [0.8, 1.2]; ``s = 0`` gives exact values, and :func:`series_network` then
reproduces :func:`~mpcbench.formulations.canal.network.chain_network` (tested).
For a branching canal the seed also draws the layout: the main canal takes between
a third and a half of the pools, the rest form laterals of mean length between 2 and
6 pools (a random composition), branching off at distinct main-canal pools other
than the tail. Other pool and gate values take the defaults of
:mod:`mpcbench.formulations.canal.defaults`.

**Robots.** ``robots`` start positions (1 to the number of pools), spread over the
canal: on a series canal evenly along its length (as ``chain_network``), on a
branching canal at the pools evenly spaced in the depth-first order of the tree
(the main canal with each lateral after its division pool), so some start on
laterals.

**Limits.** At most :data:`MAX_POOLS` pools unless ``allow_large``: the joint chance
form's stage Hessian is dense in the level and variance states (O(n²) nonzeros per
stage), and the transcription and its generated C code grow with it.
"""

from __future__ import annotations

import math
from numbers import Integral, Real
from typing import Any

import numpy as np
import tomli_w

from mpcbench.errors import ConfigError
from mpcbench.formulations.canal.defaults import POOL_DEFAULTS
from mpcbench.formulations.canal.network import OUTSIDE, Network

#: the kinds of network :func:`generate` builds
KINDS = ("series", "branching")
#: most pools without ``allow_large`` (``--allow-large`` on the command line)
MAX_POOLS = 1000
#: nominal pool spacing (the 1D preset's spacing in its middle, §4.1.1)
SPACING = 2.5
#: nominal pool area (the network files' default)
AREA = POOL_DEFAULTS["area"]
#: default relative half-width of the spacing and area ranges
DEFAULT_SPREAD = 0.2
#: largest relative half-width (spacings and areas stay at least half their nominal)
MAX_SPREAD = 0.5
#: fewest pools of a branching canal: a main canal of two and one lateral pool
MIN_BRANCHING_POOLS = 3
#: decimals of generated positions and areas
DECIMALS = 3


def _integer(value: Any, what: str, low: int) -> int:
    """``value`` as an int of at least ``low`` (not a bool, float or string)."""
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise ConfigError(f"{what} must be an integer, got {value!r}")
    if value < low:
        raise ConfigError(f"{what} must be at least {low}, got {value}")
    return int(value)


def _checked(pools: Any, seed: Any, robots: Any, spread: Any, allow_large: bool,
             low: int = 1) -> tuple[int, int, int, float]:
    """The generator's arguments validated: one-line :class:`ConfigError` otherwise."""
    pools = _integer(pools, "pools", low)
    if pools > MAX_POOLS and not allow_large:
        raise ConfigError(f"pools = {pools:,} is above the limit of {MAX_POOLS:,} (the joint "
                          "chance form's Hessian grows with the square of it); pass "
                          "allow_large=True (--allow-large) to go beyond")
    seed = _integer(seed, "seed", 0)
    robots = _integer(robots, "robots", 1)
    if robots > pools:
        raise ConfigError(f"robots = {robots} exceeds the number of pools ({pools}); "
                          "give at most one robot per pool")
    if isinstance(spread, bool) or not isinstance(spread, Real) or not (
            0 <= spread <= MAX_SPREAD):
        raise ConfigError(f"spread must be a number in [0, {MAX_SPREAD}], got {spread!r}")
    return pools, seed, robots, float(spread)


def _draw(rng: np.random.Generator, nominal: float, spread: float, size: int) -> np.ndarray:
    """``size`` values uniform in ``nominal · [1 − spread, 1 + spread]``."""
    return rng.uniform(nominal * (1 - spread), nominal * (1 + spread), size)


def _round(value: float) -> float:
    return round(float(value), DECIMALS)


def _pool(name: str, x: float, y: float, area: float) -> dict[str, Any]:
    return {"name": name, "position": [_round(x), _round(y)], "area": _round(area)}


def _gate(name: str, src: str, dst: str) -> dict[str, str]:
    return {"name": name, "from": src, "to": dst}


def _link(src: str, dst: str) -> dict[str, str]:
    """The gate between two pools, named ``src-dst``."""
    return _gate(f"{src}-{dst}", src, dst)


def series_network(pools: int, seed: int = 0, robots: int = 2,
                   spread: float = DEFAULT_SPREAD, name: str | None = None,
                   allow_large: bool = False) -> dict[str, Any]:
    """A series canal of ``pools`` pools along the x axis (§4.1.1's layout), seeded.

    See the module docstring for what is drawn; ``spread = 0`` reproduces
    ``chain_network(pools, robots)`` up to the name and the explicit areas.
    """
    pools, seed, robots, spread = _checked(pools, seed, robots, spread, allow_large)
    rng = np.random.default_rng(seed)
    gaps = _draw(rng, SPACING, spread, pools - 1)
    areas = _draw(rng, AREA, spread, pools)
    along = np.concatenate([[0.0], np.cumsum(gaps)])
    xs = [_round(x) for x in along - along[-1] / 2]
    names = [f"P{i + 1}" for i in range(pools)]
    gates = [_gate("inflow", OUTSIDE, names[0])]
    gates += [_link(a, b) for a, b in zip(names, names[1:], strict=False)]
    gates.append(_gate("outflow", names[-1], OUTSIDE))
    span = xs[-1] - xs[0]
    starts = [[xs[0] + span * (j + 0.5) / robots, 0.0] for j in range(robots)]
    return {"name": name or f"series{pools}-seed{seed}",
            "description": f"Generated series canal: {pools} pools, seed {seed}, "
                           f"spread {spread:g}",
            "dimension": 1, "robot_starts": starts,
            "pools": [_pool(n, x, 0.0, a) for n, x, a in zip(names, xs, areas, strict=True)],
            "gates": gates}


def _layout(rng: np.random.Generator, pools: int) -> tuple[int, list[int], list[int]]:
    """Main-canal length, and each lateral's division pool (0-based) and length."""
    main = int(rng.integers(max(2, math.ceil(pools / 3)), max(2, pools // 2) + 1))
    rest = pools - main
    mean_length = rng.uniform(2.0, 6.0)
    count = int(np.clip(round(rest / mean_length), 1, min(main - 1, rest)))
    cuts = np.sort(rng.choice(np.arange(1, rest), count - 1, replace=False))
    lengths = np.diff(np.concatenate([[0], cuts, [rest]])).astype(int).tolist()
    divisions = np.sort(rng.choice(main - 1, count, replace=False)).astype(int).tolist()
    return main, divisions, lengths


def branching_network(pools: int, seed: int = 0, robots: int = 2,
                      spread: float = DEFAULT_SPREAD, name: str | None = None,
                      allow_large: bool = False) -> dict[str, Any]:
    """A main canal with laterals (a tree in the plane, §4.1.2's kind), seeded.

    At least :data:`MIN_BRANCHING_POOLS` pools; see the module docstring for the
    layout and what is drawn.
    """
    pools, seed, robots, spread = _checked(pools, seed, robots, spread, allow_large,
                                           low=MIN_BRANCHING_POOLS)
    rng = np.random.default_rng(seed)
    main, divisions, lengths = _layout(rng, pools)
    gaps = _draw(rng, SPACING, spread, pools - 1)  # main links first, then each lateral's
    areas = iter(_draw(rng, AREA, spread, pools))
    along = np.concatenate([[0.0], np.cumsum(gaps[: main - 1])])
    xs = along - along[-1] / 2
    mains = [f"M{i + 1}" for i in range(main)]
    branch_at = dict(zip(divisions, range(len(divisions)), strict=True))
    lateral_gaps = iter(gaps[main - 1:])
    walk: list[dict[str, Any]] = []  # depth-first: each lateral after its division pool
    gates = [_gate("inflow", OUTSIDE, mains[0])]
    for i, pool in enumerate(mains):
        walk.append(_pool(pool, xs[i], 0.0, next(areas)))
        if i + 1 < main:
            gates.append(_link(pool, mains[i + 1]))
        if i not in branch_at:
            continue
        k = branch_at[i]
        side = 1.0 if k % 2 == 0 else -1.0
        names = [f"L{k + 1}P{j + 1}" for j in range(lengths[k])]
        y = 0.0
        for upstream, lateral in zip([pool, *names], names, strict=False):
            y += side * next(lateral_gaps)
            walk.append(_pool(lateral, xs[i], y, next(areas)))
            gates.append(_link(upstream, lateral))
        gates.append(_gate(f"outflow-L{k + 1}", names[-1], OUTSIDE))
    gates.append(_gate("outflow", mains[-1], OUTSIDE))
    starts = [list(walk[(2 * j + 1) * pools // (2 * robots)]["position"])
              for j in range(robots)]
    return {"name": name or f"branching{pools}-seed{seed}",
            "description": f"Generated branching canal: {pools} pools (main canal {main}, "
                           f"{len(lengths)} laterals), seed {seed}, spread {spread:g}",
            "dimension": 2, "robot_starts": starts, "pools": walk, "gates": gates}


def generate(kind: str, pools: int, seed: int = 0, robots: int = 2,
             spread: float = DEFAULT_SPREAD, name: str | None = None,
             allow_large: bool = False) -> dict[str, Any]:
    """A generated network of ``kind`` (one of :data:`KINDS`) as network data."""
    makers = {"series": series_network, "branching": branching_network}
    if kind not in makers:
        raise ConfigError(f"unknown network kind {kind!r}; use one of {', '.join(KINDS)}")
    return makers[kind](pools, seed=seed, robots=robots, spread=spread, name=name,
                        allow_large=allow_large)


def generated_network(kind: str, pools: int, seed: int = 0, robots: int = 2) -> Network:
    """:func:`generate`'s network, validated and loaded (what a formulation takes)."""
    return Network.from_dict(generate(kind, pools, seed=seed, robots=robots))


def network_toml(data: dict[str, Any], comment: str = "") -> str:
    """``data`` as the text of a network file, ``comment`` (one line) as its first line."""
    head = f"# {comment}\n" if comment else ""
    return head + tomli_w.dumps(data)
