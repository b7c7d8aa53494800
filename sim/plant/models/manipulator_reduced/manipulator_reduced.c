/*
 * The 3P-S-S/S manipulator as three coordinates: the platform's rotation about its central
 * joint. Every other position follows from it: slider i sits where leg i's fixed length puts
 * it (inverse kinematics, closed form), each link is the segment between its two ball joints.
 * The parameters are the full MJCF model's (sim.plant.reduced reads them from it); the per-step
 * arithmetic follows MuJoCo's implicitfast step on the full model: the coil current advanced
 * exactly over the substep (dcmotor, actearly), Coulomb friction and the end stops as the same
 * soft constraints (solref/solimp, regularised by the full model's invweight0), solved to
 * convergence by Newton's method as MuJoCo's Newton solver does, then the velocity update with the damping and back-EMF derivative implicit.
 * Derivation and the checks against the full model: README.md beside this file.
 *
 * Compile without contraction (-ffp-contract=off): the loop's trace hashes assume the same
 * IEEE operations on every machine.
 */
#include <math.h>

#define NLEG 3
#define NROW (2 * NLEG)
/* One simulation's state: platform quaternion (w, x, y, z; world from platform), its angular
 * velocity (world frame, rad/s), the coil currents (A). */
#define NSTATE 10

typedef struct {
    double dt_s;                 /* substep */
    double p_m[NLEG][3];         /* upper ball joints, platform frame */
    double s_m[NLEG][3];         /* lower ball joints at the stroke centre, world frame */
    double link_sq_m2;           /* link length squared */
    double inertia_kg_m2[3];     /* platform principal moments, platform frame */
    double mass_a_kg;            /* at each slider's ball joint: slider + the link's share */
    double mass_b_kg;            /* at each platform ball joint: the link's share */
    double mass_c_kg;            /* at each link's centre: the link's share */
    double gravity_m_s2;         /* along -z */
    double damping_n_s_per_m;    /* viscous friction of a slider */
    double frictionloss_n;       /* Coulomb friction of a slider */
    double range_m[2];           /* slider end stops */
    double motorconst;           /* coil: N/A = V s/m */
    double resistance_ohm;
    double decay;                /* exp(-dt / (L / R)) */
    double supply_volts;
    double friction_b, friction_r;          /* friction rows: aref = -b v, regulariser */
    double limit_b, limit_k, limit_imp, limit_r;  /* limit rows: aref = -b v - k imp dist */
    int iterations;              /* most Newton iterations of the constraint solve */
} rp_params;

static void cross(const double a[3], const double b[3], double out[3]) {
    out[0] = a[1] * b[2] - a[2] * b[1];
    out[1] = a[2] * b[0] - a[0] * b[2];
    out[2] = a[0] * b[1] - a[1] * b[0];
}

