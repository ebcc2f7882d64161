"""The convex QP's stage data as parameters of their structural nonzeros (``sparse_data``).

Truth is dense linear algebra: the sparse products against ``M_k v_k``, the factored
cost against ``½ zᵀ V max(Λ, 0) Vᵀ z`` of the full eigen-decomposition, and a QP
solution of the canal checked against the dense stage matrices and the dense
projected Hessians it must satisfy.
"""

from __future__ import annotations

import casadi as ca
import cvxpy as cp
import numpy as np
import pytest

from mpcbench import registry
from mpcbench.solvers.convex_qp import ConvexQpSolver
from mpcbench.solvers.convex_qp.sparse_data import (
    FactoredCost,
    SparseStageMatrix,
    psd_factor,
    psd_rank_bound,
)
from mpcbench.transcription import Transcription

RNG = np.random.default_rng(7)


def projected(H: np.ndarray) -> np.ndarray:
    """``V max(Λ, 0) Vᵀ`` of each symmetric matrix of a stack."""
    lam, V = np.linalg.eigh(0.5 * (H + np.swapaxes(H, -1, -2)))
    return V @ (np.maximum(lam, 0.0)[..., None] * np.swapaxes(V, -1, -2))


def pattern_of(mask: np.ndarray) -> ca.Sparsity:
    rows, cols = np.nonzero(mask)
    return ca.Sparsity.triplet(mask.shape[0], mask.shape[1], rows.tolist(), cols.tolist())


def random_with(mask: np.ndarray, n_stages: int) -> np.ndarray:
    """Symmetric matrices with exactly this (symmetric) structural pattern."""
    M = RNG.normal(size=(n_stages, *mask.shape)) * mask
    return 0.5 * (M + np.swapaxes(M, 1, 2))


def star(leaves: int, hubs: int = 1, leaf_diagonal: bool = False) -> np.ndarray:
    """Hubs coupled to every leaf and to each other; leaves coupled only to the hubs."""
    n = hubs + leaves
    mask = np.zeros((n, n), dtype=bool)
    mask[:hubs, :] = mask[:, :hubs] = True
    if leaf_diagonal:
        mask[np.arange(hubs, n), np.arange(hubs, n)] = True
    return mask


@pytest.mark.parametrize(("mask", "bound"), [
    (star(6), 1),                        # a robot coordinate and six variances
    (star(6, hubs=2), 2),                # two coordinates (2D, or two robots in 1D)
    (star(6, leaf_diagonal=True), 7),    # curved leaves: no zero subspace
    (np.ones((4, 4), dtype=bool), 4),
])
def test_rank_bound_of_known_patterns(mask, bound):
    block = np.arange(mask.shape[0])
    assert psd_rank_bound(pattern_of(mask), block) == bound


@pytest.mark.parametrize("mask", [star(5), star(7, hubs=2), star(3, hubs=3)])
def test_random_matrices_never_exceed_the_bound(mask):
    bound = psd_rank_bound(pattern_of(mask), np.arange(mask.shape[0]))
    H = random_with(mask, 500)
    lam = np.linalg.eigvalsh(H)
    assert (lam > 1e-12 * np.abs(lam).max()).sum(axis=1).max() <= bound
    low = psd_factor(H, rank=bound)
    assert low.shape == (500, bound, mask.shape[0])
    np.testing.assert_allclose(np.swapaxes(low, 1, 2) @ low, projected(H), atol=1e-12)


def test_sparse_stage_matrix_is_the_dense_product():
    n_stages, rows, cols = 4, 5, 3
    mask = RNG.random((rows, cols)) < 0.4
    mask[0, 0] = True
    M = RNG.normal(size=(n_stages, rows, cols)) * mask
    mat = SparseStageMatrix(cp, pattern_of(mask), n_stages, "M")
    assert mat.param.shape == (n_stages, mask.sum())
    values = {}
    mat.fill(lambda p, v: values.__setitem__(p.id, v), M)
    mat.param.value = values[mat.param.id]
    np.testing.assert_array_equal(mat.dense(values[mat.param.id]), M)
    V = cp.Variable((n_stages, cols))
    V.value = RNG.normal(size=(n_stages, cols))
    np.testing.assert_allclose(mat.times(V).value, np.einsum("krc,kc->kr", M, V.value),
                               atol=1e-13)
    assert mat.times(V).is_dpp()


