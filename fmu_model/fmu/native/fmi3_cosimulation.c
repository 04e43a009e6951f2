/* FMI 3.0 co-simulation interface of the native granbeam FMU, over the same C model as the
 * FMI 2.0 layer (beam_model.h; C99, libc and libm only; no global mutable state).
 *
 * The FMI layer only: the FMI 3.0 co-simulation state machine (no event mode, no clocks:
 * Instantiated -> Initialization Mode -> Step Mode -> Terminated, with the error state),
 * value references with arrays, the host's logger, the FMU state handles. The variables
 * are the FMI 2.0 FMU's (fmu/interface.py), with gauge_positions and strain as arrays of
 * GB_GAUGE_COUNT at the reference of their first element (model_description_fmi3); the
 * references of the other elements are not FMI 3.0 references here.
 *
 * Compiled inside granbeam_fmi3.c, one translation unit with the model: only the fmi3*
 * functions have external linkage (FMI3_FUNCTION_PREFIX renames them, fmi3Functions.h).
 * fmi3_build.h (written by `granbeam fmu build --fmi 3`) gives the instantiation token
 * (GB_BUILD_GUID) and the start values.
 *
 * Errors as in the FMI 2.0 layer (fmi2_cosimulation.c): a call out of the state machine
 * (MASK_* below), a value the model refuses, a NULL array, a wrong nValues, a step past
 * the stop time of fmi3EnterInitializationMode or (without one) of more than
 * GB_MAX_STEPS_PER_CALL internal steps: fmi3Error, nothing changed (sets are all or
 * nothing), and the instance is in the error state (fmi3Reset, fmi3SetFMUState,
 * fmi3Terminate, fmi3FreeInstance, the state-handle functions and the getters only).
 * A step the model refuses: fmi3Discard, Step Discarded (restore a state or reset). An
 * escape ends the step with fmi3OK and terminateSimulation = true; with earlyReturnAllowed
 * it returns early, lastSuccessfulTime = the escape time.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "beam_model.h"
#include "fmi3_build.h"
#include "fmi_shared.h"

#define VR_TIME GB_VR_COUNT  /* the independent variable `time` (model_description_fmi3), read only */

typedef enum phase {
    PHASE_INSTANTIATED = 1 << 0,
    PHASE_INITIALIZATION = 1 << 1,
    PHASE_STEP_MODE = 1 << 2,
    PHASE_STEP_DISCARDED = 1 << 3,  /* doStep returned fmi3Discard */
    PHASE_TERMINATED = 1 << 4,
    PHASE_ERROR = 1 << 5            /* a call returned fmi3Error */
} phase;

/* The calls each state allows (FMI 3.0 co-simulation without event mode; the Reference-FMUs
 * keep the same table), and the error state's (after fmi3Error). */
#define FINE (PHASE_INSTANTIATED | PHASE_INITIALIZATION | PHASE_STEP_MODE | PHASE_STEP_DISCARDED | PHASE_TERMINATED)
#define ANY (FINE | PHASE_ERROR)
#define MASK_fmi3SetDebugLogging ANY
#define MASK_fmi3EnterInitializationMode PHASE_INSTANTIATED
#define MASK_fmi3ExitInitializationMode PHASE_INITIALIZATION
#define MASK_fmi3Terminate (PHASE_STEP_MODE | PHASE_STEP_DISCARDED | PHASE_ERROR)
#define MASK_fmi3Reset ANY
#define MASK_fmi3GetFloat64 ANY
#define MASK_fmi3GetInt32 ANY
#define MASK_fmi3GetBoolean ANY
#define MASK_fmi3SetFloat64 (PHASE_INSTANTIATED | PHASE_INITIALIZATION | PHASE_STEP_MODE)
#define MASK_fmi3SetInt32 MASK_fmi3SetFloat64
#define MASK_fmi3SetBoolean MASK_fmi3SetFloat64
#define MASK_fmi3GetFMUState FINE
#define MASK_fmi3SetFMUState ANY
#define MASK_fmi3FreeFMUState ANY
#define MASK_fmi3SerializedFMUStateSize ANY
#define MASK_fmi3SerializeFMUState ANY
#define MASK_fmi3DeserializeFMUState ANY
#define MASK_fmi3GetNumberOfVariableDependencies ANY
#define MASK_fmi3GetVariableDependencies ANY
#define MASK_fmi3DoStep PHASE_STEP_MODE

typedef struct instance {
    gb_model *model;
    char *name;
    fmi3LogMessageCallback logger;
    fmi3InstanceEnvironment environment;
    int debug_logging;
    int early_return_allowed;
    phase phase;
    int stop_time_defined;
    double stop_time;
} instance;

typedef struct fmu_state {
    gb_state *state;
    phase phase;
} fmu_state;

