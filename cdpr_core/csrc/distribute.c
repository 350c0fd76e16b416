/*
 * Compiled twin of the 2 kHz force-distribution path (cdpr_core.distribution).
 *
 * The numpy modules (solution_space, puncture, closed_form, nearest_corner) are the
 * reference: they carry the derivations and equation numbers of Boumann & Bruckmann 2020.
 * The method tests (test_nearest_corner, test_puncture, test_distributor: LP, brute-force
 * formula, min-norm QP, hypothesis properties) run on this file too (test/backends.py).
 * This file repeats the same steps in plain C because a cycle of ~30 small numpy calls
 * costs ~1 us of interpreter overhead each, more than the arithmetic of a whole cycle.
 *
 * Conventions: A^T is n x m, row-major (AT[r*m + c]); A^T f = -w (eq. 3).
 * No allocation, no global state: the caller owns every buffer. Loaded with ctypes.
 */
#include <math.h>
#include <string.h>

#define MAXN 6
#define MAXM 20 /* 2^m corners; also bounds every stack array below */

enum { PRODUCER_PUNCTURE = 0, PRODUCER_ICF = 1, PRODUCER_NC = 2, PRODUCER_LP = 5 };
enum { MODE_AUTO = 0, MODE_NC = 1, MODE_FEASIBLE = 2 };
enum { FEAS_PUNCTURE = 0, FEAS_ICF = 1 };
enum { NOT_FOUND = -1, BAD_VALUES = -2, BAD_SIZES = -3 };

/* The corner loops are the only hot loops: on x86-64 with GCC an AVX2/FMA clone is picked
 * at load time where the CPU has it (~1.4x at m = 11 here), the baseline build elsewhere
 * (or with -DCDPR_NO_CLONES, as test_compiled builds it to test that path on any CPU). */
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__) && !defined(CDPR_NO_CLONES)
#define HOT_CLONES __attribute__((target_clones("arch=x86-64-v3", "default")))
#else
#define HOT_CLONES
#endif

static double clip(double x, double lo, double hi) { return x < lo ? lo : (x > hi ? hi : x); }

/* Householder QR of the m x n matrix A (rows = cables; m >= n): A = Q R, Q = H_0 ... H_{n-1},
 * H_j = I - beta_j v_j v_j^T. Stored by columns of A, i.e. rows of A^T (Y[j][c], contiguous
 * in c): v_j in Y[j][j..m-1], R's strict upper part R_jk in Y[k][j], its diagonal in rd.
 * R gives (A^T A)^-1 = R^-1 R^-T without forming A^T A (whose Cholesky factor carries
 * ~eps cond(A^T)^2: 1e-6 N at cond 5e3, issue #16) and the corrected semi-normal
 * equations below make the solves as accurate as with Q; Q itself gives the r = 1 kernel. */
typedef struct {
    double Y[MAXN][MAXM];
    double beta[MAXN], rd[MAXN];
    int m, n, ok; /* ok: every |R_jj| > 0 */
} qr_t;

#define R_AT(q, j, k) ((q)->Y[k][j]) /* R_jk, j < k */

/* QR of the columns idx[0..m-1] of A^T (AT: n x m_at, row-major); idx NULL: all columns. */
static void qr_factor(int n, int m, const double *AT, int m_at, const int *idx, qr_t *q) {
    q->m = m, q->n = n, q->ok = m >= n;
    for (int j = 0; j < n; ++j) {
        if (idx)
            for (int c = 0; c < m; ++c) q->Y[j][c] = AT[j * m_at + idx[c]];
        else
            memcpy(q->Y[j], AT + j * m_at, (size_t)m * sizeof(double));
    }
    for (int j = 0; j < n && j < m; ++j) {
        double *v = q->Y[j], s = 0.0;
        for (int c = j; c < m; ++c) s += v[c] * v[c];
        double nrm = sqrt(s);
        if (!(s > 1e-290 && s < 1e290)) { /* scaled, against under- and overflow */
            double big = 0.0;
            for (int c = j; c < m; ++c) big = fabs(v[c]) > big ? fabs(v[c]) : big;
            s = 0.0;
            if (big > 0.0)
                for (int c = j; c < m; ++c) s += (v[c] / big) * (v[c] / big);
            nrm = big * sqrt(s);
        }
        if (!(nrm > 0.0)) {
            q->beta[j] = 0.0, q->rd[j] = 0.0, q->ok = 0;
            continue;
        }
        double x0 = v[j], alpha = x0 >= 0.0 ? -nrm : nrm;
        v[j] = x0 - alpha; /* |v|^2 = 2 nrm (nrm + |x0|) */
        q->beta[j] = 1.0 / (nrm * (nrm + fabs(x0)));
        q->rd[j] = alpha;
        for (int k = j + 1; k < n; ++k) {
            double *y = q->Y[k], d = 0.0;
            for (int c = j; c < m; ++c) d += v[c] * y[c];
            d *= q->beta[j];
            for (int c = j; c < m; ++c) y[c] -= d * v[c];
        }
    }
}

/* x <- Q x (x of length m) */
static void qr_apply_q(const qr_t *q, double *x) {
    for (int j = q->n - 1; j >= 0; --j) {
        const double *v = q->Y[j];
        double d = 0.0;
        for (int c = j; c < q->m; ++c) d += v[c] * x[c];
        d *= q->beta[j];
        for (int c = j; c < q->m; ++c) x[c] -= d * v[c];
    }
}

