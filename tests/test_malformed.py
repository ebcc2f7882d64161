"""Malformed input to every command (``run``, ``openloop``, ``report``, ``bench``), table
driven: each case must exit 2 with one line ``mpcbench: error: ...`` naming the field,
no traceback, nothing on stdout, no partial output, and nothing finished lost.

``run`` and ``openloop`` cases write into a copy of a finished results folder, which
must be byte for byte the same afterwards; no case may start work (the commands'
work functions are replaced by ones that fail the test).
"""

from __future__ import annotations

import hashlib
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from mpcbench.cli import main

#: the top-level fields of the base study (TOML literals); a case changes some
TOP = {"name": '"m"', "formulation": '"tanks"', "scenarios": '["sensing"]', "seeds": "1",
       "duration": "3.0", "executor": '"serial"'}
SOLVER = '[[solvers]]\nname = "sqp-rti:osqp"\n'
CANAL = {"formulation": '"canal"', "scenarios": '["none"]'}
CANAL_OPTIONS = '[formulation_options]\nnetwork = "1d"\nsettings = { N = 6 }\n'


def study(top: dict[str, str | None] | None = None, tables: str = SOLVER) -> str:
    """The base study with top-level fields changed (``None`` deletes) and ``tables``."""
    fields = {**TOP, **(top or {})}
    lines = [f"{k} = {v}" for k, v in fields.items() if v is not None]
    return "\n".join(lines) + "\n" + tables


def canal(settings: str = "N = 6", network: str = '"1d"', more: str = "") -> str:
    """A canal study with these settings (TOML inline-table body) and network."""
    return study(CANAL, f"[formulation_options]\nnetwork = {network}\n"
                 f"settings = {{ {settings} }}\n{more}" + SOLVER)


NET = """name = "n"
dimension = 1
robot_starts = [[0.0, 0.0]]
[[pools]]
name = "A"
position = [0.0, 0.0]
[[pools]]
name = "B"
position = [3.0, 0.0]
[[gates]]
name = "in"
from = "outside"
to = "A"
[[gates]]
name = "ab"
from = "A"
to = "B"
"""


def network_study(text: str | bytes) -> tuple[str, dict[str, str | bytes]]:
    """A canal study on the network file ``net.toml`` holding ``text``."""
    return canal(network="'{dir}/net.toml'"), {"net.toml": text}


@dataclass(frozen=True)
class Case:
    """One malformed study file: its text (``{dir}`` is the case's folder), the extra
    files it needs, and what the one error line must contain."""

    text: str
    field: str
    files: dict[str, str | bytes] = field(default_factory=dict)
    #: the commands that must refuse it (``openloop`` runs no runs: their sizes are
    #: not its business)
    commands: tuple[str, ...] = ("run", "openloop")


def _c(text: str | tuple[str, dict], what: str, commands=("run", "openloop")) -> Case:
    if isinstance(text, tuple):
        return Case(text[0], what, text[1], commands)
    return Case(text, what, commands=commands)


