/* semidae compiled F-layer: fixed-step Radau IIA with zero-order-hold controls and exact RTRL.
 *
 * The C twin of core/simulate.py + core/radau.py (solve_stages) + core/sensitivity.py (exact
 * mode), for one model whose kernels core/native.py generates from the same SymPy expressions
 * and prepends to this file. It defines NY NZ NU NC NS NX (sizes), NZ1.. (sizes at least 1),
 * SLOT_POS/SLOT_NIN (where each slot's inputs sit in X), the point kernels
 *   slot_x(t, y, z, u, c, X)                       slot_xjac(t, y, z, u, c, X, X_y, X_z, X_u, X_c)
 *   F_values(t, y, z, u, c, s, f, G)               F_jac(..., f, G, f_y, f_z, f_u, f_s, G_y, G_z, G_u, G_s)
 *   F_const(..., f_c, G_c)                         and A_* for the index-1 form (the re-solve after a switch)
 * and law_eval(id, x, p, v, dv_dx, dv_dp) for the closed-form laws of core.laws.LAWS.
 *
 * Trajectories are independent here (each has its own Newton iteration, stage matrix and
 * convergence test), unlike the NumPy path which iterates a batch jointly; both stop on the
 * same test, so they agree to the Newton tolerance, not bit for bit.
 *
 * Modules (core.laws slot modules) arrive as a small program per slot: ints mspec and doubles
 * mdata, encoded by core/native.py (_encode_modules); parameter entries as (kind, index,
 * offset, count) with kind 0 = module in slot `index`, 1 = constant number `index`.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define NW (NY + NZ)
#define MAX_LAYERS 16
#define MAX_UNITS 4096
#define EPS 2.220446049250313e-16
#define THETA_REFRESH 0.5

enum { OK = 0, FAIL_STAGES = 1, FAIL_ALGEBRAIC = 2, FAIL_SINGULAR = 3, FAIL_MEMORY = 4 };

typedef struct {
    const double *c;
    const int *mspec;
    const double *mdata;
    const int *slot_spec; /* per slot: offset of its term table in mspec */
    int P;
    int n_entries;
    const int *entries;   /* n_entries x (kind, index, offset, count) */
    int slot_param[NS1];  /* offset of slot j's weights in θ, or -1 */
    int any_constant;
    double *dvdw;         /* P: module weight derivatives of the current point */
    double *mlp_work;     /* 2 * MAX_UNITS */
} Ctx;

typedef struct {
    double f[NY1], G[NZ1];
    double f_y[NY1 * NY1], f_z[NY1 * NZ1], G_y[NZ1 * NY1], G_z[NZ1 * NZ1];
    double *f_p, *G_p; /* NY x P, NZ x P */
} Eval;

/* ------------------------------------------------------------------ modules */
static double activation(int kind, double x, double *d)
{
    double a;
    switch (kind) {
    case 0: a = tanh(x); *d = 1.0 - a * a; return a;                               /* tanh */
    case 1: a = x >= 0 ? 1.0 / (1.0 + exp(-x)) : exp(x) / (1.0 + exp(x));          /* sigmoid */
            *d = a * (1.0 - a); return a;
    case 2: a = x >= 0 ? 1.0 / (1.0 + exp(-x)) : exp(x) / (1.0 + exp(x));          /* softplus */
            *d = a; return (x > 0 ? x : 0.0) + log1p(exp(-fabs(x)));
    case 3: *d = x > 0 ? 1.0 : 0.0; return x > 0 ? x : 0.0;                        /* relu */
    default: *d = 1.0; return x;                                                     /* linear */
    }
}

/* MLP of core.modules: ints [L, activation, sizes[0..L]], doubles [mid, inv_half, out_scale,
 * out_offset, θ] with θ per layer W (row-major n_out x n_in) then b. */
