/* Segments of the fast-memory solver (solver.py Solver.run, _run_fast, _escape,
 * _trajectory, step_coefficients): chunks of GB_FAST_CHUNK steps with checkpoints, an
 * escape confirmed from the checkpoint at a finer step, the bead force of the last step. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "beam_internal.h"

#define GB_TWO_PI 6.28318530717958647692

static void free_step(gb_step *c)
{
    free(c->decay);
    c->decay = c->phi_prev = c->phi_next = c->history_weight = NULL;
    c->valid = 0;
}

GB_API void gb_solver_free(gb_solver *solver)
{
    gb_soe_free(&solver->soe);
    for (int i = 0; i < GB_STEP_CACHE; ++i) free_step(&solver->cache[i]);
    free(solver->force);
    free(solver->checkpoint[0]);
    free(solver->checkpoint[1]);
    free(solver->fine);
    solver->force = solver->checkpoint[0] = solver->checkpoint[1] = solver->fine = NULL;
}

GB_API int gb_solver_init(gb_solver *solver, const gb_parameters *par, char *message, size_t size)
{
    memset(solver, 0, sizeof *solver);
    if (gb_modal_system(par, &solver->sys, message, size) != 0) return -1;
    const gb_system *s = &solver->sys;
    solver->step = par->internal_step;
    solver->beta = 2.0 - par->order;
    solver->h = par->internal_step / s->time_scale;
    solver->refinement = par->escape_refinement;
    solver->escape_level = s->cubic < 0.0 ? 3.0 : 1e150;
    if (gb_soe_build(&solver->soe, solver->beta, solver->h / par->escape_refinement,
                     solver->h * par->memory_horizon_steps, par->tolerance, message, size) != 0)
        return -1;
    int k = solver->soe.size;
    size_t memory = sizeof(double) * (size_t)(s->n * (k > 0 ? k : 1));
    solver->force = malloc(sizeof(double) * (GB_FAST_CHUNK + 1));
    solver->checkpoint[0] = malloc(memory);
    solver->checkpoint[1] = malloc(memory);
    solver->fine = malloc(memory);
    int ok = solver->force && solver->checkpoint[0] && solver->checkpoint[1] && solver->fine;
    for (int i = 0; i < GB_STEP_CACHE && ok; ++i) {
        gb_step *c = &solver->cache[i];
        c->decay = malloc(sizeof(double) * 4 * (size_t)(k > 0 ? k : 1));
        if (!c->decay) ok = 0;
        else {
            c->phi_prev = c->decay + k;
            c->phi_next = c->decay + 2 * k;
            c->history_weight = c->decay + 3 * k;
        }
    }
    if (!ok) {
        gb_solver_free(solver);
        snprintf(message, size, "out of memory building the solver");
        return -1;
    }
    /* fingerprint of the memory: what SolverState.signature pins for the fast method */
    unsigned long long hash = 1469598103934665603ULL;
    hash = gb_hash(hash, &s->n, sizeof s->n);
    hash = gb_hash(hash, &k, sizeof k);
    hash = gb_hash(hash, solver->soe.exponents, sizeof(double) * (size_t)k);
    hash = gb_hash(hash, solver->soe.weights, sizeof(double) * (size_t)k);
    solver->fingerprint = hash;
    return 0;
}

GB_API void gb_solver_initial_state(const gb_solver *solver, gb_solver_state *state)
{
    state->time = state->phase = 0.0;
    for (int i = 0; i < GB_MAX_MODES; ++i) state->x[i] = state->v[i] = state->p[i] = state->v0[i] = 0.0;
    memset(state->memory, 0, sizeof(double) * (size_t)(solver->sys.n * solver->soe.size));
    state->escaped = 0;
}

