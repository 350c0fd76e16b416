/*
 * Compiled twin of forward_kinematics.forward_kinematics (issue #15): measured cable lengths
 * -> pose by Gauss-Newton / Levenberg-Marquardt, warm-started. The numpy module stays the
 * reference; test/test_compiled_fk.py holds this file to it and to an independent IK.
 *
 * rho_i(x) = ||b_i - r - R p_i|| (eq. 1); J = d rho / d x = -A blkdiag(E, K(phi)), A = (A^T)^T
 * (eqs. 2-3). Each step solves [J; sqrt(lam) E] dx = [-res; 0] by Householder QR (not the
 * normal equations); cond(J) comes from the eigenvalues of J^T J (cyclic Jacobi), which is
 * accurate enough to compare with a threshold of ~1e6.
 *
 * Conventions as in controller.c: anchors m x d row-major (d = 2 planar, 3 spatial); pose
 * [x, y] (dof 2), [x, y, theta] (dof 3), [x, y, z, roll, pitch, yaw] (dof 6) with
 * R = Rz(yaw) Ry(pitch) Rx(roll).
 */
#include <math.h>
#include <string.h>

#define FK_MAXM 20
#define FK_MAXN 6

enum {
    FK_OK = 0,
    FK_BAD_INPUT = -1,   /* wrong sizes or non-finite x0 / intact lengths */
    FK_TOO_FEW = 1,      /* fewer intact cables than pose coordinates */
    FK_SHORT = 2,        /* a measured length below min_length: at a pulley */
    FK_SINGULAR = 3,     /* a cable of zero length at every evaluated pose */
    FK_COND = 4,         /* cond(J) > max_cond */
    FK_INCONSISTENT = 5, /* rms residual > max_rms */
    FK_NO_CONVERGENCE = 6,
};

/* One solve, as compiled.CompiledFk lays it out. */
typedef struct {
    int dof, m, n, max_iter;
    const double *b, *p;     /* anchors (m x d) [m] */
    const double *rho_meas;  /* m measured lengths [m] */
    const unsigned char *intact; /* m flags */
    double *x;               /* in: start pose, out: result (n) */
    double *residual;        /* out: rho(x) - rho_meas for all m cables [m] */
    double xtol, max_cond, max_rms, min_length;
    double cond;             /* out */
    int iterations, bad_cable; /* out; bad_cable for FK_SHORT / FK_SINGULAR */
} cdpr_fk_t;

static void rot_rpy(const double *phi, double R[9]) {
    const double cr = cos(phi[0]), sr = sin(phi[0]), cp = cos(phi[1]), sp = sin(phi[1]);
    const double cy = cos(phi[2]), sy = sin(phi[2]);
    R[0] = cy * cp, R[1] = cy * sp * sr - sy * cr, R[2] = cy * sp * cr + sy * sr;
    R[3] = sy * cp, R[4] = sy * sp * sr + cy * cr, R[5] = sy * sp * cr - cy * sr;
    R[6] = -sp, R[7] = cp * sr, R[8] = cp * cr;
}

/* rho (all m cables) and J (rows of the intact cables, k x n row-major) at x.
 * Returns -1 - i if cable i is shorter than min_length, else 0. */
