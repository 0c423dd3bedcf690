/*
 * FMI 2.0 entry points of the toolkit's FMU runtime: every function of fmi2Functions.h.
 *
 * Each function checks its instance pointer, traces the call (category logCalls), checks the
 * state machine (an illegal call returns fmi2Error and logs why, in category logStatusError)
 * and hands over to fmu_core.c, which checks value references, sizes and pointers.
 * See README.md for the semantics.
 */
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "fmu_core.h"

/* With FMI2_FUNCTION_PREFIX defined the FMI 2.0 functions are named <prefix>fmi2GetReal etc.
   (FMI 2.0 sec. 2.1.1), as the standard's fmi2Functions.h does; fmpy's copy of the header
   always uses the plain names, so the name macro is set here again. */
#ifdef FMI2_FUNCTION_PREFIX
#undef fmi2FullName
#define fmi2FullName(name) FMU_PASTE(FMI2_FUNCTION_PREFIX, name)
#endif

#define INST FMU_MODE_INSTANTIATED
#define INIT FMU_MODE_INITIALIZATION
#define EVENT FMU_MODE_EVENT
#define CONT FMU_MODE_CONTINUOUS_TIME
#define STEP FMU_MODE_STEP
#define TERM FMU_MODE_TERMINATED
#define ERR FMU_MODE_ERROR
#define ANY FMU_MODE_ANY

/* Modes in which each group of functions may be called (FMI 2.0 sec. 3.2.3 and 4.2.4). */
#define MASK_GET (INIT | EVENT | CONT | STEP | TERM | ERR)
#define MASK_SET (INST | INIT | EVENT | CONT | STEP)
#define MASK_TERMINATE (EVENT | CONT | STEP)
#define MASK_DERIVATIVE (INIT | EVENT | CONT | STEP | TERM | ERR)
#define MASK_ME_READ (EVENT | CONT | TERM | ERR)

/* The importer's callbacks, copied: the FMU must not rely on the caller's struct. */
typedef struct {
    fmi2CallbackFunctions functions;
} fmi2_environment;

/* FMI 2.0 loggers take a printf format: a literal '%' in the message must be doubled. */
static void fmi2_log(void *environment, const char *instance_name, fmu_status status,
                     const char *category, const char *message) {
    fmi2_environment *env = (fmi2_environment *)environment;
    char escaped[4200];
    size_t i, j = 0;
    if (!env || !env->functions.logger) return;
    for (i = 0; message[i] && j + 2 < sizeof escaped; i++) {
        if (message[i] == '%') escaped[j++] = '%';
        escaped[j++] = message[i];
    }
    escaped[j] = '\0';
    env->functions.logger(env->functions.componentEnvironment, instance_name,
                          (fmi2Status)status, category, escaped);
}

#define BEGIN(mask) FMU_BEGIN(c, fmi2Error, mask)
#define BEGIN_ARGS(mask, ...) FMU_BEGIN_ARGS(c, fmi2Error, mask, __VA_ARGS__)
#define KIND(kind) FMU_REQUIRE_KIND(fmi2Status, kind)

/* ============================================================== common functions */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    BEGIN_ARGS(ANY, "loggingOn=%d, nCategories=%lu", (int)loggingOn, (unsigned long)nCategories);
    return (fmi2Status)fmu_set_debug_logging(inst, function, loggingOn != fmi2False,
                                             nCategories, categories);
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    fmi2_environment *env;
    fmu_instance *inst;
    (void)fmuResourceLocation; /* the FMU reads no resources */
    (void)visible;
    if (!functions) return NULL; /* nobody to tell why */
    env = (fmi2_environment *)calloc(1, sizeof *env);
    if (!env) {
        if (functions->logger)
            functions->logger(functions->componentEnvironment, instanceName, fmi2Error,
                              "logStatusError", "%s: out of memory", __func__);
        return NULL;
    }
    env->functions = *functions;
    if (fmuType != fmi2ModelExchange && fmuType != fmi2CoSimulation) {
        if (functions->logger)
            functions->logger(functions->componentEnvironment, instanceName ? instanceName : "",
                              fmi2Error, "logStatusError",
                              "%s: fmuType must be fmi2ModelExchange or fmi2CoSimulation",
                              __func__);
        free(env);
        return NULL;
    }
    inst = fmu_instantiate(__func__, instanceName,
                           fmuType == fmi2ModelExchange ? FMU_MODEL_EXCHANGE : FMU_CO_SIMULATION,
                           2, fmuGUID, fmi2_log, env, loggingOn != fmi2False);
    if (!inst) {
        free(env);
        return NULL;
    }
    fmu_log_call(inst, "%s(fmuType=%d, loggingOn=%d)", __func__, (int)fmuType,
                 (int)loggingOn);
    return (fmi2Component)inst;
}

