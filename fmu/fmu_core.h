/*
 * Version-independent core of the toolkit's FMI runtime: the instance, its state machine,
 * logging, value access by value reference, the Co-Simulation step, FMU state snapshots and
 * their serialization, directional and adjoint derivatives.
 *
 * fmi2_functions.c and fmi3_functions.c translate the FMI 2.0 / 3.0 API onto these functions.
 * The instance is opaque to them: only fmu_core.c includes the generated model header
 * (fmu_model.h), so the version layers do not depend on the model.
 *
 * Everything lives in the instance, so several instances can run in several threads (one
 * thread per instance at a time, as FMI requires). The one global is the mutex-guarded registry
 * of live instances that fmu_is_instance consults.
 */
#ifndef FMU_CORE_H
#define FMU_CORE_H

#include <stddef.h>

#include "fmu_prefix.h"

#if defined(__GNUC__)
#define FMU_INTERNAL __attribute__((visibility("hidden")))
#else
#define FMU_INTERNAL
#endif

/* Same numeric values as fmi2Status / fmi3Status (OK, Warning, Discard, Error, Fatal). */
typedef enum {
    FMU_OK = 0,
    FMU_WARNING = 1,
    FMU_DISCARD = 2,
    FMU_ERROR = 3,
    FMU_FATAL = 4
} fmu_status;

typedef enum { FMU_MODEL_EXCHANGE = 0, FMU_CO_SIMULATION = 1 } fmu_interface;

/* Modes of the FMI state machine, as bits so that a set of allowed modes is a mask. */
enum {
    FMU_MODE_INSTANTIATED = 1u << 0,
    FMU_MODE_INITIALIZATION = 1u << 1,
    FMU_MODE_EVENT = 1u << 2,
    FMU_MODE_CONTINUOUS_TIME = 1u << 3,
    FMU_MODE_STEP = 1u << 4,
    FMU_MODE_TERMINATED = 1u << 5,
    FMU_MODE_ERROR = 1u << 6
};
#define FMU_MODE_ANY 0x7Fu

/* Roles of variables, matching toolkit.fmi.description.ROLES. */
typedef enum {
    FMU_ROLE_TIME,
    FMU_ROLE_STATE,
    FMU_ROLE_DERIVATIVE,
    FMU_ROLE_INPUT,
    FMU_ROLE_OUTPUT,
    FMU_ROLE_PARAMETER,
    FMU_ROLE_FIXED_STEP,
    FMU_ROLE_SAMPLE_TIME,
    FMU_ROLE_EVENT_INDICATOR
} fmu_role;

/* Logging categories (bits); names in fmu_category_name(). */
enum { FMU_LOG_ERROR = 1u << 0, FMU_LOG_CALLS = 1u << 1 };
#define FMU_LOG_ALL 0x3u

/* The version layer's logger: message is plain text (not a format). */
typedef void (*fmu_logger)(void *environment, const char *instance_name, fmu_status status,
                           const char *category, const char *message);

typedef struct fmu_instance fmu_instance;

/* ---- lifetime ------------------------------------------------------------------------------ */

/* A new instance, or NULL (and a message through logger, if given) when the arguments are bad:
 * unknown instantiation token, interface not provided, out of memory. */
FMU_INTERNAL fmu_instance *fmu_instantiate(const char *function, const char *instance_name,
                                           fmu_interface kind, int fmi_version,
                                           const char *token, fmu_logger logger,
                                           void *environment, int logging_on);
FMU_INTERNAL void fmu_free_instance(fmu_instance *inst);
/* The environment pointer given to fmu_instantiate (the version layer's callback record). */
FMU_INTERNAL void *fmu_environment(const fmu_instance *inst);
/* 1 if inst is a live instance of this FMU: looked up in the registry of live instances, so a
 * NULL, foreign or freed pointer is rejected without being dereferenced. */
FMU_INTERNAL int fmu_is_instance(const fmu_instance *inst);

/* ---- state machine and logging ------------------------------------------------------------- */

