/* FMI 2.0 co-simulation interface of the native granbeam FMU, over the C model of
 * beam_model.h (C99, libc and libm only; no global mutable state).
 *
 * This file is the FMI layer only: the FMI 2.0 co-simulation state machine (section
 * 4.2.4 of the standard, the error state of section 2.1.3 included), value-reference
 * loops, the host's logger and the FMU state handles. Everything about the beam
 * (values, ranges, stepping, escape, state bytes) is the model's; the model checks
 * each value and names the variable, the value and the allowed range in its message.
 *
 * It is compiled inside granbeam_fmi2.c, one translation unit with the model, so that
 * only the fmi2* functions have external linkage (with FMI2_FUNCTION_PREFIX defined,
 * as a source-code FMU is linked, they are <prefix>fmi2*: fmi2Functions.h renames them).
 *
 * fmi2_build.h is written by `granbeam fmu build` (fmu_model/fmu/native_build.py) into
 * the FMU's sources/: the build's GUID and the start value of every settable variable
 * (the modelDescription's), applied after gb_create and after fmi2Reset.
 *
 * Errors the FMI way:
 * - a call out of the state machine (the table MASK_* below), a value the model
 *   refuses, a NULL array, a step past the declared stop time or (without one) a step
 *   of more than GB_MAX_STEPS_PER_CALL internal steps: fmi2Error with a logged message,
 *   nothing of the instance changed (a set of several values is checked whole before
 *   any is written), and the instance is then in the error state: it takes only
 *   fmi2Reset, fmi2SetFMUstate (a state saved before), fmi2Terminate, fmi2FreeInstance,
 *   the FMU state handle functions that do not touch the instance (free, size,
 *   serialize, deserialize) and, for debugging (section 2.1.3), the getters;
 * - a step the model refuses (below solver.min_step, a communication point that is
 *   not the FMU's time, a run stopped by an escape) or an escape: fmi2Discard, the
 *   slave is in stepFailed (outputs readable, fmi2GetBooleanStatus(fmi2Terminated)
 *   true after an escape) until fmi2SetFMUstate or fmi2Reset. A refused step changed
 *   nothing; an escape ends the step with `escaped` true.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "beam_model.h"
#include "fmi2_build.h"
#include "fmi_shared.h"

/* Where an instance is in the FMI 2.0 co-simulation state machine. */
typedef enum phase {
    PHASE_INSTANTIATED = 1 << 0,
    PHASE_INITIALIZATION = 1 << 1,
    PHASE_STEP_COMPLETE = 1 << 2,  /* slaveInitialized, ready for doStep */
    PHASE_STEP_FAILED = 1 << 3,    /* doStep returned fmi2Discard */
    PHASE_TERMINATED = 1 << 4,
    PHASE_ERROR = 1 << 5           /* a call returned fmi2Error */
} phase;

/* The calls each state allows (FMI 2.0 section 4.2.4; the Reference-FMUs keep the same
 * table). fmi2StepInProgress and fmi2StepCanceled never occur: doStep is synchronous. */
