/* The fast memory of the Caputo term (docs/model.md section 3): the sum-of-exponentials
 * kernel and its per-step weights, the algorithm of memory.py (sum_of_exponentials,
 * _trapezoid_nodes, SumOfExponentials.step_weights, _exp_mean, _exp_first_moment,
 * local_weights), node for node and refinement for refinement. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "beam_internal.h"

#define GB_PI 3.14159265358979323846
#define MAX_REFINEMENTS 40
#define PREFILTER 16 /* memory.PREFILTER */
#define UNDERFLOW 746.0 /* exp(-z) rounds to +0 for every z above it */

/* memory._trapezoid_nodes: nodes s and weights w of k(t) on 1/ratio <= t <= 1 at a
 * spacing; returns the count (allocated into *s, *w) or -1 when out of memory. */
static long trapezoid_nodes(double beta, double spacing, double tolerance, double ratio, double **s_out,
                            double **w_out)
{
    double a = 1.0 - beta;
    double prefactor = sin(GB_PI * a) / GB_PI;
    double x_high = log(ratio * (log(1.0 / tolerance) + 40.0));
    double floor_value = tolerance * 1e-3 / tgamma(beta);
    double x_low = 0.0;
    while (prefactor * exp(a * (x_low - exp(-x_low))) * (1.0 + exp(-x_low)) > floor_value) x_low -= 0.05;
    long first = (long)floor(x_low / spacing), last = (long)ceil(x_high / spacing);
    long count = last - first + 1;
    double *s = malloc(sizeof(double) * (size_t)count), *w = malloc(sizeof(double) * (size_t)count);
    if (!s || !w) {
        free(s);
        free(w);
        return -1;
    }
    double scale = prefactor * spacing;
    for (long i = 0; i < count; ++i) {
        double node = (double)(first + i) * spacing;
        double log_s = node - exp(-node);
        w[i] = scale * exp(a * log_s) * (1.0 + exp(-node));
        s[i] = exp(log_s);
    }
    *s_out = s;
    *w_out = w;
    return count;
}

/* |sum_i w_i exp(-s_i t) - k(t)| / k(t) <= limit at every stride-th point t of the grid */
static int within_tolerance(const double *s, const double *w, long kept, const double *grid, const double *exact,
                            long grid_size, long stride, double limit)
{
    for (long g = 0; g < grid_size; g += stride) {
        double approx = 0.0, t = grid[g];
        for (long i = 0; i < kept; ++i) {
            double z = t * s[i];
            if (z < UNDERFLOW) approx += exp(-z) * w[i];  /* past it exp(-z) is +0: no term */
        }
        if (!(fabs(approx - exact[g]) / exact[g] <= limit)) return 0;
    }
    return 1;
}