def test_empty_pattern_has_no_parameter():
    mat = SparseStageMatrix(cp, ca.Sparsity(3, 2), 4, "E")
    assert mat.param is None
    np.testing.assert_array_equal(mat.times(cp.Variable((4, 2))), np.zeros((4, 3)))
    mat.fill(lambda p, v: pytest.fail("nothing to fill"), np.zeros((4, 3, 2)))


def test_factored_cost_is_half_the_projected_quadratic():
    # variables: 0 diagonal only, 1 absent, 2..7 a star (hub 2), 8..9 a dense pair
    n, n_stages = 10, 6
    mask = np.zeros((n, n), dtype=bool)
    mask[0, 0] = True
    mask[2:8, 2:8] = star(5)
    mask[8:, 8:] = True
    cost = FactoredCost(cp, pattern_of(mask), n_stages, "R")
    assert cost.diag_idx.tolist() == [0]
    assert [b.tolist() for b in cost.blocks] == [list(range(2, 8)), [8, 9]]
    assert cost.ranks == [1, 2]
    H = random_with(mask, n_stages)
    H[:, 0, 0] = -0.3  # a negative diagonal entry is clipped at zero
    values = {}
    cost.fill(lambda p, v: values.__setitem__(p.id, v), H)
    for p in cost.expr(cp.Variable((n_stages, n))).parameters():
        p.value = values[p.id]
    Z = cp.Variable((n_stages, n))
    Z.value = RNG.normal(size=(n_stages, n))
    want = 0.5 * np.einsum("ki,kij,kj->", Z.value, projected(H), Z.value)
    assert cost.expr(Z).value == pytest.approx(want, rel=1e-12)
    assert cost.expr(Z).is_dpp()


@pytest.fixture(scope="module")
def canal():
    problem = registry.formulation("canal", network="1d", settings={"N": 8}).build("2SA")
    return problem, Transcription(problem.solver_ocp)


@pytest.mark.skipif("clarabel" not in ConvexQpSolver.available_variants(),
                    reason="needs cvxpy's Clarabel")
def test_qp_solution_satisfies_the_dense_model(canal):
    """The QP's step obeys the dense linearised dynamics; its objective is the dense one."""
    problem, nlp = canal
    solver = registry.solver("convex-qp:clarabel")
    solver.setup(nlp, {"mode": "rti"})
    qp = solver.qp
    problem.plant.reset(np.random.default_rng(0))
    x0 = problem.estimator.reset(problem.plant)
    guess = nlp.initial_guess(x0)
    rng = np.random.default_rng(1)
    U = np.clip(guess.U + 0.1 * rng.normal(size=guess.U.shape), problem.ocp.u_lb,
                problem.ocp.u_ub)
    X = nlp.simulate(x0, U)
    p = problem.ocp.p_default
    qp.linearise(x0, p, X, U)
    status, _, _ = qp.solve()
    assert status.ok
    dX, dU = qp.dX_value, qp.dU_value
    A, B = qp.stage_matrices("A"), qp.stage_matrices("B")
    gap = qp.value_of(qp.params["gap"])
    resid = dX[1:] - np.einsum("kij,kj->ki", A, dX[:-1]) - np.einsum("kij,kj->ki", B, dU) - gap
    assert np.abs(resid).max() < 1e-7
    # the dense Hessians from the stage function, projected by full eigen-decomposition
    out = dict(zip(qp._names, qp._stage(X[:-1].T, U.T, p), strict=True))
    nz = nlp.nx + nlp.nu
    H = np.asarray(out["H"]).reshape(nz, nlp.N, nz).transpose(1, 0, 2)
    dZ = np.hstack([dX[:-1], dU])
    value = (0.5 * np.einsum("ki,kij,kj->", dZ, projected(H), dZ)
             + np.sum(qp.value_of(qp.params["q"]) * dZ)
             + qp.value_of(qp.params["qN"]) @ dX[-1]
             + 0.5 * solver.opts.proximal * np.sum(dU ** 2))
    if qp.slack_value is not None:
        value += solver.opts.slack_weight * np.sum(qp.slack_value)
    assert qp.value == pytest.approx(value, rel=1e-7, abs=1e-9)
    # the parameters hold fewer entries than the dense stage matrices alone
    n_par = sum(prm.size for prm in qp.problem.parameters())
    assert n_par < nlp.N * nlp.nx * (nlp.nx + nlp.nu)