static double mlp_eval(const int *I, const double *D, const double *x, double *dv_dx, double *dv_dw, double *work)
{
    const int L = I[0], act = I[1];
    const int *sz = I + 2;
    const int n0 = sz[0];
    const double *mid = D, *inv_half = D + n0;
    const double out_scale = D[2 * n0], out_offset = D[2 * n0 + 1];
    const double *th = D + 2 * n0 + 2;
    double *H = work, *Dact = work + MAX_UNITS;
    int poff[MAX_LAYERS], hoff[MAX_LAYERS + 1];
    double out = 0.0;
    int off = 0, h = 0;
    for (int i = 0; i < n0; i++) H[i] = (x[i] - mid[i]) * inv_half[i];
    for (int l = 0; l < L; l++) {
        const int nin = sz[l], nout = sz[l + 1];
        const double *W = th + off, *b = th + off + nout * nin;
        poff[l] = off;
        hoff[l] = h;
        for (int o = 0; o < nout; o++) {
            double acc = b[o];
            for (int i = 0; i < nin; i++) acc += W[o * nin + i] * H[h + i];
            if (l == L - 1) out = acc;
            else H[h + nin + o] = activation(act, acc, &Dact[h + nin + o]);
        }
        off += nout * nin + nout;
        h += nin;
    }
    if (!dv_dx && !dv_dw) return out_scale * out + out_offset;
    double buf_a[MAX_UNITS], buf_b[MAX_UNITS];
    double *delta = buf_a, *next = buf_b;
    delta[0] = out_scale;
    for (int l = L - 1; l >= 0; l--) {
        const int nin = sz[l], nout = sz[l + 1];
        const double *W = th + poff[l];
        const double *hin = H + hoff[l];
        if (dv_dw) {
            double *g = dv_dw + poff[l];
            for (int o = 0; o < nout; o++) {
                for (int i = 0; i < nin; i++) g[o * nin + i] = delta[o] * hin[i];
                g[nout * nin + o] = delta[o];
            }
        }
        for (int i = 0; i < nin; i++) {
            double acc = 0.0;
            for (int o = 0; o < nout; o++) acc += delta[o] * W[o * nin + i];
            next[i] = l > 0 ? acc * Dact[hoff[l] + i] : acc;
        }
        double *t = delta; delta = next; next = t;
    }
    if (dv_dx) for (int i = 0; i < n0; i++) dv_dx[i] = delta[i] * inv_half[i];
    return out_scale * out + out_offset;
}

/* RBF network of core.rbf over nin inputs: ints [K, nin], doubles [scale, offset, widths[nin],
 * centers[K * nin] (row k: centre k), w[K]]; φ_k = exp(−½ Σ_i ((x_i − c_ki)/s_i)²). */
static double rbf_eval(const int *I, const double *D, const double *x, double *dv_dx, double *dv_dw)
{
    const int K = I[0], nin = I[1];
    const double scale = D[0], offset = D[1];
    const double *width = D + 2, *cen = D + 2 + nin, *w = D + 2 + nin + (size_t)K * nin;
    double v = 0.0, dx[NX1 > 0 ? NX1 : 1], d[NX1 > 0 ? NX1 : 1];
    for (int i = 0; i < nin; i++) dx[i] = 0.0;
    for (int k = 0; k < K; k++) {
        double q = 0.0;
        for (int i = 0; i < nin; i++) {
            d[i] = (x[i] - cen[k * nin + i]) / width[i];
            q += d[i] * d[i];
        }
        const double phi = exp(-0.5 * q);
        v += w[k] * phi;
        for (int i = 0; i < nin; i++) dx[i] += w[k] * (-d[i] / width[i]) * phi;
        if (dv_dw) dv_dw[k] = scale * phi;
    }
    if (dv_dx) for (int i = 0; i < nin; i++) dv_dx[i] = scale * dx[i];
    return offset + scale * v;
}

/* Fade window of core.laws.fade_window: ints [nin], doubles [low[nin], high[nin], width[nin]];
 * w = Π exp(−½ (d_i/ℓ_i)²) with d_i the distance outside [low_i, high_i]; dw/dx into dw. */
static double window_eval(const int *I, const double *D, const double *x, double *dw)
{
    const int nin = I[0];
    const double *lo = D, *hi = D + nin, *ell = D + 2 * nin;
    double q2 = 0.0, q[NX1 > 0 ? NX1 : 1], sgn[NX1 > 0 ? NX1 : 1];
    for (int i = 0; i < nin; i++) {
        double d = 0.0;
        sgn[i] = 0.0;
        if (x[i] > hi[i]) { d = x[i] - hi[i]; sgn[i] = 1.0; }
        else if (x[i] < lo[i]) { d = lo[i] - x[i]; sgn[i] = -1.0; }
        q[i] = d / ell[i];
        q2 += q[i] * q[i];
    }
    const double w = exp(-0.5 * q2);
    for (int i = 0; i < nin; i++) dw[i] = -(q[i] / ell[i]) * sgn[i] * w;
    return w;
}

/* Number of weights of a network term (type 1 MLP, 2 RBF). */
static int term_weights(int type, const int *I)
{
    if (type == 2) return I[0];
    int n = 0;
    for (int l = 0; l < I[0]; l++) n += I[2 + l + 1] * I[2 + l] + I[2 + l + 1];
    return n;
}

