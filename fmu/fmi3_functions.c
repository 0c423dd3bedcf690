/*
 * FMI 3.0 entry points of the toolkit's FMU runtime: every function of fmi3Functions.h.
 *
 * Each function checks its instance pointer, traces the call (category logCalls), checks the
 * state machine (an illegal call returns fmi3Error and logs why, in category logStatusError)
 * and hands over to fmu_core.c, which checks value references, sizes and pointers.
 * Capabilities the FMU does not declare (Scheduled Execution, clocks, event mode in
 * Co-Simulation, output derivatives, configuration mode) refuse with a message saying so.
 * See README.md for the semantics.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "fmu_core.h"

#define INST FMU_MODE_INSTANTIATED
#define INIT FMU_MODE_INITIALIZATION
#define EVENT FMU_MODE_EVENT
#define CONT FMU_MODE_CONTINUOUS_TIME
#define STEP FMU_MODE_STEP
#define TERM FMU_MODE_TERMINATED
#define ERR FMU_MODE_ERROR
#define ANY FMU_MODE_ANY

/* Modes in which each group of functions may be called (FMI 3.0 sec. 3.2 and 4.2). */
#define MASK_GET (INIT | EVENT | CONT | STEP | TERM | ERR)
#define MASK_SET (INST | INIT | EVENT | CONT | STEP)
#define MASK_TERMINATE (EVENT | CONT | STEP)
#define MASK_DERIVATIVE (INIT | EVENT | CONT | STEP | TERM | ERR)
#define MASK_ME_READ (INIT | EVENT | CONT | TERM | ERR)

typedef struct {
    fmi3InstanceEnvironment environment;
    fmi3LogMessageCallback log_message;
} fmi3_environment;

static void fmi3_log(void *environment, const char *instance_name, fmu_status status,
                     const char *category, const char *message) {
    fmi3_environment *env = (fmi3_environment *)environment;
    (void)instance_name;
    if (env && env->log_message)
        env->log_message(env->environment, (fmi3Status)status, category, message);
}

#define BEGIN(mask) FMU_BEGIN(instance, fmi3Error, mask)
#define BEGIN_ARGS(mask, ...) FMU_BEGIN_ARGS(instance, fmi3Error, mask, __VA_ARGS__)
#define KIND(kind) FMU_REQUIRE_KIND(fmi3Status, kind)

/* ============================================================== common functions */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    BEGIN_ARGS(ANY, "loggingOn=%d, nCategories=%lu", (int)loggingOn, (unsigned long)nCategories);
    return (fmi3Status)fmu_set_debug_logging(inst, function, loggingOn, nCategories,
                                             categories);
}

/* A message before an instance exists: "<function>: <text>" to the importer's callback. */
static void early_message(fmi3LogMessageCallback log_message, fmi3InstanceEnvironment environment,
                          const char *function, const char *text) {
    char message[512];
    if (!log_message) return;
    snprintf(message, sizeof message, "%s: %s", function, text);
    log_message(environment, fmi3Error, "logStatusError", message);
}

static fmi3Instance instantiate(const char *function, fmi3String instanceName,
                                fmi3String instantiationToken, fmu_interface kind,
                                fmi3Boolean loggingOn, fmi3InstanceEnvironment environment,
                                fmi3LogMessageCallback logMessage) {
    fmu_instance *inst;
    fmi3_environment *env = (fmi3_environment *)calloc(1, sizeof *env);
    if (!env) {
        early_message(logMessage, environment, function, "out of memory");
        return NULL;
    }
    env->environment = environment;
    env->log_message = logMessage;
    inst = fmu_instantiate(function, instanceName, kind, 3, instantiationToken, fmi3_log, env,
                           loggingOn);
    if (!inst) {
        free(env);
        return NULL;
    }
    fmu_log_call(inst, "%s(loggingOn=%d)", function, (int)loggingOn);
    return (fmi3Instance)inst;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)resourcePath; /* the FMU reads no resources */
    (void)visible;
    return instantiate(__func__, instanceName, instantiationToken,
                       FMU_MODEL_EXCHANGE, loggingOn, instanceEnvironment, logMessage);
}

