/* The step of the scaled fractional Duffing oscillator (docs/model.md section 4), as
 * kernels.py: x' = v, p' = a - 2 zeta v - x - kappa x^3, p = v + b I^beta (v - v0), the
 * trapezoidal rule for x and p and the product-trapezoidal rule on the sum-of-exponentials
 * memory for I^beta; one Newton solve a step (N-dimensional for N coupled modes).
 *
 * memory_in / memory: the memory at the segment's start and the array it advances in
 * (the first step reads memory_in and writes memory; they may be the same array), so a
 * caller keeps its start state without copying it. */
#include <math.h>

#include "beam_internal.h"

#define NEWTON_ITERATIONS 40  /* kernels._NEWTON_ITERATIONS */

/* The memory loops in 256-bit vectors where GCC and glibc can pick them at load time (an
 * ifunc): the same partial sums in the same order as the 128-bit build, no fused multiply-add
 * (AVX2 alone does not enable it), so every clone gives the same bits. Elsewhere plain C. */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__GLIBC__) && \
    (__GNUC__ >= 6) && !defined(GB_NO_CLONES)
#define GB_VECTOR_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define GB_VECTOR_CLONES
#endif

static double restoring(double x, double kappa)
{
    return x + kappa * x * x * x;
}

/* kernels.implicit_step; e = 1 + b w_self + h zeta and stiff = h^2 / (4 e), the same every
 * step of a run, come from the caller */
static int implicit_step(double x, double v, double p, double dv, double force_now, double force_next,
                         double memory_other, double h, double zeta, double kappa, double b, double e,
                         double stiff, double v0, double *x_out, double *v_out, double *p_out)
{
    double f_now = force_now - 2.0 * zeta * v - restoring(x, kappa);
    double q = p + 0.5 * h * (f_now + force_next) - v0 - b * memory_other - h * zeta * v0;
    double x_base = x + 0.5 * h * (v + v0) + 0.5 * h * q / e;
    double guess = x + h * v + 0.5 * h * dv;
    int converged = 0;
    for (int it = 0; it < NEWTON_ITERATIONS; ++it) {
        double residual = guess - x_base + stiff * restoring(guess, kappa);
        double slope = 1.0 + stiff * (1.0 + 3.0 * kappa * guess * guess);
        if (slope <= 1e-3) break;
        double delta = residual / slope;
        guess -= delta;
        if (fabs(delta) <= 1e-9 * (1.0 + fabs(guess))) {
            converged = 1;
            break;
        }
    }
    if (!converged || !isfinite(guess)) return GB_KERNEL_NO_CONVERGENCE;
    double r = restoring(guess, kappa);
    double y_next = (q - 0.5 * h * r) / e;
    double v_next = v0 + y_next;
    *x_out = guess;
    *v_out = v_next;
    *p_out = p + 0.5 * h * (f_now + force_next - 2.0 * zeta * v_next - r);
    return GB_KERNEL_OK;
}

/* kernels.memory_history; four partial sums (the reassociation numba's fastmath allows) */
GB_VECTOR_CLONES static double memory_history(const double *memory, const double *history_weight, int size)
{
    double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
    int i = 0;
    for (; i + 4 <= size; i += 4) {
        s0 += history_weight[i] * memory[i];
        s1 += history_weight[i + 1] * memory[i + 1];
        s2 += history_weight[i + 2] * memory[i + 2];
        s3 += history_weight[i + 3] * memory[i + 3];
    }
    for (; i < size; ++i) s0 += history_weight[i] * memory[i];
    return (s0 + s1) + (s2 + s3);
}

