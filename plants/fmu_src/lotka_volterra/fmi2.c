/* FMI 2.0 Co-Simulation and Model Exchange wrapper of the Lotka-Volterra model. */
#include <stdio.h>
#include <stdlib.h>

#include "fmi2Functions.h"
#include "model.h"

typedef struct {
    LVModel m;
    fmi2Type type;
    char *name;
    fmi2CallbackFunctions cb;
    int initialized;
} Instance;

static void report(Instance *c, fmi2Status status, const char *message) {
    if (c && c->cb.logger)
        c->cb.logger(c->cb.componentEnvironment, c->name, status, status == fmi2OK ? "logAll" : "logStatusError",
                     "%s", message);
}

static fmi2Status fail(Instance *c, const char *message) {
    report(c, fmi2Error, message);
    return fmi2Error;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String categories[]) {
    (void)c; (void)on; (void)n; (void)categories;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging) {
    Instance *c;
    (void)resources; (void)visible; (void)logging;
    if (!cb || !name || !guid || strcmp(guid, LV_GUID) != 0) return NULL;
    c = calloc(1, sizeof *c);
    if (!c) return NULL;
    c->name = malloc(strlen(name) + 1);
    if (!c->name) { free(c); return NULL; }
    strcpy(c->name, name);
    c->cb = *cb;
    c->type = type;
    lv_defaults(&c->m);
    return c;
}

void fmi2FreeInstance(fmi2Component c) {
    Instance *i = c;
    if (!i) return;
    free(i->name);
    free(i);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDefined, fmi2Real tol, fmi2Real t0,
                               fmi2Boolean stopDefined, fmi2Real stop) {
    Instance *i = c;
    (void)stopDefined; (void)stop;
    if (tolDefined) {
        if (!(tol > 0.0)) return fail(i, "tolerance must be positive");
        i->m.rtol = tol;
        i->m.atol = 1e-2 * tol;
    }
    i->m.t = t0;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    ((Instance *)c)->initialized = 1;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2Reset(fmi2Component c) {
    Instance *i = c;
    lv_defaults(&i->m);
    i->initialized = 0;
    return fmi2OK;
}

static double *real_ref(Instance *i, fmi2ValueReference vr) {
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

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real value[]) {
    Instance *i = c;
    double dx[LV_NX];
    size_t k;
    lv_rhs(&i->m, i->m.x, dx);
    for (k = 0; k < n; k++) {
        double *p = real_ref(i, vr[k]);
        if (p) value[k] = *p;
        else if (vr[k] == VR_DER_X1) value[k] = dx[0];
        else if (vr[k] == VR_DER_X2) value[k] = dx[1];
        else return fail(i, "fmi2GetReal: unknown value reference");
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real value[]) {
    Instance *i = c;
    size_t k;
    for (k = 0; k < n; k++) {
        double *p = real_ref(i, vr[k]);
        if (!p) return fail(i, "fmi2SetReal: value reference is not settable");
        if (!isfinite(value[k])) return fail(i, "fmi2SetReal: value is not finite");
        *p = value[k];
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer value[]) {
    Instance *i = c;
    size_t k;
    for (k = 0; k < n; k++) {
        if (vr[k] != VR_MAX_STEPS) return fail(i, "fmi2GetInteger: unknown value reference");
        value[k] = i->m.max_steps;
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer value[]) {
    Instance *i = c;
    size_t k;
    for (k = 0; k < n; k++) {
        if (vr[k] != VR_MAX_STEPS) return fail(i, "fmi2SetInteger: unknown value reference");
        if (value[k] < 1) return fail(i, "fmi2SetInteger: max_steps must be at least 1");
        i->m.max_steps = value[k];
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean value[]) {
    (void)vr; (void)value;
    return n ? fail(c, "fmi2GetBoolean: the model has no Boolean variables") : fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean value[]) {
    (void)vr; (void)value;
    return n ? fail(c, "fmi2SetBoolean: the model has no Boolean variables") : fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String value[]) {
    (void)vr; (void)value;
    return n ? fail(c, "fmi2GetString: the model has no String variables") : fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String value[]) {
    (void)vr; (void)value;
    return n ? fail(c, "fmi2SetString: the model has no String variables") : fmi2OK;
}

/* canGetAndSetFMUstate, canSerializeFMUstate and providesDirectionalDerivative are false. */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)s; return fail(c, "fmi2GetFMUstate is not supported"); }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { (void)s; return fail(c, "fmi2SetFMUstate is not supported"); }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)s; return fail(c, "fmi2FreeFMUstate is not supported"); }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) {
    (void)s; (void)n;
    return fail(c, "fmi2SerializedFMUstateSize is not supported");
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) {
    (void)s; (void)b; (void)n;
    return fail(c, "fmi2SerializeFMUstate is not supported");
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) {
    (void)s; (void)b; (void)n;
    return fail(c, "fmi2DeSerializeFMUstate is not supported");
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz, const fmi2Real dz[], fmi2Real du[]) {
    (void)u; (void)nu; (void)z; (void)nz; (void)dz; (void)du;
    return fail(c, "fmi2GetDirectionalDerivative is not supported");
}

