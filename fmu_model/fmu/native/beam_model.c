/* The public API of beam_model.h: variables, validation, initialization, the
 * communication step, FMU state and its bytes (fmu/slave.py GranularBeamSlave,
 * FmuComputation, check_value, Snapshot). */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "beam_internal.h"

#define TIME_SLACK 1e-9                /* slave.TIME_SLACK */
#define OUTPUT_COUNT (GB_VR_COUNT - GB_VR_MIDSPAN_DEFLECTION)
#define STATE_MAGIC "GBSTATE"          /* 8 bytes with the terminating zero */
#define STATE_FORMAT 1u                /* version of the byte layout */

typedef enum role { FIXED, TUNABLE, CALCULATED, INPUT, OUTPUT } role;

typedef struct variable {
    const char *name;
    gb_kind kind;
    role role;
    double start;
} variable;

/* interface.VARIABLES: names, kinds, roles and start values (experiment-h45 preset) */
static const variable VARIABLES[GB_VR_COUNT] = {
    {"beam.length", GB_KIND_REAL, FIXED, 0.22},
    {"beam.width", GB_KIND_REAL, FIXED, 0.028},
    {"beam.thickness", GB_KIND_REAL, FIXED, 0.0033},
    {"beam.youngs_modulus", GB_KIND_REAL, FIXED, 210000000000.0},
    {"beam.density", GB_KIND_REAL, FIXED, 7850.0},
    {"load.linear_stiffness", GB_KIND_REAL, FIXED, 2300000.0},
    {"load.cubic_stiffness", GB_KIND_REAL, FIXED, -1600000000000000.0},
    {"load.order", GB_KIND_REAL, FIXED, 1.493},
    {"load.viscous_coefficient", GB_KIND_REAL, FIXED, 47.78},
    {"load.depth", GB_KIND_REAL, FIXED, 0.045},
    {"damping.measured", GB_KIND_BOOLEAN, FIXED, 1.0},
    {"damping.modal", GB_KIND_REAL, FIXED, 5.10912},
    {"damping.kelvin_voigt", GB_KIND_REAL, FIXED, 0.0},
    {"mode", GB_KIND_INTEGER, FIXED, 1.0},
    {"modes", GB_KIND_INTEGER, FIXED, 1.0},
    {"drive_position", GB_KIND_REAL, FIXED, 0.11},
    {"gauge_positions[1]", GB_KIND_REAL, FIXED, 0.095},
    {"gauge_positions[2]", GB_KIND_REAL, FIXED, 0.11},
    {"gauge_positions[3]", GB_KIND_REAL, FIXED, 0.125},
    {"solver.internal_step", GB_KIND_REAL, FIXED, 2.4454559877097736e-06},
    {"solver.tolerance", GB_KIND_REAL, FIXED, 1e-10},
    {"solver.escape_refinement", GB_KIND_INTEGER, FIXED, 4.0},
    {"solver.memory_horizon_steps", GB_KIND_REAL, FIXED, 100000000.0},
    {"solver.min_step", GB_KIND_REAL, CALCULATED, 0.0},
    {"source.F0", GB_KIND_REAL, TUNABLE, 2.0},
    {"source.frequency", GB_KIND_REAL, TUNABLE, 350.0},
    {"F_d", GB_KIND_REAL, INPUT, 0.0},
    {"midspan.deflection", GB_KIND_REAL, OUTPUT, 0.0},
    {"midspan.velocity", GB_KIND_REAL, OUTPUT, 0.0},
    {"modal.displacement", GB_KIND_REAL, OUTPUT, 0.0},
    {"strain[1]", GB_KIND_REAL, OUTPUT, 0.0},
    {"strain[2]", GB_KIND_REAL, OUTPUT, 0.0},
    {"strain[3]", GB_KIND_REAL, OUTPUT, 0.0},
    {"bead_force", GB_KIND_REAL, OUTPUT, 0.0},
    {"escaped", GB_KIND_BOOLEAN, OUTPUT, 0.0},
};

struct gb_model {
    gb_log_fn log;
    void *user;
    double values[GB_VR_COUNT];        /* every variable; outputs and flags included */
    double time, start_time;
    int stopped;                       /* the run cannot go on (escape, solver failure) */
    char stop_message[GB_MESSAGE_SIZE];
    double stop_time_reached;          /* FMU time of the escape of the last step (not state) */
    int initialized;
    gb_solver solver;
    gb_solver_state state[2];          /* the current one and the one a step writes */
    int current;
    char message[2 * GB_MESSAGE_SIZE]; /* the last warning or error */
    char scratch[GB_MESSAGE_SIZE];
};

struct gb_state {
    double values[GB_VR_COUNT];
    double time, start_time;
    int stopped;
    char stop_message[GB_MESSAGE_SIZE];
    int initialized, n, k;
    unsigned long long fingerprint;
    gb_solver_state solver;
    size_t capacity;                   /* doubles in solver.memory */
};

/* ---- helpers ------------------------------------------------------------------ */

GB_API unsigned long long gb_hash(unsigned long long hash, const void *data, size_t size)
{
    const unsigned char *bytes = data;
    for (size_t i = 0; i < size; ++i) {
        hash ^= bytes[i];
        hash *= 1099511628211ULL;
    }
    return hash;
}