#: malformed study files, by kind; every one is given to ``run`` and to ``openloop``
STUDIES: dict[str, Case] = {
    # wrong types of top-level fields
    "name number": _c(study({"name": "1"}), "name"),
    "name empty": _c(study({"name": '""'}), "name"),
    "name missing": _c(study({"name": None}), "name"),
    "description number": _c(study({"description": "5"}), "description"),
    "formulation number": _c(study({"formulation": "3"}), "formulation"),
    "formulation unknown": _c(study({"formulation": '"nosuch"'}), "nosuch"),
    "scenarios string": _c(study({"scenarios": '"sensing"'}), "scenarios"),
    "scenarios empty": _c(study({"scenarios": "[]"}), "scenarios"),
    "scenarios numbers": _c(study({"scenarios": "[1]"}), "scenarios"),
    "scenario unknown": _c(study({"scenarios": '["nosuch"]'}), "nosuch"),
    "scenarios missing": _c(study({"scenarios": None}), "scenarios"),
    "seeds negative": _c(study({"seeds": "-1"}), "seeds"),
    "seeds zero": _c(study({"seeds": "0"}), "seeds"),
    "seeds empty list": _c(study({"seeds": "[]"}), "seeds"),
    "seeds duplicated": _c(study({"seeds": "[0, 0]"}), "seeds"),
    "seeds negative in list": _c(study({"seeds": "[-1]"}), "seeds"),
    "seeds inf": _c(study({"seeds": "inf"}), "seeds"),
    "seeds nan": _c(study({"seeds": "nan"}), "seeds"),
    "seeds table": _c(study({"seeds": "{ n = 1 }"}), "seeds"),
    "duration negative": _c(study({"duration": "-1.0"}), "duration"),
    "duration inf": _c(study({"duration": "inf"}), "duration"),
    "duration zero": _c(study({"duration": "0"}), "duration"),
    "duration list": _c(study({"duration": "[3.0]"}), "duration"),
    "duration -inf": _c(study({"duration": "-inf"}), "duration"),
    "output number": _c(study({"output": "5"}), "output"),
    "solve_time_limit zero": _c(study({"solve_time_limit": "0"}), "solve_time_limit"),
    "solve_time_limit negative": _c(study({"solve_time_limit": "-1.0"}), "solve_time_limit"),
    "solve_time_limit nan": _c(study({"solve_time_limit": "nan"}), "solve_time_limit"),
    "solve_time_limit string": _c(study({"solve_time_limit": '"1"'}), "solve_time_limit"),
    "run_time_limit zero": _c(study({"run_time_limit": "0"}), "run_time_limit"),
    "run_time_limit inf": _c(study({"run_time_limit": "inf"}), "run_time_limit"),
    "run_time_limit bool": _c(study({"run_time_limit": "true"}), "run_time_limit"),
    "reference_every negative": _c(study({"reference_every": "-1"}), "reference_every"),
    "reference_every string": _c(study({"reference_every": '"5"'}), "reference_every"),
    "reference_every bool": _c(study({"reference_every": "true"}), "reference_every"),
    "executor unknown": _c(study({"executor": '"gpu"'}), "executor"),
    "executor number": _c(study({"executor": "1"}), "executor"),
    "workers zero": _c(study({"workers": "0"}), "workers"),
    "workers negative": _c(study({"workers": "-2"}), "workers"),
    "workers string": _c(study({"workers": '"2"'}), "workers"),
    "address number": _c(study({"address": "5"}), "address"),
    "address no port": _c(study({"address": '"tcp://host"'}), "address"),
    "address no host": _c(study({"address": '"tcp://:8786"'}), "address"),
    "address port too large": _c(study({"address": '"tcp://host:99999"'}), "address"),
    "address with spaces": _c(study({"address": '"tcp://a host:1"'}), "address"),
    "unknown field": _c(study({"sedes": "3"}), "sedes"),
    # solvers
    "solvers string": _c(study({"solvers": '"casadi:ipopt"'}, ""), "solvers"),
    "solvers empty": _c(study({"solvers": "[]"}, ""), "solvers"),
    "solver without name": _c(study(tables='[[solvers]]\nlabel = "x"\n'), "solvers.0.name"),
    "solver name empty": _c(study(tables='[[solvers]]\nname = ""\n'), "solvers.0.name"),
    "solver family unknown": _c(study(tables='[[solvers]]\nname = "warp:drive"\n'), "warp"),
    "solver variant unknown": _c(study(tables='[[solvers]]\nname = "casadi:nosuch"\n'),
                                 "casadi:nosuch"),
    "solver options string": _c(study(tables=SOLVER + 'options = "tol=1"\n'),
                                "solvers.0.options"),
    "solver label number": _c(study(tables=SOLVER + "label = 5\n"), "solvers.0.label"),
    "solver unknown field": _c(study(tables=SOLVER + "unknown = 1\n"), "solvers.0.unknown"),
    "solver limit negative": _c(study(tables=SOLVER + "solve_time_limit = -1.0\n"),
                                "solvers.0.solve_time_limit"),
    "solver limit nan": _c(study(tables=SOLVER + "solve_time_limit = nan\n"),
                           "solvers.0.solve_time_limit"),
    "solver labels twice": _c(study(tables=SOLVER + 'label = "a"\n' + SOLVER + 'label = "a"\n'),
                              "labelled 'a'"),
    "solver option refused": _c(study(tables=SOLVER + 'options = { preset = "nonsense" }\n'),
                                "preset"),
    "solver option of wrong type": _c(study(tables=SOLVER + 'options = { preset = 3 }\n'),
                                      "preset"),
    # open-loop settings
    "open_loop instances zero": _c(study(tables="[open_loop]\ninstances = 0\n" + SOLVER),
                                   "open_loop.instances"),
    "open_loop every negative": _c(study(tables="[open_loop]\nevery = -1\n" + SOLVER),
                                   "open_loop.every"),
    "open_loop preset unknown": _c(study(tables='[open_loop]\npreset = "fast"\n' + SOLVER),
                                   "open_loop.preset"),
    "open_loop seed negative": _c(study(tables="[open_loop]\nseed = -1\n" + SOLVER),
                                  "open_loop.seed"),
    "open_loop unknown field": _c(study(tables="[open_loop]\nspeed = 1\n" + SOLVER),
                                  "open_loop.speed"),
    "open_loop number": _c(study({"open_loop": "5"}), "open_loop"),
    "reference name number": _c(study(tables="[reference]\nname = 1\n" + SOLVER),
                                "reference.name"),
    "reference options list": _c(study(tables='[reference]\nname = "casadi:ipopt"\n'
                                       "options = [1]\n" + SOLVER), "reference.options"),
    # sweeps
    "sweep number": _c(study({"sweep": "5"}), "sweep"),
    "sweep empty list": _c(canal(more="[sweep]\ntheta = []\n"), "sweep.theta"),
    "sweep duplicates": _c(canal(more="[sweep]\ntheta = [0.5, 0.5]\n"), "sweep.theta"),
    "sweep nan": _c(canal(more="[sweep]\ntheta = [nan]\n"), "sweep.theta"),
    "sweep bool": _c(canal(more="[sweep]\ntheta = [true]\n"), "sweep.theta"),
    "sweep not a list": _c(canal(more="[sweep]\ntheta = 0.5\n"), "sweep.theta"),
    "sweep also set": _c(canal("N = 6, theta = 0.8", more="[sweep]\ntheta = [0.5]\n"), "theta"),
    "sweep unknown setting": _c(canal(more="[sweep]\nthetta = [0.5]\n"), "thetta"),
    "sweep out of range": _c(canal(more="[sweep]\ntheta = [0.5, 2.0]\n"), "theta"),
    # formulation options and settings
    "formulation_options number": _c(study({"formulation_options": "5"}),
                                     "formulation_options"),
    "settings number": _c(study(CANAL, "[formulation_options]\nsettings = 5\n" + SOLVER),
                          "settings"),
    "N zero": _c(canal("N = 0"), "'N'"),
    "N negative": _c(canal("N = -3"), "'N'"),
    "N inf": _c(canal("N = inf"), "'N'"),
    "N list": _c(canal("N = [6]"), "'N'"),
    "theta above 1": _c(canal("N = 6, theta = 1.5"), "theta"),
    "theta zero": _c(canal("N = 6, theta = 0.0"), "theta"),
    "theta negative": _c(canal("N = 6, theta = -0.1"), "theta"),
    "theta string": _c(canal("N = 6, theta = 'high'"), "theta"),
    "gamma negative": _c(canal("N = 6, gamma = -1.0"), "gamma"),
    "r_r inf": _c(canal("N = 6, r_r = inf"), "r_r"),
    "q_v nan": _c(canal("N = 6, q_v = nan"), "q_v"),
    "q_l bool": _c(canal("N = 6, q_l = true"), "q_l"),
    "setting unknown": _c(canal("N = 6, zeta = 1.0"), "zeta"),
    "regime unknown": _c(canal("N = 6, regime = 'stormy'"), "stormy"),
    "regime number": _c(canal("N = 6, regime = 1"), "regime"),
    "regime list": _c(canal("N = 6, regime = [1]"), "regime"),
    "disturbance_variance negative": _c(canal("N = 6, disturbance_variance = -1.0"),
                                        "disturbance_variance"),
    "dt zero": _c(canal("N = 6, dt = 0.0"), "dt"),
    "dt negative": _c(canal("N = 6, dt = -1.0"), "dt"),
    "b_sigma positive": _c(canal("N = 6, b_sigma = 0.1"), "b_sigma"),
    "eps negative": _c(canal("N = 6, eps = -0.04"), "eps"),
    "chance_form unknown": _c(canal("N = 6, chance_form = 'magic'"), "chance_form"),
    "robot_speed zero": _c(canal("N = 6, robot_speed = 0.0"), "robot_speed"),
    "horizon too long": _c(canal("N = 20000"), "horizon N"),
    "network number": _c(canal(network="5"), "network"),
    "network unknown preset": _c(canal(network='"3d"'), "3d"),
    "network empty name": _c(canal(network='""'), "network"),
    "network a folder": _c(canal(network="'{dir}'"), "network"),
    "network missing file": _c(canal(network="'{dir}/none.toml'"), "none.toml"),
    "network option for tanks": _c(study(tables="[formulation_options]\nnetwork = '1d'\n"
                                         + SOLVER), "network"),
    "formulation option typo": _c(study(CANAL, "[formulation_options]\nnetwrok = '1d'\n"
                                        + SOLVER), "netwrok"),
    # network files
    "network not TOML": _c(network_study("pools = [[["), "net.toml"),
    "network empty": _c(network_study(""), "net.toml"),
    "network not UTF-8": _c(network_study(b'name = "caf\xe9"\n'), "net.toml"),
    "network without pools": _c(network_study(NET.split("[[pools]]")[0]), "pools"),
    "network pool twice": _c(network_study(NET.replace('name = "B"', 'name = "A"')), "'A'"),
    "network gate to nowhere": _c(network_study(NET.replace('to = "B"', 'to = "Z"')), "'Z'"),
    "network area nan": _c(network_study(NET.replace("position = [0.0, 0.0]",
                                                     "position = [0.0, 0.0]\narea = nan")),
                           "area"),
    "network area negative": _c(network_study(NET.replace("position = [0.0, 0.0]",
                                                          "position = [0.0, 0.0]\n"
                                                          "area = -2.0")), "area"),
    "network area subnormal": _c(network_study(NET.replace("position = [0.0, 0.0]",
                                                           "position = [0.0, 0.0]\n"
                                                           "area = 1e-310")), "area"),
    "network position short": _c(network_study(NET.replace("[3.0, 0.0]", "[3.0]")),
                                 "position"),
    "network dimension 3": _c(network_study(NET.replace("dimension = 1", "dimension = 3")),
                              "dimension"),
    "network unknown field": _c(network_study(NET + "colour = 'blue'\n"), "colour"),
    "network binary": _c(network_study(bytes(range(256))), "net.toml"),
    # files
    "study empty": _c("", "name"),
    "study not TOML": _c("name = = 1\n", "not valid TOML"),
    "study key twice": _c(study() + 'name = "again"\n', "not valid TOML"),
    "study binary": _c("\x00\x01\x02", "not valid TOML"),
    # sizes
    "too many runs": _c(study({"seeds": "20000"}), "20,000 runs", ("run",)),
    "too many steps": _c(study({"duration": "2e6"}), "steps per run", ("run",)),
    "too many runs by sweep": _c(canal(more="[sweep]\ntheta = [0.5, 0.6, 0.7, 0.8]\n")
                                 .replace("seeds = 1", "seeds = 3000"), "12,000 runs",
                                 ("run",)),
    "duration below sampling time": _c(study({"duration": "0.5"}), "sampling time"),
}