static int lengths_jacobian(const cdpr_fk_t *s, const double *x, double *rho, double *J) {
    const int d = s->dof == 6 ? 3 : 2, n = s->n;
    double R[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1}, K[9] = {0};
    if (s->dof == 3) {
        const double c = cos(x[2]), sn = sin(x[2]);
        R[0] = c, R[1] = -sn, R[3] = sn, R[4] = c;
    } else if (s->dof == 6) {
        rot_rpy(x + 3, R);
        const double cp = cos(x[4]), sp = sin(x[4]), cy = cos(x[5]), sy = sin(x[5]);
        K[0] = cy * cp, K[1] = -sy, K[3] = sy * cp, K[4] = cy, K[6] = -sp, K[8] = 1.0;
    }
    int row = 0;
    for (int i = 0; i < s->m; ++i) {
        const double *b = s->b + d * i, *p = s->p + d * i;
        double rp[3] = {0, 0, 0}, l[3] = {0, 0, 0};
        if (s->dof == 6) {
            for (int a = 0; a < 3; ++a) rp[a] = R[3 * a] * p[0] + R[3 * a + 1] * p[1] + R[3 * a + 2] * p[2];
        } else if (s->dof == 3) {
            rp[0] = R[0] * p[0] + R[1] * p[1], rp[1] = R[3] * p[0] + R[4] * p[1];
        }
        double len2 = 0.0;
        for (int a = 0; a < d; ++a) l[a] = b[a] - x[a] - rp[a], len2 += l[a] * l[a];
        rho[i] = sqrt(len2);
        if (!s->intact[i]) continue;
        if (rho[i] < s->min_length) return -1 - i;
        double v[3];
        for (int a = 0; a < 3; ++a) v[a] = l[a] / rho[i];
        double *Ji = J + n * row++;
        if (s->dof == 2) {
            Ji[0] = -v[0], Ji[1] = -v[1];
        } else if (s->dof == 3) {
            Ji[0] = -v[0], Ji[1] = -v[1], Ji[2] = -(rp[0] * v[1] - rp[1] * v[0]);
        } else {
            const double t[3] = {rp[1] * v[2] - rp[2] * v[1], rp[2] * v[0] - rp[0] * v[2],
                                 rp[0] * v[1] - rp[1] * v[0]};
            for (int a = 0; a < 3; ++a) {
                Ji[a] = -v[a];
                Ji[3 + a] = -(t[0] * K[a] + t[1] * K[3 + a] + t[2] * K[6 + a]);
            }
        }
    }
    return 0;
}

/* min ||M dx - y||, M rows x n (row-major, overwritten), by Householder QR.
 * Returns 0, or -1 if R has a diagonal entry below rtol * max |R_jj| (rank deficient). */
static int qr_solve(double *M, double *y, int rows, int n, double *dx, double rtol) {
    double diag[FK_MAXN], dmax = 0.0;
    for (int j = 0; j < n; ++j) {
        double norm = 0.0;
        for (int r = j; r < rows; ++r) norm += M[r * n + j] * M[r * n + j];
        norm = sqrt(norm);
        const double alpha = M[j * n + j] > 0 ? -norm : norm;
        diag[j] = alpha;
        if (fabs(alpha) > dmax) dmax = fabs(alpha);
        if (norm == 0.0) continue;
        M[j * n + j] -= alpha; /* v = column - alpha e_j, stored in place */
        double vnorm2 = 0.0;
        for (int r = j; r < rows; ++r) vnorm2 += M[r * n + j] * M[r * n + j];
        if (vnorm2 == 0.0) continue;
        for (int c = j + 1; c < n; ++c) {
            double dot = 0.0;
            for (int r = j; r < rows; ++r) dot += M[r * n + j] * M[r * n + c];
            const double f = 2.0 * dot / vnorm2;
            for (int r = j; r < rows; ++r) M[r * n + c] -= f * M[r * n + j];
        }
        double dot = 0.0;
        for (int r = j; r < rows; ++r) dot += M[r * n + j] * y[r];
        const double f = 2.0 * dot / vnorm2;
        for (int r = j; r < rows; ++r) y[r] -= f * M[r * n + j];
    }
    for (int j = 0; j < n; ++j)
        if (!(fabs(diag[j]) > rtol * dmax)) return -1;
    for (int j = n - 1; j >= 0; --j) {
        double sum = y[j];
        for (int c = j + 1; c < n; ++c) sum -= M[j * n + c] * dx[c];
        dx[j] = sum / diag[j];
    }
    return 0;
}

