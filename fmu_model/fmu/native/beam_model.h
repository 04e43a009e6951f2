/* The buried beam of granbeam in C99 + libm: the model behind the native FMU.
 *
 * A fractional-order softening Duffing beam in granular media (docs/model.md
 * sections 1-4) on one Galerkin mode or on modes 1..N coupled by the cubic load,
 * integrated with the fast sum-of-exponentials memory. This is the same algorithm,
 * step for step, as the Python solver; tests/test_native_model.py holds every output
 * equal to it (1e-10 of the output's peak) so the two cannot drift apart.
 *
 * Which C function mirrors which Python function:
 *
 *   public API (beam_model.c)                 Python (fmu_model/...)
 *   gb_create, gb_reset                       fmu/slave.py GranularBeamSlave.__init__ (start values)
 *   gb_set_real/_integer/_boolean             fmu/slave.py GranularBeamSlave._set, validation.py check_value
 *   gb_get_real/_integer/_boolean             fmu/slave.py getters (values, outputs, _min_step)
 *   gb_setup_experiment                       fmu/slave.py GranularBeamSlave.setup_experiment
 *   gb_initialize                             fmu/slave.py exit_initialization_mode, FmuComputation.from_values
 *   gb_do_step                                fmu/slave.py GranularBeamSlave._step + solver.py Solver.run
 *   gb_get_state, gb_set_state                fmu/slave.py _get_fmu_state, _set_fmu_state (Snapshot)
 *   gb_serialize, gb_deserialize              fmu/snapshot.py Snapshot.to_bytes, Snapshot.from_bytes
 *
 *   internals (beam_internal.h)               Python
 *   gb_modal_system (beam_system.c)           parameters.py BeamSystem.modal, ModalOscillator.scaled;
 *                                             modes.py beam_modal_system, coupling_tensor,
 *                                             projection_integral, ModalSystem.scaled,
 *                                             cubic_grid (its beam form only: the C builds
 *                                             the beam's own tensor, which that form
 *                                             reproduces, so cubic_grid's polarization
 *                                             fallback for other tensors is never taken)
 *   gb_projection (beam_system.c)             modes.py ModalProjection.of, observe,
 *                                             bead_point_force
 *   gb_soe_build (beam_memory.c)              memory.py sum_of_exponentials, _trapezoid_nodes, kernel
 *   gb_soe_step_weights (beam_memory.c)       memory.py SumOfExponentials.step_weights, _exp_mean,
 *                                             _exp_first_moment, local_weights
 *   gb_solver_init (beam_solver.c)            solver.py Solver.__init__, modes.py ModalSystemSolver
 *   gb_run_segment (beam_solver.c)            solver.py Solver.run, _run_once, _confirm, _finish,
 *                                             step_coefficients
 *   gb_harmonic_samples (beam_kernels.c)      kernels.py harmonic_samples
 *   gb_run_fast (beam_kernels.c)              kernels.py run_fast (implicit_step, memory_history,
 *                                             advance_memory); restoring.py restoring
 *   gb_run_fast_modes (beam_kernels.c)        kernels.py run_fast_modes (its inline step: the
 *                                             simplified Newton, the LU with partial pivoting,
 *                                             memory_history, advance_memory);
 *                                             restoring.py modal_restoring, grid_values
 *   (not mirrored)                            tangent.py (tangent_steps, orthonormalize) and the
 *                                             tangent block of kernels.py run_fast_modes: the FMU
 *                                             carries no tangent vectors
 *
 * Variables are addressed by the value references of fmu/interface.py (the order of
 * interface.VARIABLES, from 0); GB_VR_* below is that table, and the tests check it
 * name by name against interface.py.
 *
 * Life cycle (the FMI layer enforces the FMI 2.0 state machine; this model only
 * refuses what it cannot do): gb_create -> gb_set_* parameters -> gb_setup_experiment
 * -> gb_initialize (validates, builds the memory) -> gb_set_* inputs and tunables,
 * gb_do_step, gb_get_* outputs, ... -> gb_free. gb_reset returns to just after gb_create.
 *
 * No global mutable state: instances are independent and may live in different
 * threads. Every allocation belongs to a gb_model or a gb_state and is released by
 * gb_free / gb_state_free. Nothing is allocated in gb_do_step.
 *
 * A build's own defaults (granbeam fmu build --set) are not compiled in here: the FMI
 * layer applies them with gb_set_* after gb_create and after gb_reset.
 *
 * Numbers: the same operations in the same order as the Python functions, except the sums
 * over the memory's exponentials (four partial sums, as numba's fastmath may reorder them),
 * the N-mode kernel's sums over modes and grid points (in order here, which numba's fastmath
 * may reorder or contract) and the library functions (libm's exp and tgamma for numpy's and Python's); outputs agree
 * with the Python solver to rounding times the trajectory's sensitivity (tests/test_native_model.py).
 */
