/* FMI 2.0 co-simulation interface of a bundled plant: a thin translation onto instance.c.  A
 * model-exchange build (the generated header defines MODEL_NSTATES) instantiates as model exchange
 * only and adds the model-exchange functions at the end; its importer integrates the states. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "cosim_fmu.h"

#define M ((Instance *)c)

static void sink2(Instance *m, int status, const char *category, const char *message) {
    const fmi2CallbackFunctions *cb = m->logger;
    if (cb && cb->logger) cb->logger(cb->componentEnvironment, m->name, (fmi2Status)status, category, "%s", message);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    (void)nCategories;
    (void)categories;
    M->logging_on = loggingOn;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)fmuResourceLocation;
    (void)visible;
    /* The callbacks struct belongs to the importer and must outlive the instance (FMI 2.0 §2.1.5);
     * a private copy keeps us safe from importers that free theirs early. */
    fmi2CallbackFunctions *cb = malloc(sizeof *cb);
    if (!cb) return NULL;
    *cb = *functions;
#ifdef MODEL_NSTATES
    const fmi2Type built_for = fmi2ModelExchange;
    const char *refusal = "%s is a model-exchange FMU; co-simulation is not supported by this build";
#else
    const fmi2Type built_for = fmi2CoSimulation;
    const char *refusal = "%s is a co-simulation FMU; model exchange is not supported";
#endif
    if (fmuType != built_for) {
        Instance probe;
        memset(&probe, 0, sizeof probe);
        probe.logger = cb;
        probe.sink = sink2;
        strncpy(probe.name, instanceName ? instanceName : "", sizeof probe.name - 1);
        inst_log(&probe, ST_ERROR, "logStatusError", refusal, MODEL_IDENTIFIER);
        free(cb);
        return NULL;
    }
    Instance *m = inst_new(instanceName, fmuGUID, functions->componentEnvironment, cb, sink2, loggingOn);
    if (!m) free(cb);
    else m->model_exchange = fmuType == fmi2ModelExchange;
    return m;
}

void fmi2FreeInstance(fmi2Component c) {
    if (!c) return;
    free(M->logger);
    inst_free(M);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    if (M->mode != MODE_INSTANTIATED) return (fmi2Status)inst_unsupported(M, "fmi2SetupExperiment after instantiation");
    M->time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return (fmi2Status)inst_enter_init(M, M->time); }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { return (fmi2Status)inst_exit_init(M); }
fmi2Status fmi2Terminate(fmi2Component c) { return (fmi2Status)inst_terminate(M); }
fmi2Status fmi2Reset(fmi2Component c) { return (fmi2Status)inst_reset(M); }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    return (fmi2Status)inst_get(M, T_REAL, vr, nvr, value);
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    return (fmi2Status)inst_get(M, T_INTEGER, vr, nvr, value);
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    return (fmi2Status)inst_get(M, T_BOOLEAN, vr, nvr, value);
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    (void)vr;
    (void)value;
    return nvr ? (fmi2Status)inst_unsupported(M, "fmi2GetString (this FMU has no String variables)") : fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    return (fmi2Status)inst_set(M, T_REAL, vr, nvr, value);
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    return (fmi2Status)inst_set(M, T_INTEGER, vr, nvr, value);
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    return (fmi2Status)inst_set(M, T_BOOLEAN, vr, nvr, value);
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    (void)vr;
    (void)value;
    return nvr ? (fmi2Status)inst_unsupported(M, "fmi2SetString (this FMU has no String variables)") : fmi2OK;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) { return (fmi2Status)inst_get_state(M, state); }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) { return (fmi2Status)inst_set_state(M, state); }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) { return (fmi2Status)inst_free_state(M, state); }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    (void)c;
    (void)state;
    *size = inst_state_size();
    return fmi2OK;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[], size_t size) {
    return (fmi2Status)inst_serialize_state(M, state, bytes, size);
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *state) {
    return (fmi2Status)inst_deserialize_state(M, bytes, size, state);
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref, (void)nUnknown, (void)vKnown_ref, (void)nKnown, (void)dvKnown, (void)dvUnknown;
    return (fmi2Status)inst_unsupported(M, "fmi2GetDirectionalDerivative");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    return (fmi2Status)inst_unsupported(M, "fmi2SetRealInputDerivatives");
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    return (fmi2Status)inst_unsupported(M, "fmi2GetRealOutputDerivatives");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    if (M->model_exchange) return (fmi2Status)inst_unsupported(M, "fmi2DoStep (a model-exchange instance)");
    return (fmi2Status)inst_do_step(M, currentCommunicationPoint, communicationStepSize);
}
fmi2Status fmi2CancelStep(fmi2Component c) { return (fmi2Status)inst_unsupported(M, "fmi2CancelStep"); }