/* sqrt(lambda_max / lambda_min) of J^T J (k x n) by cyclic Jacobi; inf if singular. */
static double condition(const double *J, int k, int n) {
    double S[FK_MAXN * FK_MAXN];
    for (int a = 0; a < n; ++a)
        for (int c = 0; c < n; ++c) {
            double sum = 0.0;
            for (int r = 0; r < k; ++r) sum += J[r * n + a] * J[r * n + c];
            S[a * n + c] = sum;
        }
    for (int sweep = 0; sweep < 30; ++sweep) {
        double off = 0.0, tot = 0.0;
        for (int a = 0; a < n; ++a)
            for (int c = 0; c < n; ++c) {
                if (a == c) tot += S[a * n + c] * S[a * n + c];
                else off += S[a * n + c] * S[a * n + c];
            }
        if (off <= 1e-30 * tot) break;
        for (int a = 0; a < n - 1; ++a)
            for (int c = a + 1; c < n; ++c) {
                const double apq = S[a * n + c];
                if (apq == 0.0) continue;
                const double theta = (S[c * n + c] - S[a * n + a]) / (2.0 * apq);
                const double t = (theta >= 0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1.0));
                const double co = 1.0 / sqrt(t * t + 1.0), si = t * co;
                for (int r = 0; r < n; ++r) { /* S <- S G */
                    const double sa = S[r * n + a], sc = S[r * n + c];
                    S[r * n + a] = co * sa - si * sc, S[r * n + c] = si * sa + co * sc;
                }
                for (int r = 0; r < n; ++r) { /* S <- G^T S */
                    const double sa = S[a * n + r], sc = S[c * n + r];
                    S[a * n + r] = co * sa - si * sc, S[c * n + r] = si * sa + co * sc;
                }
            }
    }
    double lo = INFINITY, hi = 0.0;
    for (int a = 0; a < n; ++a) {
        const double e = S[a * n + a];
        if (e < lo) lo = e;
        if (e > hi) hi = e;
    }
    return lo > 0.0 ? sqrt(hi / lo) : INFINITY;
}

/* LM step dx for damping lam (0: Gauss-Newton); rank deficiency switches damping on. */
static double lm_step(const double *J, const double *res, int k, int n, double lam,
                      double lam_floor, double *dx) {
    double M[(FK_MAXM + FK_MAXN) * FK_MAXN], y[FK_MAXM + FK_MAXN];
    for (;;) {
        const int rows = k + (lam > 0.0 ? n : 0);
        memcpy(M, J, sizeof(double) * k * n);
        for (int r = 0; r < k; ++r) y[r] = -res[r];
        if (lam > 0.0) {
            memset(M + k * n, 0, sizeof(double) * n * n);
            for (int j = 0; j < n; ++j) M[(k + j) * n + j] = sqrt(lam), y[k + j] = 0.0;
        }
        if (qr_solve(M, y, rows, n, dx, 1e-12) == 0 || lam > 0.0) return lam;
        lam = lam_floor;
    }
}

static double max_col_norm2(const double *J, int k, int n) {
    double best = 0.0;
    for (int c = 0; c < n; ++c) {
        double sum = 0.0;
        for (int r = 0; r < k; ++r) sum += J[r * n + c] * J[r * n + c];
        if (sum > best) best = sum;
    }
    return best > 0.0 ? best : 1.0;
}

static double cost_of(const cdpr_fk_t *s, const double *rho, double *res) {
    double cost = 0.0;
    for (int i = 0, r = 0; i < s->m; ++i)
        if (s->intact[i]) res[r] = rho[i] - s->rho_meas[i], cost += res[r] * res[r], ++r;
    return cost;
}

static int finish(cdpr_fk_t *s, int status, const double *J, int k) {
    double rho[FK_MAXM], dummy[FK_MAXM * FK_MAXN];
    cdpr_fk_t all = *s;
    unsigned char none[FK_MAXM] = {0};
    all.intact = none; /* lengths only */
    lengths_jacobian(&all, s->x, rho, dummy);
    double sq = 0.0;
    for (int i = 0; i < s->m; ++i) {
        s->residual[i] = rho[i] - s->rho_meas[i];
        if (s->intact[i]) sq += s->residual[i] * s->residual[i];
    }
    if (status != FK_OK) return status;
    s->cond = J != NULL ? condition(J, k, s->n) : INFINITY;
    if (s->cond > s->max_cond) return FK_COND;
    if (sqrt(sq / k) > s->max_rms) return FK_INCONSISTENT;
    return FK_OK;
}

