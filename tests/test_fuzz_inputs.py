"""Fuzzed study and network files: a clear ConfigError naming the field, nothing else."""

from __future__ import annotations

import copy

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mpcbench.cli import main
from mpcbench.errors import ConfigError
from mpcbench.formulations.canal.network import Network
from mpcbench.study import parse_study

VALID_STUDY = {
    "name": "s", "formulation": "canal", "scenarios": ["1S"], "seeds": 2, "duration": 5.0,
    "executor": "serial", "formulation_options": {"network": "1d"},
    "solvers": [{"name": "casadi:ipopt", "options": {"tol": 1e-6}}],
    "open_loop": {"instances": 2, "every": 3},
}
VALID_NET = {
    "name": "t", "dimension": 1, "robot_starts": [[0.0, 0.0]],
    "pools": [{"name": "A", "position": [0.0, 0.0], "area": 2.0},
              {"name": "B", "position": [1.0, 0.0]}],
    "gates": [{"name": "in", "from": "outside", "to": "A", "flow_max": 0.1},
              {"name": "ab", "from": "A", "to": "B"}],
}

junk = st.one_of(
    st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True),
    st.text(max_size=8), st.lists(st.integers(-3, 3), max_size=3),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)


def _paths(obj, prefix=()):
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _paths(v, prefix + (i,))


@st.composite
def mutated(draw, base):
    data = copy.deepcopy(base)
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p in _paths(data) if p]
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = data
        for part in path[:-1]:
            parent = parent[part]
        action = draw(st.sampled_from(["replace", "delete", "extra"]))
        if action == "replace":
            parent[path[-1]] = draw(junk)
        elif action == "delete" and isinstance(parent, dict):
            del parent[path[-1]]
        elif isinstance(parent, dict):
            parent[draw(st.text(min_size=1, max_size=6))] = draw(junk)
    return data


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated(VALID_STUDY))
def test_fuzzed_studies_validate_or_fail_cleanly(data):
    try:
        parse_study(data)
    except ConfigError as exc:
        msg = str(exc)
        assert "\n" not in msg and msg.startswith("study:")


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated(VALID_NET))
def test_fuzzed_networks_validate_or_fail_cleanly(data):
    try:
        net = Network.from_dict(data)
    except ConfigError as exc:
        assert "\n" not in str(exc)
    else:
        assert net.B.shape == (net.n_pools, net.n_gates)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(text=st.text(max_size=60))
def test_fuzzed_toml_text_through_the_cli(tmp_path, capsys, text):
    path = tmp_path / "f.toml"
    path.write_text(text, encoding="utf-8", errors="surrogateescape") if False else \
        path.write_bytes(text.encode("utf-8", "surrogatepass"))
    code = main(["run", str(path), "-o", str(tmp_path / "out"), "-q"])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith("mpcbench: error:")