/* Slot j's module: mspec[slot_spec[j]] = n_terms, then per term (type, ioff, doff, trainable).
 * The value is the sum of the terms; dv_dw (when given) receives the trainable term's derivatives.
 * A window term (type 3) multiplies the term after it (a law + correction faded outside the
 * range its data visited). */
static double slot_eval(Ctx *cx, int j, const double *x, int nin, double *dv_dx, double *dv_dw)
{
    const int *T = cx->mspec + cx->slot_spec[j];
    const int n_terms = T[0];
    double v = 0.0, tmp[NX1 > 0 ? NX1 : 1], dwin[NX1 > 0 ? NX1 : 1], win = 1.0;
    int windowed = 0;
    if (dv_dx) for (int i = 0; i < nin; i++) dv_dx[i] = 0.0;
    for (int k = 0; k < n_terms; k++) {
        const int *t = T + 1 + 4 * k;
        const int type = t[0], trainable = t[3];
        const int *I = cx->mspec + t[1];
        const double *D = cx->mdata + t[2];
        if (type == 3) {
            win = window_eval(I, D, x, dwin);
            windowed = 1;
            continue;
        }
        double *gw = trainable ? dv_dw : NULL;
        double *gx = dv_dx ? tmp : NULL;
        double val;
        if (gx) for (int i = 0; i < nin; i++) gx[i] = 0.0;
        if (type == 0) {
            double dp[64];
            law_eval(I[0], x, D, &val, gx, gw ? gw : dp);
        } else if (type == 1) {
            val = mlp_eval(I, D, x, gx, gw, cx->mlp_work);
        } else {
            val = rbf_eval(I, D, x, gx, gw);
        }
        if (windowed) {
            if (gx) for (int i = 0; i < nin; i++) tmp[i] = win * tmp[i] + val * dwin[i];
            if (gw) { const int nw = term_weights(type, I); for (int i = 0; i < nw; i++) gw[i] *= win; }
            val *= win;
            windowed = 0;
        }
        v += val;
        if (dv_dx) for (int i = 0; i < nin; i++) dv_dx[i] += tmp[i];
    }
    return v;
}

