/* Linear SISO plant core: parameters, derivatives and the exact zero/first-order-hold step. */
#include "plant.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

void plant_defaults(Plant *p) {
    memset(p, 0, sizeof *p);
#if NX == 2
    /* the paper's plant (s - alpha) / ((s + alpha)(s + beta)), alpha = 5, beta = 10,
     * in controllable canonical form */
    const double alpha = 5.0, beta = 10.0;
    const double A[4] = {0.0, 1.0, -alpha * beta, -alpha - beta};
    memcpy(p->A, A, sizeof A);
    p->b[1] = 1.0;
    p->c[0] = -alpha;
    p->c[1] = 1.0;
#else
    /* no paper plant of this order: a stable chain of unit lags 1/(s+1)^NX, so that
     * the defaults are well posed; users set A, b, c, d for their own plant */
    for (int i = 0; i < NX; i++) {
        p->A[i * NX + i] = -1.0;
        if (i + 1 < NX) p->A[i * NX + i + 1] = 1.0;
    }
    p->b[NX - 1] = 1.0;
    p->c[0] = 1.0;
#endif
}

VarKind plant_kind(unsigned vr) {
    if (vr == VR_TIME) return KIND_TIME;
    if (vr == VR_U) return KIND_INPUT;
    if (vr == VR_Y || (vr >= VR_X && vr < VR_A)) return KIND_CALCULATED;
    if (vr >= VR_A && vr < VR_END) return KIND_PARAMETER;
    return KIND_UNKNOWN;
}

void plant_var_name(unsigned vr, char *buf, size_t n) {
    if (vr == VR_TIME) snprintf(buf, n, "time");
    else if (vr == VR_U) snprintf(buf, n, "u");
    else if (vr == VR_Y) snprintf(buf, n, "y");
    else if (vr < VR_DX) snprintf(buf, n, "x[%u]", vr - VR_X + 1);
    else if (vr < VR_A) snprintf(buf, n, "der(x[%u])", vr - VR_DX + 1);
    else if (vr < VR_B) snprintf(buf, n, "A[%u,%u]", (vr - VR_A) / NX + 1, (vr - VR_A) % NX + 1);
    else if (vr < VR_C) snprintf(buf, n, "b[%u]", vr - VR_B + 1);
    else if (vr < VR_D) snprintf(buf, n, "c[%u]", vr - VR_C + 1);
    else if (vr == VR_D) snprintf(buf, n, "d");
    else if (vr < VR_END) snprintf(buf, n, "x0[%u]", vr - VR_X0 + 1);
    else snprintf(buf, n, "<unknown vr %u>", vr);
}

double plant_input(const Plant *p) { return p->u_base + p->du * (p->t - p->t_base); }

double plant_output(const Plant *p) {
    double y = p->d * plant_input(p);
    for (int i = 0; i < NX; i++) y += p->c[i] * p->x[i];
    return y;
}

/* ydot = c^T (A x + b u) + d udot */
double plant_output_derivative(const Plant *p) {
    double dx[NX], dy = p->d * p->du;
    plant_derivatives(p, dx);
    for (int i = 0; i < NX; i++) dy += p->c[i] * dx[i];
    return dy;
}

void plant_derivatives(const Plant *p, double dx[NX]) {
    const double u = plant_input(p);
    for (int i = 0; i < NX; i++) {
        double s = p->b[i] * u;
        for (int j = 0; j < NX; j++) s += p->A[i * NX + j] * p->x[j];
        dx[i] = s;
    }
}

double plant_get(const Plant *p, unsigned vr) {
    if (vr == VR_TIME) return p->t;
    if (vr == VR_U) return plant_input(p);
    if (vr == VR_Y) return plant_output(p);
    if (vr < VR_DX) return p->x[vr - VR_X];
    if (vr < VR_A) {
        double dx[NX];
        plant_derivatives(p, dx);
        return dx[vr - VR_DX];
    }
    if (vr < VR_B) return p->A[vr - VR_A];
    if (vr < VR_C) return p->b[vr - VR_B];
    if (vr < VR_D) return p->c[vr - VR_C];
    if (vr == VR_D) return p->d;
    return p->x0[vr - VR_X0];
}

