"""Compiled functions: cached by content hash, equal to CasADi's, VM fallback warns once."""

from __future__ import annotations

import warnings

import casadi as ca
import numpy as np
import pytest

from mpcbench import codegen


def _fun(scale: float) -> ca.Function:
    x = ca.SX.sym("x", 3)
    return ca.Function("toy", [x], [scale * ca.sum1(ca.erf(x)) * ca.sumsqr(x)])


def test_compiled_function_is_cached_and_exact(tmp_path, monkeypatch):
    monkeypatch.setenv("MPCBENCH_CACHE", str(tmp_path))
    monkeypatch.delenv("MPCBENCH_CC", raising=False)
    if codegen.find_compiler() is None:
        pytest.skip("no C compiler on this machine")
    (compiled,) = codegen.compile_functions([_fun(2.0)], "toy")
    libs = list(tmp_path.glob("toy_*.so"))
    assert len(libs) == 1
    stamp = libs[0].stat().st_mtime_ns
    (again,) = codegen.compile_functions([_fun(2.0)], "toy")
    assert [p.stat().st_mtime_ns for p in tmp_path.glob("toy_*.so")] == [stamp]
    codegen.compile_functions([_fun(3.0)], "toy")  # other content, other library
    assert len(list(tmp_path.glob("toy_*.so"))) == 2
    x = np.array([0.3, -1.2, 2.0])
    assert float(compiled(x)) == pytest.approx(float(_fun(2.0)(x)), rel=1e-14)
    assert float(again(x)) == float(compiled(x))