/* ------------------------------------------------------------------ one point */
/* level 0: f, G; 1: and the Jacobians in y, z; 2: and f_p, G_p. form 0: integration form, 1: index 1. */
static void eval_point(Ctx *cx, int form, double t, const double *y, const double *z, const double *u, int level, Eval *e)
{
    double X[NX1], S[NS1];
    const double *c = cx->c;
    if (level == 0) {
        if (NS > 0) {
            slot_x(&t, y, z, u, c, X);
            for (int j = 0; j < NS; j++) S[j] = slot_eval(cx, j, X + SLOT_POS[j], SLOT_NIN[j], NULL, NULL);
        }
        if (form == 0) F_values(&t, y, z, u, c, S, e->f, e->G);
        else A_values(&t, y, z, u, c, S, e->f, e->G);
        return;
    }
    double X_y[NX1 * NY1], X_z[NX1 * NZ1], X_u[NX1 * NU1], X_c[NX1 * NC1], dSdx[NX1];
    double f_u[NY1 * NU1], G_u[NZ1 * NU1], f_s[NY1 * NS1], G_s[NZ1 * NS1];
    if (NS > 0) {
        slot_xjac(&t, y, z, u, c, X, X_y, X_z, X_u, X_c);
        for (int j = 0; j < NS; j++) {
            double *gw = (level == 2 && cx->slot_param[j] >= 0) ? cx->dvdw + cx->slot_param[j] : NULL;
            S[j] = slot_eval(cx, j, X + SLOT_POS[j], SLOT_NIN[j], dSdx + SLOT_POS[j], gw);
        }
    }
    if (form == 0) F_jac(&t, y, z, u, c, S, e->f, e->G, e->f_y, e->f_z, f_u, f_s, e->G_y, e->G_z, G_u, G_s);
    else A_jac(&t, y, z, u, c, S, e->f, e->G, e->f_y, e->f_z, f_u, f_s, e->G_y, e->G_z, G_u, G_s);
    for (int j = 0; j < NS; j++) { /* chain rule through the slot inputs */
        double dS_y[NY1], dS_z[NZ1];
        for (int k = 0; k < NY; k++) {
            double a = 0.0;
            for (int i = 0; i < SLOT_NIN[j]; i++) a += dSdx[SLOT_POS[j] + i] * X_y[(SLOT_POS[j] + i) * NY + k];
            dS_y[k] = a;
        }
        for (int k = 0; k < NZ; k++) {
            double a = 0.0;
            for (int i = 0; i < SLOT_NIN[j]; i++) a += dSdx[SLOT_POS[j] + i] * X_z[(SLOT_POS[j] + i) * NZ + k];
            dS_z[k] = a;
        }
        for (int r = 0; r < NY; r++) {
            const double fs = f_s[r * NS + j];
            if (fs == 0.0) continue;
            for (int k = 0; k < NY; k++) e->f_y[r * NY + k] += fs * dS_y[k];
            for (int k = 0; k < NZ; k++) e->f_z[r * NZ + k] += fs * dS_z[k];
        }
        for (int r = 0; r < NZ; r++) {
            const double gs = G_s[r * NS + j];
            if (gs == 0.0) continue;
            for (int k = 0; k < NY; k++) e->G_y[r * NY + k] += gs * dS_y[k];
            for (int k = 0; k < NZ; k++) e->G_z[r * NZ + k] += gs * dS_z[k];
        }
    }
    if (level < 2) return;
    const int P = cx->P;
    memset(e->f_p, 0, sizeof(double) * NY * P);
    memset(e->G_p, 0, sizeof(double) * NZ * P);
    double f_c[NY1 * NC1], G_c[NZ1 * NC1];
    if (cx->any_constant) {
        if (form == 0) F_const(&t, y, z, u, c, S, f_c, G_c);
        else A_const(&t, y, z, u, c, S, f_c, G_c);
    }
    for (int q = 0; q < cx->n_entries; q++) {
        const int kind = cx->entries[4 * q], idx = cx->entries[4 * q + 1];
        const int off = cx->entries[4 * q + 2], cnt = cx->entries[4 * q + 3];
        if (kind == 0) {
            const double *g = cx->dvdw + off;
            for (int r = 0; r < NY; r++) for (int k = 0; k < cnt; k++) e->f_p[r * P + off + k] = f_s[r * NS + idx] * g[k];
            for (int r = 0; r < NZ; r++) for (int k = 0; k < cnt; k++) e->G_p[r * P + off + k] = G_s[r * NS + idx] * g[k];
        } else {
            for (int r = 0; r < NY; r++) e->f_p[r * P + off] = f_c[r * NC + idx];
            for (int r = 0; r < NZ; r++) e->G_p[r * P + off] = G_c[r * NC + idx];
            for (int j = 0; j < NS; j++) { /* a constant that feeds a slot input */
                double dS = 0.0;
                for (int i = 0; i < SLOT_NIN[j]; i++) dS += dSdx[SLOT_POS[j] + i] * X_c[(SLOT_POS[j] + i) * NC + idx];
                if (dS == 0.0) continue;
                for (int r = 0; r < NY; r++) e->f_p[r * P + off] += f_s[r * NS + j] * dS;
                for (int r = 0; r < NZ; r++) e->G_p[r * P + off] += G_s[r * NS + j] * dS;
            }
        }
    }
}

/* ------------------------------------------------------------------ dense LU */
__attribute__((optimize("tree-vectorize"))) static int lu_factor(double *A, int *piv, int n)
{
    for (int k = 0; k < n; k++) {
        int p = k;
        double best = fabs(A[k * n + k]);
        for (int i = k + 1; i < n; i++) if (fabs(A[i * n + k]) > best) { best = fabs(A[i * n + k]); p = i; }
        piv[k] = p;
        if (best == 0.0 || !isfinite(best)) return FAIL_SINGULAR;
        if (p != k) for (int j = 0; j < n; j++) { double t = A[k * n + j]; A[k * n + j] = A[p * n + j]; A[p * n + j] = t; }
        const double inv = 1.0 / A[k * n + k];
        for (int i = k + 1; i < n; i++) {
            const double l = A[i * n + k] * inv;
            A[i * n + k] = l;
            if (l != 0.0) for (int j = k + 1; j < n; j++) A[i * n + j] -= l * A[k * n + j];
        }
    }
    return OK;
}

/* Solve in place for nrhs right-hand sides stored row-major as X (n x nrhs). Only the last
   `last` unknowns are completed (last = n: all): back substitution runs from the bottom row, so
   rows n - last .. n - 1 get the full solution's values, the same operations in the same order,
   and the rows above hold the forward substitution's intermediate values. */