/* ---- Model Exchange ---- */

fmi2Status fmi2EnterEventMode(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info) {
    (void)c;
    info->newDiscreteStatesNeeded = fmi2False;
    info->terminateSimulation = fmi2False;
    info->nominalsOfContinuousStatesChanged = fmi2False;
    info->valuesOfContinuousStatesChanged = fmi2False;
    info->nextEventTimeDefined = fmi2False;
    info->nextEventTime = 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetPrior, fmi2Boolean *enterEventMode,
                                       fmi2Boolean *terminateSimulation) {
    (void)c; (void)noSetPrior;
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) {
    ((Instance *)c)->m.t = t;
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    Instance *i = c;
    if (nx != LV_NX) return fail(i, "fmi2SetContinuousStates: the model has 2 states");
    i->m.x[0] = x[0];
    i->m.x[1] = x[1];
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t nx) {
    Instance *i = c;
    if (nx != LV_NX) return fail(i, "fmi2GetDerivatives: the model has 2 states");
    lv_rhs(&i->m, i->m.x, dx);
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t nz) {
    (void)z;
    return nz ? fail(c, "fmi2GetEventIndicators: the model has no event indicators") : fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    Instance *i = c;
    if (nx != LV_NX) return fail(i, "fmi2GetContinuousStates: the model has 2 states");
    x[0] = i->m.x[0];
    x[1] = i->m.x[1];
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    Instance *i = c;
    if (nx != LV_NX) return fail(i, "fmi2GetNominalsOfContinuousStates: the model has 2 states");
    x[0] = 1.0;
    x[1] = 1.0;
    return fmi2OK;
}

/* ---- Co-Simulation ---- */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr; (void)n; (void)order; (void)value;
    return fail(c, "fmi2SetRealInputDerivatives is not supported (canInterpolateInputs is false)");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)n; (void)order; (void)value;
    return fail(c, "fmi2GetRealOutputDerivatives is not supported (maxOutputDerivativeOrder is 0)");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    Instance *i = c;
    char message[160];
    int rc;
    (void)noSetPrior;
    if (fabs(t - i->m.t) > 1e-9 * fmax(1.0, fabs(t))) {
        snprintf(message, sizeof message, "fmi2DoStep: communication point %.17g differs from the FMU time %.17g",
                 t, i->m.t);
        return fail(i, message);
    }
    i->m.t = t;
    rc = lv_integrate(&i->m, h);
    if (rc == 1) {
        snprintf(message, sizeof message, "fmi2DoStep: more than max_steps = %d internal steps at t = %.9g s",
                 i->m.max_steps, t);
        return fail(i, message);
    }
    if (rc == 2) {
        snprintf(message, sizeof message, "fmi2DoStep: step size underflow or non-finite state at t = %.9g s", t);
        return fail(i, message);
    }
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { return fail(c, "fmi2CancelStep: doStep never runs asynchronously"); }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) {
    (void)s; (void)v;
    return fail(c, "fmi2GetStatus: doStep never returns fmi2Pending");
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) {
    Instance *i = c;
    if (s != fmi2LastSuccessfulTime) return fail(i, "fmi2GetRealStatus: only fmi2LastSuccessfulTime is provided");
    *v = i->m.t;
    return fmi2OK;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) {
    (void)s; (void)v;
    return fail(c, "fmi2GetIntegerStatus is not supported");
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) {
    (void)s; (void)v;
    return fail(c, "fmi2GetBooleanStatus is not supported");
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) {
    (void)s; (void)v;
    return fail(c, "fmi2GetStringStatus is not supported");
}