fmi3Instance fmi3InstantiateCoSimulation(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
    fmi3Boolean earlyReturnAllowed, const fmi3ValueReference requiredIntermediateVariables[],
    size_t nRequiredIntermediateVariables, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)resourcePath;
    (void)visible;
    /* A step never returns early and there is no intermediate update (providesIntermediate-
     * Update=false), so these requests cannot change anything. */
    (void)earlyReturnAllowed;
    (void)requiredIntermediateVariables;
    (void)nRequiredIntermediateVariables;
    (void)intermediateUpdate;
    if (eventModeUsed) {
        early_message(logMessage, instanceEnvironment, __func__,
                      "eventModeUsed is true but this FMU has no event mode in Co-Simulation "
                      "(hasEventMode=false)");
        return NULL;
    }
    return instantiate(__func__, instanceName, instantiationToken,
                       FMU_CO_SIMULATION, loggingOn, instanceEnvironment, logMessage);
}

fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
    fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName;
    (void)instantiationToken;
    (void)resourcePath;
    (void)visible;
    (void)loggingOn;
    (void)clockUpdate;
    (void)lockPreemption;
    (void)unlockPreemption;
    early_message(logMessage, instanceEnvironment, __func__,
                  "this FMU provides Model Exchange and Co-Simulation only (no "
                  "ScheduledExecution element in its description)");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
    fmu_instance *inst = (fmu_instance *)instance;
    void *env;
    if (!fmu_is_instance(inst)) return;
    fmu_log_call(inst, "%s", __func__);
    env = fmu_environment(inst);
    fmu_free_instance(inst);
    free(env);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    fmu_status status;
    BEGIN_ARGS(INST, "toleranceDefined=%d, tolerance=%g, startTime=%.17g, stopTimeDefined=%d, "
               "stopTime=%.17g", (int)toleranceDefined, tolerance, startTime,
               (int)stopTimeDefined, stopTime);
    /* The tolerance has no use: Co-Simulation integrates with a fixed RK4 step. */
    status = fmu_setup_experiment(inst, startTime, stopTimeDefined, stopTime);
    if (status != FMU_OK) return (fmi3Status)status;
    return (fmi3Status)fmu_enter_initialization(inst);
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    BEGIN(INIT);
    return (fmi3Status)fmu_exit_initialization(inst);
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    BEGIN(CONT);
    fmu_set_mode(inst, EVENT);
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    BEGIN(MASK_TERMINATE);
    return (fmi3Status)fmu_terminate(inst);
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    BEGIN(ANY);
    return (fmi3Status)fmu_reset(inst);
}

/* ============================================================== variable values */

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Float64 values[], size_t nValues) {
    BEGIN_ARGS(MASK_GET, "nValueReferences=%lu", (unsigned long)nValueReferences);
    return (fmi3Status)fmu_get_float64(inst, function, valueReferences, nValueReferences,
                                       values, nValues);
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Float64 values[], size_t nValues) {
    BEGIN_ARGS(MASK_SET, "nValueReferences=%lu", (unsigned long)nValueReferences);
    return (fmi3Status)fmu_set_float64(inst, function, valueReferences, nValueReferences,
                                       values, nValues);
}