GB_API int gb_soe_build(gb_soe *soe, double beta, double min_lag, double horizon, double tolerance, char *message,
                 size_t size)
{
    char number[40];
    soe->exponents = soe->weights = NULL;
    soe->size = 0;
    if (!(0.0 < beta && beta < 1.0)) {
        gb_format_double(number, sizeof number, beta);
        snprintf(message, size, "beta = %s is out of range: allowed 0.0 < beta < 1.0", number);
        return -1;
    }
    if (!(isfinite(min_lag) && min_lag > 0.0)) {
        gb_format_double(number, sizeof number, min_lag);
        snprintf(message, size, "solver.internal_step = %s (scaled minimum lag) is out of range: allowed > 0", number);
        return -1;
    }
    if (!(horizon > min_lag) || !isfinite(horizon)) {
        gb_format_double(number, sizeof number, horizon);
        snprintf(message, size, "memory_horizon = %s is out of range: allowed > min lag", number);
        return -1;
    }
    double ratio = horizon / min_lag;
    long grid_size = (long)(400.0 * log10(ratio));
    if (grid_size < 2000) grid_size = 2000;
    double *grid = malloc(sizeof(double) * (size_t)grid_size), *exact = malloc(sizeof(double) * (size_t)grid_size);
    if (!grid || !exact) goto out_of_memory;
    /* np.geomspace(1 / ratio, 1, grid_size) and memory.kernel on it */
    double log_start = log10(1.0 / ratio), gamma_beta = tgamma(beta);
    for (long i = 0; i < grid_size; ++i) {
        double t = pow(10.0, log_start + (0.0 - log_start) * (double)i / (double)(grid_size - 1));
        if (i == 0) t = 1.0 / ratio;
        if (i == grid_size - 1) t = 1.0;
        grid[i] = t;
        exact[i] = pow(t, beta - 1.0) / gamma_beta;
    }
    double spacing = 1.0;
    double keep_floor = tolerance * 1e-3 / gamma_beta;
    for (int refinement = 0; refinement < MAX_REFINEMENTS; ++refinement) {
        double *s = NULL, *w = NULL;
        long count = trapezoid_nodes(beta, spacing, tolerance * 0.25, ratio, &s, &w);
        if (count < 0) goto out_of_memory;
        long kept = 0;
        for (long i = 0; i < count; ++i) {
            if (w[i] * exp(-s[i] / ratio) > keep_floor) {
                s[kept] = s[i];
                w[kept] = w[i];
                ++kept;
            }
        }
        /* every PREFILTER-th grid point first (with memory.py's slack), then the whole grid; the
         * first point past the tolerance decides */
        int fits = within_tolerance(s, w, kept, grid, exact, grid_size, PREFILTER, tolerance * (1.0 + 1e-9))
                   && within_tolerance(s, w, kept, grid, exact, grid_size, 1, tolerance);
        if (fits) {
            double scale = pow(horizon, beta - 1.0);
            soe->size = (int)kept;
            soe->exponents = malloc(sizeof(double) * (size_t)(kept > 0 ? kept : 1));
            soe->weights = malloc(sizeof(double) * (size_t)(kept > 0 ? kept : 1));
            if (!soe->exponents || !soe->weights) {
                free(s);
                free(w);
                goto out_of_memory;
            }
            for (long i = 0; i < kept; ++i) {
                soe->exponents[i] = s[i] / horizon;
                soe->weights[i] = w[i] * scale;
            }
            soe->beta = beta;
            soe->min_lag = min_lag;
            soe->horizon = horizon;
            soe->tolerance = tolerance;
            free(s);
            free(w);
            free(grid);
            free(exact);
            return 0;
        }
        free(s);
        free(w);
        spacing *= 0.92;
    }
    free(grid);
    free(exact);
    gb_format_double(number, sizeof number, tolerance);
    snprintf(message, size, "solver.tolerance = %s is out of range: allowed a tolerance the kernel quadrature "
             "reaches (>= 1e-14)", number);
    return -1;
out_of_memory:
    free(grid);
    free(exact);
    gb_soe_free(soe);
    snprintf(message, size, "out of memory building the memory kernel");
    return -1;
}

GB_API void gb_soe_free(gb_soe *soe)
{
    free(soe->exponents);
    free(soe->weights);
    soe->exponents = soe->weights = NULL;
    soe->size = 0;
}

/* memory._exp_mean: (1 - exp(-z)) / z */
static double exp_mean(double z)
{
    if (z > 0.5) return -expm1(-z) / z;
    double acc = 0.0, term = 1.0;
    for (int k = 1; k < 24; ++k) {
        acc += term;
        term = term * (-z) / (k + 1);
    }
    return acc;
}

/* memory._exp_first_moment: (1 - exp(-z) (1 + z)) / z^2 */
static double exp_first_moment(double z)
{
    if (z > 0.5) return (-expm1(-z) - z * exp(-z)) / pow(z, 2.0);
    double acc = 0.0, power = 1.0, factorial = 2.0;
    for (int k = 0; k < 24; ++k) {
        acc += (k + 1) * power / factorial;
        power = power * (-z);
        factorial *= k + 3;
    }
    return acc;
}

GB_API void gb_soe_step_weights(const gb_soe *soe, double h, double *decay, double *phi_prev, double *phi_next)
{
    for (int i = 0; i < soe->size; ++i) {
        double z = soe->exponents[i] * h;
        double mean = exp_mean(z), first = exp_first_moment(z);
        decay[i] = exp(-z);
        phi_prev[i] = h * first;
        phi_next[i] = h * (mean - first);
    }
}

GB_API void gb_local_weights(double beta, double h, double *w_prev, double *w_self)
{
    double scale = pow(h, beta) / tgamma(beta + 2.0);
    *w_prev = beta * scale;
    *w_self = scale;
}
