/*
 * Model-independent PMP-NMPC driver: multiple-shooting Newton on the TPBVP (20).
 *
 * Compiled together with the CasADi-generated model code (functions pmpm_*) and a
 * generated header pmp_config.h that fixes the sizes (NX, NU, NC, NSTEPS), the CasADi
 * work sizes, the layout of the one float64 buffer shared with Python and the codes
 * written into it (ST_* statuses, MODE_* solver modes, CAND_* candidates, REPORT_*
 * columns of the candidate report): controller.compiled generates them all from the
 * tables Python decodes with, so no code number is written here. Every input, output,
 * warm start and scratch array lives in that buffer: one call per sample, no
 * allocation, reentrant. One file, read top down: model calls, integration, Newton,
 * the candidate starts, then the steps of one sample and the entry point pmp_solve.
 *
 * Unknowns: nodes s_i = (x_i, lam_i), i = 0..N, with x_0 = x_k fixed. Interval maps
 * Phi_i are RK4 with `substeps` steps; their exact derivative is propagated along the
 * nx + 1 directions [A_i | b_i] of the condensed Newton step:
 *     ds_i = A_i dlam_0 + b_i,  A_0 = [0; I], b_0 = 0,
 *     A_{i+1} = G_i A_i,  b_{i+1} = G_i b_i + (Phi_i(s_i) - s_{i+1}),
 * and the terminal condition r(s_N) = 0 linearised gives an nx-by-nx system for dlam_0.
 * This is exactly the full multiple-shooting Newton step (no approximation), solved in
 * O(N nx^3). Backtracking on the squared residual keeps it from diverging.
 *
 * The budget. Every model call adds its weight (W_*: the instructions of its generated code,
 * from pmp_config.h) to a work counter, so a sample's work is a deterministic number. No pass
 * starts that would end past the sample's budget less a reserve for what must follow it (the
 * fine-grid check of the candidate being computed, applying the root): in work units
 * (lockstep: deterministic) and, when a wall-clock budget is set (real time), in seconds,
 * with the cost of a pass estimated at the sample's own measured speed. The search is an
 * anytime algorithm: candidates in order of expected value, each usable root kept as it
 * comes, the best one returned when the budget is spent (feasible first), else the shifted
 * previous plan.
 */
/* clock_gettime and CLOCK_MONOTONIC are POSIX, hidden by a strict -std=c99. */
#define _POSIX_C_SOURCE 199309L

#include <math.h>
#include <string.h>
#include <time.h>

#include "pmp_config.h"

typedef long long int casadi_int;
int pmpm_field_lc(const double** arg, double** res, casadi_int* iw, double* w, int mem);
int pmpm_field_jv(const double** arg, double** res, casadi_int* iw, double* w, int mem);
int pmpm_control(const double** arg, double** res, casadi_int* iw, double* w, int mem);
int pmpm_running(const double** arg, double** res, casadi_int* iw, double* w, int mem);
int pmpm_terminal(const double** arg, double** res, casadi_int* iw, double* w, int mem);
int pmpm_reference(const double** arg, double** res, casadi_int* iw, double* w, int mem);

#define NZ (2 * NX)
#define NDIR (NX + 1)
#define NODES (NSTEPS + 1)
#define SLEN (NODES * NZ)

/* The classical RK4 tableau: stage times and weights (the weights sum to 6). */
static const double RK4_C[4] = {0.0, 0.5, 0.5, 1.0};
static const double RK4_W[4] = {1.0, 2.0, 2.0, 1.0};

/* Share of a sample's budget the warm start may use before the other candidates (more
 * only while it converges fast). On 200 random paper_keepout starts (0.3 s each) of each of
 * two seeds, 0.25 / 0.35 / 0.5 / 0.65 kept the state out from 396 / 399 / 397 / 399 of 400
 * (0.65: one seed only); without a budget 399. */
#define WARM_SHARE 0.35

/* Continuation level (theta, sigma) of the problem as posed: full penalty, full Gaussian. */
static const double AS_POSED[2] = {1.0, 1.0};

typedef struct {
    double* b;                 /* the shared buffer */
    double t0, ts, tol;
    int substeps;
    casadi_int iw[PMP_SZ_IW + 1];
    double w[PMP_SZ_W + 1];
    const double* arg[PMP_SZ_ARG + 1];
    double* res[PMP_SZ_RES + 1];
    struct timespec start;
    double time_budget;        /* wall clock, s; <= 0: none */
    double work_budget;        /* model-call work units; <= 0: none */
    double ns_per_work;        /* calibrated wall time of a work unit, ns (a floor for estimates) */
    double work;               /* work units spent this sample */
    double share;              /* work units the running candidate may reach (its share of the budget) */
    double share_time;         /* the same on the wall clock, s */
    double reserve;            /* work units kept for what follows the running pass */
    double cost_fwd, cost_jv, cost_eval;  /* work of one pass: trial, with derivatives, fine-grid check */
    double cost_final;         /* work of applying a root, or of holding and checking the held plan, and the outputs */
    int out_of_time;           /* the sample's own budget stopped a pass */
    int stopped;               /* the running candidate's share stopped a pass */
    int max_halvings;
    int pass_budget;           /* forward passes allowed this sample, all candidates together */
    int budget_left;           /* of those, the ones left */
    int feasible_mode;         /* compete for a feasible root near constraints */
    int hom_steps;             /* continuation steps of homotopy and cold search */
    int eval_substeps;         /* RK4 steps per interval when competing roots are compared */
    double near;               /* warm margin below which feasible mode competes */
} Ctx;

/* ---------------------------------------------------------------- model calls */

static void field_lc(Ctx* c, double t, const double* z, const double* par, double* F, double* L, double* C) {
    c->arg[0] = &t; c->arg[1] = z; c->arg[2] = par;
    c->res[0] = F; c->res[1] = L; c->res[2] = C;
    pmpm_field_lc(c->arg, c->res, c->iw, c->w, 0);
    c->work += W_FIELD_LC;
}