def _digest(folder: Path) -> dict[str, str]:
    """Every file below ``folder`` (the lock file aside) and its SHA-256."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name != ".lock"}


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    """A results folder holding two finished runs."""
    root = tmp_path_factory.mktemp("finished")
    path = root / "done.toml"
    path.write_text(study({"seeds": "2"}))
    assert main(["run", str(path), "-o", str(root / "res"), "-q", "--no-figures"]) == 0
    return root / "res"


@pytest.fixture
def no_work(monkeypatch):
    """Make every command's work fail the test: invalid input is refused before it."""
    from mpcbench import bench, cli, openloop

    def must_not_run(*args, **kwargs):
        raise AssertionError("the command started work on invalid input")

    monkeypatch.setattr(cli, "execute", must_not_run)
    monkeypatch.setattr(openloop, "sample_instances", must_not_run)
    monkeypatch.setattr(openloop, "benchmark", must_not_run)
    monkeypatch.setattr(bench, "run_suite", must_not_run)


def _check(code: int, captured, what: str) -> None:
    """Exit 2, one line naming ``what``, no traceback, nothing on stdout."""
    lines = [line for line in captured.err.splitlines() if line.strip()]
    assert code == 2, captured.err
    assert len(lines) == 1, lines
    assert lines[0].startswith("mpcbench: error: ") and what in lines[0], lines[0]
    assert "Traceback" not in captured.err and captured.out == ""