/* Every other type: the FMU has no variables of it, so only an empty request succeeds. */
#define NO_VARIABLES(verb, type, mask, value_type)                                            \
    fmi3Status fmi3##verb##type(fmi3Instance instance,                                       \
                                const fmi3ValueReference valueReferences[],                  \
                                size_t nValueReferences, value_type values[],                \
                                size_t nValues) {                                            \
        BEGIN_ARGS(mask, "nValueReferences=%lu",                         \
                   (unsigned long)nValueReferences);                                         \
        (void)values;                                                                        \
        (void)nValues;                                                                       \
        return (fmi3Status)fmu_no_variables_of_type(inst, function, valueReferences,  \
                                                    nValueReferences, #type);                \
    }

NO_VARIABLES(Get, Float32, MASK_GET, fmi3Float32)
NO_VARIABLES(Get, Int8, MASK_GET, fmi3Int8)
NO_VARIABLES(Get, UInt8, MASK_GET, fmi3UInt8)
NO_VARIABLES(Get, Int16, MASK_GET, fmi3Int16)
NO_VARIABLES(Get, UInt16, MASK_GET, fmi3UInt16)
NO_VARIABLES(Get, Int32, MASK_GET, fmi3Int32)
NO_VARIABLES(Get, UInt32, MASK_GET, fmi3UInt32)
NO_VARIABLES(Get, Int64, MASK_GET, fmi3Int64)
NO_VARIABLES(Get, UInt64, MASK_GET, fmi3UInt64)
NO_VARIABLES(Get, Boolean, MASK_GET, fmi3Boolean)
NO_VARIABLES(Get, String, MASK_GET, fmi3String)
NO_VARIABLES(Set, Float32, MASK_SET, const fmi3Float32)
NO_VARIABLES(Set, Int8, MASK_SET, const fmi3Int8)
NO_VARIABLES(Set, UInt8, MASK_SET, const fmi3UInt8)
NO_VARIABLES(Set, Int16, MASK_SET, const fmi3Int16)
NO_VARIABLES(Set, UInt16, MASK_SET, const fmi3UInt16)
NO_VARIABLES(Set, Int32, MASK_SET, const fmi3Int32)
NO_VARIABLES(Set, UInt32, MASK_SET, const fmi3UInt32)
NO_VARIABLES(Set, Int64, MASK_SET, const fmi3Int64)
NO_VARIABLES(Set, UInt64, MASK_SET, const fmi3UInt64)
NO_VARIABLES(Set, Boolean, MASK_SET, const fmi3Boolean)
NO_VARIABLES(Set, String, MASK_SET, const fmi3String)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, size_t valueSizes[], fmi3Binary values[],
                         size_t nValues) {
    BEGIN_ARGS(MASK_GET, "nValueReferences=%lu", (unsigned long)nValueReferences);
    (void)valueSizes;
    (void)values;
    (void)nValues;
    return (fmi3Status)fmu_no_variables_of_type(inst, function, valueReferences,
                                                nValueReferences, "Binary");
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, const size_t valueSizes[],
                         const fmi3Binary values[], size_t nValues) {
    BEGIN_ARGS(MASK_SET, "nValueReferences=%lu", (unsigned long)nValueReferences);
    (void)valueSizes;
    (void)values;
    (void)nValues;
    return (fmi3Status)fmu_no_variables_of_type(inst, function, valueReferences,
                                                nValueReferences, "Binary");
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Clock values[]) {
    BEGIN_ARGS(ANY, "nValueReferences=%lu", (unsigned long)nValueReferences);
    (void)values;
    return (fmi3Status)fmu_no_variables_of_type(inst, function, valueReferences,
                                                nValueReferences, "Clock");
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Clock values[]) {
    BEGIN_ARGS(ANY, "nValueReferences=%lu", (unsigned long)nValueReferences);
    (void)values;
    return (fmi3Status)fmu_no_variables_of_type(inst, function, valueReferences,
                                                nValueReferences, "Clock");
}

/* ================================================================ dependencies */

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance,
                                               fmi3ValueReference valueReference,
                                               size_t *nDependencies) {
    BEGIN_ARGS(ANY, "valueReference=%u", (unsigned)valueReference);
    return (fmi3Status)fmu_dependency_count(inst, function, valueReference, nDependencies);
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[],
                                       fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies) {
    size_t i;
    fmu_status status;
    BEGIN_ARGS(ANY, "dependent=%u, nDependencies=%lu",
               (unsigned)dependent, (unsigned long)nDependencies);
    if (nDependencies > 0 &&
        (!elementIndicesOfDependent || !elementIndicesOfIndependents || !dependencyKinds))
        return (fmi3Status)fmu_error(inst, "%s: an output array is NULL", function);
    status = fmu_dependencies(inst, function, dependent, independents,
                              nDependencies);
    if (status != FMU_OK) return (fmi3Status)status;
    for (i = 0; i < nDependencies; i++) {
        /* Scalars only: element index 0 means "the whole variable". */
        elementIndicesOfDependent[i] = 0;
        elementIndicesOfIndependents[i] = 0;
        dependencyKinds[i] = fmi3Dependent;
    }
    return fmi3OK;
}