GB_API void gb_format_double(char *out, size_t size, double value)
{
    if (isnan(value)) {
        snprintf(out, size, "nan");
        return;
    }
    if (isinf(value)) {
        snprintf(out, size, value > 0 ? "inf" : "-inf");
        return;
    }
    char buffer[40];
    int precision = 1;
    for (; precision < 17; ++precision) {
        snprintf(buffer, sizeof buffer, "%.*e", precision - 1, value);
        if (strtod(buffer, NULL) == value) break;
    }
    snprintf(buffer, sizeof buffer, "%.*e", precision - 1, value);
    /* buffer: [-]d[.ddd]e[+-]XX -> Python's repr: fixed for -4 <= exponent < 16 */
    char digits[24];
    int count = 0, negative = buffer[0] == '-';
    const char *c = buffer + negative;
    for (; *c && *c != 'e'; ++c)
        if (*c != '.') digits[count++] = *c;
    digits[count] = '\0';
    int exponent = atoi(c + 1);
    while (count > 1 && digits[count - 1] == '0') digits[--count] = '\0';
    char text[64];
    int t = 0;
    if (negative) text[t++] = '-';
    if (-4 <= exponent && exponent < 16) {
        if (exponent < 0) {
            text[t++] = '0';
            text[t++] = '.';
            for (int i = 0; i < -exponent - 1; ++i) text[t++] = '0';
            for (int i = 0; i < count; ++i) text[t++] = digits[i];
        } else {
            for (int i = 0; i <= exponent; ++i) text[t++] = i < count ? digits[i] : '0';
            text[t++] = '.';
            if (count > exponent + 1)
                for (int i = exponent + 1; i < count; ++i) text[t++] = digits[i];
            else
                text[t++] = '0';
        }
        text[t] = '\0';
    } else {
        text[t++] = digits[0];
        if (count > 1) {
            text[t++] = '.';
            for (int i = 1; i < count; ++i) text[t++] = digits[i];
        }
        text[t] = '\0';
        snprintf(text + t, sizeof text - (size_t)t, "e%c%02d", exponent < 0 ? '-' : '+', abs(exponent));
    }
    snprintf(out, size, "%s", text);
}

static void emit(const gb_model *model, gb_status status, const char *message)
{
    gb_model *m = (gb_model *)model;  /* the message buffer is not part of the model's value */
    if (status >= GB_WARNING) snprintf(m->message, sizeof m->message, "%s", message);
    if (m->log) {
        const char *category = status == GB_ERROR ? "logStatusError"
                             : status == GB_DISCARD ? "logStatusDiscard"
                             : status == GB_WARNING ? "logStatusWarning" : "logAll";
        m->log(m->user, status, category, message);
    }
}

/* log "name = value is out of range: allowed ..." at GB_ERROR */
static gb_status refuse_real(const gb_model *model, const char *name, double value, const char *allowed)
{
    char number[40], text[GB_MESSAGE_SIZE];
    gb_format_double(number, sizeof number, value);
    snprintf(text, sizeof text, "%s = %s is out of range: allowed %s", name, number, allowed);
    emit(model, GB_ERROR, text);
    return GB_ERROR;
}

static gb_status refuse_integer(const gb_model *model, const char *name, long value, const char *allowed)
{
    char text[GB_MESSAGE_SIZE];
    snprintf(text, sizeof text, "%s = %ld is out of range: allowed %s", name, value, allowed);
    emit(model, GB_ERROR, text);
    return GB_ERROR;
}

static const char *kind_name(gb_kind kind)
{
    return kind == GB_KIND_REAL ? "Real" : kind == GB_KIND_INTEGER ? "Integer" : "Boolean";
}

/* slave.check_value: the range of one value (NULL when valid), into allowed */
static const char *value_range(unsigned int vr, double value)
{
    const variable *v = &VARIABLES[vr];
    if (v->kind == GB_KIND_REAL && !isfinite(value)) return "a finite real number";
    switch (vr) {
    case GB_VR_BEAM_LENGTH: case GB_VR_BEAM_WIDTH: case GB_VR_BEAM_THICKNESS: case GB_VR_BEAM_YOUNGS_MODULUS:
    case GB_VR_BEAM_DENSITY:
        return value > 0.0 ? NULL : "> 0";
    case GB_VR_SOLVER_INTERNAL_STEP: /* > 0 (SolverOptions), then interface.MIN/MAX_INTERNAL_STEP */
        if (!(value > 0.0)) return "> 0";
        return 1e-9 <= value && value <= 1e-3 ? NULL : "1e-09 .. 0.001";
    case GB_VR_LOAD_LINEAR_STIFFNESS: case GB_VR_LOAD_VISCOUS_COEFFICIENT: case GB_VR_LOAD_DEPTH:
    case GB_VR_DAMPING_MODAL: case GB_VR_DAMPING_KELVIN_VOIGT: case GB_VR_DRIVE_POSITION:
    case GB_VR_GAUGE_POSITION_1: case GB_VR_GAUGE_POSITION_2: case GB_VR_GAUGE_POSITION_3:
    case GB_VR_SOURCE_F0: case GB_VR_SOURCE_FREQUENCY:
        return value >= 0.0 ? NULL : ">= 0";
    case GB_VR_LOAD_ORDER:
        return 1.0 < value && value < 2.0 ? NULL : "1.0 < load.order < 2.0";
    case GB_VR_SOLVER_TOLERANCE:
        return 1e-15 <= value && value <= 1e-2 ? NULL : "1e-15 <= tolerance <= 1e-2";
    case GB_VR_SOLVER_MEMORY_HORIZON_STEPS:
        return 10.0 <= value && value <= 1e15 ? NULL : "10 .. 1e15";
    case GB_VR_MODE:
        return value >= 1.0 ? NULL : "an integer >= 1";
    case GB_VR_MODES:
        return 1.0 <= value && value <= GB_MAX_MODES ? NULL : "an integer 1 .. 5";
    case GB_VR_SOLVER_ESCAPE_REFINEMENT:
        return 1.0 <= value && value <= 64.0 ? NULL : "an integer 1 .. 64";
    default:
        return NULL;
    }
}