#define FINE (PHASE_INSTANTIATED | PHASE_INITIALIZATION | PHASE_STEP_COMPLETE | PHASE_STEP_FAILED | PHASE_TERMINATED)
#define ANY (FINE | PHASE_ERROR)
#define READABLE (PHASE_INITIALIZATION | PHASE_STEP_COMPLETE | PHASE_STEP_FAILED | PHASE_TERMINATED | PHASE_ERROR)
#define MASK_fmi2SetDebugLogging ANY
#define MASK_fmi2SetupExperiment PHASE_INSTANTIATED
#define MASK_fmi2EnterInitializationMode PHASE_INSTANTIATED
#define MASK_fmi2ExitInitializationMode PHASE_INITIALIZATION
#define MASK_fmi2Terminate (PHASE_STEP_COMPLETE | PHASE_STEP_FAILED | PHASE_ERROR)
#define MASK_fmi2Reset ANY
#define MASK_fmi2GetReal READABLE
#define MASK_fmi2GetInteger READABLE
#define MASK_fmi2GetBoolean READABLE
#define MASK_fmi2GetString READABLE
#define MASK_fmi2SetReal (PHASE_INSTANTIATED | PHASE_INITIALIZATION | PHASE_STEP_COMPLETE)
#define MASK_fmi2SetInteger MASK_fmi2SetReal
#define MASK_fmi2SetBoolean MASK_fmi2SetReal
#define MASK_fmi2SetString MASK_fmi2SetReal
#define MASK_fmi2GetFMUstate FINE
#define MASK_fmi2SetFMUstate ANY
#define MASK_fmi2FreeFMUstate ANY
#define MASK_fmi2SerializedFMUstateSize ANY
#define MASK_fmi2SerializeFMUstate ANY
#define MASK_fmi2DeSerializeFMUstate ANY
#define MASK_fmi2DoStep PHASE_STEP_COMPLETE
#define MASK_fmi2GetStatus (PHASE_STEP_COMPLETE | PHASE_STEP_FAILED | PHASE_TERMINATED | PHASE_ERROR)

typedef struct instance {
    gb_model *model;
    char *name;
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment environment;
    int debug_logging;
    phase phase;
    int stop_time_defined;
    double stop_time;
} instance;

/* An fmi2FMUstate: the model's state and the phase it was taken in (0: from bytes). */
typedef struct fmu_state {
    gb_state *state;
    phase phase;
} fmu_state;