/* ================================================================== FMU state */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    BEGIN(ANY);
    return (fmi3Status)fmu_get_fmu_state(inst, function, FMUState);
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    BEGIN(ANY);
    return (fmi3Status)fmu_set_fmu_state(inst, function, FMUState);
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    BEGIN(ANY);
    return (fmi3Status)fmu_free_fmu_state(inst, function, FMUState);
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState,
                                      size_t *size) {
    BEGIN(ANY);
    return (fmi3Status)fmu_serialized_size(inst, function, FMUState, size);
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState,
                                 fmi3Byte serializedState[], size_t size) {
    BEGIN_ARGS(ANY, "size=%lu", (unsigned long)size);
    return (fmi3Status)fmu_serialize(inst, function, FMUState, serializedState,
                                     size);
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[],
                                   size_t size, fmi3FMUState *FMUState) {
    BEGIN_ARGS(ANY, "size=%lu", (unsigned long)size);
    return (fmi3Status)fmu_deserialize(inst, function, serializedState, size,
                                       FMUState);
}

/* ================================================================= derivatives */

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                        size_t nUnknowns, const fmi3ValueReference knowns[],
                                        size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                        fmi3Float64 sensitivity[], size_t nSensitivity) {
    BEGIN_ARGS(MASK_DERIVATIVE, "nUnknowns=%lu, nKnowns=%lu",
               (unsigned long)nUnknowns, (unsigned long)nKnowns);
    if (nSeed != nKnowns || nSensitivity != nUnknowns)
        return (fmi3Status)fmu_error(inst, "%s: nSeed (%lu) must equal "
                                           "nKnowns (%lu) and nSensitivity (%lu) nUnknowns (%lu) "
                                           "for scalar variables", function,
                                     (unsigned long)nSeed, (unsigned long)nKnowns,
                                     (unsigned long)nSensitivity, (unsigned long)nUnknowns);
    return (fmi3Status)fmu_directional_derivative(inst, function, unknowns,
                                                  nUnknowns, knowns, nKnowns, seed, sensitivity);
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                    size_t nUnknowns, const fmi3ValueReference knowns[],
                                    size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                    fmi3Float64 sensitivity[], size_t nSensitivity) {
    BEGIN_ARGS(MASK_DERIVATIVE, "nUnknowns=%lu, nKnowns=%lu",
               (unsigned long)nUnknowns, (unsigned long)nKnowns);
    if (nSeed != nUnknowns || nSensitivity != nKnowns)
        return (fmi3Status)fmu_error(inst, "%s: nSeed (%lu) must equal "
                                           "nUnknowns (%lu) and nSensitivity (%lu) nKnowns (%lu) "
                                           "for scalar variables", function,
                                     (unsigned long)nSeed, (unsigned long)nUnknowns,
                                     (unsigned long)nSensitivity, (unsigned long)nKnowns);
    return (fmi3Status)fmu_adjoint_derivative(inst, function, unknowns,
                                              nUnknowns, knowns, nKnowns, seed, sensitivity);
}

/* ========================================================= configuration mode */

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    BEGIN(INST | STEP | EVENT);
    return (fmi3Status)fmu_error(inst, "%s: this FMU has no structural "
                                       "parameters, so there is nothing to configure", function);
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    BEGIN(ANY);
    return (fmi3Status)fmu_error(inst, "%s: the FMU is never in "
                                       "Configuration Mode (no structural parameters)", function);
}

