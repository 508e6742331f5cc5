/* FMI 3.0 Co-Simulation wrapper of the Lotka-Volterra model. */
#include <stdio.h>
#include <stdlib.h>

#include "fmi3Functions.h"
#include "model.h"

typedef struct {
    LVModel m;
    char *name;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
} Instance;

static fmi3Status fail(fmi3Instance c, const char *message) {
    Instance *i = c;
    if (i && i->log) i->log(i->env, fmi3Error, "logStatusError", message);
    return fmi3Error;
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t n, const fmi3String categories[]) {
    (void)c; (void)on; (void)n; (void)categories;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String resources,
                                         fmi3Boolean visible, fmi3Boolean logging, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed, const fmi3ValueReference required[],
                                         size_t nRequired, fmi3InstanceEnvironment env,
                                         fmi3LogMessageCallback log, fmi3IntermediateUpdateCallback update) {
    Instance *c;
    (void)resources; (void)visible; (void)logging; (void)earlyReturnAllowed; (void)required; (void)nRequired;
    (void)update;
    if (!name || !token || strcmp(token, LV_GUID) != 0 || eventModeUsed) return NULL;
    c = calloc(1, sizeof *c);
    if (!c) return NULL;
    c->name = malloc(strlen(name) + 1);
    if (!c->name) { free(c); return NULL; }
    strcpy(c->name, name);
    c->env = env;
    c->log = log;
    lv_defaults(&c->m);
    return c;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String resources,
                                          fmi3Boolean visible, fmi3Boolean logging, fmi3InstanceEnvironment env,
                                          fmi3LogMessageCallback log) {
    (void)name; (void)token; (void)resources; (void)visible; (void)logging; (void)env; (void)log;
    return NULL;  /* this FMI 3.0 build is Co-Simulation only */
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String name, fmi3String token, fmi3String resources,
                                               fmi3Boolean visible, fmi3Boolean logging,
                                               fmi3InstanceEnvironment env, fmi3LogMessageCallback log,
                                               fmi3ClockUpdateCallback clock, fmi3LockPreemptionCallback lock,
                                               fmi3UnlockPreemptionCallback unlock) {
    (void)name; (void)token; (void)resources; (void)visible; (void)logging; (void)env; (void)log;
    (void)clock; (void)lock; (void)unlock;
    return NULL;
}

void fmi3FreeInstance(fmi3Instance c) {
    Instance *i = c;
    if (!i) return;
    free(i->name);
    free(i);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean tolDefined, fmi3Float64 tol, fmi3Float64 t0,
                                       fmi3Boolean stopDefined, fmi3Float64 stop) {
    Instance *i = c;
    (void)stopDefined; (void)stop;
    if (tolDefined) {
        if (!(tol > 0.0)) return fail(c, "fmi3EnterInitializationMode: tolerance must be positive");
        i->m.rtol = tol;
        i->m.atol = 1e-2 * tol;
    }
    i->m.t = t0;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance c) { (void)c; return fmi3OK; }
fmi3Status fmi3EnterEventMode(fmi3Instance c) { return fail(c, "fmi3EnterEventMode: the model has no events"); }
fmi3Status fmi3Terminate(fmi3Instance c) { (void)c; return fmi3OK; }

fmi3Status fmi3Reset(fmi3Instance c) {
    lv_defaults(&((Instance *)c)->m);
    return fmi3OK;
}

static double *real_ref(Instance *i, fmi3ValueReference vr) {
    switch (vr) {
    case VR_X1: return &i->m.x[0];
    case VR_X2: return &i->m.x[1];
    case VR_U1: return &i->m.u[0];
    case VR_U2: return &i->m.u[1];
    case VR_ALPHA: return &i->m.alpha;
    case VR_BETA: return &i->m.beta;
    case VR_GAMMA: return &i->m.gamma;
    case VR_DELTA: return &i->m.delta;
    default: return NULL;
    }
}

fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 value[],
                          size_t nValues) {
    Instance *i = c;
    double dx[LV_NX];
    size_t k;
    if (nValues != n) return fail(c, "fmi3GetFloat64: every variable is a scalar");
    lv_rhs(&i->m, i->m.x, dx);
    for (k = 0; k < n; k++) {
        double *p = real_ref(i, vr[k]);
        if (p) value[k] = *p;
        else if (vr[k] == 0) value[k] = i->m.t;
        else if (vr[k] == VR_DER_X1) value[k] = dx[0];
        else if (vr[k] == VR_DER_X2) value[k] = dx[1];
        else return fail(c, "fmi3GetFloat64: unknown value reference");
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Float64 value[],
                          size_t nValues) {
    Instance *i = c;
    size_t k;
    if (nValues != n) return fail(c, "fmi3SetFloat64: every variable is a scalar");
    for (k = 0; k < n; k++) {
        double *p = real_ref(i, vr[k]);
        if (!p) return fail(c, "fmi3SetFloat64: value reference is not settable");
        if (!isfinite(value[k])) return fail(c, "fmi3SetFloat64: value is not finite");
        *p = value[k];
    }
    return fmi3OK;
}

fmi3Status fmi3GetInt32(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Int32 value[], size_t nValues) {
    Instance *i = c;
    size_t k;
    if (nValues != n) return fail(c, "fmi3GetInt32: every variable is a scalar");
    for (k = 0; k < n; k++) {
        if (vr[k] != VR_MAX_STEPS) return fail(c, "fmi3GetInt32: unknown value reference");
        value[k] = i->m.max_steps;
    }
    return fmi3OK;
}

fmi3Status fmi3SetInt32(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Int32 value[],
                        size_t nValues) {
    Instance *i = c;
    size_t k;
    if (nValues != n) return fail(c, "fmi3SetInt32: every variable is a scalar");
    for (k = 0; k < n; k++) {
        if (vr[k] != VR_MAX_STEPS) return fail(c, "fmi3SetInt32: unknown value reference");
        if (value[k] < 1) return fail(c, "fmi3SetInt32: max_steps must be at least 1");
        i->m.max_steps = value[k];
    }
    return fmi3OK;
}

fmi3Status fmi3EnterStepMode(fmi3Instance c) { (void)c; return fmi3OK; }

fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSetPrior,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                      fmi3Float64 *lastSuccessfulTime) {
    Instance *i = c;
    char message[160];
    int rc;
    (void)noSetPrior;
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = i->m.t;
    if (fabs(t - i->m.t) > 1e-9 * fmax(1.0, fabs(t))) {
        snprintf(message, sizeof message, "fmi3DoStep: communication point %.17g differs from the FMU time %.17g",
                 t, i->m.t);
        return fail(c, message);
    }
    i->m.t = t;
    rc = lv_integrate(&i->m, h);
    if (rc == 1) {
        snprintf(message, sizeof message, "fmi3DoStep: more than max_steps = %d internal steps at t = %.9g s",
                 i->m.max_steps, t);
        return fail(c, message);
    }
    if (rc == 2) {
        snprintf(message, sizeof message, "fmi3DoStep: step size underflow or non-finite state at t = %.9g s", t);
        return fail(c, message);
    }
    *lastSuccessfulTime = i->m.t;
    return fmi3OK;
}

/* fmpy binds every FMI 3.0 function by name, so the ones this Co-Simulation FMU does not
 * provide exist and answer fmi3Error. */
