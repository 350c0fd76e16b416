/*
 * Compiled twin of the rest of a control cycle: the structure matrix A^T(x) (geometry.py,
 * eqs. 1-3) and the desired wrench w (wrench.py, eqs. 4, 14, 15). The numpy modules stay
 * the reference; test/test_compiled.py holds this file to them for dof 2, 3 and 6.
 *
 * In the 2 kHz loop these ~25 small numpy calls took 18 us warm and ~70 us after the
 * 500 us sleep between cycles (cold caches); this file takes ~0.4 us (0.7 us with the
 * ctypes call), and a whole controller step 4.4 us (docs/results.md, Exp. 4).
 *
 * Conventions as in distribute.c: A^T is n x m, row-major; anchors are m x d, row-major
 * (d = 2 planar, 3 spatial); pose x = [x, y] (dof 2), [x, y, theta] (dof 3),
 * [x, y, z, roll, pitch, yaw] (dof 6) with R = Rz(yaw) Ry(pitch) Rx(roll).
 */
#include <math.h>

enum { WRENCH_OK = 0, WRENCH_BAD_POSE = -2 };

/* A robot and the field gains, as compiled.CompiledController lays them out. */
typedef struct {
    int dof, m;
    const double *b, *p; /* base / platform anchors b_i, p_i (m x d) [m] */
    double mass;         /* [kg] */
    double gravity[3];   /* [m/s^2], d entries */
    double inertia[9];   /* I_P about the centre of gravity, frame P [kg m^2] */
    double x_goal[6];    /* goal pose [m, rad] */
    double zeta, rho0, Dp, zeta_rot, rho0_rot, Dp_rot; /* FieldGains */
    double min_length;   /* shortest cable that is not singular [m] */
} cdpr_robot_t;

/* geometry.rotation_rpy */
static void rotation_rpy(const double *phi, double R[9]) {
    const double cr = cos(phi[0]), sr = sin(phi[0]), cp = cos(phi[1]), sp = sin(phi[1]);
    const double cy = cos(phi[2]), sy = sin(phi[2]);
    R[0] = cy * cp, R[1] = cy * sp * sr - sy * cr, R[2] = cy * sp * cr + sy * sr;
    R[3] = sy * cp, R[4] = sy * sp * sr + cy * cr, R[5] = sy * sp * cr - cy * sr;
    R[6] = -sp, R[7] = cp * sr, R[8] = cp * cr;
}

static void cross(const double *a, const double *b, double *c) {
    c[0] = a[1] * b[2] - a[2] * b[1];
    c[1] = a[2] * b[0] - a[0] * b[2];
    c[2] = a[0] * b[1] - a[1] * b[0];
}

static void mat3_vec(const double *M, const double *v, double *y) {
    for (int i = 0; i < 3; ++i) y[i] = M[3 * i] * v[0] + M[3 * i + 1] * v[1] + M[3 * i + 2] * v[2];
}

/* A^T(x) of eq. 3: column i is [v_i; (R p_i) x v_i], v_i = l_i / |l_i|, l_i = b_i - r - R p_i
 * (eqs. 1-2). Returns 1 + i for the shortest cable when it is shorter than min_length
 * (numpy's argmin), else 0. */
