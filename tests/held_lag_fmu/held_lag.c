/* held_lag: a test FMU with a continuous-time and a discrete-time input, FMI 2.0 or 3.0
 * (-DFMI3), offering model exchange and co-simulation.
 *
 *   x' = (u - x) / T                 T = 0.2 s, x(0) = 0          u: continuous input
 *   q  = d, taken at each event      (a discrete state)           d: discrete input
 *   y  = x                           z = q + C x,  C = 0.5
 *
 * As the standards have it (and as the Modelica Reference-FMUs enforce it), d may be set only
 * after instantiation, in initialization mode or in event mode (co-simulation: also in step mode);
 * setting it in continuous-time mode is an error.  Model exchange takes the new d into q only in
 * fmi2NewDiscreteStates / fmi3UpdateDiscreteStates, so an importer that sets d in event mode but
 * skips the event iteration reads a stale z.  Co-simulation takes d at once and steps x exactly
 * (x <- a x + (1 - a) u, a = exp(-h/T), u held), so both interfaces give the same trial up to the
 * model-exchange importer's solver tolerance. */
#include <math.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <stdbool.h>

#define T_LAG 0.2
#define C_MIX 0.5
enum { VR_TIME = 0, VR_U = 1, VR_D = 2, VR_X = 3, VR_DER_X = 4, VR_Y = 5, VR_Z = 6, NVR = 7 };
enum { ST_OK = 0, ST_WARNING = 1, ST_DISCARD = 2, ST_ERROR = 3, ST_FATAL = 4 };
typedef enum { M_INSTANTIATED, M_INIT, M_EVENT, M_CONTINUOUS, M_STEP, M_TERMINATED } Mode;

#ifdef FMI3
typedef void (*LogFn)(void *env, int status, const char *category, const char *message);
#else
typedef void (*LogFn)(void *env, const char *name, int status, const char *category, const char *message, ...);
typedef struct {
    LogFn logger;
    void *allocate, *free, *step_finished;
    void *env;
} Callbacks;
typedef struct {
    int new_discrete_states_needed, terminate, nominals_changed, values_changed, next_time_defined;
    double next_time;
} EventInfo;
#endif

typedef struct {
    double time, x, u, d, q;
    Mode mode;
    int model_exchange;
    LogFn log;
    void *env;
    char name[64];
} Instance;

static void say(Instance *m, int status, const char *message) {
    if (!m->log) return;
#ifdef FMI3
    m->log(m->env, status, status >= ST_ERROR ? "logStatusError" : "logEvents", message);
#else
    m->log(m->env, m->name, status, status >= ST_ERROR ? "logStatusError" : "logEvents", "%s", message);
#endif
}

static void reset(Instance *m) {
    m->time = 0.0; m->x = 0.0; m->u = 0.0; m->d = 0.0; m->q = 0.0;
    m->mode = M_INSTANTIATED;
}

static Instance *make(const char *name, int model_exchange, LogFn log, void *env) {
    Instance *m = calloc(1, sizeof *m);
    if (!m) return NULL;
    snprintf(m->name, sizeof m->name, "%s", name ? name : "held_lag");
    m->model_exchange = model_exchange;
    m->log = log;
    m->env = env;
    reset(m);
    return m;
}

static double value(Instance *m, unsigned vr) {
    switch (vr) {
    case VR_TIME: return m->time;
    case VR_U: return m->u;
    case VR_D: return m->d;
    case VR_X: case VR_Y: return m->x;
    case VR_DER_X: return (m->u - m->x) / T_LAG;
    case VR_Z: return m->q + C_MIX * m->x;
    }
    return NAN;
}

static int get(Instance *m, const unsigned vr[], size_t n, double v[]) {
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= NVR) { say(m, ST_ERROR, "unknown value reference"); return ST_ERROR; }
        v[i] = value(m, vr[i]);
    }
    return ST_OK;
}

static int set(Instance *m, const unsigned vr[], size_t n, const double v[]) {
    for (size_t i = 0; i < n; i++) {
        if (vr[i] == VR_U) {
            m->u = v[i];
        } else if (vr[i] == VR_D) {
            if (m->mode == M_CONTINUOUS || m->mode == M_TERMINATED) {
                say(m, ST_ERROR, "Variable d can only be set after instantiation, in initialization mode or event mode.");
                return ST_ERROR;
            }
            m->d = v[i];
            if (!m->model_exchange || m->mode != M_EVENT) m->q = m->d;   /* initialization, or a co-simulation step */
        } else {
            say(m, ST_ERROR, "only u and d can be set");
            return ST_ERROR;
        }
    }
    return ST_OK;
}