#define VR_ARGS fmi3Instance c, const fmi3ValueReference vr[], size_t n
#define UNUSED_VR (void)vr; (void)n
#define GET_UNSUPPORTED(name, T)                                                         \
    fmi3Status name(VR_ARGS, T values[], size_t nValues) {                                \
        UNUSED_VR; (void)values; (void)nValues;                                          \
        return fail(c, #name ": the model has no variables of this type");               \
    }
#define SET_UNSUPPORTED(name, T)                                                         \
    fmi3Status name(VR_ARGS, const T values[], size_t nValues) {                          \
        UNUSED_VR; (void)values; (void)nValues;                                          \
        return fail(c, #name ": the model has no variables of this type");               \
    }
#define BOTH_UNSUPPORTED(Type, T) GET_UNSUPPORTED(fmi3Get##Type, T) SET_UNSUPPORTED(fmi3Set##Type, T)

BOTH_UNSUPPORTED(Float32, fmi3Float32)
BOTH_UNSUPPORTED(Int8, fmi3Int8)
BOTH_UNSUPPORTED(UInt8, fmi3UInt8)
BOTH_UNSUPPORTED(Int16, fmi3Int16)
BOTH_UNSUPPORTED(UInt16, fmi3UInt16)
BOTH_UNSUPPORTED(UInt32, fmi3UInt32)
BOTH_UNSUPPORTED(Int64, fmi3Int64)
BOTH_UNSUPPORTED(UInt64, fmi3UInt64)
BOTH_UNSUPPORTED(Boolean, fmi3Boolean)
BOTH_UNSUPPORTED(String, fmi3String)

fmi3Status fmi3GetBinary(VR_ARGS, size_t sizes[], fmi3Binary values[], size_t nValues) {
    UNUSED_VR; (void)sizes; (void)values; (void)nValues;
    return fail(c, "fmi3GetBinary: the model has no Binary variables");
}
fmi3Status fmi3SetBinary(VR_ARGS, const size_t sizes[], const fmi3Binary values[], size_t nValues) {
    UNUSED_VR; (void)sizes; (void)values; (void)nValues;
    return fail(c, "fmi3SetBinary: the model has no Binary variables");
}
fmi3Status fmi3GetClock(VR_ARGS, fmi3Clock values[]) { UNUSED_VR; (void)values; return fail(c, "fmi3GetClock: no clocks"); }
fmi3Status fmi3SetClock(VR_ARGS, const fmi3Clock values[]) { UNUSED_VR; (void)values; return fail(c, "fmi3SetClock: no clocks"); }
fmi3Status fmi3GetIntervalDecimal(VR_ARGS, fmi3Float64 intervals[], fmi3IntervalQualifier q[]) {
    UNUSED_VR; (void)intervals; (void)q;
    return fail(c, "fmi3GetIntervalDecimal: no clocks");
}
fmi3Status fmi3GetIntervalFraction(VR_ARGS, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier q[]) {
    UNUSED_VR; (void)counters; (void)resolutions; (void)q;
    return fail(c, "fmi3GetIntervalFraction: no clocks");
}
fmi3Status fmi3GetShiftDecimal(VR_ARGS, fmi3Float64 shifts[]) { UNUSED_VR; (void)shifts; return fail(c, "fmi3GetShiftDecimal: no clocks"); }
fmi3Status fmi3GetShiftFraction(VR_ARGS, fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    UNUSED_VR; (void)counters; (void)resolutions;
    return fail(c, "fmi3GetShiftFraction: no clocks");
}
fmi3Status fmi3SetIntervalDecimal(VR_ARGS, const fmi3Float64 intervals[]) {
    UNUSED_VR; (void)intervals;
    return fail(c, "fmi3SetIntervalDecimal: no clocks");
}
fmi3Status fmi3SetIntervalFraction(VR_ARGS, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    UNUSED_VR; (void)counters; (void)resolutions;
    return fail(c, "fmi3SetIntervalFraction: no clocks");
}
fmi3Status fmi3SetShiftDecimal(VR_ARGS, const fmi3Float64 shifts[]) { UNUSED_VR; (void)shifts; return fail(c, "fmi3SetShiftDecimal: no clocks"); }
fmi3Status fmi3SetShiftFraction(VR_ARGS, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    UNUSED_VR; (void)counters; (void)resolutions;
    return fail(c, "fmi3SetShiftFraction: no clocks");
}
fmi3Status fmi3GetOutputDerivatives(VR_ARGS, const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues) {
    UNUSED_VR; (void)orders; (void)values; (void)nValues;
    return fail(c, "fmi3GetOutputDerivatives: maxOutputDerivativeOrder is 0");
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance c, fmi3ValueReference vr, size_t *n) {
    (void)vr; (void)n;
    return fail(c, "fmi3GetNumberOfVariableDependencies is not supported");
}
fmi3Status fmi3GetVariableDependencies(fmi3Instance c, fmi3ValueReference dependent, size_t ei[],
                                       fmi3ValueReference independents[], size_t eii[], fmi3DependencyKind kinds[],
                                       size_t n) {
    (void)dependent; (void)ei; (void)independents; (void)eii; (void)kinds; (void)n;
    return fail(c, "fmi3GetVariableDependencies is not supported");
}
fmi3Status fmi3GetFMUState(fmi3Instance c, fmi3FMUState *s) { (void)s; return fail(c, "fmi3GetFMUState is not supported"); }
fmi3Status fmi3SetFMUState(fmi3Instance c, fmi3FMUState s) { (void)s; return fail(c, "fmi3SetFMUState is not supported"); }
fmi3Status fmi3FreeFMUState(fmi3Instance c, fmi3FMUState *s) { (void)s; return fail(c, "fmi3FreeFMUState is not supported"); }
fmi3Status fmi3SerializedFMUStateSize(fmi3Instance c, fmi3FMUState s, size_t *size) {
    (void)s; (void)size;
    return fail(c, "fmi3SerializedFMUStateSize is not supported");
}
fmi3Status fmi3SerializeFMUState(fmi3Instance c, fmi3FMUState s, fmi3Byte b[], size_t size) {
    (void)s; (void)b; (void)size;
    return fail(c, "fmi3SerializeFMUState is not supported");
}
fmi3Status fmi3DeserializeFMUState(fmi3Instance c, const fmi3Byte b[], size_t size, fmi3FMUState *s) {
    (void)s; (void)b; (void)size;
    return fail(c, "fmi3DeserializeFMUState is not supported");
}
#define DERIVATIVE_ARGS                                                                            \
    fmi3Instance c, const fmi3ValueReference unknowns[], size_t nUnknowns, const fmi3ValueReference knowns[], \
        size_t nKnowns, const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity
#define UNUSED_DERIVATIVE_ARGS                                                                     \
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed;         \
    (void)sensitivity; (void)nSensitivity
fmi3Status fmi3GetDirectionalDerivative(DERIVATIVE_ARGS) {
    UNUSED_DERIVATIVE_ARGS;
    return fail(c, "fmi3GetDirectionalDerivative is not supported");
}
fmi3Status fmi3GetAdjointDerivative(DERIVATIVE_ARGS) {
    UNUSED_DERIVATIVE_ARGS;
    return fail(c, "fmi3GetAdjointDerivative is not supported");
}
fmi3Status fmi3EnterConfigurationMode(fmi3Instance c) { return fail(c, "fmi3EnterConfigurationMode: no structural parameters"); }
fmi3Status fmi3ExitConfigurationMode(fmi3Instance c) { return fail(c, "fmi3ExitConfigurationMode: no structural parameters"); }
fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance c) { return fail(c, "fmi3EvaluateDiscreteStates: no discrete states"); }
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *update, fmi3Boolean *terminate,
                                    fmi3Boolean *nominalsChanged, fmi3Boolean *valuesChanged,
                                    fmi3Boolean *nextTimeDefined, fmi3Float64 *nextTime) {
    (void)update; (void)terminate; (void)nominalsChanged; (void)valuesChanged; (void)nextTimeDefined; (void)nextTime;
    return fail(c, "fmi3UpdateDiscreteStates: no discrete states");
}