void fmi2FreeInstance(fmi2Component c) {
    fmu_instance *inst = (fmu_instance *)c;
    void *env;
    if (!fmu_is_instance(inst)) return;
    fmu_log_call(inst, "%s", __func__);
    env = fmu_environment(inst);
    fmu_free_instance(inst);
    free(env);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    BEGIN_ARGS(INST, "toleranceDefined=%d, tolerance=%g, startTime=%.17g, stopTimeDefined=%d, "
               "stopTime=%.17g", (int)toleranceDefined, tolerance, startTime,
               (int)stopTimeDefined, stopTime);
    /* The tolerance has no use: Co-Simulation integrates with a fixed RK4 step. */
    return (fmi2Status)fmu_setup_experiment(inst, startTime, stopTimeDefined != fmi2False,
                                            stopTime);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    BEGIN(INST);
    return (fmi2Status)fmu_enter_initialization(inst);
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    BEGIN(INIT);
    return (fmi2Status)fmu_exit_initialization(inst);
}

fmi2Status fmi2Terminate(fmi2Component c) {
    BEGIN(MASK_TERMINATE);
    return (fmi2Status)fmu_terminate(inst);
}

fmi2Status fmi2Reset(fmi2Component c) {
    BEGIN(ANY);
    return (fmi2Status)fmu_reset(inst);
}

/* ============================================================== variable values */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[]) {
    BEGIN_ARGS(MASK_GET, "nvr=%lu", (unsigned long)nvr);
    return (fmi2Status)fmu_get_float64(inst, function, vr, nvr, value, nvr);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[]) {
    BEGIN_ARGS(MASK_GET, "nvr=%lu", (unsigned long)nvr);
    (void)value;
    return (fmi2Status)fmu_no_variables_of_type(inst, function, vr, nvr, "Integer");
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[]) {
    BEGIN_ARGS(MASK_GET, "nvr=%lu", (unsigned long)nvr);
    (void)value;
    return (fmi2Status)fmu_no_variables_of_type(inst, function, vr, nvr, "Boolean");
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[]) {
    BEGIN_ARGS(MASK_GET, "nvr=%lu", (unsigned long)nvr);
    (void)value;
    return (fmi2Status)fmu_no_variables_of_type(inst, function, vr, nvr, "String");
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[]) {
    BEGIN_ARGS(MASK_SET, "nvr=%lu", (unsigned long)nvr);
    return (fmi2Status)fmu_set_float64(inst, function, vr, nvr, value, nvr);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
    BEGIN_ARGS(MASK_SET, "nvr=%lu", (unsigned long)nvr);
    (void)value;
    return (fmi2Status)fmu_no_variables_of_type(inst, function, vr, nvr, "Integer");
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    BEGIN_ARGS(MASK_SET, "nvr=%lu", (unsigned long)nvr);
    (void)value;
    return (fmi2Status)fmu_no_variables_of_type(inst, function, vr, nvr, "Boolean");
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
    BEGIN_ARGS(MASK_SET, "nvr=%lu", (unsigned long)nvr);
    (void)value;
    return (fmi2Status)fmu_no_variables_of_type(inst, function, vr, nvr, "String");
}

