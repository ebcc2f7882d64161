/* The sparsity-preserving Riccati convexification of solvers/sqp/riccati.py in C:
 * one call builds the stage blocks from the Hessian and Jacobian nonzeros, runs the
 * backward sweep (Cholesky pivot test of R~, eigenvalues below delta mirrored and
 * their directions decoupled from the states where it fails) and writes the QP
 * Hessian's nonzeros, the gradient shift and the cost-to-go matrices. Compiled after
 * linalg_kernel.c. Row-major blocks. */

typedef struct {
    long long N, nx, nu;
    long long n_hess;                               /* Hessian nonzeros */
    const long long *h_stage, *h_i, *h_j;
    long long n_jac;                                /* dynamics Jacobian entries used */
    const long long *j_sel, *j_stage, *j_i, *j_j;
    long long nnz;                                  /* nonzeros of P~ */
    const long long *src;                           /* P~ nonzeros from the work array */
    double *H, *G, *M, *P, *work, *scratch;
    long long n_modified;                           /* out */
} mpcb_riccati;

#define MPCB_FLUSH 1e-60

static void mpcb_flush(double *a, long long n) {
    for (long long i = 0; i < n; i++)
        if (fabs(a[i]) < MPCB_FLUSH) a[i] = 0.0;
}

/* Lower Cholesky factor of the s x s row-major R into L; 1 if it fails or a pivot^2 < delta. */
static int mpcb_pivot_test(int s, const double *R, double delta, double *L) {
    double min_pivot = INFINITY;
    for (int j = 0; j < s; j++) {
        for (int i = 0; i < s; i++) L[i * s + j] = 0.0;
    }
    for (int j = 0; j < s; j++) {
        for (int i = j; i < s; i++) {
            double v = R[i * s + j];
            for (int k = 0; k < j; k++) v -= L[i * s + k] * L[j * s + k];
            if (i == j) {
                if (!(v > 0.0)) return 1;
                L[j * s + j] = sqrt(v);
                if (L[j * s + j] < min_pivot) min_pivot = L[j * s + j];
            } else {
                L[i * s + j] = v / L[j * s + j];
            }
        }
    }
    return min_pivot * min_pivot < delta;
}