/* Hestenes one-sided Jacobi on the columns of the n x k matrix M (row-major, destroyed):
 * M J = U diag(sigma), so M's columns end as sigma_j u_j (u_j its left singular vectors).
 * Accurate singular values for the rank test (not the squares of an eigen-decomposition). */
static void one_sided_jacobi(int n, int k, double *M) {
    for (int sweep = 0; sweep < 64; ++sweep) {
        int rotated = 0;
        for (int p = 0; p < k; ++p)
            for (int q = p + 1; q < k; ++q) {
                double a = 0.0, b = 0.0, gam = 0.0;
                for (int i = 0; i < n; ++i) {
                    double x = M[i * k + p], y = M[i * k + q];
                    a += x * x, b += y * y, gam += x * y;
                }
                if (gam == 0.0 || fabs(gam) <= 1e-15 * sqrt(a * b)) continue;
                rotated = 1;
                double zeta = (b - a) / (2.0 * gam);
                double t = (zeta >= 0.0 ? 1.0 : -1.0) / (fabs(zeta) + sqrt(1.0 + zeta * zeta));
                double c = 1.0 / sqrt(1.0 + t * t), s = c * t;
                for (int i = 0; i < n; ++i) {
                    double x = M[i * k + p], y = M[i * k + q];
                    M[i * k + p] = c * x - s * y;
                    M[i * k + q] = s * x + c * y;
                }
            }
        if (!rotated) break;
    }
}

/* The factor of a cycle (solution_space.gram_factor): the QR of A, the rank of A^T and a
 * square-root form Wh (rank x n, Wh^T Wh = (A^T A)^+) for the corner distances. */
typedef struct {
    qr_t qr;
    double Wh[MAXN * MAXN];
    double Gp[MAXN * MAXN]; /* (A^T A)^-1 = Wh^T Wh, for the improved closed form's updates */
    double kappa;           /* |R|_F |R^-1|_F >= cond(A^T) (inf: not from the QR) */
    int rank;
} gram_t;

/* Rank test of the reference: sigma_min > rank_tol sigma_max. The common, well-conditioned
 * case is decided by the QR: sigma_min / sigma_max >= 1 / (|R|_F |R^-1|_F), and then
 * Wh = R^-T. Anything closer (or m < n, or a zero column of R) gets the singular values by
 * one-sided Jacobi (on R^T, else on A^T itself) and Wh = diag(1/sigma) U^T of the kept ones. */
static void gram_factor(int n, int m, const double *A, double rank_tol, gram_t *g) {
    qr_t *q = &g->qr;
    g->kappa = INFINITY;
    qr_factor(n, m, A, m, NULL, q);
    if (q->ok) {
        double Ri[MAXN * MAXN], nR = 0.0, nRi = 0.0; /* R^-1, upper triangular */
        for (int j = n - 1; j >= 0; --j) {
            for (int i = n - 1; i >= 0; --i) {
                if (i > j) {
                    Ri[i * n + j] = 0.0;
                    continue;
                }
                double s = i == j ? 1.0 : 0.0;
                for (int k = i + 1; k <= j; ++k) s -= R_AT(q, i, k) * Ri[k * n + j];
                Ri[i * n + j] = s / q->rd[i];
            }
        }
        for (int i = 0; i < n; ++i) {
            nR += q->rd[i] * q->rd[i];
            for (int j = i + 1; j < n; ++j) nR += R_AT(q, i, j) * R_AT(q, i, j);
            for (int j = i; j < n; ++j) nRi += Ri[i * n + j] * Ri[i * n + j];
        }
        g->kappa = sqrt(nR * nRi);
        if (1.0 > rank_tol * g->kappa) {
            for (int i = 0; i < n; ++i)
                for (int j = 0; j < n; ++j) g->Wh[i * n + j] = Ri[j * n + i]; /* R^-T */
            for (int i = 0; i < n; ++i) /* Gp = R^-1 R^-T */
                for (int j = i; j < n; ++j) {
                    double s = 0.0;
                    for (int k = j; k < n; ++k) s += Ri[i * n + k] * Ri[j * n + k];
                    g->Gp[i * n + j] = g->Gp[j * n + i] = s;
                }
            g->rank = n;
            return;
        }
    }
    double M[MAXN * MAXM];
    int k;
    if (q->ok) { /* M = R^T (n x n): A^T = R^T Q^T has the same left singular vectors */
        k = n;
        for (int i = 0; i < n; ++i)
            for (int j = 0; j < n; ++j) M[i * n + j] = j > i ? 0.0 : (j == i ? q->rd[i] : R_AT(q, j, i));
    } else {
        k = m;
        memcpy(M, A, (size_t)(n * m) * sizeof *M);
    }
    one_sided_jacobi(n, k, M);
    double sig[MAXM], smax = 0.0;
    for (int j = 0; j < k; ++j) {
        double s = 0.0;
        for (int i = 0; i < n; ++i) s += M[i * k + j] * M[i * k + j];
        sig[j] = sqrt(s);
        smax = sig[j] > smax ? sig[j] : smax;
    }
    g->rank = 0;
    for (int j = 0; j < k; ++j) {
        if (!(smax > 0.0 && sig[j] > rank_tol * smax) || g->rank >= n) continue;
        double inv2 = 1.0 / (sig[j] * sig[j]); /* u_j / sigma_j = column / sigma_j^2 */
        for (int i = 0; i < n; ++i) g->Wh[g->rank * n + i] = M[i * k + j] * inv2;
        g->rank++;
    }
    if (g->rank < n) {
        q->ok = 0; /* the feasible methods need rank n */
        return;
    }
    double smin = INFINITY;
    for (int j = 0; j < k; ++j)
        if (sig[j] > rank_tol * smax && sig[j] < smin) smin = sig[j];
    g->kappa = n * smax / smin; /* as the Frobenius bound, which is <= n cond */
    for (int i = 0; i < n; ++i)
        for (int j = i; j < n; ++j) {
            double s = 0.0;
            for (int k = 0; k < n; ++k) s += g->Wh[k * n + i] * g->Wh[k * n + j];
            g->Gp[i * n + j] = g->Gp[j * n + i] = s;
        }
}

