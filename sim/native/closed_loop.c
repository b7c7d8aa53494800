/* The single closed loop in native code: a verilated core and a plant stepped per tick, with
 * the loop's glue (the core's voltages in volts, the input delay's mix, the sensor lag, the
 * noise, the rounding and clamping) as the Python loop does it, operation for operation.
 *
 * Nothing here is linked against the core or the plant: sim/native/closed_loop.py passes the
 * addresses of the functions it calls (the harness's adrc_step, MuJoCo's mj_step on the
 * mjModel / mjData the Python plant built, or the reduced model's rp_tick) and of the arrays
 * they read and write (the plant's own buffers), so the state after a block of ticks is the
 * Python plant's as if it had stepped itself. The noise comes in as an array drawn by NumPy
 * exactly as the Python plant draws it.
 *
 * The order of every floating-point operation is the Python loop's (sim/loop.py,
 * sim/plant/plant.py): compile without contraction (-ffp-contract=off) and without fast-math,
 * or the trace hashes differ.
 */
#define _POSIX_C_SOURCE 199309L  /* clock_gettime under -std=c99 */
#include <math.h>
#include <stdint.h>
#include <time.h>

#define MAX_CHANNELS 16
#define MAX_GROUPS 64

typedef int64_t (*core_step_fn)(void *core, const uint32_t *sensors, int start,
                                const uint32_t *targets, int64_t *out, int64_t max_cycles);
typedef void (*mj_step_fn)(const void *model, void *data);
typedef void (*rp_tick_fn)(const void *params, int nsim, double *state, int ngroups,
                           const int *nsteps, const double *ctrl, double *q_m,
                           double *qdot_m_s);

enum { PLANT_MUJOCO = 0, PLANT_REDUCED = 1 };
enum { NL_OK = 0, NL_NO_VALID = 1, NL_NOT_FINITE = 2, NL_NAN_READING = 3 };

/* Field for field the ctypes Structure of closed_loop.py. */
typedef struct {
    int32_t n;                   /* channels */
    int32_t n_out;               /* outputs per tick: 5 n + 1 */
    /* the core */
    core_step_fn core_step;
    void *core;
    int64_t max_cycles;
    double scale_u;              /* u's divisor to volts */
    const int32_t *start_index;  /* per tick: the maneuver started there, or -1 */
    const uint32_t *targets;     /* (maneuvers, n) */
    /* the plant */
    int32_t kind;
    int32_t ngroups;             /* substep groups of the input delay; 0: no delay */
    const int32_t *group_steps;  /* (ngroups,) */
    const double *group_weights; /* (ngroups,): the held voltages' weight */
    int32_t substeps;            /* without a delay */
    double supply_volts;
    double *held;                /* (n,) the voltages the coils hold over the delay */
    const double *qpos;          /* the sliders' positions, m, every qpos_stride doubles */
    int64_t qpos_stride;
    mj_step_fn mj_step;
    const void *mj_model;
    void *mj_data;
    double *mj_ctrl;             /* (n,) mjData.ctrl */
    const double *site_xpos;     /* mjData.site_xpos, flat */
    int32_t nloops;
    const int32_t *loop_offsets; /* (nloops, 2): tip and platform offsets into site_xpos */
    double *worst_violation_sq;
    rp_tick_fn rp_tick;
    const void *rp_params;
    double *rp_state;
    const int32_t *rp_nsteps;    /* (max(ngroups, 1),) */
    double *rp_ctrl;             /* (max(ngroups, 1), n) */
    double *rp_qpos, *rp_qvel;
    /* the sensor */
    double lag_a, lag_y_per_m, lag_r_per_m, counts_per_m;
    double *lag_r;               /* (n,) */
    double *lagged;              /* (n,) */
    const double *noise;         /* (ticks, n): the reading after tick k's step, centre added */
    uint32_t *sensors;           /* (n,) the next tick's readings */
    /* the record */
    int64_t *outs;               /* (ticks, n_out) */
    int64_t *meas;               /* (ticks, n) */
    double *true_counts;         /* (ticks, n) */
    /* status */
    int64_t error_tick;
    double wall_plant_s;
} nl_loop;

