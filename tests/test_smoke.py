"""``mpcbench list``: a backend is available only when it passes a one-step smoke check,
cached on disk; plugins marked ``listed = False`` are left out."""

from __future__ import annotations

import dataclasses
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from mpcbench import registry, smoke
from mpcbench.cli import main
from mpcbench.solution import Solution, Status


class TinyBackend:
    """A backend whose variant says how it misbehaves; logs its set-ups to a file (each
    smoke check runs in a child process of its own)."""

    family = "tiny"
    variants = ("good", "setup", "solve", "other", "crash", "hang")
    description = "tiny test backend"
    log: Path = Path("/nonexistent")

    def __init__(self, variant: str = "good"):
        self.variant = variant
        self.name = f"tiny:{variant}"

    def setup(self, transcription, options=None) -> None:
        with TinyBackend.log.open("a") as fh:
            fh.write(self.variant + "\n")
        if self.variant == "setup":
            raise RuntimeError("cannot factor\n   the KKT matrix")
        self.nlp = transcription

    def reset(self) -> None:
        pass

    def solve(self, x0, p, guess):
        if self.variant == "solve":
            raise ValueError("injected solve bug")
        if self.variant == "other":
            return {"X": None}
        if self.variant == "crash":
            os.kill(os.getpid(), signal.SIGSEGV)
        if self.variant == "hang":
            time.sleep(3600)
        N, nu = self.nlp.N, self.nlp.nu
        return Solution(X=np.tile(x0, (N + 1, 1)), U=np.zeros((N, nu)),
                        status=Status.MAX_ITER, solve_time=0.0)  # any status will do


class HiddenBackend(TinyBackend):
    family = "hidden"
    listed = False


@pytest.fixture
def tiny(monkeypatch, tmp_path):
    """Only the tiny backends installed, and a fresh verdict cache in ``tmp_path``."""
    real = registry.plugins

    def plugins(group: str) -> dict[str, registry.PluginEntry]:
        if group != registry.SOLVERS:
            return real(group)
        return {"tiny": registry.PluginEntry("tiny", "tests:TinyBackend", TinyBackend),
                "hidden": registry.PluginEntry("hidden", "tests:HiddenBackend",
                                               HiddenBackend)}

    monkeypatch.setattr(registry, "plugins", plugins)
    monkeypatch.setattr(smoke, "cache_path", lambda: tmp_path / "smoke.json")
    monkeypatch.setattr(TinyBackend, "log", tmp_path / "setups.log")
    monkeypatch.setattr(TinyBackend, "variants", TinyBackend.variants[:4])
    return tmp_path / "smoke.json"


def _setups() -> list[str]:
    """The variants set up so far, in the order they were."""
    log = TinyBackend.log
    return log.read_text().split() if log.exists() else []


def _clear() -> None:
    TinyBackend.log.unlink(missing_ok=True)


def _rows(out: str) -> dict[str, str]:
    """Solver name -> the rest of its line, from ``mpcbench list`` output."""
    solvers = out.split("Solvers:", 1)[1]
    return {line.split()[0]: line.split(None, 1)[1] for line in solvers.splitlines()
            if line.strip()}


def test_list_says_available_only_for_backends_that_set_up_and_solve(tiny, capsys):
    assert main(["list"]) == 0
    captured = capsys.readouterr()
    rows = _rows(captured.out)
    assert set(rows) == {"tiny:good", "tiny:setup", "tiny:solve", "tiny:other"}
    assert rows["tiny:good"].split()[0] == "available"
    assert rows["tiny:setup"] == ("unavailable  set-up fails on the canal 1D 1S problem "
                                  "(N = 5): RuntimeError: cannot factor the KKT matrix")
    assert rows["tiny:solve"] == ("unavailable  solve raises on the canal 1D 1S problem "
                                  "(N = 5): ValueError: injected solve bug")
    assert rows["tiny:other"].startswith("unavailable  solve on the canal 1D 1S problem "
                                         "(N = 5) returned dict, not a Solution")
    assert "smoke-checking 4 solver backend(s)" in captured.err