/* kernels.advance_memory: W_i <- decay_i W_i + phi_prev_i y + phi_next_i y_next; the next history */
GB_VECTOR_CLONES static double advance_memory(const double *memory_in, double *memory, double y, double y_next,
                             const gb_step *c, int size)
{
    const double *decay = c->decay, *phi_prev = c->phi_prev, *phi_next = c->phi_next;
    const double *weight = c->history_weight;
    double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
    int i = 0;
    for (; i + 4 <= size; i += 4) {
        double w0 = decay[i] * memory_in[i] + phi_prev[i] * y + phi_next[i] * y_next;
        double w1 = decay[i + 1] * memory_in[i + 1] + phi_prev[i + 1] * y + phi_next[i + 1] * y_next;
        double w2 = decay[i + 2] * memory_in[i + 2] + phi_prev[i + 2] * y + phi_next[i + 2] * y_next;
        double w3 = decay[i + 3] * memory_in[i + 3] + phi_prev[i + 3] * y + phi_next[i + 3] * y_next;
        memory[i] = w0;
        memory[i + 1] = w1;
        memory[i + 2] = w2;
        memory[i + 3] = w3;
        s0 += weight[i] * w0;
        s1 += weight[i + 1] * w1;
        s2 += weight[i + 2] * w2;
        s3 += weight[i + 3] * w3;
    }
    for (; i < size; ++i) {
        double w_i = decay[i] * memory_in[i] + phi_prev[i] * y + phi_next[i] * y_next;
        memory[i] = w_i;
        s0 += weight[i] * w_i;
    }
    return (s0 + s1) + (s2 + s3);
}

/* kernels.harmonic_samples: out[n] = amplitude sin(phase + n phase_step) + constant by
 * rotation (cos_step, sin_step: of phase_step, kept by the caller while it does not change),
 * re-anchored exactly every 1024 samples; out holds samples first .. first + count - 1 of that
 * sequence (first a multiple of 1024) */
void gb_harmonic_samples(double amplitude, double phase, double phase_step, double cos_step, double sin_step,
                         double constant, long first, double *out, long count)
{
    double c = cos_step, s = sin_step;
    double sin_n = 0.0, cos_n = 1.0;
    for (long n = first; n < first + count; ++n) {
        if (n % 1024 == 0) {
            double angle = phase + n * phase_step;
            sin_n = sin(angle);
            cos_n = cos(angle);
        }
        out[n - first] = amplitude * sin_n + constant;
        double next_sin = sin_n * c + cos_n * s;
        cos_n = cos_n * c - sin_n * s;
        sin_n = next_sin;
    }
}

/* kernels.run_fast: advance nodes - 1 steps; *dv in: the velocity change of the step
 * before; out with *dp: the changes of the last step. *history: the memory's history
 * sum, computed from memory_in first when fresh (each call of the Python kernel) and
 * carried out (a run the Python kernel does in one call). Returns the kernel status. */
int gb_run_fast(double *x, double *v, double *p, double *dv, double *dp, double v0, const double *memory_in,
                double *memory, int size, const double *force, long nodes, double h, double zeta, double kappa,
                double b, const gb_step *c, double escape_level, double *history_io, int fresh, long *steps)
{
    double history = fresh ? memory_history(memory_in, c->history_weight, size) : *history_io;
    double w_prev = c->w_prev, w_self = c->w_self;
    double e = 1.0 + b * w_self + h * zeta;
    double stiff = 0.25 * h * h / e;
    double xs = *x, vs = *v, ps = *p, dvs = *dv, dps = 0.0;
    const double *source = memory_in;
    int status = GB_KERNEL_OK;
    long done = 0;
    for (long n = 0; n < nodes - 1; ++n) {
        double y = vs - v0, x1, v1, p1;
        status = implicit_step(xs, vs, ps, dvs, force[n], force[n + 1], history + w_prev * y, h, zeta, kappa,
                               b, e, stiff, v0, &x1, &v1, &p1);
        if (status != GB_KERNEL_OK) break;
        history = advance_memory(source, memory, y, v1 - v0, c, size);
        source = memory;
        dvs = v1 - vs;
        dps = p1 - ps;
        xs = x1;
        vs = v1;
        ps = p1;
        ++done;
        if (fabs(xs) > escape_level) {
            status = GB_KERNEL_ESCAPED;
            break;
        }
    }
    if (done == 0 && memory != memory_in)
        for (int i = 0; i < size; ++i) memory[i] = memory_in[i];
    *x = xs;
    *v = vs;
    *p = ps;
    *dv = dvs;
    *dp = dps;
    *history_io = history;
    *steps = done;
    return status;
}