/* Solver.step_coefficients: cached per h; NULL (with a message) below the memory's minimum lag */
static const gb_step *step_coefficients(gb_solver *solver, double h, char *message, size_t size)
{
    for (int i = 0; i < GB_STEP_CACHE; ++i)
        if (solver->cache[i].valid && solver->cache[i].h == h) return &solver->cache[i];
    const gb_soe *soe = &solver->soe;
    if (h < soe->min_lag * (1.0 - 1e-12)) {
        char a[40], b[40];
        gb_format_double(a, sizeof a, h * solver->sys.time_scale);
        gb_format_double(b, sizeof b, soe->min_lag * solver->sys.time_scale);
        snprintf(message, size, "step = %s is out of range: allowed >= %s (the memory's minimum lag); build the "
                 "solver with a smaller step", a, b);
        return NULL;
    }
    gb_step *c = &solver->cache[solver->cache_next];
    solver->cache_next = (solver->cache_next + 1) % GB_STEP_CACHE;
    gb_soe_step_weights(soe, h, c->decay, c->phi_prev, c->phi_next);
    gb_local_weights(solver->beta, h, &c->w_prev, &c->w_self);
    for (int i = 0; i < soe->size; ++i) c->history_weight[i] = soe->weights[i] * c->decay[i];
    c->h = h;
    c->valid = 1;
    return c;
}

/* One kernel call over count steps from force[0] (the chunk's first node). */
static int advance(gb_solver *solver, double *x, double *v, double *p, double *dv, double *dp, const double *v0,
                   const double *memory_in, double *memory, long count, double h, const gb_step *c,
                   double *history, int fresh, long *steps)
{
    const gb_system *s = &solver->sys;
    int k = solver->soe.size;
    if (s->n == 1)
        return gb_run_fast(x, v, p, dv, dp, v0[0], memory_in, memory, k, solver->force, count + 1, h,
                           s->damping_ratio[0], s->cubic, s->fractional[0], c, solver->escape_level, history,
                           fresh, steps);
    return gb_run_fast_modes(x, v, p, dv, dp, v0, memory_in, memory, k, solver->force, count + 1, h, s, c,
                             solver->escape_level, history, fresh, steps);
}

typedef struct fast_result {
    int kernel_status;
    long done;
    double dv[GB_MAX_MODES], dp[GB_MAX_MODES];
    long origin;                 /* step of the checkpoint an escape is confirmed from */
    const double *origin_memory; /* its memory (the start state's, or a checkpoint) */
    double origin_x[GB_MAX_MODES], origin_v[GB_MAX_MODES], origin_p[GB_MAX_MODES];
} fast_result;

/* Solver._run_fast without the escape handling: steps of h from start into end (a memory
 * array apart from start's), in chunks with checkpoints. single: the run Python makes in one
 * chunk (the escape confirmation, record_every = steps): done here in kernel calls of
 * GB_FAST_CHUNK steps that carry the history sum and take the forces of one sequence, so the
 * numbers are those of the one call; no checkpoints. */
static void copy_modes(double *to, const double *from)
{
    memcpy(to, from, sizeof(double) * GB_MAX_MODES);  /* a fixed size: a few moves, no call */
}