void plant_set(Plant *p, unsigned vr, double value) {
    if (vr == VR_U) { /* a new input value restarts the interpolation at the current time */
        p->u_base = value;
        p->t_base = p->t;
    } else if (vr < VR_B) {
        p->A[vr - VR_A] = value;
        p->cache_valid = 0;
    } else if (vr < VR_C) {
        p->b[vr - VR_B] = value;
        p->cache_valid = 0;
    } else if (vr < VR_D) {
        p->c[vr - VR_C] = value;
    } else if (vr == VR_D) {
        p->d = value;
    } else if (vr < VR_END) { /* before initialisation the state follows its start value */
        p->x0[vr - VR_X0] = value;
        p->x[vr - VR_X0] = value;
    }
}

/* New slope from now on, continuing from the current input value (no jump in u). */
void plant_set_input_derivative(Plant *p, double du) {
    p->u_base = plant_input(p);
    p->t_base = p->t;
    p->du = du;
}

/* Exact step of length h with u(t) = u0 + du (t - t0):
 *   x(t0+h) = e^{Ah} x + G0 u0 + G1 du,
 * where [Phi G0 G1] are the top rows of expm([[A, b, 0], [0, 0, 1], [0, 0, 0]] h). */
void plant_step(Plant *p, double h) {
    if (!p->cache_valid || p->h_cached != h) {
        double M[NAUG * NAUG] = {0}, E[NAUG * NAUG];
        for (int i = 0; i < NX; i++) {
            for (int j = 0; j < NX; j++) M[i * NAUG + j] = p->A[i * NX + j] * h;
            M[i * NAUG + NX] = p->b[i] * h;
        }
        M[NX * NAUG + NX + 1] = h;
        plant_expm(M, E);
        for (int i = 0; i < NX; i++) {
            for (int j = 0; j < NX; j++) p->Phi[i * NX + j] = E[i * NAUG + j];
            p->G0[i] = E[i * NAUG + NX];
            p->G1[i] = E[i * NAUG + NX + 1];
        }
        p->h_cached = h;
        p->cache_valid = 1;
    }
    const double u0 = plant_input(p);
    double xn[NX];
    for (int i = 0; i < NX; i++) {
        double s = p->G0[i] * u0 + p->G1[i] * p->du;
        for (int j = 0; j < NX; j++) s += p->Phi[i * NX + j] * p->x[j];
        xn[i] = s;
    }
    memcpy(p->x, xn, sizeof xn);
    p->t += h;
}

/* ---- matrix exponential: scaling and squaring with the [13/13] Pade approximant ----
 * Higham, "The scaling and squaring method for the matrix exponential revisited",
 * SIAM J. Matrix Anal. Appl. 26(4), 2005: with ||M/2^s||_1 <= theta_13 the backward error is
 * below the unit roundoff. Only degree 13 is used: the result is cached per step size, so the
 * cheaper low-degree branches of the paper would buy nothing here. */

static void matmul(const double *X, const double *Y, double *Z) {
    const int n = NAUG;
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            double s = 0.0;
            for (int k = 0; k < n; k++) s += X[i * n + k] * Y[k * n + j];
            Z[i * n + j] = s;
        }
}

/* NAUG x NAUG helpers for plant_expm. Solve P X = Q in place (Q <- X) by Gaussian elimination with partial pivoting. */
static void solve(double *P, double *Q) {
    const int n = NAUG;
    for (int k = 0; k < n; k++) {
        int piv = k;
        for (int i = k + 1; i < n; i++)
            if (fabs(P[i * n + k]) > fabs(P[piv * n + k])) piv = i;
        if (piv != k)
            for (int j = 0; j < n; j++) {
                double t = P[k * n + j]; P[k * n + j] = P[piv * n + j]; P[piv * n + j] = t;
                t = Q[k * n + j]; Q[k * n + j] = Q[piv * n + j]; Q[piv * n + j] = t;
            }
        for (int i = k + 1; i < n; i++) {
            const double f = P[i * n + k] / P[k * n + k];
            for (int j = k; j < n; j++) P[i * n + j] -= f * P[k * n + j];
            for (int j = 0; j < n; j++) Q[i * n + j] -= f * Q[k * n + j];
        }
    }
    for (int k = n - 1; k >= 0; k--)
        for (int j = 0; j < n; j++) {
            double s = Q[k * n + j];
            for (int i = k + 1; i < n; i++) s -= P[k * n + i] * Q[i * n + j];
            Q[k * n + j] = s / P[k * n + k];
        }
}

