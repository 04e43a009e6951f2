/* Internals of the native beam model shared by beam_*.c (not part of the FMU's API).
 * The Python function each one mirrors is listed in beam_model.h. */
#ifndef GB_BEAM_INTERNAL_H
#define GB_BEAM_INTERNAL_H

#include "beam_model.h"

#define GB_FAST_CHUNK 8192           /* solver.FAST_CHUNK: steps between checkpoints */
#define GB_STEP_CACHE 4              /* step coefficients kept (per step length h) */
#define GB_MAX_GRID (2 * GB_MAX_MODES)  /* modes.cubic_grid of a beam: 2N points */
#define GB_MESSAGE_SIZE 512
#define GB_SHORT_MESSAGE 256           /* a part of a message (a range, a run's outcome) */

/* kernels.STATUS_* */
#define GB_KERNEL_OK 0
#define GB_KERNEL_ESCAPED 1
#define GB_KERNEL_NO_CONVERGENCE 2

/* solver.RunStatus, plus a run refused before it started (a ParameterError in Python) */
typedef enum gb_run_status {
    GB_RUN_COMPLETED = 0,
    GB_RUN_ESCAPED = 1,
    GB_RUN_STEP_TOO_LARGE = 2,
    GB_RUN_REFUSED = 3
} gb_run_status;

/* The physical inputs of the model (slave.FmuComputation.from_values). */
typedef struct gb_parameters {
    double length, width, thickness, youngs_modulus, density;
    double linear_stiffness, cubic_stiffness, order, viscous_coefficient, depth;
    int damping_measured;
    double damping_modal, kelvin_voigt;
    int mode, modes;
    double drive_position, gauges[GB_GAUGE_COUNT];
    double internal_step, tolerance;
    int escape_refinement;
    double memory_horizon_steps;
} gb_parameters;

/* Scaled system (parameters.ScaledOscillator / modes.ScaledModalSystem) and the output
 * projection (modes.ModalProjection). One mode: damping_ratio[0], cubic, fractional[0]. */
typedef struct gb_system {
    int n;                                   /* modes */
    double damping_ratio[GB_MAX_MODES];
    double stiffness[GB_MAX_MODES];          /* Omega_i^2 (N modes) */
    double fractional[GB_MAX_MODES];         /* b_i */
    double drive[GB_MAX_MODES];              /* d_i (N modes) */
    double coupling[GB_MAX_MODES * GB_MAX_MODES * GB_MAX_MODES * GB_MAX_MODES]; /* kappa_ijkl, n^4 */
    double cubic;                            /* kappa (one mode), kappa_1111 (N modes) */
    /* modes.cubic_grid of the scaled coupling (N modes): c_i(x) = sum_g load_weights[i][g] y_g^3,
     * y_g = sum_j grid_shapes[g][j] x_j, on n_grid = 2N points (restoring.py module docstring) */
    int n_grid;
    double grid_shapes[GB_MAX_GRID][GB_MAX_MODES];
    double load_weights[GB_MAX_MODES][GB_MAX_GRID];
    double order, length_scale, time_scale, force_scale;
    double bead_scale[GB_MAX_MODES];         /* Solver.bead_force_scale (N per scaled unit) */
    double drive_factors[GB_MAX_MODES];      /* Phi_n(xi) */
    double midspan_factors[GB_MAX_MODES];    /* Phi_n(L/2) */
    double strain_factors[GB_GAUGE_COUNT][GB_MAX_MODES]; /* 1/m */
} gb_system;

/* memory.SumOfExponentials (exponents and weights in scaled time). */
typedef struct gb_soe {
    int size;
    double beta, min_lag, horizon, tolerance;
    double *exponents, *weights;
} gb_soe;

/* solver.FastStep of one step length h. */
typedef struct gb_step {
    double h;
    int valid;
    double w_prev, w_self;
    double *decay, *phi_prev, *phi_next, *history_weight;  /* size each, one block */
} gb_step;

