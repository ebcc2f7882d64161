/* The SQP preparation kernel: one call evaluates the CasADi-generated NLP function
 * (objective, constraints, gradient, Jacobian and Lagrangian Hessian), makes the
 * Hessian's blocks positive definite (eigenvalue clipping or mirroring of the blocks
 * that fail a Cholesky test, solvers/sqp/hessian.py) and scatters everything into
 * the QP solver's own buffers by fixed index maps. Appended, after linalg_kernel.c,
 * to the generated source by solvers/sqp/compiled.py; PREP_FUNCTION is the generated
 * function's name. */

typedef struct {
    long long n;          /* entries */
    const long long *src; /* in[src[i]] (NULL: i) */
    const long long *dst; /* out[dst[i]] (NULL: i) */
    const double *scale;  /* per entry factor (NULL: 1) */
    const double *base;   /* per entry offset (NULL: 0) */
    double alpha;         /* common factor */
    const double *in;
    double *out;
} mpcb_gather;

typedef struct {
    long long method;      /* 0: no convexification, 1: clip, 2: mirror */
    double delta;          /* eigenvalue floor */
    const double *hess;    /* lower-triangle Hessian nonzeros */
    long long n_single;    /* singleton variables */
    const long long *single_src; /* Hessian nonzero of each (-1: none) */
    long long n_groups;    /* groups of equal-size blocks */
    const long long *group_m;    /* blocks per group */
    const long long *group_s;    /* block size per group */
    const long long *block_src;  /* per group, per block, s*s: Hessian nonzero (-1: zero) */
    double *work;          /* singles, then the dense blocks of every group */
    double *scratch;       /* 4 s_max^2 + 16 s_max */
    long long n_modified;  /* out: blocks modified by this call */
    long long n_gather;
    const mpcb_gather *gather;
} mpcb_plan;

static void mpcb_gather_run(const mpcb_gather *g) {
    for (long long i = 0; i < g->n; i++) {
        double v = g->in[g->src ? g->src[i] : i] * g->alpha;
        if (g->scale) v *= g->scale[i];
        if (g->base) v += g->base[i];
        g->out[g->dst ? g->dst[i] : i] = v;
    }
}

/* One preparation: evaluate, convexify, scatter. Returns the generated function's
 * flag (nonzero: evaluation error), or 2 if an eigen-decomposition did not converge. */
CASADI_SYMBOL_EXPORT int mpcbench_prepare(const casadi_real **arg, casadi_real **res,
                                          casadi_int *iw, casadi_real *w, mpcb_plan *plan) {
    int flag = PREP_FUNCTION(arg, res, iw, w, 0);
    if (flag) return flag;
    plan->n_modified = 0;
    if (plan->method) {
        const double *h = plan->hess;
        double *work = plan->work;
        for (long long k = 0; k < plan->n_single; k++) {
            long long src = plan->single_src[k];
            work[k] = mpcb_modify(src >= 0 ? h[src] : 0.0, plan->method, plan->delta);
        }
        double *out = work + plan->n_single;
        const long long *bsrc = plan->block_src;
        for (long long gi = 0; gi < plan->n_groups; gi++) {
            long long m = plan->group_m[gi], s = plan->group_s[gi];
            for (long long b = 0; b < m; b++) {
                for (long long t = 0; t < s * s; t++) out[t] = bsrc[t] >= 0 ? h[bsrc[t]] : 0.0;
                int mod = mpcb_convexify_block((int)s, out, plan->method, plan->delta,
                                               plan->scratch);
                if (mod < 0) return 2;
                plan->n_modified += mod;
                out += s * s;
                bsrc += s * s;
            }
        }
    }
    for (long long k = 0; k < plan->n_gather; k++) mpcb_gather_run(plan->gather + k);
    return 0;
}