void plant_expm(const double *M, double *E) {
    const int n = NAUG;
    static const double c[14] = {
        64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
        129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0,
        1323241920.0, 40840800.0, 960960.0, 16380.0, 182.0, 1.0};
    const double theta13 = 5.371920351148152;
    const int nn = n * n;
    double X[NAUG * NAUG], X2[NAUG * NAUG], X4[NAUG * NAUG], X6[NAUG * NAUG];
    double T[NAUG * NAUG], U[NAUG * NAUG], V[NAUG * NAUG];

    double norm = 0.0; /* 1-norm: largest absolute column sum */
    for (int j = 0; j < n; j++) {
        double s = 0.0;
        for (int i = 0; i < n; i++) s += fabs(M[i * n + j]);
        if (s > norm) norm = s;
    }
    int s = (norm > theta13) ? (int)ceil(log2(norm / theta13)) : 0;
    const double scale = ldexp(1.0, -s);
    for (int k = 0; k < nn; k++) X[k] = M[k] * scale;

    matmul(X, X, X2);
    matmul(X2, X2, X4);
    matmul(X4, X2, X6);
    /* U = X [X6 (c13 X6 + c11 X4 + c9 X2) + c7 X6 + c5 X4 + c3 X2 + c1 I]
     * V =    X6 (c12 X6 + c10 X4 + c8 X2) + c6 X6 + c4 X4 + c2 X2 + c0 I */
    for (int k = 0; k < nn; k++) T[k] = c[13] * X6[k] + c[11] * X4[k] + c[9] * X2[k];
    matmul(X6, T, U);
    for (int k = 0; k < nn; k++) U[k] += c[7] * X6[k] + c[5] * X4[k] + c[3] * X2[k];
    for (int i = 0; i < n; i++) U[i * n + i] += c[1];
    matmul(X, U, T);
    memcpy(U, T, sizeof(double) * nn);

    for (int k = 0; k < nn; k++) T[k] = c[12] * X6[k] + c[10] * X4[k] + c[8] * X2[k];
    matmul(X6, T, V);
    for (int k = 0; k < nn; k++) V[k] += c[6] * X6[k] + c[4] * X4[k] + c[2] * X2[k];
    for (int i = 0; i < n; i++) V[i * n + i] += c[0];

    /* r13 = (V - U)^{-1} (V + U) */
    for (int k = 0; k < nn; k++) {
        T[k] = V[k] - U[k];
        E[k] = V[k] + U[k];
    }
    solve(T, E);
    for (; s > 0; s--) {
        matmul(E, E, T);
        memcpy(E, T, sizeof(double) * nn);
    }
}

int plant_try_set(Plant *p, unsigned vr, double value, int parameters_fixed, char *err, size_t n) {
    char name[64];
    plant_var_name(vr, name, sizeof name);
    switch (plant_kind(vr)) {
    case KIND_UNKNOWN:
        snprintf(err, n, "unknown value reference %u", vr);
        return -1;
    case KIND_TIME:
    case KIND_CALCULATED:
        snprintf(err, n, "%s (vr %u) is computed by the FMU and cannot be set", name, vr);
        return -1;
    case KIND_PARAMETER:
        if (parameters_fixed) {
            snprintf(err, n, "parameter %s (vr %u) has variability fixed: it can only be set "
                     "before the end of initialisation", name, vr);
            return -1;
        }
        break;
    case KIND_INPUT:
        break;
    }
    if (!isfinite(value)) {
        snprintf(err, n, "value %g for %s (vr %u) is not finite", value, name, vr);
        return -1;
    }
    plant_set(p, vr, value);
    return 0;
}

/* d unknown / d known for the knowns states x[j] and input u:
 * der(x) = A x + b u, y = c^T x + d u, x = I x. */
int plant_partial(const Plant *p, unsigned unknown, unsigned known, double *value) {
    const int from_u = (known == VR_U), j = (int)known - VR_X;
    if (!from_u && (known < VR_X || known >= VR_DX)) return -1;
    if (unknown == VR_Y) *value = from_u ? p->d : p->c[j];
    else if (unknown >= VR_DX && unknown < VR_A)
        *value = from_u ? p->b[unknown - VR_DX] : p->A[(unknown - VR_DX) * NX + j];
    else if (unknown >= VR_X && unknown < VR_DX)
        *value = (!from_u && (int)(unknown - VR_X) == j) ? 1.0 : 0.0;
    else return -1;
    return 0;
}