def _write_case(tmp_path: Path, case: Case) -> Path:
    for name, content in case.files.items():
        target = tmp_path / name
        (target.write_bytes if isinstance(content, bytes) else target.write_text)(content)
    path = tmp_path / "bad.toml"
    path.write_text(case.text.replace("{dir}", str(tmp_path)))
    return path


@pytest.mark.parametrize(("kind", "command"), [(kind, command) for kind, case in STUDIES.items()
                                             for command in case.commands])
def test_a_malformed_study_is_refused_in_one_line(tmp_path, capsys, finished, no_work,
                                                  kind, command):
    case = STUDIES[kind]
    path = _write_case(tmp_path, case)
    out = tmp_path / "res"
    shutil.copytree(finished, out)
    before = _digest(out)
    args = ["-o", str(out)] if command == "run" else ["-o", str(tmp_path / "ol")]
    code = main([command, str(path), *args, "-q"] + (["--no-figures"] if command == "run"
                                                     else []))
    _check(code, capsys.readouterr(), case.field)
    assert _digest(out) == before, "a finished run was touched"
    assert not (tmp_path / "ol").exists(), "partial open-loop output"


#: (command-line arguments after ``run STUDY -o RESULTS``, what the error names)
RUN_OPTIONS: dict[str, tuple[list[str], str]] = {
    "duration nan": (["--duration", "nan"], "duration"),
    "duration inf": (["--duration", "inf"], "duration"),
    "duration -inf": (["--duration", "-inf"], "duration"),
    "duration huge": (["--duration", "1e400"], "duration"),
    "duration negative": (["--duration", "-5"], "duration"),
    "duration zero": (["--duration", "0"], "duration"),
    "duration below dt": (["--duration", "0.2"], "duration"),
    "duration word": (["--duration", "abc"], "--duration"),
    "workers negative": (["--workers", "-1"], "workers"),
    "workers zero": (["--workers", "0"], "workers"),
    "workers fraction": (["--workers", "1.5"], "--workers"),
    "seeds zero": (["--seeds", "0"], "seeds"),
    "seeds negative": (["--seeds", "-3"], "seeds"),
    "seeds fraction": (["--seeds", "1.5"], "--seeds"),
    "seeds huge": (["--seeds", "100000"], "100,000 runs"),
    "solver twice": (["--solver", "sqp-rti:osqp", "--solver", "sqp-rti:osqp"], "solvers"),
    "solver unknown": (["--solver", "warp:drive"], "warp"),
    "solver empty": (["--solver", ""], "solvers.0.name"),
    "solver variant empty": (["--solver", "casadi:"], "casadi"),
    "network for tanks": (["--network", "1d"], "network"),
    "executor unknown": (["--executor", "gpu"], "--executor"),
    "address malformed": (["--executor", "dask", "--address", "not an address"], "address"),
    "address without port": (["--executor", "dask", "--address", "tcp://host"], "address"),
    "option unknown solver": (["--option", "nobody.tol=1"], "--option"),
    "option without value": (["--option", "sqp-rti:osqp.preset"], "--option"),
    "option without key": (["--option", "sqp-rti:osqp=1"], "--option"),
    "option refused by backend": (["--option", "sqp-rti:osqp.preset=nonsense"], "preset"),
    "unknown flag": (["--frobnicate"], "--frobnicate"),
    "extra argument": (["extra"], "extra"),
}


