/* FISTA kernel for  minimise ‖Φθ − α‖₂² + μ g(θ)  (native twin of cosim/control/fista.py), and one
 * whole ℓ1 controller period around it (cosim/control/controller.py, Controller.l1).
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
 * Every floating-point operation is the one of the earlier scalar version of this kernel, in the same
 * order, so the results are the same bits (the golden runs hold at 1e-13); only where the data sit changed:
 *  - r = (2/L)(Φy − α) reads Φᵀ (N×K; in a period its rows are gathered from Gᵀ when first needed), so
 *    rows i run in the vector lanes.  Row i of a full block of four
 *    sums its even-j and odd-j products in two accumulators, a row of the last K mod 4 in one, all in
 *    increasing j, as before.  A column with y_j = 0 is skipped: a·0 = ±0 leaves a sum that starts at
 *    +0 unchanged (it can never become −0), so only finite Φ is needed (checked, else nothing skipped).
 *    θ is sparse, so y mostly is too: this product costs K·nnz(y), not K·N.
 *  - z = y − Φᵀr runs over j in the vector lanes, subtracting r_i Φ_ij row after row (i ascending).
 *  - the pair prox skips hypot for a pair with 1.5·max(|a|,|b|) ≤ √2μ/L: there ‖(a,b)‖ ≤ √2μ/L surely
 *    (√2 < 1.5 with room for hypot's last bit), so the scale is 0 either way.
 * Plain C99 (+ GCC vector extensions and AVX2 clones where available); build without -ffast-math and
 * with -ffp-contract=off: no FMA, so the rounding is the one written (the clones add no FMA either).
 *
 * The period (cosim_l1_*): draw the K sample indices from numpy's bit generator exactly as
 * Generator.permutation(n)[:K] or Generator.choice(n, K, replace=False) do (same calls to next_uint32,
 * same algorithms: Fisher–Yates with random_interval; Floyd with a hash set, then the shuffle), sort
 * them, gather Φ = U G (as Φᵀ) and α_i = w r(t_{idx_i}) − (Hx)_{idx_i}, run FISTA from θ[k−1] or 0
 * and write θ[k] in real or complex coordinates.  Everything is preallocated by the caller.
 */
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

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
    COSIM_FISTA_EPAIRS = -8,  /* groups = B ≥ 1 needs N = B·n, n odd: θ₀ plus whole pairs per block */
    COSIM_FISTA_ESAMPLES = -9, /* cosim_l1: K outside 1..n or an unknown sampler */
};

enum { COSIM_FISTA_REAL = 0, COSIM_FISTA_COMPLEX = 1 };

#if defined(__GNUC__) && defined(__x86_64__) && defined(__linux__) && !defined(__clang__)
#define HOT __attribute__((target_clones("avx2", "default")))
#else
#define HOT
#endif
#if defined(__GNUC__)
/* four doubles, any alignment; the arithmetic is element-wise IEEE, the same as scalar code */
typedef double vd4 __attribute__((vector_size(32), aligned(8), may_alias));
#define VLOAD(p) (*(const vd4 *)(p))
#define VSTORE(p, v) (*(vd4 *)(p) = (v))
#endif

/* lane[i] += col[i]·v for i < n. */
HOT static void axpy(double *restrict lane, const double *restrict col, double v, size_t n)
{
    size_t i = 0;
#ifdef VLOAD
    const vd4 vv = {v, v, v, v};
    for (; i + 4 <= n; i += 4)
        VSTORE(lane + i, VLOAD(lane + i) + VLOAD(col + i) * vv);
#endif
    for (; i < n; i++)
        lane[i] += col[i] * v;
}

/* Where Φᵀ comes from: built in full (built NULL), or column j of Φ gathered into row j of Φᵀ the first
 * time y_j ≠ 0 needs it: Φᵀ_ji = src[j·stride + idx[i]] (src = Gᵀ), built[j] marking the rows done. */
typedef struct {
    const double *src;
    const int64_t *idx;
    size_t stride;
    uint8_t *built;
} columns_t;

