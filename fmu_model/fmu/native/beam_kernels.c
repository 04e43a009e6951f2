/* The step of the scaled fractional Duffing oscillator (docs/model.md section 4), as
 * kernels.py: x' = v, p' = a - 2 zeta v - x - kappa x^3, p = v + b I^beta (v - v0), the
 * trapezoidal rule for x and p and the product-trapezoidal rule on the sum-of-exponentials
 * memory for I^beta; one Newton solve a step (N-dimensional and simplified for N coupled modes,
 * the cubic load in the grid form of restoring.py).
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
 * step of a run, come from the caller; dv is the predicted velocity change of the step
 * (predicted_change) */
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

/* kernels.predicted_change: the change over the coming step of a quantity whose last known
 * (0 .. 4) changes were d, d1, d2, d3 (newest first), extrapolated as a polynomial of degree
 * known (constant .. quartic) */
static double predicted_change(double d, double d1, double d2, double d3, int known)
{
    if (known >= 4) return 4.0 * (d + d2) - 6.0 * d1 - d3;
    if (known == 3) return 3.0 * (d - d1) + d2;
    if (known == 2) return 2.0 * d - d1;
    if (known == 1) return d;
    return 0.0;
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
GB_API void gb_harmonic_samples(double amplitude, double phase, double phase_step, double cos_step, double sin_step,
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
 * before (with the later ones, the predictor's cubic extrapolation within the call); out with
 * *dp: the changes of the last step. *history: the memory's history
 * sum, computed from memory_in first when fresh (each call of the Python kernel) and
 * carried out (a run the Python kernel does in one call). Returns the kernel status. */
GB_API int gb_run_fast(double *x, double *v, double *p, double *dv, double *dp, double v0, const double *memory_in,
                double *memory, int size, const double *force, long nodes, double h, double zeta, double kappa,
                double b, const gb_step *c, double escape_level, double *history_io, int fresh, long *steps)
{
    double history = fresh ? memory_history(memory_in, c->history_weight, size) : *history_io;
    double w_prev = c->w_prev, w_self = c->w_self;
    double e = 1.0 + b * w_self + h * zeta;
    double stiff = 0.25 * h * h / e;
    double xs = *x, vs = *v, ps = *p, dvs = *dv, dps = 0.0;
    double dv1 = 0.0, dv2 = 0.0; /* the velocity changes of the two steps before dvs's */
    int known = 1;
    const double *source = memory_in;
    int status = GB_KERNEL_OK;
    long done = 0;
    for (long n = 0; n < nodes - 1; ++n) {
        double y = vs - v0, x1, v1, p1;
        status = implicit_step(xs, vs, ps, predicted_change(dvs, dv1, dv2, 0.0, known), force[n], force[n + 1],
                               history + w_prev * y, h, zeta, kappa, b, e, stiff, v0, &x1, &v1, &p1);
        if (status != GB_KERNEL_OK) break;
        history = advance_memory(source, memory, y, v1 - v0, c, size);
        source = memory;
        dv2 = dv1;
        dv1 = dvs;
        dvs = v1 - vs;
        known = known < 3 ? known + 1 : 3;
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

/* restoring.grid_values: y_g = sum_j grid_shapes[g][j] x_j */
static void grid_values(const double *x, const gb_system *sys, double *y)
{
    int n = sys->n;
    for (int g = 0; g < sys->n_grid; ++g) {
        double acc = 0.0;
        for (int j = 0; j < n; ++j) acc += sys->grid_shapes[g][j] * x[j];
        y[g] = acc;
    }
}

/* restoring.modal_restoring: out_i = Omega_i^2 x_i + sum_g load_weights[i][g] y_g^3; y left
 * holding y_g */
static void modal_restoring(const double *x, const gb_system *sys, double *y, double *out)
{
    grid_values(x, sys, y);
    for (int i = 0; i < sys->n; ++i) {
        double acc = 0.0;
        for (int g = 0; g < sys->n_grid; ++g) {
            double yg = y[g];
            acc += sys->load_weights[i][g] * (yg * yg * yg);
        }
        out[i] = sys->stiffness[i] * x[i] + acc;
    }
}

/* kernels.run_fast_modes: x, v, p, dv, dp, history (n) in place; memory n x size rows; force
 * holds the scalar a(tau) at the nodes (mode i gets a d_i, modes.ModalSystemSolver._forces).
 * The step as the Python loop writes it out: the trapezoidal right-hand side per mode and the
 * predictor x1 = (x_base - s c) / (1 + s Omega^2), the root of the linear part with the cubic
 * load c extrapolated from its last changes in the call (predicted_change), then a simplified
 * Newton on x1 - x_base + diag(s) r(x1) = 0 (r in grid form): updates with the diagonal linear
 * part J0 = I + diag(s Omega^2) while each is at most a tenth of the one before, otherwise the
 * whole Jacobian I + diag(s) R(x1), LU-factored with partial pivoting at the current iterate and
 * refactored when an update is above a tenth of the one before. It stops when the cubic part's
 * change over the update is below rounding by the bound 0.5 h load_bound (max |y| + shape_bound
 * max |delta|)^2 max |delta| <= 1e-17 (1 + max |x1|), r carried to the new node by its linear part;
 * or, converged when max |delta| <= 1e-9 (1 + max |x1|) (x1 before the update) and, after at
 * least two J0 updates, delta^2 / (the update before) <= 1e-16 (1 + max |x1|), with one more pass
 * for r at the new node.
 * r at the old node is carried over from the step before (computed from x at each call, as each
 * Python call does). */
GB_API int gb_run_fast_modes(double *x, double *v, double *p, double *dv, double *dp, const double *v0,
                      const double *memory_in, double *memory, int size, const double *force, long nodes,
                      double h, const gb_system *sys, const gb_step *c, double escape_level, double *history,
                      int fresh, long *steps)
{
    int n = sys->n, n_grid = sys->n_grid;
    const double *zeta = sys->damping_ratio, *stiffness = sys->stiffness, *b = sys->fractional;
    const double *drive = sys->drive;
    double x1[GB_MAX_MODES], v1[GB_MAX_MODES], p1[GB_MAX_MODES], r_old[GB_MAX_MODES], r_new[GB_MAX_MODES];
    double f_now[GB_MAX_MODES], q[GB_MAX_MODES], e[GB_MAX_MODES], x_base[GB_MAX_MODES], stiff[GB_MAX_MODES];
    double residual[GB_MAX_MODES], delta[GB_MAX_MODES], y[GB_MAX_GRID], linear[GB_MAX_MODES];
    double inv_e[GB_MAX_MODES], inv_linear[GB_MAX_MODES]; /* products instead of divisions in the step */
    /* the cubic load of the Newton's last pass, at the current node and its last four changes */
    double cubic[GB_MAX_MODES], cubic_old[GB_MAX_MODES], dc[GB_MAX_MODES], dc1[GB_MAX_MODES], dc2[GB_MAX_MODES],
        dc3[GB_MAX_MODES];
    int known = 0; /* changes of the cubic load known in this call */
    double jacobian[GB_MAX_MODES][GB_MAX_MODES];
    int pivots[GB_MAX_MODES];
    const double *source = memory_in;
    for (int i = 0; i < n; ++i) {
        if (fresh) history[i] = memory_history(memory_in + (long)i * size, c->history_weight, size);
        dp[i] = 0.0;
        e[i] = 1.0 + b[i] * c->w_self + h * zeta[i];
        stiff[i] = 0.25 * h * h / e[i];
        linear[i] = 1.0 + stiff[i] * stiffness[i];
        inv_e[i] = 1.0 / e[i];
        inv_linear[i] = 1.0 / linear[i];
    }
    modal_restoring(x, sys, y, r_old);
    for (int i = 0; i < n; ++i) cubic_old[i] = r_old[i] - stiffness[i] * x[i];
    /* |c(x - d) - c(x)|_i <= load_bound (max |y_g| + shape_bound max |d|)^2 max |d| */
    double shape_bound = 0.0, load_bound = 0.0;
    for (int g = 0; g < n_grid; ++g) {
        double acc = 0.0;
        for (int j = 0; j < n; ++j) acc += fabs(sys->grid_shapes[g][j]);
        shape_bound = fmax(shape_bound, acc);
    }
    for (int i = 0; i < n; ++i) {
        double acc = 0.0;
        for (int g = 0; g < n_grid; ++g) acc += fabs(sys->load_weights[i][g]);
        load_bound = fmax(load_bound, 3.0 * acc * shape_bound);
    }
    int status = GB_KERNEL_OK;
    long done = 0;
    for (long step = 0; step < nodes - 1; ++step) {
        double force_now = force[step], force_next = force[step + 1];
        /* the implicit step: the trapezoidal rule's right-hand side and the predictor */
        for (int i = 0; i < n; ++i) {
            f_now[i] = force_now * drive[i] - 2.0 * zeta[i] * v[i] - r_old[i];
            q[i] = p[i] + 0.5 * h * (f_now[i] + force_next * drive[i]) - v0[i] -
                   b[i] * (history[i] + c->w_prev * (v[i] - v0[i])) - h * zeta[i] * v0[i];
            x_base[i] = x[i] + 0.5 * h * (v[i] + v0[i]) + 0.5 * h * q[i] * inv_e[i];
            double c_next = cubic_old[i] + predicted_change(dc[i], dc1[i], dc2[i], dc3[i], known);
            x1[i] = (x_base[i] - stiff[i] * c_next) * inv_linear[i];
        }
        /* simplified Newton; its last pass evaluates r at the new node, or r is carried to it by
         * its linear part when the cubic part's change is below rounding */
        int converged = 0, full = 0, factored = 0;
        double last = INFINITY;
        for (int it = 0; it <= NEWTON_ITERATIONS; ++it) {
            double size_x = 0.0, peak = 0.0, change = 0.0;
            grid_values(x1, sys, y);
            for (int g = 0; g < n_grid; ++g) peak = fmax(peak, fabs(y[g]));
            int update = !(full || converged || it == NEWTON_ITERATIONS);
            for (int i = 0; i < n; ++i) {
                double acc = 0.0;
                for (int g = 0; g < n_grid; ++g) acc += sys->load_weights[i][g] * (y[g] * y[g] * y[g]);
                cubic[i] = acc;
                r_new[i] = stiffness[i] * x1[i] + acc;
                residual[i] = x1[i] - x_base[i] + stiff[i] * r_new[i];
                size_x = fmax(size_x, fabs(x1[i]));
                if (update) { /* J0 = I + diag(s Omega^2): the linear part, diagonal */
                    delta[i] = residual[i] * inv_linear[i];
                    x1[i] -= delta[i];
                    change = fmax(change, fabs(delta[i]));
                }
            }
            if (converged || it == NEWTON_ITERATIONS) break;
            if (full) {
                if (!factored) { /* J = I + diag(s) R(x1), LU with partial pivoting */
                    for (int i = 0; i < n; ++i)
                        for (int j = 0; j < n; ++j) jacobian[i][j] = 0.0;
                    for (int g = 0; g < n_grid; ++g) {
                        double yg = 3.0 * y[g] * y[g];
                        for (int i = 0; i < n; ++i) {
                            double factor = stiff[i] * sys->load_weights[i][g] * yg;
                            for (int j = 0; j < n; ++j) jacobian[i][j] += factor * sys->grid_shapes[g][j];
                        }
                    }
                    for (int i = 0; i < n; ++i) jacobian[i][i] += 1.0 + stiff[i] * stiffness[i];
                    int singular = 0;
                    for (int col = 0; col < n; ++col) {
                        int pivot = col;
                        for (int row = col + 1; row < n; ++row)
                            if (fabs(jacobian[row][col]) > fabs(jacobian[pivot][col])) pivot = row;
                        pivots[col] = pivot;
                        if (fabs(jacobian[pivot][col]) < 1e-300) {
                            singular = 1;
                            break;
                        }
                        if (pivot != col)
                            for (int k = 0; k < n; ++k) {
                                double t = jacobian[col][k];
                                jacobian[col][k] = jacobian[pivot][k];
                                jacobian[pivot][k] = t;
                            }
                        for (int row = col + 1; row < n; ++row) {
                            double factor = jacobian[row][col] / jacobian[col][col];
                            jacobian[row][col] = factor;
                            for (int k = col + 1; k < n; ++k) jacobian[row][k] -= factor * jacobian[col][k];
                        }
                    }
                    if (singular) break;
                    factored = 1;
                }
                /* delta = J^-1 residual: the row swaps, then L and U */
                for (int col = 0; col < n; ++col) {
                    int pivot = pivots[col];
                    if (pivot != col) {
                        double t = residual[col];
                        residual[col] = residual[pivot];
                        residual[pivot] = t;
                    }
                }
                for (int col = 0; col < n; ++col)
                    for (int row = col + 1; row < n; ++row) residual[row] -= jacobian[row][col] * residual[col];
                for (int row = n - 1; row >= 0; --row) {
                    double acc = residual[row];
                    for (int k = row + 1; k < n; ++k) acc -= jacobian[row][k] * delta[k];
                    delta[row] = acc / jacobian[row][row];
                }
                for (int i = 0; i < n; ++i) {
                    x1[i] -= delta[i];
                    change = fmax(change, fabs(delta[i]));
                }
            }
            if (!isfinite(change)) break;
            double reach = peak + shape_bound * change;
            if (0.5 * h * load_bound * reach * reach * change <= 1e-17 * (1.0 + size_x)) {
                for (int i = 0; i < n; ++i) r_new[i] -= stiffness[i] * delta[i];
                converged = 1;
                break;
            }
            double tolerance = 1e-9 * (1.0 + size_x);
            converged = change <= tolerance &&
                        (full || change == 0.0 || (it > 0 && change * change <= 1e-7 * tolerance * last));
            if (change > 0.1 * last) {
                full = 1;
                factored = 0;
            }
            last = change;
        }
        if (!converged) {
            status = GB_KERNEL_NO_CONVERGENCE;
            break;
        }
        /* the new node: v1, p1 */
        for (int i = 0; i < n; ++i) {
            double y_next = (q[i] - 0.5 * h * r_new[i]) * inv_e[i];
            v1[i] = v0[i] + y_next;
            p1[i] = p[i] + 0.5 * h * (f_now[i] + force_next * drive[i] - 2.0 * zeta[i] * v1[i] - r_new[i]);
        }
        /* the memory of each mode and the state */
        double largest = 0.0;
        for (int i = 0; i < n; ++i) {
            history[i] = advance_memory(source + (long)i * size, memory + (long)i * size, v[i] - v0[i],
                                        v1[i] - v0[i], c, size);
            dc3[i] = dc2[i];
            dc2[i] = dc1[i];
            dc1[i] = dc[i];
            dc[i] = cubic[i] - cubic_old[i];
            cubic_old[i] = cubic[i];
            dv[i] = v1[i] - v[i];
            dp[i] = p1[i] - p[i];
            x[i] = x1[i];
            v[i] = v1[i];
            p[i] = p1[i];
            r_old[i] = r_new[i];
            largest = fmax(largest, fabs(x[i]));
        }
        source = memory;
        known = known < 4 ? known + 1 : 4;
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