__attribute__((optimize("tree-vectorize"))) static void lu_solve_last(const double *A, const int *piv, int n, double *restrict X, int nrhs, int last)
{
    /* rows were swapped whole during the factorisation (L too): permute first, then substitute */
    for (int k = 0; k < n; k++)
        if (piv[k] != k) for (int q = 0; q < nrhs; q++) { double t = X[k * nrhs + q]; X[k * nrhs + q] = X[piv[k] * nrhs + q]; X[piv[k] * nrhs + q] = t; }
    if (nrhs == 1) {
        for (int i = 1; i < n; i++) {
            double acc = X[i];
            for (int k = 0; k < i; k++) acc -= A[i * n + k] * X[k];
            X[i] = acc;
        }
        for (int k = n - 1; k >= n - last; k--) {
            double acc = X[k];
            for (int j = k + 1; j < n; j++) acc -= A[k * n + j] * X[j];
            X[k] = acc / A[k * n + k];
        }
        return;
    }
    for (int i = 1; i < n; i++) { /* row i -= sum_k L[i,k] row k, rows contiguous in q */
        double *restrict xi = X + i * nrhs;
        for (int k = 0; k < i; k++) {
            const double l = A[i * n + k];
            if (l == 0.0) continue;
            const double *restrict xk = X + k * nrhs;
            for (int q = 0; q < nrhs; q++) xi[q] -= l * xk[q];
        }
    }
    for (int k = n - 1; k >= n - last; k--) {
        double *restrict xk = X + k * nrhs;
        for (int j = k + 1; j < n; j++) {
            const double a = A[k * n + j];
            if (a == 0.0) continue;
            const double *restrict xj = X + j * nrhs;
            for (int q = 0; q < nrhs; q++) xk[q] -= a * xj[q];
        }
        const double inv = 1.0 / A[k * n + k];
        for (int q = 0; q < nrhs; q++) xk[q] *= inv;
    }
}

static void lu_solve(const double *A, const int *piv, int n, double *restrict X, int nrhs)
{
    lu_solve_last(A, piv, n, X, nrhs, n);
}

/* ------------------------------------------------------------------ one trajectory */
typedef struct {
    int s, D;
    double h;
    const double *A, *cn, *E, *typ;
    double rtol, atol;
    int maxit;
    long long *counters; /* steps rejected newton function jacobian factorizations algebraic */
} Method;

/* Stage matrix at W (s x NW) from Jacobians at the stage points, factorised into LU. */
static int stage_matrix(Ctx *cx, const Method *me, double tn, const double *W, const double *u, int level,
                        Eval *ev, double *LU, int *piv)
{
    const int s = me->s, D = me->D;
    for (int i = 0; i < s; i++) eval_point(cx, 0, tn + me->cn[i] * me->h, W + i * NW, W + i * NW + NY, u, level, &ev[i]);
    me->counters[4]++;
    me->counters[5]++;
    memset(LU, 0, sizeof(double) * D * D);
    for (int i = 0; i < s; i++) {
        for (int j = 0; j < s; j++) {
            const double ha = me->h * me->A[i * s + j];
            for (int r = 0; r < NY; r++) {
                double *row = LU + (i * NW + r) * D + j * NW;
                for (int q = 0; q < NY; q++) row[q] = -ha * ev[j].f_y[r * NY + q];
                for (int q = 0; q < NZ; q++) row[NY + q] = -ha * ev[j].f_z[r * NZ + q];
                if (i == j) row[r] += 1.0;
            }
        }
        for (int r = 0; r < NZ; r++) {
            double *row = LU + (i * NW + NY + r) * D + i * NW;
            for (int q = 0; q < NY; q++) row[q] = ev[i].G_y[r * NY + q];
            for (int q = 0; q < NZ; q++) row[NY + q] = ev[i].G_z[r * NZ + q];
        }
    }
    return lu_factor(LU, piv, D);
}