static int structure_matrix(const cdpr_robot_t *r, const double *x, double *AT) {
    const int m = r->m, d = r->dof == 6 ? 3 : 2;
    double R[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
    if (r->dof == 3) {
        const double c = cos(x[2]), s = sin(x[2]);
        R[0] = c, R[1] = -s, R[3] = s, R[4] = c; /* the planar rotation in the upper 2x2 */
    } else if (r->dof == 6) {
        rotation_rpy(x + 3, R);
    }
    int shortest = 0;
    double min_len = INFINITY;
    for (int i = 0; i < m; ++i) {
        const double *b = r->b + i * d, *p = r->p + i * d;
        double rp[3] = {0, 0, 0}, l[3] = {0, 0, 0};
        for (int k = 0; k < d; ++k) {
            for (int j = 0; j < d; ++j) rp[k] += R[3 * k + j] * p[j];
            l[k] = b[k] - x[k] - rp[k];
        }
        const double len = sqrt(l[0] * l[0] + l[1] * l[1] + l[2] * l[2]);
        if (len < min_len) min_len = len, shortest = i;
        double v[3] = {l[0] / len, l[1] / len, l[2] / len};
        for (int k = 0; k < d; ++k) AT[k * m + i] = v[k];
        if (r->dof == 3) {
            AT[2 * m + i] = rp[0] * v[1] - rp[1] * v[0];
        } else if (r->dof == 6) {
            double t[3];
            cross(rp, v, t);
            for (int k = 0; k < 3; ++k) AT[(3 + k) * m + i] = t[k];
        }
    }
    return min_len < r->min_length ? 1 + shortest : 0;
}

/* F_att of eq. 14 on k coordinates, added to out with factor sign. */
static void attractive_force(int k, const double *x, const double *goal, double zeta,
                             double rho0, double *out) {
    double e[3], rho2 = 0.0;
    for (int i = 0; i < k; ++i) e[i] = x[i] - goal[i], rho2 += e[i] * e[i];
    const double rho = sqrt(rho2);
    const double gain = rho <= rho0 ? zeta : rho0 * zeta / rho;
    for (int i = 0; i < k; ++i) out[i] = -gain * e[i];
}

/* wrench.gyroscopic_wrench: I (K_dot phi_dot) + (K phi_dot) x (I K phi_dot), I = R I_P R^T. */
static void gyroscopic_wrench(const cdpr_robot_t *r, const double *phi, const double *phid,
                              double *t) {
    double R[9], RI[9], I[9];
    rotation_rpy(phi, R);
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
            double s = 0.0;
            for (int k = 0; k < 3; ++k) s += R[3 * i + k] * r->inertia[3 * k + j];
            RI[3 * i + j] = s;
        }
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
            double s = 0.0;
            for (int k = 0; k < 3; ++k) s += RI[3 * i + k] * R[3 * j + k];
            I[3 * i + j] = s;
        }
    const double cp = cos(phi[1]), sp = sin(phi[1]), cy = cos(phi[2]), sy = sin(phi[2]);
    const double K[9] = {cy * cp, -sy, 0.0, sy * cp, cy, 0.0, -sp, 0.0, 1.0};
    const double dr = phid[0], dp = phid[1], dy = phid[2];
    const double kdot[3] = {(-sy * dy * cp - cy * sp * dp) * dr - cy * dy * dp,
                            (cy * dy * cp - sy * sp * dp) * dr - sy * dy * dp, -cp * dp * dr};
    double omega[3], Iw[3], Ik[3], c[3];
    mat3_vec(K, phid, omega);
    mat3_vec(I, omega, Iw);
    mat3_vec(I, kdot, Ik);
    cross(omega, Iw, c);
    for (int i = 0; i < 3; ++i) t[i] = Ik[i] + c[i];
}

/* w of eq. 15: w = w_E - w_C - (F_att + F_D), w_E gravity at the centre of gravity. */
static void desired_wrench(const cdpr_robot_t *r, const double *x, const double *xd, double *w) {
    const int d = r->dof == 6 ? 3 : 2;
    double f[3];
    attractive_force(d, x, r->x_goal, r->zeta, r->rho0, f);
    for (int k = 0; k < d; ++k) w[k] = r->mass * r->gravity[k] - (f[k] - r->Dp * xd[k]);
    if (r->dof == 3) {
        attractive_force(1, x + 2, r->x_goal + 2, r->zeta_rot, r->rho0_rot, f);
        w[2] = -(f[0] - r->Dp_rot * xd[2]);
    } else if (r->dof == 6) {
        double g[3];
        attractive_force(3, x + 3, r->x_goal + 3, r->zeta_rot, r->rho0_rot, f);
        gyroscopic_wrench(r, x + 3, xd + 3, g);
        for (int k = 0; k < 3; ++k) w[3 + k] = -(f[k] - r->Dp_rot * xd[3 + k]) - g[k];
    }
}