#ifndef GB_BEAM_MODEL_H
#define GB_BEAM_MODEL_H

#include <stddef.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Linkage of every gb_* function. Empty (external) when the model is compiled file by
 * file (the tests drive it through ctypes); the FMUs compile it as one translation unit
 * (granbeam_fmi2.c, granbeam_fmi3.c) with GB_API static, so only the fmi2* / fmi3*
 * entry points are external and the sources link beside any other FMU's. */
#ifndef GB_API
#define GB_API
#endif

#define GB_MODEL_VERSION "1"          /* of this API; additive changes keep it */
/* Internal steps one doStep may take when the master declared no stop time (2.4 s of model
 * time at the default internal step; the computing time it bounds is in
 * benchmarks/RESULTS-fmu.md): a longer step is refused at once rather than hold the master
 * for hours. With a stop time the work of a call is bounded by it. */
#define GB_MAX_STEPS_PER_CALL 1000000.0
#define GB_MAX_MODES 5                /* interface.MAX_MODES */
#define GB_GAUGE_COUNT 3              /* interface.GAUGE_COUNT */

/* Value references: the order of fmu/interface.py VARIABLES. */
typedef enum gb_vr {
    GB_VR_BEAM_LENGTH = 0,             /* Real, fixed, m */
    GB_VR_BEAM_WIDTH = 1,              /* Real, fixed, m */
    GB_VR_BEAM_THICKNESS = 2,          /* Real, fixed, m */
    GB_VR_BEAM_YOUNGS_MODULUS = 3,     /* Real, fixed, Pa */
    GB_VR_BEAM_DENSITY = 4,            /* Real, fixed, kg/m3 */
    GB_VR_LOAD_LINEAR_STIFFNESS = 5,   /* Real, fixed, N/m2 */
    GB_VR_LOAD_CUBIC_STIFFNESS = 6,    /* Real, fixed, N/m4 */
    GB_VR_LOAD_ORDER = 7,              /* Real, fixed, 1 < q < 2 */
    GB_VR_LOAD_VISCOUS_COEFFICIENT = 8,/* Real, fixed, N s^q/m2 */
    GB_VR_LOAD_DEPTH = 9,              /* Real, fixed, m */
    GB_VR_DAMPING_MEASURED = 10,       /* Boolean, fixed */
    GB_VR_DAMPING_MODAL = 11,          /* Real, fixed, N s/m */
    GB_VR_DAMPING_KELVIN_VOIGT = 12,   /* Real, fixed, Pa s */
    GB_VR_MODE = 13,                   /* Integer, fixed, >= 1 */
    GB_VR_MODES = 14,                  /* Integer, fixed, 1 .. GB_MAX_MODES */
    GB_VR_DRIVE_POSITION = 15,         /* Real, fixed, m */
    GB_VR_GAUGE_POSITION_1 = 16,       /* Real, fixed, m (gauge_positions[1]) */
    GB_VR_GAUGE_POSITION_2 = 17,       /* Real, fixed, m */
    GB_VR_GAUGE_POSITION_3 = 18,       /* Real, fixed, m */
    GB_VR_SOLVER_INTERNAL_STEP = 19,   /* Real, fixed, s */
    GB_VR_SOLVER_TOLERANCE = 20,       /* Real, fixed, 1e-15 .. 1e-2 */
    GB_VR_SOLVER_ESCAPE_REFINEMENT = 21, /* Integer, fixed, 1 .. 64 */
    GB_VR_SOLVER_MEMORY_HORIZON_STEPS = 22, /* Real, fixed, 10 .. 1e15 */
    GB_VR_SOLVER_MIN_STEP = 23,        /* Real, calculated parameter, s (read only) */
    GB_VR_SOURCE_F0 = 24,              /* Real, tunable, N */
    GB_VR_SOURCE_FREQUENCY = 25,       /* Real, tunable, Hz */
    GB_VR_F_D = 26,                    /* Real, input, N */
    GB_VR_MIDSPAN_DEFLECTION = 27,     /* Real, output, m */
    GB_VR_MIDSPAN_VELOCITY = 28,       /* Real, output, m/s */
    GB_VR_MODAL_DISPLACEMENT = 29,     /* Real, output, m */
    GB_VR_STRAIN_1 = 30,               /* Real, output, m/m (strain[1]) */
    GB_VR_STRAIN_2 = 31,               /* Real, output, m/m */
    GB_VR_STRAIN_3 = 32,               /* Real, output, m/m */
    GB_VR_BEAD_FORCE = 33,             /* Real, output, N */
    GB_VR_ESCAPED = 34,                /* Boolean, output (discrete) */
    GB_VR_COUNT = 35
} gb_vr;

