/* The paper's Lotka-Volterra model (eq. 22, Table 1) and an error-controlled integrator,
 * shared by the FMI 2.0 and FMI 3.0 wrappers of this FMU. */
#ifndef LV_MODEL_H
#define LV_MODEL_H

#include <math.h>
#include <string.h>

#define LV_GUID "{6a3e1c52-8f0d-4b7e-9d21-lotka-volterra}"
#define LV_NX 2
#define LV_NU 2

/* Value references: the same in both modelDescription files. */
enum {
    VR_X1 = 1, VR_X2 = 2, VR_DER_X1 = 3, VR_DER_X2 = 4, VR_U1 = 5, VR_U2 = 6,
    VR_ALPHA = 7, VR_BETA = 8, VR_GAMMA = 9, VR_DELTA = 10, VR_MAX_STEPS = 11, VR_END = 12
};

typedef struct {
    double t;
    double x[LV_NX];
    double u[LV_NU];
    double alpha, beta, gamma, delta;
    double rtol, atol;
    double h;           /* last accepted internal step [s], reused as the next first guess */
    int max_steps;      /* most internal steps within one communication step */
} LVModel;

static void lv_defaults(LVModel *m) {
    memset(m, 0, sizeof *m);
    m->x[0] = 40.0; m->x[1] = 40.0;
    m->alpha = 0.25; m->beta = 0.25; m->gamma = 0.008; m->delta = 0.008;
    m->rtol = 1e-10; m->atol = 1e-12;
    m->max_steps = 100000;
}

static void lv_rhs(const LVModel *m, const double *x, double *dx) {
    dx[0] = x[0] * (m->alpha - m->beta * x[1]) + x[0] * m->u[0];
    dx[1] = x[1] * (m->gamma * x[0] - m->delta) + x[1] * m->u[1];
}

/* Advance m->x from m->t over dt with the held input m->u: Dormand-Prince 5(4) with
 * error control (rtol, atol per component, RMS norm) and the usual step-size rule.
 * Returns 0 on success, 1 if max_steps is exceeded, 2 if the step size underflows or the
 * state becomes non-finite. */
static int lv_integrate(LVModel *m, double dt) {
    /* the model is autonomous, so the nodes c_i of the tableau are not needed */
    static const double a21 = 1.0 / 5;
    static const double a31 = 3.0 / 40, a32 = 9.0 / 40;
    static const double a41 = 44.0 / 45, a42 = -56.0 / 15, a43 = 32.0 / 9;
    static const double a51 = 19372.0 / 6561, a52 = -25360.0 / 2187, a53 = 64448.0 / 6561,
                        a54 = -212.0 / 729;
    static const double a61 = 9017.0 / 3168, a62 = -355.0 / 33, a63 = 46732.0 / 5247,
                        a64 = 49.0 / 176, a65 = -5103.0 / 18656;
    static const double b1 = 35.0 / 384, b3 = 500.0 / 1113, b4 = 125.0 / 192,
                        b5 = -2187.0 / 6784, b6 = 11.0 / 84;
    /* error weights: 5th-order minus embedded 4th-order solution */
    static const double e1 = 71.0 / 57600, e3 = -71.0 / 16695, e4 = 71.0 / 1920,
                        e5 = -17253.0 / 339200, e6 = 22.0 / 525, e7 = -1.0 / 40;
    double k1[LV_NX], k2[LV_NX], k3[LV_NX], k4[LV_NX], k5[LV_NX], k6[LV_NX], k7[LV_NX];
    double y[LV_NX], xn[LV_NX];
    const double t_end = m->t + dt;
    double t = m->t;
    double h = (m->h > 0.0 && m->h < dt) ? m->h : dt;
    int steps = 0, i;

    if (dt <= 0.0) return 0;
    lv_rhs(m, m->x, k1);
    while (t < t_end) {
        int last = 0;
        double err = 0.0, factor;
        if (++steps > m->max_steps) return 1;
        if (t + 1.01 * h >= t_end) { h = t_end - t; last = 1; }
        for (i = 0; i < LV_NX; i++) y[i] = m->x[i] + h * a21 * k1[i];
        lv_rhs(m, y, k2);
        for (i = 0; i < LV_NX; i++) y[i] = m->x[i] + h * (a31 * k1[i] + a32 * k2[i]);
        lv_rhs(m, y, k3);
        for (i = 0; i < LV_NX; i++) y[i] = m->x[i] + h * (a41 * k1[i] + a42 * k2[i] + a43 * k3[i]);
        lv_rhs(m, y, k4);
        for (i = 0; i < LV_NX; i++)
            y[i] = m->x[i] + h * (a51 * k1[i] + a52 * k2[i] + a53 * k3[i] + a54 * k4[i]);
        lv_rhs(m, y, k5);
        for (i = 0; i < LV_NX; i++)
            y[i] = m->x[i] + h * (a61 * k1[i] + a62 * k2[i] + a63 * k3[i] + a64 * k4[i] + a65 * k5[i]);
        lv_rhs(m, y, k6);
        for (i = 0; i < LV_NX; i++)
            xn[i] = m->x[i] + h * (b1 * k1[i] + b3 * k3[i] + b4 * k4[i] + b5 * k5[i] + b6 * k6[i]);
        lv_rhs(m, xn, k7);
        for (i = 0; i < LV_NX; i++) {
            double e = h * (e1 * k1[i] + e3 * k3[i] + e4 * k4[i] + e5 * k5[i] + e6 * k6[i] + e7 * k7[i]);
            double scale = m->atol + m->rtol * fmax(fabs(m->x[i]), fabs(xn[i]));
            err += (e / scale) * (e / scale);
        }
        err = sqrt(err / LV_NX);
        if (!isfinite(err)) return 2;
        factor = err > 0.0 ? 0.9 * pow(err, -0.2) : 5.0;
        factor = fmin(5.0, fmax(0.2, factor));
        if (err <= 1.0) {
            t = last ? t_end : t + h;
            memcpy(m->x, xn, sizeof xn);
            memcpy(k1, k7, sizeof k7);  /* first-same-as-last */
            /* a step cut short to hit t_end says nothing about the step size the error allows */
            if (!last || m->h <= 0.0) m->h = h * factor;
            h *= factor;
        } else {
            h *= fmin(factor, 1.0);
        }
        if (h < 1e-14 * fmax(1.0, fabs(t))) return 2;
    }
    m->t = t_end;
    return 0;
}

#endif
