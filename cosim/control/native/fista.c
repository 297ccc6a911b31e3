/* FISTA kernel for  minimise ‖Φθ − α‖₂² + μ g(θ)  (native twin of cosim/control/fista.py).
 *
 * Beck & Teboulle (2009), step 1/L, with y₁ = θ₀, t₁ = 1:
 *
 *     θ_k     = prox_{g/L}( y_k − ∇f(y_k)/L ),   ∇f(y) = 2Φᵀ(Φy − α)
 *     t_{k+1} = (1 + √(1 + 4 t_k²)) / 2
 *     y_{k+1} = θ_k + ((t_k − 1)/t_{k+1}) (θ_k − θ_{k−1})
 *
 * g is μ‖θ‖₁ (groups = 0, prox = soft threshold at μ/L) or the complex-basis group norm
 * (groups = 1): μ(|θ₀| + √2 Σ_m ‖(θ_{2m−1}, θ_{2m})‖₂), whose prox soft-thresholds θ₀ at μ/L and
 * shrinks each pair's Euclidean length by √2·μ/L.  The gradient uses two matrix-vector products
 * with Φ (K·N each) rather than the N×N matrix ΦᵀΦ, which would cost N² per iteration.
 *
 * Plain C99; build without -ffast-math and with -ffp-contract=off so the rounding stays close to
 * the numpy reference (agreement to ~1e-12 relative is tested).
 */
#include <math.h>
#include <stddef.h>

/* Return codes; cosim/control/native/__init__.py maps each to a ValueError message. */
enum {
    COSIM_FISTA_OK = 0,
    COSIM_FISTA_ENULL = -1,   /* Phi, alpha, theta_out or work is NULL */
    COSIM_FISTA_EK = -2,      /* K < 1 */
    COSIM_FISTA_EN = -3,      /* N < 1 */
    COSIM_FISTA_EL = -4,      /* L not finite and > 0 */
    COSIM_FISTA_EMU = -5,     /* mu not finite and >= 0 */
    COSIM_FISTA_EITER = -6,   /* iterations < 0 */
    COSIM_FISTA_EGROUPS = -7, /* groups not 0 or 1 */
    COSIM_FISTA_EPAIRS = -8,  /* groups = 1 needs odd N: θ₀ plus whole pairs */
};

enum { COSIM_FISTA_REAL = 0, COSIM_FISTA_COMPLEX = 1 };

/* r = (2/L)(Φy − α).  Four rows at a time, each summed in two interleaved lanes (even and odd j):
 * eight independent sums hide the add latency that a single serial dot product exposes (without
 * -ffast-math the compiler may not split the sum itself). */
static void scaled_residual(const double *restrict Phi, size_t K, size_t N, const double *restrict alpha,
                            double scale, const double *restrict y, double *restrict r)
{
    const size_t even = N & ~(size_t)1;
    size_t i = 0;
    for (; i + 4 <= K; i += 4) {
        const double *a0 = Phi + i * N, *a1 = a0 + N, *a2 = a1 + N, *a3 = a2 + N;
        double s0[2] = {0.0, 0.0}, s1[2] = {0.0, 0.0}, s2[2] = {0.0, 0.0}, s3[2] = {0.0, 0.0};
        for (size_t j = 0; j < even; j += 2) {
            s0[0] += a0[j] * y[j];
            s0[1] += a0[j + 1] * y[j + 1];
            s1[0] += a1[j] * y[j];
            s1[1] += a1[j + 1] * y[j + 1];
            s2[0] += a2[j] * y[j];
            s2[1] += a2[j + 1] * y[j + 1];
            s3[0] += a3[j] * y[j];
            s3[1] += a3[j + 1] * y[j + 1];
        }
        if (even < N) {
            s0[0] += a0[even] * y[even];
            s1[0] += a1[even] * y[even];
            s2[0] += a2[even] * y[even];
            s3[0] += a3[even] * y[even];
        }
        r[i] = scale * ((s0[0] + s0[1]) - alpha[i]);
        r[i + 1] = scale * ((s1[0] + s1[1]) - alpha[i + 1]);
        r[i + 2] = scale * ((s2[0] + s2[1]) - alpha[i + 2]);
        r[i + 3] = scale * ((s3[0] + s3[1]) - alpha[i + 3]);
    }
    for (; i < K; i++) {
        const double *a = Phi + i * N;
        double s = 0.0;
        for (size_t j = 0; j < N; j++)
            s += a[j] * y[j];
        r[i] = scale * (s - alpha[i]);
    }
}

/* z = y − Φᵀr, accumulated row by row so Φ (row-major) is read contiguously and the inner loop
 * has no reduction (it vectorises without reassociation). */
