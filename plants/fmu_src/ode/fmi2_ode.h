/* FMI 2.0 Co-Simulation wrapper of a small ODE model, shared by the one-file models of
 * plants/fmu_src (included by each model's fmi2.c after its model.h).
 *
 * The model's model.h defines:
 *   MODEL_GUID       the guid of its modelDescription2.xml
 *   MODEL_NR         number of Real variables; value reference k is r[k - 1]
 *   MODEL_NX         number of continuous states (0 for a static map)
 *   model_start[]    start value of every Real variable (MODEL_NR entries)
 *   model_state[]    index into r of each state (MODEL_NX entries, at least one)
 *   model_rhs(r, x, dx)   state derivatives at states x, every other Real from r
 *   model_outputs(r)      outputs computed from the states and inputs in r (in place)
 *
 * Outputs are recomputed before every fmi2GetReal, so an output that feeds through from an
 * input sees the input as last set. fmi2DoStep integrates with Dormand-Prince 5(4), error
 * control at the tolerance given to fmi2SetupExperiment (absolute 1e-2 times it).
 */
#ifndef FMI2_ODE_H
#define FMI2_ODE_H

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#define ODE_MAX_STEPS 100000
#define ODE_NX_ALLOC (MODEL_NX > 0 ? MODEL_NX : 1)

typedef struct {
    double r[MODEL_NR];
    double t;
    double rtol, atol;
    double h; /* last accepted internal step [s], the next first guess */
    char *name;
    fmi2CallbackFunctions cb;
} Instance;

static void ode_defaults(Instance *c) {
    memcpy(c->r, model_start, sizeof c->r);
    c->t = 0.0;
    c->rtol = 1e-10;
    c->atol = 1e-12;
    c->h = 0.0;
}

static fmi2Status fail(Instance *c, const char *message) {
    if (c && c->cb.logger) c->cb.logger(c->cb.componentEnvironment, c->name, fmi2Error, "logStatusError", "%s", message);
    return fmi2Error;
}

/* Advance the states of c over dt with every other Real held. Returns 0 on success, 1 if
 * ODE_MAX_STEPS is exceeded, 2 on step-size underflow or a non-finite state. */