static double min_step(const gb_model *model)
{
    return model->values[GB_VR_SOLVER_INTERNAL_STEP] / model->values[GB_VR_SOLVER_ESCAPE_REFINEMENT];
}

/* ---- life cycle ------------------------------------------------------------------ */

static void release_solver(gb_model *model)
{
    if (model->initialized) {
        gb_solver_free(&model->solver);
        free(model->state[0].memory);
        free(model->state[1].memory);
        model->state[0].memory = model->state[1].memory = NULL;
        model->initialized = 0;
    }
}

static void clear_outputs(gb_model *model)
{
    for (int vr = GB_VR_MIDSPAN_DEFLECTION; vr < GB_VR_COUNT; ++vr) model->values[vr] = 0.0;
}

GB_API gb_model *gb_create(gb_log_fn log, void *user)
{
    gb_model *model = calloc(1, sizeof *model);
    if (!model) return NULL;
    model->log = log;
    model->user = user;
    gb_reset(model);
    return model;
}

GB_API void gb_reset(gb_model *model)
{
    if (!model) return;
    release_solver(model);
    for (int vr = 0; vr < GB_VR_COUNT; ++vr) model->values[vr] = VARIABLES[vr].start;
    clear_outputs(model);
    model->time = model->start_time = 0.0;
    model->stopped = 0;
    model->stop_message[0] = '\0';
    model->message[0] = '\0';
    model->current = 0;
}

GB_API void gb_free(gb_model *model)
{
    if (!model) return;
    release_solver(model);
    free(model);
}

GB_API const char *gb_last_message(const gb_model *model)
{
    return model ? model->message : "";
}

GB_API const char *gb_variable_name(unsigned int vr)
{
    return vr < GB_VR_COUNT ? VARIABLES[vr].name : NULL;
}

GB_API gb_kind gb_variable_kind(unsigned int vr)
{
    return vr < GB_VR_COUNT ? VARIABLES[vr].kind : GB_KIND_NONE;
}

/* ---- variables ------------------------------------------------------------------ */

static gb_status check_reference(const gb_model *model, unsigned int vr, gb_kind kind)
{
    if (vr >= GB_VR_COUNT || VARIABLES[vr].kind != kind) {
        char allowed[96];
        snprintf(allowed, sizeof allowed, "references of this FMU's %s variables", kind_name(kind));
        return refuse_integer(model, "valueReference", (long)vr, allowed);
    }
    return GB_OK;
}

/* Whether variable vr of this kind may take value now (GB_ERROR with the message if not);
 * *value becomes the value stored (a boolean as 0 or 1). */
static gb_status admit(const gb_model *model, unsigned int vr, double *value_io, gb_kind kind)
{
    if (!model) return GB_ERROR;
    double value = *value_io;
    if (check_reference(model, vr, kind) != GB_OK) return GB_ERROR;
    const variable *v = &VARIABLES[vr];
    char allowed[GB_SHORT_MESSAGE];
    if (v->role == OUTPUT || v->role == CALCULATED) {
        snprintf(allowed, sizeof allowed, "nothing: %s is computed by the FMU (read-only)", v->name);
        return kind == GB_KIND_REAL ? refuse_real(model, v->name, value, allowed)
                                    : refuse_integer(model, v->name, (long)value, allowed);
    }
    if (v->role == FIXED && model->initialized) {
        char number[40];
        if (kind == GB_KIND_REAL) gb_format_double(number, sizeof number, model->values[vr]);
        else if (kind == GB_KIND_BOOLEAN) snprintf(number, sizeof number, "%s", model->values[vr] ? "True" : "False");
        else snprintf(number, sizeof number, "%ld", (long)model->values[vr]);
        snprintf(allowed, sizeof allowed, "the value set before initialization (%s); fixed parameters change only "
                 "with fmi2Reset", number);
        return kind == GB_KIND_REAL ? refuse_real(model, v->name, value, allowed)
                                    : refuse_integer(model, v->name, (long)value, allowed);
    }
    if (kind == GB_KIND_BOOLEAN) value = value != 0.0;
    const char *range = value_range(vr, value);
    if (range) {
        return kind == GB_KIND_REAL ? refuse_real(model, v->name, value, range)
                                    : refuse_integer(model, v->name, (long)value, range);
    }
    *value_io = value;
    return GB_OK;
}

static gb_status set_value(gb_model *model, unsigned int vr, double value, gb_kind kind)
{
    if (admit(model, vr, &value, kind) != GB_OK) return GB_ERROR;
    model->values[vr] = value;
    return GB_OK;
}