/* Simplified Newton on the stage equations (core.radau.solve_stages for one trajectory). */
static int solve_stages(Ctx *cx, const Method *me, double tn, const double *yn, const double *u, double *W,
                        int *have_lu, double *LU, int *piv, Eval *ev, double *R)
{
    const int s = me->s, D = me->D;
    int fresh = !*have_lu, refreshes = 0, k = 0;
    double err_prev = -1.0;
    if (fresh) {
        if (stage_matrix(cx, me, tn, W, u, 1, ev, LU, piv) != OK) return FAIL_SINGULAR;
        *have_lu = 1;
    }
    for (;;) {
        k++;
        me->counters[2]++;
        for (int i = 0; i < s; i++) eval_point(cx, 0, tn + me->cn[i] * me->h, W + i * NW, W + i * NW + NY, u, 0, &ev[i]);
        me->counters[3]++;
        for (int i = 0; i < s; i++) {
            for (int r = 0; r < NY; r++) {
                double acc = 0.0;
                for (int j = 0; j < s; j++) acc += me->A[i * s + j] * ev[j].f[r];
                R[i * NW + r] = -(W[i * NW + r] - yn[r] - me->h * acc);
            }
            for (int r = 0; r < NZ; r++) R[i * NW + NY + r] = -ev[i].G[r];
        }
        lu_solve(LU, piv, D, R, 1); /* R now holds the increment dW */
        double sum = 0.0;
        for (int q = 0; q < D; q++) {
            const double sc = me->atol * me->typ[q % NW] + me->rtol * fabs(W[q]);
            const double v = R[q] / sc;
            sum += v * v;
        }
        const double err = sqrt(sum / D);
        const int finite = isfinite(err);
        const double theta = err_prev < 0 ? -1.0 : err / (err_prev > 1e-300 ? err_prev : 1e-300);
        const int noise = err <= 1e4 * EPS / me->rtol;
        if (theta >= 1.0 && noise && finite) break;
        const int diverging = !finite || theta >= 1.0;
        const int slow = theta > THETA_REFRESH && err > 1.0;
        if (diverging || (slow && !fresh) || k > me->maxit) {
            if (refreshes >= 6 || (!finite && fresh)) return FAIL_STAGES;
            if (stage_matrix(cx, me, tn, W, u, 1, ev, LU, piv) != OK) return FAIL_SINGULAR;
            fresh = 1;
            refreshes++;
            err_prev = -1.0;
            k = 0;
            continue;
        }
        for (int q = 0; q < D; q++) W[q] += R[q];
        const int at_roundoff = err <= 100 * EPS / me->rtol;
        if (at_roundoff || (theta >= 0.0 && theta < 1.0 && theta / (1.0 - theta) * err <= 1.0)) break;
        err_prev = err;
    }
    return OK;
}

/* dz/dθ = −G_z⁻¹ (G_y S + G_p) at a consistent point (e: index-1 evaluation at level 2). */
static int algebraic_sensitivity(const Eval *e, const double *Sy, double *Sz, int P)
{
    double Gz[NZ1 * NZ1];
    int piv[NZ1];
    if (NZ == 0) return OK;
    memcpy(Gz, e->G_z, sizeof(double) * NZ * NZ);
    if (lu_factor(Gz, piv, NZ) != OK) return FAIL_SINGULAR;
    for (int r = 0; r < NZ; r++)
        for (int p = 0; p < P; p++) {
            double acc = e->G_p[r * P + p];
            for (int k = 0; k < NY; k++) acc += e->G_y[r * NY + k] * Sy[k * P + p];
            Sz[r * P + p] = -acc;
        }
    lu_solve(Gz, piv, NZ, Sz, P);
    return OK;
}

/* Re-solve G(t, y, z, u) = 0 (index-1 form) for z by Newton from the given z (core.symbolic.solve_algebraic). */
static int resolve_algebraic(Ctx *cx, const Method *me, double t, const double *y, double *z, const double *u,
                             const double *zlow, const double *zhigh, Eval *e)
{
    me->counters[6]++;
    for (int it = 0; it < 30; it++) {
        double Gz[NZ1 * NZ1], dz[NZ1];
        int piv[NZ1], done = 1;
        eval_point(cx, 1, t, y, z, u, 1, e);
        memcpy(Gz, e->G_z, sizeof(double) * NZ * NZ);
        if (lu_factor(Gz, piv, NZ) != OK) return FAIL_ALGEBRAIC;
        for (int r = 0; r < NZ; r++) dz[r] = -e->G[r];
        lu_solve(Gz, piv, NZ, dz, 1);
        for (int r = 0; r < NZ; r++) {
            z[r] += dz[r];
            const double ref = fabs(z[r]) > me->typ[NY + r] ? fabs(z[r]) : me->typ[NY + r];
            if (!(fabs(dz[r]) <= 1e-14 * ref)) done = 0;
        }
        if (done) {
            for (int r = 0; r < NZ; r++) if (!(z[r] > zlow[r] && z[r] < zhigh[r])) return FAIL_ALGEBRAIC;
            return OK;
        }
    }
    return FAIL_ALGEBRAIC;
}