static const char *category_of(fmi3Status status) {
    switch (status) {
    case fmi3Warning: return "logStatusWarning";
    case fmi3Discard: return "logStatusDiscard";
    case fmi3Error: return "logStatusError";
    case fmi3Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

/* FMI 3.0 messages are text, not formats: passed as they are. */
static void log_message(const instance *fmu, fmi3Status status, const char *category, const char *message) {
    if (fmu->logger == NULL || (status == fmi3OK && !fmu->debug_logging)) {
        return;
    }
    fmu->logger(fmu->environment, status, category, message);
}

static void logf_status(const instance *fmu, fmi3Status status, const char *format, ...) {
    char text[1024];
    va_list args;
    va_start(args, format);
    vsnprintf(text, sizeof text, format, args);
    va_end(args);
    log_message(fmu, status, category_of(status), text);
}

static void model_log(void *user, gb_status status, const char *category, const char *message) {
    log_message((const instance *)user, (fmi3Status)status, category, message);
}

static const char *phase_name(phase p) {
    switch (p) {
    case PHASE_INSTANTIATED: return "instantiated";
    case PHASE_INITIALIZATION: return "in Initialization Mode";
    case PHASE_STEP_MODE: return "in Step Mode";
    case PHASE_STEP_DISCARDED: return "in Step Mode after a discarded step";
    case PHASE_TERMINATED: return "terminated";
    case PHASE_ERROR: return "in the error state (after fmi3Error: fmi3Reset, fmi3SetFMUState, fmi3Terminate or "
                             "fmi3FreeInstance)";
    }
    return "unknown";
}

static fmi3Status fail(instance *fmu) {
    fmu->phase = PHASE_ERROR;
    return fmi3Error;
}

static int allowed(instance *fmu, const char *function, int phases) {
    if (fmu == NULL) {
        return 0;
    }
    if (!(fmu->phase & phases)) {
        logf_status(fmu, fmi3Error, "%s is not allowed when the FMU is %s (FMI 3.0 co-simulation state machine)",
                    function, phase_name(fmu->phase));
        fail(fmu);
        return 0;
    }
    return 1;
}

#define BEGIN(F) \
    instance *fmu = (instance *)c; \
    if (!allowed(fmu, #F, MASK_##F)) return fmi3Error

static fmi3Status not_provided(fmi3Instance c, const char *function) {
    instance *fmu = (instance *)c;
    if (fmu == NULL) {
        return fmi3Error;
    }
    logf_status(fmu, fmi3Error, "%s: not provided by this FMU (co-simulation without event mode, clocks, "
                "derivatives or configuration mode)", function);
    return fail(fmu);
}

static fmi3Status no_variables(fmi3Instance c, const char *function, const fmi3ValueReference vr[], size_t nvr) {
    instance *fmu = (instance *)c;
    if (fmu == NULL) {
        return fmi3Error;
    }
    if (nvr > 0) {
        if (vr == NULL) {
            logf_status(fmu, fmi3Error, "%s: valueReferences = NULL is out of range: allowed an array of "
                        "nValueReferences = %lu references", function, (unsigned long)nvr);
        } else {
            logf_status(fmu, fmi3Error, "%s: valueReference %u is out of range: allowed none (this FMU has no "
                        "variables of this type: Float64, Int32 and Boolean only)", function, vr[0]);
        }
        return fail(fmu);
    }
    return fmi3OK;
}

/* Elements of FMI 3.0 variable vr (the arrays' width), 0 if vr is not an FMI 3.0 reference. */
static size_t width(unsigned int vr) {
    if (vr == VR_TIME) return 1;
    if (vr >= GB_VR_COUNT) return 0;
    if (vr == GB_VR_GAUGE_POSITION_1 || vr == GB_VR_STRAIN_1) return GB_GAUGE_COUNT;
    if ((vr > GB_VR_GAUGE_POSITION_1 && vr < GB_VR_GAUGE_POSITION_1 + GB_GAUGE_COUNT)
        || (vr > GB_VR_STRAIN_1 && vr < GB_VR_STRAIN_1 + GB_GAUGE_COUNT)) return 0;
    return 1;
}

/* The references and the value count of a get or set: the NULL checks, every reference an
 * FMI 3.0 one of this kind, nValues their elements. 0 (logged, error state) if not. */
static int layout(instance *fmu, const char *function, const fmi3ValueReference vr[], size_t nvr,
                  const void *values, size_t nValues, gb_kind kind) {
    size_t i, count = 0;
    if (nvr > 0 && vr == NULL) {
        logf_status(fmu, fmi3Error, "%s: valueReferences = NULL is out of range: allowed an array of "
                    "nValueReferences = %lu references", function, (unsigned long)nvr);
        fail(fmu);
        return 0;
    }
    for (i = 0; i < nvr; i++) {
        size_t n = width(vr[i]);
        gb_kind of = vr[i] == VR_TIME ? GB_KIND_REAL : gb_variable_kind(vr[i]);
        if (n == 0 || of != kind) {
            logf_status(fmu, fmi3Error, "%s: valueReference %u is out of range: allowed the references of this "
                        "FMU's %s variables (modelDescription.xml)", function, vr[i],
                        kind == GB_KIND_REAL ? "Float64" : kind == GB_KIND_INTEGER ? "Int32" : "Boolean");
            fail(fmu);
            return 0;
        }
        count += n;
    }
    if (count != nValues || (nValues > 0 && values == NULL)) {
        if (count != nValues) {
            logf_status(fmu, fmi3Error, "%s: nValues = %lu is out of range: allowed %lu (the elements of the "
                        "variables referenced)", function, (unsigned long)nValues, (unsigned long)count);
        } else {
            logf_status(fmu, fmi3Error, "%s: values = NULL is out of range: allowed an array of nValues = %lu",
                        function, (unsigned long)nValues);
        }
        fail(fmu);
        return 0;
    }
    return 1;
}

/* -- life cycle ------------------------------------------------------------------------- */
const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    size_t i;
    BEGIN(fmi3SetDebugLogging);
    if (nCategories > 0 && categories == NULL) {
        logf_status(fmu, fmi3Error, "fmi3SetDebugLogging: categories = NULL is out of range: allowed an array of "
                    "nCategories = %lu names", (unsigned long)nCategories);
        return fail(fmu);
    }
    for (i = 0; i < nCategories; i++) {
        const char *name = categories[i];
        if (name == NULL || (strcmp(name, "logAll") != 0 && strcmp(name, "logStatusWarning") != 0
                             && strcmp(name, "logStatusDiscard") != 0 && strcmp(name, "logStatusError") != 0
                             && strcmp(name, "logStatusFatal") != 0)) {
            logf_status(fmu, fmi3Error, "fmi3SetDebugLogging: unknown log category %s (allowed: logAll, "
                        "logStatusWarning, logStatusDiscard, logStatusError, logStatusFatal)",
                        name == NULL ? "NULL" : name);
            return fail(fmu);
        }
    }
    fmu->debug_logging = loggingOn ? 1 : 0;
    return fmi3OK;
}

static void refuse_instantiation(fmi3LogMessageCallback logger, fmi3InstanceEnvironment environment,
                                 const char *text) {
    if (logger != NULL) {
        logger(environment, fmi3Error, "logStatusError", text);
    }
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    refuse_instantiation(logMessage, instanceEnvironment, "fmi3InstantiateModelExchange: this FMU is for "
                         "co-simulation only (fmi3InstantiateCoSimulation)");
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage,
                                               fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    refuse_instantiation(logMessage, instanceEnvironment, "fmi3InstantiateScheduledExecution: this FMU is for "
                         "co-simulation only (fmi3InstantiateCoSimulation)");
    return NULL;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    instance *fmu;
    const char *name = instanceName != NULL ? instanceName : "";
    char text[512];
    (void)resourcePath; (void)visible; (void)requiredIntermediateVariables; (void)intermediateUpdate;
    if (instantiationToken == NULL || strcmp(instantiationToken, GB_BUILD_GUID) != 0) {
        snprintf(text, sizeof text, "fmi3InstantiateCoSimulation: instantiationToken %.200s is not this FMU's (%s): "
                 "the binary and the modelDescription.xml come from different builds",
                 instantiationToken == NULL ? "NULL" : instantiationToken, GB_BUILD_GUID);
        refuse_instantiation(logMessage, instanceEnvironment, text);
        return NULL;
    }
    if (eventModeUsed || nRequiredIntermediateVariables > 0) {
        refuse_instantiation(logMessage, instanceEnvironment, eventModeUsed
                             ? "fmi3InstantiateCoSimulation: eventModeUsed = true is out of range: allowed false "
                               "(hasEventMode = false)"
                             : "fmi3InstantiateCoSimulation: nRequiredIntermediateVariables > 0 is out of range: "
                               "allowed 0 (providesIntermediateUpdate = false)");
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
    fmu->logger = logMessage;
    fmu->environment = instanceEnvironment;
    fmu->debug_logging = loggingOn ? 1 : 0;
    fmu->early_return_allowed = earlyReturnAllowed ? 1 : 0;
    fmu->phase = PHASE_INSTANTIATED;
    fmu->stop_time = INFINITY;
    fmu->model = gb_create(model_log, fmu);
    if (fmu->model == NULL || gb_apply_build_starts(fmu->model) != GB_OK) {
        logf_status(fmu, fmi3Error, "fmi3InstantiateCoSimulation: %s", fmu->model == NULL ? "out of memory"
                    : gb_last_message(fmu->model));
        gb_free(fmu->model);
        free(fmu->name);
        free(fmu);
        return NULL;
    }
    return fmu;
}

void fmi3FreeInstance(fmi3Instance c) {
    instance *fmu = (instance *)c;
    if (fmu == NULL) {
        return;
    }
    gb_free(fmu->model);
    free(fmu->name);
    free(fmu);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    BEGIN(fmi3EnterInitializationMode);
    (void)toleranceDefined;
    (void)tolerance;
    if (stopTimeDefined && !(isfinite(stopTime) && isfinite(startTime) && stopTime >= startTime)) {
        logf_status(fmu, fmi3Error, "fmi3EnterInitializationMode: stopTime = %.17g is out of range: allowed a "
                    "finite time >= startTime = %.17g", stopTime, startTime);
        return fail(fmu);
    }
    if (gb_setup_experiment(fmu->model, startTime) != GB_OK) {
        return fail(fmu);
    }
    fmu->stop_time_defined = stopTimeDefined ? 1 : 0;
    fmu->stop_time = stopTimeDefined ? stopTime : INFINITY;
    fmu->phase = PHASE_INITIALIZATION;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance c) {
    gb_status status;
    BEGIN(fmi3ExitInitializationMode);
    status = gb_initialize(fmu->model);
    if (status != GB_OK && status != GB_WARNING) {
        return fail(fmu);
    }
    fmu->phase = PHASE_STEP_MODE;  /* no event mode: straight to Step Mode */
    return status == GB_WARNING ? fmi3Warning : fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance c) {
    BEGIN(fmi3Terminate);
    fmu->phase = PHASE_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance c) {
    BEGIN(fmi3Reset);
    gb_reset(fmu->model);
    if (gb_apply_build_starts(fmu->model) != GB_OK) {
        return fail(fmu);
    }
    fmu->stop_time_defined = 0;
    fmu->stop_time = INFINITY;
    fmu->phase = PHASE_INSTANTIATED;
    return fmi3OK;
}

/* -- values ------------------------------------------------------------------------------ */
fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Float64 values[], size_t nValues) {
    size_t i, j, k = 0;
    BEGIN(fmi3GetFloat64);
    if (!layout(fmu, "fmi3GetFloat64", valueReferences, nValueReferences, values, nValues, GB_KIND_REAL)) {
        return fmi3Error;
    }
    for (i = 0; i < nValueReferences; i++) {
        if (valueReferences[i] == VR_TIME) {
            values[k++] = gb_time(fmu->model);
            continue;
        }
        for (j = 0; j < width(valueReferences[i]); j++) {
            gb_get_real(fmu->model, valueReferences[i] + (unsigned int)j, &values[k++]);
        }
    }
    return fmi3OK;
}

fmi3Status fmi3GetInt32(fmi3Instance c, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Int32 values[], size_t nValues) {
    size_t i;
    BEGIN(fmi3GetInt32);
    if (!layout(fmu, "fmi3GetInt32", valueReferences, nValueReferences, values, nValues, GB_KIND_INTEGER)) {
        return fmi3Error;
    }
    for (i = 0; i < nValueReferences; i++) {
        int v = 0;
        gb_get_integer(fmu->model, valueReferences[i], &v);
        values[i] = v;
    }
    return fmi3OK;
}

fmi3Status fmi3GetBoolean(fmi3Instance c, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Boolean values[], size_t nValues) {
    size_t i;
    BEGIN(fmi3GetBoolean);
    if (!layout(fmu, "fmi3GetBoolean", valueReferences, nValueReferences, values, nValues, GB_KIND_BOOLEAN)) {
        return fmi3Error;
    }
    for (i = 0; i < nValueReferences; i++) {
        int v = 0;
        gb_get_boolean(fmu->model, valueReferences[i], &v);
        values[i] = v ? fmi3True : fmi3False;
    }
    return fmi3OK;
}

/* All or nothing: every value checked before any is written. */
fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Float64 values[], size_t nValues) {
    size_t i, j, k;
    BEGIN(fmi3SetFloat64);
    if (!layout(fmu, "fmi3SetFloat64", valueReferences, nValueReferences, values, nValues, GB_KIND_REAL)) {
        return fmi3Error;
    }
    for (i = 0, k = 0; i < nValueReferences; i++) {
        if (valueReferences[i] == VR_TIME) {
            logf_status(fmu, fmi3Error, "fmi3SetFloat64: time is out of range: allowed nothing (the independent "
                        "variable is read only)");
            return fail(fmu);
        }
        for (j = 0; j < width(valueReferences[i]); j++, k++) {
            if (gb_check_real(fmu->model, valueReferences[i] + (unsigned int)j, values[k]) != GB_OK) {
                return fail(fmu);
            }
        }
    }
    for (i = 0, k = 0; i < nValueReferences; i++) {
        for (j = 0; j < width(valueReferences[i]); j++, k++) {
            gb_set_real(fmu->model, valueReferences[i] + (unsigned int)j, values[k]);
        }
    }
    return fmi3OK;
}

fmi3Status fmi3SetInt32(fmi3Instance c, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Int32 values[], size_t nValues) {
    size_t i;
    BEGIN(fmi3SetInt32);
    if (!layout(fmu, "fmi3SetInt32", valueReferences, nValueReferences, values, nValues, GB_KIND_INTEGER)) {
        return fmi3Error;
    }
    for (i = 0; i < nValueReferences; i++) {
        if (gb_check_integer(fmu->model, valueReferences[i], values[i]) != GB_OK) {
            return fail(fmu);
        }
    }
    for (i = 0; i < nValueReferences; i++) {
        gb_set_integer(fmu->model, valueReferences[i], values[i]);
    }
    return fmi3OK;
}

fmi3Status fmi3SetBoolean(fmi3Instance c, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Boolean values[], size_t nValues) {
    size_t i;
    BEGIN(fmi3SetBoolean);
    if (!layout(fmu, "fmi3SetBoolean", valueReferences, nValueReferences, values, nValues, GB_KIND_BOOLEAN)) {
        return fmi3Error;
    }
    for (i = 0; i < nValueReferences; i++) {
        if (gb_check_boolean(fmu->model, valueReferences[i], values[i] ? 1 : 0) != GB_OK) {
            return fail(fmu);
        }
    }
    for (i = 0; i < nValueReferences; i++) {
        gb_set_boolean(fmu->model, valueReferences[i], values[i] ? 1 : 0);
    }
    return fmi3OK;
}

/* Dependencies as the modelDescription's ModelStructure: solver.min_step on the internal
 * step and the escape refinement, the outputs on nothing (no direct feedthrough). */
static size_t dependencies_of(unsigned int vr, const unsigned int **list) {
    static const unsigned int min_step[] = {GB_VR_SOLVER_INTERNAL_STEP, GB_VR_SOLVER_ESCAPE_REFINEMENT};
    if (vr == GB_VR_SOLVER_MIN_STEP) {
        *list = min_step;
        return 2;
    }
    *list = NULL;
    return 0;
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance c, fmi3ValueReference valueReference,
                                               size_t *nDependencies) {
    const unsigned int *list;
    BEGIN(fmi3GetNumberOfVariableDependencies);
    if (nDependencies == NULL || width(valueReference) == 0) {
        logf_status(fmu, fmi3Error, "fmi3GetNumberOfVariableDependencies: %s is out of range: allowed %s",
                    nDependencies == NULL ? "nDependencies = NULL" : "the valueReference",
                    nDependencies == NULL ? "a pointer" : "a reference of this FMU");
        return fail(fmu);
    }
    *nDependencies = dependencies_of(valueReference, &list);
    return fmi3OK;
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance c, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies) {
    const unsigned int *list;
    size_t i, n;
    BEGIN(fmi3GetVariableDependencies);
    n = width(dependent) == 0 ? 0 : dependencies_of(dependent, &list);
    if (width(dependent) == 0 || nDependencies != n
        || (n > 0 && (elementIndicesOfDependent == NULL || independents == NULL
                      || elementIndicesOfIndependents == NULL || dependencyKinds == NULL))) {
        logf_status(fmu, fmi3Error, "fmi3GetVariableDependencies: valueReference %u with nDependencies = %lu is "
                    "out of range: allowed a reference of this FMU, its fmi3GetNumberOfVariableDependencies and "
                    "arrays of that length", dependent, (unsigned long)nDependencies);
        return fail(fmu);
    }
    for (i = 0; i < n; i++) {
        elementIndicesOfDependent[i] = 0;
        independents[i] = list[i];
        elementIndicesOfIndependents[i] = 0;
        dependencyKinds[i] = fmi3Dependent;
    }
    return fmi3OK;
}

/* -- FMU state --------------------------------------------------------------------------- */
fmi3Status fmi3GetFMUState(fmi3Instance c, fmi3FMUState *FMUState) {
    fmu_state *saved;
    BEGIN(fmi3GetFMUState);
    if (FMUState == NULL) {
        logf_status(fmu, fmi3Error, "fmi3GetFMUState: FMUState = NULL is out of range: allowed a pointer");
        return fail(fmu);
    }
    saved = (fmu_state *)*FMUState;
    if (saved == NULL) {
        saved = (fmu_state *)calloc(1, sizeof *saved);
        if (saved == NULL) {
            logf_status(fmu, fmi3Error, "fmi3GetFMUState: out of memory");
            return fail(fmu);
        }
    }
    if (gb_get_state(fmu->model, &saved->state) != GB_OK) {
        if (*FMUState == NULL) {
            gb_state_free(saved->state);
            free(saved);
        }
        return fail(fmu);
    }
    saved->phase = fmu->phase;
    *FMUState = saved;
    return fmi3OK;
}

fmi3Status fmi3SetFMUState(fmi3Instance c, fmi3FMUState FMUState) {
    const fmu_state *saved = (const fmu_state *)FMUState;
    BEGIN(fmi3SetFMUState);
    if (saved == NULL || saved->state == NULL) {
        logf_status(fmu, fmi3Error, "fmi3SetFMUState: FMUState = NULL is out of range: allowed a state from "
                    "fmi3GetFMUState or fmi3DeserializeFMUState of this FMU");
        return fail(fmu);
    }
    if (gb_set_state(fmu->model, saved->state) != GB_OK) {
        return fail(fmu);
    }
    if (!gb_initialized(fmu->model)) {
        fmu->phase = saved->phase == PHASE_INITIALIZATION ? PHASE_INITIALIZATION : PHASE_INSTANTIATED;
    } else {
        fmu->phase = gb_stopped(fmu->model) ? PHASE_STEP_DISCARDED : PHASE_STEP_MODE;
    }
    return fmi3OK;
}

fmi3Status fmi3FreeFMUState(fmi3Instance c, fmi3FMUState *FMUState) {
    fmu_state *saved;
    BEGIN(fmi3FreeFMUState);
    if (FMUState == NULL || *FMUState == NULL) {
        return fmi3OK;
    }
    saved = (fmu_state *)*FMUState;
    gb_state_free(saved->state);
    free(saved);
    *FMUState = NULL;
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance c, fmi3FMUState FMUState, size_t *size) {
    const fmu_state *saved = (const fmu_state *)FMUState;
    BEGIN(fmi3SerializedFMUStateSize);
    if (saved == NULL || saved->state == NULL || size == NULL) {
        logf_status(fmu, fmi3Error, "fmi3SerializedFMUStateSize: %s = NULL is out of range: allowed %s",
                    size == NULL ? "size" : "FMUState", size == NULL ? "a pointer" : "a state of this FMU");
        return fail(fmu);
    }
    *size = gb_serialized_size(saved->state);
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance c, fmi3FMUState FMUState, fmi3Byte serializedState[], size_t size) {
    const fmu_state *saved = (const fmu_state *)FMUState;
    BEGIN(fmi3SerializeFMUState);
    if (saved == NULL || saved->state == NULL || serializedState == NULL) {
        logf_status(fmu, fmi3Error, "fmi3SerializeFMUState: %s = NULL is out of range: allowed %s",
                    serializedState == NULL ? "serializedState" : "FMUState",
                    serializedState == NULL ? "a buffer of fmi3SerializedFMUStateSize bytes" : "a state of this FMU");
        return fail(fmu);
    }
    if (gb_serialize(fmu->model, saved->state, (unsigned char *)serializedState, size) != GB_OK) {
        return fail(fmu);
    }
    return fmi3OK;
}

/* Bytes it refuses leave *FMUState as it was. */
fmi3Status fmi3DeserializeFMUState(fmi3Instance c, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState) {
    fmu_state *saved;
    int fresh;
    BEGIN(fmi3DeserializeFMUState);
    if (FMUState == NULL || serializedState == NULL) {
        logf_status(fmu, fmi3Error, "fmi3DeserializeFMUState: %s = NULL is out of range: allowed %s",
                    FMUState == NULL ? "FMUState" : "serializedState",
                    FMUState == NULL ? "a state pointer" : "the bytes of fmi3SerializeFMUState");
        return fail(fmu);
    }
    saved = (fmu_state *)*FMUState;
    fresh = saved == NULL;
    if (fresh) {
        saved = (fmu_state *)calloc(1, sizeof *saved);
        if (saved == NULL) {
            logf_status(fmu, fmi3Error, "fmi3DeserializeFMUState: out of memory");
            return fail(fmu);
        }
    }
    if (gb_deserialize(fmu->model, (const unsigned char *)serializedState, size, &saved->state) != GB_OK) {
        if (fresh) {
            free(saved);
        }
        return fail(fmu);
    }
    saved->phase = (phase)0;
    *FMUState = saved;
    return fmi3OK;
}

/* -- co-simulation ----------------------------------------------------------------------- */
fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    gb_status status;
    BEGIN(fmi3DoStep);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (eventHandlingNeeded == NULL || terminateSimulation == NULL || earlyReturn == NULL
        || lastSuccessfulTime == NULL) {
        logf_status(fmu, fmi3Error, "fmi3DoStep: a NULL output pointer (eventHandlingNeeded, terminateSimulation, "
                    "earlyReturn, lastSuccessfulTime) is out of range: allowed pointers");
        return fail(fmu);
    }
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = gb_time(fmu->model);
    if (fmu->stop_time_defined) {
        double end = currentCommunicationPoint + communicationStepSize;
        if (end > fmu->stop_time + 1e-9 * fmax(fabs(fmu->stop_time), communicationStepSize)) {
            logf_status(fmu, fmi3Error, "fmi3DoStep: a step of %.17g s from t = %.17g s ends at %.17g s, past the "
                        "stop time %.17g s of fmi3EnterInitializationMode: allowed steps that end by the stop time",
                        communicationStepSize, currentCommunicationPoint, end, fmu->stop_time);
            return fail(fmu);
        }
    } else if (gb_internal_steps(fmu->model, communicationStepSize) > GB_MAX_STEPS_PER_CALL) {
        double internal_step = 0.0;
        gb_get_real(fmu->model, GB_VR_SOLVER_INTERNAL_STEP, &internal_step);
        logf_status(fmu, fmi3Error, "fmi3DoStep: communicationStepSize = %.17g s is out of range: allowed at most "
                    "%.0f internal steps a call (%.6g s) when no stop time is set: declare the stop time in "
                    "fmi3EnterInitializationMode, or take shorter steps", communicationStepSize,
                    GB_MAX_STEPS_PER_CALL, GB_MAX_STEPS_PER_CALL * internal_step);
        return fail(fmu);
    }
    status = gb_do_step(fmu->model, currentCommunicationPoint, communicationStepSize);
    *lastSuccessfulTime = gb_time(fmu->model);
    switch (status) {
    case GB_OK: return fmi3OK;
    case GB_WARNING: return fmi3Warning;
    case GB_ESCAPED:  /* the run ends here: the importer terminates */
        *terminateSimulation = fmi3True;
        if (fmu->early_return_allowed) {
            *earlyReturn = fmi3True;
            *lastSuccessfulTime = gb_stop_time_reached(fmu->model);
        }
        return fmi3OK;
    case GB_DISCARD: case GB_STEP_TOO_LARGE:
        *terminateSimulation = status == GB_STEP_TOO_LARGE ? fmi3True : fmi3False;
        fmu->phase = PHASE_STEP_DISCARDED;
        return fmi3Discard;
    default:
        return fail(fmu);
    }
}

/* -- what this FMU does not provide (co-simulation without event mode, clocks, derivatives,
 * configuration mode; no variables of the other types): fmi3Error, error state ---------- */
fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    
    return not_provided(instance, "fmi3EnterEventMode");
}