GB_API gb_status gb_check_real(const gb_model *model, unsigned int vr, double value)
{
    return admit(model, vr, &value, GB_KIND_REAL);
}

GB_API gb_status gb_check_integer(const gb_model *model, unsigned int vr, int value)
{
    double x = (double)value;
    return admit(model, vr, &x, GB_KIND_INTEGER);
}

GB_API gb_status gb_check_boolean(const gb_model *model, unsigned int vr, int value)
{
    double x = value ? 1.0 : 0.0;
    return admit(model, vr, &x, GB_KIND_BOOLEAN);
}

GB_API gb_status gb_set_real(gb_model *model, unsigned int vr, double value)
{
    return set_value(model, vr, value, GB_KIND_REAL);
}

GB_API gb_status gb_set_integer(gb_model *model, unsigned int vr, int value)
{
    return set_value(model, vr, (double)value, GB_KIND_INTEGER);
}

GB_API gb_status gb_set_boolean(gb_model *model, unsigned int vr, int value)
{
    return set_value(model, vr, value ? 1.0 : 0.0, GB_KIND_BOOLEAN);
}

static gb_status get_value(const gb_model *model, unsigned int vr, gb_kind kind, double *value)
{
    if (!model || !value) return GB_ERROR;
    if (check_reference(model, vr, kind) != GB_OK) return GB_ERROR;
    *value = vr == GB_VR_SOLVER_MIN_STEP ? min_step(model) : model->values[vr];
    return GB_OK;
}

GB_API gb_status gb_get_real(const gb_model *model, unsigned int vr, double *value)
{
    return get_value(model, vr, GB_KIND_REAL, value);
}

GB_API gb_status gb_get_integer(const gb_model *model, unsigned int vr, int *value)
{
    double x = 0.0;
    gb_status status = get_value(model, vr, GB_KIND_INTEGER, &x);
    if (status == GB_OK && value) *value = (int)x;
    return status;
}

GB_API gb_status gb_get_boolean(const gb_model *model, unsigned int vr, int *value)
{
    double x = 0.0;
    gb_status status = get_value(model, vr, GB_KIND_BOOLEAN, &x);
    if (status == GB_OK && value) *value = x != 0.0;
    return status;
}

/* ---- initialization ------------------------------------------------------------------ */

static void parameters_of(const double *values, gb_parameters *par)
{
    par->length = values[GB_VR_BEAM_LENGTH];
    par->width = values[GB_VR_BEAM_WIDTH];
    par->thickness = values[GB_VR_BEAM_THICKNESS];
    par->youngs_modulus = values[GB_VR_BEAM_YOUNGS_MODULUS];
    par->density = values[GB_VR_BEAM_DENSITY];
    par->linear_stiffness = values[GB_VR_LOAD_LINEAR_STIFFNESS];
    par->cubic_stiffness = values[GB_VR_LOAD_CUBIC_STIFFNESS];
    par->order = values[GB_VR_LOAD_ORDER];
    par->viscous_coefficient = values[GB_VR_LOAD_VISCOUS_COEFFICIENT];
    par->depth = values[GB_VR_LOAD_DEPTH];
    par->damping_measured = values[GB_VR_DAMPING_MEASURED] != 0.0;
    par->damping_modal = values[GB_VR_DAMPING_MODAL];
    par->kelvin_voigt = values[GB_VR_DAMPING_KELVIN_VOIGT];
    par->mode = (int)values[GB_VR_MODE];
    par->modes = (int)values[GB_VR_MODES];
    par->drive_position = values[GB_VR_DRIVE_POSITION];
    for (int g = 0; g < GB_GAUGE_COUNT; ++g) par->gauges[g] = values[GB_VR_GAUGE_POSITION_1 + g];
    par->internal_step = values[GB_VR_SOLVER_INTERNAL_STEP];
    par->tolerance = values[GB_VR_SOLVER_TOLERANCE];
    par->escape_refinement = (int)values[GB_VR_SOLVER_ESCAPE_REFINEMENT];
    par->memory_horizon_steps = values[GB_VR_SOLVER_MEMORY_HORIZON_STEPS];
}

/* Every fixed, tunable and input value in range, then the solver (FmuComputation.from_values). */
static int build_solver(const gb_model *model, const double *values, gb_solver *solver)
{
    for (unsigned int vr = 0; vr < GB_VR_COUNT; ++vr) {
        role r = VARIABLES[vr].role;
        if (r == OUTPUT || r == CALCULATED) continue;
        const char *range = value_range(vr, values[vr]);
        if (range) {
            if (VARIABLES[vr].kind == GB_KIND_REAL) refuse_real(model, VARIABLES[vr].name, values[vr], range);
            else refuse_integer(model, VARIABLES[vr].name, (long)values[vr], range);
            return -1;
        }
    }
    gb_parameters par;
    char text[GB_MESSAGE_SIZE];
    parameters_of(values, &par);
    if (gb_solver_init(solver, &par, text, sizeof text) != 0) {
        emit(model, GB_ERROR, text);
        return -1;
    }
    return 0;
}

static int allocate_states(gb_model *model)
{
    size_t count = (size_t)(model->solver.sys.n * model->solver.soe.size);
    model->state[0].memory = calloc(count ? count : 1, sizeof(double));
    model->state[1].memory = calloc(count ? count : 1, sizeof(double));
    return model->state[0].memory && model->state[1].memory ? 0 : -1;
}