static int run_one(Ctx *cx, const Method *me, int N, double t0, const double *u, double *y, double *z,
                   double *dy, double *dz, const double *zlow, const double *zhigh, int *fail_step,
                   double *work, int solve_start)
{
    const int s = me->s, D = me->D, P = cx->P, sens = dy != NULL;
    double *W = work, *Wprev = W + D, *R = Wprev + D, *LU = R + D, *rhs = LU + D * D, *yprev = rhs + D * (P > 0 ? P : 1);
    double *fp = yprev + NY1, *Gp = fp + (s + 1) * NY * P;
    int *piv = (int *)(Gp + (s + 1) * NZ * P);
    Eval ev[8];
    for (int i = 0; i <= s; i++) { ev[i].f_p = fp + i * NY * P; ev[i].G_p = Gp + i * NZ * P; }
    int have_lu = 0, status;
    /* the consistent start: Newton on G = 0 from row 0's z (the caller's guess), as at a switch */
    if (solve_start && NZ > 0 && (status = resolve_algebraic(cx, me, t0, y, z, u, zlow, zhigh, &ev[s])) != OK) {
        *fail_step = 0;
        return status;
    }
    if (sens) {
        eval_point(cx, 1, t0, y, z, u, 2, &ev[s]);
        me->counters[4]++;
        if ((status = algebraic_sensitivity(&ev[s], dy, dz, P)) != OK) { *fail_step = 0; return status; }
    }
    for (int k = 0; k < N; k++) {
        const double tn = t0 + k * me->h;
        const double *uk = u + k * NU, *yk = y + k * NY, *zk = z + k * NZ;
        if (k == 0) {
            for (int i = 0; i < s; i++) { memcpy(W + i * NW, yk, sizeof(double) * NY); memcpy(W + i * NW + NY, zk, sizeof(double) * NZ); }
        } else { /* predictor: the collocation polynomial of the previous step, extrapolated */
            for (int i = 0; i < s; i++) {
                for (int r = 0; r < NY; r++) {
                    double acc = me->E[i * (s + 1)] * yprev[r];
                    for (int j = 0; j < s; j++) acc += me->E[i * (s + 1) + j + 1] * Wprev[j * NW + r];
                    W[i * NW + r] = acc;
                }
                memcpy(W + i * NW + NY, zk, sizeof(double) * NZ);
            }
        }
        if ((status = solve_stages(cx, me, tn, yk, uk, W, &have_lu, LU, piv, ev, R)) != OK) { *fail_step = k; return status; }
        /* the stage matrix at the converged stages: for the sensitivities and the next step's Newton */
        if ((status = stage_matrix(cx, me, tn, W, uk, sens ? 2 : 1, ev, LU, piv)) != OK) { *fail_step = k; return status; }
        me->counters[0]++;
        memcpy(yprev, yk, sizeof(double) * NY);
        memcpy(Wprev, W, sizeof(double) * D);
        double *y1 = y + (k + 1) * NY, *z1 = z + (k + 1) * NZ;
        memcpy(y1, W + (s - 1) * NW, sizeof(double) * NY);
        memcpy(z1, W + (s - 1) * NW + NY, sizeof(double) * NZ);
        if (sens) {
            const double *Sy = dy + (size_t)k * NY * P;
            for (int i = 0; i < s; i++) {
                for (int r = 0; r < NY; r++) { /* S_y + h Σ_j a_ij f_p(stage j), P contiguous */
                    double *restrict row = rhs + (i * NW + r) * P;
                    const double *restrict sy = Sy + r * P;
                    for (int p = 0; p < P; p++) row[p] = sy[p];
                    for (int j = 0; j < s; j++) {
                        const double ha = me->h * me->A[i * s + j];
                        const double *restrict fp_j = ev[j].f_p + r * P;
                        for (int p = 0; p < P; p++) row[p] += ha * fp_j[p];
                    }
                }
                for (int r = 0; r < NZ; r++)
                    for (int p = 0; p < P; p++) rhs[(i * NW + NY + r) * P + p] = -ev[i].G_p[r * P + p];
            }
            /* only the last stage's sensitivities are the step's (c_s = 1: y1, z1 are its values) */
            lu_solve_last(LU, piv, D, rhs, P, NW);
            memcpy(dy + (size_t)(k + 1) * NY * P, rhs + (s - 1) * NW * P, sizeof(double) * NY * P);
            memcpy(dz + (size_t)(k + 1) * NZ * P, rhs + ((s - 1) * NW + NY) * P, sizeof(double) * NZ * P);
        }
        int switched = 0;
        for (int q = 0; q < NU; q++) if (u[(k + 1) * NU + q] != uk[q]) switched = 1;
        if (switched && NZ > 0) {
            const double t1 = tn + me->h;
            if ((status = resolve_algebraic(cx, me, t1, y1, z1, u + (k + 1) * NU, zlow, zhigh, &ev[s])) != OK) { *fail_step = k + 1; return status; }
            if (sens) {
                eval_point(cx, 1, t1, y1, z1, u + (k + 1) * NU, 2, &ev[s]);
                me->counters[4]++;
                if ((status = algebraic_sensitivity(&ev[s], dy + (size_t)(k + 1) * NY * P, dz + (size_t)(k + 1) * NZ * P, P)) != OK) { *fail_step = k + 1; return status; }
            }
        }
    }
    return OK;
}