static void field_jv(Ctx* c, double t, const double* z, const double* par, const double* V,
                     double* F, double* JV, double* L, double* C) {
    c->arg[0] = &t; c->arg[1] = z; c->arg[2] = par; c->arg[3] = V;
    c->res[0] = F; c->res[1] = JV; c->res[2] = L; c->res[3] = C;
    pmpm_field_jv(c->arg, c->res, c->iw, c->w, 0);
    c->work += W_FIELD_JV;
}

static void control(Ctx* c, double t, const double* z, double* u) {
    c->arg[0] = &t; c->arg[1] = z;
    c->res[0] = u;
    pmpm_control(c->arg, c->res, c->iw, c->w, 0);
    c->work += W_CONTROL;
}

static void running(Ctx* c, double t, const double* z, double* L, double* C) {
    c->arg[0] = &t; c->arg[1] = z;
    c->res[0] = L; c->res[1] = C;
    pmpm_running(c->arg, c->res, c->iw, c->w, 0);
    c->work += W_RUNNING;
}

static void terminal(Ctx* c, double t, const double* z, double* r, double* E, double* phi) {
    c->arg[0] = &t; c->arg[1] = z;
    c->res[0] = r; c->res[1] = E; c->res[2] = phi;
    pmpm_terminal(c->arg, c->res, c->iw, c->w, 0);
    c->work += W_TERMINAL;
}

static void reference(Ctx* c, double t, double* x_ref, double* u_ref) {
    c->arg[0] = &t;
    c->res[0] = x_ref; c->res[1] = u_ref;
    pmpm_reference(c->arg, c->res, c->iw, c->w, 0);
    c->work += W_REFERENCE;
}

/* ---------------------------------------------------------------- helpers */

static double elapsed(const Ctx* c) {
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    return (double)(now.tv_sec - c->start.tv_sec) + 1e-9 * (double)(now.tv_nsec - c->start.tv_nsec);
}

static double node_time(const Ctx* c, int i) { return c->t0 + c->ts * (double)i; }

static int all_finite(const double* v, int n) {
    for (int i = 0; i < n; ++i)
        if (!isfinite(v[i])) return 0;
    return 1;
}

static double max_abs(const double* v, int n) {
    double m = 0.0;
    for (int i = 0; i < n; ++i) m = fmax(m, fabs(v[i]));
    return m;
}

/*
 * May a pass of `cost` work units start? Only if, with the reserve, it ends within the
 * running candidate's share and the sample's budget, in work units and on the wall clock
 * (its time estimated at the slower of the calibrated speed and this sample's own so far).
 * Sets out_of_time when the sample's own budget, not only the share, is what stops it.
 */
static int afford(Ctx* c, double cost) {
    const double need = c->work + cost + c->reserve;
    if (c->work_budget > 0.0 && need > c->work_budget) { c->out_of_time = 1; return 0; }
    if (need > c->share) { c->stopped = 1; return 0; }
    if (c->time_budget > 0.0) {
        const double t = elapsed(c);
        const double ns = c->work > 0.0 ? fmax(c->ns_per_work, 1e9 * t / c->work) : c->ns_per_work;
        const double end = t + 1e-9 * ns * (cost + c->reserve);
        if (end > c->time_budget) { c->out_of_time = 1; return 0; }
        if (end > c->share_time) { c->stopped = 1; return 0; }
    }
    return 1;
}

/*
 * The next candidate may use `fraction` of what is left of the sample's budget (in work
 * units and on the wall clock), keeping `reserve` work units for what must follow it.
 */
static void give_share(Ctx* c, double fraction, double reserve) {
    c->reserve = reserve;
    c->stopped = 0;
    c->share = c->work_budget > 0.0 ? c->work + fraction * fmax(0.0, c->work_budget - c->work) : INFINITY;
    if (c->time_budget > 0.0) {
        const double t = elapsed(c);
        c->share_time = t + fraction * fmax(0.0, c->time_budget - t);
    } else {
        c->share_time = INFINITY;
    }
}

/* The sample or the running candidate's share is spent: no further pass of it may start. */
static int spent(const Ctx* c) { return c->out_of_time || c->stopped; }

/*
 * One RK4 interval of the field from z (in place), time t, nsub steps; integrates the
 * running cost into *J and tracks max_i C_i over the stage points in *worst.
 */
static void rk4_interval(Ctx* c, double t, double* z, const double* par, int nsub, double* J, double* worst) {
    double k[4][NZ], y[NZ], L, C[NC + 1];
    const double h = c->ts / nsub;
    for (int m = 0; m < nsub; ++m) {
        const double tm = t + h * m;
        for (int s = 0; s < 4; ++s) {
            const double a = RK4_C[s] * h;
            if (s == 0) memcpy(y, z, sizeof y);
            else for (int j = 0; j < NZ; ++j) y[j] = z[j] + a * k[s - 1][j];
            field_lc(c, tm + a, y, par, k[s], &L, C);
            *J += h / 6.0 * RK4_W[s] * L;
            for (int j = 0; j < NC; ++j) *worst = fmax(*worst, C[j]);
        }
        for (int j = 0; j < NZ; ++j) z[j] += h / 6.0 * (k[0][j] + 2.0 * k[1][j] + 2.0 * k[2][j] + k[3][j]);
    }
}

/*
 * RK4 interval with the exact derivative of the discrete map along V (NZ x NDIR,
 * col-major); also integrates the running cost into *J and tracks max_i C_i in *worst.
 */