/* r = (2/L)(Φy − α) from Φᵀ (N×K row-major); acc holds 2K doubles (see the header for the order). */
static void scaled_residual(double *restrict PhiT, const columns_t *cols, size_t K, size_t N, int skip_zero,
                            const double *restrict alpha, double scale, const double *restrict y,
                            double *restrict r, double *restrict acc)
{
    const size_t Kq = K & ~(size_t)3;
    double *even = acc, *odd = acc + K;
    memset(acc, 0, 2 * K * sizeof(double));
    for (size_t j = 0; j < N; j++) {
        const double v = y[j];
        if (skip_zero && v == 0.0)
            continue;
        double *col = PhiT + j * K;
        if (cols->built && !cols->built[j]) {
            const double *g = cols->src + j * cols->stride;
            for (size_t i = 0; i < K; i++)
                col[i] = g[cols->idx[i]];
            cols->built[j] = 1;
        }
        axpy((j & 1) ? odd : even, col, v, Kq);
        for (size_t i = Kq; i < K; i++)
            even[i] += col[i] * v;
    }
    for (size_t i = 0; i < Kq; i++)
        r[i] = scale * ((even[i] + odd[i]) - alpha[i]);
    for (size_t i = Kq; i < K; i++)
        r[i] = scale * (even[i] - alpha[i]);
}