/* kernels.modal_restoring */
static double modal_restoring(const double *x, const double *stiffness, const double *coupling, int n, int i)
{
    double cubic = 0.0;
    const double *row = coupling + (long)i * n * n * n;
    for (int j = 0; j < n; ++j)
        for (int k = 0; k < n; ++k) {
            double xjk = x[j] * x[k];
            for (int m = 0; m < n; ++m) cubic += row[(j * n + k) * n + m] * xjk * x[m];
        }
    return stiffness[i] * x[i] + cubic;
}

/* kernels.solve_small: out = matrix^-1 rhs, partial pivoting; 0 when singular */
static int solve_small(double *matrix, double *rhs, double *out, int n)
{
    for (int col = 0; col < n; ++col) {
        int pivot = col;
        for (int row = col + 1; row < n; ++row)
            if (fabs(matrix[row * n + col]) > fabs(matrix[pivot * n + col])) pivot = row;
        if (fabs(matrix[pivot * n + col]) < 1e-300) return 0;
        if (pivot != col) {
            for (int k = 0; k < n; ++k) {
                double t = matrix[col * n + k];
                matrix[col * n + k] = matrix[pivot * n + k];
                matrix[pivot * n + k] = t;
            }
            double t = rhs[col];
            rhs[col] = rhs[pivot];
            rhs[pivot] = t;
        }
        for (int row = col + 1; row < n; ++row) {
            double factor = matrix[row * n + col] / matrix[col * n + col];
            for (int k = col; k < n; ++k) matrix[row * n + k] -= factor * matrix[col * n + k];
            rhs[row] -= factor * rhs[col];
        }
    }
    for (int row = n - 1; row >= 0; --row) {
        double acc = rhs[row];
        for (int k = row + 1; k < n; ++k) acc -= matrix[row * n + k] * out[k];
        out[row] = acc / matrix[row * n + row];
    }
    return 1;
}

/* kernels.implicit_step_modes; the force on mode i is a(tau) d_i; e_i and stiff_i as implicit_step */
static int implicit_step_modes(const double *x, const double *v, const double *p, const double *dv,
                               double force_now, double force_next, const double *memory_other, double h,
                               const gb_system *sys, const double *e, const double *stiff, const double *v0,
                               double *x1, double *v1, double *p1)
{
    int n = sys->n;
    const double *zeta = sys->damping_ratio, *stiffness = sys->stiffness, *b = sys->fractional;
    const double *coupling = sys->coupling;
    double f_now[GB_MAX_MODES], fn_next[GB_MAX_MODES], q[GB_MAX_MODES];
    double x_base[GB_MAX_MODES], residual[GB_MAX_MODES], delta[GB_MAX_MODES];
    double jacobian[GB_MAX_MODES * GB_MAX_MODES];
    for (int i = 0; i < n; ++i) {
        double fi_now = force_now * sys->drive[i];
        fn_next[i] = force_next * sys->drive[i];
        f_now[i] = fi_now - 2.0 * zeta[i] * v[i] - modal_restoring(x, stiffness, coupling, n, i);
        q[i] = p[i] + 0.5 * h * (f_now[i] + fn_next[i]) - v0[i] - b[i] * memory_other[i] - h * zeta[i] * v0[i];
        x_base[i] = x[i] + 0.5 * h * (v[i] + v0[i]) + 0.5 * h * q[i] / e[i];
        x1[i] = x[i] + h * v[i] + 0.5 * h * dv[i];
    }
    int converged = 0;
    for (int it = 0; it < NEWTON_ITERATIONS; ++it) {
        double size = 0.0;
        for (int i = 0; i < n; ++i) {
            const double *row = coupling + (long)i * n * n * n;
            double cubic = 0.0;
            for (int j = 0; j < n; ++j) {
                double slope = 0.0;
                for (int k = 0; k < n; ++k)
                    for (int m = 0; m < n; ++m) slope += row[(j * n + k) * n + m] * x1[k] * x1[m];
                cubic += slope * x1[j];
                jacobian[i * n + j] = stiff[i] * 3.0 * slope;
            }
            jacobian[i * n + i] += 1.0 + stiff[i] * stiffness[i];
            residual[i] = x1[i] - x_base[i] + stiff[i] * (stiffness[i] * x1[i] + cubic);
            size = fmax(size, fabs(x1[i]));
        }
        if (!solve_small(jacobian, residual, delta, n)) break;
        double step = 0.0;
        for (int i = 0; i < n; ++i) {
            x1[i] -= delta[i];
            step = fmax(step, fabs(delta[i]));
        }
        if (!isfinite(step)) break;
        if (step <= 1e-9 * (1.0 + size)) {
            converged = 1;
            break;
        }
    }
    if (!converged) return GB_KERNEL_NO_CONVERGENCE;
    for (int i = 0; i < n; ++i) {
        double r_i = modal_restoring(x1, stiffness, coupling, n, i);
        double y_next = (q[i] - 0.5 * h * r_i) / e[i];
        v1[i] = v0[i] + y_next;
        p1[i] = p[i] + 0.5 * h * (f_now[i] + fn_next[i] - 2.0 * zeta[i] * v1[i] - r_i);
    }
    return GB_KERNEL_OK;
}