/* y = Gp v */
static void gmul(int n, const double *Gp, const double *v, double *y) {
    for (int i = 0; i < n; ++i) {
        double s = 0.0;
        for (int j = 0; j < n; ++j) s += Gp[i * n + j] * v[j];
        y[i] = s;
    }
}

/* Steps of iterative refinement for A_F^T x = -w_eff on the cables F = freeidx[0..nf-1]
 * (A_F: those columns of A^T): x -= A_F Gp_F (A_F^T x + w_eff). With Gp_F = (A_F^T A_F)^-1
 * from R (or a downdate of it), x = -A_F Gp_F w_eff alone is the semi-normal equations,
 * error ~eps kappa^2 |x| (kappa = |R|_F |R^-1|_F >= cond A^T); each step multiplies the
 * error by ~eps kappa^2 down to the ~eps kappa |x| of a QR solve: the corrected
 * semi-normal equations (Bjorck 1987; test_accuracy: cond 1e4 .. 1e6 against rationals).
 * O(n m) a step, where applying Q costs a chain of n dependent reflections. */
static void refine(int n, int m, const double *A, const double *weff, const int *freeidx,
                   int nf, const double *Gp, int steps, double *x) {
    double v[MAXN], y[MAXN];
    for (int st = 0; st < steps; ++st) {
        memcpy(v, weff, (size_t)n * sizeof *v);
        for (int j = 0; j < nf; ++j) {
            const int c = freeidx ? freeidx[j] : j;
            for (int r = 0; r < n; ++r) v[r] += A[r * m + c] * x[j];
        }
        gmul(n, Gp, v, y);
        for (int j = 0; j < nf; ++j) {
            const int c = freeidx ? freeidx[j] : j;
            double s = 0.0;
            for (int r = 0; r < n; ++r) s += A[r * m + c] * y[r];
            x[j] -= s;
        }
    }
}

/* Refinement steps for the accuracy of a QR solve (see refine). */
static int refine_steps(double kappa) { return kappa < 1e4 ? 1 : (kappa < 3e5 ? 2 : 3); }

/* f0 = -A^{+T} w (eq. 5), by the corrected semi-normal equations (refine). */
static void min_norm_forces(int n, int m, const double *A, const double *w, const gram_t *g,
                            double *f0) {
    double y[MAXN];
    gmul(n, g->Gp, w, y);
    for (int c = 0; c < m; ++c) {
        double s = 0.0;
        for (int r = 0; r < n; ++r) s += A[r * m + c] * y[r];
        f0[c] = -s;
    }
    refine(n, m, A, w, NULL, m, g->Gp, refine_steps(g->kappa), f0);
}

/* closed_form.improved_closed_form (Pott 2013): fix the most violated cable at its bound,
 * move it to the wrench side and solve again on the free cables F; at most r + 1 passes,
 * each with (A_F^T A_F)^-1 downdated by Sherman-Morrison (O(n^2); a fresh QR of A_F would
 * cost O(m n^2) a pass) and refined (refine) where it matters: every pass when kappa >
 * 1e3 (so the choice of the cable to fix is exact too), else only a pass whose point is
 * within the semi-normal equations' rounding bound of the box (the accepting one), which
 * is checked again after the refinement. */