/*
 * A^T(x) into AT (n x m) and w(x, x_dot) into w (n): controller.controller_step before the
 * distribution. Returns WRENCH_OK, WRENCH_BAD_POSE (NaN/Inf in x) or 1 + i when cable i is
 * shorter than min_length (a singular pose; w is then left unset).
 */
int cdpr_wrench(const cdpr_robot_t *r, const double *x, const double *xd, double *AT, double *w) {
    const int size = r->dof;
    for (int k = 0; k < size; ++k)
        if (!isfinite(x[k])) return WRENCH_BAD_POSE;
    const int singular = structure_matrix(r, x, AT);
    if (singular) return singular;
    desired_wrench(r, x, xd, w);
    return WRENCH_OK;
}

/*
 * ---- The blend's WFW margin (issue #16): cdpr_core.transfer.wfw_margin, compiled ----
 * Separate from distribute.c on purpose: it runs after the kernel (cdpr_run) and reads the
 * same buffers. mu = kappa min_i delta_i [N], 1 - kappa = max_u |u^T e| / sum_i delta_i
 * |a_i^T u| over the normals u of every n-1 active columns of A^T (hyperplane shifting),
 * e = -w - A^T f_m. A pre-check skips the normals when the point of S nearest the box
 * centre (f_m + A^T+ e) is already inside the box shrunk by margin / min delta: mu is then
 * >= margin and reported as margin (the blend weight is 0 either way).
 */
#define MG_MAXN 6
#define MG_MAXM 20

typedef struct {
    int n, m_all, m;
    const double *AT_all; /* n x m_all */
    const double *w;      /* n */
    const int *idx;       /* m active cables */
    const double *lo, *hi;
    double margin; /* [N] the blend margin */
} cdpr_margin_t;

/* det of the k x k row-major M (destroyed), Gauss with partial pivoting. */
static double det_small(int k, double *M) {
    double det = 1.0;
    for (int c = 0; c < k; ++c) {
        int pr = c;
        for (int r = c + 1; r < k; ++r)
            if (fabs(M[r * k + c]) > fabs(M[pr * k + c])) pr = r;
        if (M[pr * k + c] == 0.0) return 0.0;
        if (pr != c) {
            for (int q = 0; q < k; ++q) {
                double t = M[c * k + q];
                M[c * k + q] = M[pr * k + q], M[pr * k + q] = t;
            }
            det = -det;
        }
        det *= M[c * k + c];
        for (int r = c + 1; r < k; ++r) {
            double f = M[r * k + c] / M[c * k + c];
            for (int q = c; q < k; ++q) M[r * k + q] -= f * M[c * k + q];
        }
    }
    return det;
}

/* Solve the n x n S y = e in place (Gauss, partial pivoting); 0 when singular. */
static int solve_small(int n, double *S, double *e) {
    for (int c = 0; c < n; ++c) {
        int pr = c;
        for (int r = c + 1; r < n; ++r)
            if (fabs(S[r * n + c]) > fabs(S[pr * n + c])) pr = r;
        if (!(fabs(S[pr * n + c]) > 0.0)) return 0;
        if (pr != c) {
            for (int q = 0; q < n; ++q) {
                double t = S[c * n + q];
                S[c * n + q] = S[pr * n + q], S[pr * n + q] = t;
            }
            double t = e[c];
            e[c] = e[pr], e[pr] = t;
        }
        for (int r = c + 1; r < n; ++r) {
            double f = S[r * n + c] / S[c * n + c];
            for (int q = c; q < n; ++q) S[r * n + q] -= f * S[c * n + q];
            e[r] -= f * e[c];
        }
    }
    for (int c = n - 1; c >= 0; --c) {
        double s = e[c];
        for (int q = c + 1; q < n; ++q) s -= S[c * n + q] * e[q];
        e[c] = s / S[c * n + c];
    }
    return 1;
}