@pytest.mark.parametrize("kind", list(RUN_OPTIONS))
def test_malformed_run_options_are_refused_in_one_line(tmp_path, capsys, finished, no_work,
                                                       kind):
    args, what = RUN_OPTIONS[kind]
    path = tmp_path / "ok.toml"
    path.write_text(study({"seeds": "2"}))
    out = tmp_path / "res"
    shutil.copytree(finished, out)
    before = _digest(out)
    code = main(["run", str(path), "-o", str(out), "-q", "--no-figures", *args])
    _check(code, capsys.readouterr(), what)
    assert _digest(out) == before


def _canal_network_override(tmp_path: Path) -> list[str]:
    (tmp_path / "broken.toml").write_text("name = 1\n")
    return ["--network", str(tmp_path / "broken.toml")]


@dataclass(frozen=True)
class Command:
    """A whole command line built in a case's folder, and what the error names."""

    build: Callable[[Path], list[str]]
    field: str


def _file(folder: Path, name: str, data: bytes | str) -> str:
    path = folder / name
    (path.write_bytes if isinstance(data, bytes) else path.write_text)(data)
    return str(path)


def _good_study(folder: Path) -> str:
    return _file(folder, "ok.toml", study())


#: whole command lines for paths, files and options of every command
COMMANDS: dict[str, Command] = {
    # run: paths
    "run study missing": Command(lambda d: ["run", str(d / "none.toml")], "does not exist"),
    "run study a folder": Command(lambda d: ["run", str(d)], "not a file"),
    "run study not UTF-8": Command(lambda d: ["run", _file(d, "l.toml", b"name = '\xff'")],
                                   "not valid TOML"),
    "run -o a file": Command(lambda d: ["run", _good_study(d), "-o", _file(d, "f", "x")],
                             "is a file"),
    "run -o below a file": Command(lambda d: ["run", _good_study(d), "-o",
                                              _file(d, "f", "x") + "/sub"], "is a file"),
    "run -o empty": Command(lambda d: ["run", _good_study(d), "-o", ""], "results folder"),
    "run network override broken": Command(
        lambda d: ["run", _file(d, "c.toml", canal()), "-o", str(d / "res"),
                   *_canal_network_override(d)], "broken.toml"),
    # openloop
    "openloop study missing": Command(lambda d: ["openloop", str(d / "none.toml")],
                                      "does not exist"),
    "openloop study a folder": Command(lambda d: ["openloop", str(d)], "not a file"),
    "openloop -o a file": Command(lambda d: ["openloop", _good_study(d), "-o",
                                             _file(d, "f", "x")], "is a file"),
    "openloop -o below a file": Command(lambda d: ["openloop", _good_study(d), "-o",
                                                   _file(d, "f", "x") + "/sub"], "is a file"),
    "openloop instances zero": Command(lambda d: ["openloop", _good_study(d), "--instances",
                                                  "0"], "--instances"),
    "openloop instances negative": Command(lambda d: ["openloop", _good_study(d),
                                                      "--instances", "-2"], "--instances"),
    "openloop instances word": Command(lambda d: ["openloop", _good_study(d), "--instances",
                                                  "many"], "--instances"),
    "openloop preset unknown": Command(lambda d: ["openloop", _good_study(d), "--preset",
                                                  "fast"], "--preset"),
    # bench
    "bench suite unknown": Command(lambda d: ["bench", "nosuch"], "nosuch"),
    "bench part unknown": Command(lambda d: ["bench", "--part", "speed"], "--part"),
    "bench -o a file": Command(lambda d: ["bench", "-o", _file(d, "f", "x")], "is a file"),
    "bench -o below a file": Command(lambda d: ["bench", "-o", _file(d, "f", "x") + "/s"],
                                     "is a file"),
    "bench baseline a folder": Command(lambda d: ["bench", "-o", str(d / "res"),
                                                  "--save-baseline", str(d)], "baseline file"),
    "bench baseline below a file": Command(
        lambda d: ["bench", "-o", str(d / "res"), "--save-baseline",
                   _file(d, "f", "x") + "/b.json"], "baseline file"),
    "bench compare missing": Command(lambda d: ["bench", "--compare", str(d / "no.json")],
                                     "no.json"),
    "bench compare a folder": Command(lambda d: ["bench", "--compare", str(d)], "baseline"),
    "bench compare not UTF-8": Command(lambda d: ["bench", "--compare",
                                                  _file(d, "u.json", b"\xff{")], "not UTF-8"),
    "bench compare a list": Command(lambda d: ["bench", "--compare",
                                               _file(d, "l.json", "[1, 2]")],
                                    "not a bench result"),
    "bench compare not JSON": Command(lambda d: ["bench", "--compare",
                                                 _file(d, "j.json", "{")], "not valid JSON"),
    "bench compare empty": Command(lambda d: ["bench", "--compare", _file(d, "e.json", "")],
                                   "not valid JSON"),
    "bench compare without metrics": Command(
        lambda d: ["bench", "--compare", _file(d, "m.json", '{"suite": "default"}')],
        "not a bench result"),
    "bench compare other suite": Command(
        lambda d: ["bench", "--compare", _file(d, "s.json", '{"suite": "other", "version": 3, '
                                                            '"metrics": {}}')], "suite"),
    "bench compare other version": Command(
        lambda d: ["bench", "--compare", _file(d, "v.json", '{"suite": "default", '
                                                            '"version": 1, "metrics": {}}')],
        "v1"),
    "bench compare metric not a number": Command(
        lambda d: ["bench", "--compare", _file(
            d, "n.json", '{"suite": "default", "version": 3, '
            '"metrics": {"casadi:ipopt": {"success_rate": "high"}}}')], "success_rate"),
    "bench compare metrics not a table": Command(
        lambda d: ["bench", "--compare", _file(
            d, "t.json", '{"suite": "default", "version": 3, '
            '"metrics": {"casadi:ipopt": 5}}')], "casadi:ipopt"),
    "bench option unknown solver": Command(lambda d: ["bench", "--option", "nobody.tol=1"],
                                           "--option"),
    "bench option malformed": Command(lambda d: ["bench", "--option", "casadi:ipopt"],
                                      "--option"),
    "bench unknown flag": Command(lambda d: ["bench", "--fast"], "--fast"),
    # report
    "report missing folder": Command(lambda d: ["report", str(d / "none")],
                                     "not a results folder"),
    "report on a file": Command(lambda d: ["report", _file(d, "f", "x")],
                                "not a results folder"),
    "report folder without runs": Command(lambda d: ["report", str(d)],
                                          "not a results folder"),
    "report without folder": Command(lambda d: ["report"], "results"),
    "report unknown flag": Command(lambda d: ["report", str(d), "--pretty"], "--pretty"),
    "no command": Command(lambda d: [], "command"),
    "unknown command": Command(lambda d: ["simulate"], "simulate"),
}