/* z = y − Φᵀr: row i of Φ is Phi + idx[i]·N (idx NULL: row i), its products subtracted in row order. */
HOT static void gradient_step(const double *Phi, const int64_t *idx, size_t K, size_t N,
                              const double *restrict r, const double *restrict y, double *restrict z)
{
#define ROW(i) (Phi + (idx ? (size_t)idx[i] : (i)) * N)
    memcpy(z, y, N * sizeof(double));
    size_t i = 0;
    for (; i + 4 <= K; i += 4) {
        const double *a0 = ROW(i), *a1 = ROW(i + 1), *a2 = ROW(i + 2), *a3 = ROW(i + 3);
        const double r0 = r[i], r1 = r[i + 1], r2 = r[i + 2], r3 = r[i + 3];
        size_t j = 0;
#ifdef VLOAD
        const vd4 v0 = {r0, r0, r0, r0}, v1 = {r1, r1, r1, r1}, v2 = {r2, r2, r2, r2}, v3 = {r3, r3, r3, r3};
        for (; j + 4 <= N; j += 4)
            VSTORE(z + j, VLOAD(z + j) - v0 * VLOAD(a0 + j) - v1 * VLOAD(a1 + j) - v2 * VLOAD(a2 + j)
                              - v3 * VLOAD(a3 + j));
#endif
        for (; j < N; j++)
            z[j] = z[j] - r0 * a0[j] - r1 * a1[j] - r2 * a2[j] - r3 * a3[j];
    }
    for (; i < K; i++) {
        const double *a = ROW(i);
        const double ri = r[i];
        size_t j = 0;
#ifdef VLOAD
        const vd4 v = {ri, ri, ri, ri};
        for (; j + 4 <= N; j += 4)
            VSTORE(z + j, VLOAD(z + j) - v * VLOAD(a + j));
#endif
        for (; j < N; j++)
            z[j] -= ri * a[j];
    }
#undef ROW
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
static void pair_threshold_block(double *z, size_t N, double thr)
{
    const double pair_thr = sqrt(2.0) * thr;
    z[0] = soft(z[0], thr);
    for (size_t j = 1; j + 1 < N; j += 2) {
        double scale = 0.0;
        if (!(fabs(z[j]) * 1.5 <= pair_thr && fabs(z[j + 1]) * 1.5 <= pair_thr)) {   /* else surely 0 */
            const double norm = hypot(z[j], z[j + 1]);
            if (norm != 0.0) {
                scale = 1.0 - pair_thr / norm;
                if (!(scale > 0.0))
                    scale = 0.0;
            }
        }
        z[j] *= scale;
        z[j + 1] *= scale;
    }
}

/* The complex soft threshold on each of `blocks` equal parts of z (a plan of H periods: every period its own
 * θ₀ and pairs, cosim.control.ppc); blocks = 1 is one vector. */
static void pair_threshold(double *z, size_t N, double thr, int blocks)
{
    const size_t n = N / (size_t)blocks;
    for (int b = 0; b < blocks; b++)
        pair_threshold_block(z + (size_t)b * n, n, thr);
}

/* y = next + (next − θ)·β, element-wise. */
HOT static void momentum(double *restrict y, const double *restrict next, const double *restrict theta,
                         double beta, size_t N)
{
    size_t j = 0;
#ifdef VLOAD
    const vd4 b = {beta, beta, beta, beta};
    for (; j + 4 <= N; j += 4) {
        const vd4 nx = VLOAD(next + j);
        VSTORE(y + j, nx + (nx - VLOAD(theta + j)) * b);
    }
#endif
    for (; j < N; j++)
        y[j] = next[j] + (next[j] - theta[j]) * beta;
}

/* The iteration from theta (θ₀ in, result out); work holds 2N + 3K doubles. */
static void iterate(const double *Phi, const int64_t *idx, double *PhiT, const columns_t *cols, int skip_zero, size_t K,
                    size_t N, const double *alpha, double mu, double L, int iterations, int groups,
                    double *theta_io, double *work)
{
    double *theta = theta_io, *next = work, *y = work + N, *r = work + 2 * N, *acc = work + 2 * N + K;
    const double step = 2.0 / L, thr = mu / L;
    double t = 1.0;
    memcpy(y, theta, N * sizeof(double));
    for (int it = 0; it < iterations; it++) {
        scaled_residual(PhiT, cols, K, N, skip_zero, alpha, step, y, r, acc);
        gradient_step(Phi, idx, K, N, r, y, next);
        if (groups == COSIM_FISTA_REAL)
            soft_threshold(next, N, thr);
        else
            pair_threshold(next, N, thr, groups);      /* groups ≥ 1: that many blocks of complex groups */
        const double t_next = 0.5 * (1.0 + sqrt(1.0 + 4.0 * t * t));
        const double beta = (t - 1.0) / t_next;
        momentum(y, next, theta, beta, N);
        double *swap = theta;
        theta = next;
        next = swap;
        t = t_next;
    }
    if (theta != theta_io)
        memcpy(theta_io, theta, N * sizeof(double));
}

static int check(int K, int N, double mu, double L, int iterations, int groups)
{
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
    if (groups < COSIM_FISTA_REAL || groups > N)
        return COSIM_FISTA_EGROUPS;
    if (groups >= COSIM_FISTA_COMPLEX && (N % groups != 0 || (N / groups) % 2 == 0))
        return COSIM_FISTA_EPAIRS;
    return COSIM_FISTA_OK;
}

/* `iterations` FISTA steps from theta0 (zeros if NULL); the result goes to theta_out[N].
 * Phi is K×N row-major, alpha has K entries, groups is COSIM_FISTA_REAL (0), or B ≥ 1 = COSIM_FISTA_COMPLEX
 * for B blocks of complex groups (each N/B coefficients, odd: θ₀ plus pairs).
 * work must hold K·N + 3N + 3K doubles (native.work_size) and must not overlap the other arrays;
 * theta0 may equal theta_out.  Returns COSIM_FISTA_OK or one of the negative codes above (nothing is
 * written then). */
int cosim_fista(const double *Phi, int K, int N, const double *alpha, double mu, double L, int iterations,
                const double *theta0, int groups, double *theta_out, double *work)
{
    if (!Phi || !alpha || !theta_out || !work)
        return COSIM_FISTA_ENULL;
    const int code = check(K, N, mu, L, iterations, groups);
    if (code)
        return code;
    const size_t n = (size_t)N, k = (size_t)K;
    double *theta = work, *PhiT = work + n, *rest = PhiT + k * n;
    int finite = 1;
    for (size_t i = 0; i < k; i++)
        for (size_t j = 0; j < n; j++) {
            const double v = Phi[i * n + j];
            finite &= fabs(v) <= 1.7976931348623157e308;   /* false for ±inf and NaN */
            PhiT[j * k + i] = v;
        }
    for (size_t j = 0; j < n; j++)
        theta[j] = theta0 ? theta0[j] : 0.0;
    const columns_t eager = {NULL, NULL, 0, NULL};
    iterate(Phi, NULL, PhiT, &eager, finite, k, n, alpha, mu, L, iterations, groups, theta, rest);
    memcpy(theta_out, theta, n * sizeof(double));
    return COSIM_FISTA_OK;
}

/* ---- one controller period ---------------------------------------------------------------------- */

/* numpy's bitgen_t (numpy/random/bitgen.h), the C interface of every numpy BitGenerator. */
typedef struct {
    void *state;
    uint64_t (*next_uint64)(void *st);
    uint32_t (*next_uint32)(void *st);
    double (*next_double)(void *st);
    uint64_t (*next_raw)(void *st);
} bitgen_t;

/* The controller's state; filled by cosim/control/native/__init__.py (L1Period), field for field. */
typedef struct {
    int32_t n, N, K, iterations, groups, sampler, warm, out_complex, skip_zero, gather_phi;
    double mu, L, weight;
    const double *G, *GT;   /* n×N rows of the weighted ℓ1 problem, and Gᵀ (N×n) */
    const double *hx;       /* n: H x[k], filled by the caller each period */
    const double *ref;      /* reference block: row r is r[k] at the n grid points */
    bitgen_t *bitgen;
    int64_t *idx;           /* K: i(1) < … < i(K) of this period */
    int64_t *scratch;       /* 5n + 8 */
    uint8_t *mark;          /* n */
    uint8_t *built;         /* N: the rows of Φᵀ gathered this period */
    double *Phi, *PhiT, *alpha, *theta, *work;  /* K×N (gather_phi), N×K, K, N (θ[k−1] → θ[k]), 2N + 3K */
} cosim_l1_t;

enum { SAMPLER_PERMUTATION = 0, SAMPLER_CHOICE = 1 };

static uint64_t gen_mask(uint64_t max)   /* numpy gen_mask: the smallest 2^b − 1 ≥ max */
{
    for (int shift = 1; shift <= 32; shift *= 2)
        max |= max >> shift;
    return max;
}

/* numpy random_interval: uniform on [0, max] by masked rejection on next_uint32 (max < 2³²). */
static uint64_t random_interval(bitgen_t *g, uint64_t max)
{
    if (max == 0)
        return 0;
    const uint64_t mask = gen_mask(max);
    uint64_t value;
    while ((value = (g->next_uint32(g->state) & mask)) > max)
        ;
    return value;
}

/* numpy random_bounded_uint64(g, 0, rng, 0, false) for rng < 2³² − 1: Lemire's method on next_uint32. */
static uint64_t random_bounded(bitgen_t *g, uint64_t rng)
{
    if (rng == 0)
        return 0;
    const uint32_t rng_excl = (uint32_t)rng + 1;
    uint64_t m = (uint64_t)g->next_uint32(g->state) * rng_excl;
    uint32_t leftover = (uint32_t)(m & 0xFFFFFFFFUL);
    if (leftover < rng_excl) {
        const uint32_t threshold = (UINT32_MAX - (uint32_t)rng) % rng_excl;
        while (leftover < threshold) {
            m = (uint64_t)g->next_uint32(g->state) * rng_excl;
            leftover = (uint32_t)(m & 0xFFFFFFFFUL);
        }
    }
    return m >> 32;
}

static void shuffle_int(bitgen_t *g, int64_t n, int64_t first, int64_t *data)   /* numpy _shuffle_int */
{
    for (int64_t i = n - 1; i >= first; i--) {
        const int64_t j = (int64_t)random_bounded(g, (uint64_t)i), tmp = data[j];
        data[j] = data[i];
        data[i] = tmp;
    }
}

/* The K indices of Generator.permutation(n)[:K] or Generator.choice(n, K, replace=False), sorted. */
static void draw(cosim_l1_t *c)
{
    const int64_t n = c->n, K = c->K;
    int64_t *s = c->scratch, *chosen = s;
    bitgen_t *g = c->bitgen;
    if (c->sampler == SAMPLER_PERMUTATION || (n > 10000 && K > n / 50)) {
        for (int64_t i = 0; i < n; i++)
            s[i] = i;
        if (c->sampler == SAMPLER_PERMUTATION) {   /* shuffle: Fisher–Yates with random_interval */
            for (int64_t i = n - 1; i >= 1; i--) {
                const int64_t j = (int64_t)random_interval(g, (uint64_t)i), tmp = s[j];
                s[j] = s[i];
                s[i] = tmp;
            }
        } else {                                   /* choice, large n: tail shuffle */
            shuffle_int(g, n, n - K > 1 ? n - K : 1, s);
            chosen = s + (n - K);
        }
    } else {                                       /* choice: Floyd's algorithm, then the shuffle */
        const uint64_t mask = gen_mask((uint64_t)(1.2 * (double)K));   /* hash set of mask + 1 slots */
        uint64_t *hash = (uint64_t *)(s + K);
        for (uint64_t h = 0; h <= mask; h++)
            hash[h] = UINT64_MAX;
        for (int64_t j = n - K; j < n; j++) {
            const uint64_t val = random_bounded(g, (uint64_t)j);
            uint64_t loc = val & mask;
            while (hash[loc] != UINT64_MAX && hash[loc] != val)
                loc = (loc + 1) & mask;
            if (hash[loc] == UINT64_MAX) {
                hash[loc] = val;
                s[j - n + K] = (int64_t)val;
            } else {
                loc = (uint64_t)j & mask;
                while (hash[loc] != UINT64_MAX)
                    loc = (loc + 1) & mask;
                hash[loc] = (uint64_t)j;
                s[j - n + K] = j;
            }
        }
        shuffle_int(g, K, 1, s);
    }
    memset(c->mark, 0, (size_t)n);
    for (int64_t i = 0; i < K; i++)
        c->mark[chosen[i]] = 1;
    for (int64_t i = 0, m = 0; i < n; i++)
        if (c->mark[i])
            c->idx[m++] = i;
}

/* Draw this period's samples and gather α (and Φ if gather_phi) from reference row `row`. */
int cosim_l1_sample(cosim_l1_t *c, int row)
{
    if (!c || !c->bitgen || !c->ref || !c->hx)
        return COSIM_FISTA_ENULL;
    if (c->K < 1 || c->K > c->n || (c->sampler != SAMPLER_PERMUTATION && c->sampler != SAMPLER_CHOICE))
        return COSIM_FISTA_ESAMPLES;
    draw(c);
    const size_t N = (size_t)c->N, K = (size_t)c->K, n = (size_t)c->n;
    const double *r = c->ref + (size_t)row * n;
    for (size_t i = 0; i < K; i++) {
        const size_t p = (size_t)c->idx[i];
        c->alpha[i] = c->weight * r[p] - c->hx[p];
        if (c->gather_phi)
            memcpy(c->Phi + i * N, c->G + p * N, N * sizeof(double));
    }
    memset(c->built, 0, N);   /* Φᵀ is gathered column by column as FISTA needs it */
    return COSIM_FISTA_OK;
}

/* FISTA on the gathered problem with step 1/L from θ[k−1] (warm) or 0; θ[k] stays in c->theta and goes
 * to out: N doubles (real basis) or N complex doubles, conjugate-symmetric (real_to_complex).  L ≤ 0
 * (θ acts on none of the samples): θ = 0, as the Python controller does. */
int cosim_l1_solve(cosim_l1_t *c, double L, double *out)
{
    if (!c || !out)
        return COSIM_FISTA_ENULL;
    const size_t N = (size_t)c->N, K = (size_t)c->K;
    const int act = !(L <= 0.0);   /* NaN L goes to the check, as in the Python controller */
    if (act) {
        const int code = check(c->K, c->N, c->mu, L, c->iterations, c->groups);
        if (code)
            return code;
    }
    if (!c->warm || !act)
        memset(c->theta, 0, N * sizeof(double));
    if (act) {
        const columns_t lazy = {c->GT, c->idx, (size_t)c->n, c->built};
        iterate(c->G, c->idx, c->PhiT, &lazy, c->skip_zero, K, N, c->alpha, c->mu, L, c->iterations, c->groups,
                c->theta, c->work);
    }
    const double *a = c->theta;
    if (!c->out_complex) {
        memcpy(out, a, N * sizeof(double));
        return COSIM_FISTA_OK;
    }
    /* real cos/sin → complex (cosim.model.basis.real_to_complex, the same operations) */
    const size_t M = (N - 1) / 2;
    const double inv = 1.0 / sqrt(2.0);
    out[2 * M] = a[0];
    out[2 * M + 1] = 0.0;
    for (size_t m = 1; m <= M; m++) {
        const double re = a[2 * m - 1] * inv, im = a[2 * m] * -inv;
        out[2 * (M + m)] = re;
        out[2 * (M + m) + 1] = im;
        out[2 * (M - m)] = re;
        out[2 * (M - m) + 1] = -im;
    }
    return COSIM_FISTA_OK;
}

/* One period with the constant step 1/c->L (control.step = "bound"): sample, then solve. */
int cosim_l1_period(cosim_l1_t *c, int row, double *out)
{
    const int code = cosim_l1_sample(c, row);
    return code ? code : cosim_l1_solve(c, c->L, out);
}