def test_without_a_compiler_the_vm_is_used_with_one_warning(tmp_path, monkeypatch):
    monkeypatch.setenv("MPCBENCH_CACHE", str(tmp_path))
    monkeypatch.setenv("MPCBENCH_CC", "none")
    monkeypatch.setattr(codegen, "_warned_no_compiler", False)
    f = _fun(2.0)
    with pytest.warns(codegen.NoCompilerWarning, match="no C compiler"):
        (out,) = codegen.compile_functions([f], "toy")
    assert out is f and not list(tmp_path.glob("*.so"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        codegen.compile_functions([f], "toy")  # no second warning


def test_native_libraries_are_keyed_by_cpu(tmp_path, monkeypatch):
    """``-march=native`` code runs only on CPUs like the compiling one: other CPU, other key."""
    monkeypatch.setenv("MPCBENCH_CACHE", str(tmp_path))
    monkeypatch.delenv("MPCBENCH_CC", raising=False)
    monkeypatch.delenv("MPCBENCH_CFLAGS", raising=False)
    if codegen.find_compiler() is None:
        pytest.skip("no C compiler on this machine")
    native = codegen.VECTOR_FLAGS
    codegen.compile_functions([_fun(2.0)], "toy", native)
    monkeypatch.setattr(codegen, "cpu_fingerprint", lambda: "another cpu")
    codegen.compile_functions([_fun(2.0)], "toy", native)
    assert len(list(tmp_path.glob("toy_*.so"))) == 2
    codegen.compile_functions([_fun(2.0)], "toy")  # portable: the CPU is not in the key
    monkeypatch.setattr(codegen, "cpu_fingerprint", lambda: "a third cpu")
    codegen.compile_functions([_fun(2.0)], "toy")
    assert len(list(tmp_path.glob("toy_*.so"))) == 3


def test_no_math_errno_changes_no_value(tmp_path, monkeypatch):
    """``VECTOR_FLAGS`` inline ``sqrt`` (``-fno-math-errno``): with fused multiply-adds
    off every value, NaN of a negative argument included, is bitwise the one with
    ``errno``; with them (``-march=native`` lets the compiler contract ``a b + c``
    where it likes) the two differ by a rounding at most."""
    monkeypatch.setenv("MPCBENCH_CACHE", str(tmp_path))
    monkeypatch.delenv("MPCBENCH_CC", raising=False)
    monkeypatch.delenv("MPCBENCH_CFLAGS", raising=False)
    if codegen.find_compiler() is None:
        pytest.skip("no C compiler on this machine")
    assert "-fno-math-errno" in codegen.VECTOR_FLAGS.split()
    x = ca.SX.sym("x", 4)
    y = ca.sqrt(x) * ca.erf(x) + ca.tanh(ca.sqrt(x + 2)) / ca.sqrt(ca.exp(x) + x**2)
    fun = ca.Function("toy_math", [x], [y])

    def pair(extra: str) -> tuple[ca.Function, ca.Function]:
        flags = codegen.VECTOR_FLAGS + extra
        (fast,) = codegen.compile_functions([fun], "toy", flags)
        (slow,) = codegen.compile_functions([fun], "toy", flags.replace("-fno-math-errno", ""))
        return fast, slow

    exact, contracted = pair(" -ffp-contract=off"), pair("")
    assert len(list(tmp_path.glob("toy_*.so"))) == 4
    rng = np.random.default_rng(0)
    for _ in range(200):
        v = rng.uniform(-3, 30, 4)
        a, b = (np.asarray(f(v)).ravel() for f in exact)
        assert np.array_equal(a, b, equal_nan=True), (v, a, b)
        a, b = (np.asarray(f(v)).ravel() for f in contracted)
        np.testing.assert_allclose(a, b, rtol=1e-15, equal_nan=True)
    assert np.isnan(np.asarray(exact[0](np.array([-1.0, 1, 2, 3]))).ravel()[0])


def test_a_compiler_without_native_flags_gets_the_portable_ones(tmp_path, monkeypatch):
    """A compiler that rejects ``-march=native`` still compiles (no VM fallback, no warning)."""
    real = codegen.find_compiler()
    if real is None:
        pytest.skip("no C compiler on this machine")
    fake = tmp_path / "cc-without-native"
    fake.write_text('#!/bin/sh\nfor a in "$@"; do [ "$a" = "-march=native" ] && '
                    f'{{ echo "unknown -march" >&2; exit 1; }}; done\nexec {real} "$@"\n')
    fake.chmod(0o755)
    monkeypatch.setenv("MPCBENCH_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("MPCBENCH_CC", str(fake))
    monkeypatch.delenv("MPCBENCH_CFLAGS", raising=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error", codegen.NoCompilerWarning)
        (compiled,) = codegen.compile_functions([_fun(2.0)], "toy", codegen.VECTOR_FLAGS)
    x = np.array([0.3, -1.2, 2.0])
    assert float(compiled(x)) == pytest.approx(float(_fun(2.0)(x)), rel=1e-14)
    assert compiled.class_name() == "External"  # compiled, not the given function


def test_fastcall_again_repeats_the_last_evaluation():
    """``FastCall.again`` evaluates the inputs of the last call once more (benchmarks use it
    to time the compiled code alone)."""
    from mpcbench.fastcall import FastCall

    f = _fun(2.0)
    call = FastCall(f)
    x1, x2 = np.array([0.3, -1.2, 2.0]), np.array([1.0, 0.5, -0.1])
    first = float(call(x1)[0][0])
    assert first == pytest.approx(float(f(x1)), rel=1e-14)
    call.out[0][:] = 0.0  # the buffer is refilled by the evaluation, not left over
    assert float(call.again()[0][0]) == first
    call(x2)
    assert float(call.again()[0][0]) == pytest.approx(float(f(x2)), rel=1e-14)


def test_fastcall_vector_is_the_dm_call_bit_for_bit():
    """``FastCall.vector`` (the closed loop's plant, estimator and stage cost) returns exactly
    what the ``DM`` call does, for dense and structurally sparse outputs alike."""
    from mpcbench.fastcall import FastCall

    x = ca.SX.sym("x", 3)
    dense = ca.Function("d", [x], [ca.vertcat(ca.exp(-x[0] * x[1]), ca.sin(x[2]) / 3, x[0])])
    sparse = ca.Function("s", [x], [ca.vertcat(ca.SX(1, 1), x[1] ** 3, ca.SX(1, 1))])
    rng = np.random.default_rng(5)
    for fn in (dense, sparse):
        call = FastCall(fn)
        for _ in range(20):
            v = rng.standard_normal(3)
            want = np.asarray(fn(v), dtype=float).reshape(-1)
            got = call.vector(v)
            assert got.shape == want.shape
            assert np.array_equal(got, want)