/* The call's constants, module programs and parameter entries; which slots and constants are parameters. */
static void ctx_init(Ctx *cx, const double *c, const int *mspec, const double *mdata, const int *slot_spec,
                     int P, int n_entries, const int *entries)
{
    cx->c = c; cx->mspec = mspec; cx->mdata = mdata; cx->slot_spec = slot_spec;
    cx->P = P; cx->n_entries = n_entries; cx->entries = entries; cx->any_constant = 0;
    for (int j = 0; j < NS1; j++) cx->slot_param[j] = -1;
    for (int q = 0; q < n_entries; q++) {
        if (entries[4 * q] == 0) cx->slot_param[entries[4 * q + 1]] = entries[4 * q + 2];
        else cx->any_constant = 1;
    }
}

/* Entry point (ctypes). Arrays are C-contiguous doubles: t0 (B), u (B, N+1, NU), y (B, N+1, NY)
 * and z (B, N+1, NZ) with row 0 filled, dy (B, N+1, NY, P) with row 0 filled and dz (B, N+1, NZ, P)
 * (both NULL without sensitivities), A (s, s), cn (s), E (s, s+1), typ (NY+NZ), zlow/zhigh (NZ).
 * solve_start: row 0 of z is only a guess; G = 0 is solved there first (failure code 2 at step 0).
 * Returns OK or a failure code; fail = (step, trajectory). */
int semidae_run(int B, int N, int s, double h, const double *t0, const double *u, double *y, double *z,
                const double *c, const int *mspec, const double *mdata, const int *slot_spec,
                int P, int n_entries, const int *entries, double *dy, double *dz,
                const double *A, const double *cn, const double *E, const double *typ,
                double rtol, double atol, int maxit, const double *zlow, const double *zhigh,
                long long *counters, int *fail, int solve_start)
{
    Ctx cx;
    Method me = {s, s * NW, h, A, cn, E, typ, rtol, atol, maxit, counters};
    const int D = s * NW;
    if (s < 1 || s > 7) return FAIL_MEMORY;
    ctx_init(&cx, c, mspec, mdata, slot_spec, P, n_entries, entries);
    const size_t nd = (size_t)3 * D + (size_t)D * D + (size_t)D * (P > 0 ? P : 1) + NY1 + (size_t)(s + 1) * (NY + NZ) * P + D + 8;
    double *work = malloc(sizeof(double) * nd);
    double *dvdw = malloc(sizeof(double) * (P > 0 ? P : 1));
    double *mlp_work = malloc(sizeof(double) * 2 * MAX_UNITS);
    int status = OK;
    if (!work || !dvdw || !mlp_work) status = FAIL_MEMORY;
    cx.dvdw = dvdw; cx.mlp_work = mlp_work;
    for (int b = 0; b < B && status == OK; b++) {
        const size_t rows = (size_t)b * (N + 1);
        status = run_one(&cx, &me, N, t0[b], u + rows * NU, y + rows * NY, z + rows * NZ,
                         dy ? dy + rows * NY * P : NULL, dz ? dz + rows * NZ * P : NULL, zlow, zhigh,
                         &fail[0], work, solve_start);
        if (status != OK) fail[1] = b;
    }
    free(work); free(dvdw); free(mlp_work);
    return status;
}

/* One point, for tests: f (NY), G (NZ), f_y, f_z, G_y, G_z, and with P > 0 f_p (NY x P), G_p (NZ x P). */
int semidae_eval(int form, double t, const double *y, const double *z, const double *u, const double *c,
                 const int *mspec, const double *mdata, const int *slot_spec, int P, int n_entries,
                 const int *entries, double *out)
{
    Ctx cx;
    Eval e;
    double dvdw[4096], mlp_work[2 * MAX_UNITS];
    if (P > 4096) return FAIL_MEMORY;
    ctx_init(&cx, c, mspec, mdata, slot_spec, P, n_entries, entries);
    cx.dvdw = dvdw; cx.mlp_work = mlp_work;
    double *o = out + NY + NZ + NY * NY + NY * NZ + NZ * NY + NZ * NZ;
    e.f_p = o;
    e.G_p = o + NY * P;
    eval_point(&cx, form, t, y, z, u, P > 0 ? 2 : 1, &e);
    double *w = out;
    memcpy(w, e.f, sizeof(double) * NY); w += NY;
    memcpy(w, e.G, sizeof(double) * NZ); w += NZ;
    memcpy(w, e.f_y, sizeof(double) * NY * NY); w += NY * NY;
    memcpy(w, e.f_z, sizeof(double) * NY * NZ); w += NY * NZ;
    memcpy(w, e.G_y, sizeof(double) * NZ * NY); w += NZ * NY;
    memcpy(w, e.G_z, sizeof(double) * NZ * NZ);
    return OK;
}
