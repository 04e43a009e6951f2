/* FMI 2.0 co-simulation interface of the native granbeam FMU, over the C model of
 * beam_model.h (C99, libc and libm only; no global mutable state).
 *
 * This file is the FMI layer only: the FMI 2.0 state machine (section 4.2.4 of the
 * standard, co-simulation), value-reference loops, the host's logger and the FMU
 * state handles. Everything about the beam (values, ranges, stepping, escape, state
 * bytes) is the model's (beam_model.h); the model checks each value and names the
 * variable, the value and the allowed range in its message.
 *
 * fmi2_build.h is written by `granbeam fmu build` (fmu_model/fmu/native_build.py) into
 * the FMU's sources/: the build's GUID and the start value of every settable variable
 * (the modelDescription's), applied after gb_create and after fmi2Reset.
 *
 * Errors the FMI way: a value the model refuses, or a call out of the state machine,
 * returns fmi2Error with a logged message and leaves the instance as it was, so the
 * master may go on (or free it); a step the model refuses (below solver.min_step,
 * a communication point that is not the FMU's time, a run stopped by an escape)
 * returns fmi2Discard and changes nothing (the master may retry another step); an
 * escape ends the step with fmi2Discard, sets `escaped`, and the slave is then in
 * the FMI state stepFailed: outputs readable, fmi2GetBooleanStatus(fmi2Terminated)
 * true, further doSteps refused (fmi2Error) until fmi2SetFMUstate or fmi2Reset.
 */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "beam_model.h"
#include "fmi2_build.h"

/* Where an instance is in the FMI 2.0 co-simulation state machine. */
typedef enum phase {
    PHASE_INSTANTIATED = 1 << 0,
    PHASE_INITIALIZATION = 1 << 1,
    PHASE_STEP_COMPLETE = 1 << 2,  /* slaveInitialized, ready for doStep */
    PHASE_STEP_FAILED = 1 << 3,    /* doStep returned fmi2Discard */
    PHASE_TERMINATED = 1 << 4
} phase;

#define ANY_PHASE (PHASE_INSTANTIATED | PHASE_INITIALIZATION | PHASE_STEP_COMPLETE | PHASE_STEP_FAILED \
                   | PHASE_TERMINATED)
#define INITIALIZED (PHASE_STEP_COMPLETE | PHASE_STEP_FAILED | PHASE_TERMINATED)
#define READABLE (PHASE_INITIALIZATION | INITIALIZED)
#define SETTABLE (PHASE_INSTANTIATED | PHASE_INITIALIZATION | PHASE_STEP_COMPLETE)

typedef struct instance {
    gb_model *model;
    char *name;
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment environment;
    int debug_logging;
    phase phase;
} instance;

/* An fmi2FMUstate: the model's state and the phase it was taken in. */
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

/* The message goes as the logger's format with every % doubled: a host that formats it
 * (printf-like, as the standard says) and one that cannot (fmpy's ctypes callback) both
 * show the text. */
static void emit(fmi2CallbackLogger logger, fmi2ComponentEnvironment environment, const char *name,
                 fmi2Status status, const char *category, const char *message) {
    char text[1024];
    size_t i = 0;
    for (; *message != '\0' && i + 2 < sizeof text; message++) {
        if (*message == '%') {
            text[i++] = '%';
        }
        text[i++] = *message;
    }
    text[i] = '\0';
    logger(environment, name, status, category, text);
}

/* Warnings and worse reach the host whatever fmi2SetDebugLogging said (FMI makes only
 * debug logging optional); information only with debug logging on. */
static void log_message(const instance *fmu, fmi2Status status, const char *category, const char *message) {
    if (fmu->logger == NULL || (status == fmi2OK && !fmu->debug_logging)) {
        return;
    }
    emit(fmu->logger, fmu->environment, fmu->name, status, category, message);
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
    }
    return "unknown";
}

