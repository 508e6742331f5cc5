/* An armature-controlled DC motor: L i' = V - R i - Ke omega; its torque tau = Kt i (no feedthrough).
 * Real variables by value reference 1..8 (r[0..7]): i, tau, V, omega, R, L, Kt, Ke. */
#ifndef MODEL_H
#define MODEL_H

#define MODEL_GUID "{9a2d6c3e-7b41-4f0e-8c55-dc-motor}"
#define MODEL_NR 8
#define MODEL_NX 1

static const double model_start[MODEL_NR] = {0.0, 0.0, 0.0, 0.0, 1.0, 0.05, 0.1, 0.1};
static const int model_state[1] = {0};

static void model_rhs(const double *r, const double *x, double *dx) { dx[0] = (r[2] - r[4] * x[0] - r[7] * r[3]) / r[5]; }

static void model_outputs(double *r) { r[1] = r[6] * r[0]; }

#endif