FMU_INTERNAL unsigned fmu_mode(const fmu_instance *inst);
FMU_INTERNAL void fmu_set_mode(fmu_instance *inst, unsigned mode);
FMU_INTERNAL fmu_interface fmu_kind(const fmu_instance *inst);
/* 1 if the current mode is in allowed; else logs why and returns 0. */
FMU_INTERNAL int fmu_allowed(fmu_instance *inst, const char *function, unsigned allowed);
FMU_INTERNAL const char *fmu_mode_name(const fmu_instance *inst, unsigned mode);
/* Logs that function belongs to the other interface; returns FMU_ERROR. */
FMU_INTERNAL fmu_status fmu_wrong_kind(fmu_instance *inst, const char *function,
                                       fmu_interface expected);

/* Opening of every FMI entry point, written once per function: declares function (the entry
 * point's own name, __func__, for messages) and inst from the handle, rejects a handle that is
 * not a live instance, traces the call and checks the state machine. error is the version's
 * fmiXError; mask the modes in which the function may be called. */
#define FMU_BEGIN(handle, error, mask)                                                        \
    const char *const function = __func__;                                                   \
    fmu_instance *inst = (fmu_instance *)(handle);                                           \
    if (!fmu_is_instance(inst)) return (error);                                              \
    fmu_log_call(inst, "%s", function);                                                      \
    if (!fmu_allowed(inst, function, mask)) return (error)

/* The same, tracing the call's arguments (fmt and its arguments, printf style). */
#define FMU_BEGIN_ARGS(handle, error, mask, fmt, ...)                                         \
    const char *const function = __func__;                                                   \
    fmu_instance *inst = (fmu_instance *)(handle);                                           \
    if (!fmu_is_instance(inst)) return (error);                                              \
    fmu_log_call(inst, "%s(" fmt ")", function, __VA_ARGS__);                                \
    if (!fmu_allowed(inst, function, mask)) return (error)

/* After FMU_BEGIN: refuses a Model Exchange function on a Co-Simulation instance and vice
 * versa. */
#define FMU_REQUIRE_KIND(status_type, kind)                                                   \
    if (fmu_kind(inst) != (kind)) return (status_type)fmu_wrong_kind(inst, function, kind)
/* Logs in category logStatusError and returns FMU_ERROR. printf-style. */
FMU_INTERNAL fmu_status fmu_error(fmu_instance *inst, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 2, 3)))
#endif
    ;
/* Logs a call trace in category logCalls (cheap no-op when the category is off). */
FMU_INTERNAL void fmu_log_call(fmu_instance *inst, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 2, 3)))
#endif
    ;
FMU_INTERNAL int fmu_logging(const fmu_instance *inst, unsigned category);
FMU_INTERNAL fmu_status fmu_set_debug_logging(fmu_instance *inst, const char *function,
                                              int logging_on, size_t n,
                                              const char *const categories[]);

/* ---- initialization, termination ----------------------------------------------------------- */

FMU_INTERNAL fmu_status fmu_setup_experiment(fmu_instance *inst, double start_time,
                                             int stop_time_defined, double stop_time);
FMU_INTERNAL fmu_status fmu_enter_initialization(fmu_instance *inst);
/* Leaves initialization: Model Exchange to Event Mode, Co-Simulation to Step Mode. */
FMU_INTERNAL fmu_status fmu_exit_initialization(fmu_instance *inst);
FMU_INTERNAL fmu_status fmu_terminate(fmu_instance *inst);
FMU_INTERNAL fmu_status fmu_reset(fmu_instance *inst);

/* ---- values -------------------------------------------------------------------------------- */

FMU_INTERNAL fmu_status fmu_get_float64(fmu_instance *inst, const char *function,
                                        const unsigned vr[], size_t nvr, double values[],
                                        size_t nvalues);
FMU_INTERNAL fmu_status fmu_set_float64(fmu_instance *inst, const char *function,
                                        const unsigned vr[], size_t nvr, const double values[],
                                        size_t nvalues);
/* For every type the FMU has no variable of: nvr == 0 is fine, any value reference is unknown. */
FMU_INTERNAL fmu_status fmu_no_variables_of_type(fmu_instance *inst, const char *function,
                                                 const unsigned vr[], size_t nvr,
                                                 const char *type_name);

/* ---- Model Exchange ------------------------------------------------------------------------ */

FMU_INTERNAL size_t fmu_number_of_states(const fmu_instance *inst);
FMU_INTERNAL fmu_status fmu_set_time(fmu_instance *inst, double time);
FMU_INTERNAL fmu_status fmu_set_states(fmu_instance *inst, const char *function,
                                       const double x[], size_t nx);