/* ====================================================================== clocks */

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[]) {
    BEGIN_ARGS(ANY, "nValueReferences=%lu", (unsigned long)nValueReferences);
    (void)intervals;
    (void)qualifiers;
    return (fmi3Status)fmu_no_variables_of_type(inst, function, valueReferences,
                                                nValueReferences, "Clock");
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[],
                                   fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[]) {
    BEGIN_ARGS(ANY, "nValueReferences=%lu", (unsigned long)nValueReferences);
    (void)counters;
    (void)resolutions;
    (void)qualifiers;
    return (fmi3Status)fmu_no_variables_of_type(inst, function, valueReferences,
                                                nValueReferences, "Clock");
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[]) {
    BEGIN_ARGS(ANY, "nValueReferences=%lu", (unsigned long)nValueReferences);
    (void)shifts;
    return (fmi3Status)fmu_no_variables_of_type(inst, function, valueReferences,
                                                nValueReferences, "Clock");
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[],
                                fmi3UInt64 resolutions[]) {
    BEGIN_ARGS(ANY, "nValueReferences=%lu", (unsigned long)nValueReferences);
    (void)counters;
    (void)resolutions;
    return (fmi3Status)fmu_no_variables_of_type(inst, function, valueReferences,
                                                nValueReferences, "Clock");
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[]) {
    BEGIN_ARGS(ANY, "nValueReferences=%lu", (unsigned long)nValueReferences);
    (void)intervals;
    return (fmi3Status)fmu_no_variables_of_type(inst, function, valueReferences,
                                                nValueReferences, "Clock");
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[]) {
    BEGIN_ARGS(ANY, "nValueReferences=%lu", (unsigned long)nValueReferences);
    (void)counters;
    (void)resolutions;
    return (fmi3Status)fmu_no_variables_of_type(inst, function, valueReferences,
                                                nValueReferences, "Clock");
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[]) {
    BEGIN_ARGS(ANY, "nValueReferences=%lu", (unsigned long)nValueReferences);
    (void)shifts;
    return (fmi3Status)fmu_no_variables_of_type(inst, function, valueReferences,
                                                nValueReferences, "Clock");
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[],
                                const fmi3UInt64 resolutions[]) {
    BEGIN_ARGS(ANY, "nValueReferences=%lu", (unsigned long)nValueReferences);
    (void)counters;
    (void)resolutions;
    return (fmi3Status)fmu_no_variables_of_type(inst, function, valueReferences,
                                                nValueReferences, "Clock");
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    BEGIN(EVENT | STEP);
    /* The FMU has no clocked discrete states: nothing to evaluate. */
    return fmi3OK;
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime) {
    BEGIN(EVENT);
    if (!discreteStatesNeedUpdate || !terminateSimulation || !nominalsOfContinuousStatesChanged ||
        !valuesOfContinuousStatesChanged || !nextEventTimeDefined || !nextEventTime)
        return (fmi3Status)fmu_error(inst, "%s: an output pointer is NULL", function);
    {
        /* The state events that crossed fire, iterated to the end at this instant; no time
         * events. */
        int changed, terminate;
        if (fmu_handle_events(inst, function, &changed, &terminate) != FMU_OK)
            return fmi3Error;
        *terminateSimulation = terminate ? fmi3True : fmi3False;
        *valuesOfContinuousStatesChanged = changed ? fmi3True : fmi3False;
    }
    *discreteStatesNeedUpdate = fmi3False;
    *nominalsOfContinuousStatesChanged = fmi3False;
    *nextEventTimeDefined = fmi3False;
    *nextEventTime = 0.0;
    return fmi3OK;
}