static double dot(const double a[3], const double b[3]) {
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

static void quat2mat(const double q[4], double m[9]) {
    double w = q[0], x = q[1], y = q[2], z = q[3];
    m[0] = 1 - 2 * (y * y + z * z); m[1] = 2 * (x * y - w * z);     m[2] = 2 * (x * z + w * y);
    m[3] = 2 * (x * y + w * z);     m[4] = 1 - 2 * (x * x + z * z); m[5] = 2 * (y * z - w * x);
    m[6] = 2 * (x * z - w * y);     m[7] = 2 * (y * z + w * x);     m[8] = 1 - 2 * (x * x + y * y);
}

/* Inverse of a symmetric positive definite 3x3 matrix (cofactors). */
static void inv3(const double a[9], double out[9]) {
    double c00 = a[4] * a[8] - a[5] * a[7], c01 = a[5] * a[6] - a[3] * a[8];
    double c02 = a[3] * a[7] - a[4] * a[6];
    double det = a[0] * c00 + a[1] * c01 + a[2] * c02;
    double s = 1.0 / det;
    out[0] = c00 * s; out[1] = (a[2] * a[7] - a[1] * a[8]) * s;
    out[2] = (a[1] * a[5] - a[2] * a[4]) * s;
    out[3] = c01 * s; out[4] = (a[0] * a[8] - a[2] * a[6]) * s;
    out[5] = (a[2] * a[3] - a[0] * a[5]) * s;
    out[6] = c02 * s; out[7] = (a[1] * a[6] - a[0] * a[7]) * s;
    out[8] = (a[0] * a[4] - a[1] * a[3]) * s;
}

static void matvec(const double a[9], const double v[3], double out[3]) {
    out[0] = a[0] * v[0] + a[1] * v[1] + a[2] * v[2];
    out[1] = a[3] * v[0] + a[4] * v[1] + a[5] * v[2];
    out[2] = a[6] * v[0] + a[7] * v[1] + a[8] * v[2];
}

/* Leg kinematics at rotation m: slider positions q, Jacobian rows (q_dot = jac . omega),
 * platform points r = m p and link vectors l = r - s - q e_z. */
static void legs(const rp_params *p, const double m[9], double q[NLEG], double jac[NLEG][3],
                 double r[NLEG][3], double l[NLEG][3]) {
    for (int i = 0; i < NLEG; i++) {
        matvec(m, p->p_m[i], r[i]);
        double hx = r[i][0] - p->s_m[i][0], hy = r[i][1] - p->s_m[i][1];
        double drop = sqrt(p->link_sq_m2 - hx * hx - hy * hy);
        q[i] = r[i][2] - drop - p->s_m[i][2];
        l[i][0] = hx; l[i][1] = hy; l[i][2] = drop;
        cross(r[i], l[i], jac[i]);
        for (int k = 0; k < 3; k++) jac[i][k] /= drop;
    }
}

/* m += mass * g^T g; rhs += g^T (force - mass * h), for a point with velocity g omega and
 * acceleration g omega_dot + h. */
static void add_point(double mm[9], double rhs[3], const double g[9], double mass,
                      const double force[3], const double h[3]) {
    double f[3];
    for (int k = 0; k < 3; k++) f[k] = force[k] - mass * h[k];
    for (int a = 0; a < 3; a++) {
        for (int b = 0; b < 3; b++) {
            mm[3 * a + b] += mass * (g[a] * g[b] + g[3 + a] * g[3 + b] + g[6 + a] * g[6 + b]);
        }
        rhs[a] += g[a] * f[0] + g[3 + a] * f[1] + g[6 + a] * f[2];
    }
}

/* A constraint row's force at residual x = J a - aref: -x / R between its bounds
 * (friction: [-mu, mu]; end stop: [0, inf)). */
static double row_force(double x, double reg, double lo, double hi) {
    double f = -x / reg;
    return f < lo ? lo : f > hi ? hi : f;
}

/* MuJoCo's constraint problem, solved as its Newton solver does: the acceleration a that
 * minimises 1/2 (a - a0)^T M (a - a0) + sum_r s_r(J_r a - aref_r), each row's cost s_r the
 * soft constraint's (quadratic 1/(2R) x^2 where its force -x/R is within bounds, linear
 * beyond), with an exact line search along each Newton direction. Strictly convex: one
 * minimiser, whatever the method that reaches it. Returns a and the rows' forces. */
static void solve(const rp_params *p, const double mm[9], const double a0[3], int n,
                  double jr[][3], const double *aref, const double *reg, const double *lo,
                  const double *hi, double a[3], double *f) {
    for (int k = 0; k < 3; k++) a[k] = a0[k];
    for (int it = 0; it < p->iterations && n > 0; it++) {
        double x[NROW], grad[3], h[9], da[3], hinv[9], diff[3], mdiff[3];
        for (int k = 0; k < 3; k++) diff[k] = a[k] - a0[k];
        matvec(mm, diff, mdiff);
        for (int k = 0; k < 3; k++) grad[k] = mdiff[k];
        for (int k = 0; k < 9; k++) h[k] = mm[k];
        for (int s = 0; s < n; s++) {
            x[s] = dot(jr[s], a) - aref[s];
            double fs = row_force(x[s], reg[s], lo[s], hi[s]);
            for (int k = 0; k < 3; k++) grad[k] -= jr[s][k] * fs;
            if (fs > lo[s] && fs < hi[s]) {
                for (int u = 0; u < 3; u++)
                    for (int v = 0; v < 3; v++) h[3 * u + v] += jr[s][u] * jr[s][v] / reg[s];
            }
        }
        inv3(h, hinv);
        matvec(hinv, grad, da);
        for (int k = 0; k < 3; k++) da[k] = -da[k];
        /* Exact line search: phi'(t) = da^T M (diff + t da) + sum_r y_r s_r'(x_r + t y_r) is
         * piecewise linear and increasing; find its zero between the rows' breakpoints. */
        double mda[3], y[NROW], c0, c1;
        matvec(mm, da, mda);
        c0 = dot(da, mdiff);
        c1 = dot(da, mda);
        for (int s = 0; s < n; s++) y[s] = dot(jr[s], da);
        double bps[2 * NROW], t = 0.0, t0 = 0.0;
        int nb = 0;
        for (int s = 0; s < n; s++) {
            if (y[s] == 0.0) continue;
            double edges[2] = {-hi[s] * reg[s], -lo[s] * reg[s]};
            for (int e = 0; e < 2; e++) {
                double tb = (edges[e] - x[s]) / y[s];
                if (isfinite(edges[e]) && tb > 0.0) {
                    int j = nb++;
                    for (; j > 0 && bps[j - 1] > tb; j--) bps[j] = bps[j - 1];
                    bps[j] = tb;
                }
            }
        }
        for (int j = 0; j <= nb; j++) {
            /* On [t0, t1] every row keeps one zone (the one at the midpoint): phi' is
             * c_a + t c_b there; its zero in the segment is the minimum. */
            double t1 = j < nb ? bps[j] : INFINITY;
            double tm = j < nb ? 0.5 * (t0 + t1) : t0 + 1.0;
            double ca = c0, cb = c1;
            for (int s = 0; s < n; s++) {
                double fs = row_force(x[s] + tm * y[s], reg[s], lo[s], hi[s]);
                if (fs > lo[s] && fs < hi[s]) {
                    ca += y[s] * x[s] / reg[s];
                    cb += y[s] * y[s] / reg[s];
                } else {
                    ca -= y[s] * fs;
                }
            }
            double tz = -ca / cb;
            if (tz <= t1) {
                t = tz > t0 ? tz : t0;
                break;
            }
            t0 = t1;
        }
        double step = 0.0, size = 0.0;
        for (int k = 0; k < 3; k++) {
            a[k] += t * da[k];
            step += fabs(t * da[k]);
            size += fabs(a[k]);
        }
        if (step <= 1e-15 * (1.0 + size)) break;
    }
    for (int s = 0; s < n; s++)
        f[s] = row_force(dot(jr[s], a) - aref[s], reg[s], lo[s], hi[s]);
}

static void substep(const rp_params *p, double *x, const double ctrl[NLEG]) {
    double *quat = x, *w = x + 4, *cur = x + 7;
    double m[9], q[NLEG], jac[NLEG][3], r[NLEG][3], l[NLEG][3];
    quat2mat(quat, m);
    legs(p, m, q, jac, r, l);

    /* Platform: world inertia m diag(I) m^T, gyroscopic w x (I w). */
    double mm[9], rhs[3], iw[3], tmp[3];
    for (int a = 0; a < 3; a++) {
        for (int b = 0; b < 3; b++) {
            double s = 0.0;
            for (int k = 0; k < 3; k++) s += m[3 * a + k] * p->inertia_kg_m2[k] * m[3 * b + k];
            mm[3 * a + b] = s;
        }
    }
    matvec(mm, w, iw);
    cross(w, iw, tmp);
    for (int k = 0; k < 3; k++) rhs[k] = -tmp[k];

    double qdot[NLEG], inext[NLEG], dsum = 0.0, dmat[9] = {0};
    for (int i = 0; i < NLEG; i++) {
        qdot[i] = dot(jac[i], w);
        /* Coil: current advanced exactly over the substep with the slider velocity held. */
        double v = ctrl[i];
        v = v < -p->supply_volts ? -p->supply_volts : v > p->supply_volts ? p->supply_volts : v;
        double steady = (v - p->motorconst * qdot[i]) / p->resistance_ohm;
        inext[i] = steady + (cur[i] - steady) * p->decay;
        double coil_n = p->motorconst * inext[i];

        /* Velocity-product accelerations at omega_dot = 0: the platform point's w x (w x r),
         * the slider's from d2/dt2 |l|^2 = 0, the link centre's their mean. */
        double rdot[3], kappa[3], ldot[3];
        cross(w, r[i], rdot);
        cross(w, rdot, kappa);
        ldot[0] = rdot[0]; ldot[1] = rdot[1]; ldot[2] = rdot[2] - qdot[i];
        double h_a = (dot(ldot, ldot) + dot(kappa, l[i])) / l[i][2];
        double ha[3] = {0.0, 0.0, h_a}, hc[3];
        for (int k = 0; k < 3; k++) hc[k] = 0.5 * (ha[k] + kappa[k]);

        /* Velocity maps: slider point e_z jac, platform point -[r]x, link centre the mean. */
        double ga[9] = {0, 0, 0, 0, 0, 0, jac[i][0], jac[i][1], jac[i][2]};
        double gb[9] = {0, r[i][2], -r[i][1], -r[i][2], 0, r[i][0], r[i][1], -r[i][0], 0};
        double gc[9];
        for (int k = 0; k < 9; k++) gc[k] = 0.5 * (ga[k] + gb[k]);
        double fa[3] = {0.0, 0.0,
                        coil_n - p->damping_n_s_per_m * qdot[i] - p->mass_a_kg * p->gravity_m_s2};
        double fb[3] = {0.0, 0.0, -p->mass_b_kg * p->gravity_m_s2};
        double fc[3] = {0.0, 0.0, -p->mass_c_kg * p->gravity_m_s2};
        add_point(mm, rhs, ga, p->mass_a_kg, fa, ha);
        add_point(mm, rhs, gb, p->mass_b_kg, fb, kappa);
        add_point(mm, rhs, gc, p->mass_c_kg, fc, hc);

        /* implicitfast's velocity derivative of the smooth force: damping and back-EMF. */
        dsum = p->damping_n_s_per_m
               + p->motorconst * p->motorconst / p->resistance_ohm * (1.0 - p->decay);
        for (int a = 0; a < 3; a++)
            for (int b = 0; b < 3; b++) dmat[3 * a + b] -= dsum * jac[i][a] * jac[i][b];
    }

    /* Constraint rows: each slider's friction, its end stop when past it. */
    double jr[NROW][3], aref[NROW], reg[NROW], lo[NROW], hi[NROW];
    int n = 0;
    for (int i = 0; i < NLEG; i++) {
        for (int k = 0; k < 3; k++) jr[n][k] = jac[i][k];
        aref[n] = -p->friction_b * qdot[i];
        reg[n] = p->friction_r;
        lo[n] = -p->frictionloss_n; hi[n] = p->frictionloss_n;
        n++;
    }
    for (int i = 0; i < NLEG; i++) {
        double dist[2] = {q[i] - p->range_m[0], p->range_m[1] - q[i]};
        for (int side = 0; side < 2; side++) {
            if (!(dist[side] < 0.0)) continue;
            double sign = side == 0 ? 1.0 : -1.0;
            for (int k = 0; k < 3; k++) jr[n][k] = sign * jac[i][k];
            aref[n] = -p->limit_b * sign * qdot[i] - p->limit_k * p->limit_imp * dist[side];
            reg[n] = p->limit_r;
            lo[n] = 0.0; hi[n] = INFINITY;
            n++;
        }
    }
    double a0[3], acc0[3], f[NROW];
    double minv[9];
    inv3(mm, minv);
    matvec(minv, rhs, a0);
    solve(p, mm, a0, n, jr, aref, reg, lo, hi, acc0, f);
    for (int s = 0; s < n; s++)
        for (int k = 0; k < 3; k++) rhs[k] += jr[s][k] * f[s];

    /* Velocity update with (M - dt D), then the rotation by omega dt (world frame). */
    double mi[9], mid[9], acc[3];
    for (int k = 0; k < 9; k++) mid[k] = mm[k] - p->dt_s * dmat[k];
    inv3(mid, mi);
    matvec(mi, rhs, acc);
    for (int k = 0; k < 3; k++) w[k] += p->dt_s * acc[k];
    double speed = sqrt(dot(w, w));
    if (speed > 0.0) {
        double half = 0.5 * speed * p->dt_s, s = sin(half) / speed;
        double dq[4] = {cos(half), w[0] * s, w[1] * s, w[2] * s};
        double q0 = quat[0], q1 = quat[1], q2 = quat[2], q3 = quat[3];
        quat[0] = dq[0] * q0 - dq[1] * q1 - dq[2] * q2 - dq[3] * q3;
        quat[1] = dq[0] * q1 + dq[1] * q0 + dq[2] * q3 - dq[3] * q2;
        quat[2] = dq[0] * q2 - dq[1] * q3 + dq[2] * q0 + dq[3] * q1;
        quat[3] = dq[0] * q3 + dq[1] * q2 - dq[2] * q1 + dq[3] * q0;
        double norm = sqrt(quat[0] * quat[0] + quat[1] * quat[1] + quat[2] * quat[2]
                           + quat[3] * quat[3]);
        for (int k = 0; k < 4; k++) quat[k] /= norm;
    }
    for (int i = 0; i < NLEG; i++) cur[i] = inext[i];
}

/* Slider positions (m) and velocities (m/s) of nsim states. */
void rp_sliders(const rp_params *p, int nsim, const double *state, double *q_m,
                double *qdot_m_s) {
    for (int j = 0; j < nsim; j++) {
        const double *x = state + NSTATE * j;
        double m[9], jac[NLEG][3], r[NLEG][3], l[NLEG][3];
        quat2mat(x, m);
        legs(p, m, q_m + NLEG * j, jac, r, l);
        for (int i = 0; i < NLEG; i++) qdot_m_s[NLEG * j + i] = dot(jac[i], x + 4);
    }
}

/* One tick of nsim simulations: ngroups groups of nsteps[g] substeps, group g holding the
 * voltages ctrl[g][sim][leg]; then the slider positions and velocities. */
void rp_tick(const rp_params *p, int nsim, double *state, int ngroups, const int *nsteps,
             const double *ctrl, double *q_m, double *qdot_m_s) {
    for (int j = 0; j < nsim; j++) {
        double *x = state + NSTATE * j;
        for (int g = 0; g < ngroups; g++) {
            const double *c = ctrl + NLEG * (g * nsim + j);
            for (int k = 0; k < nsteps[g]; k++) substep(p, x, c);
        }
    }
    rp_sliders(p, nsim, state, q_m, qdot_m_s);
}