/* ================================================================== FMU state */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    BEGIN(ANY);
    return (fmi2Status)fmu_get_fmu_state(inst, function, FMUstate);
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    BEGIN(ANY);
    return (fmi2Status)fmu_set_fmu_state(inst, function, FMUstate);
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    BEGIN(ANY);
    return (fmi2Status)fmu_free_fmu_state(inst, function, FMUstate);
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    BEGIN(ANY);
    return (fmi2Status)fmu_serialized_size(inst, function, FMUstate, size);
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate,
                                 fmi2Byte serializedState[], size_t size) {
    BEGIN_ARGS(ANY, "size=%lu", (unsigned long)size);
    return (fmi2Status)fmu_serialize(inst, function, FMUstate,
                                     (unsigned char *)serializedState, size);
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[],
                                   size_t size, fmi2FMUstate *FMUstate) {
    BEGIN_ARGS(ANY, "size=%lu", (unsigned long)size);
    return (fmi2Status)fmu_deserialize(inst, function,
                                       (const unsigned char *)serializedState, size, FMUstate);
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
    BEGIN_ARGS(MASK_DERIVATIVE, "nUnknown=%lu, nKnown=%lu",
               (unsigned long)nUnknown, (unsigned long)nKnown);
    return (fmi2Status)fmu_directional_derivative(inst, function,
                                                  vUnknown_ref, nUnknown, vKnown_ref, nKnown,
                                                  dvKnown, dvUnknown);
}

/* ============================================================== Model Exchange */

fmi2Status fmi2EnterEventMode(fmi2Component c) {
    BEGIN(EVENT | CONT);
    KIND(FMU_MODEL_EXCHANGE);
    fmu_set_mode(inst, EVENT);
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *eventInfo) {
    BEGIN(EVENT);
    KIND(FMU_MODEL_EXCHANGE);
    int changed, terminate;
    if (!eventInfo) return (fmi2Status)fmu_error(inst, "%s: eventInfo is NULL", function);
    /* The state events that crossed fire, iterated to the end at this instant; no time
     * events. */
    if (fmu_handle_events(inst, function, &changed, &terminate) != FMU_OK) return fmi2Error;
    eventInfo->newDiscreteStatesNeeded = fmi2False;
    eventInfo->terminateSimulation = terminate ? fmi2True : fmi2False;
    eventInfo->nominalsOfContinuousStatesChanged = fmi2False;
    eventInfo->valuesOfContinuousStatesChanged = changed ? fmi2True : fmi2False;
    eventInfo->nextEventTimeDefined = fmi2False;
    eventInfo->nextEventTime = 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    BEGIN(EVENT);
    KIND(FMU_MODEL_EXCHANGE);
    fmu_set_mode(inst, CONT);
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode,
                                       fmi2Boolean *terminateSimulation) {
    BEGIN(CONT);
    KIND(FMU_MODEL_EXCHANGE);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!enterEventMode || !terminateSimulation)
        return (fmi2Status)fmu_error(inst, "%s: enterEventMode or "
                                           "terminateSimulation is NULL", function);
    {
        int enter = 0;
        if (fmu_completed_step(inst, function, &enter) != FMU_OK) return fmi2Error;
        *enterEventMode = enter ? fmi2True : fmi2False;
    }
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    BEGIN_ARGS(EVENT | CONT, "time=%.17g", time);
    KIND(FMU_MODEL_EXCHANGE);
    return (fmi2Status)fmu_set_time(inst, time);
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    BEGIN_ARGS(CONT, "nx=%lu", (unsigned long)nx);
    KIND(FMU_MODEL_EXCHANGE);
    return (fmi2Status)fmu_set_states(inst, function, x, nx);
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) {
    BEGIN_ARGS(MASK_ME_READ, "nx=%lu", (unsigned long)nx);
    KIND(FMU_MODEL_EXCHANGE);
    return (fmi2Status)fmu_get_derivatives(inst, function, derivatives, nx);
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
    BEGIN_ARGS(MASK_ME_READ, "ni=%lu", (unsigned long)ni);
    KIND(FMU_MODEL_EXCHANGE);
    return (fmi2Status)fmu_get_event_indicators(inst, function, eventIndicators,
                                                ni);
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    BEGIN_ARGS(MASK_ME_READ, "nx=%lu", (unsigned long)nx);
    KIND(FMU_MODEL_EXCHANGE);
    return (fmi2Status)fmu_get_states(inst, function, x, nx);
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    BEGIN_ARGS(INST | MASK_ME_READ, "nx=%lu", (unsigned long)nx);
    KIND(FMU_MODEL_EXCHANGE);
    return (fmi2Status)fmu_get_nominals(inst, function, x_nominal, nx);
}

