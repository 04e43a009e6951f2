/* The beam's Galerkin system and output projection from its parameters (docs/model.md
 * sections 3-4): parameters.BeamSystem.modal, ModalOscillator.scaled, modes.beam_modal_system,
 * modes.ModalSystem.scaled, modes.ModalProjection.of, in the same order of operations. */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "beam_internal.h"

#define GB_PI 3.14159265358979323846
#define NODE_FACTOR 1e-9  /* modes.NODE_FACTOR */

static int refuse(char *message, size_t size, const char *name, double value, const char *allowed)
{
    char number[40];
    gb_format_double(number, sizeof number, value);
    snprintf(message, size, "%s = %s is out of range: allowed %s", name, number, allowed);
    return -1;
}

/* modes.projection_integral divided by L: (1/8) sum over signs of s1 s2 s3 [i + s1 j + s2 k + s3 m = 0] */
static int projection_count(int i, int j, int k, int m)
{
    int total = 0;
    for (int s1 = 1; s1 >= -1; s1 -= 2)
        for (int s2 = 1; s2 >= -1; s2 -= 2)
            for (int s3 = 1; s3 >= -1; s3 -= 2)
                if (i + s1 * j + s2 * k + s3 * m == 0) total += s1 * s2 * s3;
    return total;
}

static double mode_shape(int n, double x, double length)
{
    return sin(n * GB_PI * x / length);
}

static void projection(const gb_parameters *par, gb_system *sys, int first_mode)
{
    double length = par->length;
    double half_thickness = 0.5 * par->thickness;
    for (int i = 0; i < sys->n; ++i) {
        int n = first_mode + i;
        double n_pi_over_l = n * GB_PI / length;
        sys->drive_factors[i] = mode_shape(n, par->drive_position, length);
        sys->midspan_factors[i] = mode_shape(n, 0.5 * length, length);
        for (int g = 0; g < GB_GAUGE_COUNT; ++g)
            sys->strain_factors[g][i] = -half_thickness * pow(n_pi_over_l, 2.0) * mode_shape(n, par->gauges[g], length);
    }
}

static int finite_all(const double *x, int n)
{
    for (int i = 0; i < n; ++i)
        if (!isfinite(x[i])) return 0;
    return 1;
}

/* modes.cubic_grid of the scaled coupling: the trapezoidal rule on the 2N interior points of
 * 2N + 1 intervals, shapes[g][j] = sin((g + 1)(j + 1) pi / (2N + 1)), weights[i][g] =
 * (kappa_iiii 8 / (3 (2N + 1))) shapes[g][i]. cubic_grid takes this form when it reproduces the
 * tensor (to 1e-13 of its largest entry) and falls back to the polarization identities
 * otherwise; the tensor here is always the beam's own (cubic_stiffness P_ijkl, symmetrised and
 * scaled by rows, built above), which the beam form reproduces exactly, so the fallback is
 * never taken and is not mirrored. */
static void cubic_grid(gb_system *sys)
{
    int n = sys->n, intervals = 2 * n + 1;
    sys->n_grid = 2 * n;
    for (int g = 0; g < 2 * n; ++g)
        for (int j = 0; j < n; ++j) sys->grid_shapes[g][j] = sin((double)((g + 1) * (j + 1)) * GB_PI / intervals);
    for (int i = 0; i < n; ++i) {
        double diagonal = sys->coupling[((i * n + i) * n + i) * n + i];
        double factor = diagonal * 8.0 / (3.0 * intervals);
        for (int g = 0; g < 2 * n; ++g) sys->load_weights[i][g] = factor * sys->grid_shapes[g][i];
    }
}

