/* The prey half of the paper's Lotka-Volterra model (eq. 22): x1' = x1 (alpha - beta x2) + x1 u1, x2 an input.
 * Real variables by value reference 1..5 (r[0..4]): x1, x2, u1, alpha, beta. */
#ifndef MODEL_H
#define MODEL_H

#define MODEL_GUID "{5b0c7e0e-1f61-4d2a-9e1f-lv-prey}"
#define MODEL_NR 5
#define MODEL_NX 1

static const double model_start[MODEL_NR] = {40.0, 40.0, 0.0, 0.25, 0.25};
static const int model_state[1] = {0};

static void model_rhs(const double *r, const double *x, double *dx) { dx[0] = x[0] * (r[3] - r[4] * r[1]) + x[0] * r[2]; }

static void model_outputs(double *r) { (void)r; }

#endif