/* mu [N] (see above); -INFINITY when A^T has no facet normal (rank < n) or bad sizes. */
double cdpr_wfw_margin(const cdpr_margin_t *P) {
    const int n = P->n, m = P->m, k = n - 1;
    if (n < 1 || n > MG_MAXN || m < 1 || m > MG_MAXM || m > P->m_all || m < k) return -INFINITY;
    double A[MG_MAXN * MG_MAXM], half[MG_MAXM], e[MG_MAXN], hmin = INFINITY;
    for (int c = 0; c < m; ++c) {
        half[c] = 0.5 * (P->hi[c] - P->lo[c]);
        hmin = half[c] < hmin ? half[c] : hmin;
    }
    for (int r = 0; r < n; ++r) {
        double s = -P->w[r];
        for (int c = 0; c < m; ++c) {
            A[r * m + c] = P->AT_all[r * P->m_all + P->idx[c]];
            s -= A[r * m + c] * 0.5 * (P->lo[c] + P->hi[c]);
        }
        e[r] = s;
    }
    /* pre-check: d = A^T+ e, the nearest point of S to the centre is f_m + d */
    double S[MG_MAXN * MG_MAXN], y[MG_MAXN];
    for (int i = 0; i < n; ++i) {
        y[i] = e[i];
        for (int j = 0; j < n; ++j) {
            double s = 0.0;
            for (int c = 0; c < m; ++c) s += A[i * m + c] * A[j * m + c];
            S[i * n + j] = s;
        }
    }
    if (P->margin > 0.0 && P->margin < hmin && solve_small(n, S, y)) {
        const double room = 1.0 - P->margin / hmin;
        int inside = 1;
        for (int c = 0; c < m && inside; ++c) {
            double d = 0.0;
            for (int r = 0; r < n; ++r) d += A[r * m + c] * y[r];
            if (!(fabs(d) <= room * half[c])) inside = 0;
        }
        if (inside) return P->margin;
    }
    int sub[MG_MAXN];
    for (int j = 0; j < k; ++j) sub[j] = j;
    double rho = -1.0;
    for (;;) {
        double u[MG_MAXN];
        if (n == 1) {
            u[0] = 1.0;
        } else {
            for (int q = 0; q < n; ++q) { /* (-1)^q det(M without row q), M[r][j] = A[r][sub[j]] */
                double Mq[(MG_MAXN - 1) * (MG_MAXN - 1)];
                for (int r = 0, rr = 0; r < n; ++r) {
                    if (r == q) continue;
                    for (int j = 0; j < k; ++j) Mq[rr * k + j] = A[r * m + sub[j]];
                    ++rr;
                }
                const double dq = det_small(k, Mq);
                u[q] = (q & 1) ? -dq : dq;
            }
        }
        double den = 0.0, num = 0.0;
        for (int c = 0; c < m; ++c) {
            double s = 0.0;
            for (int r = 0; r < n; ++r) s += u[r] * A[r * m + c];
            den += half[c] * fabs(s);
        }
        for (int r = 0; r < n; ++r) num += u[r] * e[r];
        if (den > 0.0 && isfinite(den)) {
            const double ratio = fabs(num) / den;
            rho = ratio > rho ? ratio : rho;
        }
        /* next (n-1)-subset of 0..m-1 in lexicographic order */
        int j = k - 1;
        while (j >= 0 && sub[j] == m - k + j) --j;
        if (j < 0) break;
        ++sub[j];
        for (int q = j + 1; q < k; ++q) sub[q] = sub[q - 1] + 1;
    }
    if (rho < 0.0) return -INFINITY;
    return (1.0 - rho) * hmin;
}