static void rk4_interval_jv(Ctx* c, double t, double* z, double* V, const double* par, double* J, double* worst) {
    double k[4][NZ], dk[4][NZ * NDIR], y[NZ], Y[NZ * NDIR], L, C[NC + 1];
    const int nsub = c->substeps;
    const double h = c->ts / nsub;
    for (int m = 0; m < nsub; ++m) {
        const double tm = t + h * m;
        for (int s = 0; s < 4; ++s) {
            const double a = RK4_C[s] * h;
            if (s == 0) {
                field_jv(c, tm, z, par, V, k[0], dk[0], &L, C);
            } else {
                for (int j = 0; j < NZ; ++j) y[j] = z[j] + a * k[s - 1][j];
                for (int j = 0; j < NZ * NDIR; ++j) Y[j] = V[j] + a * dk[s - 1][j];
                field_jv(c, tm + a, y, par, Y, k[s], dk[s], &L, C);
            }
            *J += h / 6.0 * RK4_W[s] * L;
            for (int j = 0; j < NC; ++j) *worst = fmax(*worst, C[j]);
        }
        for (int j = 0; j < NZ; ++j)
            z[j] += h / 6.0 * (k[0][j] + 2.0 * k[1][j] + 2.0 * k[2][j] + k[3][j]);
        for (int j = 0; j < NZ * NDIR; ++j) {
            double acc = 0.0;
            for (int s = 0; s < 4; ++s) acc += RK4_W[s] * dk[s][j];
            V[j] += h / 6.0 * acc;
        }
    }
}

/* Solve the n-by-n system M x = r (col-major M, destroyed) by partial pivoting. */
static int lu_solve(double* M, double* r, int n) {
    for (int k = 0; k < n; ++k) {
        int p = k;
        for (int i = k + 1; i < n; ++i)
            if (fabs(M[i + k * n]) > fabs(M[p + k * n])) p = i;
        if (!(fabs(M[p + k * n]) > 0.0)) return 0;
        if (p != k) {
            for (int j = 0; j < n; ++j) {
                double tmp = M[k + j * n]; M[k + j * n] = M[p + j * n]; M[p + j * n] = tmp;
            }
            double tmp = r[k]; r[k] = r[p]; r[p] = tmp;
        }
        for (int i = k + 1; i < n; ++i) {
            const double l = M[i + k * n] / M[k + k * n];
            for (int j = k + 1; j < n; ++j) M[i + j * n] -= l * M[k + j * n];
            r[i] -= l * r[k];
        }
    }
    for (int k = n - 1; k >= 0; --k) {
        double acc = r[k];
        for (int j = k + 1; j < n; ++j) acc -= M[k + j * n] * r[j];
        r[k] = acc / M[k + k * n];
    }
    return all_finite(r, n);
}

/* ---------------------------------------------------------------- Newton */

typedef struct {
    double merit;      /* sum of squared defects and terminal residual */
    double resmax;     /* their max-norm */
    double cost;       /* cost on the solver grid (true penalty) */
    double margin;     /* min over the solver grid's stage points of -max_i C_i */
    double r[NX];      /* terminal residual */
    double E[NX * NZ]; /* its Jacobian, col-major */
} Pass;

/*
 * Forward pass: defects, terminal residual, cost and margin of S on the solver grid and,
 * if AB is given, the directions [A_i | b_i] (stored in AB, node-major). Without AB it
 * needs no derivatives: line-search trials use it.
 */
static int forward(Ctx* c, const double* S, const double* par, double* AB, Pass* out) {
    double z[NZ], V[NZ * NDIR], phi, L, C[NC + 1];
    double merit = 0.0, resmax = 0.0, J = 0.0, worst = -INFINITY;
    if (AB) {
        memset(AB, 0, sizeof(double) * NZ * NDIR);
        for (int j = 0; j < NX; ++j) AB[(NX + j) + j * NZ] = 1.0;  /* A_0 = [0; I], b_0 = 0 */
    }
    for (int i = 0; i < NSTEPS; ++i) {
        memcpy(z, S + i * NZ, sizeof z);
        double* next = NULL;
        if (AB) {
            memcpy(V, AB + i * NZ * NDIR, sizeof V);
            rk4_interval_jv(c, node_time(c, i), z, V, par, &J, &worst);
            next = AB + (i + 1) * NZ * NDIR;
            memcpy(next, V, sizeof V);
        } else {
            rk4_interval(c, node_time(c, i), z, par, c->substeps, &J, &worst);
        }
        for (int j = 0; j < NZ; ++j) {
            const double d = z[j] - S[(i + 1) * NZ + j];
            if (next) next[j + NX * NZ] += d;  /* b_{i+1} = G b_i + d_i */
            merit += d * d;
            resmax = fmax(resmax, fabs(d));
        }
    }
    terminal(c, node_time(c, NSTEPS), S + NSTEPS * NZ, out->r, out->E, &phi);
    running(c, node_time(c, NSTEPS), S + NSTEPS * NZ, &L, C);
    for (int j = 0; j < NC; ++j) worst = fmax(worst, C[j]);
    out->cost = isfinite(J + phi) ? J + phi : INFINITY;
    out->margin = NC > 0 ? -worst : INFINITY;
    for (int j = 0; j < NX; ++j) {
        merit += out->r[j] * out->r[j];
        resmax = fmax(resmax, fabs(out->r[j]));
    }
    out->merit = merit;
    out->resmax = resmax;
    return isfinite(merit) && (!AB || all_finite(AB + NSTEPS * NZ * NDIR, NZ * NDIR));
}

static int converged(const Ctx* c, const double* S, const Pass* p) {
    return p->resmax <= c->tol * (1.0 + max_abs(S, SLEN));
}

/*
 * May a pass of `cost` start in the running candidate? As afford(), but a candidate that is
 * converging fast (its last step cut the residual tenfold) may go past its share, up to the
 * sample's budget: it is about to finish.
 */