/* Whether `fmu` may take call `function` now; logs and returns 0 if not. */
static int allowed(const instance *fmu, const char *function, int phases) {
    if (fmu == NULL) {
        return 0;
    }
    if (!(fmu->phase & phases)) {
        logf_status(fmu, fmi2Error, "%s is not allowed when the FMU is %s (FMI 2.0 co-simulation state machine)",
                    function, phase_name(fmu->phase));
        return 0;
    }
    return 1;
}

static fmi2Status status_of(gb_status status) {
    switch (status) {
    case GB_OK: return fmi2OK;
    case GB_WARNING: return fmi2Warning;
    case GB_DISCARD: case GB_ESCAPED: case GB_STEP_TOO_LARGE: return fmi2Discard;
    default: return fmi2Error;
    }
}

/* The build's start values (fmi2_build.h), as in the modelDescription. */
static gb_status apply_build_starts(gb_model *model) {
    size_t i;
    for (i = 0; i < sizeof gb_build_vr / sizeof gb_build_vr[0]; i++) {
        gb_status status;
        unsigned int vr = gb_build_vr[i];
        double value = gb_build_value[i];
        switch (gb_variable_kind(vr)) {
        case GB_KIND_REAL: status = gb_set_real(model, vr, value); break;
        case GB_KIND_INTEGER: status = gb_set_integer(model, vr, (int)value); break;
        case GB_KIND_BOOLEAN: status = gb_set_boolean(model, vr, value != 0.0); break;
        default: status = GB_ERROR; break;
        }
        if (status != GB_OK) {
            return status;
        }
    }
    return GB_OK;
}

