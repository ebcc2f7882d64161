/* Dense symmetric linear algebra for the compiled SQP kernels (prep_kernel.c,
 * riccati_kernel.c): Cholesky test, the eigenpairs below a floor (Householder
 * tridiagonalisation, implicit QL, inverse iteration) and the block modification
 * of solvers/sqp/hessian.py built on them. Row-major n x n arrays. */
#include <math.h>

static double mpcb_modify(double mu, long long method, double delta);

/* Householder tridiagonalisation of the symmetric V (row-major), accumulating the
 * transformation (EISPACK tred2, as in JAMA). */
static void mpcb_tred2(int n, double *V, double *d, double *e) {
    for (int j = 0; j < n; j++) d[j] = V[(n - 1) * n + j];
    for (int i = n - 1; i > 0; i--) {
        double scale = 0.0, h = 0.0;
        for (int k = 0; k < i; k++) scale += fabs(d[k]);
        if (scale == 0.0) {
            e[i] = d[i - 1];
            for (int j = 0; j < i; j++) {
                d[j] = V[(i - 1) * n + j];
                V[i * n + j] = 0.0;
                V[j * n + i] = 0.0;
            }
        } else {
            for (int k = 0; k < i; k++) {
                d[k] /= scale;
                h += d[k] * d[k];
            }
            double f = d[i - 1];
            double g = sqrt(h);
            if (f > 0) g = -g;
            e[i] = scale * g;
            h = h - f * g;
            d[i - 1] = f - g;
            for (int j = 0; j < i; j++) e[j] = 0.0;
            for (int j = 0; j < i; j++) {
                f = d[j];
                V[j * n + i] = f;
                g = e[j] + V[j * n + j] * f;
                for (int k = j + 1; k <= i - 1; k++) {
                    g += V[k * n + j] * d[k];
                    e[k] += V[k * n + j] * f;
                }
                e[j] = g;
            }
            f = 0.0;
            for (int j = 0; j < i; j++) {
                e[j] /= h;
                f += e[j] * d[j];
            }
            double hh = f / (h + h);
            for (int j = 0; j < i; j++) e[j] -= hh * d[j];
            for (int j = 0; j < i; j++) {
                f = d[j];
                g = e[j];
                for (int k = j; k <= i - 1; k++) V[k * n + j] -= (f * e[k] + g * d[k]);
                d[j] = V[(i - 1) * n + j];
                V[i * n + j] = 0.0;
            }
        }
        d[i] = h;
    }
    for (int i = 0; i < n - 1; i++) {
        V[(n - 1) * n + i] = V[i * n + i];
        V[i * n + i] = 1.0;
        double h = d[i + 1];
        if (h != 0.0) {
            for (int k = 0; k <= i; k++) d[k] = V[k * n + (i + 1)] / h;
            for (int j = 0; j <= i; j++) {
                double g = 0.0;
                for (int k = 0; k <= i; k++) g += V[k * n + (i + 1)] * V[k * n + j];
                for (int k = 0; k <= i; k++) V[k * n + j] -= g * d[k];
            }
        }
        for (int k = 0; k <= i; k++) V[k * n + (i + 1)] = 0.0;
    }
    for (int j = 0; j < n; j++) {
        d[j] = V[(n - 1) * n + j];
        V[(n - 1) * n + j] = 0.0;
    }
    V[(n - 1) * n + (n - 1)] = 1.0;
    e[0] = 0.0;
}

/* Eigenvalues of the symmetric tridiagonal (d, e) by implicit QL (EISPACK tql1; e as
 * left by mpcb_tred2, overwritten). Returns 0, or 1 if an eigenvalue did not converge. */