def test_the_verdicts_are_cached_and_recheck_runs_them_again(tiny, capsys, monkeypatch):
    assert main(["list"]) == 0
    first = capsys.readouterr()
    assert sorted(_setups()) == ["good", "other", "setup", "solve"]
    assert tiny.exists()
    _clear()
    assert main(["list"]) == 0
    second = capsys.readouterr()
    assert _setups() == [] and second.out == first.out
    assert "smoke-checking" not in second.err
    assert main(["list", "--recheck"]) == 0
    assert capsys.readouterr().out == first.out and len(_setups()) == 4
    _clear()
    real_version = smoke._version
    monkeypatch.setattr(smoke, "_version",
                        lambda pkg: "99.0" if pkg == "casadi" else real_version(pkg))
    assert main(["list"]) == 0  # another casadi: the cached verdicts no longer apply
    assert len(_setups()) == 4


def test_a_new_version_of_the_plugins_package_is_checked_again(tiny, capsys, monkeypatch):
    assert main(["list"]) == 0
    _clear()
    before = registry.plugins

    def upgraded(group: str) -> dict[str, registry.PluginEntry]:
        return {name: dataclasses.replace(entry, provider="tinypkg 2.0")
                for name, entry in before(group).items()}

    monkeypatch.setattr(registry, "plugins", upgraded)
    assert main(["list"]) == 0
    assert len(_setups()) == 4


def test_a_damaged_cache_is_checked_again(tiny, capsys):
    tiny.write_text("{ not json")
    assert main(["list"]) == 0
    assert len(_setups()) == 4
    assert _rows(capsys.readouterr().out)["tiny:good"].startswith("available")


def test_the_fault_backend_is_not_listed_but_still_usable(monkeypatch, tmp_path, capsys):
    checked: list[str] = []

    def check(name: str) -> smoke.Verdict:
        checked.append(name)
        return smoke.Verdict(True)

    monkeypatch.setattr(smoke, "check", check)
    monkeypatch.setattr(smoke, "cache_path", lambda: tmp_path / "smoke.json")
    assert main(["list"]) == 0
    rows = _rows(capsys.readouterr().out)
    assert "casadi:ipopt" in rows and not any(name.startswith("fault") for name in rows)
    assert not any(name.startswith("fault") for name in checked)
    assert registry.solver("fault:raise").name == "fault:raise"


def test_casadi_ipopt_passes_the_real_smoke_check():
    assert smoke.check("casadi:ipopt") == smoke.Verdict(True)


def test_a_plugin_that_crashes_or_hangs_costs_only_its_own_verdict(tiny, capsys, monkeypatch):
    monkeypatch.setattr(TinyBackend, "variants", ("good", "crash", "hang"))
    monkeypatch.setattr(smoke, "SOLVE_TIMEOUT", 2.0)
    t0 = time.monotonic()
    assert main(["list"]) == 0
    assert time.monotonic() - t0 < 60
    rows = _rows(capsys.readouterr().out)
    assert rows["tiny:good"].split()[0] == "available"
    assert rows["tiny:crash"] == ("unavailable  the check's process died during solve on the "
                                  "canal 1D 1S problem (N = 5) (killed by SIGSEGV)")
    assert rows["tiny:hang"] == ("unavailable  solve on the canal 1D 1S problem (N = 5) did "
                                 "not finish within 2 s: stopped")


def test_a_set_up_that_hangs_is_stopped_at_its_own_limit(tiny, capsys, monkeypatch):
    def slow_setup(self, transcription, options=None):
        time.sleep(3600)

    monkeypatch.setattr(TinyBackend, "variants", ("good",))
    monkeypatch.setattr(TinyBackend, "setup", slow_setup)
    monkeypatch.setattr(smoke, "SETUP_TIMEOUT", 1.0)
    assert main(["list"]) == 0
    assert _rows(capsys.readouterr().out)["tiny:good"] == (
        "unavailable  set-up on the canal 1D 1S problem (N = 5) did not finish within 1 s: "
        "stopped")
