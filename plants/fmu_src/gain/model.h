/* A static gain y = k u: its output feeds through from its input (for algebraic loops).
 * Real variables by value reference 1..3 (r[0..2]): y, u, k. */
#ifndef MODEL_H
#define MODEL_H

#define MODEL_GUID "{77f0c2d5-9e3a-4b18-8d6f-gain}"
#define MODEL_NR 3
#define MODEL_NX 0

static const double model_start[MODEL_NR] = {0.0, 0.0, 2.0};
static const int model_state[1] = {0};

static void model_rhs(const double *r, const double *x, double *dx) { (void)r; (void)x; (void)dx; }

static void model_outputs(double *r) { r[0] = r[2] * r[1]; }

#endif