static int mpcb_tql1(int n, double *d, double *e) {
    for (int i = 1; i < n; i++) e[i - 1] = e[i];
    e[n - 1] = 0.0;
    double f = 0.0, tst1 = 0.0;
    const double eps = 2.220446049250313e-16;
    for (int l = 0; l < n; l++) {
        tst1 = fmax(tst1, fabs(d[l]) + fabs(e[l]));
        int m = l;
        while (m < n - 1 && fabs(e[m]) > eps * tst1) m++;
        if (m > l) {
            int iter = 0;
            do {
                if (++iter > 60) return 1;
                double g = d[l];
                double p = (d[l + 1] - g) / (2.0 * e[l]);
                double r = hypot(p, 1.0);
                if (p < 0) r = -r;
                d[l] = e[l] / (p + r);
                d[l + 1] = e[l] * (p + r);
                double dl1 = d[l + 1];
                double h = g - d[l];
                for (int i = l + 2; i < n; i++) d[i] -= h;
                f += h;
                p = d[m];
                double c = 1.0, c2 = 1.0, c3 = 1.0, el1 = e[l + 1], s = 0.0, s2 = 0.0;
                for (int i = m - 1; i >= l; i--) {
                    c3 = c2;
                    c2 = c;
                    s2 = s;
                    g = c * e[i];
                    h = c * p;
                    r = hypot(p, e[i]);
                    e[i + 1] = s * r;
                    s = e[i] / r;
                    c = p / r;
                    p = c * d[i] - s * g;
                    d[i + 1] = h + s * (c * g + s * d[i]);
                }
                p = -s * s2 * c3 * el1 * e[l] / dl1;
                e[l] = s * p;
                d[l] = c * p;
            } while (fabs(e[l]) > eps * tst1);
        }
        d[l] = d[l] + f;
        e[l] = 0.0;
    }
    return 0;
}

/* An eigenvector y of the tridiagonal (diagonal td, off-diagonal te[1..n-1]) for the
 * eigenvalue lam by inverse iteration (LU with partial pivoting), orthogonalised
 * against the n_prev vectors in prev (eigenvalues close to lam). */
static void mpcb_inverse_iteration(int n, const double *td, const double *te, double lam,
                                   double tnorm, const double *prev, int n_prev,
                                   double *y, double *work) {
    double *a = work, *b = work + n, *c = work + 2 * n, *c2 = work + 3 * n;
    int *swap = (int *)(work + 4 * n);
    const double tiny = 2.220446049250313e-16 * (tnorm > 0 ? tnorm : 1.0);
    /* LU of T - lam I: rows with diagonal a, super c, second super c2 */
    for (int i = 0; i < n; i++) {
        a[i] = td[i] - lam;
        c[i] = i + 1 < n ? te[i + 1] : 0.0;
        b[i] = i + 1 < n ? te[i + 1] : 0.0; /* sub-diagonal below row i */
        c2[i] = 0.0;
    }
    for (int i = 0; i + 1 < n; i++) {
        if (fabs(b[i]) > fabs(a[i])) { /* swap rows i and i+1 */
            double t;
            swap[i] = 1;
            double a1 = b[i], c1 = td[i + 1] - lam, d1 = i + 2 < n ? te[i + 2] : 0.0;
            t = a[i]; a[i] = a1; a1 = t;
            t = c[i]; c[i] = c1; c1 = t;
            c2[i] = d1; d1 = 0.0;
            double m = a1 / a[i];
            a[i + 1] = c1 - m * c[i];
            c[i + 1] = d1 - m * c2[i];
            b[i] = m;
        } else {
            swap[i] = 0;
            if (a[i] == 0.0) a[i] = tiny;
            double m = b[i] / a[i];
            a[i + 1] -= m * c[i];
            b[i] = m;
        }
    }
    if (a[n - 1] == 0.0) a[n - 1] = tiny;
    for (int i = 0; i < n; i++) y[i] = 1.0 / sqrt((double)n) * (1.0 + 1e-3 * (i % 7));
    for (int it = 0; it < 3; it++) {
        for (int i = 0; i + 1 < n; i++) { /* forward: L */
            if (swap[i]) {
                double t = y[i];
                y[i] = y[i + 1];
                y[i + 1] = t;
            }
            y[i + 1] -= b[i] * y[i];
        }
        for (int i = n - 1; i >= 0; i--) { /* back: U */
            double v = y[i];
            if (i + 1 < n) v -= c[i] * y[i + 1];
            if (i + 2 < n) v -= c2[i] * y[i + 2];
            y[i] = v / (fabs(a[i]) < tiny ? (a[i] < 0 ? -tiny : tiny) : a[i]);
        }
        for (int j = 0; j < n_prev; j++) {
            const double *q = prev + j * n;
            double dot = 0.0;
            for (int i = 0; i < n; i++) dot += q[i] * y[i];
            for (int i = 0; i < n; i++) y[i] -= dot * q[i];
        }
        double nrm = 0.0;
        for (int i = 0; i < n; i++) nrm += y[i] * y[i];
        nrm = sqrt(nrm);
        if (!(nrm > 0.0)) nrm = 1.0;
        for (int i = 0; i < n; i++) y[i] /= nrm;
    }
}