GB_API int gb_modal_system(const gb_parameters *par, gb_system *sys, char *message, size_t size)
{
    double length = par->length;
    char allowed[160], number[40];
    memset(sys, 0, sizeof *sys);
    /* BeamSystem.__post_init__ */
    if (!(0.0 < par->drive_position && par->drive_position < length)) {
        gb_format_double(number, sizeof number, length);
        snprintf(allowed, sizeof allowed, "0 < drive_position < %s m (the beam)", number);
        return refuse(message, size, "drive_position", par->drive_position, allowed);
    }
    for (int g = 0; g < GB_GAUGE_COUNT; ++g) {
        if (!(0.0 <= par->gauges[g] && par->gauges[g] <= length)) {
            char name[32];
            snprintf(name, sizeof name, "gauge_positions[%d]", g + 1);
            gb_format_double(number, sizeof number, length);
            snprintf(allowed, sizeof allowed, "0 <= gauge position <= %s m (on the beam)", number);
            return refuse(message, size, name, par->gauges[g], allowed);
        }
    }
    /* fmu/model.py check_modes and modes.point_force_solver */
    if (!(1 <= par->modes && par->modes <= GB_MAX_MODES)) {
        snprintf(message, size, "modes = %d is out of range: allowed an integer 1 .. %d", par->modes, GB_MAX_MODES);
        return -1;
    }
    if (par->modes > 1 && par->mode != 1) {
        snprintf(message, size, "modes = %d is out of range: allowed 1 when mode = %d (modes = N > 1 takes "
                 "modes 1 .. N; set mode = 1)", par->modes, par->mode);
        return -1;
    }
    if (par->mode < 1) {
        snprintf(message, size, "mode = %d is out of range: allowed an integer >= 1", par->mode);
        return -1;
    }
    sys->n = par->modes;
    if (sys->n == 1 && fabs(mode_shape(par->mode, par->drive_position, length)) < NODE_FACTOR) {
        snprintf(allowed, sizeof allowed, "off the nodes of mode %d (the drive would not excite it)", par->mode);
        return refuse(message, size, "drive_position", par->drive_position, allowed);
    }

    double second_moment = par->width * pow(par->thickness, 3.0) / 12.0;
    double bending_stiffness = par->youngs_modulus * second_moment;
    double area = par->width * par->thickness;
    double mass = par->density * area * length / 2.0;
    double fractional_coefficient = par->viscous_coefficient * length / 2.0;
    double pi4 = pow(GB_PI, 4.0);
    sys->order = par->order;

    if (sys->n == 1) {
        /* BeamSystem.modal, ModalOscillator.scaled */
        long long n = par->mode;
        double n4pi4 = (double)(n * n * n * n) * pi4;
        double c = par->damping_measured ? par->damping_modal
                                         : par->kelvin_voigt * second_moment * n4pi4 / (2.0 * pow(length, 3.0));
        double k = (bending_stiffness * n4pi4 + par->linear_stiffness * pow(length, 4.0)) / (2.0 * pow(length, 3.0));
        double gamma1 = 3.0 * length * par->cubic_stiffness / 8.0;
        if (!(isfinite(mass) && mass > 0.0)) return refuse(message, size, "modal_mass", mass, "> 0");
        if (!(isfinite(c) && c >= 0.0)) return refuse(message, size, "modal_damping", c, ">= 0");
        if (!(isfinite(k) && k > 0.0)) return refuse(message, size, "modal_stiffness", k, "> 0");
        if (!isfinite(gamma1)) return refuse(message, size, "cubic_stiffness", gamma1, "a finite real number");
        if (!(isfinite(fractional_coefficient) && fractional_coefficient >= 0.0))
            return refuse(message, size, "fractional_coefficient", fractional_coefficient, ">= 0");
        double omega0 = sqrt(k / mass);
        double scale = gamma1 != 0.0 ? sqrt(k / fabs(gamma1)) : 1.0;
        double mu = c / (2.0 * mass);
        double beta = fractional_coefficient / mass;
        sys->damping_ratio[0] = mu / omega0;
        sys->cubic = gamma1 * pow(scale, 2.0) / k;
        sys->fractional[0] = beta * pow(omega0, par->order - 2.0);
        sys->stiffness[0] = 1.0;
        sys->coupling[0] = sys->cubic;
        sys->drive[0] = 1.0;
        sys->length_scale = scale;
        sys->time_scale = 1.0 / omega0;
        sys->force_scale = k * scale;
        sys->bead_scale[0] = sys->force_scale;
        projection(par, sys, par->mode);
    } else {
        /* modes.beam_modal_system, ModalSystem.__post_init__ (symmetrised coupling), .scaled */
        int nm = sys->n;
        double m_i[GB_MAX_MODES], c_i[GB_MAX_MODES], k_i[GB_MAX_MODES], phi[GB_MAX_MODES];
        double raw[GB_MAX_MODES * GB_MAX_MODES * GB_MAX_MODES * GB_MAX_MODES];
        double *g = sys->coupling;
        for (int i = 0; i < nm; ++i) {
            double n = (double)(i + 1);
            double n4pi4 = pow(n, 4.0) * pi4;
            m_i[i] = mass;
            c_i[i] = par->damping_measured ? par->damping_modal
                                           : par->kelvin_voigt * second_moment * n4pi4 / (2.0 * pow(length, 3.0));
            k_i[i] = (bending_stiffness * n4pi4 + par->linear_stiffness * pow(length, 4.0)) / (2.0 * pow(length, 3.0));
            phi[i] = sin(n * GB_PI * par->drive_position / length);
        }
        for (int i = 0; i < nm; ++i)
            for (int j = 0; j < nm; ++j)
                for (int k = 0; k < nm; ++k)
                    for (int m = 0; m < nm; ++m)
                        raw[((i * nm + j) * nm + k) * nm + m] =
                            par->cubic_stiffness * (length * projection_count(i + 1, j + 1, k + 1, m + 1) / 8.0);
        /* sum(G.transpose(0, *order) for the 6 orders of (1, 2, 3)) / 6, in itertools order */
        static const int orders[6][3] = {{1, 2, 3}, {1, 3, 2}, {2, 1, 3}, {2, 3, 1}, {3, 1, 2}, {3, 2, 1}};
        for (int i = 0; i < nm; ++i)
            for (int j = 0; j < nm; ++j)
                for (int k = 0; k < nm; ++k)
                    for (int m = 0; m < nm; ++m) {
                        int out[4] = {i, j, k, m};
                        double total = 0.0;
                        for (int o = 0; o < 6; ++o) {
                            /* transpose(0, a, b, c): out axis 1 is input axis a, ... */
                            int in[4];
                            in[0] = i;
                            in[orders[o][0]] = out[1];
                            in[orders[o][1]] = out[2];
                            in[orders[o][2]] = out[3];
                            total += raw[((in[0] * nm + in[1]) * nm + in[2]) * nm + in[3]];
                        }
                        g[((i * nm + j) * nm + k) * nm + m] = total / 6.0;
                    }
        for (int i = 0; i < nm; ++i) {
            char name[40];
            if (!(isfinite(m_i[i]) && m_i[i] > 0.0)) {
                snprintf(name, sizeof name, "modal_mass[%d]", i);
                return refuse(message, size, name, m_i[i], "> 0");
            }
            if (!(isfinite(c_i[i]) && c_i[i] >= 0.0)) {
                snprintf(name, sizeof name, "modal_damping[%d]", i);
                return refuse(message, size, name, c_i[i], ">= 0");
            }
            if (!(isfinite(k_i[i]) && k_i[i] > 0.0)) {
                snprintf(name, sizeof name, "modal_stiffness[%d]", i);
                return refuse(message, size, name, k_i[i], "> 0");
            }
        }
        if (!finite_all(g, nm * nm * nm * nm)) {
            snprintf(message, size, "cubic_coupling = 'non-finite entries' is out of range: allowed finite numbers");
            return -1;
        }
        if (!(isfinite(fractional_coefficient) && fractional_coefficient >= 0.0))
            return refuse(message, size, "fractional_coefficient", fractional_coefficient, ">= 0");
        double m1 = m_i[0], k1 = k_i[0];
        double omega1 = sqrt(k1 / m1);
        double g1111 = g[0];
        double scale = g1111 != 0.0 ? sqrt(k1 / fabs(g1111)) : 1.0;
        double omega1_sq = pow(omega1, 2.0);
        double scale_sq = pow(scale, 2.0);
        for (int i = 0; i < nm; ++i) {
            double mass_ratio = m1 / m_i[i];
            double row = m_i[i] * omega1_sq;
            sys->damping_ratio[i] = c_i[i] / (2.0 * m_i[i] * omega1);
            sys->stiffness[i] = k_i[i] / row;
            sys->fractional[i] = fractional_coefficient * pow(omega1, par->order - 2.0) / m_i[i];
            sys->drive[i] = phi[i] * mass_ratio;
            for (int r = 0; r < nm * nm * nm; ++r) {
                double *entry = &g[i * nm * nm * nm + r];
                *entry = *entry * scale_sq / row;
            }
        }
        sys->cubic = g[0];
        cubic_grid(sys);
        sys->length_scale = scale;
        sys->time_scale = 1.0 / omega1;
        sys->force_scale = k1 * scale;
        for (int i = 0; i < nm; ++i) sys->bead_scale[i] = sys->force_scale * m_i[i] / m1;
        projection(par, sys, 1);
    }
    if (!(isfinite(sys->length_scale) && sys->length_scale > 0.0))
        return refuse(message, size, "length_scale", sys->length_scale, "> 0");
    if (!(isfinite(sys->time_scale) && sys->time_scale > 0.0))
        return refuse(message, size, "time_scale", sys->time_scale, "> 0");
    if (!(isfinite(sys->force_scale) && sys->force_scale > 0.0))
        return refuse(message, size, "force_scale", sys->force_scale, "> 0");
    if (!(isfinite(sys->damping_ratio[0]) && isfinite(sys->fractional[0]) && isfinite(sys->cubic)))
        return refuse(message, size, "damping_ratio", sys->damping_ratio[0], "a finite scaled system");
    return 0;
}