FMU_INTERNAL fmu_status fmu_get_states(fmu_instance *inst, const char *function, double x[],
                                       size_t nx);
FMU_INTERNAL fmu_status fmu_get_derivatives(fmu_instance *inst, const char *function,
                                            double xdot[], size_t nx);
FMU_INTERNAL fmu_status fmu_get_nominals(fmu_instance *inst, const char *function,
                                         double nominals[], size_t nx);
/* The event indicators g (n must be the FMU's number of them; 0 for a model without events). */
FMU_INTERNAL fmu_status fmu_get_event_indicators(fmu_instance *inst, const char *function,
                                                 double indicators[], size_t n);
FMU_INTERNAL int fmu_number_of_event_indicators(void);
/* completedIntegratorStep: *enter_event 1 when an indicator crossed since the last accepted
 * point (which then stays the reference for the event). */
FMU_INTERNAL fmu_status fmu_completed_step(fmu_instance *inst, const char *function,
                                           int *enter_event);
/* newDiscreteStates / updateDiscreteStates: fire the indicators that crossed, reset the
 * states, iterate until nothing more fires, update the relations' modes. */
FMU_INTERNAL fmu_status fmu_handle_events(fmu_instance *inst, const char *function,
                                          int *values_changed, int *terminate);

/* ---- Co-Simulation ------------------------------------------------------------------------- */

FMU_INTERNAL fmu_status fmu_do_step(fmu_instance *inst, const char *function,
                                    double current_time, double step_size);
FMU_INTERNAL double fmu_time(const fmu_instance *inst);
/* 1 once an event of the model ended a Co-Simulation (fmu_do_step returned FMU_DISCARD, the
 * FMU's time is the event's instant). */
FMU_INTERNAL int fmu_terminated(const fmu_instance *inst);

/* ---- FMU state ----------------------------------------------------------------------------- */

FMU_INTERNAL fmu_status fmu_get_fmu_state(fmu_instance *inst, const char *function,
                                          void **state);
FMU_INTERNAL fmu_status fmu_set_fmu_state(fmu_instance *inst, const char *function,
                                          void *state);
FMU_INTERNAL fmu_status fmu_free_fmu_state(fmu_instance *inst, const char *function,
                                           void **state);
FMU_INTERNAL fmu_status fmu_serialized_size(fmu_instance *inst, const char *function,
                                            void *state, size_t *size);
FMU_INTERNAL fmu_status fmu_serialize(fmu_instance *inst, const char *function, void *state,
                                      unsigned char bytes[], size_t size);
FMU_INTERNAL fmu_status fmu_deserialize(fmu_instance *inst, const char *function,
                                        const unsigned char bytes[], size_t size, void **state);

/* ---- derivatives --------------------------------------------------------------------------- */

/* sensitivity = J seed with J = d unknowns / d knowns (unknowns: derivatives, outputs, states;
 * knowns: states, inputs, parameters). */
FMU_INTERNAL fmu_status fmu_directional_derivative(fmu_instance *inst, const char *function,
                                                   const unsigned unknowns[], size_t n_unknowns,
                                                   const unsigned knowns[], size_t n_knowns,
                                                   const double seed[],
                                                   double sensitivity[]);
/* sensitivity = J^T seed (seed has one entry per unknown, sensitivity one per known). */
FMU_INTERNAL fmu_status fmu_adjoint_derivative(fmu_instance *inst, const char *function,
                                               const unsigned unknowns[], size_t n_unknowns,
                                               const unsigned knowns[], size_t n_knowns,
                                               const double seed[], double sensitivity[]);

/* ---- variable dependencies (FMI 3.0) ------------------------------------------------------- */

/* Number of dependencies of vr in the current mode (InitialUnknowns in Initialization Mode,
 * else Outputs / Derivatives of the ModelStructure); error if vr is not an unknown. */
FMU_INTERNAL fmu_status fmu_dependency_count(fmu_instance *inst, const char *function,
                                             unsigned vr, size_t *count);
FMU_INTERNAL fmu_status fmu_dependencies(fmu_instance *inst, const char *function, unsigned vr,
                                         unsigned independents[], size_t n);

#endif /* FMU_CORE_H */
