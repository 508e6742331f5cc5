/* The predator half of the paper's Lotka-Volterra model (eq. 22): x2' = x2 (gamma x1 - delta) + x2 u2, x1 an input.
 * Real variables by value reference 1..5 (r[0..4]): x2, x1, u2, gamma, delta. */
#ifndef MODEL_H
#define MODEL_H

#define MODEL_GUID "{0d7f4b61-3c5e-4a8b-b2a4-lv-predator}"
#define MODEL_NR 5
#define MODEL_NX 1

static const double model_start[MODEL_NR] = {40.0, 40.0, 0.0, 0.008, 0.008};
static const int model_state[1] = {0};

static void model_rhs(const double *r, const double *x, double *dx) { dx[0] = x[0] * (r[3] * r[1] - r[4]) + x[0] * r[2]; }

static void model_outputs(double *r) { (void)r; }

#endif