@pytest.mark.parametrize("kind", list(COMMANDS))
def test_malformed_command_lines_are_refused_in_one_line(tmp_path, capsys, no_work, kind):
    command = COMMANDS[kind]
    args = command.build(tmp_path)
    before = _digest(tmp_path)
    code = main(args)
    _check(code, capsys.readouterr(), command.field)
    assert _digest(tmp_path) == before, "partial output"


def _report_case(name: str, results: Path) -> list[str]:
    """Damage a copy of finished results for report case ``name``; the arguments to pass."""
    if name == "reference unknown":
        return ["--reference", "nosuch"]
    for kind, file in (("summary is a folder", "summary.parquet"),
                       ("report.md is a folder", "report.md"), ("lock is a folder", ".lock")):
        if name == kind:
            (results / file).unlink(missing_ok=True)
            (results / file).mkdir()
    if name == "runs is a file":
        shutil.rmtree(results / "runs")
        (results / "runs").write_text("x")
    return []


REPORTS = {"reference unknown": "nosuch", "summary is a folder": "summary.parquet",
           "report.md is a folder": "report.md", "lock is a folder": ".lock",
           "runs is a file": "not a results folder"}


@pytest.mark.parametrize("kind", list(REPORTS))
def test_report_on_a_damaged_folder_is_one_line_and_loses_nothing(tmp_path, capsys,
                                                                  finished, kind):
    out = tmp_path / "res"
    shutil.copytree(finished, out)
    args = _report_case(kind, out)
    runs = {p.name: p.read_bytes() for p in (out / "runs").glob("*.parquet")} if (
        out / "runs").is_dir() else {}
    code = main(["report", str(out), "--no-figures", *args])
    _check(code, capsys.readouterr(), REPORTS[kind])
    if runs:
        assert {p.name: p.read_bytes() for p in (out / "runs").glob("*.parquet")} == runs


def test_report_while_a_study_holds_the_folder_is_one_line(tmp_path, capsys, finished):
    from mpcbench.lock import folder_lock

    out = tmp_path / "res"
    shutil.copytree(finished, out)
    before = _digest(out)
    with folder_lock(out):
        code = main(["report", str(out), "--no-figures"])
    captured = capsys.readouterr()
    _check(code, captured, "in use by another study (pid")
    assert "--wait" in captured.err
    assert _digest(out) == before, "a report was written while the study held the folder"


def test_the_table_has_at_least_150_cases_across_the_four_commands():
    commands = {"run": 0, "openloop": 0, "report": 0, "bench": 0}
    commands["run"] += len(RUN_OPTIONS)
    for case in STUDIES.values():
        for command in case.commands:
            commands[command] += 1
    for name in COMMANDS:
        first = name.split()[0]
        if first in commands:
            commands[first] += 1
    commands["report"] += len(REPORTS) + 1
    assert sum(commands.values()) >= 150 and all(commands.values()), commands
