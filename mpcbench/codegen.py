"""Compile CasADi functions to C once and cache the shared library on disk.

The cache key is the SHA-256 of the generated C source (plus compiler flags), so
the same problem is compiled once per machine, whichever process asks first.
Where no C compiler is found, the functions are used through CasADi's virtual
machine and a single warning says so.

Environment
-----------
``MPCBENCH_CACHE``
    Cache folder (default ``~/.cache/mpcbench``).
``MPCBENCH_CC``
    Compiler command (default ``gcc``, then ``cc``). ``none`` disables compilation.
``MPCBENCH_CFLAGS``
    Flags for every library (default: as the caller asks, see below).

Flags. By default ``-O2 -fPIC -shared`` (:data:`PORTABLE_FLAGS`). A caller whose
code is dominated by long vector loops asks for :data:`VECTOR_FLAGS` (``-O3
-march=native``; ``-fno-math-errno``, so that ``sqrt`` is the processor's
instruction rather than a call guarded for ``errno``, which no generated code reads:
the values are the same, ``sqrt`` being correctly rounded either way; and hidden
visibility for everything but CasADi's exported entry points, so that calls to its
small helpers such as ``casadi_sq`` are direct and inlined rather than made through
the PLT): the C/GMRES update does (``docs/cgmres.md`` gives what each flag bought). The NLP
functions of the other backends are compiled at ``-O2`` (what each choice
bought is measured in ``docs/benchmarks.md``). A compiler that
rejects ``-march=native`` is retried with the portable flags. A ``-march=native``
library runs only on CPUs like this one, so the cache key then includes the CPU's
model and feature flags.
"""

from __future__ import annotations

import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca

#: the default flags
PORTABLE_FLAGS = "-O2 -fPIC -shared"
#: for code dominated by long vector loops (vectorised for this CPU)
VECTOR_FLAGS = ("-O3 -march=native -fno-math-errno -fvisibility=hidden -DGCC_HASCLASSVISIBILITY"
                " -fPIC -shared")
_warned_no_compiler = False


class NoCompilerWarning(UserWarning):
    """Emitted once when functions run in CasADi's virtual machine instead of compiled C."""


def cache_dir() -> Path:
    path = Path(os.environ.get("MPCBENCH_CACHE", Path.home() / ".cache" / "mpcbench"))
    path.mkdir(parents=True, exist_ok=True)
    return path


def find_compiler() -> str | None:
    """The C compiler to use, or ``None`` when there is none (or it is disabled)."""
    wanted = os.environ.get("MPCBENCH_CC")
    if wanted is not None:
        if wanted.lower() in ("", "none", "0", "off"):
            return None
        return shutil.which(wanted)
    for cand in ("gcc", "cc", "clang"):
        found = shutil.which(cand)
        if found:
            return found
    return None


def _warn_no_compiler() -> None:
    global _warned_no_compiler
    if not _warned_no_compiler:
        warnings.warn(
            "no C compiler found (set MPCBENCH_CC or install gcc): CasADi functions run in "
            "its virtual machine, which is several times slower",
            NoCompilerWarning,
            stacklevel=3,
        )
        _warned_no_compiler = True


def cpu_fingerprint() -> str:
    """The CPU's model name and feature flags (what ``-march=native`` compiles for)."""
    try:
        with open("/proc/cpuinfo") as f:
            lines = [ln for ln in f if ln.startswith(("model name", "flags", "Features"))]
        return "".join(sorted(set(lines)))
    except OSError:
        return platform.machine() + platform.processor()


def compile_source(source: str, name: str, flags: str = PORTABLE_FLAGS) -> Path | None:
    """Compile C ``source`` into a cached shared library; ``None`` without a compiler.

    ``flags`` are used unless ``MPCBENCH_CFLAGS`` is set.
    """
    cc = find_compiler()
    if cc is None:
        _warn_no_compiler()
        return None
    user_flags = os.environ.get("MPCBENCH_CFLAGS")
    flags = user_flags or flags
    lib, error = _compile_cached(cc, source, name, flags)
    if lib is None and user_flags is None and flags != PORTABLE_FLAGS:
        lib, error = _compile_cached(cc, source, name, PORTABLE_FLAGS)  # e.g. no -march=native
    if lib is None:
        warnings.warn(
            f"compiling {name} failed ({error[:300]}); using CasADi's virtual machine",
            NoCompilerWarning,
            stacklevel=2,
        )
    return lib


def _compile_cached(cc: str, source: str, name: str, flags: str) -> tuple[Path | None, str]:
    """The cached library of ``source`` built with ``flags``, or ``(None, compiler error)``."""
    key = source + "\0" + flags
    if "native" in flags:
        key += "\0" + cpu_fingerprint()
    digest = hashlib.sha256(key.encode()).hexdigest()[:20]
    lib = cache_dir() / f"{name}_{digest}.so"
    if lib.exists():
        return lib, ""
    with tempfile.TemporaryDirectory(dir=cache_dir()) as tmp:
        src = Path(tmp) / f"{name}.c"
        src.write_text(source)
        out = Path(tmp) / f"{name}.so"
        cmd = [cc, *flags.split(), str(src), "-o", str(out), "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:  # the errors, not the warnings that precede them
            errors = [ln for ln in proc.stderr.splitlines() if "error" in ln.lower()]
            return None, "; ".join(errors) or proc.stderr.strip()
        os.replace(out, lib)  # atomic: concurrent compilers never see a partial file
    return lib, ""


def compile_functions(functions: list[ca.Function], name: str,
                      flags: str = PORTABLE_FLAGS) -> list[ca.Function]:
    """Compiled equivalents of ``functions`` (same names and signatures).

    Falls back to the given functions themselves when no compiler is available.
    ``flags``: see the module docstring.
    """
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for fun in functions:
        gen.add(fun)
    lib = compile_source(gen.dump(), name, flags)
    if lib is None:
        return list(functions)
    return [ca.external(fun.name(), str(lib)) for fun in functions]