static int may_run(Ctx* c, double cost, int converging) {
    if (afford(c, cost)) return 1;
    if (c->out_of_time || !converging) return 0;
    c->share = INFINITY;
    c->share_time = INFINITY;
    c->stopped = 0;
    return afford(c, cost);
}

/*
 * Newton iterations on S (in place) at continuation level par. Every forward pass beyond
 * the first (each iteration's full step and each backtracking halving) spends one unit
 * of c->budget_left, and none starts that the budget cannot afford (may_run). Returns a
 * status; *iters counts Newton iterations, *final holds the residual, cost and margin of
 * the returned S.
 */
static int newton(Ctx* c, double* S, const double* par, int cap, int* iters, Pass* final) {
    double* AB = c->b + O_AB;
    double* St = c->b + O_STRIAL;
    double* dS = c->b + O_DS;
    Pass trial;
    int passes = 0, converging = 0;
    *iters = 0;
    if (!may_run(c, c->cost_jv, 0)) {
        final->resmax = INFINITY;
        final->cost = INFINITY;
        final->margin = -INFINITY;
        return ST_TIME_BUDGET;
    }
    if (!forward(c, S, par, AB, final)) {
        final->resmax = INFINITY;
        return ST_NON_FINITE;
    }
    for (;;) {
        if (converged(c, S, final)) return ST_CONVERGED;
        if (passes >= cap || c->budget_left <= 0) return ST_MAX_ITERATIONS;
        ++*iters;
        /* Condensed system (E A_N) dlam0 = -(r + E b_N). */
        const double* AN = AB + NSTEPS * NZ * NDIR;
        double M[NX * NX], rhs[NX];
        for (int i = 0; i < NX; ++i) {
            double acc = final->r[i];
            for (int k = 0; k < NZ; ++k) acc += final->E[i + k * NX] * AN[k + NX * NZ];
            rhs[i] = -acc;
            for (int j = 0; j < NX; ++j) {
                double m = 0.0;
                for (int k = 0; k < NZ; ++k) m += final->E[i + k * NX] * AN[k + j * NZ];
                M[i + j * NX] = m;
            }
        }
        if (!lu_solve(M, rhs, NX)) return ST_FAILED;
        for (int i = 0; i < NODES; ++i) {
            const double* ABi = AB + i * NZ * NDIR;
            for (int j = 0; j < NZ; ++j) {
                double acc = ABi[j + NX * NZ];
                for (int k = 0; k < NX; ++k) acc += ABi[j + k * NZ] * rhs[k];
                dS[i * NZ + j] = acc;
            }
        }
        for (int j = 0; j < NX; ++j) dS[j] = 0.0;  /* x_0 stays the measurement */
        c->work += W_NEWTON_STEP;
        double alpha = 1.0;
        int accepted = 0;
        for (int h = 0; h <= c->max_halvings && passes < cap && c->budget_left > 0; ++h, alpha *= 0.5) {
            if (!may_run(c, c->cost_fwd, converging)) return ST_TIME_BUDGET;
            for (int j = 0; j < SLEN; ++j) St[j] = S[j] + alpha * dS[j];
            ++passes;
            --c->budget_left;
            if (forward(c, St, par, NULL, &trial) && trial.merit <= (1.0 - 2e-4 * alpha) * final->merit) {
                accepted = 1;
                break;
            }
        }
        if (!accepted) return passes >= cap || c->budget_left <= 0 ? ST_MAX_ITERATIONS : ST_FAILED;
        converging = trial.resmax <= 0.1 * final->resmax;
        memcpy(S, St, sizeof(double) * SLEN);
        *final = trial;
        if (converged(c, S, final)) return ST_CONVERGED;
        /* Derivatives at the accepted point, for the next iteration. */
        if (passes >= cap || c->budget_left <= 0) return ST_MAX_ITERATIONS;
        if (!may_run(c, c->cost_jv, converging)) return ST_TIME_BUDGET;
        ++passes;
        --c->budget_left;
        if (!forward(c, S, par, AB, final)) return ST_NON_FINITE;
    }
}

/* ---------------------------------------------------------------- starts and evaluation */

/*
 * Cold start: every node at (x_k, lam) with lam = dphi/dx at x_k. Constant nodes, not a
 * forward integration: near a penalty ridge the co-state dynamics are too stiff for
 * single shooting, while multiple shooting starts fine from defects.
 */
static void cold_start(Ctx* c, double* S) {
    double z[NZ], r[NX], E[NX * NZ], phi;
    memcpy(z, c->b + O_XK, sizeof(double) * NX);
    memset(z + NX, 0, sizeof(double) * NX);
    terminal(c, node_time(c, NSTEPS), z, r, E, &phi);
    for (int j = 0; j < NX; ++j) z[NX + j] = -r[j];
    for (int i = 0; i < NODES; ++i) memcpy(S + i * NZ, z, sizeof z);
}

/* Shift a previous solution by one interval; the new last node is integrated on. */
static void shift(Ctx* c, const double* prev, double* S, const double* par) {
    memmove(S, prev + NZ, sizeof(double) * NSTEPS * NZ);
    double z[NZ], J = 0.0, worst = -INFINITY;
    memcpy(z, prev + NSTEPS * NZ, sizeof z);
    rk4_interval(c, node_time(c, NSTEPS - 1), z, par, c->substeps, &J, &worst);
    memcpy(S + NSTEPS * NZ, all_finite(z, NZ) ? z : prev + NSTEPS * NZ, sizeof z);
    memcpy(S, c->b + O_XK, sizeof(double) * NX);
}