static int improved_closed_form(int n, int m, const double *A, const double *w,
                                const double *lo, const double *hi, const gram_t *g,
                                double f_tol, double *f) {
    if (g->rank < n) return 0;
    double Gp[MAXN * MAXN], weff[MAXN], v[MAXN], y[MAXN], fF[MAXM], fmax = 0.0;
    int freeidx[MAXM], nf = m;
    const int steps = refine_steps(g->kappa), always = !(g->kappa <= 1e3);
    for (int c = 0; c < m; ++c) {
        fmax = fmax > fabs(hi[c]) ? fmax : fabs(hi[c]);
        fmax = fmax > fabs(lo[c]) ? fmax : fabs(lo[c]);
    }
    const double round_tol = 64.0 * 2.2e-16 * g->kappa * g->kappa * fmax;
    memcpy(Gp, g->Gp, sizeof Gp);
    memcpy(weff, w, (size_t)n * sizeof *w);
    for (int c = 0; c < m; ++c) freeidx[c] = c;
    for (int it = 0; it < m - n + 1; ++it) {
        /* f_F = f_m - A_F Gp_F (w_eff + A_F^T f_m) */
        memcpy(v, weff, (size_t)n * sizeof *v);
        for (int j = 0; j < nf; ++j) {
            int c = freeidx[j];
            double fm = 0.5 * (lo[c] + hi[c]);
            for (int r = 0; r < n; ++r) v[r] += A[r * m + c] * fm;
        }
        gmul(n, Gp, v, y);
        for (int j = 0; j < nf; ++j) {
            int c = freeidx[j];
            double s = 0.0;
            for (int r = 0; r < n; ++r) s += A[r * m + c] * y[r];
            fF[j] = 0.5 * (lo[c] + hi[c]) - s;
        }
        int refined = always;
        if (always) refine(n, m, A, weff, freeidx, nf, Gp, steps, fF);
        int kbest = 0, at_low = 0;
        double vbest = -INFINITY;
        for (int pass = 0; pass < 2; ++pass) {
            kbest = 0, at_low = 0, vbest = -INFINITY;
            for (int j = 0; j < nf; ++j) {
                int c = freeidx[j];
                double low = lo[c] - fF[j], high = fF[j] - hi[c];
                double viol = low > high ? low : high;
                if (viol > vbest) { /* first maximum, as numpy's argmax */
                    vbest = viol;
                    kbest = j;
                    at_low = low > high;
                }
            }
            if (refined || vbest > f_tol + round_tol) break;
            refine(n, m, A, weff, freeidx, nf, Gp, steps, fF); /* a candidate: exactly */
            refined = 1;
        }
        if (vbest <= f_tol) {
            for (int j = 0; j < nf; ++j) f[freeidx[j]] = clip(fF[j], lo[freeidx[j]], hi[freeidx[j]]);
            return 1;
        }
        if (nf <= n) return 0;
        int k = freeidx[kbest];
        double bound = at_low ? lo[k] : hi[k], a[MAXN], Ga[MAXN], aGa = 0.0;
        for (int r = 0; r < n; ++r) a[r] = A[r * m + k];
        gmul(n, Gp, a, Ga);
        for (int r = 0; r < n; ++r) aGa += a[r] * Ga[r];
        double denom = 1.0 - aGa;
        if (denom <= 1e-12) return 0; /* the remaining cables would lose rank */
        for (int i = 0; i < n; ++i)
            for (int j = 0; j < n; ++j) Gp[i * n + j] += Ga[i] * Ga[j] / denom;
        f[k] = bound;
        for (int r = 0; r < n; ++r) weff[r] += a[r] * bound;
        for (int j = kbest; j < nf - 1; ++j) freeidx[j] = freeidx[j + 1];
        nf--;
    }
    return 0;
}

/* puncture.puncture_r1: S is the line f0 + lambda h; the box cuts it to [lambda_lo,
 * lambda_hi] (eq. 9) and the point nearest f0 is the puncture point. h = Q e_n, the last
 * column of the full Q of A's QR: a unit vector spanning ker A^T (the reference uses
 * cofactors; both span it). */
static int puncture_r1(int n, int m, const double *f0, const double *lo, const double *hi,
                       const gram_t *g, double f_tol, double *f) {
    double h[MAXM];
    for (int c = 0; c < m; ++c) h[c] = c == n ? 1.0 : 0.0;
    qr_apply_q(&g->qr, h);
    double hmax = 0.0;
    for (int c = 0; c < m; ++c) hmax = fabs(h[c]) > hmax ? fabs(h[c]) : hmax;
    double lam_lo = -INFINITY, lam_hi = INFINITY;
    for (int c = 0; c < m; ++c) {
        if (fabs(h[c]) > 1e-12 * hmax) {
            double a = (lo[c] - f0[c]) / h[c], b = (hi[c] - f0[c]) / h[c];
            if (a > b) { double t = a; a = b; b = t; }
            if (a > lam_lo) lam_lo = a;
            if (b < lam_hi) lam_hi = b;
        } else if (f0[c] < lo[c] - f_tol || f0[c] > hi[c] + f_tol) {
            return 0; /* a cable that S does not move must already be within its bounds */
        }
    }
    if (lam_lo > lam_hi + f_tol / hmax) return 0;
    double lam = lam_lo > 0.0 ? lam_lo : 0.0;
    if (lam > lam_hi) lam = lam_hi;
    for (int c = 0; c < m; ++c) f[c] = clip(f0[c] + lam * h[c], lo[c], hi[c]);
    return 1;
}

/* The puncture step (puncture_parameter): the point where the segment from f0 to a
 * feasible point `in` enters the force box, s = the largest slab entry in [0, 1]. */
static void enter_box(int m, const double *f0, const double *in, const double *lo,
                      const double *hi, double *f) {
    double s = 0.0;
    for (int c = 0; c < m; ++c) {
        double d = in[c] - f0[c];
        if (f0[c] < lo[c]) {
            double t = (lo[c] - f0[c]) / d;
            if (t > s) s = t;
        } else if (f0[c] > hi[c]) {
            double t = (hi[c] - f0[c]) / d;
            if (t > s) s = t;
        }
    }
    if (s > 1.0) s = 1.0;
    for (int c = 0; c < m; ++c) f[c] = clip(f0[c] + s * (in[c] - f0[c]), lo[c], hi[c]);
}

/* puncture.puncture_from_factor: f0 if it is in the box, else the entry point of the
 * segment from f0 towards an inner point (exact on the line S for r = 1). */
static int puncture(int n, int m, const double *A, const double *w, const double *lo,
                    const double *hi, const gram_t *g, double f_tol, double *f) {
    if (g->rank < n) return 0;
    double f0[MAXM], fin[MAXM];
    min_norm_forces(n, m, A, w, g, f0);
    int inside = 1;
    for (int c = 0; c < m; ++c)
        if (f0[c] < lo[c] - f_tol || f0[c] > hi[c] + f_tol) inside = 0;
    if (inside) {
        for (int c = 0; c < m; ++c) f[c] = clip(f0[c], lo[c], hi[c]);
        return 1;
    }
    int r = m - n;
    if (r <= 0) return 0;
    if (r == 1) return puncture_r1(n, m, f0, lo, hi, g, f_tol, f);
    if (!improved_closed_form(n, m, A, w, lo, hi, g, f_tol, fin)) return 0;
    enter_box(m, f0, fin, lo, hi, f);
    return 1;
}