static fmi2Status no_status(fmi2Component c, const char *what) {
    return (fmi2Status)inst_unsupported(M, what);
}
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s, (void)value;
    return no_status(c, "fmi2GetStatus (doStep never returns pending)");
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    if (s == fmi2LastSuccessfulTime) {
        *value = M->time;
        return fmi2OK;
    }
    return no_status(c, "fmi2GetRealStatus for this status kind");
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s, (void)value;
    return no_status(c, "fmi2GetIntegerStatus");
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    (void)s, (void)value;
    return no_status(c, "fmi2GetBooleanStatus");
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s, (void)value;
    return no_status(c, "fmi2GetStringStatus");
}

#ifdef MODEL_NSTATES
/* --- model exchange: no events of its own (no event indicators, no time events); the importer
 * integrates dx/dt = model_derivatives() between the points where it sets inputs. ------------- */

static fmi2Status me_running(fmi2Component c, const char *function) {
    if (M->mode == MODE_STEP) return fmi2OK;
    inst_log(M, ST_ERROR, "logStatusError", "%s is only allowed after exitInitializationMode", function);
    return fmi2Error;
}

static fmi2Status me_count(fmi2Component c, const char *function, size_t given, size_t expected) {
    if (given == expected) return fmi2OK;
    inst_log(M, ST_ERROR, "logStatusError", "%s: expected %u values but was given %u", function,
             (unsigned)expected, (unsigned)given);
    return fmi2Error;
}

fmi2Status fmi2EnterEventMode(fmi2Component c) { return me_running(c, "fmi2EnterEventMode"); }

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info) {
    fmi2Status status = me_running(c, "fmi2NewDiscreteStates");
    if (status != fmi2OK) return status;
    info->newDiscreteStatesNeeded = fmi2False;
    info->terminateSimulation = fmi2False;
    info->nominalsOfContinuousStatesChanged = fmi2False;
    info->valuesOfContinuousStatesChanged = fmi2False;
    info->nextEventTimeDefined = fmi2False;
    info->nextEventTime = 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { return me_running(c, "fmi2EnterContinuousTimeMode"); }

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    return me_running(c, "fmi2CompletedIntegratorStep");
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    if (M->mode == MODE_TERMINATED || M->mode == MODE_ERROR) return me_running(c, "fmi2SetTime");
    M->time = time;
    M->outputs_current = 0;
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    fmi2Status status = me_running(c, "fmi2SetContinuousStates");
    if (status == fmi2OK) status = me_count(c, "fmi2SetContinuousStates", nx, MODEL_NSTATES);
    if (status != fmi2OK) return status;
    model_set_states(M, x);
    M->outputs_current = 0;
    return fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    fmi2Status status = me_running(c, "fmi2GetContinuousStates");
    if (status == fmi2OK) status = me_count(c, "fmi2GetContinuousStates", nx, MODEL_NSTATES);
    if (status != fmi2OK) return status;
    model_get_states(M, x);
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t nx) {
    fmi2Status status = me_running(c, "fmi2GetDerivatives");
    if (status == fmi2OK) status = me_count(c, "fmi2GetDerivatives", nx, MODEL_NSTATES);
    if (status != fmi2OK) return status;
    model_derivatives(M, dx);
    for (size_t i = 0; i < nx; i++) {
        if (!isfinite(dx[i])) {
            inst_log(M, ST_ERROR, "logStatusError", "derivative %u is %g at t = %.9g s", (unsigned)i, dx[i], M->time);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
    (void)eventIndicators;
    return me_count(c, "fmi2GetEventIndicators", ni, 0);
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    fmi2Status status = me_count(c, "fmi2GetNominalsOfContinuousStates", nx, MODEL_NSTATES);
    if (status != fmi2OK) return status;
    for (size_t i = 0; i < nx; i++) x_nominal[i] = 1.0;
    return fmi2OK;
}
#endif