/* Cost (true penalty) and constraint margin of S on a grid of nsub RK4 steps per interval. */
static void evaluate(Ctx* c, const double* S, const double* par, int nsub, double* cost, double* margin) {
    double z[NZ], L, C[NC + 1], r[NX], E[NX * NZ], phi;
    double J = 0.0, worst = -INFINITY;
    for (int i = 0; i < NSTEPS; ++i) {
        memcpy(z, S + i * NZ, sizeof z);
        rk4_interval(c, node_time(c, i), z, par, nsub, &J, &worst);
    }
    running(c, node_time(c, NSTEPS), S + NSTEPS * NZ, &L, C);
    for (int j = 0; j < NC; ++j) worst = fmax(worst, C[j]);
    terminal(c, node_time(c, NSTEPS), S + NSTEPS * NZ, r, E, &phi);
    *cost = isfinite(J + phi) ? J + phi : INFINITY;
    *margin = NC > 0 ? (isfinite(worst) ? -worst : -INFINITY) : INFINITY;
}

/* Acceptable iterate: converged, or out of budget with a small residual. */
static int usable(const Ctx* c, int status, const double* S, double res) {
    if (status == ST_CONVERGED) return 1;
    if (status != ST_MAX_ITERATIONS && status != ST_TIME_BUDGET) return 0;
    return isfinite(res) && res <= sqrt(c->tol) * (1.0 + max_abs(S, SLEN));
}

/*
 * One start's run this sample. ok: usable() and not a root another candidate found;
 * partial: a continuation stopped by the budget short of the problem as posed (its root
 * solves a milder penalty level); evaluated: cost and margin are on the fine grid.
 */
typedef struct {
    int status, iters, ok, tried, partial, evaluated;
    double res, cost, margin, par[2];
} Candidate;

static void run_candidate(Ctx* c, Candidate* k, double* S, double theta, double sigma, int cap) {
    Pass p;
    int it = 0;
    k->tried = 1;
    k->par[0] = theta;
    k->par[1] = sigma;
    k->status = newton(c, S, k->par, cap, &it, &p);
    k->iters += it;
    k->res = p.resmax;
    k->cost = p.cost;
    k->margin = p.margin;
    k->ok = usable(c, k->status, S, p.resmax);
}

/*
 * Continuation on one parameter (0: theta, 1: sigma) from its level in k->par to 1,
 * each step warm started from the last root. The step starts at 1/steps, halves after a
 * failed step and doubles after a good one; sigma moves quadratically in the level, so
 * the first penalty increments are small. When the budget stops it short of par = (1, 1),
 * the last root is kept as a partial one.
 */
static void continuation(Ctx* c, Candidate* k, double* S, int which, int steps) {
    double* St = c->b + O_SHOMTRY;
    double level = which == 0 ? k->par[0] : sqrt(k->par[1]);
    double delta = 1.0 / steps;
    while (k->ok && level < 1.0 && delta > 1e-3 && !spent(c) && c->budget_left > 0) {
        const double next = fmin(1.0, level + delta);
        Candidate step = *k;
        memcpy(St, S, sizeof(double) * SLEN);
        run_candidate(c, &step, St, which == 0 ? next : k->par[0], which == 1 ? next * next : k->par[1],
                      c->budget_left);
        k->iters = step.iters;
        if (step.ok) {
            memcpy(S, St, sizeof(double) * SLEN);
            *k = step;
            level = next;
            delta *= 2.0;
        } else {
            delta *= 0.5;
        }
    }
    k->partial = !(k->par[0] == 1.0 && k->par[1] == 1.0);
}

/*
 * The fine-grid check of a usable candidate: its cost and margin replaced by their values
 * on eval_substeps RK4 steps per interval (the solver grid can miss a constraint between
 * its stage points), if the budget affords it; the running candidate kept a reserve for it.
 */
static void check_candidate(Ctx* c, Candidate* k, const double* S) {
    if (!k->ok || k->evaluated || NC == 0) return;
    give_share(c, 1.0, c->cost_final);
    if (!afford(c, c->cost_eval)) return;
    evaluate(c, S, AS_POSED, c->eval_substeps, &k->cost, &k->margin);
    k->evaluated = 1;
}

/*
 * A candidate's run is over: when roots compete, or when its root is partial, it is checked
 * on the fine grid; a partial root stays usable only if that check finds its path feasible
 * (it is then a better plan than holding the last one, though not the optimum).
 */
static void finish_candidate(Ctx* c, Candidate* k, const double* S, int compete) {
    if (compete || k->partial) check_candidate(c, k, S);
    if (k->partial) k->ok = k->ok && k->evaluated && k->margin >= 0.0;
}

/* Same root: the initial co-states agree to the solver tolerance. */
static int same_root(const Ctx* c, const double* S1, const double* S2) {
    double scale = 1.0 + max_abs(S1 + NX, NX);
    for (int j = NX; j < NZ; ++j)
        if (fabs(S1[j] - S2[j]) > 1e3 * c->tol * scale) return 0;
    return 1;
}

/* Not a root that another usable candidate found already. */
static void drop_duplicate(const Ctx* c, Candidate* cand, double** cand_S, int which) {
    Candidate* k = &cand[which];
    for (int i = 0; i < NCAND && k->ok; ++i)
        if (i != which && cand[i].ok && same_root(c, cand_S[which], cand_S[i])) k->ok = 0;
}

/*
 * Feasible roots first; among feasible the cheapest (the cost is always of the problem as
 * posed, so partial and full roots compare), among infeasible the least violating.
 */
static int better(const Candidate* a, const Candidate* b) {
    const int fa = a->margin >= 0.0, fb = b->margin >= 0.0;
    if (fa != fb) return fa;
    return fa ? a->cost < b->cost : a->margin > b->margin;
}

/* Some usable candidate before index `upto` keeps every constraint (on the finest grid it was checked on). */
static int feasible_so_far(const Candidate* cand, int upto) {
    for (int i = 0; i < upto; ++i)
        if (cand[i].ok && cand[i].margin >= 0.0) return 1;
    return 0;
}