/* feasibility.separates: does z prove {A^T f = -w, lo <= f <= hi} empty beyond what the LP
 * below accepts? For every f of the box widened by f_tol, z . (A^T f + w) >= gap =
 * z . w + sum_c min((lo_c - f_tol) s_c, (hi_c + f_tol) s_c), s_c = a_c . z, and the LP's
 * residual measure sum_r |res_r| / |A_r| is >= z . res / max_r |z_r| |A_r|; so gap > f_tol
 * max_r |z_r| |A_r| (plus a rounding margin) means the LP cannot find a vertex it accepts:
 * the wrench is infeasible. A sufficient test (a proof), never a guess. O(n m). */
static int separates(int n, int m, const double *A, const double *w, const double *lo,
                     const double *hi, double f_tol, const double *z) {
    double gap = 0.0, mag = 0.0, zn = 0.0;
    for (int r = 0; r < n; ++r) {
        double s2 = 0.0;
        for (int c = 0; c < m; ++c) s2 += A[r * m + c] * A[r * m + c];
        double zr = fabs(z[r]) * sqrt(s2);
        zn = zr > zn ? zr : zn;
        gap += z[r] * w[r], mag += fabs(z[r] * w[r]);
    }
    for (int c = 0; c < m; ++c) {
        double s = 0.0, sa = 0.0;
        for (int r = 0; r < n; ++r) s += A[r * m + c] * z[r], sa += fabs(A[r * m + c] * z[r]);
        double a = (lo[c] - f_tol) * s, b = (hi[c] + f_tol) * s;
        gap += a < b ? a : b;
        mag += sa * ((fabs(lo[c]) > fabs(hi[c]) ? fabs(lo[c]) : fabs(hi[c])) + f_tol);
    }
    return zn > 0.0 && gap > f_tol * zn + 1e-12 * mag;
}

/* feasibility.feasible_vertex: phase 1 of the bounded-variable simplex (Bland's rule) on
 * x = f - lo in [0, u], unit-norm sign-normalised rows, one artificial per row; the final
 * basis is re-solved on the original columns (Gauss, partial pivoting). Returns 1 and a
 * vertex v of {A^T f = -w, lo <= f <= hi}, or 0 when that set is empty. Needs rank n.
 * On 0, cert (if not NULL) gets the phase-1 dual direction z = -D y (y = c_B B^-1, D the
 * row scaling; feasibility.feasibility_certificate): for a wrench outside by more than the
 * tolerance it separates (see separates), and the next cycles test it before the simplex. */