/* Whether the symmetric B (row-major, n x n) minus delta I fails a Cholesky test. */
static int mpcb_not_pd(int n, const double *B, double delta, double *L) {
    for (int j = 0; j < n; j++) {
        for (int i = j; i < n; i++) {
            double s = B[i * n + j] - (i == j ? delta : 0.0);
            for (int k = 0; k < j; k++) s -= L[i * n + k] * L[j * n + k];
            if (i == j) {
                if (!(s > 0.0)) return 1;
                L[j * n + j] = sqrt(s);
            } else {
                L[i * n + j] = s / L[j * n + j];
            }
        }
    }
    return 0;
}


/* The eigenpairs of the symmetric B (row-major, s x s) with eigenvalues below delta:
 * their number; eigenvalues ascending in mu, unit eigenvectors as the rows of X
 * (s x s room). Householder tridiagonalisation, eigenvalues by implicit QL,
 * eigenvectors by inverse iteration on the tridiagonal (orthogonalised within
 * clusters), transformed back. -1 if an eigenvalue did not converge.
 * scratch: 2 s^2 + 10 s. */
static int mpcb_low_eigenpairs(int s, const double *B, double delta, double *mu, double *X,
                               double *scratch) {
    double *V = scratch, *Y = scratch + s * s, *d = scratch + 2 * s * s, *e = d + s;
    double *td = e + s, *te = td + s, *work = te + s;
    for (int i = 0; i < s * s; i++) V[i] = B[i];
    mpcb_tred2(s, V, d, e);
    double tnorm = 0.0;
    for (int i = 0; i < s; i++) {
        td[i] = d[i];
        te[i] = e[i];
        tnorm = fmax(tnorm, fabs(d[i]) + fabs(e[i]) + (i + 1 < s ? fabs(e[i + 1]) : 0.0));
    }
    if (mpcb_tql1(s, d, e)) return -1;
    int n_low = 0, first_close = 0;
    double last = 0.0;
    for (int i = 0; i < s; i++) { /* ascending order of the eigenvalues below delta */
        for (int j = i + 1; j < s; j++)
            if (d[j] < d[i]) {
                double t = d[i];
                d[i] = d[j];
                d[j] = t;
            }
        if (!(d[i] < delta)) break;
        if (n_low == 0 || d[i] - last > 1e-3 * tnorm) first_close = n_low;
        last = d[i];
        double *y = Y + n_low * s;
        mpcb_inverse_iteration(s, td, te, d[i], tnorm, Y + first_close * s,
                               n_low - first_close, y, work);
        double *x = X + n_low * s;
        for (int k = 0; k < s; k++) { /* x = V y */
            double acc = 0.0;
            for (int j = 0; j < s; j++) acc += V[k * s + j] * y[j];
            x[k] = acc;
        }
        mu[n_low++] = d[i];
    }
    return n_low;
}

/* Makes the symmetric block B (row-major) positive definite in place; 1 if modified,
 * -1 if an eigenvalue did not converge: B + sum_i (modify(mu_i) - mu_i) x_i x_i^T over
 * the eigenpairs below delta (the same matrix as V modify(M) V^T).
 * scratch: 4 s^2 + 11 s. */
static int mpcb_convexify_block(int s, double *B, long long method, double delta,
                                double *scratch) {
    double *L = scratch, *X = scratch + s * s, *mu = scratch + 2 * s * s;
    if (!mpcb_not_pd(s, B, delta, L)) return 0;
    int n_low = mpcb_low_eigenpairs(s, B, delta, mu, X, mu + s);
    if (n_low < 0) return -1;
    for (int i = 0; i < n_low; i++) {
        double add = mpcb_modify(mu[i], method, delta) - mu[i];
        const double *x = X + i * s;
        for (int a = 0; a < s; a++)
            for (int b = 0; b < s; b++) B[a * s + b] += add * x[a] * x[b];
    }
    return 1;
}

static double mpcb_modify(double mu, long long method, double delta) {
    if (method == 2) mu = fabs(mu);
    return mu > delta ? mu : delta;
}