/*
 * Homotopy: the monotone penalty (no "through" root) continued to the Gaussian, from the
 * branch it tracks, O_SHOM: its last root at theta = 0, shifted (or a cold start). Where
 * theta does not enter the field (THETA_MATTERS: barrier and quadratic penalties alone),
 * there is nothing to continue: it is a third branch beside warm and alternative. When the
 * budget stops its first solve, the unfinished iterate is the branch's next start, so its
 * Newton progress carries over to the next sample.
 */
static void homotopy_candidate(Ctx* c, Candidate* cand, double** cand_S, int compete) {
    static const double MONOTONE[2] = {0.0, 1.0};
    double* S = cand_S[CAND_HOMOTOPY];
    double* Sh = c->b + O_SHOM;
    Candidate* hc = &cand[CAND_HOMOTOPY];
    if (c->b[B_HOM_VALID] != 0.0) shift(c, Sh, S, MONOTONE); else cold_start(c, S);
    run_candidate(c, hc, S, 0.0, 1.0, c->budget_left);
    const int resume = hc->status == ST_TIME_BUDGET && all_finite(S, SLEN);
    c->b[B_HOM_VALID] = hc->ok || resume ? 1.0 : 0.0;
    if (hc->ok || resume) memcpy(Sh, S, sizeof(double) * SLEN);
    if (THETA_MATTERS) continuation(c, hc, S, 0, c->hom_steps);
    else if (hc->ok) hc->par[0] = 1.0;  /* theta has no effect: the root solves the problem as posed */
    drop_duplicate(c, cand, cand_S, CAND_HOMOTOPY);
    finish_candidate(c, hc, S, compete);
}

/* Cold start, continued from no penalty to the full one. */
static void cold_candidate(Ctx* c, Candidate* cand, double** cand_S, int compete) {
    Candidate* k = &cand[CAND_COLD];
    double* S = cand_S[CAND_COLD];
    cold_start(c, S);
    run_candidate(c, k, S, 1.0, NC > 0 ? 0.0 : 1.0, c->budget_left);
    if (NC > 0) continuation(c, k, S, 1, c->hom_steps);
    drop_duplicate(c, cand, cand_S, CAND_COLD);
    finish_candidate(c, k, S, compete);
}

/* ---------------------------------------------------------------- one sample, step by step */

/*
 * Start the clock and read this sample's time and options from the buffer into the
 * context: the steps below take everything from there, and the time budget counts the
 * whole call. The first sample after a reset has no budget: its cold start and
 * continuation make the warm start of every later sample (the warm-up; a real-time
 * node runs it before the plant's clock starts).
 */
static void start_sample(Ctx* c, double* b) {
    clock_gettime(CLOCK_MONOTONIC, &c->start);
    memset(c->arg, 0, sizeof c->arg);
    memset(c->res, 0, sizeof c->res);
    c->b = b;
    c->t0 = b[B_T];
    c->ts = b[B_TS];
    c->tol = b[B_TOL];
    c->substeps = (int)b[B_SUBSTEPS];
    const int warm_up = b[B_RESET] != 0.0;
    c->time_budget = warm_up ? 0.0 : b[B_TIME_BUDGET];
    c->work_budget = warm_up ? 0.0 : b[B_WORK_BUDGET];
    c->ns_per_work = b[B_NS_PER_WORK];
    c->work = 0.0;
    c->out_of_time = 0;
    c->max_halvings = (int)b[B_MAX_HALV];
    c->pass_budget = (int)b[B_MAX_ITER];
    c->budget_left = c->pass_budget;
    c->feasible_mode = (int)b[B_MODE] == MODE_FEASIBLE;
    c->hom_steps = (int)b[B_HOM_STEPS];
    c->eval_substeps = (int)b[B_EVAL_SUBSTEPS];
    c->near = b[B_NEAR];
    c->cost_fwd = NSTEPS * c->substeps * 4.0 * W_FIELD_LC + W_TERMINAL + W_RUNNING;
    c->cost_jv = NSTEPS * c->substeps * 4.0 * W_FIELD_JV + W_TERMINAL + W_RUNNING + W_NEWTON_STEP;
    c->cost_eval = NSTEPS * c->eval_substeps * 4.0 * W_FIELD_LC + W_TERMINAL + W_RUNNING;
    c->cost_final = NODES * W_CONTROL + W_REFERENCE + W_RUNNING + c->substeps * 4.0 * W_FIELD_LC + c->cost_eval;
    give_share(c, 1.0, c->cost_final);
}

/* Python asks for a reset at a new run: no warm start may carry over from the last one. */
static void reset_warm_starts(double* b) {
    if (b[B_RESET] == 0.0) return;
    b[B_WARM_VALID] = 0.0;
    b[B_ALT_VALID] = 0.0;
    b[B_HOM_VALID] = 0.0;
    b[B_RESET] = 0.0;
}

/*
 * Warm start: the previous solution shifted by Ts. It gets half the budget (more only
 * while it converges fast) and two thirds of the passes, so that a poor warm start leaves
 * time for the other candidates.
 */
static void warm_candidate(Ctx* c, Candidate* cand, double** cand_S) {
    if (c->b[B_WARM_VALID] == 0.0) return;
    give_share(c, WARM_SHARE, c->cost_final + (c->feasible_mode ? c->cost_eval : 0.0));
    shift(c, c->b + O_SWARM, cand_S[CAND_WARM], AS_POSED);
    run_candidate(c, &cand[CAND_WARM], cand_S[CAND_WARM], 1.0, 1.0, (2 * c->pass_budget + 2) / 3);
}

/*
 * Feasible mode competes only when the warm path comes near a constraint: elsewhere the
 * roots coincide, and fast and feasible mode cost the same.
 */
static int competing(const Ctx* c, const Candidate* cand) {
    return c->feasible_mode && !(cand[CAND_WARM].ok && cand[CAND_WARM].margin > c->near);
}