/* solver.SolverState (fast memory): x, v, p, v0 (n), memory (n x size, row-major). */
typedef struct gb_solver_state {
    double time, phase;
    double x[GB_MAX_MODES], v[GB_MAX_MODES], p[GB_MAX_MODES], v0[GB_MAX_MODES];
    double *memory;
    int escaped;
} gb_solver_state;

/* The forcing of a segment in scaled units (Solver.scaled_forcing). */
typedef struct gb_forcing {
    double amplitude, omega, constant;
} gb_forcing;

/* What Solver.run returns that the FMU uses (a Trajectory without samples). */
typedef struct gb_segment {
    gb_run_status status;
    long steps;
    double t_escape;                         /* s from the solver's 0; valid when escaped */
    double bead[GB_MAX_MODES];               /* Trajectory.bead_force (N, per mode) */
    char message[GB_SHORT_MESSAGE];
} gb_segment;

/* solver.Solver (ModalSystemSolver for n > 1) with its preallocated work space. */
typedef struct gb_solver {
    gb_system sys;
    gb_soe soe;
    double beta, h, escape_level, step;      /* step: SolverOptions.step (s) */
    int refinement;
    gb_step cache[GB_STEP_CACHE];
    int cache_next;
    double *force;                           /* GB_FAST_CHUNK + 1 scaled forces */
    double *checkpoint[2];                   /* n x size each */
    double *fine;                            /* memory of the escape confirmation run */
    double rotation_step, rotation_cos, rotation_sin;  /* cos, sin of the sine's phase step */
    int rotation_valid;
    unsigned long long fingerprint;          /* of the memory's exponents and weights */
} gb_solver;

/* beam_system.c */
GB_API int gb_modal_system(const gb_parameters *par, gb_system *sys, char *message, size_t size);

/* beam_memory.c */
GB_API int gb_soe_build(gb_soe *soe, double beta, double min_lag, double horizon, double tolerance,
                 char *message, size_t size);
GB_API void gb_soe_free(gb_soe *soe);
GB_API void gb_soe_step_weights(const gb_soe *soe, double h, double *decay, double *phi_prev, double *phi_next);
GB_API void gb_local_weights(double beta, double h, double *w_prev, double *w_self);

/* beam_kernels.c */
GB_API void gb_harmonic_samples(double amplitude, double phase, double phase_step, double cos_step, double sin_step,
                         double constant, long first, double *out, long count);
GB_API int gb_run_fast(double *x, double *v, double *p, double *dv, double *dp, double v0,
                const double *memory_in, double *memory, int size, const double *force, long nodes,
                double h, double zeta, double kappa, double b, const gb_step *c, double escape_level,
                double *history, int fresh, long *steps);
GB_API int gb_run_fast_modes(double *x, double *v, double *p, double *dv, double *dp, const double *v0,
                      const double *memory_in, double *memory, int size, const double *force,
                      long nodes, double h, const gb_system *sys, const gb_step *c,
                      double escape_level, double *history, int fresh, long *steps);

/* beam_solver.c */
GB_API int gb_solver_init(gb_solver *solver, const gb_parameters *par, char *message, size_t size);
GB_API void gb_solver_free(gb_solver *solver);
GB_API void gb_solver_initial_state(const gb_solver *solver, gb_solver_state *state);
GB_API void gb_run_segment(gb_solver *solver, const gb_solver_state *start, gb_solver_state *end,
                    double duration, const gb_forcing *forcing, gb_segment *result);

/* beam_model.c: Python's repr of a float (shortest digits that read back the same). */
GB_API void gb_format_double(char *out, size_t size, double value);
/* fnv-1a 64 of bytes, continued from hash */
GB_API unsigned long long gb_hash(unsigned long long hash, const void *data, size_t size);

#endif /* GB_BEAM_INTERNAL_H */