fmi3Status fmi3GetFloat32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Float32 values[], size_t nValues) {
    (void)values; (void)nValues;
    return no_variables(instance, "fmi3GetFloat32", valueReferences, nValueReferences);
}

fmi3Status fmi3GetInt8(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Int8 values[], size_t nValues) {
    (void)values; (void)nValues;
    return no_variables(instance, "fmi3GetInt8", valueReferences, nValueReferences);
}

fmi3Status fmi3GetUInt8(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt8 values[], size_t nValues) {
    (void)values; (void)nValues;
    return no_variables(instance, "fmi3GetUInt8", valueReferences, nValueReferences);
}

fmi3Status fmi3GetInt16(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Int16 values[], size_t nValues) {
    (void)values; (void)nValues;
    return no_variables(instance, "fmi3GetInt16", valueReferences, nValueReferences);
}

fmi3Status fmi3GetUInt16(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt16 values[], size_t nValues) {
    (void)values; (void)nValues;
    return no_variables(instance, "fmi3GetUInt16", valueReferences, nValueReferences);
}

fmi3Status fmi3GetUInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt32 values[], size_t nValues) {
    (void)values; (void)nValues;
    return no_variables(instance, "fmi3GetUInt32", valueReferences, nValueReferences);
}

fmi3Status fmi3GetInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Int64 values[], size_t nValues) {
    (void)values; (void)nValues;
    return no_variables(instance, "fmi3GetInt64", valueReferences, nValueReferences);
}