/*
 * The second branch: the runner-up root of the last sample, warm started, so that a
 * cheaper or feasible root found once is tracked rather than searched for again. It
 * counts only if it is not the warm root. It gets half of what is left.
 */
static void alternative_candidate(Ctx* c, Candidate* cand, double** cand_S) {
    Candidate* k = &cand[CAND_ALTERNATIVE];
    if (c->b[B_ALT_VALID] == 0.0 || c->out_of_time || c->budget_left <= 0) return;
    give_share(c, 0.5, c->cost_final + c->cost_eval);
    shift(c, c->b + O_SALT, cand_S[CAND_ALTERNATIVE], AS_POSED);
    run_candidate(c, k, cand_S[CAND_ALTERNATIVE], 1.0, 1.0, c->budget_left);
    drop_duplicate(c, cand, cand_S, CAND_ALTERNATIVE);
    finish_candidate(c, k, cand_S[CAND_ALTERNATIVE], 1);
}

/*
 * New roots, homotopy from the monotone penalty and cold: whenever no candidate is usable
 * yet, and when competing, while no candidate so far keeps every constraint. Homotopy goes
 * first when a warm start existed (its branch is then likely near), with all of the budget
 * that is left: a cold continuation does not fit in what a warm sample leaves (on 200
 * random paper_keepout starts, it rescued none of the samples it was given half of it in).
 * Else the cold start goes first with half of the budget. The first search gets half of the
 * passes left either way, so that the second still runs if the first fails early.
 */
static void search_new_roots(Ctx* c, Candidate* cand, double** cand_S, int compete) {
    const int search = compete && !feasible_so_far(cand, CAND_HOMOTOPY);
    const int cold_first = !cand[CAND_WARM].tried;
    for (int pass = 0; pass < 2; ++pass) {
        const int cold_turn = (pass == 0) == cold_first;
        int any_ok = 0;
        for (int i = 0; i < NCAND; ++i) any_ok |= cand[i].ok;
        const int wanted = !any_ok || (search && !feasible_so_far(cand, NCAND));
        if (!wanted || c->out_of_time || c->budget_left <= 0) continue;
        const int reserve = pass == 0 ? c->budget_left / 2 : 0;
        c->budget_left -= reserve;
        give_share(c, pass == 0 && cold_first ? 0.5 : 1.0, c->cost_final + c->cost_eval);
        if (cold_turn) cold_candidate(c, cand, cand_S, compete);
        else homotopy_candidate(c, cand, cand_S, compete);
        c->budget_left += reserve;
    }
}

/* The candidate to apply, or -1 if none is usable: the best by better(). */
static int choose_root(const Candidate* cand) {
    int chosen = -1;
    for (int i = 0; i < NCAND; ++i)
        if (cand[i].ok && (chosen < 0 || better(&cand[i], &cand[chosen]))) chosen = i;
    return chosen;
}

/* Keep the best other full root as the branch to track next sample (the alternative candidate). */
static void keep_runner_up(Ctx* c, const Candidate* cand, double** cand_S, int chosen) {
    int runner_up = -1;
    for (int i = 0; i < NCAND; ++i)
        if (cand[i].ok && !cand[i].partial && i != chosen && (runner_up < 0 || better(&cand[i], &cand[runner_up])))
            runner_up = i;
    if (runner_up >= 0) memcpy(c->b + O_SALT, cand_S[runner_up], sizeof(double) * SLEN);
    c->b[B_ALT_VALID] = runner_up >= 0 ? 1.0 : 0.0;
}

/* One report row per candidate, for the message that says why a root won. */
static void write_candidate_report(double* b, const Candidate* cand) {
    for (int i = 0; i < NCAND; ++i) {
        double* row = b + B_CAND_REPORT + REPORT_FIELDS * i;
        row[REPORT_TRIED] = cand[i].tried ? 1.0 : 0.0;
        row[REPORT_USABLE] = cand[i].ok ? 1.0 : 0.0;
        row[REPORT_STATUS] = (double)cand[i].status;
        row[REPORT_COST] = cand[i].cost;
        row[REPORT_MARGIN] = cand[i].margin;
        row[REPORT_ITERATIONS] = (double)cand[i].iters;
        row[REPORT_PARTIAL] = cand[i].partial ? 1.0 : 0.0;
        row[REPORT_FINE] = cand[i].evaluated ? 1.0 : 0.0;
    }
}

/* Newton iterations of the sample, all candidates together. */
static int total_iterations(const Candidate* cand) {
    int total = 0;
    for (int i = 0; i < NCAND; ++i) total += cand[i].iters;
    return total;
}

/* What the sample reports besides the horizon solution and its inputs. */
typedef struct {
    int status, candidate, fine;
    double cost, margin;
} Outcome;

/*
 * Apply candidate `which`: its nodes become the solution and the next warm start, and
 * the predicted inputs follow from the control law at the nodes. A partial root reports
 * the status ST_PARTIAL.
 */
static Outcome apply_root(Ctx* c, const Candidate* k, const double* Sk, int which) {
    double* b = c->b;
    double* S = b + O_S;
    double* U = b + O_U;
    memcpy(S, Sk, sizeof(double) * SLEN);
    memcpy(b + O_SWARM, S, sizeof(double) * SLEN);
    b[B_WARM_VALID] = 1.0;
    b[B_RESIDUAL] = k->res;
    b[B_FALLBACK] = 0.0;
    for (int i = 0; i < NODES; ++i) control(c, node_time(c, i), S + i * NZ, U + i * NU);
    const Outcome out = {k->partial ? ST_PARTIAL : k->status, which, k->evaluated, k->cost, k->margin};
    return out;
}

/*
 * No usable root: hold the shifted previous solution and inputs (or, at the first
 * sample, the cold guess), so that the plant still gets a finite input; its path is
 * checked on the fine grid (every candidate kept a reserve for it). The status
 * says why: a non-finite warm or cold iterate, the budget, else plain fallback.
 */