/* FmuComputation.outputs: the real outputs of the current state; non-finite ones are kept */
static void update_outputs(gb_model *model, const double *bead)
{
    const gb_system *s = &model->solver.sys;
    const gb_solver_state *st = &model->state[model->current];
    double u[GB_MAX_MODES], v[GB_MAX_MODES], out[OUTPUT_COUNT];
    for (int i = 0; i < s->n; ++i) {
        u[i] = st->x[i] * s->length_scale;
        v[i] = st->v[i] * s->length_scale / s->time_scale;
    }
    double midspan = 0.0, velocity = 0.0;
    for (int i = 0; i < s->n; ++i) {
        midspan += s->midspan_factors[i] * u[i];
        velocity += s->midspan_factors[i] * v[i];
    }
    out[0] = midspan;
    out[1] = velocity;
    out[2] = u[0];
    for (int g = 0; g < GB_GAUGE_COUNT; ++g) {
        double strain = 0.0;
        for (int i = 0; i < s->n; ++i) strain += s->strain_factors[g][i] * u[i];
        out[3 + g] = strain;
    }
    if (s->n == 1) {
        out[6] = -bead[0] / s->drive_factors[0];
    } else {
        double pb = 0.0, pp = 0.0;
        for (int i = 0; i < s->n; ++i) {
            pb += s->drive_factors[i] * bead[i];
            pp += s->drive_factors[i] * s->drive_factors[i];
        }
        out[6] = -pb / pp;
    }
    for (int i = 0; i < 7; ++i) {
        if (!isfinite(out[i])) {
            char text[GB_MESSAGE_SIZE], number[40];
            gb_format_double(number, sizeof number, model->time);
            snprintf(text, sizeof text, "non-finite outputs at t = %s kept at their last values", number);
            emit(model, GB_WARNING, text);
            return;
        }
    }
    for (int i = 0; i < 7; ++i) model->values[GB_VR_MIDSPAN_DEFLECTION + i] = out[i];
}

GB_API gb_status gb_setup_experiment(gb_model *model, double start_time)
{
    if (!model) return GB_ERROR;
    if (!isfinite(start_time)) return refuse_real(model, "startTime", start_time, "a finite real number");
    model->time = model->start_time = start_time;
    return GB_OK;
}

GB_API gb_status gb_initialize(gb_model *model)
{
    if (!model) return GB_ERROR;
    release_solver(model);
    if (build_solver(model, model->values, &model->solver) != 0) return GB_ERROR;
    model->initialized = 1;
    if (allocate_states(model) != 0) {
        release_solver(model);
        emit(model, GB_ERROR, "out of memory allocating the solver state");
        return GB_ERROR;
    }
    model->current = 0;
    gb_solver_initial_state(&model->solver, &model->state[0]);
    model->stopped = 0;
    model->stop_message[0] = '\0';
    clear_outputs(model);
    double rest[GB_MAX_MODES] = {0.0};
    update_outputs(model, rest);
    return GB_OK;
}

GB_API int gb_initialized(const gb_model *model)
{
    return model && model->initialized;
}

GB_API double gb_time(const gb_model *model)
{
    return model ? model->time : 0.0;
}

GB_API int gb_stopped(const gb_model *model)
{
    return model && model->stopped;
}

GB_API double gb_stop_time_reached(const gb_model *model)
{
    return model ? model->stop_time_reached : 0.0;
}

GB_API double gb_internal_steps(const gb_model *model, double step_size)
{
    if (!model || !(step_size > 0.0)) return 0.0;
    return ceil(step_size / model->values[GB_VR_SOLVER_INTERNAL_STEP]);
}

/* ---- the communication step ------------------------------------------------------------------ */

static gb_status discard(gb_model *model, double current_time, const char *what)
{
    char number[40];
    gb_format_double(number, sizeof number, current_time);
    snprintf(model->scratch, sizeof model->scratch, "doStep at t = %s: %s", number, what);
    emit(model, GB_DISCARD, model->scratch);
    return GB_DISCARD;
}