#define LPC (MAXM + MAXN)
static int feasible_vertex(int n, int m, const double *A, const double *w, const double *lo,
                           const double *hi, double f_tol, double *v, double *cert) {
    const int k = n, nc = m + n;
    double T[MAXN][LPC], T0[MAXN][LPC], ub[LPC], cost[LPC], b[MAXN], xB[MAXN], nrm[MAXN];
    double rsc[MAXN];
    int basis[MAXN], at_upper[LPC], out[LPC], is_basic[LPC];
    for (int r = 0; r < n; ++r) {
        double s2 = 0.0, br = -w[r];
        for (int c = 0; c < m; ++c) s2 += A[r * m + c] * A[r * m + c], br -= A[r * m + c] * lo[c];
        nrm[r] = s2 > 0.0 ? sqrt(s2) : 1.0;
        double sg = br < 0.0 ? -1.0 : 1.0, sc = sg / nrm[r];
        rsc[r] = sc;
        for (int c = 0; c < m; ++c) T[r][c] = A[r * m + c] * sc;
        for (int c = 0; c < n; ++c) T[r][m + c] = c == r ? 1.0 : 0.0;
        b[r] = br * sc;
        xB[r] = b[r];
        basis[r] = m + r;
    }
    double bsum = 0.0;
    for (int r = 0; r < n; ++r) bsum += b[r];
    for (int j = 0; j < nc; ++j) {
        ub[j] = j < m ? hi[j] - lo[j] : INFINITY;
        cost[j] = j < m ? 0.0 : 1.0;
        at_upper[j] = out[j] = 0;
        is_basic[j] = j >= m;
    }
    memcpy(T0, T, sizeof T);
    const double piv_tol = 1e-11, d_tol = 1e-12 * (bsum > 1.0 ? bsum : 1.0);
    for (int iter = 0; iter < 50 * nc; ++iter) {
        int j = -1;
        for (int c = 0; c < nc && j < 0; ++c) {
            if (out[c] || is_basic[c]) continue;
            double d = cost[c];
            for (int r = 0; r < k; ++r) d -= cost[basis[r]] * T[r][c];
            if ((!at_upper[c] && d < -d_tol) || (at_upper[c] && d > d_tol)) j = c;
        }
        if (j < 0) break;
        double sigma = at_upper[j] ? -1.0 : 1.0, alpha[MAXN], t_best = ub[j];
        int leave = -1, to_upper = 0;
        for (int r = 0; r < k; ++r) {
            alpha[r] = sigma * T[r][j];
            double t;
            int up;
            if (alpha[r] > piv_tol) {
                t = xB[r] / alpha[r], up = 0;
            } else if (alpha[r] < -piv_tol && isfinite(ub[basis[r]])) {
                t = (ub[basis[r]] - xB[r]) / -alpha[r], up = 1;
            } else {
                continue;
            }
            if (t < 0.0) t = 0.0;
            if (t < t_best || (t == t_best && leave >= 0 && basis[r] < basis[leave]))
                t_best = t, leave = r, to_upper = up;
        }
        if (!isfinite(t_best)) break;
        for (int r = 0; r < k; ++r) xB[r] -= t_best * alpha[r];
        if (leave < 0) {
            at_upper[j] = !at_upper[j];
            continue;
        }
        int old = basis[leave];
        at_upper[old] = to_upper;
        is_basic[old] = 0;
        if (old >= m) out[old] = 1;
        double entering = (at_upper[j] ? ub[j] : 0.0) + sigma * t_best;
        at_upper[j] = 0;
        double pv = T[leave][j];
        for (int c = 0; c < nc; ++c) T[leave][c] /= pv;
        for (int r = 0; r < k; ++r) {
            if (r == leave) continue;
            double fac = T[r][j];
            if (fac != 0.0)
                for (int c = 0; c < nc; ++c) T[r][c] -= fac * T[leave][c];
        }
        basis[leave] = j;
        is_basic[j] = 1;
        xB[leave] = entering;
    }
    if (cert) { /* the artificials' columns of T are B^-1: y_r = c_B . T[:, m + r] */
        double big = 0.0;
        for (int r = 0; r < n; ++r) {
            double y = 0.0;
            for (int i = 0; i < k; ++i) y += cost[basis[i]] * T[i][m + r];
            cert[r] = -rsc[r] * y;
            big = fabs(y) > big ? fabs(y) : big;
        }
        for (int r = 0; r < n; ++r) cert[r] = big > 0.0 ? cert[r] / big : 0.0;
    }
    /* re-solve the final basis: B x_B = b - (nonbasic columns at their upper bound) */
    double B[MAXN][MAXN + 1], x[LPC];
    for (int c = 0; c < nc; ++c) x[c] = (!is_basic[c] && at_upper[c]) ? ub[c] : 0.0;
    for (int r = 0; r < k; ++r) {
        double s = b[r];
        for (int c = 0; c < nc; ++c) s -= T0[r][c] * x[c];
        for (int c = 0; c < k; ++c) B[r][c] = T0[r][basis[c]];
        B[r][k] = s;
    }
    for (int c = 0; c < k; ++c) {
        int pr = c;
        for (int r = c + 1; r < k; ++r)
            if (fabs(B[r][c]) > fabs(B[pr][c])) pr = r;
        if (B[pr][c] == 0.0) return 0;
        if (pr != c)
            for (int q = 0; q <= k; ++q) {
                double tmp = B[c][q];
                B[c][q] = B[pr][q], B[pr][q] = tmp;
            }
        for (int r = c + 1; r < k; ++r) {
            double fac = B[r][c] / B[c][c];
            for (int q = c; q <= k; ++q) B[r][q] -= fac * B[c][q];
        }
    }
    for (int c = k - 1; c >= 0; --c) {
        double s = B[c][k];
        for (int q = c + 1; q < k; ++q) s -= B[c][q] * x[basis[q]];
        x[basis[c]] = s / B[c][c];
    }
    double err = 0.0;
    for (int c = 0; c < m; ++c) {
        v[c] = lo[c] + x[c];
        if (v[c] < lo[c] - f_tol || v[c] > hi[c] + f_tol) return 0;
    }
    for (int r = 0; r < n; ++r) {
        double s = w[r];
        for (int c = 0; c < m; ++c) s += A[r * m + c] * v[c];
        err += fabs(s) / nrm[r];
    }
    if (err > f_tol) return 0;
    for (int c = 0; c < m; ++c) v[c] = clip(v[c], lo[c], hi[c]);
    return 1;
}

/* The exact fallback: the puncture point from f0 towards the LP's vertex. cert: the
 * caller's separating direction (cert_ok: valid), tested first and renewed by the simplex
 * when it finds the wrench infeasible; counts the certificate hits and simplex runs. */
typedef struct {
    double z[MAXN];
    int ok;
    long hits, simplex;
} cert_t;

static int exact_fallback(int n, int m, const double *A, const double *w, const double *lo,
                          const double *hi, const gram_t *g, double f_tol, cert_t *ct,
                          double *f) {
    double v[MAXM], f0[MAXM], z[MAXN];
    if (ct->ok && separates(n, m, A, w, lo, hi, f_tol, ct->z)) {
        ct->hits++;
        return 0; /* proven infeasible: the simplex would say so too */
    }
    ct->simplex++;
    if (!feasible_vertex(n, m, A, w, lo, hi, f_tol, v, z)) {
        memcpy(ct->z, z, sizeof z);
        ct->ok = 1;
        return 0;
    }
    min_norm_forces(n, m, A, w, g, f0);
    enter_box(m, f0, v, lo, hi, f);
    return 1;
}

/* g_j / g_max = (d_min^2 / d_j^2)^(p/2) for p/2 not an integer (integers: by squaring). */
static double corner_weight(double ratio, double half_p) {
    return half_p == 0.5 ? sqrt(ratio) : pow(ratio, half_p);
}

#define LOW_BITS 6 /* corners are visited in rows of 2^LOW_BITS */