/* Model Exchange functions: this FMI 3.0 build is Co-Simulation only. */
#define ME_ONLY(name) return fail(c, #name ": this FMI 3.0 build is Co-Simulation only")
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c) { ME_ONLY(fmi3EnterContinuousTimeMode); }
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c, fmi3Boolean noSetPrior, fmi3Boolean *enter, fmi3Boolean *term) {
    (void)noSetPrior; (void)enter; (void)term;
    ME_ONLY(fmi3CompletedIntegratorStep);
}
fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64 t) { (void)t; ME_ONLY(fmi3SetTime); }
fmi3Status fmi3SetContinuousStates(fmi3Instance c, const fmi3Float64 x[], size_t n) { (void)x; (void)n; ME_ONLY(fmi3SetContinuousStates); }
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance c, fmi3Float64 dx[], size_t n) {
    (void)dx; (void)n;
    ME_ONLY(fmi3GetContinuousStateDerivatives);
}
fmi3Status fmi3GetEventIndicators(fmi3Instance c, fmi3Float64 z[], size_t n) { (void)z; (void)n; ME_ONLY(fmi3GetEventIndicators); }
fmi3Status fmi3GetContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t n) { (void)x; (void)n; ME_ONLY(fmi3GetContinuousStates); }
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t n) {
    (void)x; (void)n;
    ME_ONLY(fmi3GetNominalsOfContinuousStates);
}
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance c, size_t *n) { (void)n; ME_ONLY(fmi3GetNumberOfEventIndicators); }
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance c, size_t *n) { (void)n; ME_ONLY(fmi3GetNumberOfContinuousStates); }
fmi3Status fmi3ActivateModelPartition(fmi3Instance c, fmi3ValueReference clock, fmi3Float64 t) {
    (void)clock; (void)t;
    return fail(c, "fmi3ActivateModelPartition: this FMU is not Scheduled Execution");
}
