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

static void clamp_to_supply(double *out, const double *volts, int n, double lim) {
    for (int i = 0; i < n; i++) {
        const double v = volts[i];
        out[i] = v < -lim ? -lim : v > lim ? lim : v;
    }
}

static void plant_step(nl_loop *L, const double *volts) {
    const int n = L->n;
    double fresh[MAX_CHANNELS], mix[MAX_GROUPS][MAX_CHANNELS];
    /* The previous tick's voltages over the delay, clamped to the supply first. */
    if (L->ngroups > 0) clamp_to_supply(fresh, volts, n, L->supply_volts);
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

/* ---- the batched loop: N trials of one plant, N cores stepped in one call ---------------- */

typedef int64_t (*core_step_many_fn)(void *const *handles, int n, const uint32_t *sensors,
                                     const int32_t *starts, const uint32_t *targets,
                                     int64_t *out, int64_t max_cycles);
typedef void (*mj_state_fn)(const void *model, void *data, double *state, int sig);

/* Field for field the ctypes Structure of closed_loop.py. */
typedef struct {
    int32_t n, n_out, nsim;
    core_step_many_fn core_step_many;
    void *const *cores;
    int64_t max_cycles;
    double scale_u;
    const int32_t *start_index;  /* (ticks, nsim): the trial's maneuver started there, or -1 */
    const uint32_t *targets;     /* (maneuvers, n) */
    int32_t *starts;             /* (nsim,) scratch: the start flags of a tick */
    uint32_t *start_targets;     /* (nsim, n) scratch */
    int32_t kind, ngroups;
    const int32_t *group_steps;
    const double *group_weights;
    int32_t substeps;
    double supply_volts;
    double *held;                /* (nsim, n) */
    /* MuJoCo: one mjData per trial, loaded from the batch's state rows and saved back */
    mj_step_fn mj_step;
    mj_state_fn mj_set_state, mj_get_state;
    int32_t state_sig;
    const void *mj_model;
    void *const *mj_data;        /* (nsim,) */
    double *const *mj_ctrl;      /* (nsim,) each data's ctrl */
    const double *const *mj_qpos;        /* (nsim,) each data's qpos */
    const double *const *mj_site_xpos;   /* (nsim,) each data's site_xpos */
    const int32_t *slider_qpos;  /* (n,) qpos indices of the sliders */
    int32_t nloops;
    const int32_t *loop_offsets;
    double *worst_violation_sq;  /* (nsim,) */
    /* the reduced model */
    rp_tick_fn rp_tick;
    const void *rp_params;
    double *rp_state;
    const int32_t *rp_nsteps;
    double *rp_ctrl;             /* (max(ngroups, 1), nsim, n) */
    double *rp_qpos, *rp_qvel;   /* (nsim, n) */
    /* the sensor */
    double lag_a, lag_y_per_m, lag_r_per_m, counts_per_m;
    double *lag_r, *lagged;      /* (nsim, n) */
    const double *noise;         /* (ticks, nsim, n) */
    uint32_t *sensors;           /* (nsim, n) */
    /* the record */
    int64_t *outs;               /* (ticks, nsim, n_out) */
    int64_t *meas;               /* (ticks, nsim, n) */
    double *true_counts;         /* (ticks, nsim, n) */
    int64_t error_tick;
    int32_t error_trial;
    double wall_controller_s, wall_plant_s, wall_sensor_s;
} nl_batch;

static double slider_of(const nl_batch *B, int j, int i) {
    return B->kind == PLANT_MUJOCO ? B->mj_qpos[j][B->slider_qpos[i]]
                                   : B->rp_qpos[j * B->n + i];
}

/* One tick of trial j's mechanics (the per-trial Plant.step's, see plant_step). */
static void batch_plant_step(nl_batch *B, int j, const double *volts) {
    const int n = B->n;
    double fresh[MAX_CHANNELS], mix[MAX_GROUPS][MAX_CHANNELS];
    double *held = B->held + j * n;
    nl_loop one = {0};           /* the delay's mix of the single loop, on this trial's row */
    one.n = n;
    one.group_weights = B->group_weights;
    one.held = held;
    if (B->ngroups > 0) clamp_to_supply(fresh, volts, n, B->supply_volts);
    if (B->kind == PLANT_MUJOCO) {
        double *ctrl = B->mj_ctrl[j];
        void *d = B->mj_data[j];
        if (B->ngroups == 0) {
            for (int i = 0; i < n; i++) ctrl[i] = volts[i];
            for (int s = 0; s < B->substeps; s++) B->mj_step(B->mj_model, d);
        } else {
            for (int g = 0; g < B->ngroups; g++) {
                const double *v = group_volts(&one, g, fresh, mix[g]);
                for (int i = 0; i < n; i++) ctrl[i] = v[i];
                for (int s = 0; s < B->group_steps[g]; s++) B->mj_step(B->mj_model, d);
            }
        }
    } else {
        const int rows = B->ngroups > 0 ? B->ngroups : 1;
        for (int g = 0; g < rows; g++) {
            const double *v = B->ngroups > 0 ? group_volts(&one, g, fresh, mix[g]) : volts;
            for (int i = 0; i < n; i++) B->rp_ctrl[(g * B->nsim + j) * n + i] = v[i];
        }
    }
    if (B->ngroups > 0)
        for (int i = 0; i < n; i++) held[i] = fresh[i];
}

/* Load (save) every trial's mjData from (to) its state row. */
void nl_batch_states(nl_batch *B, double *rows, int64_t row_size, int save) {
    for (int j = 0; j < B->nsim; j++) {
        if (save) B->mj_get_state(B->mj_model, B->mj_data[j], rows + j * row_size, B->state_sig);
        else B->mj_set_state(B->mj_model, B->mj_data[j], rows + j * row_size, B->state_sig);
    }
}

/* Ticks [k0, k1) of every trial. Returns NL_OK or an error code (error_tick, error_trial). */
int nl_run_batch(nl_batch *B, int64_t k0, int64_t k1) {
    const int n = B->n, N = B->nsim;
    if (n < 1 || n > MAX_CHANNELS || B->ngroups > MAX_GROUPS) return -1;
    for (int64_t k = k0; k < k1; k++) {
        for (int j = 0; j < N; j++) {
            const int32_t m = B->start_index[k * N + j];
            B->starts[j] = m >= 0;
            for (int i = 0; i < n; i++) {
                B->start_targets[j * n + i] = m >= 0 ? B->targets[m * n + i] : 0u;
                B->meas[(k * N + j) * n + i] = B->sensors[j * n + i];
            }
        }
        int64_t *out = B->outs + k * N * B->n_out;
        double t0 = now_s();
        const int64_t status = B->core_step_many(B->cores, N, B->sensors, B->starts,
                                                 B->start_targets, out, B->max_cycles);
        double t1 = now_s();
        B->wall_controller_s += t1 - t0;
        if (status < 0) {
            B->error_tick = k;
            B->error_trial = (int32_t)(-status - 1);
            return NL_NO_VALID;
        }
        for (int j = 0; j < N; j++) {
            double volts[MAX_CHANNELS], total = 0.0;
            for (int i = 0; i < n; i++) {
                B->true_counts[(k * N + j) * n + i] =
                    32768.0 + B->counts_per_m * slider_of(B, j, i);
                volts[i] = (double)out[j * B->n_out + i] / B->scale_u;
                total += fabs(volts[i]);
            }
            if (!(total < 1e10)) {
                B->error_tick = k;
                B->error_trial = j;
                return NL_NOT_FINITE;
            }
            batch_plant_step(B, j, volts);
        }
        if (B->kind == PLANT_REDUCED)
            B->rp_tick(B->rp_params, N, B->rp_state, B->ngroups > 0 ? B->ngroups : 1,
                       B->rp_nsteps, B->rp_ctrl, B->rp_qpos, B->rp_qvel);
        t0 = now_s();
        B->wall_plant_s += t0 - t1;
        for (int j = 0; j < N; j++) {
            if (B->kind == PLANT_MUJOCO && B->nloops > 0) {
                /* BatchPlant._violation_sq: (dx^2 + dy^2) + dz^2, the worst loop. */
                const double *x = B->mj_site_xpos[j];
                double worst = 0.0;
                for (int l = 0; l < B->nloops; l++) {
                    const int t = B->loop_offsets[2 * l], p = B->loop_offsets[2 * l + 1];
                    const double dx = x[t] - x[p], dy = x[t + 1] - x[p + 1];
                    const double dz = x[t + 2] - x[p + 2];
                    const double d = dx * dx + dy * dy + dz * dz;
                    if (l == 0 || d > worst) worst = d;
                }
                if (worst > B->worst_violation_sq[j]) B->worst_violation_sq[j] = worst;
            }
            const double *noise = B->noise + (k * N + j) * n;
            for (int i = 0; i < n; i++) {
                const double q = slider_of(B, j, i), r = B->lag_r[j * n + i];
                const double y = r + B->lag_y_per_m * q;
                B->lag_r[j * n + i] = B->lag_a * r + B->lag_r_per_m * q;
                B->lagged[j * n + i] = y;
                const double c = rint(y + noise[i]);
                if (isnan(c)) {
                    B->error_tick = k;
                    B->error_trial = j;
                    return NL_NAN_READING;
                }
                B->sensors[j * n + i] = c < 0.0 ? 0u : c > 65535.0 ? 65535u : (uint32_t)c;
            }
        }
        B->wall_sensor_s += now_s() - t0;
    }
    return NL_OK;
}

/* ---- the loop's parts alone, natively (make bench): what the loop cannot go below -------- */

/* The core fed a recorded loop's sensors and starts, tick by tick; 0 or -(k + 1). */
int64_t nl_core_replay(core_step_fn core_step, void *core, int32_t n, int32_t n_out,
                       const uint32_t *sensors, const int32_t *start_index,
                       const uint32_t *targets, int64_t n_ticks, int64_t *out,
                       int64_t max_cycles) {
    static const uint32_t no_targets[MAX_CHANNELS] = {0};
    (void)n_out;
    for (int64_t k = 0; k < n_ticks; k++) {
        const int32_t m = start_index[k];
        if (core_step(core, sensors + k * n, m >= 0, m >= 0 ? targets + m * n : no_targets, out,
                      max_cycles) < 0)
            return -(k + 1);
    }
    return 0;
}

/* MuJoCo's substeps alone: per tick, ngroups groups of steps[g] substeps holding the recorded
 * ctrls[k][g][0..n). */
void nl_mujoco_replay(mj_step_fn mj_step, const void *model, void *data, double *ctrl,
                      int32_t n, const double *ctrls, const int32_t *steps, int32_t ngroups,
                      int64_t n_ticks) {
    for (int64_t k = 0; k < n_ticks; k++) {
        for (int g = 0; g < ngroups; g++) {
            const double *c = ctrls + (k * ngroups + g) * n;
            for (int i = 0; i < n; i++) ctrl[i] = c[i];
            for (int s = 0; s < steps[g]; s++) mj_step(model, data);
        }
    }
}

/* The reduced model's substeps alone, the same replay (one simulation). */
void nl_reduced_replay(rp_tick_fn rp_tick, const void *params, double *state, int32_t n,
                       const double *ctrls, const int32_t *steps, int32_t ngroups,
                       int64_t n_ticks, double *q_m, double *qdot_m_s) {
    for (int64_t k = 0; k < n_ticks; k++)
        rp_tick(params, 1, state, ngroups, steps, ctrls + k * ngroups * n, q_m, qdot_m_s);
}

/* ---- the trace digest's text ------------------------------------------------------------ */

static char *put_int(char *p, int64_t v) {
    char digits[24];
    int len = 0;
    uint64_t u = v < 0 ? (uint64_t)0 - (uint64_t)v : (uint64_t)v;
    do {
        digits[len++] = (char)('0' + u % 10);
        u /= 10;
    } while (u);
    if (v < 0) *p++ = '-';
    while (len) *p++ = digits[--len];
    return p;
}

/* The text sim.loop's trace_sha256 hashes, of rows ticks of outputs (row_stride int64 apart):
 * per tick "[[u_0, ..], [ref_0, ..], [z1..], [z2..], [z3..], moving]", the repr of the rows of
 * Python ints. buf holds at least rows * (22 * n_out + 16) bytes; returns the bytes written. */
int64_t nl_trace_text(const int64_t *outs, int64_t rows, int32_t n, int32_t nkeys,
                      int64_t row_stride, char *buf) {
    char *p = buf;
    for (int64_t k = 0; k < rows; k++) {
        const int64_t *o = outs + k * row_stride;
        *p++ = '[';
        for (int j = 0; j < nkeys; j++) {
            *p++ = '[';
            for (int i = 0; i < n; i++) {
                if (i) { *p++ = ','; *p++ = ' '; }
                p = put_int(p, o[j * n + i]);
            }
            *p++ = ']';
            *p++ = ',';
            *p++ = ' ';
        }
        p = put_int(p, o[nkeys * n]);
        *p++ = ']';
    }
    return (int64_t)(p - buf);
}