static int in_me(Instance *m, Mode need, const char *call) {
    if (!m->model_exchange || m->mode != need) {
        char text[160];
        snprintf(text, sizeof text, "%s called in the wrong mode", call);
        say(m, ST_ERROR, text);
        return 0;
    }
    return 1;
}

static int do_step(Instance *m, double t, double h) {
    if (m->model_exchange || m->mode != M_STEP) { say(m, ST_ERROR, "doStep in the wrong mode"); return ST_ERROR; }
    double a = exp(-h / T_LAG);
    m->x = a * m->x + (1.0 - a) * m->u;
    m->time = t + h;
    return ST_OK;
}

static int update_discrete_states(Instance *m) {
    if (!in_me(m, M_EVENT, "the discrete state update")) return ST_ERROR;
    m->q = m->d;
    return ST_OK;
}

#define STUB(name) int name(void) { return ST_ERROR; }

#ifndef FMI3
/* ---- FMI 2.0 ---------------------------------------------------------------------------- */
typedef void *C;
const char *fmi2GetTypesPlatform(void) { return "default"; }
const char *fmi2GetVersion(void) { return "2.0"; }
int fmi2SetDebugLogging(C c, int on, size_t n, const char *cats[]) { (void)c; (void)on; (void)n; (void)cats; return ST_OK; }
C fmi2Instantiate(const char *name, int type, const char *guid, const char *resources, const Callbacks *cb,
                  int visible, int logging_on) {
    (void)guid; (void)resources; (void)visible; (void)logging_on;
    return make(name, type == 0, cb ? cb->logger : NULL, cb ? cb->env : NULL);
}
void fmi2FreeInstance(C c) { free(c); }
int fmi2SetupExperiment(C c, int tol_defined, double tol, double start, int stop_defined, double stop) {
    (void)tol_defined; (void)tol; (void)stop_defined; (void)stop;
    ((Instance *)c)->time = start;
    return ST_OK;
}
int fmi2EnterInitializationMode(C c) { ((Instance *)c)->mode = M_INIT; return ST_OK; }
int fmi2ExitInitializationMode(C c) {
    Instance *m = c;
    m->mode = m->model_exchange ? M_EVENT : M_STEP;
    return ST_OK;
}
int fmi2Terminate(C c) { ((Instance *)c)->mode = M_TERMINATED; return ST_OK; }
int fmi2Reset(C c) { reset(c); return ST_OK; }
int fmi2GetReal(C c, const unsigned vr[], size_t n, double v[]) { return get(c, vr, n, v); }
int fmi2SetReal(C c, const unsigned vr[], size_t n, const double v[]) { return set(c, vr, n, v); }
STUB(fmi2GetInteger) STUB(fmi2GetBoolean) STUB(fmi2GetString) STUB(fmi2SetInteger) STUB(fmi2SetBoolean)
STUB(fmi2SetString) STUB(fmi2GetFMUstate) STUB(fmi2SetFMUstate) STUB(fmi2FreeFMUstate)
STUB(fmi2SerializedFMUstateSize) STUB(fmi2SerializeFMUstate) STUB(fmi2DeSerializeFMUstate)
STUB(fmi2GetDirectionalDerivative) STUB(fmi2SetRealInputDerivatives) STUB(fmi2GetRealOutputDerivatives)
STUB(fmi2CancelStep) STUB(fmi2GetStatus) STUB(fmi2GetRealStatus) STUB(fmi2GetIntegerStatus)
STUB(fmi2GetBooleanStatus) STUB(fmi2GetStringStatus)
int fmi2DoStep(C c, double t, double h, int no_prior) { (void)no_prior; return do_step(c, t, h); }
int fmi2EnterEventMode(C c) {
    Instance *m = c;
    if (!in_me(m, M_CONTINUOUS, "fmi2EnterEventMode")) return ST_ERROR;
    m->mode = M_EVENT;
    return ST_OK;
}
int fmi2NewDiscreteStates(C c, EventInfo *info) {
    memset(info, 0, sizeof *info);
    return update_discrete_states(c);
}
int fmi2EnterContinuousTimeMode(C c) {
    Instance *m = c;
    if (!in_me(m, M_EVENT, "fmi2EnterContinuousTimeMode")) return ST_ERROR;
    m->mode = M_CONTINUOUS;
    return ST_OK;
}
int fmi2CompletedIntegratorStep(C c, int no_prior, int *enter_event, int *terminate) {
    (void)c; (void)no_prior;
    *enter_event = 0; *terminate = 0;
    return ST_OK;
}
int fmi2SetTime(C c, double t) { ((Instance *)c)->time = t; return ST_OK; }
int fmi2SetContinuousStates(C c, const double x[], size_t n) { if (n != 1) return ST_ERROR; ((Instance *)c)->x = x[0]; return ST_OK; }
int fmi2GetContinuousStates(C c, double x[], size_t n) { if (n != 1) return ST_ERROR; x[0] = ((Instance *)c)->x; return ST_OK; }
int fmi2GetDerivatives(C c, double dx[], size_t n) { if (n != 1) return ST_ERROR; dx[0] = value(c, VR_DER_X); return ST_OK; }
int fmi2GetEventIndicators(C c, double z[], size_t n) { (void)c; (void)z; return n == 0 ? ST_OK : ST_ERROR; }
int fmi2GetNominalsOfContinuousStates(C c, double x[], size_t n) { (void)c; if (n != 1) return ST_ERROR; x[0] = 1.0; return ST_OK; }