fmi3Status fmi3GetUInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt64 values[], size_t nValues) {
    (void)values; (void)nValues;
    return no_variables(instance, "fmi3GetUInt64", valueReferences, nValueReferences);
}

fmi3Status fmi3GetString(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3String values[], size_t nValues) {
    (void)values; (void)nValues;
    return no_variables(instance, "fmi3GetString", valueReferences, nValueReferences);
}

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, size_t valueSizes[], fmi3Binary values[], size_t nValues) {
    (void)valueSizes; (void)values; (void)nValues;
    return no_variables(instance, "fmi3GetBinary", valueReferences, nValueReferences);
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Clock values[]) {
    (void)values;
    return no_variables(instance, "fmi3GetClock", valueReferences, nValueReferences);
}

fmi3Status fmi3SetFloat32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Float32 values[], size_t nValues) {
    (void)values; (void)nValues;
    return no_variables(instance, "fmi3SetFloat32", valueReferences, nValueReferences);
}

fmi3Status fmi3SetInt8(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Int8 values[], size_t nValues) {
    (void)values; (void)nValues;
    return no_variables(instance, "fmi3SetInt8", valueReferences, nValueReferences);
}

fmi3Status fmi3SetUInt8(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt8 values[], size_t nValues) {
    (void)values; (void)nValues;
    return no_variables(instance, "fmi3SetUInt8", valueReferences, nValueReferences);
}