CASADI_SYMBOL_EXPORT int mpcbench_riccati(mpcb_riccati *r, const double *hess,
                                          const double *jac, const double *c, double delta,
                                          const long long *act, long long n_act,
                                          const double *d_act, double rho, double *Px,
                                          double *dq) {
    const long long N = r->N, nx = r->nx, nu = r->nu, ns = nx + nu;
    double *H = r->H, *G = r->G, *M = r->M, *P = r->P, *sc = r->scratch;
    for (long long t = 0; t < (N + 1) * ns * ns; t++) H[t] = 0.0;
    for (long long t = 0; t < N * nx * ns; t++) G[t] = 0.0;
    for (long long t = 0; t < r->n_hess; t++) {
        double *Hk = H + r->h_stage[t] * ns * ns;
        Hk[r->h_i[t] * ns + r->h_j[t]] = hess[t];
        Hk[r->h_j[t] * ns + r->h_i[t]] = hess[t];
    }
    for (long long t = 0; t < n_act; t++) {
        long long a = act[t];
        H[(a / ns) * ns * ns + (a % ns) * ns + a % ns] += rho;
    }
    for (long long t = 0; t < r->n_jac; t++)
        G[r->j_stage[t] * nx * ns + r->j_i[t] * ns + r->j_j[t]] = -jac[r->j_sel[t]];
    mpcb_flush(G, N * nx * ns);
    mpcb_flush(H, (N + 1) * ns * ns);
    double *PN = P + N * nx * nx;
    for (long long i = 0; i < nx; i++)
        for (long long j = 0; j < nx; j++) PN[i * nx + j] = H[N * ns * ns + i * ns + j];
    /* scratch: PG (nx ns), R, L, Rinv-free solve buffers, eigen work */
    double *PG = sc, *R = PG + nx * ns, *L = R + nu * nu, *S = L + nu * nu, *Y = S + nu * nx;
    double *mu = Y + nu * nx, *X = mu + nu, *eig = X + nu * nu;
    long long modified = 0;
    for (long long k = N - 1; k >= 0; k--) {
        const double *Gk = G + k * nx * ns, *Pk1 = P + (k + 1) * nx * nx;
        double *Mk = M + k * ns * ns;
        const double *Hk = H + k * ns * ns;
        for (long long i = 0; i < nx; i++) /* PG = P_{k+1} G_k */
            for (long long j = 0; j < ns; j++) {
                double acc = 0.0;
                for (long long l = 0; l < nx; l++) acc += Pk1[i * nx + l] * Gk[l * ns + j];
                PG[i * ns + j] = acc;
            }
        for (long long i = 0; i < ns; i++) /* M = H + G^T P G */
            for (long long j = 0; j < ns; j++) {
                double acc = 0.0;
                for (long long l = 0; l < nx; l++) acc += Gk[l * ns + i] * PG[l * ns + j];
                Mk[i * ns + j] = Hk[i * ns + j] + acc;
            }
        for (long long i = 0; i < nu; i++)
            for (long long j = 0; j < nu; j++) R[i * nu + j] = Mk[(nx + i) * ns + nx + j];
        if (mpcb_pivot_test((int)nu, R, delta, L)) {
            modified++;
            int n_low = mpcb_low_eigenpairs((int)nu, R, delta, mu, X, eig);
            if (n_low < 0) return 2;
            for (int q = 0; q < n_low; q++) { /* R + (max(|mu|, delta) - mu) x x^T */
                double m = fabs(mu[q]) > delta ? fabs(mu[q]) : delta;
                double add = m - mu[q];
                const double *x = X + q * nu;
                for (long long a = 0; a < nu; a++)
                    for (long long b = 0; b < nu; b++) R[a * nu + b] += add * x[a] * x[b];
            }
            for (long long i = 0; i < nu; i++) /* S - X^T (X S): decoupled directions */
                for (long long j = 0; j < nx; j++) S[i * nx + j] = Mk[(nx + i) * ns + j];
            for (int q = 0; q < n_low; q++) {
                const double *x = X + q * nu;
                for (long long j = 0; j < nx; j++) {
                    double dot = 0.0;
                    for (long long i = 0; i < nu; i++) dot += x[i] * S[i * nx + j];
                    for (long long i = 0; i < nu; i++) S[i * nx + j] -= x[i] * dot;
                }
            }
            for (long long i = 0; i < nu; i++) {
                for (long long j = 0; j < nx; j++) {
                    Mk[(nx + i) * ns + j] = S[i * nx + j];
                    Mk[j * ns + nx + i] = S[i * nx + j];
                }
                for (long long j = 0; j < nu; j++) Mk[(nx + i) * ns + nx + j] = R[i * nu + j];
            }
            if (mpcb_pivot_test((int)nu, R, 0.0, L)) return 3;
        }
        for (long long j = 0; j < nx; j++) /* Y = L^{-1} S~ by forward substitution */
            for (long long i = 0; i < nu; i++) {
                double v = Mk[(nx + i) * ns + j];
                for (long long l = 0; l < i; l++) v -= L[i * nu + l] * Y[l * nx + j];
                Y[i * nx + j] = v / L[i * nu + i];
            }
        double *Pk = P + k * nx * nx;
        for (long long i = 0; i < nx; i++)
            for (long long j = 0; j <= i; j++) {
                double srs = 0.0;
                for (long long l = 0; l < nu; l++) srs += Y[l * nx + i] * Y[l * nx + j];
                double pij = Mk[i * ns + j] - srs, pji = Mk[j * ns + i] - srs;
                double v = 0.5 * (pij + pji);
                if (fabs(v) < MPCB_FLUSH) v = 0.0;
                Pk[i * nx + j] = v;
                Pk[j * nx + i] = v;
                Mk[i * ns + j] = srs;
                Mk[j * ns + i] = srs;
            }
    }
    r->n_modified = modified;
    double *work = r->work;
    for (long long t = 0; t < N * ns * ns; t++) work[t] = M[t];
    for (long long t = 0; t < nx * nx; t++) work[N * ns * ns + t] = 0.0;
    for (long long t = 0; t < r->nnz; t++) Px[t] = work[r->src[t]];
    const long long n = N * ns + nx;
    for (long long t = 0; t < n; t++) dq[t] = 0.0;
    for (long long k = 0; k < N; k++) { /* dq_k = G_k^T P_{k+1} c_k */
        const double *Gk = G + k * nx * ns, *Pk1 = P + (k + 1) * nx * nx;
        double *pc = PG;
        for (long long i = 0; i < nx; i++) {
            double acc = 0.0;
            for (long long j = 0; j < nx; j++) acc += Pk1[i * nx + j] * c[k * nx + j];
            pc[i] = acc;
        }
        for (long long j = 0; j < ns; j++) {
            double acc = 0.0;
            for (long long i = 0; i < nx; i++) acc += Gk[i * ns + j] * pc[i];
            dq[k * ns + j] = acc;
        }
    }
    for (long long t = 0; t < n_act; t++) dq[act[t]] -= rho * d_act[t];
    return 0;
}