static void gradient_step(const double *restrict Phi, size_t K, size_t N, const double *restrict r,
                          const double *restrict y, double *restrict z)
{
    for (size_t j = 0; j < N; j++)
        z[j] = y[j];
    size_t i = 0;
    for (; i + 4 <= K; i += 4) {
        const double *a0 = Phi + i * N, *a1 = a0 + N, *a2 = a1 + N, *a3 = a2 + N;
        const double r0 = r[i], r1 = r[i + 1], r2 = r[i + 2], r3 = r[i + 3];
        size_t j = 0;
        /* Two elements per step: -O2 vectorises only loops that need no scalar epilogue. */
        for (; j + 2 <= N; j += 2) {
            z[j] = z[j] - r0 * a0[j] - r1 * a1[j] - r2 * a2[j] - r3 * a3[j];
            z[j + 1] = z[j + 1] - r0 * a0[j + 1] - r1 * a1[j + 1] - r2 * a2[j + 1] - r3 * a3[j + 1];
        }
        if (j < N)
            z[j] = z[j] - r0 * a0[j] - r1 * a1[j] - r2 * a2[j] - r3 * a3[j];
    }
    for (; i < K; i++) {
        const double *a = Phi + i * N;
        const double ri = r[i];
        for (size_t j = 0; j < N; j++)
            z[j] -= ri * a[j];
    }
}

/* z − clip(z, −thr, thr): the soft threshold, written as in the numpy reference.  Comparisons
 * rather than fmin/fmax, which are library calls when NaN semantics must be kept. */
static double soft(double z, double thr)
{
    double c = z < -thr ? -thr : z;
    c = c > thr ? thr : c;
    return z - c;
}

/* In-place prox of thr·‖·‖₁. */
static void soft_threshold(double *z, size_t N, double thr)
{
    for (size_t j = 0; j < N; j++)
        z[j] = soft(z[j], thr);
}

/* In-place prox of thr·(|z₀| + √2 Σ_m ‖(z_{2m−1}, z_{2m})‖₂): the complex soft threshold. */
static void pair_threshold(double *z, size_t N, double thr)
{
    const double pair_thr = sqrt(2.0) * thr;
    z[0] = soft(z[0], thr);
    for (size_t j = 1; j + 1 < N; j += 2) {
        const double norm = hypot(z[j], z[j + 1]);
        double scale = 0.0;
        if (norm != 0.0) {
            scale = 1.0 - pair_thr / norm;
            if (!(scale > 0.0))
                scale = 0.0;
        }
        z[j] *= scale;
        z[j + 1] *= scale;
    }
}

/* `iterations` FISTA steps from theta0 (zeros if NULL); the result goes to theta_out[N].
 * Phi is K×N row-major, alpha has K entries, groups is COSIM_FISTA_REAL or COSIM_FISTA_COMPLEX.
 * work must hold 3N + K doubles and must not overlap the other arrays; theta0 may equal theta_out.
 * Returns COSIM_FISTA_OK or one of the negative codes above (nothing is written then). */
int cosim_fista(const double *Phi, int K, int N, const double *alpha, double mu, double L, int iterations,
                const double *theta0, int groups, double *theta_out, double *work)
{
    if (!Phi || !alpha || !theta_out || !work)
        return COSIM_FISTA_ENULL;
    if (K < 1)
        return COSIM_FISTA_EK;
    if (N < 1)
        return COSIM_FISTA_EN;
    if (!(L > 0.0) || !isfinite(L))
        return COSIM_FISTA_EL;
    if (!(mu >= 0.0) || !isfinite(mu))
        return COSIM_FISTA_EMU;
    if (iterations < 0)
        return COSIM_FISTA_EITER;
    if (groups != COSIM_FISTA_REAL && groups != COSIM_FISTA_COMPLEX)
        return COSIM_FISTA_EGROUPS;
    if (groups == COSIM_FISTA_COMPLEX && N % 2 == 0)
        return COSIM_FISTA_EPAIRS;

    const size_t n = (size_t)N, k = (size_t)K;
    double *theta = work, *next = work + n, *y = work + 2 * n, *r = work + 3 * n;
    const double step = 2.0 / L, thr = mu / L;
    double t = 1.0;

    for (size_t j = 0; j < n; j++)
        theta[j] = y[j] = theta0 ? theta0[j] : 0.0;
    for (int it = 0; it < iterations; it++) {
        scaled_residual(Phi, k, n, alpha, step, y, r);
        gradient_step(Phi, k, n, r, y, next);
        if (groups == COSIM_FISTA_REAL)
            soft_threshold(next, n, thr);
        else
            pair_threshold(next, n, thr);
        const double t_next = 0.5 * (1.0 + sqrt(1.0 + 4.0 * t * t));
        const double beta = (t - 1.0) / t_next;
        for (size_t j = 0; j < n; j++)
            y[j] = next[j] + (next[j] - theta[j]) * beta;
        double *swap = theta;
        theta = next;
        next = swap;
        t = t_next;
    }
    for (size_t j = 0; j < n; j++)
        theta_out[j] = theta[j];
    return COSIM_FISTA_OK;
}
