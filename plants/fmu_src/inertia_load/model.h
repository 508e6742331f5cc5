/* A load inertia with viscous friction: J omega' = tau - b omega.
 * Real variables by value reference 1..4 (r[0..3]): omega, tau, J, b. */
#ifndef MODEL_H
#define MODEL_H

#define MODEL_GUID "{3e8b1f27-5d6a-4c93-a0e7-inertia-load}"
#define MODEL_NR 4
#define MODEL_NX 1

static const double model_start[MODEL_NR] = {0.0, 0.0, 0.01, 0.01};
static const int model_state[1] = {0};

static void model_rhs(const double *r, const double *x, double *dx) { dx[0] = (r[1] - r[3] * x[0]) / r[2]; }

static void model_outputs(double *r) { (void)r; }

#endif
