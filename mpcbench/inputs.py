"""What a run depends on beyond its configuration, for content-addressed run ids.

A run's id hashes its configuration and these inputs: the SHA-256 of every file a
string in ``formulation_options`` names (at any depth: a network file, a data file),
hashed in place of the file's path, the mpcbench version, and the formulation's own
``fingerprint()`` when it offers one (a JSON-serialisable dict, e.g. its resolved
settings). An edited network file therefore gives new run ids, a moved one does
not, and ``report`` can tell runs of different file contents apart. The stored
configuration keeps the paths, for display.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mpcbench import __version__
from mpcbench.errors import ConfigError, one_line


def _is_file(text: str) -> bool:
    try:
        return Path(text).is_file()
    except (OSError, ValueError):  # a name too long, a NUL byte: not a file
        return False


def _sha256(path: Path, where: str) -> str:
    digest = hashlib.sha256()
    try:
        with path.open("rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                digest.update(block)
    except OSError as exc:
        raise ConfigError(f"{where}: cannot read {path} ({exc.strerror})") from None
    return digest.hexdigest()


def file_digests(options: Any, prefix: str = "formulation_options") -> dict[str, str]:
    """``{option path: SHA-256}`` of every string in ``options`` that names a file."""
    out: dict[str, str] = {}
    if isinstance(options, str):
        if _is_file(options):
            out[prefix] = _sha256(Path(options), prefix)
    elif isinstance(options, dict):
        for key, value in options.items():
            out.update(file_digests(value, f"{prefix}.{key}"))
    elif isinstance(options, (list, tuple)):
        for i, value in enumerate(options):
            out.update(file_digests(value, f"{prefix}.{i}"))
    return out


def with_files_as(options: Any, files: dict[str, str], stand_in: Callable[[str], str],
                  prefix: str = "formulation_options") -> Any:
    """``options`` with each string :func:`file_digests` found replaced by ``stand_in(sha)``.

    The run id hashes the options with the files' digests in place of their paths, so
    a file's content matters and where it lies does not.
    """
    if prefix in files and isinstance(options, str):
        return stand_in(files[prefix])
    if isinstance(options, dict):
        return {k: with_files_as(v, files, stand_in, f"{prefix}.{k}") for k, v in options.items()}
    if isinstance(options, (list, tuple)):
        return [with_files_as(v, files, stand_in, f"{prefix}.{i}") for i, v in enumerate(options)]
    return options


def fingerprint(form: Any, name: str) -> Any:
    """The formulation's ``fingerprint()`` as plain JSON data, or ``None`` without one."""
    method = getattr(form, "fingerprint", None)
    if not callable(method):
        return None
    try:
        return json.loads(json.dumps(method(), sort_keys=True))
    except Exception as exc:  # noqa: BLE001 - a plugin's failure becomes one line
        raise ConfigError(f"formulation {name!r}: fingerprint() failed or is not JSON "
                          f"data ({type(exc).__name__}: {one_line(exc)})") from None


def run_inputs(form: Any, name: str, options: dict[str, Any]) -> dict[str, Any]:
    """The inputs of every run of formulation ``name`` built with ``options``."""
    inputs: dict[str, Any] = {"mpcbench": __version__, "files": file_digests(options)}
    fp = fingerprint(form, name)
    if fp is not None:
        inputs["fingerprint"] = fp
    return inputs