static int ode_integrate(Instance *c, double dt) {
    static const double a21 = 1.0 / 5;
    static const double a31 = 3.0 / 40, a32 = 9.0 / 40;
    static const double a41 = 44.0 / 45, a42 = -56.0 / 15, a43 = 32.0 / 9;
    static const double a51 = 19372.0 / 6561, a52 = -25360.0 / 2187, a53 = 64448.0 / 6561, a54 = -212.0 / 729;
    static const double a61 = 9017.0 / 3168, a62 = -355.0 / 33, a63 = 46732.0 / 5247, a64 = 49.0 / 176,
                        a65 = -5103.0 / 18656;
    static const double b1 = 35.0 / 384, b3 = 500.0 / 1113, b4 = 125.0 / 192, b5 = -2187.0 / 6784, b6 = 11.0 / 84;
    static const double e1 = 71.0 / 57600, e3 = -71.0 / 16695, e4 = 71.0 / 1920, e5 = -17253.0 / 339200,
                        e6 = 22.0 / 525, e7 = -1.0 / 40;
    double x[ODE_NX_ALLOC], k1[ODE_NX_ALLOC], k2[ODE_NX_ALLOC], k3[ODE_NX_ALLOC], k4[ODE_NX_ALLOC];
    double k5[ODE_NX_ALLOC], k6[ODE_NX_ALLOC], k7[ODE_NX_ALLOC], y[ODE_NX_ALLOC], xn[ODE_NX_ALLOC];
    const double t_end = c->t + dt;
    double t = c->t, h = (c->h > 0.0 && c->h < dt) ? c->h : dt;
    int steps = 0, i;

    if (MODEL_NX == 0 || dt <= 0.0) {
        c->t = t_end;
        return 0;
    }
    for (i = 0; i < MODEL_NX; i++) x[i] = c->r[model_state[i]];
    model_rhs(c->r, x, k1);
    while (t < t_end) {
        int last = 0;
        double err = 0.0, factor;
        if (++steps > ODE_MAX_STEPS) return 1;
        if (t + 1.01 * h >= t_end) { h = t_end - t; last = 1; }
        for (i = 0; i < MODEL_NX; i++) y[i] = x[i] + h * a21 * k1[i];
        model_rhs(c->r, y, k2);
        for (i = 0; i < MODEL_NX; i++) y[i] = x[i] + h * (a31 * k1[i] + a32 * k2[i]);
        model_rhs(c->r, y, k3);
        for (i = 0; i < MODEL_NX; i++) y[i] = x[i] + h * (a41 * k1[i] + a42 * k2[i] + a43 * k3[i]);
        model_rhs(c->r, y, k4);
        for (i = 0; i < MODEL_NX; i++) y[i] = x[i] + h * (a51 * k1[i] + a52 * k2[i] + a53 * k3[i] + a54 * k4[i]);
        model_rhs(c->r, y, k5);
        for (i = 0; i < MODEL_NX; i++)
            y[i] = x[i] + h * (a61 * k1[i] + a62 * k2[i] + a63 * k3[i] + a64 * k4[i] + a65 * k5[i]);
        model_rhs(c->r, y, k6);
        for (i = 0; i < MODEL_NX; i++) xn[i] = x[i] + h * (b1 * k1[i] + b3 * k3[i] + b4 * k4[i] + b5 * k5[i] + b6 * k6[i]);
        model_rhs(c->r, xn, k7);
        for (i = 0; i < MODEL_NX; i++) {
            double e = h * (e1 * k1[i] + e3 * k3[i] + e4 * k4[i] + e5 * k5[i] + e6 * k6[i] + e7 * k7[i]);
            double scale = c->atol + c->rtol * fmax(fabs(x[i]), fabs(xn[i]));
            err += (e / scale) * (e / scale);
        }
        err = sqrt(err / ODE_NX_ALLOC);
        if (!isfinite(err)) return 2;
        factor = err > 0.0 ? 0.9 * pow(err, -0.2) : 5.0;
        factor = fmin(5.0, fmax(0.2, factor));
        if (err <= 1.0) {
            t = last ? t_end : t + h;
            memcpy(x, xn, sizeof xn);
            memcpy(k1, k7, sizeof k7); /* first-same-as-last */
            /* a step cut short to hit t_end says nothing about the step size the error allows */
            if (!last || c->h <= 0.0) c->h = h * factor;
            h *= factor;
        } else {
            h *= fmin(factor, 1.0);
        }
        if (h < 1e-14 * fmax(1.0, fabs(t))) return 2;
    }
    for (i = 0; i < MODEL_NX; i++) c->r[model_state[i]] = x[i];
    c->t = t_end;
    return 0;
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
    if (!cb || !name || !guid || strcmp(guid, MODEL_GUID) != 0 || type != fmi2CoSimulation) return NULL;
    c = calloc(1, sizeof *c);
    if (!c) return NULL;
    c->name = malloc(strlen(name) + 1);
    if (!c->name) { free(c); return NULL; }
    strcpy(c->name, name);
    c->cb = *cb;
    ode_defaults(c);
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
        i->rtol = tol;
        i->atol = 1e-2 * tol;
    }
    i->t = t0;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2Reset(fmi2Component c) {
    ode_defaults(c);
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real value[]) {
    Instance *i = c;
    size_t k;
    model_outputs(i->r);
    for (k = 0; k < n; k++) {
        if (vr[k] < 1 || vr[k] > MODEL_NR) return fail(i, "fmi2GetReal: unknown value reference");
        value[k] = i->r[vr[k] - 1];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real value[]) {
    Instance *i = c;
    size_t k;
    for (k = 0; k < n; k++) {
        if (vr[k] < 1 || vr[k] > MODEL_NR) return fail(i, "fmi2SetReal: unknown value reference");
        if (!isfinite(value[k])) return fail(i, "fmi2SetReal: value is not finite");
        i->r[vr[k] - 1] = value[k];
    }
    return fmi2OK;
}

static fmi2Status no_variables(fmi2Component c, size_t n, const char *message) { return n ? fail(c, message) : fmi2OK; }

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer value[]) {
    (void)vr; (void)value;
    return no_variables(c, n, "fmi2GetInteger: the model has no Integer variables");
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer value[]) {
    (void)vr; (void)value;
    return no_variables(c, n, "fmi2SetInteger: the model has no Integer variables");
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean value[]) {
    (void)vr; (void)value;
    return no_variables(c, n, "fmi2GetBoolean: the model has no Boolean variables");
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean value[]) {
    (void)vr; (void)value;
    return no_variables(c, n, "fmi2SetBoolean: the model has no Boolean variables");
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String value[]) {
    (void)vr; (void)value;
    return no_variables(c, n, "fmi2GetString: the model has no String variables");
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String value[]) {
    (void)vr; (void)value;
    return no_variables(c, n, "fmi2SetString: the model has no String variables");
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
    if (fabs(t - i->t) > 1e-9 * fmax(1.0, fabs(t))) {
        snprintf(message, sizeof message, "fmi2DoStep: communication point %.17g differs from the FMU time %.17g", t, i->t);
        return fail(i, message);
    }
    i->t = t;
    rc = ode_integrate(i, h);
    if (rc == 1) {
        snprintf(message, sizeof message, "fmi2DoStep: more than %d internal steps at t = %.9g s", ODE_MAX_STEPS, t);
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
    *v = i->t;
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

/* Model Exchange entry points: not offered (the descriptions declare Co-Simulation only),
 * defined so that a loader binding every FMI 2.0 function finds them. */
fmi2Status fmi2EnterEventMode(fmi2Component c) { return fail(c, "Model Exchange is not offered"); }
fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info) { (void)info; return fail(c, "Model Exchange is not offered"); }
fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { return fail(c, "Model Exchange is not offered"); }
fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean n, fmi2Boolean *e, fmi2Boolean *t) {
    (void)n; (void)e; (void)t;
    return fail(c, "Model Exchange is not offered");
}
fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) { (void)t; return fail(c, "Model Exchange is not offered"); }
fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t n) {
    (void)x; (void)n;
    return fail(c, "Model Exchange is not offered");
}
fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t n) { (void)dx; (void)n; return fail(c, "Model Exchange is not offered"); }
fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t n) { (void)z; (void)n; return fail(c, "Model Exchange is not offered"); }
fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t n) { (void)x; (void)n; return fail(c, "Model Exchange is not offered"); }
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t n) {
    (void)x; (void)n;
    return fail(c, "Model Exchange is not offered");
}

#endif