static int run_chunks(gb_solver *solver, const gb_solver_state *start, gb_solver_state *end, long steps, double h,
                      const gb_forcing *forcing, int single, fast_result *r, char *message, size_t size)
{
    const gb_step *c = step_coefficients(solver, h, message, size);
    if (!c) return -1;
    int n = solver->sys.n, k = solver->soe.size;
    size_t bytes = sizeof(double) * (size_t)(n * k);
    double *x = end->x, *v = end->v, *p = end->p;
    copy_modes(x, start->x);
    copy_modes(v, start->v);
    copy_modes(p, start->p);
    copy_modes(end->v0, start->v0);
    memset(r->dv, 0, sizeof r->dv);
    memset(r->dp, 0, sizeof r->dp);
    /* checkpoints = [oldest, newest]: the start state until a chunk completes */
    int newest_slot = -1;  /* -1: the newest checkpoint is the start state */
    r->origin = 0;
    r->origin_memory = start->memory;
    copy_modes(r->origin_x, x);
    copy_modes(r->origin_v, v);
    copy_modes(r->origin_p, p);
    long newest_step = 0;
    double newest_x[GB_MAX_MODES], newest_v[GB_MAX_MODES], newest_p[GB_MAX_MODES];
    const double *memory_in = start->memory;
    double history[GB_MAX_MODES];
    double phase_step = forcing->omega * h;
    if (!(solver->rotation_valid && solver->rotation_step == phase_step)) {
        solver->rotation_step = phase_step;
        solver->rotation_cos = cos(phase_step);
        solver->rotation_sin = sin(phase_step);
        solver->rotation_valid = 1;
    }
    long done = 0;
    int status = GB_KERNEL_OK;
    while (done < steps && status == GB_KERNEL_OK) {
        long count = steps - done < GB_FAST_CHUNK ? steps - done : GB_FAST_CHUNK;
        if (single)
            gb_harmonic_samples(forcing->amplitude, start->phase + forcing->omega * h * 0.0, phase_step,
                                solver->rotation_cos, solver->rotation_sin, forcing->constant, done, solver->force,
                                count + 1);
        else
            gb_harmonic_samples(forcing->amplitude, start->phase + forcing->omega * h * (double)done, phase_step,
                                solver->rotation_cos, solver->rotation_sin, forcing->constant, 0, solver->force,
                                count + 1);
        long advanced = 0;
        status = advance(solver, x, v, p, r->dv, r->dp, start->v0, memory_in, end->memory, count, h, c, history,
                         !single || done == 0, &advanced);
        memory_in = end->memory;
        done += advanced;
        if (status == GB_KERNEL_OK && done < steps && !single) {
            /* checkpoints[-1:] + [now]: the newest becomes the oldest */
            r->origin = newest_step;
            r->origin_memory = newest_slot < 0 ? start->memory : solver->checkpoint[newest_slot];
            if (newest_slot >= 0) {
                copy_modes(r->origin_x, newest_x);
                copy_modes(r->origin_v, newest_v);
                copy_modes(r->origin_p, newest_p);
            }
            newest_slot = newest_slot == 0 ? 1 : 0;
            memcpy(solver->checkpoint[newest_slot], end->memory, bytes);
            newest_step = done;
            copy_modes(newest_x, x);
            copy_modes(newest_v, v);
            copy_modes(newest_p, p);
        }
    }
    r->kernel_status = status;
    r->done = done;
    return 0;
}

/* Solver._trajectory: the final state's time, phase, flag, and the bead force */
static void finish(const gb_solver *solver, const gb_solver_state *start, gb_solver_state *end, const fast_result *r,
                   double h, const gb_forcing *forcing, int escaped, gb_segment *out)
{
    end->time = start->time + (double)r->done * h;
    end->phase = fmod(start->phase + forcing->omega * (double)r->done * h, GB_TWO_PI);
    end->escaped = escaped;
    out->steps = r->done;
    for (int i = 0; i < solver->sys.n; ++i)
        out->bead[i] = r->done ? (r->dp[i] - r->dv[i]) / h * solver->sys.bead_scale[i] : 0.0;
}

static void run_fast(gb_solver *solver, const gb_solver_state *start, gb_solver_state *end, long steps, double h,
                     const gb_forcing *forcing, gb_segment *out);