static double now_s(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static int has_zero(const double *v, int n) {
    for (int i = 0; i < n; i++)
        if (v[i] == 0.0) return 1;
    return 0;
}

/* The voltages of delay group g: Plant._delayed, its three cases in its order. */
static const double *group_volts(const nl_loop *L, int g, const double *fresh, double *mix) {
    const double w = L->group_weights[g];
    const int n = L->n;
    if (w == 0.0 && !has_zero(fresh, n)) return fresh;
    if (w == 1.0 && !has_zero(L->held, n)) return L->held;
    for (int i = 0; i < n; i++) mix[i] = w * L->held[i] + (1.0 - w) * fresh[i];
    return mix;
}

static void plant_step(nl_loop *L, const double *volts) {
    const int n = L->n;
    double fresh[MAX_CHANNELS], mix[MAX_GROUPS][MAX_CHANNELS];
    if (L->ngroups > 0) {
        /* The previous tick's voltages over the delay, clamped to the supply first. */
        const double lim = L->supply_volts;
        for (int i = 0; i < n; i++) {
            const double v = volts[i];
            fresh[i] = v < -lim ? -lim : v > lim ? lim : v;
        }
    }
    if (L->kind == PLANT_MUJOCO) {
        if (L->ngroups == 0) {
            for (int i = 0; i < n; i++) L->mj_ctrl[i] = volts[i];
            for (int s = 0; s < L->substeps; s++) L->mj_step(L->mj_model, L->mj_data);
        } else {
            for (int g = 0; g < L->ngroups; g++) {
                const double *v = group_volts(L, g, fresh, mix[g]);
                for (int i = 0; i < n; i++) L->mj_ctrl[i] = v[i];
                for (int s = 0; s < L->group_steps[g]; s++) L->mj_step(L->mj_model, L->mj_data);
            }
        }
        if (L->nloops > 0) {
            /* Plant._violation_sq: the worst loop, from the last substep's kinematics. */
            const double *x = L->site_xpos;
            double worst = 0.0;
            for (int j = 0; j < L->nloops; j++) {
                const int t = L->loop_offsets[2 * j], p = L->loop_offsets[2 * j + 1];
                const double d = pow(x[t] - x[p], 2.0) + pow(x[t + 1] - x[p + 1], 2.0)
                                 + pow(x[t + 2] - x[p + 2], 2.0);
                if (j == 0 || d > worst) worst = d;
            }
            if (worst > *L->worst_violation_sq) *L->worst_violation_sq = worst;
        }
    } else {
        if (L->ngroups == 0) {
            for (int i = 0; i < n; i++) L->rp_ctrl[i] = volts[i];
        } else {
            for (int g = 0; g < L->ngroups; g++) {
                const double *v = group_volts(L, g, fresh, mix[g]);
                for (int i = 0; i < n; i++) L->rp_ctrl[g * n + i] = v[i];
            }
        }
        L->rp_tick(L->rp_params, 1, L->rp_state, L->ngroups > 0 ? L->ngroups : 1, L->rp_nsteps,
                   L->rp_ctrl, L->rp_qpos, L->rp_qvel);
    }
    if (L->ngroups > 0)
        for (int i = 0; i < n; i++) L->held[i] = fresh[i];
}

/* Ticks [k0, k1) of the loop. Returns NL_OK, or an error code with error_tick set. */
int nl_run(nl_loop *L, int64_t k0, int64_t k1) {
    const int n = L->n;
    static const uint32_t no_targets[MAX_CHANNELS] = {0};
    if (n < 1 || n > MAX_CHANNELS || L->ngroups > MAX_GROUPS) return -1;
    for (int64_t k = k0; k < k1; k++) {
        /* LockstepLoop: the start request, the core's tick, the record. */
        const int32_t m = L->start_index[k];
        int64_t *out = L->outs + k * L->n_out;
        for (int i = 0; i < n; i++) L->meas[k * n + i] = L->sensors[i];
        if (L->core_step(L->core, L->sensors, m >= 0, m >= 0 ? L->targets + m * n : no_targets,
                         out, L->max_cycles) < 0) {
            L->error_tick = k;
            return NL_NO_VALID;
        }
        for (int i = 0; i < n; i++)
            L->true_counts[k * n + i] = 32768.0 + L->counts_per_m * L->qpos[i * L->qpos_stride];
        double volts[MAX_CHANNELS], total = 0.0;
        for (int i = 0; i < n; i++) {
            volts[i] = (double)out[i] / L->scale_u;
            total += fabs(volts[i]);
        }
        if (!(total < 1e10)) {
            L->error_tick = k;
            return NL_NOT_FINITE;
        }
        const double t0 = now_s();
        plant_step(L, volts);
        L->wall_plant_s += now_s() - t0;
        /* Plant._sense: the lag advanced to the new positions, the noise, round half to
         * even (Python's round(), rint in the default rounding mode), the clamp. */
        const double *noise = L->noise + k * n;
        for (int i = 0; i < n; i++) {
            const double q = L->qpos[i * L->qpos_stride], r = L->lag_r[i];
            L->lagged[i] = r + L->lag_y_per_m * q;
            L->lag_r[i] = L->lag_a * r + L->lag_r_per_m * q;
            const double y = L->lagged[i] + noise[i];
            if (isnan(y)) {
                L->error_tick = k;
                return NL_NAN_READING;
            }
            const double c = rint(y);
            L->sensors[i] = c < 0.0 ? 0u : c > 65535.0 ? 65535u : (uint32_t)c;
        }
    }
    return NL_OK;
}

/* The core alone, natively: n_ticks ticks with fixed sensors, a start at start_tick; the
 * bench's measure of the loop's irreducible controller part. Returns 0 or -(k + 1). */
int64_t nl_core_only(core_step_fn core_step, void *core, const uint32_t *sensors,
                     int64_t n_ticks, int64_t start_tick, const uint32_t *targets, int64_t *out,
                     int64_t max_cycles) {
    for (int64_t k = 0; k < n_ticks; k++) {
        if (core_step(core, sensors, k == start_tick, targets, out, max_cycles) < 0)
            return -(k + 1);
    }
    return 0;
}
