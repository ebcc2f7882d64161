/* Forward-difference GMRES of the C/GMRES update (Ohtsuka 2004, Algorithm FDGMRES).
 *
 * k Arnoldi steps with modified Gram-Schmidt, Givens rotations on the Hessenberg
 * matrix and back substitution, right-preconditioned: A M z = b, x = x0 + M z.
 * The products A v and M v are callbacks (the CasADi-generated pieces of the
 * update, see native.py), so that the loop itself is plain C: one pass over the
 * vectors per dot product and per update of w.
 *
 * Every division is guarded as in gmres.py: a zero residual (a converged iterate)
 * gives a zero correction, not NaN.
 *
 * This file is appended to CasADi-generated code, which defines casadi_real,
 * casadi_int and includes math.h.
 */

#define CG_TINY 1e-300

/* out = A v (j = 0: the initial guess; j = i + 1: the i-th preconditioned direction),
 * or out = M v (j = the basis index) */
typedef int (*cg_map)(void* data, casadi_int j, const casadi_real* v, casadi_real* out);

/* x . y with eight partial sums in a fixed order (vectorisable, reproducible) */
static casadi_real cg_dot(casadi_int n, const casadi_real* x, const casadi_real* y) {
  casadi_real s[8] = {0, 0, 0, 0, 0, 0, 0, 0};
  casadi_int i, l;
  for (i = 0; i + 8 <= n; i += 8)
    for (l = 0; l < 8; ++l) s[l] += x[i + l] * y[i + l];
  for (; i < n; ++i) s[0] += x[i] * y[i];
  return ((s[0] + s[1]) + (s[2] + s[3])) + ((s[4] + s[5]) + (s[6] + s[7]));
}

/* y += a x */
static void cg_axpy(casadi_int n, casadi_real a, const casadi_real* x, casadi_real* y) {
  casadi_int i;
  for (i = 0; i < n; ++i) y[i] += a * x[i];
}

static casadi_real cg_safe_div(casadi_real a, casadi_real b) {
  return fabs(b) > CG_TINY ? a / b : 0;
}

/* Doubles of work cg_fdgmres needs for dimension n and k iterations. */
#define CG_FDGMRES_WORK(n, k) ((2 * (k) + 1) * (n) + (n) + (k + 1) * (k) + 3 * (k) + 1)

/* Solve A x = b approximately in the k-dimensional Krylov space from x0.
 * prec may be 0 (no preconditioner). Outputs x (n), the residual norm |b - A x|
 * from the Givens recursion, and the coefficients y (k) with x = x0 + M sum_j y_j V_j.
 * The preconditioned directions Z_j = M V_j are kept (as in flexible GMRES), so that
 * x = x0 + sum_j y_j Z_j needs no further application of M.
 * Returns nonzero if a callback fails. */
static int cg_fdgmres(casadi_int n, casadi_int k, const casadi_real* b, const casadi_real* x0,
                      cg_map apply, cg_map prec, void* data, casadi_real* x,
                      casadi_real* residual, casadi_real* y, casadi_real* work) {
  casadi_real *V = work, *Z = V + (k + 1) * n, *w = Z + k * n, *H = w + n;
  casadi_real *cs = H + (k + 1) * k, *sn = cs + k, *g = sn + k;
  casadi_real beta, hij, hi1j, den, acc, scale;
  casadi_int i, j, m;
#define CG_H(r, c) H[(r) + (c) * (k + 1)]
  if (apply(data, 0, x0, w)) return 1;
  for (i = 0; i < n; ++i) V[i] = b[i] - w[i];
  beta = sqrt(cg_dot(n, V, V));
  scale = cg_safe_div(1, beta);
  for (i = 0; i < n; ++i) V[i] *= scale;
  g[0] = beta;
  for (j = 1; j <= k; ++j) g[j] = 0;
  for (j = 0; j < k; ++j) {
    casadi_real* Vj = V + j * n;
    casadi_real* Vn = Vj + n;
    const casadi_real* d = Vj;
    if (prec) {
      if (prec(data, j, Vj, Z + j * n)) return 1;
      d = Z + j * n;
    }
    if (apply(data, j + 1, d, w)) return 1;
    for (i = 0; i <= j; ++i) {
      CG_H(i, j) = cg_dot(n, w, V + i * n);
      cg_axpy(n, -CG_H(i, j), V + i * n, w);
    }
    CG_H(j + 1, j) = sqrt(cg_dot(n, w, w));
    scale = cg_safe_div(1, CG_H(j + 1, j));
    for (i = 0; i < n; ++i) Vn[i] = scale * w[i];
    for (i = 0; i < j; ++i) { /* previous rotations on the new column */
      hij = CG_H(i, j);
      hi1j = CG_H(i + 1, j);
      CG_H(i, j) = cs[i] * hij + sn[i] * hi1j;
      CG_H(i + 1, j) = -sn[i] * hij + cs[i] * hi1j;
    }
    den = sqrt(CG_H(j, j) * CG_H(j, j) + CG_H(j + 1, j) * CG_H(j + 1, j));
    cs[j] = den > CG_TINY ? CG_H(j, j) / den : 1;
    sn[j] = cg_safe_div(CG_H(j + 1, j), den);
    CG_H(j, j) = den;
    CG_H(j + 1, j) = 0;
    g[j + 1] = -sn[j] * g[j];
    g[j] = cs[j] * g[j];
  }
  for (i = k - 1; i >= 0; --i) {
    acc = g[i];
    for (m = i + 1; m < k; ++m) acc -= CG_H(i, m) * y[m];
    y[i] = cg_safe_div(acc, CG_H(i, i));
  }
#undef CG_H
  for (i = 0; i < n; ++i) x[i] = x0[i];
  for (i = 0; i < k; ++i) cg_axpy(n, y[i], (prec ? Z : V) + i * n, x);
  *residual = fabs(g[k]);
  return 0;
}