/* -- common functions ------------------------------------------------------------ */
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    instance *fmu = (instance *)c;
    size_t i;
    if (!allowed(fmu, "fmi2SetDebugLogging", ANY_PHASE)) {
        return fmi2Error;
    }
    for (i = 0; i < nCategories; i++) {
        const char *name = categories[i];
        if (name == NULL || (strcmp(name, "logAll") != 0 && strncmp(name, "logStatus", 9) != 0)) {
            logf_status(fmu, fmi2Error, "fmi2SetDebugLogging: unknown log category %s (allowed: logAll, "
                        "logStatusWarning, logStatusDiscard, logStatusError, logStatusFatal)",
                        name == NULL ? "NULL" : name);
            return fmi2Error;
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
                snprintf(text, sizeof text, "fmi2Instantiate: GUID %s is not this FMU's (%s): the binary and "
                         "the modelDescription.xml come from different builds",
                         fmuGUID == NULL ? "NULL" : fmuGUID, GB_BUILD_GUID);
            }
            emit(logger, environment, name, fmi2Error, "logStatusError", text);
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
    if (fmu->model == NULL || apply_build_starts(fmu->model) != GB_OK) {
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
    instance *fmu = (instance *)c;
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    if (!allowed(fmu, "fmi2SetupExperiment", PHASE_INSTANTIATED)) {
        return fmi2Error;
    }
    return status_of(gb_setup_experiment(fmu->model, startTime));
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    instance *fmu = (instance *)c;
    if (!allowed(fmu, "fmi2EnterInitializationMode", PHASE_INSTANTIATED)) {
        return fmi2Error;
    }
    fmu->phase = PHASE_INITIALIZATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    instance *fmu = (instance *)c;
    gb_status status;
    if (!allowed(fmu, "fmi2ExitInitializationMode", PHASE_INITIALIZATION)) {
        return fmi2Error;
    }
    status = gb_initialize(fmu->model);
    if (status != GB_OK && status != GB_WARNING) {
        return fmi2Error;  /* logged by the model; still in initialization mode, may be corrected */
    }
    fmu->phase = PHASE_STEP_COMPLETE;
    return status_of(status);
}

fmi2Status fmi2Terminate(fmi2Component c) {
    instance *fmu = (instance *)c;
    if (!allowed(fmu, "fmi2Terminate", PHASE_STEP_COMPLETE | PHASE_STEP_FAILED)) {
        return fmi2Error;
    }
    fmu->phase = PHASE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    instance *fmu = (instance *)c;
    if (!allowed(fmu, "fmi2Reset", ANY_PHASE)) {
        return fmi2Error;
    }
    gb_reset(fmu->model);
    if (apply_build_starts(fmu->model) != GB_OK) {
        return fmi2Error;
    }
    fmu->phase = PHASE_INSTANTIATED;
    return fmi2OK;
}

/* -- values ------------------------------------------------------------------------ */
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    instance *fmu = (instance *)c;
    size_t i;
    if (!allowed(fmu, "fmi2GetReal", READABLE)) {
        return fmi2Error;
    }
    for (i = 0; i < nvr; i++) {
        if (gb_get_real(fmu->model, vr[i], &value[i]) != GB_OK) {
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    instance *fmu = (instance *)c;
    size_t i;
    if (!allowed(fmu, "fmi2GetInteger", READABLE)) {
        return fmi2Error;
    }
    for (i = 0; i < nvr; i++) {
        int v;
        if (gb_get_integer(fmu->model, vr[i], &v) != GB_OK) {
            return fmi2Error;
        }
        value[i] = v;
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    instance *fmu = (instance *)c;
    size_t i;
    if (!allowed(fmu, "fmi2GetBoolean", READABLE)) {
        return fmi2Error;
    }
    for (i = 0; i < nvr; i++) {
        int v;
        if (gb_get_boolean(fmu->model, vr[i], &v) != GB_OK) {
            return fmi2Error;
        }
        value[i] = v ? fmi2True : fmi2False;
    }
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    instance *fmu = (instance *)c;
    (void)value;
    if (!allowed(fmu, "fmi2GetString", READABLE)) {
        return fmi2Error;
    }
    if (nvr > 0) {
        logf_status(fmu, fmi2Error, "fmi2GetString: valueReference %u is out of range: allowed none "
                    "(this FMU has no String variables)", vr[0]);
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    instance *fmu = (instance *)c;
    size_t i;
    if (!allowed(fmu, "fmi2SetReal", SETTABLE)) {
        return fmi2Error;
    }
    for (i = 0; i < nvr; i++) {
        if (gb_set_real(fmu->model, vr[i], value[i]) != GB_OK) {
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    instance *fmu = (instance *)c;
    size_t i;
    if (!allowed(fmu, "fmi2SetInteger", SETTABLE)) {
        return fmi2Error;
    }
    for (i = 0; i < nvr; i++) {
        if (gb_set_integer(fmu->model, vr[i], value[i]) != GB_OK) {
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    instance *fmu = (instance *)c;
    size_t i;
    if (!allowed(fmu, "fmi2SetBoolean", SETTABLE)) {
        return fmi2Error;
    }
    for (i = 0; i < nvr; i++) {
        if (gb_set_boolean(fmu->model, vr[i], value[i] ? 1 : 0) != GB_OK) {
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    instance *fmu = (instance *)c;
    (void)value;
    if (!allowed(fmu, "fmi2SetString", SETTABLE)) {
        return fmi2Error;
    }
    if (nvr > 0) {
        logf_status(fmu, fmi2Error, "fmi2SetString: valueReference %u is out of range: allowed none "
                    "(this FMU has no String variables)", vr[0]);
        return fmi2Error;
    }
    return fmi2OK;
}

/* -- FMU state ------------------------------------------------------------------------ */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    instance *fmu = (instance *)c;
    fmu_state *saved;
    if (!allowed(fmu, "fmi2GetFMUstate", ANY_PHASE)) {
        return fmi2Error;
    }
    if (FMUstate == NULL) {
        logf_status(fmu, fmi2Error, "fmi2GetFMUstate: FMUstate = NULL is out of range: allowed a pointer");
        return fmi2Error;
    }
    saved = (fmu_state *)*FMUstate;
    if (saved == NULL) {
        saved = (fmu_state *)calloc(1, sizeof *saved);
        if (saved == NULL) {
            logf_status(fmu, fmi2Error, "fmi2GetFMUstate: out of memory");
            return fmi2Error;
        }
    }
    if (gb_get_state(fmu->model, &saved->state) != GB_OK) {
        if (*FMUstate == NULL) {
            gb_state_free(saved->state);
            free(saved);
        }
        return fmi2Error;
    }
    saved->phase = fmu->phase;
    *FMUstate = saved;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    instance *fmu = (instance *)c;
    const fmu_state *saved = (const fmu_state *)FMUstate;
    if (!allowed(fmu, "fmi2SetFMUstate", ANY_PHASE)) {
        return fmi2Error;
    }
    if (saved == NULL || saved->state == NULL) {
        logf_status(fmu, fmi2Error, "fmi2SetFMUstate: FMUstate = NULL is out of range: allowed a state "
                    "from fmi2GetFMUstate or fmi2DeSerializeFMUstate of this FMU");
        return fmi2Error;
    }
    if (gb_set_state(fmu->model, saved->state) != GB_OK) {
        return fmi2Error;  /* logged by the model; the instance keeps its own state */
    }
    if (saved->phase != 0) {
        fmu->phase = saved->phase;
    } else {  /* deserialized: the phase follows from the state */
        fmu->phase = gb_initialized(fmu->model) ? PHASE_STEP_COMPLETE : PHASE_INSTANTIATED;
    }
    if (fmu->phase & (PHASE_STEP_FAILED | PHASE_TERMINATED)) {
        fmu->phase = PHASE_STEP_COMPLETE;  /* a restored state is stepped again */
    }
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    instance *fmu = (instance *)c;
    fmu_state *saved;
    if (!allowed(fmu, "fmi2FreeFMUstate", ANY_PHASE)) {
        return fmi2Error;
    }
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
    instance *fmu = (instance *)c;
    const fmu_state *saved = (const fmu_state *)FMUstate;
    if (!allowed(fmu, "fmi2SerializedFMUstateSize", ANY_PHASE)) {
        return fmi2Error;
    }
    if (saved == NULL || saved->state == NULL || size == NULL) {
        logf_status(fmu, fmi2Error, "fmi2SerializedFMUstateSize: FMUstate = NULL is out of range: allowed "
                    "a state of this FMU");
        return fmi2Error;
    }
    *size = gb_serialized_size(saved->state);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size) {
    instance *fmu = (instance *)c;
    const fmu_state *saved = (const fmu_state *)FMUstate;
    if (!allowed(fmu, "fmi2SerializeFMUstate", ANY_PHASE)) {
        return fmi2Error;
    }
    if (saved == NULL || saved->state == NULL || serializedState == NULL) {
        logf_status(fmu, fmi2Error, "fmi2SerializeFMUstate: FMUstate = NULL is out of range: allowed a "
                    "state of this FMU");
        return fmi2Error;
    }
    return status_of(gb_serialize(fmu->model, saved->state, (unsigned char *)serializedState, size));
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    instance *fmu = (instance *)c;
    fmu_state *saved;
    int fresh;
    if (!allowed(fmu, "fmi2DeSerializeFMUstate", ANY_PHASE)) {
        return fmi2Error;
    }
    if (FMUstate == NULL || (serializedState == NULL && size > 0)) {
        logf_status(fmu, fmi2Error, "fmi2DeSerializeFMUstate: a NULL pointer is out of range: allowed "
                    "the bytes of fmi2SerializeFMUstate and a state pointer");
        return fmi2Error;
    }
    saved = (fmu_state *)*FMUstate;
    fresh = saved == NULL;
    if (fresh) {
        saved = (fmu_state *)calloc(1, sizeof *saved);
        if (saved == NULL) {
            logf_status(fmu, fmi2Error, "fmi2DeSerializeFMUstate: out of memory");
            return fmi2Error;
        }
    }
    if (gb_deserialize(fmu->model, (const unsigned char *)serializedState, size, &saved->state) != GB_OK) {
        if (fresh) {
            gb_state_free(saved->state);
            free(saved);
        }
        return fmi2Error;  /* logged by the model */
    }
    saved->phase = 0;  /* from bytes: set by fmi2SetFMUstate from the state itself */
    *FMUstate = saved;
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    instance *fmu = (instance *)c;
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    if (fmu != NULL) {
        logf_status(fmu, fmi2Error, "fmi2GetDirectionalDerivative: not provided "
                    "(providesDirectionalDerivative = false)");
    }
    return fmi2Error;
}

/* -- co-simulation ------------------------------------------------------------------------ */
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    instance *fmu = (instance *)c;
    (void)vr; (void)nvr; (void)order; (void)value;
    if (fmu != NULL) {
        logf_status(fmu, fmi2Error, "fmi2SetRealInputDerivatives: not provided (canInterpolateInputs = false: "
                    "F_d is held over each step)");
    }
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    instance *fmu = (instance *)c;
    (void)vr; (void)nvr; (void)order; (void)value;
    if (fmu != NULL) {
        logf_status(fmu, fmi2Error, "fmi2GetRealOutputDerivatives: not provided (maxOutputDerivativeOrder = 0)");
    }
    return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    instance *fmu = (instance *)c;
    gb_status status;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!allowed(fmu, "fmi2DoStep", PHASE_STEP_COMPLETE)) {
        return fmi2Error;
    }
    status = gb_do_step(fmu->model, currentCommunicationPoint, communicationStepSize);
    if (status == GB_ESCAPED || status == GB_STEP_TOO_LARGE) {
        fmu->phase = PHASE_STEP_FAILED;  /* stopped: the master may roll back (fmi2SetFMUstate) or reset */
    }
    /* GB_DISCARD: the step was refused and nothing changed, so the slave stays where it
     * was (step complete) and the master may retry with another step */
    return status_of(status);
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    instance *fmu = (instance *)c;
    if (fmu != NULL) {
        logf_status(fmu, fmi2Error, "fmi2CancelStep: no step is in progress (doStep is synchronous)");
    }
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    instance *fmu = (instance *)c;
    if (!allowed(fmu, "fmi2GetStatus", INITIALIZED)) {
        return fmi2Error;
    }
    if (s != fmi2DoStepStatus || value == NULL) {
        logf_status(fmu, fmi2Discard, "fmi2GetStatus: status kind %d is not provided (only fmi2DoStepStatus)",
                    (int)s);
        return fmi2Discard;
    }
    *value = fmi2OK;  /* doStep is synchronous: never pending */
    return fmi2OK;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    instance *fmu = (instance *)c;
    if (!allowed(fmu, "fmi2GetRealStatus", INITIALIZED)) {
        return fmi2Error;
    }
    if (s != fmi2LastSuccessfulTime || value == NULL) {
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
    if (!allowed(fmu, "fmi2GetIntegerStatus", INITIALIZED)) {
        return fmi2Error;
    }
    logf_status(fmu, fmi2Discard, "fmi2GetIntegerStatus: status kind %d is not provided", (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    instance *fmu = (instance *)c;
    if (!allowed(fmu, "fmi2GetBooleanStatus", INITIALIZED)) {
        return fmi2Error;
    }
    if (s != fmi2Terminated || value == NULL) {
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
    if (!allowed(fmu, "fmi2GetStringStatus", INITIALIZED)) {
        return fmi2Error;
    }
    logf_status(fmu, fmi2Discard, "fmi2GetStringStatus: status kind %d is not provided", (int)s);
    return fmi2Discard;
}