/* =============================================================== Co-Simulation */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    BEGIN_ARGS(INST | INIT | STEP, "nvr=%lu", (unsigned long)nvr);
    KIND(FMU_CO_SIMULATION);
    (void)vr;
    (void)order;
    (void)value;
    if (nvr == 0) return fmi2OK;
    return (fmi2Status)fmu_error(inst, "%s: this FMU holds inputs constant over a step "
                                       "(canInterpolateInputs=false)", function);
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[]) {
    BEGIN_ARGS(STEP | TERM | ERR, "nvr=%lu", (unsigned long)nvr);
    KIND(FMU_CO_SIMULATION);
    (void)vr;
    (void)order;
    (void)value;
    if (nvr == 0) return fmi2OK;
    return (fmi2Status)fmu_error(inst, "%s: this FMU provides no "
                                       "output derivatives (maxOutputDerivativeOrder=0)", function);
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    BEGIN_ARGS(STEP, "currentCommunicationPoint=%.17g, communicationStepSize=%.17g",
               currentCommunicationPoint, communicationStepSize);
    KIND(FMU_CO_SIMULATION);
    (void)noSetFMUStatePriorToCurrentPoint;
    return (fmi2Status)fmu_do_step(inst, function, currentCommunicationPoint,
                                   communicationStepSize);
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    BEGIN(ANY);
    KIND(FMU_CO_SIMULATION);
    return (fmi2Status)fmu_error(inst, "%s: doStep runs synchronously "
                                       "(canRunAsynchronuously=false): there is no pending step "
                                       "to cancel", function);
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    BEGIN_ARGS(STEP | TERM | ERR, "s=%d", (int)s);
    KIND(FMU_CO_SIMULATION);
    if (!value) return (fmi2Status)fmu_error(inst, "%s: value is NULL", function);
    if (s != fmi2DoStepStatus)
        return (fmi2Status)fmu_error(inst, "%s: status kind %d is not a fmi2Status "
                                           "(only fmi2DoStepStatus is)", function, (int)s);
    /* doStep is synchronous: the last step has finished; a failed one left the Error mode. */
    *value = fmu_mode(inst) == ERR ? fmi2Error : fmi2OK;
    return fmi2OK;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    BEGIN_ARGS(STEP | TERM | ERR, "s=%d", (int)s);
    KIND(FMU_CO_SIMULATION);
    if (!value) return (fmi2Status)fmu_error(inst, "%s: value is NULL", function);
    if (s != fmi2LastSuccessfulTime)
        return (fmi2Status)fmu_error(inst, "%s: status kind %d is not a real status (only "
                                           "fmi2LastSuccessfulTime is)", function, (int)s);
    *value = fmu_time(inst);
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    BEGIN_ARGS(STEP | TERM | ERR, "s=%d", (int)s);
    KIND(FMU_CO_SIMULATION);
    (void)value;
    return (fmi2Status)fmu_error(inst, "%s: FMI 2.0 defines no integer status "
                                       "(kind %d)", function, (int)s);
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    BEGIN_ARGS(STEP | TERM | ERR, "s=%d", (int)s);
    KIND(FMU_CO_SIMULATION);
    if (!value) return (fmi2Status)fmu_error(inst, "%s: value is NULL", function);
    if (s != fmi2Terminated)
        return (fmi2Status)fmu_error(inst, "%s: status kind %d is not a boolean status "
                                           "(only fmi2Terminated is)", function, (int)s);
    /* true once an event of the model ended the simulation (doStep returned fmi2Discard) */
    *value = fmu_terminated(inst) ? fmi2True : fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    BEGIN_ARGS(STEP | TERM | ERR, "s=%d", (int)s);
    KIND(FMU_CO_SIMULATION);
    (void)value;
    return (fmi2Status)fmu_error(inst, "%s: fmi2PendingStatus exists only "
                                       "while a step is pending, and doStep never returns "
                                       "fmi2Pending (kind %d)", function, (int)s);
}