int cdpr_fk(cdpr_fk_t *s) {
    const int n = s->n, m = s->m;
    s->cond = INFINITY, s->iterations = 0, s->bad_cable = -1;
    if (m < 1 || m > FK_MAXM || n < 2 || n > FK_MAXN) return FK_BAD_INPUT;
    int k = 0;
    for (int j = 0; j < n; ++j)
        if (!isfinite(s->x[j])) return FK_BAD_INPUT;
    for (int i = 0; i < m; ++i)
        if (s->intact[i]) {
            if (!isfinite(s->rho_meas[i])) return FK_BAD_INPUT;
            ++k;
        }
    if (k < n) return finish(s, FK_TOO_FEW, NULL, k);
    for (int i = 0; i < m; ++i)
        if (s->intact[i] && s->rho_meas[i] < s->min_length) {
            s->bad_cable = i;
            return finish(s, FK_SHORT, NULL, k);
        }
    double rho[FK_MAXM], J[FK_MAXM * FK_MAXN], res[FK_MAXM];
    double x_new[FK_MAXN], J_new[FK_MAXM * FK_MAXN], res_new[FK_MAXM], dx[FK_MAXN];
    int bad = lengths_jacobian(s, s->x, rho, J);
    if (bad) {
        s->bad_cable = -1 - bad;
        return finish(s, FK_SINGULAR, NULL, k);
    }
    double cost = cost_of(s, rho, res), lam = 0.0;
    for (int it = 1; it <= s->max_iter; ++it) {
        s->iterations = it;
        const double floor = 1e-3 * max_col_norm2(J, k, n);
        lam = lm_step(J, res, k, n, lam, floor, dx);
        double step = 0.0;
        for (int j = 0; j < n; ++j) x_new[j] = s->x[j] + dx[j], step = fmax(step, fabs(dx[j]));
        double cost_new = INFINITY;
        const int ok = lengths_jacobian(s, x_new, rho, J_new) == 0;
        if (ok) cost_new = cost_of(s, rho, res_new);
        const int small = step <= s->xtol;
        if (cost_new <= cost || small) {
            if (ok) {
                memcpy(s->x, x_new, sizeof(double) * n);
                memcpy(J, J_new, sizeof(double) * k * n);
                memcpy(res, res_new, sizeof(double) * k);
                cost = cost_new;
            }
            if (small) return finish(s, FK_OK, J, k);
            lam = lam < 1e-12 ? 0.0 : lam / 10.0;
        } else {
            lam = fmax(10.0 * lam, floor);
        }
    }
    s->cond = condition(J, k, n);
    return finish(s, FK_NO_CONVERGENCE, NULL, k);
}

/* Pose rate x_dot = J^+ rho_dot at the pose s->x over the intact cables: the compiled twin of
 * forward_kinematics.pose_rate (least squares by Householder QR, not the normal equations).
 * rate: m length rates [m/s] (those of broken cables ignored); xd: n out. Returns FK_OK,
 * FK_BAD_INPUT (sizes, non-finite x or intact rates), FK_TOO_FEW, FK_SINGULAR (a zero-length
 * cable) or FK_COND (J rank deficient). */
int cdpr_fk_rate(const cdpr_fk_t *s, const double *rate, double *xd) {
    const int n = s->n, m = s->m;
    if (m < 1 || m > FK_MAXM || n < 2 || n > FK_MAXN) return FK_BAD_INPUT;
    for (int j = 0; j < n; ++j)
        if (!isfinite(s->x[j])) return FK_BAD_INPUT;
    double rho[FK_MAXM], J[FK_MAXM * FK_MAXN], y[FK_MAXM];
    int k = 0;
    for (int i = 0; i < m; ++i)
        if (s->intact[i]) {
            if (!isfinite(rate[i])) return FK_BAD_INPUT;
            y[k++] = rate[i];
        }
    if (k < n) return FK_TOO_FEW;
    if (lengths_jacobian(s, s->x, rho, J) != 0) return FK_SINGULAR;
    return qr_solve(J, y, k, n, xd, 1e-12) == 0 ? FK_OK : FK_COND;
}