GB_API gb_status gb_do_step(gb_model *model, double current_time, double step_size)
{
    if (!model) return GB_ERROR;
    char text[GB_MESSAGE_SIZE], number[40], other[40];
    if (!model->initialized) {
        gb_format_double(number, sizeof number, current_time);
        snprintf(text, sizeof text, "doStep = %s is out of range: allowed a call after fmi2ExitInitializationMode",
                 number);
        emit(model, GB_ERROR, text);
        return GB_ERROR;
    }
    if (model->stopped) {
        gb_format_double(number, sizeof number, current_time);
        char refused[GB_MESSAGE_SIZE + 128];
        snprintf(refused, sizeof refused, "doStep at t = %s refused: %s; call fmi2Reset", number, model->stop_message);
        emit(model, GB_DISCARD, refused);
        return GB_DISCARD;
    }
    if (!isfinite(step_size)) {
        gb_format_double(number, sizeof number, step_size);
        snprintf(text, sizeof text, "communicationStepSize = %s is out of range: allowed a finite real number", number);
        return discard(model, current_time, text);
    }
    double smallest = min_step(model);
    if (!(step_size >= smallest * (1.0 - 1e-9))) {
        gb_format_double(number, sizeof number, step_size);
        snprintf(text, sizeof text, "communicationStepSize = %s is out of range: allowed >= solver.min_step = %.6g s "
                 "(solver.internal_step / solver.escape_refinement); raise solver.escape_refinement (<= 64) or "
                 "lower solver.internal_step", number, smallest);
        return discard(model, current_time, text);
    }
    if (!isfinite(current_time)) {
        gb_format_double(number, sizeof number, current_time);
        snprintf(text, sizeof text, "currentCommunicationPoint = %s is out of range: allowed a finite real number",
                 number);
        return discard(model, current_time, text);
    }
    double now = current_time;
    if (fabs(now - model->time) > TIME_SLACK * fmax(step_size, fabs(now))) {
        gb_format_double(number, sizeof number, current_time);
        gb_format_double(other, sizeof other, model->time);
        snprintf(text, sizeof text, "currentCommunicationPoint = %s is out of range: allowed the FMU's time %s (go "
                 "back with fmi2SetFMUstate)", number, other);
        return discard(model, current_time, text);
    }
    /* FmuComputation.drive, held_force, Solver.scaled_forcing */
    const gb_system *s = &model->solver.sys;
    double f0 = model->values[GB_VR_SOURCE_F0], frequency = model->values[GB_VR_SOURCE_FREQUENCY];
    double amplitude = s->n == 1 ? f0 * s->drive_factors[0] : f0;
    double held = s->n == 1 ? model->values[GB_VR_F_D] * s->drive_factors[0] : model->values[GB_VR_F_D];
    gb_forcing forcing;
    forcing.amplitude = amplitude / s->force_scale;
    forcing.omega = 2.0 * 3.14159265358979323846 * frequency * s->time_scale;
    forcing.constant = held / s->force_scale;

    gb_segment segment;
    const gb_solver_state *start = &model->state[model->current];
    gb_solver_state *end = &model->state[1 - model->current];
    gb_run_segment(&model->solver, start, end, step_size, &forcing, &segment);
    switch (segment.status) {
    case GB_RUN_REFUSED:
        return discard(model, current_time, segment.message);
    case GB_RUN_COMPLETED:
        model->current = 1 - model->current;
        model->time = now + step_size;
        update_outputs(model, segment.bead);
        return GB_OK;
    case GB_RUN_ESCAPED:
        model->current = 1 - model->current;
        model->time = now + step_size;
        update_outputs(model, segment.bead);
        model->values[GB_VR_ESCAPED] = 1.0;
        model->stopped = 1;
        model->stop_time_reached = model->start_time + segment.t_escape;
        snprintf(model->stop_message, sizeof model->stop_message,
                 "the beam escaped from the potential well at t = %.9g s (%s)", model->start_time + segment.t_escape,
                 segment.message);
        emit(model, GB_DISCARD, model->stop_message);
        return GB_ESCAPED;
    default:
        model->time = now + step_size;
        model->stopped = 1;
        model->stop_time_reached = model->time;
        gb_format_double(number, sizeof number, now);
        snprintf(model->stop_message, sizeof model->stop_message, "the solver failed in the step from t = %s: %s",
                 number, segment.message);
        emit(model, GB_DISCARD, model->stop_message);
        return GB_STEP_TOO_LARGE;
    }
}

/* ---- FMU state ------------------------------------------------------------------ */

static int fixed_equal(const double *a, const double *b)
{
    for (unsigned int vr = 0; vr < GB_VR_COUNT; ++vr)
        if (VARIABLES[vr].role == FIXED && !(a[vr] == b[vr])) return 0;
    return 1;
}

static int reserve(gb_state *state, size_t count)
{
    if (state->capacity >= count && state->solver.memory) return 0;
    double *memory = realloc(state->solver.memory, sizeof(double) * (count ? count : 1));
    if (!memory) return -1;
    state->solver.memory = memory;
    state->capacity = count;
    return 0;
}

GB_API gb_status gb_get_state(gb_model *model, gb_state **state)
{
    if (!model || !state) return GB_ERROR;
    int fresh = *state == NULL;
    if (fresh) {
        *state = calloc(1, sizeof **state);
        if (!*state) {
            emit(model, GB_ERROR, "out of memory copying the FMU state");
            return GB_ERROR;
        }
    }
    gb_state *st = *state;
    size_t count = model->initialized ? (size_t)(model->solver.sys.n * model->solver.soe.size) : 0;
    if (reserve(st, count) != 0) {
        if (fresh) {
            gb_state_free(st);
            *state = NULL;
        }
        emit(model, GB_ERROR, "out of memory copying the FMU state");
        return GB_ERROR;
    }
    memcpy(st->values, model->values, sizeof st->values);
    st->time = model->time;
    st->start_time = model->start_time;
    st->stopped = model->stopped;
    memcpy(st->stop_message, model->stop_message, sizeof st->stop_message);
    st->initialized = model->initialized;
    st->n = model->initialized ? model->solver.sys.n : 0;
    st->k = model->initialized ? model->solver.soe.size : 0;
    st->fingerprint = model->initialized ? model->solver.fingerprint : 0;
    if (model->initialized) {
        const gb_solver_state *from = &model->state[model->current];
        double *memory = st->solver.memory;
        st->solver = *from;
        st->solver.memory = memory;
        memcpy(memory, from->memory, sizeof(double) * count);
    }
    return GB_OK;
}