/* ============================================================== Model Exchange */

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    BEGIN(EVENT);
    KIND(FMU_MODEL_EXCHANGE);
    fmu_set_mode(inst, CONT);
    return fmi3OK;
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance,
                                       fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode,
                                       fmi3Boolean *terminateSimulation) {
    BEGIN(CONT);
    KIND(FMU_MODEL_EXCHANGE);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!enterEventMode || !terminateSimulation)
        return (fmi3Status)fmu_error(inst, "%s: enterEventMode or "
                                           "terminateSimulation is NULL", function);
    {
        int enter = 0;
        if (fmu_completed_step(inst, function, &enter) != FMU_OK) return fmi3Error;
        *enterEventMode = enter ? fmi3True : fmi3False;
    }
    *terminateSimulation = fmi3False;
    return fmi3OK;
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    BEGIN_ARGS(EVENT | CONT, "time=%.17g", time);
    KIND(FMU_MODEL_EXCHANGE);
    return (fmi3Status)fmu_set_time(inst, time);
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    BEGIN_ARGS(CONT, "nContinuousStates=%lu", (unsigned long)nContinuousStates);
    KIND(FMU_MODEL_EXCHANGE);
    return (fmi3Status)fmu_set_states(inst, function, continuousStates,
                                      nContinuousStates);
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates) {
    BEGIN_ARGS(MASK_ME_READ, "nContinuousStates=%lu", (unsigned long)nContinuousStates);
    KIND(FMU_MODEL_EXCHANGE);
    return (fmi3Status)fmu_get_derivatives(inst, function, derivatives,
                                           nContinuousStates);
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[],
                                  size_t nEventIndicators) {
    BEGIN_ARGS(MASK_ME_READ, "nEventIndicators=%lu", (unsigned long)nEventIndicators);
    KIND(FMU_MODEL_EXCHANGE);
    return (fmi3Status)fmu_get_event_indicators(inst, function, eventIndicators,
                                                nEventIndicators);
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    BEGIN_ARGS(MASK_ME_READ, "nContinuousStates=%lu", (unsigned long)nContinuousStates);
    KIND(FMU_MODEL_EXCHANGE);
    return (fmi3Status)fmu_get_states(inst, function, continuousStates,
                                      nContinuousStates);
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nContinuousStates) {
    BEGIN_ARGS(MASK_ME_READ, "nContinuousStates=%lu", (unsigned long)nContinuousStates);
    KIND(FMU_MODEL_EXCHANGE);
    return (fmi3Status)fmu_get_nominals(inst, function, nominals,
                                        nContinuousStates);
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    BEGIN(ANY);
    if (!nEventIndicators)
        return (fmi3Status)fmu_error(inst, "%s: nEventIndicators is NULL", function);
    *nEventIndicators = (size_t)fmu_number_of_event_indicators();
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    BEGIN(ANY);
    if (!nContinuousStates)
        return (fmi3Status)fmu_error(inst, "%s: nContinuousStates is NULL", function);
    *nContinuousStates = fmu_number_of_states(inst);
    return fmi3OK;
}

/* =============================================================== Co-Simulation */

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    BEGIN(ANY);
    KIND(FMU_CO_SIMULATION);
    return (fmi3Status)fmu_error(inst, "%s: this FMU has no event mode in "
                                       "Co-Simulation (hasEventMode=false); it is in Step Mode "
                                       "right after fmi3ExitInitializationMode", function);
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[],
                                    fmi3Float64 values[], size_t nValues) {
    BEGIN_ARGS(STEP | TERM | ERR, "nValueReferences=%lu", (unsigned long)nValueReferences);
    KIND(FMU_CO_SIMULATION);
    (void)valueReferences;
    (void)orders;
    (void)values;
    (void)nValues;
    if (nValueReferences == 0) return fmi3OK;
    return (fmi3Status)fmu_error(inst, "%s: this FMU provides no output "
                                       "derivatives (maxOutputDerivativeOrder=0)", function);
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    fmu_status status;
    BEGIN_ARGS(STEP, "currentCommunicationPoint=%.17g, communicationStepSize=%.17g",
               currentCommunicationPoint, communicationStepSize);
    KIND(FMU_CO_SIMULATION);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime)
        return (fmi3Status)fmu_error(inst, "%s: an output pointer (eventHandlingNeeded, "
                                           "terminateSimulation, earlyReturn, "
                                           "lastSuccessfulTime) is NULL", function);
    status = fmu_do_step(inst, function, currentCommunicationPoint, communicationStepSize);
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = fmu_time(inst);
    if (status == FMU_DISCARD && fmu_terminated(inst)) {
        /* an event of the model ended the simulation at lastSuccessfulTime */
        *terminateSimulation = fmi3True;
        return fmi3OK;
    }
    return (fmi3Status)status;
}

/* ========================================================= Scheduled Execution */

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    BEGIN_ARGS(ANY, "clockReference=%u, activationTime=%.17g",
               (unsigned)clockReference, activationTime);
    return (fmi3Status)fmu_error(inst, "%s: this FMU provides no "
                                       "Scheduled Execution and has no clocks", function);
}
