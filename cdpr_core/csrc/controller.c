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