static Outcome hold(Ctx* c, const Candidate* cand) {
    double* b = c->b;
    double* S = b + O_S;
    double* U = b + O_U;
    Outcome out = {ST_FALLBACK, CAND_HOLD, 0, NAN, NAN};
    if ((cand[CAND_WARM].tried && cand[CAND_WARM].status == ST_NON_FINITE) ||
        (cand[CAND_COLD].tried && cand[CAND_COLD].status == ST_NON_FINITE)) out.status = ST_NON_FINITE;
    if (c->out_of_time) out.status = ST_TIME_BUDGET;
    b[B_FALLBACK] = 1.0;
    b[B_RESIDUAL] = NAN;
    if (b[B_WARM_VALID] != 0.0) {
        shift(c, b + O_SWARM, S, AS_POSED);
        double* Up = b + O_UPREV;
        memmove(U, Up + NU, sizeof(double) * NSTEPS * NU);
        memcpy(U + NSTEPS * NU, Up + NSTEPS * NU, sizeof(double) * NU);
    } else {
        cold_start(c, S);
        for (int i = 0; i < NODES; ++i) control(c, node_time(c, i), S + i * NZ, U + i * NU);
    }
    if (!all_finite(U, NODES * NU)) {
        /* Last resort: the input reference, which is finite by construction. */
        double xr[NX], ur[NU];
        reference(c, c->t0, xr, ur);
        for (int i = 0; i < NODES; ++i) memcpy(U + i * NU, ur, sizeof ur);
    }
    /* The next warm start: the warm run's iterate where the budget stopped it (its Newton
     * progress carries over, and the held plan's shift could lead to another root), else
     * the held plan. */
    const double* Sw = c->b + O_SCAND + CAND_WARM * SLEN;
    const int resume = cand[CAND_WARM].tried && cand[CAND_WARM].status == ST_TIME_BUDGET && all_finite(Sw, SLEN);
    memcpy(b + O_SWARM, resume ? Sw : S, sizeof(double) * SLEN);
    b[B_WARM_VALID] = all_finite(b + O_SWARM, SLEN) ? 1.0 : 0.0;
    give_share(c, 1.0, W_REFERENCE + W_RUNNING);
    if (NC == 0) {
        out.margin = INFINITY;
    } else if (afford(c, c->cost_eval)) {
        evaluate(c, S, AS_POSED, c->eval_substeps, &out.cost, &out.margin);
        out.fine = 1;
    }
    return out;
}

/*
 * The sample's outputs: the control to hold (and the inputs kept for a later hold), the
 * reference and constraint values at the measurement for the log, the outcome, its plan's
 * margin (B_PRED_MARGIN, on the fine grid where B_PRED_FINE says so, else on the solver
 * grid's stage points) and the counters; the solve time last, so that it covers the call.
 */
static void write_sample_outputs(Ctx* c, const Outcome* out, int iterations) {
    double* b = c->b;
    double* U = b + O_U;
    memcpy(b + O_UPREV, U, sizeof(double) * NODES * NU);
    memcpy(b + O_U0, U, sizeof(double) * NU);
    double ur[NU], L, z[NZ], Ck[NC + 1];
    reference(c, c->t0, b + O_XREF, ur);
    memcpy(z, b + O_XK, sizeof(double) * NX);
    memset(z + NX, 0, sizeof(double) * NX);
    running(c, c->t0, z, &L, Ck);
    memcpy(b + O_CK, Ck, sizeof(double) * NC);
    b[B_STATUS] = (double)out->status;
    b[B_ITER] = (double)iterations;
    b[B_COST] = out->cost;
    b[B_PRED_MARGIN] = out->margin;
    b[B_PRED_FINE] = out->fine ? 1.0 : 0.0;
    b[B_CANDIDATE] = (double)out->candidate;
    b[B_WORK] = c->work;
    b[B_SOLVE_NS] = 1e9 * elapsed(c);
}

/* ---------------------------------------------------------------- entry points */

/*
 * Solve one sample. Reads B_T, O_XK and the options from the buffer; writes the status,
 * counters, control, nodes, predicted inputs, the candidate report and the plan's margin;
 * keeps the warm starts in the buffer.
 */
void pmp_solve(double* b) {
    Ctx c;
    start_sample(&c, b);
    reset_warm_starts(b);
    double* cand_S[NCAND];
    for (int i = 0; i < NCAND; ++i) cand_S[i] = b + O_SCAND + i * SLEN;
    Candidate cand[NCAND];
    memset(cand, 0, sizeof cand);

    warm_candidate(&c, cand, cand_S);
    const int compete = competing(&c, cand);
    if (compete) {
        finish_candidate(&c, &cand[CAND_WARM], cand_S[CAND_WARM], 1);
        alternative_candidate(&c, cand, cand_S);
    }
    search_new_roots(&c, cand, cand_S, compete);

    const int chosen = choose_root(cand);
    keep_runner_up(&c, cand, cand_S, chosen);
    write_candidate_report(b, cand);
    give_share(&c, 1.0, 0.0);
    const Outcome out = chosen >= 0 ? apply_root(&c, &cand[chosen], cand_S[chosen], chosen) : hold(&c, cand);
    write_sample_outputs(&c, &out, total_iterations(cand));
}

/*
 * The applied plan (O_S) checked on the fine grid, off the critical path: its constraint
 * margin, written to B_CHECK_MARGIN. Changes neither the control nor the warm starts.
 */
void pmp_check_plan(double* b) {
    Ctx c;
    start_sample(&c, b);
    double cost, margin = INFINITY;
    if (NC > 0) evaluate(&c, b + O_S, AS_POSED, c.eval_substeps, &cost, &margin);
    b[B_CHECK_MARGIN] = margin;
}