/* FMI base type of a variable. */
typedef enum gb_kind { GB_KIND_NONE = -1, GB_KIND_REAL = 0, GB_KIND_INTEGER = 1, GB_KIND_BOOLEAN = 2 } gb_kind;

/* What a call did. GB_OK .. GB_ERROR have the numbers of fmi2OK .. fmi2Error.
 * GB_ESCAPED and GB_STEP_TOO_LARGE end a doStep early (fmi2Discard): the outputs hold
 * the last state, the run is stopped and further steps return GB_DISCARD until
 * gb_reset or gb_set_state. GB_DISCARD from gb_do_step: the step was refused (below
 * solver.min_step, wrong communication point, stopped run) and nothing changed. */
typedef enum gb_status {
    GB_OK = 0,
    GB_WARNING = 1,
    GB_DISCARD = 2,
    GB_ERROR = 3,
    GB_ESCAPED = 4,        /* RunStatus.ESCAPED: left the potential well, confirmed at a finer step */
    GB_STEP_TOO_LARGE = 5  /* RunStatus.STEP_TOO_LARGE: the internal step failed, a finer one did not */
} gb_status;

/* Messages of the model: status is GB_OK (information) .. GB_ERROR; category is
 * "logAll", "logStatusWarning", "logStatusDiscard" or "logStatusError"; message is
 * one line naming the variable, the value and the allowed range where one is at fault.
 * Called synchronously from the gb_* call that produced it. */
typedef void (*gb_log_fn)(void *user, gb_status status, const char *category, const char *message);

typedef struct gb_model gb_model;   /* one beam: parameters, memory, state, outputs */
typedef struct gb_state gb_state;   /* a copy of everything gb_model holds that changes */

/* A model with every variable at its interface start value, not initialized.
 * log may be NULL (messages are then only kept for gb_last_message). NULL when out of memory. */
GB_API gb_model *gb_create(gb_log_fn log, void *user);
GB_API void gb_free(gb_model *model);                       /* NULL is allowed */
GB_API void gb_reset(gb_model *model);                      /* as just after gb_create (fmi2Reset) */

/* The last message logged at GB_WARNING or worse ("" if none). Valid until the next call. */
GB_API const char *gb_last_message(const gb_model *model);

/* The variable table: name as in interface.py (NULL for an unknown reference), kind. */
GB_API const char *gb_variable_name(unsigned int vr);
GB_API gb_kind gb_variable_kind(unsigned int vr);

/* Set a variable. GB_ERROR, with a logged message and the value unchanged, when the
 * reference is unknown or of another kind, the variable is read only (outputs,
 * solver.min_step), a fixed parameter is set after gb_initialize, or the value is NaN,
 * infinite or out of its range (interface.py; slave.check_value). Booleans: 0 = false. */