fmi3Status fmi3SetInt16(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Int16 values[], size_t nValues) {
    (void)values; (void)nValues;
    return no_variables(instance, "fmi3SetInt16", valueReferences, nValueReferences);
}

fmi3Status fmi3SetUInt16(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt16 values[], size_t nValues) {
    (void)values; (void)nValues;
    return no_variables(instance, "fmi3SetUInt16", valueReferences, nValueReferences);
}

fmi3Status fmi3SetUInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt32 values[], size_t nValues) {
    (void)values; (void)nValues;
    return no_variables(instance, "fmi3SetUInt32", valueReferences, nValueReferences);
}

fmi3Status fmi3SetInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Int64 values[], size_t nValues) {
    (void)values; (void)nValues;
    return no_variables(instance, "fmi3SetInt64", valueReferences, nValueReferences);
}

fmi3Status fmi3SetUInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt64 values[], size_t nValues) {
    (void)values; (void)nValues;
    return no_variables(instance, "fmi3SetUInt64", valueReferences, nValueReferences);
}

fmi3Status fmi3SetString(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3String values[], size_t nValues) {
    (void)values; (void)nValues;
    return no_variables(instance, "fmi3SetString", valueReferences, nValueReferences);
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const size_t valueSizes[], const fmi3Binary values[], size_t nValues) {
    (void)valueSizes; (void)values; (void)nValues;
    return no_variables(instance, "fmi3SetBinary", valueReferences, nValueReferences);
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Clock values[]) {
    (void)values;
    return no_variables(instance, "fmi3SetClock", valueReferences, nValueReferences);
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed; (void)sensitivity; (void)nSensitivity;
    return not_provided(instance, "fmi3GetDirectionalDerivative");
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed; (void)sensitivity; (void)nSensitivity;
    return not_provided(instance, "fmi3GetAdjointDerivative");
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    
    return not_provided(instance, "fmi3EnterConfigurationMode");
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    
    return not_provided(instance, "fmi3ExitConfigurationMode");
}

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]) {
    (void)valueReferences; (void)nValueReferences; (void)intervals; (void)qualifiers;
    return not_provided(instance, "fmi3GetIntervalDecimal");
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[]) {
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions; (void)qualifiers;
    return not_provided(instance, "fmi3GetIntervalFraction");
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Float64 shifts[]) {
    (void)valueReferences; (void)nValueReferences; (void)shifts;
    return not_provided(instance, "fmi3GetShiftDecimal");
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    return not_provided(instance, "fmi3GetShiftFraction");
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Float64 intervals[]) {
    (void)valueReferences; (void)nValueReferences; (void)intervals;
    return not_provided(instance, "fmi3SetIntervalDecimal");
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    return not_provided(instance, "fmi3SetIntervalFraction");
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Float64 shifts[]) {
    (void)valueReferences; (void)nValueReferences; (void)shifts;
    return not_provided(instance, "fmi3SetShiftDecimal");
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    return not_provided(instance, "fmi3SetShiftFraction");
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    
    return not_provided(instance, "fmi3EvaluateDiscreteStates");
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean* discreteStatesNeedUpdate, fmi3Boolean* terminateSimulation, fmi3Boolean* nominalsOfContinuousStatesChanged, fmi3Boolean* valuesOfContinuousStatesChanged, fmi3Boolean* nextEventTimeDefined, fmi3Float64* nextEventTime) {
    (void)discreteStatesNeedUpdate; (void)terminateSimulation; (void)nominalsOfContinuousStatesChanged; (void)valuesOfContinuousStatesChanged; (void)nextEventTimeDefined; (void)nextEventTime;
    return not_provided(instance, "fmi3UpdateDiscreteStates");
}

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    
    return not_provided(instance, "fmi3EnterContinuousTimeMode");
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean* enterEventMode, fmi3Boolean* terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint; (void)enterEventMode; (void)terminateSimulation;
    return not_provided(instance, "fmi3CompletedIntegratorStep");
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    (void)time;
    return not_provided(instance, "fmi3SetTime");
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[], size_t nContinuousStates) {
    (void)continuousStates; (void)nContinuousStates;
    return not_provided(instance, "fmi3SetContinuousStates");
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[], size_t nContinuousStates) {
    (void)derivatives; (void)nContinuousStates;
    return not_provided(instance, "fmi3GetContinuousStateDerivatives");
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators) {
    (void)eventIndicators; (void)nEventIndicators;
    return not_provided(instance, "fmi3GetEventIndicators");
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates) {
    (void)continuousStates; (void)nContinuousStates;
    return not_provided(instance, "fmi3GetContinuousStates");
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nContinuousStates) {
    (void)nominals; (void)nContinuousStates;
    return not_provided(instance, "fmi3GetNominalsOfContinuousStates");
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t* nEventIndicators) {
    (void)nEventIndicators;
    return not_provided(instance, "fmi3GetNumberOfEventIndicators");
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t* nContinuousStates) {
    (void)nContinuousStates;
    return not_provided(instance, "fmi3GetNumberOfContinuousStates");
}

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    
    return not_provided(instance, "fmi3EnterStepMode");
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues) {
    (void)valueReferences; (void)nValueReferences; (void)orders; (void)values; (void)nValues;
    return not_provided(instance, "fmi3GetOutputDerivatives");
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference, fmi3Float64 activationTime) {
    (void)clockReference; (void)activationTime;
    return not_provided(instance, "fmi3ActivateModelPartition");
}