static const char *category_of(fmi2Status status) {
    switch (status) {
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

/* message with every % doubled, into text: a host that formats the logger's message
 * (printf-like, as FMI 2.0 says) and one that does not (fmpy's ctypes callback, FMI 3.0)
 * both show the text. */
static void escape_percent(char *text, size_t size, const char *message)
{
    size_t i = 0;
    for (; *message != '\0' && i + 2 < size; message++) {
        if (*message == '%') {
            text[i++] = '%';
        }
        text[i++] = *message;
    }
    text[i] = '\0';
}

static void emit_host(fmi2CallbackLogger logger, fmi2ComponentEnvironment environment, const char *name,
                      fmi2Status status, const char *category, const char *message) {
    char text[1024];
    escape_percent(text, sizeof text, message);
    logger(environment, name, status, category, text);
}

/* Warnings and worse reach the host whatever fmi2SetDebugLogging said (FMI makes only
 * debug logging optional); information only with debug logging on. */
static void log_message(const instance *fmu, fmi2Status status, const char *category, const char *message) {
    if (fmu->logger == NULL || (status == fmi2OK && !fmu->debug_logging)) {
        return;
    }
    emit_host(fmu->logger, fmu->environment, fmu->name, status, category, message);
}

static void logf_status(const instance *fmu, fmi2Status status, const char *format, ...) {
    char text[1024];
    va_list args;
    va_start(args, format);
    vsnprintf(text, sizeof text, format, args);
    va_end(args);
    log_message(fmu, status, category_of(status), text);
}

static void model_log(void *user, gb_status status, const char *category, const char *message) {
    log_message((const instance *)user, (fmi2Status)status, category, message);
}

static const char *phase_name(phase p) {
    switch (p) {
    case PHASE_INSTANTIATED: return "instantiated";
    case PHASE_INITIALIZATION: return "initialization mode";
    case PHASE_STEP_COMPLETE: return "initialized (step complete)";
    case PHASE_STEP_FAILED: return "initialized (step failed)";
    case PHASE_TERMINATED: return "terminated";
    case PHASE_ERROR: return "in the error state (after fmi2Error: fmi2Reset, fmi2SetFMUstate, fmi2Terminate or "
                             "fmi2FreeInstance)";
    }
    return "unknown";
}

/* fmi2Error from here on: the instance is in the error state. */
static fmi2Status fail(instance *fmu) {
    fmu->phase = PHASE_ERROR;
    return fmi2Error;
}

/* Whether `fmu` may take call `function` now; logs and moves to the error state if not. */
static int allowed(instance *fmu, const char *function, int phases) {
    if (fmu == NULL) {
        return 0;
    }
    if (!(fmu->phase & phases)) {
        logf_status(fmu, fmi2Error, "%s is not allowed when the FMU is %s (FMI 2.0 co-simulation state machine)",
                    function, phase_name(fmu->phase));
        fail(fmu);
        return 0;
    }
    return 1;
}

/* The FMI 2.0 standard's NULL checks: an array of nvr > 0 values must be given. */
static int given(instance *fmu, const char *function, const void *vr, const void *value, size_t nvr) {
    if (nvr > 0 && (vr == NULL || value == NULL)) {
        logf_status(fmu, fmi2Error, "%s: %s = NULL is out of range: allowed an array of nvr = %lu elements",
                    function, vr == NULL ? "vr" : "value", (unsigned long)nvr);
        fail(fmu);
        return 0;
    }
    return 1;
}

#define BEGIN(F) \
    instance *fmu = (instance *)c; \
    if (!allowed(fmu, #F, MASK_##F)) return fmi2Error

/* -- common functions ------------------------------------------------------------ */
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    size_t i;
    BEGIN(fmi2SetDebugLogging);
    if (nCategories > 0 && categories == NULL) {
        logf_status(fmu, fmi2Error, "fmi2SetDebugLogging: categories = NULL is out of range: allowed an array of "
                    "nCategories = %lu names", (unsigned long)nCategories);
        return fail(fmu);
    }
    for (i = 0; i < nCategories; i++) {
        const char *name = categories[i];
        if (name == NULL || (strcmp(name, "logAll") != 0 && strcmp(name, "logStatusWarning") != 0
                             && strcmp(name, "logStatusDiscard") != 0 && strcmp(name, "logStatusError") != 0
                             && strcmp(name, "logStatusFatal") != 0)) {
            logf_status(fmu, fmi2Error, "fmi2SetDebugLogging: unknown log category %s (allowed: logAll, "
                        "logStatusWarning, logStatusDiscard, logStatusError, logStatusFatal)",
                        name == NULL ? "NULL" : name);
            return fail(fmu);
        }
    }
    fmu->debug_logging = loggingOn ? 1 : 0;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    instance *fmu;
    const char *name = instanceName != NULL ? instanceName : "";
    fmi2CallbackLogger logger = functions != NULL ? functions->logger : NULL;
    fmi2ComponentEnvironment environment = functions != NULL ? functions->componentEnvironment : NULL;
    (void)fmuResourceLocation;
    (void)visible;
    if (fmuType != fmi2CoSimulation || fmuGUID == NULL || strcmp(fmuGUID, GB_BUILD_GUID) != 0) {
        if (logger != NULL) {
            char text[512];
            if (fmuType != fmi2CoSimulation) {
                snprintf(text, sizeof text, "fmi2Instantiate: fmuType = %d is out of range: allowed "
                         "fmi2CoSimulation (this FMU is for co-simulation only)", (int)fmuType);
            } else {
                snprintf(text, sizeof text, "fmi2Instantiate: GUID %.200s is not this FMU's (%s): the binary and "
                         "the modelDescription.xml come from different builds",
                         fmuGUID == NULL ? "NULL" : fmuGUID, GB_BUILD_GUID);
            }
            emit_host(logger, environment, name, fmi2Error, "logStatusError", text);
        }
        return NULL;
    }
    fmu = (instance *)calloc(1, sizeof *fmu);
    if (fmu == NULL) {
        return NULL;
    }
    fmu->name = (char *)malloc(strlen(name) + 1);
    if (fmu->name == NULL) {
        free(fmu);
        return NULL;
    }
    strcpy(fmu->name, name);
    fmu->logger = logger;
    fmu->environment = environment;
    fmu->debug_logging = loggingOn ? 1 : 0;
    fmu->phase = PHASE_INSTANTIATED;
    fmu->model = gb_create(model_log, fmu);
    if (fmu->model == NULL || gb_apply_build_starts(fmu->model) != GB_OK) {
        logf_status(fmu, fmi2Error, "fmi2Instantiate: %s", fmu->model == NULL ? "out of memory"
                    : gb_last_message(fmu->model));
        gb_free(fmu->model);
        free(fmu->name);
        free(fmu);
        return NULL;
    }
    return fmu;
}

void fmi2FreeInstance(fmi2Component c) {
    instance *fmu = (instance *)c;
    if (fmu == NULL) {
        return;
    }
    gb_free(fmu->model);
    free(fmu->name);
    free(fmu);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    BEGIN(fmi2SetupExperiment);
    (void)toleranceDefined;
    (void)tolerance;
    if (stopTimeDefined && !(isfinite(stopTime) && isfinite(startTime) && stopTime >= startTime)) {
        logf_status(fmu, fmi2Error, "fmi2SetupExperiment: stopTime = %.17g is out of range: allowed a finite "
                    "time >= startTime = %.17g", stopTime, startTime);
        return fail(fmu);
    }
    if (gb_setup_experiment(fmu->model, startTime) != GB_OK) {
        return fail(fmu);  /* logged by the model */
    }
    fmu->stop_time_defined = stopTimeDefined ? 1 : 0;
    fmu->stop_time = stopTimeDefined ? stopTime : INFINITY;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    BEGIN(fmi2EnterInitializationMode);
    fmu->phase = PHASE_INITIALIZATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    gb_status status;
    BEGIN(fmi2ExitInitializationMode);
    status = gb_initialize(fmu->model);
    if (status != GB_OK && status != GB_WARNING) {
        return fail(fmu);  /* logged by the model, which stays uninitialized */
    }
    fmu->phase = PHASE_STEP_COMPLETE;
    return status == GB_WARNING ? fmi2Warning : fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    BEGIN(fmi2Terminate);
    fmu->phase = PHASE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    BEGIN(fmi2Reset);
    gb_reset(fmu->model);
    if (gb_apply_build_starts(fmu->model) != GB_OK) {
        return fail(fmu);
    }
    fmu->stop_time_defined = 0;
    fmu->stop_time = INFINITY;
    fmu->phase = PHASE_INSTANTIATED;
    return fmi2OK;
}

/* -- values ------------------------------------------------------------------------ */
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    size_t i;
    BEGIN(fmi2GetReal);
    if (!given(fmu, "fmi2GetReal", vr, value, nvr)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        if (gb_get_real(fmu->model, vr[i], &value[i]) != GB_OK) {
            return fail(fmu);
        }
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    size_t i;
    BEGIN(fmi2GetInteger);
    if (!given(fmu, "fmi2GetInteger", vr, value, nvr)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        int v;
        if (gb_get_integer(fmu->model, vr[i], &v) != GB_OK) {
            return fail(fmu);
        }
        value[i] = v;
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    size_t i;
    BEGIN(fmi2GetBoolean);
    if (!given(fmu, "fmi2GetBoolean", vr, value, nvr)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        int v;
        if (gb_get_boolean(fmu->model, vr[i], &v) != GB_OK) {
            return fail(fmu);
        }
        value[i] = v ? fmi2True : fmi2False;
    }
    return fmi2OK;
}

static fmi2Status no_strings(instance *fmu, const char *function, const fmi2ValueReference vr[], size_t nvr,
                             const void *value) {
    if (!given(fmu, function, vr, value, nvr)) return fmi2Error;
    if (nvr > 0) {
        logf_status(fmu, fmi2Error, "%s: valueReference %u is out of range: allowed none "
                    "(this FMU has no String variables)", function, vr[0]);
        return fail(fmu);
    }
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    BEGIN(fmi2GetString);
    return no_strings(fmu, "fmi2GetString", vr, nvr, value);
}

/* All or nothing: every value is checked (the model logs the first it refuses) before any is written. */
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    size_t i;
    BEGIN(fmi2SetReal);
    if (!given(fmu, "fmi2SetReal", vr, value, nvr)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        if (gb_check_real(fmu->model, vr[i], value[i]) != GB_OK) {
            return fail(fmu);
        }
    }
    for (i = 0; i < nvr; i++) {
        gb_set_real(fmu->model, vr[i], value[i]);
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    size_t i;
    BEGIN(fmi2SetInteger);
    if (!given(fmu, "fmi2SetInteger", vr, value, nvr)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        if (gb_check_integer(fmu->model, vr[i], value[i]) != GB_OK) {
            return fail(fmu);
        }
    }
    for (i = 0; i < nvr; i++) {
        gb_set_integer(fmu->model, vr[i], value[i]);
    }
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    size_t i;
    BEGIN(fmi2SetBoolean);
    if (!given(fmu, "fmi2SetBoolean", vr, value, nvr)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        if (gb_check_boolean(fmu->model, vr[i], value[i] ? 1 : 0) != GB_OK) {
            return fail(fmu);
        }
    }
    for (i = 0; i < nvr; i++) {
        gb_set_boolean(fmu->model, vr[i], value[i] ? 1 : 0);
    }
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    BEGIN(fmi2SetString);
    return no_strings(fmu, "fmi2SetString", vr, nvr, value);
}

/* -- FMU state ------------------------------------------------------------------------ */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    fmu_state *saved;
    BEGIN(fmi2GetFMUstate);
    if (FMUstate == NULL) {
        logf_status(fmu, fmi2Error, "fmi2GetFMUstate: FMUstate = NULL is out of range: allowed a pointer");
        return fail(fmu);
    }
    saved = (fmu_state *)*FMUstate;
    if (saved == NULL) {
        saved = (fmu_state *)calloc(1, sizeof *saved);
        if (saved == NULL) {
            logf_status(fmu, fmi2Error, "fmi2GetFMUstate: out of memory");
            return fail(fmu);
        }
    }
    if (gb_get_state(fmu->model, &saved->state) != GB_OK) {
        if (*FMUstate == NULL) {
            gb_state_free(saved->state);
            free(saved);
        }
        return fail(fmu);
    }
    saved->phase = fmu->phase;
    *FMUstate = saved;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    const fmu_state *saved = (const fmu_state *)FMUstate;
    BEGIN(fmi2SetFMUstate);
    if (saved == NULL || saved->state == NULL) {
        logf_status(fmu, fmi2Error, "fmi2SetFMUstate: FMUstate = NULL is out of range: allowed a state "
                    "from fmi2GetFMUstate or fmi2DeSerializeFMUstate of this FMU");
        return fail(fmu);
    }
    if (gb_set_state(fmu->model, saved->state) != GB_OK) {
        return fail(fmu);  /* logged by the model; the model keeps its own state */
    }
    /* the phase follows from the state: a restored state is stepped again (unless it escaped) */
    if (!gb_initialized(fmu->model)) {
        fmu->phase = saved->phase == PHASE_INITIALIZATION ? PHASE_INITIALIZATION : PHASE_INSTANTIATED;
    } else {
        fmu->phase = gb_stopped(fmu->model) ? PHASE_STEP_FAILED : PHASE_STEP_COMPLETE;
    }
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    fmu_state *saved;
    BEGIN(fmi2FreeFMUstate);
    if (FMUstate == NULL || *FMUstate == NULL) {
        return fmi2OK;
    }
    saved = (fmu_state *)*FMUstate;
    gb_state_free(saved->state);
    free(saved);
    *FMUstate = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    const fmu_state *saved = (const fmu_state *)FMUstate;
    BEGIN(fmi2SerializedFMUstateSize);
    if (saved == NULL || saved->state == NULL || size == NULL) {
        logf_status(fmu, fmi2Error, "fmi2SerializedFMUstateSize: %s = NULL is out of range: allowed %s",
                    size == NULL ? "size" : "FMUstate", size == NULL ? "a pointer" : "a state of this FMU");
        return fail(fmu);
    }
    *size = gb_serialized_size(saved->state);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size) {
    const fmu_state *saved = (const fmu_state *)FMUstate;
    BEGIN(fmi2SerializeFMUstate);
    if (saved == NULL || saved->state == NULL || serializedState == NULL) {
        logf_status(fmu, fmi2Error, "fmi2SerializeFMUstate: %s = NULL is out of range: allowed %s",
                    serializedState == NULL ? "serializedState" : "FMUstate",
                    serializedState == NULL ? "a buffer of fmi2SerializedFMUstateSize bytes" : "a state of this FMU");
        return fail(fmu);
    }
    if (gb_serialize(fmu->model, saved->state, (unsigned char *)serializedState, size) != GB_OK) {
        return fail(fmu);
    }
    return fmi2OK;
}

/* Bytes it refuses leave *FMUstate as it was (a state the caller passed in is not touched). */
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    fmu_state *saved;
    int fresh;
    BEGIN(fmi2DeSerializeFMUstate);
    if (FMUstate == NULL || serializedState == NULL) {
        logf_status(fmu, fmi2Error, "fmi2DeSerializeFMUstate: %s = NULL is out of range: allowed %s",
                    FMUstate == NULL ? "FMUstate" : "serializedState",
                    FMUstate == NULL ? "a state pointer" : "the bytes of fmi2SerializeFMUstate");
        return fail(fmu);
    }
    saved = (fmu_state *)*FMUstate;
    fresh = saved == NULL;
    if (fresh) {
        saved = (fmu_state *)calloc(1, sizeof *saved);
        if (saved == NULL) {
            logf_status(fmu, fmi2Error, "fmi2DeSerializeFMUstate: out of memory");
            return fail(fmu);
        }
    }
    if (gb_deserialize(fmu->model, (const unsigned char *)serializedState, size, &saved->state) != GB_OK) {
        if (fresh) {
            free(saved);
        }
        return fail(fmu);  /* logged by the model */
    }
    saved->phase = (phase)0;  /* from bytes: fmi2SetFMUstate takes the phase from the state itself */
    *FMUstate = saved;
    return fmi2OK;
}

static fmi2Status not_provided(fmi2Component c, const char *what) {
    instance *fmu = (instance *)c;
    if (fmu == NULL) {
        return fmi2Error;
    }
    logf_status(fmu, fmi2Error, "%s", what);
    return fail(fmu);
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    return not_provided(c, "fmi2GetDirectionalDerivative: not provided (providesDirectionalDerivative = false)");
}

/* -- co-simulation ------------------------------------------------------------------------ */
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return not_provided(c, "fmi2SetRealInputDerivatives: not provided (canInterpolateInputs = false: "
                        "F_d is held over each step)");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return not_provided(c, "fmi2GetRealOutputDerivatives: not provided (maxOutputDerivativeOrder = 0)");
}

/* The work of one call is bounded: a step past the stop time of fmi2SetupExperiment, or
 * without one a step of more than GB_MAX_STEPS_PER_CALL internal steps, is refused at once. */
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    gb_status status;
    BEGIN(fmi2DoStep);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (fmu->stop_time_defined) {
        double end = currentCommunicationPoint + communicationStepSize;
        if (end > fmu->stop_time + 1e-9 * fmax(fabs(fmu->stop_time), communicationStepSize)) {
            logf_status(fmu, fmi2Error, "fmi2DoStep: a step of %.17g s from t = %.17g s ends at %.17g s, past the "
                        "stop time %.17g s of fmi2SetupExperiment: allowed steps that end by the stop time",
                        communicationStepSize, currentCommunicationPoint, end, fmu->stop_time);
            return fail(fmu);
        }
    } else if (gb_internal_steps(fmu->model, communicationStepSize) > GB_MAX_STEPS_PER_CALL) {
        double internal_step = 0.0;
        gb_get_real(fmu->model, GB_VR_SOLVER_INTERNAL_STEP, &internal_step);
        logf_status(fmu, fmi2Error, "fmi2DoStep: communicationStepSize = %.17g s is out of range: allowed at most "
                    "%.0f internal steps a call (%.6g s) when no stop time is set: declare the stop time in "
                    "fmi2SetupExperiment, or take shorter steps", communicationStepSize,
                    GB_MAX_STEPS_PER_CALL, GB_MAX_STEPS_PER_CALL * internal_step);
        return fail(fmu);
    }
    status = gb_do_step(fmu->model, currentCommunicationPoint, communicationStepSize);
    switch (status) {
    case GB_OK: return fmi2OK;
    case GB_WARNING: return fmi2Warning;
    case GB_DISCARD: case GB_ESCAPED: case GB_STEP_TOO_LARGE:
        fmu->phase = PHASE_STEP_FAILED;  /* the master may roll back (fmi2SetFMUstate), reset or terminate */
        return fmi2Discard;
    default:
        return fail(fmu);
    }
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    return not_provided(c, "fmi2CancelStep: no step is in progress (doStep is synchronous)");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    BEGIN(fmi2GetStatus);
    if (value == NULL) {
        logf_status(fmu, fmi2Error, "fmi2GetStatus: value = NULL is out of range: allowed a pointer");
        return fail(fmu);
    }
    if (s != fmi2DoStepStatus) {
        logf_status(fmu, fmi2Discard, "fmi2GetStatus: status kind %d is not provided (only fmi2DoStepStatus)",
                    (int)s);
        return fmi2Discard;
    }
    *value = fmi2OK;  /* doStep is synchronous: never pending */
    return fmi2OK;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    instance *fmu = (instance *)c;
    if (!allowed(fmu, "fmi2GetRealStatus", MASK_fmi2GetStatus)) return fmi2Error;
    if (value == NULL) {
        logf_status(fmu, fmi2Error, "fmi2GetRealStatus: value = NULL is out of range: allowed a pointer");
        return fail(fmu);
    }
    if (s != fmi2LastSuccessfulTime) {
        logf_status(fmu, fmi2Discard, "fmi2GetRealStatus: status kind %d is not provided "
                    "(only fmi2LastSuccessfulTime)", (int)s);
        return fmi2Discard;
    }
    *value = gb_time(fmu->model);
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    instance *fmu = (instance *)c;
    (void)value;
    if (!allowed(fmu, "fmi2GetIntegerStatus", MASK_fmi2GetStatus)) return fmi2Error;
    logf_status(fmu, fmi2Discard, "fmi2GetIntegerStatus: status kind %d is not provided", (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    instance *fmu = (instance *)c;
    if (!allowed(fmu, "fmi2GetBooleanStatus", MASK_fmi2GetStatus)) return fmi2Error;
    if (value == NULL) {
        logf_status(fmu, fmi2Error, "fmi2GetBooleanStatus: value = NULL is out of range: allowed a pointer");
        return fail(fmu);
    }
    if (s != fmi2Terminated) {
        logf_status(fmu, fmi2Discard, "fmi2GetBooleanStatus: status kind %d is not provided "
                    "(only fmi2Terminated)", (int)s);
        return fmi2Discard;
    }
    *value = gb_stopped(fmu->model) ? fmi2True : fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    instance *fmu = (instance *)c;
    (void)value;
    if (!allowed(fmu, "fmi2GetStringStatus", MASK_fmi2GetStatus)) return fmi2Error;
    logf_status(fmu, fmi2Discard, "fmi2GetStringStatus: status kind %d is not provided", (int)s);
    return fmi2Discard;
}