GB_API gb_status gb_set_real(gb_model *model, unsigned int vr, double value);
GB_API gb_status gb_set_integer(gb_model *model, unsigned int vr, int value);
GB_API gb_status gb_set_boolean(gb_model *model, unsigned int vr, int value);

/* The checks of gb_set_* without the write: GB_OK if gb_set_* would take the value, else
 * GB_ERROR with the message gb_set_* would log. The FMI layers check a whole array first
 * and write it only if every value is taken (a set is all or nothing). */
GB_API gb_status gb_check_real(const gb_model *model, unsigned int vr, double value);
GB_API gb_status gb_check_integer(const gb_model *model, unsigned int vr, int value);
GB_API gb_status gb_check_boolean(const gb_model *model, unsigned int vr, int value);

/* Get any variable of that kind (parameters, inputs, outputs, solver.min_step). */
GB_API gb_status gb_get_real(const gb_model *model, unsigned int vr, double *value);
GB_API gb_status gb_get_integer(const gb_model *model, unsigned int vr, int *value);
GB_API gb_status gb_get_boolean(const gb_model *model, unsigned int vr, int *value);

/* fmi2SetupExperiment: the FMU time at which the solver's time 0 lies. GB_ERROR if not finite. */
GB_API gb_status gb_setup_experiment(gb_model *model, double start_time);

/* fmi2ExitInitializationMode: check the parameters together (positions on the beam,
 * modes with mode, the drive off the nodes), build the system and the sum-of-
 * exponentials memory, start from rest. GB_ERROR with a message naming the variable;
 * the model then stays uninitialized and may be corrected and initialized again. */
GB_API gb_status gb_initialize(gb_model *model);
GB_API int gb_initialized(const gb_model *model);

/* fmi2DoStep: advance from current_time (must be the model's time) by step_size
 * (>= solver.min_step), with F_d and the sine source (source.F0, source.frequency)
 * held as set before the call. GB_OK, GB_DISCARD (refused, nothing changed),
 * GB_ESCAPED, GB_STEP_TOO_LARGE or GB_ERROR (not initialized). */
GB_API gb_status gb_do_step(gb_model *model, double current_time, double step_size);

GB_API double gb_time(const gb_model *model);      /* FMU time reached (fmi2LastSuccessfulTime) */
GB_API int gb_stopped(const gb_model *model);      /* 1 once escaped or failed (fmi2Terminated) */
/* FMU time at which the beam escaped in the last gb_do_step that returned GB_ESCAPED (the
 * early-return time of FMI 3); the end of that step for GB_STEP_TOO_LARGE. */
GB_API double gb_stop_time_reached(const gb_model *model);
/* Internal steps a doStep of step_size takes (its cost; compare GB_MAX_STEPS_PER_CALL). */
GB_API double gb_internal_steps(const gb_model *model, double step_size);

/* FMU state. gb_get_state copies the model into *state, allocating it when *state is
 * NULL (then release it with gb_state_free); an existing state is overwritten in place.
 * gb_set_state restores a state of any instance of this model: if its fixed parameters
 * differ from the model's, the model is rebuilt from them. A rolled-back step redone
 * from a set state gives the same bits. */
GB_API gb_status gb_get_state(gb_model *model, gb_state **state);
GB_API gb_status gb_set_state(gb_model *model, const gb_state *state);
GB_API void gb_state_free(gb_state *state);                  /* NULL is allowed */

/* Byte form of a state: versioned and checksummed; it records the parameters and
 * the fingerprint of the memory built from them, and gb_deserialize refuses (GB_ERROR,
 * logged) bytes of another version, damaged bytes, or bytes whose memory this
 * build would not rebuild from the same parameters. gb_deserialize allocates *state
 * when it is NULL, as gb_get_state; bytes it refuses leave *state as it was. */
GB_API size_t gb_serialized_size(const gb_state *state);
GB_API gb_status gb_serialize(gb_model *model, const gb_state *state, unsigned char *buffer, size_t size);
GB_API gb_status gb_deserialize(gb_model *model, const unsigned char *buffer, size_t size, gb_state **state);

#ifdef __cplusplus
}
#endif

#endif /* GB_BEAM_MODEL_H */
