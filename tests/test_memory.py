"""``mpcbench.memory``: the memory left for an allocation, read as Linux reports it."""

from __future__ import annotations

from pathlib import Path

from mpcbench import memory


def test_available_bytes_reads_memavailable(tmp_path: Path):
    info = tmp_path / "meminfo"
    info.write_text("MemTotal:       24000000 kB\nMemFree:   100 kB\n"
                    "MemAvailable:   2097152 kB\nBuffers: 5 kB\n")
    assert memory.available_bytes(info) == 2097152 * 1024 == 2 * 2**30


def test_an_unreadable_or_malformed_meminfo_falls_back_to_the_free_pages(tmp_path: Path,
                                                                         monkeypatch):
    pages = {"SC_AVPHYS_PAGES": 1000, "SC_PAGE_SIZE": 4096}
    monkeypatch.setattr(memory.os, "sysconf", pages.__getitem__)
    bad = tmp_path / "meminfo"
    bad.write_text("MemAvailable: lots kB\n")
    assert memory.available_bytes(tmp_path / "missing") == 4096 * 1000
    assert memory.available_bytes(bad) == 4096 * 1000
    bad.write_text("MemTotal: 5 kB\n")  # no MemAvailable line (an old kernel)
    assert memory.available_bytes(bad) == 4096 * 1000


def test_no_report_at_all_is_none(tmp_path: Path, monkeypatch):
    def unsupported(name: str) -> int:
        raise ValueError(name)

    monkeypatch.setattr(memory.os, "sysconf", unsupported)
    assert memory.available_bytes(tmp_path / "missing") is None


def test_the_real_machine_reports_a_positive_amount():
    found = memory.available_bytes()
    assert found is None or found > 0


def test_gib_reads_as_a_message():
    assert memory.gib(26.4 * 2**30) == "26.4 GiB"
    assert memory.gib(0) == "0.0 GiB"