static gb_status refuse_state(const gb_model *model, const char *value, const char *allowed)
{
    char text[GB_MESSAGE_SIZE];
    snprintf(text, sizeof text, "FMU state = '%s' is out of range: allowed %s", value, allowed);
    emit(model, GB_ERROR, text);
    return GB_ERROR;
}

static gb_status check_signature(const gb_model *model, const gb_solver *solver, const gb_state *st)
{
    if (st->n != solver->sys.n || st->k != solver->soe.size || st->fingerprint != solver->fingerprint) {
        char have[40], want[80];
        snprintf(have, sizeof have, "%016llx", st->fingerprint);
        snprintf(want, sizeof want, "a state of solver %016llx (the memory these parameters build)",
                 solver->fingerprint);
        return refuse_state(model, have, want);
    }
    return GB_OK;
}

GB_API gb_status gb_set_state(gb_model *model, const gb_state *state)
{
    if (!model) return GB_ERROR;
    if (!state) return refuse_state(model, "NULL", "a state of this FMU");
    if (state->initialized) {
        if (!(model->initialized && fixed_equal(model->values, state->values))) {
            gb_solver solver;
            if (build_solver(model, state->values, &solver) != 0) return GB_ERROR;
            if (check_signature(model, &solver, state) != GB_OK) {
                gb_solver_free(&solver);
                return GB_ERROR;
            }
            release_solver(model);
            model->solver = solver;
            model->initialized = 1;
            if (allocate_states(model) != 0) {
                release_solver(model);
                emit(model, GB_ERROR, "out of memory allocating the solver state");
                return GB_ERROR;
            }
        } else if (check_signature(model, &model->solver, state) != GB_OK) {
            return GB_ERROR;
        }
        gb_solver_state *to = &model->state[model->current];
        double *memory = to->memory;
        *to = state->solver;
        to->memory = memory;
        memcpy(memory, state->solver.memory, sizeof(double) * (size_t)(state->n * state->k));
    } else {
        for (unsigned int vr = 0; vr < GB_VR_COUNT; ++vr) {
            role r = VARIABLES[vr].role;
            if (r == OUTPUT || r == CALCULATED) continue;
            const char *range = value_range(vr, state->values[vr]);
            if (range) return refuse_state(model, VARIABLES[vr].name, range);
        }
        release_solver(model);
    }
    memcpy(model->values, state->values, sizeof model->values);
    model->time = state->time;
    model->start_time = state->start_time;
    model->stopped = state->stopped;
    memcpy(model->stop_message, state->stop_message, sizeof model->stop_message);
    return GB_OK;
}

GB_API void gb_state_free(gb_state *state)
{
    if (!state) return;
    free(state->solver.memory);
    free(state);
}

/* ---- bytes: little-endian, fixed layout, fnv-1a checksum at the end ------------------ */

static size_t state_bytes(int n, int k, size_t message)
{
    return 8 + 4 * 7 + 8                       /* magic; format, n, k, initialized, stopped, escaped, length; fp */
         + 8 * (GB_VR_COUNT + 2) + message      /* values, time, start time; stop message */
         + 8 * (2 + 4 * (size_t)n + (size_t)n * (size_t)k) + 8;  /* solver state; checksum */
}

GB_API size_t gb_serialized_size(const gb_state *state)
{
    if (!state) return 0;
    return state_bytes(state->n, state->k, strlen(state->stop_message));
}

static unsigned char *put_u32(unsigned char *b, uint32_t x)
{
    for (int i = 0; i < 4; ++i) b[i] = (unsigned char)(x >> (8 * i));
    return b + 4;
}

static unsigned char *put_u64(unsigned char *b, uint64_t x)
{
    for (int i = 0; i < 8; ++i) b[i] = (unsigned char)(x >> (8 * i));
    return b + 8;
}

static unsigned char *put_f64(unsigned char *b, double x)
{
    uint64_t bits;
    memcpy(&bits, &x, 8);
    return put_u64(b, bits);
}

static uint32_t get_u32(const unsigned char **b)
{
    uint32_t x = 0;
    for (int i = 0; i < 4; ++i) x |= (uint32_t)(*b)[i] << (8 * i);
    *b += 4;
    return x;
}

static uint64_t get_u64(const unsigned char **b)
{
    uint64_t x = 0;
    for (int i = 0; i < 8; ++i) x |= (uint64_t)(*b)[i] << (8 * i);
    *b += 8;
    return x;
}

static double get_f64(const unsigned char **b)
{
    uint64_t bits = get_u64(b);
    double x;
    memcpy(&x, &bits, 8);
    return x;
}

