"""Canal networks: presets, the matrices built from them, and invalid files."""

from __future__ import annotations

import numpy as np
import pytest

from mpcbench.errors import ConfigError
from mpcbench.formulations.canal.network import Network


def test_1d_preset_matches_the_thesis():
    net = Network.preset("1d")
    assert net.positions[:, 0].tolist() == [-10, -5, -2.5, 0, 2.5, 5, 10]
    assert net.n_gates == 8
    B = net.B
    # inflow feeds pool 1, outflow drains pool 7, links move water downstream
    assert B[0, 0] == 1 and B[:, 0].sum() == 1
    assert B[6, 7] == -1 and B[:, 7].sum() == -1
    assert np.allclose(B[:, 1:7].sum(axis=0), 0)
    assert net.dimension == 1


def test_2d_preset_branches_after_the_third_pool():
    net = Network.preset("2d")
    assert net.n_gates == 9
    B = net.B
    out_of_p3 = [j for j in range(net.n_gates) if B[2, j] < 0]
    assert len(out_of_p3) == 2  # the bifurcation
    assert net.positions[3].tolist() == [0, 3] and net.positions[4].tolist() == [0, -3]


def test_area_scales_the_input_matrix():
    data = _small()
    data["pools"][1]["area"] = 4.0
    net = Network.from_dict(data)
    assert net.B[1, 1] == pytest.approx(0.25)


def _small() -> dict:
    return {
        "name": "t", "dimension": 1, "robot_starts": [[0.0, 0.0]],
        "pools": [{"name": "A", "position": [0.0, 0.0]}, {"name": "B", "position": [1.0, 0.0]}],
        "gates": [{"name": "in", "from": "outside", "to": "A"},
                  {"name": "ab", "from": "A", "to": "B"}],
    }


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: d["gates"][1].update(to="C"), "unknown pool 'C'"),
        (lambda d: d["pools"].append({"name": "C", "position": [5.0, 0.0]}), "not connected"),
        (lambda d: d["pools"][0].update(area=0.0), "pools.0.area"),
        (lambda d: d.update(robot_starts=[[7.0, 0.0]]), "outside robot_bounds"),
        (lambda d: d["pools"][0].update(reference=12.0), "below max"),
        (lambda d: d["gates"][0].update(flow_min=1.0, flow_max=0.0), "exceeds flow_max"),
        (lambda d: d.update(colour="blue"), "colour"),
        (lambda d: d["pools"][1].update(name="A"), "duplicate pool"),
    ],
)
def test_invalid_networks_get_clear_errors(mutate, message):
    data = _small()
    mutate(data)
    with pytest.raises(ConfigError, match=message):
        Network.from_dict(data)


def test_network_file_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        Network.from_file(bad)
    with pytest.raises(ConfigError, match="does not exist"):
        Network.from_file(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match="unknown network preset"):
        Network.preset("3d")


def test_names_with_hyphens_spaces_and_unicode_reach_every_generated_name(tmp_path):
    """A network, pools and gates named as users name them (``my-canal 2``, ``A-1``,
    ``B é``) build, compile and solve: the names that reach CasADi and generated C are
    the OCP's C identifier, distinct for names that differ only in such characters."""
    import tomli_w

    from mpcbench.formulations.canal import CanalFormulation
    from mpcbench.registry import solver
    from mpcbench.transcription import Transcription

    data = _small()
    data["name"] = "my-canal 2"
    data["pools"][0]["name"], data["pools"][1]["name"] = "A-1", "B é"
    data["gates"][0]["to"] = data["gates"][1]["from"] = "A-1"
    data["gates"][1].update(name="a-b", to="B é")
    path = tmp_path / "net.toml"
    path.write_text(tomli_w.dumps(data))
    problem = CanalFormulation(str(path), settings={"N": 6}).build("1S")
    ocp = problem.ocp
    assert ocp.identifier.isidentifier() and ocp.identifier.isascii()
    twin = data | {"name": "my_canal_2"}
    (tmp_path / "twin.toml").write_text(tomli_w.dumps(twin))
    other = CanalFormulation(str(tmp_path / "twin.toml"), settings={"N": 6}).build("1S")
    assert other.ocp.identifier == other.ocp.name != ocp.identifier  # valid names kept
    transcription = Transcription(ocp)
    x0 = problem.estimator.reset(problem.plant)
    for name in ("casadi:ipopt", "sqp-rti:osqp"):
        backend = solver(name)
        backend.setup(transcription, {})
        assert backend.solve(x0, ocp.p_default, None).status.ok, name