/* Solver._escape (confirm = True) */
static void escape(gb_solver *solver, const gb_solver_state *start, gb_solver_state *end, const fast_result *r,
                   double h, const gb_forcing *forcing, long segment_steps, gb_segment *out)
{
    const gb_system *s = &solver->sys;
    int refinement = solver->refinement;
    long end_step = r->done + (r->kernel_status == GB_KERNEL_NO_CONVERGENCE ? 1 : 0);
    double t_coarse = (start->time + (double)end_step * h) * s->time_scale;
    int escaped = r->kernel_status == GB_KERNEL_ESCAPED;
    int limit = (int)(h / solver->soe.min_lag * (1.0 + 1e-9));
    if (refinement > limit) refinement = limit;
    if (solver->refinement == 1 || refinement < 2) {
        finish(solver, start, end, r, h, forcing, escaped, out);
        out->status = escaped ? GB_RUN_ESCAPED : GB_RUN_STEP_TOO_LARGE;
        out->t_escape = t_coarse;
        if (escaped) snprintf(out->message, sizeof out->message, "escape not confirmed at a finer step");
        else snprintf(out->message, sizeof out->message, "no implicit solution at t = %.6g: reduce step", t_coarse);
        return;
    }
    /* the probe: the checkpoint, run at h / r to the segment's end (<= 64 chunks past the failure) */
    int n = s->n, k = solver->soe.size;
    gb_solver_state probe;
    probe.time = start->time + (double)r->origin * h;
    probe.phase = start->phase + forcing->omega * (double)r->origin * h;
    for (int i = 0; i < n; ++i) {
        probe.x[i] = r->origin_x[i];
        probe.v[i] = r->origin_v[i];
        probe.p[i] = r->origin_p[i];
        probe.v0[i] = start->v0[i];
    }
    probe.memory = (double *)r->origin_memory;
    probe.escaped = 0;
    long reach = end_step + 64L * GB_FAST_CHUNK;
    long span_steps = ((segment_steps < reach ? segment_steps : reach) - r->origin) * refinement;
    gb_solver_state fine;
    fine.memory = solver->fine;
    gb_segment fine_out;
    double fine_h = h / refinement;
    /* the fine run reads the probe's memory and writes its own array */
    fast_result fr;
    if (run_chunks(solver, &probe, &fine, span_steps, fine_h, forcing, 1, &fr, fine_out.message,
                   sizeof fine_out.message) != 0) {
        out->status = GB_RUN_REFUSED;
        snprintf(out->message, sizeof out->message, "%s", fine_out.message);
        return;
    }
    (void)k;
    finish(solver, start, end, r, h, forcing, 0, out);
    if (fr.kernel_status == GB_KERNEL_ESCAPED) {
        long fine_end = fr.done;
        end->escaped = 1;
        out->status = GB_RUN_ESCAPED;
        out->t_escape = (probe.time + (double)fine_end * fine_h) * s->time_scale;
        snprintf(out->message, sizeof out->message, "escape confirmed with step / %d: escape_refinement %d, at most the step over the memory kernel's minimum lag", refinement, solver->refinement);
        return;
    }
    out->status = GB_RUN_STEP_TOO_LARGE;
    out->t_escape = NAN;
    snprintf(out->message, sizeof out->message,
             "step %.6g failed at t = %.6g but step %.6g did not escape in the rest of the segment: reduce step",
             solver->step, t_coarse, solver->step / refinement);
}

static void run_fast(gb_solver *solver, const gb_solver_state *start, gb_solver_state *end, long steps, double h,
                     const gb_forcing *forcing, gb_segment *out)
{
    fast_result r;
    if (run_chunks(solver, start, end, steps, h, forcing, 0, &r, out->message, sizeof out->message) != 0) {
        out->status = GB_RUN_REFUSED;
        return;
    }
    if (r.kernel_status != GB_KERNEL_OK) {
        escape(solver, start, end, &r, h, forcing, steps, out);
        return;
    }
    finish(solver, start, end, &r, h, forcing, 0, out);
    out->status = GB_RUN_COMPLETED;
    out->t_escape = NAN;
    out->message[0] = '\0';
}

/* Solver.run with record_every = None: the number of steps and their length for a duration */
GB_API void gb_run_segment(gb_solver *solver, const gb_solver_state *start, gb_solver_state *end, double duration,
                    const gb_forcing *forcing, gb_segment *out)
{
    out->message[0] = '\0';
    out->steps = 0;
    if (!(isfinite(duration) && duration > 0.0)) {
        char number[40];
        gb_format_double(number, sizeof number, duration);
        snprintf(out->message, sizeof out->message, "duration = %s is out of range: allowed > 0", number);
        out->status = GB_RUN_REFUSED;
        return;
    }
    double span = duration / solver->sys.time_scale;
    double rounded = nearbyint(span / solver->h);  /* Python round: half to even */
    long steps = rounded < 1.0 ? 1 : (long)rounded;
    if (fabs((double)steps * solver->h - span) > 1e-9 * span + 1e-12) steps = (long)ceil(span / solver->h - 1e-9);
    double h = span / (double)steps;
    run_fast(solver, start, end, steps, h, forcing, out);
}