GB_API gb_status gb_serialize(gb_model *model, const gb_state *state, unsigned char *buffer, size_t size)
{
    if (!state || !buffer) {
        if (model) emit(model, GB_ERROR, "SerializeFMUstate: no state or no buffer");
        return GB_ERROR;
    }
    size_t message = strlen(state->stop_message);
    size_t need = state_bytes(state->n, state->k, message);
    if (size < need) {
        if (model) refuse_integer(model, "size", (long)size, "at least fmi2SerializedFMUstateSize bytes");
        return GB_ERROR;
    }
    unsigned char *b = buffer;
    memcpy(b, STATE_MAGIC, 8);
    b += 8;
    b = put_u32(b, STATE_FORMAT);
    b = put_u32(b, (uint32_t)state->n);
    b = put_u32(b, (uint32_t)state->k);
    b = put_u32(b, (uint32_t)state->initialized);
    b = put_u32(b, (uint32_t)state->stopped);
    b = put_u32(b, (uint32_t)(state->initialized ? state->solver.escaped : 0));
    b = put_u32(b, (uint32_t)message);
    b = put_u64(b, state->fingerprint);
    for (int vr = 0; vr < GB_VR_COUNT; ++vr) b = put_f64(b, state->values[vr]);
    b = put_f64(b, state->time);
    b = put_f64(b, state->start_time);
    memcpy(b, state->stop_message, message);
    b += message;
    const gb_solver_state *s = &state->solver;
    int n = state->n;
    b = put_f64(b, state->initialized ? s->time : 0.0);
    b = put_f64(b, state->initialized ? s->phase : 0.0);
    for (int i = 0; i < n; ++i) b = put_f64(b, s->x[i]);
    for (int i = 0; i < n; ++i) b = put_f64(b, s->v[i]);
    for (int i = 0; i < n; ++i) b = put_f64(b, s->p[i]);
    for (int i = 0; i < n; ++i) b = put_f64(b, s->v0[i]);
    for (long i = 0; i < (long)n * state->k; ++i) b = put_f64(b, s->memory[i]);
    b = put_u64(b, gb_hash(1469598103934665603ULL, buffer, (size_t)(b - buffer)));
    return GB_OK;
}

GB_API gb_status gb_deserialize(gb_model *model, const unsigned char *buffer, size_t size, gb_state **state)
{
    if (!model || !state) return GB_ERROR;
    char number[40];
    snprintf(number, sizeof number, "%lu bytes", (unsigned long)size);
    const char *expected = "bytes made by this FMU's state serialisation (fmi2SerializeFMUstate or fmi3SerializeFMUState; granbeam native state format 1)";
    if (!buffer || size < state_bytes(0, 0, 0) || memcmp(buffer, STATE_MAGIC, 8) != 0)
        return refuse_state(model, number, expected);
    const unsigned char *b = buffer + 8;
    uint32_t format = get_u32(&b), n = get_u32(&b), k = get_u32(&b), initialized = get_u32(&b);
    uint32_t stopped = get_u32(&b), escaped = get_u32(&b), message = get_u32(&b);
    uint64_t fingerprint = get_u64(&b);
    if (format != STATE_FORMAT) {
        snprintf(number, sizeof number, "format %u", (unsigned)format);
        return refuse_state(model, number, expected);
    }
    if (n > GB_MAX_MODES || k > 100000 || message >= GB_MESSAGE_SIZE || initialized > 1 || (initialized && n < 1) ||
        (!initialized && (n || k)) || state_bytes((int)n, (int)k, message) != size)
        return refuse_state(model, number, expected);
    const unsigned char *tail = buffer + size - 8;
    if (gb_hash(1469598103934665603ULL, buffer, size - 8) != get_u64(&tail))
        return refuse_state(model, "damaged bytes (checksum)", expected);
    /* into a new state, so bytes refused below leave the caller's *state as it was */
    gb_state *st = calloc(1, sizeof *st);
    if (!st) {
        emit(model, GB_ERROR, "out of memory reading the FMU state");
        return GB_ERROR;
    }
    if (reserve(st, (size_t)n * k) != 0) {
        gb_state_free(st);
        emit(model, GB_ERROR, "out of memory reading the FMU state");
        return GB_ERROR;
    }
    st->n = (int)n;
    st->k = (int)k;
    st->initialized = (int)initialized;
    st->stopped = (int)stopped;
    st->fingerprint = fingerprint;
    for (int vr = 0; vr < GB_VR_COUNT; ++vr) st->values[vr] = get_f64(&b);
    st->time = get_f64(&b);
    st->start_time = get_f64(&b);
    memcpy(st->stop_message, b, message);
    st->stop_message[message] = '\0';
    b += message;
    gb_solver_state *s = &st->solver;
    s->time = get_f64(&b);
    s->phase = get_f64(&b);
    for (int i = 0; i < GB_MAX_MODES; ++i) s->x[i] = s->v[i] = s->p[i] = s->v0[i] = 0.0;
    for (uint32_t i = 0; i < n; ++i) s->x[i] = get_f64(&b);
    for (uint32_t i = 0; i < n; ++i) s->v[i] = get_f64(&b);
    for (uint32_t i = 0; i < n; ++i) s->p[i] = get_f64(&b);
    for (uint32_t i = 0; i < n; ++i) s->v0[i] = get_f64(&b);
    for (size_t i = 0; i < (size_t)n * k; ++i) s->memory[i] = get_f64(&b);
    s->escaped = (int)escaped;
    /* the memory these parameters build here must be the one the state was made with */
    if (initialized) {
        gb_status status;
        if (model->initialized && fixed_equal(model->values, st->values)) {
            status = check_signature(model, &model->solver, st);
        } else {
            gb_solver solver;
            if (build_solver(model, st->values, &solver) != 0) {
                status = GB_ERROR;
            } else {
                status = check_signature(model, &solver, st);
                gb_solver_free(&solver);
            }
        }
        if (status != GB_OK) {
            gb_state_free(st);
            return GB_ERROR;
        }
    }
    gb_state_free(*state);
    *state = st;
    return GB_OK;
}
