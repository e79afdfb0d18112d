/* typed: a test-only FMI 3.0 co-simulation FMU whose inputs and outputs are of several numeric types
 * (tests/test_fmi3_types.py).  Two first-order lags, one in double and one in float arithmetic:
 *   x64 <- a x64 + (1 - a) u64,   x32 <- a32 x32 + (1 - a32) u32   (float32 throughout),
 * outputs y64 = x64, y32 = x32, echo32 = u32 as received, steps (UInt16) = doSteps since
 * initialization, level (Int32) = floor(100 x64) + k, below (Int64) = 2^53 - steps, on (Boolean) = x64 > 0.5.
 * Int32 k and Boolean b are inputs an ILC may not drive.  Every function of fmi3Functions.h is
 * exported; the ones a co-simulation importer of this FMU never needs answer fmi3Error. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"

enum { VR_TIME, VR_U64, VR_U32, VR_K, VR_B, VR_Y64, VR_Y32, VR_ECHO32, VR_STEPS, VR_LEVEL, VR_BELOW, VR_ON,
       VR_A, VR_A32 };

typedef struct {
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
    double time, u64, x64, a;
    float u32, x32, a32;
    int k, b;
    unsigned steps;
} Typed;

#define T ((Typed *)instance)

static void defaults(Typed *m) {
    m->time = 0; m->u64 = 0; m->x64 = 0; m->a = 0.9;
    m->u32 = 0; m->x32 = 0; m->a32 = 0.75f;
    m->k = 0; m->b = 0; m->steps = 0;
}

static fmi3Status refuse(fmi3Instance instance, const char *what) {
    if (instance && T->log) T->log(T->env, fmi3Error, "logStatusError", what);
    return fmi3Error;
}

const char *fmi3GetVersion(void) { return fmi3Version; }
fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean on, size_t n, const fmi3String c[]) {
    (void)instance, (void)on, (void)n, (void)c;
    return fmi3OK;
}
fmi3Instance fmi3InstantiateModelExchange(fmi3String n, fmi3String t, fmi3String r, fmi3Boolean v, fmi3Boolean l,
                                          fmi3InstanceEnvironment e, fmi3LogMessageCallback cb) {
    (void)n, (void)t, (void)r, (void)v, (void)l, (void)e, (void)cb;
    return NULL;
}
fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String resources, fmi3Boolean visible,
                                         fmi3Boolean logging, fmi3Boolean eventMode, fmi3Boolean early,
                                         const fmi3ValueReference req[], size_t nreq, fmi3InstanceEnvironment env,
                                         fmi3LogMessageCallback log, fmi3IntermediateUpdateCallback update) {
    (void)name, (void)resources, (void)visible, (void)logging, (void)eventMode, (void)early, (void)req, (void)nreq,
        (void)update;
    if (!token || strcmp(token, "{5f0a3c1e-7e0b-4d59-9a43-typed0000001}") != 0) return NULL;
    Typed *m = calloc(1, sizeof *m);
    if (!m) return NULL;
    m->env = env, m->log = log;
    defaults(m);
    return m;
}
fmi3Instance fmi3InstantiateScheduledExecution(fmi3String n, fmi3String t, fmi3String r, fmi3Boolean v, fmi3Boolean l,
                                               fmi3InstanceEnvironment e, fmi3LogMessageCallback cb,
                                               fmi3ClockUpdateCallback c, fmi3LockPreemptionCallback lo,
                                               fmi3UnlockPreemptionCallback u) {
    (void)n, (void)t, (void)r, (void)v, (void)l, (void)e, (void)cb, (void)c, (void)lo, (void)u;
    return NULL;
}
void fmi3FreeInstance(fmi3Instance instance) { free(instance); }
fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean td, fmi3Float64 tol, fmi3Float64 start,
                                       fmi3Boolean sd, fmi3Float64 stop) {
    (void)td, (void)tol, (void)sd, (void)stop;
    T->time = start;
    return fmi3OK;
}
fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) { (void)instance; return fmi3OK; }
fmi3Status fmi3EnterEventMode(fmi3Instance instance) { return refuse(instance, "no event mode"); }
fmi3Status fmi3Terminate(fmi3Instance instance) { (void)instance; return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance instance) { defaults(T); return fmi3OK; }

/* one value per value reference: this FMU has no arrays */
#define CHECK_COUNT if (nValues != nvr) return refuse(instance, "expected one value per value reference")
#define EACH for (size_t i = 0; i < nvr; i++)
#define BAD_VR return refuse(instance, "no variable of this type has that value reference")

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 v[],
                          size_t nValues) {
    CHECK_COUNT;
    EACH switch (vr[i]) {
        case VR_TIME: v[i] = T->time; break;
        case VR_U64: v[i] = T->u64; break;
        case VR_Y64: v[i] = T->x64; break;
        case VR_A: v[i] = T->a; break;
        default: BAD_VR;
    }
    return fmi3OK;
}
fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 v[],
                          size_t nValues) {
    CHECK_COUNT;
    EACH switch (vr[i]) {
        case VR_U64: T->u64 = v[i]; break;
        case VR_A: T->a = v[i]; break;
        default: BAD_VR;
    }
    return fmi3OK;
}
fmi3Status fmi3GetFloat32(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float32 v[],
                          size_t nValues) {
    CHECK_COUNT;
    EACH switch (vr[i]) {
        case VR_U32: case VR_ECHO32: v[i] = T->u32; break;
        case VR_Y32: v[i] = T->x32; break;
        case VR_A32: v[i] = T->a32; break;
        default: BAD_VR;
    }
    return fmi3OK;
}
fmi3Status fmi3SetFloat32(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Float32 v[],
                          size_t nValues) {
    CHECK_COUNT;
    EACH switch (vr[i]) {
        case VR_U32: T->u32 = v[i]; break;
        case VR_A32: T->a32 = v[i]; break;
        default: BAD_VR;
    }
    return fmi3OK;
}
fmi3Status fmi3GetUInt16(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3UInt16 v[],
                         size_t nValues) {
    CHECK_COUNT;
    EACH if (vr[i] == VR_STEPS) v[i] = (fmi3UInt16)T->steps; else BAD_VR;
    return fmi3OK;
}
fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Int32 v[],
                        size_t nValues) {
    CHECK_COUNT;
    EACH switch (vr[i]) {
        case VR_K: v[i] = T->k; break;
        case VR_LEVEL: v[i] = (fmi3Int32)floor(100.0 * T->x64) + T->k; break;
        default: BAD_VR;
    }
    return fmi3OK;
}
fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 v[],
                        size_t nValues) {
    CHECK_COUNT;
    EACH if (vr[i] == VR_K) T->k = v[i]; else BAD_VR;
    return fmi3OK;
}
fmi3Status fmi3GetInt64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Int64 v[],
                        size_t nValues) {
    CHECK_COUNT;
    EACH if (vr[i] == VR_BELOW) v[i] = ((fmi3Int64)1 << 53) - (fmi3Int64)T->steps; else BAD_VR;
    return fmi3OK;
}
fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Boolean v[],
                          size_t nValues) {
    CHECK_COUNT;
    EACH switch (vr[i]) {
        case VR_B: v[i] = T->b; break;
        case VR_ON: v[i] = T->x64 > 0.5; break;
        default: BAD_VR;
    }
    return fmi3OK;
}
fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Boolean v[],
                          size_t nValues) {
    CHECK_COUNT;
    EACH if (vr[i] == VR_B) T->b = v[i]; else BAD_VR;
    return fmi3OK;
}