/* kernels.run_fast_modes: x, v, p, dv, dp, history (n) in place; memory n x size rows; force
 * holds the scalar a(tau) at the nodes (mode i gets a d_i, modes.ModalSystemSolver._forces) */
int gb_run_fast_modes(double *x, double *v, double *p, double *dv, double *dp, const double *v0,
                      const double *memory_in, double *memory, int size, const double *force, long nodes,
                      double h, const gb_system *sys, const gb_step *c, double escape_level, double *history,
                      int fresh, long *steps)
{
    int n = sys->n;
    double other[GB_MAX_MODES], x1[GB_MAX_MODES], v1[GB_MAX_MODES], p1[GB_MAX_MODES];
    double e[GB_MAX_MODES], stiff[GB_MAX_MODES];
    const double *source = memory_in;
    for (int i = 0; i < n; ++i) {
        if (fresh) history[i] = memory_history(memory_in + (long)i * size, c->history_weight, size);
        dp[i] = 0.0;
        e[i] = 1.0 + sys->fractional[i] * c->w_self + h * sys->damping_ratio[i];
        stiff[i] = 0.25 * h * h / e[i];
    }
    int status = GB_KERNEL_OK;
    long done = 0;
    for (long step = 0; step < nodes - 1; ++step) {
        for (int i = 0; i < n; ++i) other[i] = history[i] + c->w_prev * (v[i] - v0[i]);
        status = implicit_step_modes(x, v, p, dv, force[step], force[step + 1], other, h, sys, e, stiff, v0,
                                     x1, v1, p1);
        if (status != GB_KERNEL_OK) break;
        double largest = 0.0;
        for (int i = 0; i < n; ++i) {
            history[i] = advance_memory(source + (long)i * size, memory + (long)i * size, v[i] - v0[i],
                                        v1[i] - v0[i], c, size);
            dv[i] = v1[i] - v[i];
            dp[i] = p1[i] - p[i];
            x[i] = x1[i];
            v[i] = v1[i];
            p[i] = p1[i];
            largest = fmax(largest, fabs(x[i]));
        }
        source = memory;
        ++done;
        if (largest > escape_level) {
            status = GB_KERNEL_ESCAPED;
            break;
        }
    }
    if (done == 0 && memory != memory_in)
        for (long i = 0; i < (long)n * size; ++i) memory[i] = memory_in[i];
    *steps = done;
    return status;
}
