/*
 * Symbol prefix of a source FMU linked into a program with other FMUs.
 *
 * An importer that compiles the FMU's sources/ into one program with other source FMUs defines
 * FMI2_FUNCTION_PREFIX or FMI3_FUNCTION_PREFIX as "<modelIdentifier>_" (the FMI headers' own
 * mechanism, which prefixes the FMI API). This header then gives the same prefix to every other
 * external symbol of the FMU: the runtime's core functions below and, through the block the
 * exporter puts at the top of the generated model code, the casadi Functions. Without either
 * macro nothing is renamed (the binary inside the FMU exports the standard names).
 */
#ifndef FMU_PREFIX_H
#define FMU_PREFIX_H

#if defined(FMI3_FUNCTION_PREFIX) && !defined(FMI3_OVERRIDE_FUNCTION_PREFIX)
#define FMU_PREFIX FMI3_FUNCTION_PREFIX
#elif defined(FMI3_OVERRIDE_FUNCTION_PREFIX) && defined(FMI3_ACTUAL_FUNCTION_PREFIX)
#define FMU_PREFIX FMI3_ACTUAL_FUNCTION_PREFIX
#elif defined(FMI2_FUNCTION_PREFIX)
#define FMU_PREFIX FMI2_FUNCTION_PREFIX
#endif

#ifdef FMU_PREFIX
#define FMU_PASTE_(a, b) a##b
#define FMU_PASTE(a, b) FMU_PASTE_(a, b)
#define FMU_PREFIXED(name) FMU_PASTE(FMU_PREFIX, name)

/* The external functions of fmu_core.c (declared in fmu_core.h). */
#define fmu_adjoint_derivative FMU_PREFIXED(fmu_adjoint_derivative)
#define fmu_allowed FMU_PREFIXED(fmu_allowed)
#define fmu_completed_step FMU_PREFIXED(fmu_completed_step)
#define fmu_dependencies FMU_PREFIXED(fmu_dependencies)
#define fmu_dependency_count FMU_PREFIXED(fmu_dependency_count)
#define fmu_deserialize FMU_PREFIXED(fmu_deserialize)
#define fmu_directional_derivative FMU_PREFIXED(fmu_directional_derivative)
#define fmu_do_step FMU_PREFIXED(fmu_do_step)
#define fmu_enter_initialization FMU_PREFIXED(fmu_enter_initialization)
#define fmu_environment FMU_PREFIXED(fmu_environment)
#define fmu_error FMU_PREFIXED(fmu_error)
#define fmu_exit_initialization FMU_PREFIXED(fmu_exit_initialization)
#define fmu_free_fmu_state FMU_PREFIXED(fmu_free_fmu_state)
#define fmu_free_instance FMU_PREFIXED(fmu_free_instance)
#define fmu_get_derivatives FMU_PREFIXED(fmu_get_derivatives)
#define fmu_get_event_indicators FMU_PREFIXED(fmu_get_event_indicators)
#define fmu_get_float64 FMU_PREFIXED(fmu_get_float64)
#define fmu_get_fmu_state FMU_PREFIXED(fmu_get_fmu_state)
#define fmu_get_nominals FMU_PREFIXED(fmu_get_nominals)
#define fmu_get_states FMU_PREFIXED(fmu_get_states)
#define fmu_handle_events FMU_PREFIXED(fmu_handle_events)
#define fmu_instantiate FMU_PREFIXED(fmu_instantiate)
#define fmu_is_instance FMU_PREFIXED(fmu_is_instance)
#define fmu_kind FMU_PREFIXED(fmu_kind)
#define fmu_log_call FMU_PREFIXED(fmu_log_call)
#define fmu_logging FMU_PREFIXED(fmu_logging)
#define fmu_mode FMU_PREFIXED(fmu_mode)
#define fmu_mode_name FMU_PREFIXED(fmu_mode_name)
#define fmu_no_variables_of_type FMU_PREFIXED(fmu_no_variables_of_type)
#define fmu_number_of_event_indicators FMU_PREFIXED(fmu_number_of_event_indicators)
#define fmu_number_of_states FMU_PREFIXED(fmu_number_of_states)
#define fmu_terminated FMU_PREFIXED(fmu_terminated)
#define fmu_reset FMU_PREFIXED(fmu_reset)
#define fmu_serialize FMU_PREFIXED(fmu_serialize)
#define fmu_serialized_size FMU_PREFIXED(fmu_serialized_size)
#define fmu_set_debug_logging FMU_PREFIXED(fmu_set_debug_logging)
#define fmu_set_float64 FMU_PREFIXED(fmu_set_float64)
#define fmu_set_fmu_state FMU_PREFIXED(fmu_set_fmu_state)
#define fmu_set_mode FMU_PREFIXED(fmu_set_mode)
#define fmu_set_states FMU_PREFIXED(fmu_set_states)
#define fmu_set_time FMU_PREFIXED(fmu_set_time)
#define fmu_setup_experiment FMU_PREFIXED(fmu_setup_experiment)
#define fmu_terminate FMU_PREFIXED(fmu_terminate)
#define fmu_time FMU_PREFIXED(fmu_time)
#define fmu_wrong_kind FMU_PREFIXED(fmu_wrong_kind)
#endif /* FMU_PREFIX */

#endif /* FMU_PREFIX_H */