#else
/* ---- FMI 3.0 ---------------------------------------------------------------------------- */
typedef void *I;
const char *fmi3GetVersion(void) { return "3.0"; }
int fmi3SetDebugLogging(I c, bool on, size_t n, const char *const cats[]) { (void)c; (void)on; (void)n; (void)cats; return ST_OK; }
I fmi3InstantiateModelExchange(const char *name, const char *token, const char *resources, bool visible,
                               bool logging_on, void *env, LogFn log) {
    (void)token; (void)resources; (void)visible; (void)logging_on;
    return make(name, 1, log, env);
}
I fmi3InstantiateCoSimulation(const char *name, const char *token, const char *resources, bool visible,
                              bool logging_on, bool event_mode_used, bool early_return, const unsigned required[],
                              size_t n_required, void *env, LogFn log, void *intermediate) {
    (void)token; (void)resources; (void)visible; (void)logging_on; (void)early_return; (void)required;
    (void)n_required; (void)intermediate;
    if (event_mode_used) return NULL;   /* the description says hasEventMode = false */
    return make(name, 0, log, env);
}
I fmi3InstantiateScheduledExecution(void) { return NULL; }
void fmi3FreeInstance(I c) { free(c); }
int fmi3EnterInitializationMode(I c, bool tol_defined, double tol, double start, bool stop_defined, double stop) {
    (void)tol_defined; (void)tol; (void)stop_defined; (void)stop;
    Instance *m = c;
    m->time = start;
    m->mode = M_INIT;
    return ST_OK;
}
int fmi3ExitInitializationMode(I c) {
    Instance *m = c;
    m->mode = m->model_exchange ? M_EVENT : M_STEP;
    return ST_OK;
}
int fmi3EnterEventMode(I c) {
    Instance *m = c;
    if (!in_me(m, M_CONTINUOUS, "fmi3EnterEventMode")) return ST_ERROR;
    m->mode = M_EVENT;
    return ST_OK;
}
int fmi3Terminate(I c) { ((Instance *)c)->mode = M_TERMINATED; return ST_OK; }
int fmi3Reset(I c) { reset(c); return ST_OK; }
int fmi3GetFloat64(I c, const unsigned vr[], size_t n, double v[], size_t nv) {
    if (nv != n) return ST_ERROR;
    return get(c, vr, n, v);
}
int fmi3SetFloat64(I c, const unsigned vr[], size_t n, const double v[], size_t nv) {
    if (nv != n) return ST_ERROR;
    return set(c, vr, n, v);
}
STUB(fmi3GetFloat32) STUB(fmi3GetInt8) STUB(fmi3GetUInt8) STUB(fmi3GetInt16) STUB(fmi3GetUInt16)
STUB(fmi3GetInt32) STUB(fmi3GetUInt32) STUB(fmi3GetInt64) STUB(fmi3GetUInt64) STUB(fmi3GetBoolean)
STUB(fmi3GetString) STUB(fmi3GetBinary) STUB(fmi3GetClock) STUB(fmi3SetFloat32) STUB(fmi3SetInt8)
STUB(fmi3SetUInt8) STUB(fmi3SetInt16) STUB(fmi3SetUInt16) STUB(fmi3SetInt32) STUB(fmi3SetUInt32)
STUB(fmi3SetInt64) STUB(fmi3SetUInt64) STUB(fmi3SetBoolean) STUB(fmi3SetString) STUB(fmi3SetBinary)
STUB(fmi3SetClock) STUB(fmi3GetNumberOfVariableDependencies) STUB(fmi3GetVariableDependencies)
STUB(fmi3GetFMUState) STUB(fmi3SetFMUState) STUB(fmi3FreeFMUState) STUB(fmi3SerializedFMUStateSize)
STUB(fmi3SerializeFMUState) STUB(fmi3DeserializeFMUState) STUB(fmi3GetDirectionalDerivative)
STUB(fmi3GetAdjointDerivative) STUB(fmi3EnterConfigurationMode) STUB(fmi3ExitConfigurationMode)
STUB(fmi3GetIntervalDecimal) STUB(fmi3GetIntervalFraction) STUB(fmi3GetShiftDecimal)
STUB(fmi3GetShiftFraction) STUB(fmi3SetIntervalDecimal) STUB(fmi3SetIntervalFraction)
STUB(fmi3SetShiftDecimal) STUB(fmi3SetShiftFraction) STUB(fmi3EvaluateDiscreteStates)
STUB(fmi3GetOutputDerivatives) STUB(fmi3ActivateModelPartition) STUB(fmi3EnterStepMode)
int fmi3DoStep(I c, double t, double h, bool no_prior, bool *event_needed, bool *terminate, bool *early,
               double *last_time) {
    (void)no_prior;
    *event_needed = false; *terminate = false; *early = false;
    int status = do_step(c, t, h);
    *last_time = ((Instance *)c)->time;
    return status;
}
int fmi3UpdateDiscreteStates(I c, bool *needed, bool *terminate, bool *nominals_changed, bool *values_changed,
                             bool *next_defined, double *next_time) {
    *needed = false; *terminate = false; *nominals_changed = false; *values_changed = false;
    *next_defined = false; *next_time = 0.0;
    return update_discrete_states(c);
}
int fmi3EnterContinuousTimeMode(I c) {
    Instance *m = c;
    if (!in_me(m, M_EVENT, "fmi3EnterContinuousTimeMode")) return ST_ERROR;
    m->mode = M_CONTINUOUS;
    return ST_OK;
}
int fmi3CompletedIntegratorStep(I c, bool no_prior, bool *enter_event, bool *terminate) {
    (void)c; (void)no_prior;
    *enter_event = false; *terminate = false;
    return ST_OK;
}
int fmi3SetTime(I c, double t) { ((Instance *)c)->time = t; return ST_OK; }
int fmi3SetContinuousStates(I c, const double x[], size_t n) { if (n != 1) return ST_ERROR; ((Instance *)c)->x = x[0]; return ST_OK; }
int fmi3GetContinuousStates(I c, double x[], size_t n) { if (n != 1) return ST_ERROR; x[0] = ((Instance *)c)->x; return ST_OK; }
int fmi3GetContinuousStateDerivatives(I c, double dx[], size_t n) { if (n != 1) return ST_ERROR; dx[0] = value(c, VR_DER_X); return ST_OK; }
int fmi3GetEventIndicators(I c, double z[], size_t n) { (void)c; (void)z; return n == 0 ? ST_OK : ST_ERROR; }
int fmi3GetNominalsOfContinuousStates(I c, double x[], size_t n) { (void)c; if (n != 1) return ST_ERROR; x[0] = 1.0; return ST_OK; }
int fmi3GetNumberOfEventIndicators(I c, size_t *n) { (void)c; *n = 0; return ST_OK; }
int fmi3GetNumberOfContinuousStates(I c, size_t *n) { (void)c; *n = 1; return ST_OK; }
#endif