/* nearest_corner (eqs. 11-13): d_j^2 = |Wh e_j|^2 with e_j = A^T F_E,j + w (no projection
 * onto S, algorithms.md §2). Corner j = (h << L) | l: the low L cables' 2^L patterns are
 * tabulated once (P), the high cables' patterns h are visited in Gray-code order so each
 * row adds or removes one column u_i = Wh a_i (f_max,i - f_min,i) (re-anchored every 64
 * rows so rounding cannot accumulate), and a row of 2^L distances is a short loop the
 * compiler vectorises. Weights: the softmax of -p log d_j shifted by its maximum, i.e.
 * (d_min^2 / d_j^2)^(p/2); corners below 2^-60 of the largest weight cannot change a
 * float64 sum and are skipped. f_i = f_min,i + (f_max,i - f_min,i) sum_{j: i in j} g_j / G
 * (eq. 13), summed per row (high cables) and per column (low cables). d2 holds 2^m. */
HOT_CLONES
static void nearest_corner(int n, int m, const double *A, const double *w, const double *lo,
                           const double *hi, const gram_t *g, double p, double d_tol,
                           double *d2, double *f) {
    const int k = g->rank, L = m < LOW_BITS ? m : LOW_BITS, NL = 1 << L;
    const unsigned long NH = 1ul << (m - L);
    double z0[MAXN], zh[MAXN], U[MAXN * MAXM], e0[MAXN], acc[MAXM];
    double P[MAXN][1 << LOW_BITS], T[1 << LOW_BITS];
    /* Distances of the problem scaled by a power of two sc (nearest_corner.problem_scale):
     * the weights depend only on ratios of distances, and d^2 of a wrench of 1e153 or more
     * would overflow (inf / inf = NaN forces); scaled, d^2 stays near 1. */
    double big = 0.0;
    for (int r = 0; r < n; ++r) big = fabs(w[r]) > big ? fabs(w[r]) : big;
    for (int c = 0; c < m; ++c) {
        big = fabs(lo[c]) > big ? fabs(lo[c]) : big;
        big = fabs(hi[c]) > big ? fabs(hi[c]) : big;
    }
    int ex = 0;
    if (big > 0.0) frexp(big, &ex);
    const double sc = ldexp(1.0, -ex);
    const double d_tol_sq = (sc * d_tol) * (sc * d_tol); /* on S: d_j <= d_tol */
    for (int r = 0; r < n; ++r) {
        double s = sc * w[r];
        for (int c = 0; c < m; ++c) s += A[r * m + c] * (sc * lo[c]);
        e0[r] = s;
    }
    for (int q = 0; q < k; ++q) {
        double s = 0.0;
        for (int r = 0; r < n; ++r) s += g->Wh[q * n + r] * e0[r];
        z0[q] = zh[q] = s;
        for (int c = 0; c < m; ++c) {
            double u = 0.0;
            for (int r = 0; r < n; ++r) u += g->Wh[q * n + r] * A[r * m + c];
            U[q * m + c] = u * (sc * hi[c] - sc * lo[c]);
        }
        P[q][0] = 0.0;
        for (int l = 1; l < NL; ++l) P[q][l] = P[q][l & (l - 1)] + U[q * m + __builtin_ctz(l)];
    }
    double dmin = INFINITY;
    unsigned long gray = 0;
    for (unsigned long j = 0; j < NH; ++j) {
        if (j) {
            int bit = __builtin_ctzl(j), col = L + bit;
            gray ^= 1ul << bit;
            if ((j & 63ul) == 0) {
                for (int q = 0; q < k; ++q) {
                    double s = z0[q];
                    for (unsigned long b = gray; b; b &= b - 1) s += U[q * m + L + __builtin_ctzl(b)];
                    zh[q] = s;
                }
            } else if ((gray >> bit) & 1ul) {
                for (int q = 0; q < k; ++q) zh[q] += U[q * m + col];
            } else {
                for (int q = 0; q < k; ++q) zh[q] -= U[q * m + col];
            }
        }
        double *row = d2 + (gray << L);
        int l = 0;
        for (; l + 4 <= NL; l += 4) { /* four corners in registers: the compiler pairs them */
            double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
            for (int q = 0; q < k; ++q) {
                const double zq = zh[q], *Pq = P[q] + l;
                double t0 = zq + Pq[0], t1 = zq + Pq[1], t2 = zq + Pq[2], t3 = zq + Pq[3];
                s0 += t0 * t0, s1 += t1 * t1, s2 += t2 * t2, s3 += t3 * t3;
            }
            row[l] = s0, row[l + 1] = s1, row[l + 2] = s2, row[l + 3] = s3;
        }
        for (; l < NL; ++l) {
            double s0 = 0.0;
            for (int q = 0; q < k; ++q) s0 += (zh[q] + P[q][l]) * (zh[q] + P[q][l]);
            row[l] = s0;
        }
        for (l = 0; l < NL; ++l) dmin = row[l] < dmin ? row[l] : dmin;
    }
    const int on_s = dmin <= d_tol_sq || dmin == 0.0; /* corners on S share all the weight */
    const double half_p = 0.5 * p, cut = dmin * exp(83.17766166719343 / p); /* 2^(120/p) */
    const int int_half_p = half_p == floor(half_p) && half_p <= 1024.0 ? (int)half_p : 0;
    double total = 0.0;
    for (int c = 0; c < m; ++c) acc[c] = 0.0;
    for (int l = 0; l < NL; ++l) T[l] = 0.0;
    for (unsigned long h = 0; h < NH; ++h) {
        const double *row = d2 + (h << L);
        double g[1 << LOW_BITS], Sh = 0.0;
        if (on_s) {
            for (int l = 0; l < NL; ++l) g[l] = row[l] <= d_tol_sq || row[l] == 0.0 ? 1.0 : 0.0;
        } else if (int_half_p > 0) { /* by squaring, a row at a time, without branches */
            double b[1 << LOW_BITS];
            for (int l = 0; l < NL; ++l) b[l] = dmin / row[l], g[l] = 1.0;
            for (unsigned e = (unsigned)int_half_p;; e >>= 1) {
                if (e & 1u)
                    for (int l = 0; l < NL; ++l) g[l] *= b[l];
                if (e <= 1u) break;
                for (int l = 0; l < NL; ++l) b[l] *= b[l];
            }
            for (int l = 0; l < NL; ++l) g[l] = row[l] > cut ? 0.0 : g[l];
        } else {
            for (int l = 0; l < NL; ++l)
                g[l] = row[l] > cut ? 0.0 : corner_weight(dmin / row[l], half_p);
        }
        for (int l = 0; l < NL; ++l) {
            Sh += g[l];
            T[l] += g[l];
        }
        total += Sh;
        for (unsigned long b = h; b; b &= b - 1) acc[L + __builtin_ctzl(b)] += Sh;
    }
    for (int l = 1; l < NL; ++l)
        for (unsigned b = (unsigned)l; b; b &= b - 1) acc[__builtin_ctz(b)] += T[l];
    for (int c = 0; c < m; ++c) f[c] = clip(lo[c] + (hi[c] - lo[c]) * (acc[c] / total), lo[c], hi[c]);
}