#define NO_SUCH(getter, setter, ctype)                                                                         \
    fmi3Status getter(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, ctype v[], size_t n) { \
        (void)vr, (void)v, (void)n;                                                                            \
        return nvr ? refuse(instance, #getter ": no variable of this type") : fmi3OK;                          \
    }                                                                                                          \
    fmi3Status setter(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const ctype v[],       \
                      size_t n) {                                                                              \
        (void)vr, (void)v, (void)n;                                                                            \
        return nvr ? refuse(instance, #setter ": no variable of this type") : fmi3OK;                          \
    }
NO_SUCH(fmi3GetInt8, fmi3SetInt8, fmi3Int8)
NO_SUCH(fmi3GetUInt8, fmi3SetUInt8, fmi3UInt8)
NO_SUCH(fmi3GetInt16, fmi3SetInt16, fmi3Int16)
NO_SUCH(fmi3GetUInt32, fmi3SetUInt32, fmi3UInt32)
NO_SUCH(fmi3GetUInt64, fmi3SetUInt64, fmi3UInt64)

fmi3Status fmi3SetUInt16(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3UInt16 v[],
                         size_t n) {
    (void)vr, (void)v, (void)n;
    return nvr ? refuse(instance, "steps is an output") : fmi3OK;
}
fmi3Status fmi3SetInt64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Int64 v[],
                        size_t n) {
    (void)vr, (void)v, (void)n;
    return nvr ? refuse(instance, "below is an output") : fmi3OK;
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSet,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                      fmi3Float64 *lastSuccessfulTime) {
    (void)noSet;
    T->x64 = T->a * T->x64 + (1.0 - T->a) * T->u64;
    float a32 = T->a32;
    T->x32 = a32 * T->x32 + (1.0f - a32) * T->u32;
    T->steps++;
    T->time = t + h;
    *eventHandlingNeeded = fmi3False, *terminateSimulation = fmi3False, *earlyReturn = fmi3False;
    *lastSuccessfulTime = T->time;
    return fmi3OK;
}

/* what this co-simulation FMU does not offer */
#define UNSUPPORTED(name) return refuse(instance, name " is not supported by this FMU")

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, size_t valueSizes[],
                         fmi3Binary values[], size_t nValues) {
    (void)vr, (void)nvr, (void)valueSizes, (void)values, (void)nValues;
    UNSUPPORTED("fmi3GetBinary");
}
fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const size_t valueSizes[],
                         const fmi3Binary values[], size_t nValues) {
    (void)vr, (void)nvr, (void)valueSizes, (void)values, (void)nValues;
    UNSUPPORTED("fmi3SetBinary");
}
fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Clock values[]) {
    (void)vr, (void)nvr, (void)values;
    UNSUPPORTED("fmi3GetClock");
}
fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Clock values[]) {
    (void)vr, (void)nvr, (void)values;
    UNSUPPORTED("fmi3SetClock");
}
fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t *nDependencies) {
    (void)valueReference, (void)nDependencies;
    UNSUPPORTED("fmi3GetNumberOfVariableDependencies");
}
fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies) {
    (void)dependent, (void)elementIndicesOfDependent, (void)independents, (void)elementIndicesOfIndependents, (void)dependencyKinds, (void)nDependencies;
    UNSUPPORTED("fmi3GetVariableDependencies");
}
fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *state) {
    (void)state;
    UNSUPPORTED("fmi3GetFMUState");
}
fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState state) {
    (void)state;
    UNSUPPORTED("fmi3SetFMUState");
}
fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *state) {
    (void)state;
    UNSUPPORTED("fmi3FreeFMUState");
}
fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState state, size_t *size) {
    (void)state, (void)size;
    UNSUPPORTED("fmi3SerializedFMUStateSize");
}
fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState state, fmi3Byte bytes[], size_t size) {
    (void)state, (void)bytes, (void)size;
    UNSUPPORTED("fmi3SerializeFMUState");
}
fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte bytes[], size_t size, fmi3FMUState *state) {
    (void)bytes, (void)size, (void)state;
    UNSUPPORTED("fmi3DeserializeFMUState");
}
fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                        size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns, (void)nUnknowns, (void)knowns, (void)nKnowns, (void)seed, (void)nSeed, (void)sensitivity, (void)nSensitivity;
    UNSUPPORTED("fmi3GetDirectionalDerivative");
}
fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                    size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns, (void)nUnknowns, (void)knowns, (void)nKnowns, (void)seed, (void)nSeed, (void)sensitivity, (void)nSensitivity;
    UNSUPPORTED("fmi3GetAdjointDerivative");
}
fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    UNSUPPORTED("fmi3EnterConfigurationMode");
}
fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    UNSUPPORTED("fmi3ExitConfigurationMode");
}
fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                  fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]) {
    (void)vr, (void)nvr, (void)intervals, (void)qualifiers;
    UNSUPPORTED("fmi3GetIntervalDecimal");
}
fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                   fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[]) {
    (void)vr, (void)nvr, (void)counters, (void)resolutions, (void)qualifiers;
    UNSUPPORTED("fmi3GetIntervalFraction");
}
fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                               fmi3Float64 shifts[]) {
    (void)vr, (void)nvr, (void)shifts;
    UNSUPPORTED("fmi3GetShiftDecimal");
}
fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    (void)vr, (void)nvr, (void)counters, (void)resolutions;
    UNSUPPORTED("fmi3GetShiftFraction");
}
fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                  const fmi3Float64 intervals[]) {
    (void)vr, (void)nvr, (void)intervals;
    UNSUPPORTED("fmi3SetIntervalDecimal");
}
fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                   const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)vr, (void)nvr, (void)counters, (void)resolutions;
    UNSUPPORTED("fmi3SetIntervalFraction");
}
fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                               const fmi3Float64 shifts[]) {
    (void)vr, (void)nvr, (void)shifts;
    UNSUPPORTED("fmi3SetShiftDecimal");
}
fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)vr, (void)nvr, (void)counters, (void)resolutions;
    UNSUPPORTED("fmi3SetShiftFraction");
}
fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    UNSUPPORTED("fmi3EvaluateDiscreteStates");
}
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime) {
    (void)discreteStatesNeedUpdate, (void)terminateSimulation, (void)nominalsOfContinuousStatesChanged, (void)valuesOfContinuousStatesChanged, (void)nextEventTimeDefined, (void)nextEventTime;
    UNSUPPORTED("fmi3UpdateDiscreteStates");
}
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    UNSUPPORTED("fmi3EnterContinuousTimeMode");
}
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint, (void)enterEventMode, (void)terminateSimulation;
    UNSUPPORTED("fmi3CompletedIntegratorStep");
}
fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    (void)time;
    UNSUPPORTED("fmi3SetTime");
}
fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    (void)continuousStates, (void)nContinuousStates;
    UNSUPPORTED("fmi3SetContinuousStates");
}
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates) {
    (void)derivatives, (void)nContinuousStates;
    UNSUPPORTED("fmi3GetContinuousStateDerivatives");
}
fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators) {
    (void)eventIndicators, (void)nEventIndicators;
    UNSUPPORTED("fmi3GetEventIndicators");
}
fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates) {
    (void)continuousStates, (void)nContinuousStates;
    UNSUPPORTED("fmi3GetContinuousStates");
}
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nContinuousStates) {
    (void)nominals, (void)nContinuousStates;
    UNSUPPORTED("fmi3GetNominalsOfContinuousStates");
}
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    (void)nEventIndicators;
    UNSUPPORTED("fmi3GetNumberOfEventIndicators");
}
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    (void)nContinuousStates;
    UNSUPPORTED("fmi3GetNumberOfContinuousStates");
}
fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    UNSUPPORTED("fmi3EnterStepMode");
}
fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                    const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues) {
    (void)vr, (void)nvr, (void)orders, (void)values, (void)nValues;
    UNSUPPORTED("fmi3GetOutputDerivatives");
}
fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    (void)clockReference, (void)activationTime;
    UNSUPPORTED("fmi3ActivateModelPartition");
}
fmi3Status fmi3GetString(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3String v[],
                         size_t n) {
    (void)vr, (void)v, (void)n;
    return nvr ? refuse(instance, "fmi3GetString: no variable of this type") : fmi3OK;
}
fmi3Status fmi3SetString(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3String v[],
                         size_t n) {
    (void)vr, (void)v, (void)n;
    return nvr ? refuse(instance, "fmi3SetString: no variable of this type") : fmi3OK;
}
