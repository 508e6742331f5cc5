/* A sensor with a first-order lag: T y' = u - y.
 * Real variables by value reference 1..3 (r[0..2]): y, u, T. */
#ifndef MODEL_H
#define MODEL_H

#define MODEL_GUID "{c41a9e08-2b7d-4e36-9f1c-lag-sensor}"
#define MODEL_NR 3
#define MODEL_NX 1

static const double model_start[MODEL_NR] = {0.0, 0.0, 0.05};
static const int model_state[1] = {0};

static void model_rhs(const double *r, const double *x, double *dx) { dx[0] = (r[1] - x[0]) / r[2]; }

static void model_outputs(double *r) { (void)r; }

#endif