/* One problem, as the Python side lays it out once per configuration (compiled.py). */
typedef struct {
    int n, m_all, m, feasible_method;
    const double *AT_all; /* n x m_all, A^T of all cables */
    const double *w;      /* n */
    const int *idx;       /* m active cables */
    const double *lo, *hi;
    double p, f_tol, d_tol, rank_tol;
    double *d2, *f_out, *res_out;
    int rank;
    int exact; /* 1: the exact LP fallback when the feasible method finds nothing */
    cert_t cert; /* the fallback's state between cycles (zeroed by the caller) */
} cdpr_problem_t;

/*
 * One cycle of ForceDistributor.compute on the active cables of P.
 *
 * mode: MODE_AUTO (feasible method, else nearest corner), MODE_NC, MODE_FEASIBLE.
 * f_tol: feasibility tolerance [N]; d_tol: on-S distance threshold [N].
 * Writes f_out (m_all forces, 0 for inactive cables), res_out = A^T f + w (n), rank.
 * P->exact: the exact LP fallback (feasible_vertex) decides when the feasible method misses.
 * Returns the producer (PRODUCER_*), NOT_FOUND (MODE_FEASIBLE found nothing),
 * BAD_VALUES (NaN/Inf in A^T or w) or BAD_SIZES.
 */
int cdpr_run(cdpr_problem_t *P, int mode) {
    const int n = P->n, m = P->m, m_all = P->m_all;
    if (n < 1 || n > MAXN || m < 1 || m > MAXM || m > m_all) return BAD_SIZES;
    for (int i = 0; i < n * m_all; ++i)
        if (!isfinite(P->AT_all[i])) return BAD_VALUES;
    for (int i = 0; i < n; ++i)
        if (!isfinite(P->w[i])) return BAD_VALUES;
    double A[MAXN * MAXM], f[MAXM];
    for (int r = 0; r < n; ++r)
        for (int c = 0; c < m; ++c) A[r * m + c] = P->AT_all[r * m_all + P->idx[c]];
    gram_t g;
    gram_factor(n, m, A, P->rank_tol, &g);
    P->rank = g.rank;
    int producer = -1;
    /* |w_r| <= sum_c |A_rc| max(|lo_c|, |hi_c|) is necessary for A^T f = -w in the box
     * (distribution._within_reach): beyond it the feasible methods are not tried (on a
     * wrench near 1e308 their f0 = -A^+T w overflowed to NaN forces). */
    int reachable = 1;
    for (int r = 0; r < n; ++r) {
        double reach = 0.0;
        for (int c = 0; c < m; ++c) {
            double mag = fabs(P->lo[c]) > fabs(P->hi[c]) ? fabs(P->lo[c]) : fabs(P->hi[c]);
            reach += fabs(A[r * m + c]) * mag;
        }
        if (!(fabs(P->w[r]) <= reach * (1.0 + 1e-9) + P->f_tol)) reachable = 0;
    }
    if (mode != MODE_NC && reachable) {
        int icf = P->feasible_method == FEAS_ICF;
        int found = icf ? improved_closed_form(n, m, A, P->w, P->lo, P->hi, &g, P->f_tol, f)
                        : puncture(n, m, A, P->w, P->lo, P->hi, &g, P->f_tol, f);
        if (found) producer = icf ? PRODUCER_ICF : PRODUCER_PUNCTURE;
        /* misses are possible for r >= 2 (r = 1 too with the improved closed form) */
        if (!found && P->exact && g.rank == n && (m - n >= 2 || (icf && m - n == 1)) &&
            exact_fallback(n, m, A, P->w, P->lo, P->hi, &g, P->f_tol, &P->cert, f))
            producer = PRODUCER_LP;
    }
    if (producer < 0) {
        if (mode == MODE_FEASIBLE) return NOT_FOUND;
        nearest_corner(n, m, A, P->w, P->lo, P->hi, &g, P->p, P->d_tol, P->d2, f);
        producer = PRODUCER_NC;
    }
    for (int c = 0; c < m_all; ++c) P->f_out[c] = 0.0;
    for (int c = 0; c < m; ++c) P->f_out[P->idx[c]] = f[c];
    for (int r = 0; r < n; ++r) {
        double s = P->w[r];
        for (int c = 0; c < m; ++c) s += A[r * m + c] * f[c];
        P->res_out[r] = s;
    }
    return producer;
}
