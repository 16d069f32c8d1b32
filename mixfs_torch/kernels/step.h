/* The body of the compiled kernels, included by kernels.c once per floating type: REAL is
 * double or float, NAME(f) the function's exported name (f_f64 or f_f32).
 *
 * Every array is contiguous, in the layout of the torch tensors it comes from (the run first:
 * theta [R, A, K], F [R, A, K, K], ...). A run whose `active` flag is 0 is skipped: it costs
 * nothing, and nothing of it changes. Each function is the twin of a torch method, named in
 * its comment; the torch method is the definition. */

/* --- NGnet features (features.NGnet.forward) ------------------------------------------------ */

/* The log-density of unit k is a sum over the monomials (x_d x_e, x_d, 1) of x [D] times the
 * run's coefficients coef [M, K] (monomial-major), M = D*D + D + 1. A monomial whose
 * coefficient is 0 at every unit adds exactly nothing to any sum (fma(m, 0, s) is s for every
 * finite m and every partial sum, which is never -0), so only the others are summed, in the
 * same order: for axis-aligned covariances, D*D - D of the products drop out (2D + 1 terms
 * are left of D*D + D + 1). used [M] out: their indices; returns their count. */
static i64 NAME(used_monomials)(const REAL *coef, i64 D, i64 K, i64 *used)
{
    i64 U = 0;
    for (i64 m = 0; m < D * D + D + 1; m++) {
        i64 k = 0;
        while (k < K && coef[m * K + k] == 0)
            k++;
        if (k < K)
            used[U++] = m;
    }
    return U;
}

/* The used monomials of x [D]: out[u] for monomial used[u]. */
static void NAME(monomials)(const REAL *x, i64 D, const i64 *used, i64 U, REAL *out)
{
    for (i64 u = 0; u < U; u++) {
        i64 m = used[u];
        out[u] = m < D * D ? x[m / D] * x[m % D] : (m < D * D + D ? x[m - D * D] : 1);
    }
}

/* POINTS states at once (the rows of a transition matrix): out[b * stride + k] = the
 * log-density of unit k at state b, sum_u mono[b * U + u] coef[used[u], k] in the order of u.
 * Inlined with a constant U (logits_block, below), the sums over u and b unroll: each
 * coefficient is read once for all the states, and their partial sums stay in registers. */
#define POINTS 8
static inline __attribute__((always_inline)) void NAME(logits_block_u)(
    const REAL *coef, const i64 *used, i64 U, i64 K, const REAL *mono, REAL *out, i64 stride)
{
#pragma omp simd
    for (i64 k = 0; k < K; k++) {
        REAL acc[POINTS];
        for (i64 b = 0; b < POINTS; b++)
            acc[b] = 0;
#pragma GCC unroll 16
        for (i64 u = 0; u < U; u++) {
            const REAL c = coef[used[u] * K + k];
#pragma GCC unroll 8
            for (i64 b = 0; b < POINTS; b++)
                acc[b] = MADD(mono[b * U + u], c, acc[b]);
        }
        for (i64 b = 0; b < POINTS; b++)
            out[b * stride + k] = acc[b];
    }
}

/* One state's log-densities out [K]: the same sums. */
static inline __attribute__((always_inline)) void NAME(logits_u)(
    const REAL *coef, const i64 *used, i64 U, i64 K, const REAL *mono, REAL *out)
{
#pragma omp simd
    for (i64 k = 0; k < K; k++) {
        REAL logit = 0;
#pragma GCC unroll 16
        for (i64 u = 0; u < U; u++)
            logit = MADD(mono[u], coef[used[u] * K + k], logit);
        out[k] = logit;
    }
}

/* Each count of used monomials that occurs in a grid's basis, compiled with the count
 * constant: axis-aligned covariances in D = 1 to 6 (2D + 1) and full ones in 2-D (7); any
 * other count runs the same loops with it variable. */
#define WITH_CONSTANT_COUNT(U, call)                                                           \
    switch (U) {                                                                               \
    case 3: call(3); break;                                                                    \
    case 5: call(5); break;                                                                    \
    case 7: call(7); break;                                                                    \
    case 9: call(9); break;                                                                    \
    case 11: call(11); break;                                                                  \
    case 13: call(13); break;                                                                  \
    default: call(U);                                                                          \
    }

static void NAME(logits_block)(const REAL *coef, const i64 *used, i64 U, i64 K,
                               const REAL *mono, REAL *out, i64 stride)
{
#define BLOCK(n) NAME(logits_block_u)(coef, used, n, K, mono, out, stride)
    WITH_CONSTANT_COUNT(U, BLOCK)
#undef BLOCK
}

static void NAME(logits)(const REAL *coef, const i64 *used, i64 U, i64 K, const REAL *mono,
                         REAL *out)
{
#define ONE(n) NAME(logits_u)(coef, used, n, K, mono, out)
    WITH_CONSTANT_COUNT(U, ONE)
#undef ONE
}

/* exp(z) for z = out[k] - top at n units, 0 for a unit more than -floor below the largest
 * (NGnet.forward). Inlined with n constant for a whole chunk (exp_shifted, below). */
static inline __attribute__((always_inline)) void NAME(exp_chunk)(REAL *out, i64 n, REAL top,
                                                                  REAL floor_, REAL exp_floor)
{
#pragma omp simd
    for (i64 k = 0; k < n; k++) {
        REAL z = out[k] - top;
        REAL g = (REAL)exp_below_zero((double)(z < floor_ ? floor_ : z));
        g = g > exp_floor ? g : 0; /* two selects (not one with ||): the loop vectorizes */
        out[k] = z < floor_ ? 0 : g;
    }
}

/* The log-densities out [K] into exp(out[k] - top), top their largest, 0 for a unit more than
 * -floor below it; the sum is left to the caller (normalise's, in the order of k). A chunk of
 * EXP_CHUNK units that all lie below the floor, as the far units of a fine grid do (a third of
 * the maze's 24 x 24), is set to 0 without its exps: the values that its exps would give. */
#define EXP_CHUNK 8
static void NAME(exp_shifted)(REAL *out, i64 K, REAL floor_, REAL exp_floor)
{
    REAL top = -INFINITY;
#pragma omp simd reduction(max : top)
    for (i64 k = 0; k < K; k++)
        top = out[k] > top ? out[k] : top;
    i64 k0 = 0;
    for (; k0 + EXP_CHUNK <= K; k0 += EXP_CHUNK) {
        REAL *chunk = out + k0;
        i64 far = 1;
        for (i64 k = 0; k < EXP_CHUNK; k++)
            far &= chunk[k] - top < floor_;
        if (far)
            for (i64 k = 0; k < EXP_CHUNK; k++)
                chunk[k] = 0;
        else
            NAME(exp_chunk)(chunk, EXP_CHUNK, top, floor_, exp_floor);
    }
    NAME(exp_chunk)(out + k0, K - k0, top, floor_, exp_floor);
}

/* out [K] divided by its sum: one division, then out[k] * (1 / total), within an ulp of
 * out[k] / total. */
static void NAME(scale)(REAL *out, i64 K, REAL total)
{
    REAL scale = 1 / total;
#pragma omp simd
    for (i64 k = 0; k < K; k++)
        out[k] *= scale;
}

/* The log-densities out [K] into the features, in place: the softmax. The sum runs in the
 * order of k, so that the features do not depend on the machine's vector width. */
static void NAME(normalise)(REAL *out, i64 K, REAL floor_, REAL exp_floor)
{
    NAME(exp_shifted)(out, K, floor_, exp_floor);
    REAL total = 0;
    for (i64 k = 0; k < K; k++)
        total += out[k];
    NAME(scale)(out, K, total);
}

/* The features of one state x [D] of one run: out [K], the coefficients' used monomials
 * given (used_monomials). */
static void NAME(features_one)(const REAL *coef, const i64 *used, i64 U, i64 D, i64 K,
                               const REAL *x, REAL *out, REAL floor_, REAL exp_floor)
{
    REAL mono[U > 0 ? U : 1];
    NAME(monomials)(x, D, used, U, mono);
    NAME(logits)(coef, used, U, K, mono, out);
    NAME(normalise)(out, K, floor_, exp_floor);
}

/* The log-densities of n <= POINTS states, rows [n, K], into exp_shifted's values, and each
 * row's sum into total [n]: in the order of k, as normalise sums, the rows' sums side by side
 * so that none waits on one addition at a time. Inlined with n constant for a whole block. */
static inline __attribute__((always_inline)) void NAME(exp_sums)(
    REAL *rows, i64 n, i64 K, REAL floor_, REAL exp_floor, REAL *total)
{
    for (i64 b = 0; b < n; b++) {
        NAME(exp_shifted)(rows + b * K, K, floor_, exp_floor);
        total[b] = 0;
    }
    for (i64 k = 0; k < K; k++)
        for (i64 b = 0; b < n; b++)
            total[b] += rows[b * K + k];
}

/* The features of POINTS states x [POINTS, D] of one run: out [POINTS, K], each as
 * features_one gives it (the same sums in the same order), the coefficients read once for
 * all the states and the states' sums side by side. */
static void NAME(features_block)(const REAL *coef, const i64 *used, i64 U, i64 D, i64 K,
                                 const REAL *x, REAL *out, REAL floor_, REAL exp_floor)
{
    REAL mono[POINTS * (U > 0 ? U : 1)], total[POINTS];
    for (i64 b = 0; b < POINTS; b++)
        NAME(monomials)(x + b * D, D, used, U, mono + b * U);
    NAME(logits_block)(coef, used, U, K, mono, out, K);
    NAME(exp_sums)(out, POINTS, K, floor_, exp_floor, total);
    for (i64 b = 0; b < POINTS; b++)
        NAME(scale)(out + b * K, K, total[b]);
}

/* NGnet.forward for N states per run: x [R, N, D] -> out [R, N, K], POINTS states at a time
 * (features_block) and the rest one by one. */
EXPORT void NAME(features)(i64 R, i64 N, i64 D, i64 K, const REAL *coef, const REAL *x,
                           REAL *out, double floor_, double exp_floor, i64 threads)
{
    i64 M = D * D + D + 1;
    PARALLEL_RUNS(threads)
    for (i64 r = 0; r < R; r++) {
        i64 used[M], U = NAME(used_monomials)(coef + r * M * K, D, K, used), n = 0;
        for (; n + POINTS <= N; n += POINTS)
            NAME(features_block)(coef + r * M * K, used, U, D, K, x + (r * N + n) * D,
                                 out + (r * N + n) * K, (REAL)floor_, (REAL)exp_floor);
        for (; n < N; n++)
            NAME(features_one)(coef + r * M * K, used, U, D, K, x + (r * N + n) * D,
                               out + (r * N + n) * K, (REAL)floor_, (REAL)exp_floor);
    }
}

static inline REAL NAME(dot)(const REAL *a, const REAL *b, i64 n)
{
    REAL s = 0;
#pragma omp simd reduction(+ : s)
    for (i64 k = 0; k < n; k++)
        s = MADD(a[k], b[k], s);
    return s;
}

/* The dots of n <= DOT_ROWS rows of M [., K] (row stride K) with b [K] into out [n]: each
 * summed as dot sums it (its own reduction, in the same lanes and order, so to the same bits),
 * the rows' sums side by side, so that the additions of one row do not wait on one another
 * (n < DOT_ROWS: the last row's sum is made again in the chains left over, and dropped). */
#define DOT_ROWS 4
static inline void NAME(dot_rows)(const REAL *M, const REAL *b, i64 K, i64 n, REAL *out)
{
    const REAL *m0 = M, *m1 = M + (n > 1) * K, *m2 = M + (n > 2 ? 2 : n - 1) * K;
    const REAL *m3 = M + (n - 1) * K;
    REAL s0 = 0, s1 = 0, s2 = 0, s3 = 0;
#pragma omp simd reduction(+ : s0, s1, s2, s3)
    for (i64 k = 0; k < K; k++) {
        s0 = MADD(m0[k], b[k], s0);
        s1 = MADD(m1[k], b[k], s1);
        s2 = MADD(m2[k], b[k], s2);
        s3 = MADD(m3[k], b[k], s3);
    }
    const REAL sums[DOT_ROWS] = {s0, s1, s2, s3};
    for (i64 t = 0; t < n; t++)
        out[t] = sums[t];
}

/* Rows t < n <= DOT_ROWS of M [., K] += e[t] * b, the rows side by side in one pass. */
static inline void NAME(add_rows)(REAL *M, const REAL *e, const REAL *b, i64 K, i64 n)
{
    if (n == DOT_ROWS) {
        REAL *m0 = M, *m1 = M + K, *m2 = M + 2 * K, *m3 = M + 3 * K;
        const REAL e0 = e[0], e1 = e[1], e2 = e[2], e3 = e[3];
#pragma omp simd
        for (i64 k = 0; k < K; k++) {
            m0[k] += e0 * b[k];
            m1[k] += e1 * b[k];
            m2[k] += e2 * b[k];
            m3[k] += e3 * b[k];
        }
        return;
    }
    for (i64 t = 0; t < n; t++) {
        REAL *row = M + t * K;
#pragma omp simd
        for (i64 k = 0; k < K; k++)
            row[k] += e[t] * b[k];
    }
}

/* out[j] = dot(M + j K, b, K) for the n rows j of M from j0 on (n <= DOT_ROWS). */
static inline void NAME(dots)(const REAL *M, const REAL *b, i64 K, i64 j0, i64 n, REAL *out)
{
    if (n > 1)
        NAME(dot_rows)(M + j0 * K, b, K, n, out);
    else
        out[0] = NAME(dot)(M + j0 * K, b, K);
}

/* The model updates' blocks: UPDATE_ROWS rows of M, their dots with b (fit_rows) and then
 * their steps (step_rows), eight chains side by side where the block is whole (fewer rows: by
 * dots and add_rows). Each row's sum and step are dot's and add_rows' to the bit. */
#define UPDATE_ROWS 8
static inline void NAME(fit_rows)(const REAL *M, const REAL *b, i64 K, i64 j0, i64 n,
                                  REAL *out)
{
    if (n < UPDATE_ROWS) {
        for (i64 t0 = 0; t0 < n; t0 += DOT_ROWS)
            NAME(dots)(M, b, K, j0 + t0, n - t0 < DOT_ROWS ? n - t0 : DOT_ROWS, out + t0);
        return;
    }
    const REAL *m = M + j0 * K;
    REAL s0 = 0, s1 = 0, s2 = 0, s3 = 0, s4 = 0, s5 = 0, s6 = 0, s7 = 0;
#pragma omp simd reduction(+ : s0, s1, s2, s3, s4, s5, s6, s7)
    for (i64 k = 0; k < K; k++) {
        s0 = MADD(m[k], b[k], s0);
        s1 = MADD(m[K + k], b[k], s1);
        s2 = MADD(m[2 * K + k], b[k], s2);
        s3 = MADD(m[3 * K + k], b[k], s3);
        s4 = MADD(m[4 * K + k], b[k], s4);
        s5 = MADD(m[5 * K + k], b[k], s5);
        s6 = MADD(m[6 * K + k], b[k], s6);
        s7 = MADD(m[7 * K + k], b[k], s7);
    }
    out[0] = s0, out[1] = s1, out[2] = s2, out[3] = s3;
    out[4] = s4, out[5] = s5, out[6] = s6, out[7] = s7;
}

static inline void NAME(step_rows)(REAL *M, const REAL *e, const REAL *b, i64 K, i64 n)
{
    if (n < UPDATE_ROWS) {
        for (i64 t0 = 0; t0 < n; t0 += DOT_ROWS)
            NAME(add_rows)(M + t0 * K, e + t0, b, K, n - t0 < DOT_ROWS ? n - t0 : DOT_ROWS);
        return;
    }
#pragma omp simd
    for (i64 k = 0; k < K; k++) {
#pragma GCC unroll 8
        for (i64 t = 0; t < UPDATE_ROWS; t++)
            M[t * K + k] += e[t] * b[k];
    }
}

/* --- Q(0) (agent.q.LinearQ) ----------------------------------------------------------------- */

/* LinearQ.act: Boltzmann actions by inverse-CDF sampling from u [R]. */
EXPORT void NAME(act)(i64 R, i64 A, i64 K, const REAL *theta, const REAL *phi, const REAL *u,
                      double tau, i64 *action)
{
    for (i64 r = 0; r < R; r++) {
        REAL q[A], top;
        for (i64 a = 0; a < A; a++)
            q[a] = NAME(dot)(theta + (r * A + a) * K, phi + r * K, K) / (REAL)tau;
        top = q[0];
        for (i64 a = 1; a < A; a++)
            top = q[a] > top ? q[a] : top;
        REAL total = 0;
        for (i64 a = 0; a < A; a++) {
            q[a] = (REAL)exp((double)(q[a] - top));
            total += q[a];
        }
        REAL cumulative = 0;
        i64 below = 0;
        for (i64 a = 0; a < A; a++) {
            cumulative += q[a] / total;
            below += cumulative <= u[r];
        }
        action[r] = below < A - 1 ? below : A - 1;
    }
}

/* LinearQ.update: one Q(0) step; delta [R] out (0 for a run that waits). */
EXPORT void NAME(q_update)(i64 R, i64 A, i64 K, REAL *theta, const REAL *phi,
                           const i64 *action, const REAL *reward, const REAL *phi_next,
                           const u8 *active, double alpha, double gamma, REAL *delta)
{
    for (i64 r = 0; r < R; r++) {
        if (!active[r]) {
            delta[r] = 0;
            continue;
        }
        REAL *th = theta + r * A * K, next = 0;
        for (i64 a = 0; a < A; a++) {
            REAL v = NAME(dot)(th + a * K, phi_next + r * K, K);
            next = (a == 0 || v > next) ? v : next;
        }
        REAL *row = th + action[r] * K;
        const REAL *p = phi + r * K;
        REAL dr = reward[r] + (REAL)gamma * next - NAME(dot)(row, p, K);
        REAL step = (REAL)alpha * dr;
#pragma omp simd
        for (i64 k = 0; k < K; k++)
            row[k] += step * p[k];
        delta[r] = dr;
    }
}

/* --- the reward model (models.reward.RewardModel.update) ------------------------------------ */

EXPORT void NAME(reward_update)(i64 R, i64 A, i64 K, REAL *b, const REAL *phi,
                                const i64 *action, const REAL *reward, const u8 *active,
                                double alpha)
{
    for (i64 r = 0; r < R; r++) {
        if (!active[r])
            continue;
        REAL *row = b + (r * A + action[r]) * K;
        const REAL *p = phi + r * K;
        REAL error = (reward[r] - NAME(dot)(row, p, K)) * (REAL)alpha;
#pragma omp simd
        for (i64 k = 0; k < K; k++)
            row[k] += error * p[k];
    }
}

/* --- the dynamics models -------------------------------------------------------------------- */

/* `M [K, K] += u v^T`, row by row. */
static void NAME(add_outer)(REAL *M, const REAL *u, const REAL *v, i64 K)
{
    for (i64 j = 0; j < K; j++) {
        const REAL uj = u[j];
        REAL *row = M + j * K;
#pragma omp simd
        for (i64 k = 0; k < K; k++)
            row[k] += uj * v[k];
    }
}

/* SimpleDynamics.update: F_a += alpha (phi' - F_a phi) phi^T; Ft (unconstrained) follows. */
EXPORT void NAME(simple_update)(i64 R, i64 A, i64 K, REAL *F, REAL *Ft, const REAL *phi,
                                const i64 *action, const REAL *phi_next, const u8 *active,
                                double alpha, u8 *stale, REAL *feature_sq, i64 threads)
{
    PARALLEL_RUNS(threads)
    for (i64 r = 0; r < R; r++) {
        if (!active[r]) {
            feature_sq[r] = 0;
            continue;
        }
        i64 pair = r * A + action[r];
        REAL *Fa = F + pair * K * K, error[K], sq = 0;
        const REAL *p = phi + r * K, *target = phi_next + r * K;
        /* row j's error needs only row j: rows updated in cache, UPDATE_ROWS at a time */
        for (i64 j0 = 0; j0 < K; j0 += UPDATE_ROWS) {
            const i64 n = K - j0 < UPDATE_ROWS ? K - j0 : UPDATE_ROWS;
            REAL fit[UPDATE_ROWS];
            NAME(fit_rows)(Fa, p, K, j0, n, fit);
            for (i64 t = 0; t < n; t++) {
                const i64 j = j0 + t;
                REAL residual = target[j] - fit[t];
                sq += residual * residual;
                error[j] = residual * (REAL)alpha;
            }
            NAME(step_rows)(Fa + j0 * K, error + j0, p, K, n);
        }
        if (Ft)
            NAME(add_outer)(Ft + pair * K * K, p, error, K);
        stale[pair] = 1;
        feature_sq[r] = sq;
    }
}

/* The state-space part of MixFS (MixFS._next_state; MixFS3's with Am):
 * x~' = x + A_a x + W_a phi + d_a, in that order, for a point x [D] with features phi [K]
 * (Wa [D, K]: column stride K) or, for the transition matrix (W_col >= 0), phi = e_i:
 * W_a[:, i] is read at column W_col. */
static void NAME(next_state)(const REAL *x, const REAL *phi, const REAL *Wa, const REAL *da,
                             const REAL *Aa, i64 D, i64 K, i64 W_col, REAL *out)
{
    for (i64 e = 0; e < D; e++) {
        REAL v = x[e];
        if (Aa)
            v = v + NAME(dot)(Aa + e * D, x, D);
        v = v + (W_col >= 0 ? Wa[e * K + W_col] : NAME(dot)(Wa + e * K, phi, K));
        out[e] = v + da[e];
    }
}

/* MixFS.update by the two-step rule (Alg. 2), MixFS3's with Am (its step a_rate alpha).
 * feature_sq [R] and state [R] (|x' - x~'|) out, 0 for a run that waits. */
EXPORT void NAME(mixfs_update)(i64 R, i64 A, i64 K, i64 D, REAL *dF, REAL *W, REAL *d,
                               REAL *Am, double a_rate, const REAL *coef, const REAL *x,
                               const REAL *phi, const i64 *action, const REAL *x_next,
                               const REAL *phi_next, const u8 *active, double alpha,
                               u8 *stale, REAL *feature_sq, REAL *state, double floor_,
                               double exp_floor, i64 threads)
{
    i64 M = D * D + D + 1;
    PARALLEL_RUNS(threads)
    for (i64 r = 0; r < R; r++) {
        if (!active[r]) {
            feature_sq[r] = state[r] = 0;
            continue;
        }
        i64 pair = r * A + action[r];
        REAL *dFa = dF + pair * K * K, *Wa = W + pair * D * K, *da = d + pair * D;
        REAL *Aa = Am ? Am + pair * D * D : 0;
        const REAL *xr = x + r * D, *p = phi + r * K, *target = phi_next + r * K;
        REAL x_pred[D], phi_pred[K], state_error[D], sq = 0, state_sq = 0;
        i64 used[M], U = NAME(used_monomials)(coef + r * M * K, D, K, used);
        NAME(next_state)(xr, p, Wa, da, Aa, D, K, -1, x_pred);                 /* line 1 */
        NAME(features_one)(coef + r * M * K, used, U, D, K, x_pred, phi_pred, (REAL)floor_,
                           (REAL)exp_floor);
        /* lines 2 and 5, row by row: row j's error needs only row j, so each row of dF_a is
         * read once and updated while it is in cache, UPDATE_ROWS rows at a time */
        for (i64 j0 = 0; j0 < K; j0 += UPDATE_ROWS) {
            const i64 n = K - j0 < UPDATE_ROWS ? K - j0 : UPDATE_ROWS;
            REAL fit[UPDATE_ROWS], error[UPDATE_ROWS];
            NAME(fit_rows)(dFa, p, K, j0, n, fit);
            for (i64 t = 0; t < n; t++) {
                const i64 j = j0 + t;
                REAL residual = target[j] - (fit[t] + phi_pred[j]);
                sq += residual * residual;
                error[t] = residual * (REAL)alpha;
            }
            NAME(step_rows)(dFa + j0 * K, error, p, K, n);
        }
        for (i64 e = 0; e < D; e++) {
            REAL residual = x_next[r * D + e] - x_pred[e];
            state_sq += residual * residual;
            state_error[e] = residual * (REAL)alpha;
        }
        for (i64 e = 0; e < D; e++) {                                           /* lines 3-4 */
            REAL *row = Wa + e * K;
            for (i64 k = 0; k < K; k++)
                row[k] += state_error[e] * p[k];
            da[e] += state_error[e];
            if (Aa)
                for (i64 f = 0; f < D; f++)
                    Aa[e * D + f] += ((REAL)a_rate * state_error[e]) * xr[f];
        }
        stale[pair] = 1;
        feature_sq[r] = sq;
        state[r] = (REAL)sqrt((double)state_sq);
    }
}

/* The constraint of section 3.3.2 on one successor distribution (a row of F^T): entries
 * clipped to [0, 1], the row divided by its sum where that exceeds 1 (models.constrain_columns). */
static void NAME(constrain_row)(REAL *row, i64 K)
{
    REAL total = 0;
#pragma omp simd reduction(+ : total)
    for (i64 j = 0; j < K; j++) {
        REAL v = row[j] < 0 ? 0 : (row[j] > 1 ? 1 : row[j]);
        row[j] = v;
        total += v;
    }
    if (total > 1) {
        REAL scale = 1 / total; /* row[j] / total to within an ulp */
#pragma omp simd
        for (i64 j = 0; j < K; j++)
            row[j] *= scale;
    }
}

#define TILE 8 /* the square blocks in which a K x K matrix is transposed */

/* Ft [K, K] into F [K, K] transposed, tile by tile. */
static void NAME(transpose)(const REAL *Ft, REAL *F, i64 K)
{
    for (i64 i0 = 0; i0 < K; i0 += TILE)
        for (i64 j0 = 0; j0 < K; j0 += TILE)
            for (i64 i = i0; i < i0 + TILE && i < K; i++)
                for (i64 j = j0; j < j0 + TILE && j < K; j++)
                    F[j * K + i] = Ft[i * K + j];
}

/* The n <= POINTS rows of F^T from their log-densities (stride K): each row's softmax (as
 * normalise's: its sum in the order of j; the rows' sums interleaved, so that none waits on
 * one addition at a time) with dF_a's column added, row b's dF_a[j, at[b]], in one pass.
 * Inlined with n constant for a whole block. */
#define PREFETCH_ROWS 16 /* how far ahead dF_a's rows are read */
static inline __attribute__((always_inline)) void NAME(softmax_add)(
    REAL *rows, i64 n, i64 K, const REAL *dFa, const i64 *at, REAL floor_, REAL exp_floor)
{
    REAL total[POINTS], scale[POINTS];
    NAME(exp_sums)(rows, n, K, floor_, exp_floor, total);
    for (i64 b = 0; b < n; b++)
        scale[b] = 1 / total[b]; /* normalise's one division */
    for (i64 j = 0; j < K; j++) {
        const REAL *dF_j = dFa + j * K;
        /* a row of dF_a ahead: each row lies on another page, where the hardware's
         * prefetch does not reach */
        __builtin_prefetch(dF_j + PREFETCH_ROWS * K + at[0]);
        __builtin_prefetch(dF_j + PREFETCH_ROWS * K + at[n - 1]);
        for (i64 b = 0; b < n; b++)
            rows[b * K + j] = dF_j[at[b]] + rows[b * K + j] * scale[b];
    }
}

/* Rows at[0 .. n - 1] (n <= POINTS) of a MixFS pair's F^T (row i: F_a e_i) into rows [n, K],
 * constrained where asked: their log-densities with the coefficients read once, then each
 * row's softmax, dF_a's columns added (dF_a read once for the n rows) and the constraint,
 * while the rows are in cache. Where guess and top are given, row i's unit of the largest
 * log-density (the first of equals) into guess[i] and that log-density into top[i]. Each row
 * is the same whatever rows it is made with. */
static void NAME(mixfs_rows_at)(const REAL *dFa, const REAL *Wa, const REAL *da,
                                const REAL *Aa, const REAL *mu, const REAL *coef_r,
                                const i64 *used, i64 U, i64 D, i64 K, i64 constrain,
                                REAL *rows, const i64 *at, i64 n, REAL floor_, REAL exp_floor,
                                i64 *guess, REAL *top)
{
    REAL point[D], mono[POINTS * (U > 0 ? U : 1)];
    for (i64 b = 0; b < n; b++) {
        NAME(next_state)(mu + at[b] * D, 0, Wa, da, Aa, D, K, at[b], point);
        NAME(monomials)(point, D, used, U, mono + b * U);
    }
    if (n == POINTS)
        NAME(logits_block)(coef_r, used, U, K, mono, rows, K);
    else
        for (i64 b = 0; b < n; b++)
            NAME(logits)(coef_r, used, U, K, mono + b * U, rows + b * K);
    for (i64 b = 0; guess && b < n; b++) {
        const REAL *row = rows + b * K;
        i64 best = 0;
        for (i64 k = 1; k < K; k++)
            if (row[k] > row[best])
                best = k;
        guess[at[b]] = best;
        top[at[b]] = row[best];
    }
    if (n == POINTS) /* with n constant, for the block the inlined softmax unrolls over */
        NAME(softmax_add)(rows, POINTS, K, dFa, at, floor_, exp_floor);
    else
        NAME(softmax_add)(rows, n, K, dFa, at, floor_, exp_floor);
    if (constrain)
        for (i64 b = 0; b < n; b++)
            NAME(constrain_row)(rows + b * K, K);
}

/* Rows i0 .. i0 + n - 1 (n <= POINTS) of a MixFS pair's F^T, in place in Ft [K, K]. */
static void NAME(mixfs_rows)(const REAL *dFa, const REAL *Wa, const REAL *da, const REAL *Aa,
                             const REAL *mu, const REAL *coef_r, const i64 *used, i64 U, i64 D,
                             i64 K, i64 constrain, REAL *Ft, i64 i0, i64 n, REAL floor_,
                             REAL exp_floor, i64 *guess, REAL *top)
{
    i64 at[POINTS];
    for (i64 b = 0; b < n; b++)
        at[b] = i0 + b;
    NAME(mixfs_rows_at)(dFa, Wa, da, Aa, mu, coef_r, used, U, D, K, constrain, Ft + i0 * K, at,
                        n, floor_, exp_floor, guess, top);
}

/* --- MixFS's rows of F^T as the planner reads them ------------------------------------------- */

/* The planner reads few of a transition matrix's entries: for each pop i, F_a[i, j] of every
 * j, to find the predecessors j with max_a F_a[i, j] > th2, and then the columns F_a e_j of
 * those alone. In the fused learn (dyna_learn) a MixFS pair whose parameters changed is
 * therefore not refreshed whole: it is marked partial [R, A] and its rows of F^T (row j:
 * F_a e_j) are computed when first read, each by the very operations of mixfs_refresh (so to
 * the same bits), and flagged in ok [R, A, K]. An entry F_a[i, j] of a row not computed is
 * bounded first: phi(p_j)[i] = G_i(p_j) / sum_k G_k(p_j) <= G_i(p_j) / G_g(p_j) for any unit
 * g, here guess [R, A, K]'s (the unit of row j's largest log-density when it was last
 * computed), so that
 *
 *     F_a[i, j] <= dF_a[i, j] + exp(min(log G_i(p_j) - log G_g(p_j), 0))
 *
 * (the constraint only lowers an entry that is not negative). The row is computed only where
 * that bound, with a margin far above the rounding of either side, exceeds th2; elsewhere the
 * entry is at most th2, so it can neither be a predecessor nor win the max over actions of
 * one. The planner's decisions, and so every backup, are those of the whole matrix. The
 * points' monomials mono [R, A, M, K] (the first U rows used) and log G_g(p_j), top [R, A, K],
 * are made when a pair is marked. DynamicsModel.transition_matrix completes a partial pair's
 * rows (mixfs_refresh) before anything else reads them. */
typedef struct {
    i64 K, D, U, constrain;
    const i64 *used;
    const REAL *dF, *W, *d, *Am, *mu, *coef; /* the run's */
    REAL *Ft, *mono, *top;                   /* the run's; mono [A, U, K] of its M * K */
    u8 *partial, *ok;
    i64 *guess;
    REAL floor_, exp_floor;
} NAME(lazy);

/* The lazy view of run r's arrays; used [M] is the caller's, for the used monomials. */
static NAME(lazy) NAME(lazy_run)(i64 r, i64 A, i64 K, i64 D, const REAL *dF, const REAL *W,
                                 const REAL *d, const REAL *Am, const REAL *centres,
                                 const REAL *coef, i64 constrain, REAL *matrix_t, u8 *partial,
                                 u8 *ok, i64 *guess, REAL *mono, REAL *top, double floor_,
                                 double exp_floor, i64 *used)
{
    const i64 M = D * D + D + 1, RA = r * A;
    NAME(lazy) m;
    m.K = K, m.D = D, m.constrain = constrain, m.used = used;
    m.U = NAME(used_monomials)(coef + r * M * K, D, K, used);
    m.dF = dF + RA * K * K, m.W = W + RA * D * K, m.d = d + RA * D;
    m.Am = Am ? Am + RA * D * D : 0, m.mu = centres + r * K * D, m.coef = coef + r * M * K;
    m.Ft = matrix_t + RA * K * K, m.mono = mono + RA * K * M, m.top = top + RA * K;
    m.partial = partial + RA, m.ok = ok + RA * K, m.guess = guess + RA * K;
    m.floor_ = (REAL)floor_, m.exp_floor = (REAL)exp_floor;
    return m;
}

/* Point j of pair a (MixFS._points) and its used monomials into mono [U]. */
static void NAME(lazy_point)(const NAME(lazy) *m, i64 a, i64 j, REAL *mono)
{
    const i64 K = m->K, D = m->D;
    REAL point[D];
    NAME(next_state)(m->mu + j * D, 0, m->W + a * D * K, m->d + a * D,
                     m->Am ? m->Am + a * D * D : 0, D, K, j, point);
    NAME(monomials)(point, D, m->used, m->U, mono);
}

/* Rows at[0 .. n - 1] of pair a's F^T, each as mixfs_refresh computes it (POINTS at a time:
 * they share their passes over dF_a); guess and top of each become its largest unit's. */
static void NAME(lazy_rows)(const NAME(lazy) *m, i64 a, const i64 *at, i64 n)
{
    const i64 K = m->K, D = m->D;
    REAL *Ft = m->Ft + a * K * K;
    for (i64 t0 = 0; t0 < n; t0 += POINTS) {
        const i64 nb = n - t0 < POINTS ? n - t0 : POINTS;
        REAL block[nb > 1 ? nb * K : 1], *rows = nb > 1 ? block : Ft + at[t0] * K;
        NAME(mixfs_rows_at)(m->dF + a * K * K, m->W + a * D * K, m->d + a * D,
                            m->Am ? m->Am + a * D * D : 0, m->mu, m->coef, m->used, m->U, D,
                            K, m->constrain, rows, at + t0, nb, m->floor_, m->exp_floor,
                            m->guess + a * K, m->top + a * K); /* top: the tightest bound */
        for (i64 b = 0; b < nb; b++) {
            if (nb > 1)
                memcpy(Ft + at[t0 + b] * K, block + b * K, K * sizeof(REAL));
            m->ok[a * K + at[t0 + b]] = 1;
        }
    }
}

/* Pair a's parameters changed: every row is to be computed again. Its points' monomials and
 * the log-density of each row's guessed unit, for the bounds. */
static void NAME(mark_partial)(const NAME(lazy) *m, i64 a)
{
    const i64 K = m->K, U = m->U;
    REAL *pair = m->mono + a * K * U, mono[U > 0 ? U : 1];
    for (i64 j = 0; j < K; j++) {
        NAME(lazy_point)(m, a, j, mono);
        const i64 g = m->guess[a * K + j];
        REAL logit = 0;
        for (i64 u = 0; u < U; u++) {
            logit = MADD(mono[u], m->coef[m->used[u] * K + g], logit);
            pair[u * K + j] = mono[u];
        }
        m->top[a * K + j] = logit;
    }
    memset(m->ok + a * K, 0, K);
    m->partial[a] = 1;
}

/* The bounds of F_a[i, j] for every j into out [K] (see above): mono [U, K] the points'
 * monomials, c [U] unit i's coefficients, top [K] each row's lower bound of its largest
 * log-density, dF_i [K] row i of dF_a; low: 0 where the constraint clips (no entry is
 * below it), else -INFINITY. The margin, relative 1e-9 (1e-4 in float) and as much again
 * absolute, is far above the rounding of the bound's terms and of the row's own. Inlined with
 * U constant, so that the loop over j vectorizes. */
static inline __attribute__((always_inline)) void NAME(bounds_u)(
    const REAL *mono, const REAL *c, i64 U, const REAL *top, const REAL *dF_i, i64 K,
    REAL floor_, REAL low, REAL *out)
{
    const REAL slack = sizeof(REAL) == 8 ? (REAL)1e-9 : (REAL)1e-4;
#pragma omp simd
    for (i64 j = 0; j < K; j++) {
        REAL logit = 0;
#pragma GCC unroll 16
        for (i64 u = 0; u < U; u++)
            logit = MADD(mono[u * K + j], c[u], logit);
        REAL z = logit - top[j];
        z = z > 0 ? 0 : z;
        z = z < floor_ ? floor_ : z;
        REAL bound = dF_i[j] + (REAL)exp_below_zero((double)z) * (1 + slack) + slack;
        out[j] = bound < low ? low : bound; /* a NaN stays: its row is computed */
    }
}

/* F_a[i, j] of every j of a partial pair into out [K]: where the bound exceeds th2, read from
 * row j (computed first where it is not yet), elsewhere -INFINITY (below any value, and so
 * skipped as th2's test and the max over actions skip an entry at most th2). */
static void NAME(lazy_entries)(const NAME(lazy) *m, i64 a, i64 i, REAL th2, REAL *out)
{
    const i64 K = m->K, U = m->U;
    const REAL *Ft = m->Ft + a * K * K;
    REAL c[U > 0 ? U : 1];
    for (i64 u = 0; u < U; u++)
        c[u] = m->coef[m->used[u] * K + i];
    const REAL *dF_i = m->dF + a * K * K + i * K, *mono = m->mono + a * K * U;
    const REAL low = m->constrain ? 0 : -INFINITY;
#define BOUNDS(n) NAME(bounds_u)(mono, c, n, m->top + a * K, dF_i, K, m->floor_, low, out)
    WITH_CONSTANT_COUNT(U, BOUNDS)
#undef BOUNDS
    i64 todo[K], n = 0;
    for (i64 j = 0; j < K; j++) {
        if (out[j] <= th2)          /* at most th2, computed or not: F^T's column not read */
            out[j] = -INFINITY;
        else if (!m->ok[a * K + j])
            todo[n++] = j;
    }
    NAME(lazy_rows)(m, a, todo, n); /* the rows let through that are not there yet */
    for (i64 j = 0; j < K; j++)
        if (out[j] != -INFINITY)
            out[j] = Ft[j * K + i];
}

/* MixFS's transition matrices where stale [R, A] (DynamicsModel._refresh with
 * MixFS._transition_columns): F_a[j, i] = dF_a[j, i] + phi(mu_i + A_a mu_i + W_a[:, i] + d_a)[j],
 * constrained where asked, written to matrix_t (F^T); the pair is then marked in behind [R, A]
 * (its F, which the planner does not read, is transposed from F^T when asked for). A pair
 * partial [R, A] and not stale gets the rows the fused learn's planner left out, and is not
 * counted: by blocks where a block has none yet, else row by row (the same bits either way). */
EXPORT void NAME(mixfs_refresh)(i64 R, i64 A, i64 K, i64 D, const REAL *dF, const REAL *W,
                                const REAL *d, const REAL *Am, const REAL *centres,
                                const REAL *coef, u8 *stale, i64 *recomputed, i64 constrain,
                                REAL *matrix_t, u8 *behind, u8 *partial, const u8 *ok,
                                double floor_, double exp_floor, i64 threads)
{
    i64 M = D * D + D + 1;
    PARALLEL_RUNS(threads)
    for (i64 r = 0; r < R; r++)
        for (i64 a = 0; a < A; a++) {
            i64 pair = r * A + a;
            if (!stale[pair] && !partial[pair])
                continue;
            const REAL *dFa = dF + pair * K * K, *Wa = W + pair * D * K, *da = d + pair * D;
            const REAL *Aa = Am ? Am + pair * D * D : 0, *mu = centres + r * K * D;
            const REAL *coef_r = coef + r * M * K;
            REAL *Ft = matrix_t + pair * K * K;
            i64 used[M], U = NAME(used_monomials)(coef_r, D, K, used);
            const u8 *done = stale[pair] ? 0 : ok + pair * K; /* the rows already there */
            for (i64 i0 = 0; i0 < K; i0 += POINTS) {
                i64 n = K - i0 < POINTS ? K - i0 : POINTS, some = 0;
                for (i64 b = 0; done && b < n; b++)
                    some |= done[i0 + b];
                if (!some) {
                    NAME(mixfs_rows)(dFa, Wa, da, Aa, mu, coef_r, used, U, D, K, constrain, Ft,
                                     i0, n, (REAL)floor_, (REAL)exp_floor, 0, 0);
                    continue;
                }
                for (i64 b = 0; b < n; b++)
                    if (!done[i0 + b])
                        NAME(mixfs_rows)(dFa, Wa, da, Aa, mu, coef_r, used, U, D, K,
                                         constrain, Ft, i0 + b, 1, (REAL)floor_,
                                         (REAL)exp_floor, 0, 0);
            }
            partial[pair] = 0;
            if (!stale[pair])
                continue;
            behind[pair] = 1;
            stale[pair] = 0;
            recomputed[pair] += 1;
        }
}

/* Simple's transition matrices where stale (SimpleDynamics._refresh): constrained, F_a with
 * section 3.3.2 into matrix_t and matrix; unconstrained, F_a^T copied into matrix_t where it
 * is not yet kept in step by the updates (mirrored [R, A], then set). */
EXPORT void NAME(simple_refresh)(i64 R, i64 A, i64 K, const REAL *F, u8 *stale, u8 *mirrored,
                                 i64 *recomputed, i64 constrain, REAL *matrix, REAL *matrix_t)
{
    for (i64 pair = 0; pair < R * A; pair++) {
        if (!stale[pair])
            continue;
        const REAL *Fa = F + pair * K * K;
        REAL *Ft = matrix_t + pair * K * K;
        if (constrain) {
            for (i64 i = 0; i < K; i++) {
                for (i64 j = 0; j < K; j++)
                    Ft[i * K + j] = Fa[j * K + i];
                NAME(constrain_row)(Ft + i * K, K);
            }
            NAME(transpose)(Ft, matrix + pair * K * K, K);
        } else if (!mirrored[pair]) {
            NAME(transpose)(Fa, Ft, K);
            mirrored[pair] = 1;
        }
        stale[pair] = 0;
        recomputed[pair] += 1;
    }
}

/* --- planning ------------------------------------------------------------------------------- */

/* DynaMG.put_features (Alg. 1 lines 15-17). */
EXPORT void NAME(put_features)(i64 R, i64 K, REAL *queue, const REAL *phi, const REAL *delta,
                               const u8 *active, double th1)
{
    for (i64 r = 0; r < R; r++) {
        if (!active[r])
            continue;
        REAL *q = queue + r * K;
        const REAL *p = phi + r * K;
        for (i64 i = 0; i < K; i++) {
            REAL priority = delta[r] * p[i];
            priority = priority < 0 ? -priority : priority;
            if (p[i] > (REAL)th1 && !(priority <= q[i]))
                q[i] = priority;
        }
    }
}

/* Whether some active run has a queued feature (DynaMG.plan asks for the matrices then). */
EXPORT i64 NAME(any_queued)(i64 R, i64 K, const REAL *queue, const u8 *active)
{
    for (i64 r = 0; r < R; r++) {
        if (!active[r])
            continue;
        for (i64 i = 0; i < K; i++)
            if (queue[r * K + i] > 0)
                return 1;
    }
    return 0;
}

/* The backup of Alg. 1 line 22 at (j, a): delta = b_a[j] + gamma max_a' theta_a' . F_a e_j
 * - theta_a[j], theta_a[j] += alpha delta; col = F_a e_j (a row of F^T). Returns delta. */
static inline REAL NAME(backup)(REAL *th, const REAL *col, const REAL *br, i64 A, i64 K,
                                i64 a, i64 j, REAL gamma, REAL alpha)
{
    REAL next = 0, v[DOT_ROWS];
    for (i64 b0 = 0; b0 < A; b0 += DOT_ROWS) { /* the actions' values side by side */
        const i64 n = A - b0 < DOT_ROWS ? A - b0 : DOT_ROWS;
        NAME(dots)(th, col, K, b0, n, v);
        for (i64 t = 0; t < n; t++)
            next = (b0 + t == 0 || v[t] > next) ? v[t] : next;
    }
    REAL now = th[a * K + j];
    REAL delta = br[a * K + j] + gamma * next - now;
    th[a * K + j] = now + alpha * delta;
    return delta;
}

/* DynaMG.plan in the sequential order (Alg. 1 lines 18-24) for one run: up to n_plan pops.
 * Ft [A, K(j), K(i)] (row (a, j) = F_a e_j) is the model's F^T; the popped rows F_a[i, :]
 * come from F [A, K(i), K(j)] where given, else from Ft's columns (strided, slower), or, with
 * lazy (a MixFS run in dyna_learn), for a partial pair as lazy_entries reads them. */
static void NAME(plan_run)(i64 A, i64 K, REAL *th, const REAL *F, const REAL *Ft,
                           const REAL *br, REAL *q, i64 *updates, i64 *pops, i64 n_plan,
                           REAL th2, REAL gamma, REAL alpha, const NAME(lazy) *lazy)
{
    REAL F_i[K], row[K];
    i64 best[K];
    for (i64 pop = 0; pop < n_plan; pop++) {
        i64 i = 0;                                  /* lines 19-20: the first largest priority */
        for (i64 k = 1; k < K; k++)
            if (q[k] > q[i])
                i = k;
        if (!(q[i] > 0))
            break;                                  /* empty: so are the pops left */
        q[i] = 0;
        if (pops)
            *pops += 1;
        for (i64 a = 0; a < A; a++) {               /* eqs. 6-7: max_a F_a[i, j], first argmax */
            if (lazy && lazy->partial[a])           /* the rows the bound lets through */
                NAME(lazy_entries)(lazy, a, i, th2, row);
            else if (F)                             /* F's row */
                memcpy(row, F + (a * K + i) * K, K * sizeof(REAL));
            else                                    /* Ft's column */
                for (i64 j = 0; j < K; j++)
                    row[j] = Ft[(a * K + j) * K + i];
            for (i64 j = 0; j < K; j++)
                if (a == 0 || row[j] > F_i[j]) {
                    F_i[j] = row[j];
                    best[j] = a;
                }
        }
        for (i64 j = 0; j < K; j++) {               /* lines 21-24, j in increasing order */
            if (j == i || !(F_i[j] > th2))
                continue;
            i64 a = best[j];
            REAL delta = NAME(backup)(th, Ft + (a * K + j) * K, br, A, K, a, j, gamma, alpha);
            REAL priority = delta * F_i[j];
            priority = priority < 0 ? -priority : priority;
            if (!(priority <= q[j]))
                q[j] = priority;
            *updates += 1;
        }
    }
}

/* DynaMG.plan (plan_run) for every active run; updates [R] counts the backups, pops [R]
 * (where given) the pops. */
EXPORT void NAME(plan)(i64 R, i64 A, i64 K, REAL *theta, const REAL *F, const REAL *Ft,
                       const REAL *b, REAL *queue, const u8 *active, i64 *updates, i64 *pops,
                       i64 n_plan, double th2, double gamma, double alpha, i64 threads)
{
    PARALLEL_RUNS(threads)
    for (i64 r = 0; r < R; r++)
        if (active[r])
            NAME(plan_run)(A, K, theta + r * A * K, F ? F + r * A * K * K : 0,
                           Ft + r * A * K * K, b + r * A * K, queue + r * K, updates + r,
                           pops ? pops + r : 0, n_plan, (REAL)th2, (REAL)gamma, (REAL)alpha, 0);
}

/* DynaRandom.plan: at the drawn features j [R, n] (each run's own), for every action in
 * increasing order, the backup of line 22. */
EXPORT void NAME(random_backups)(i64 R, i64 A, i64 K, REAL *theta, const REAL *Ft,
                                 const REAL *b, const i64 *j, i64 n, const u8 *active,
                                 i64 *updates, double gamma, double alpha)
{
    for (i64 r = 0; r < R; r++) {
        if (!active[r])
            continue;
        REAL *th = theta + r * A * K;
        for (i64 t = 0; t < n; t++) {
            i64 jj = j[r * n + t];
            for (i64 a = 0; a < A; a++)
                NAME(backup)(th, Ft + ((r * A + a) * K + jj) * K, b + r * A * K, A, K, a, jj,
                             (REAL)gamma, (REAL)alpha);
        }
        updates[r] += n * A;
    }
}

/* --- the episodes' records (experiments.control.Rollout.step) -------------------------------- */

/* After a real step: every run's return grows by its reward and each active run's length by 1;
 * an active run whose episode terminated or was truncated writes return, length and
 * termination into its episode's slot of returns, lengths, terminations [R, E], starts its
 * next episode, and stays active while it has episodes left and is not dropped; where given,
 * its next features phi_next [R, K] become phi_start's (a task whose episodes all start from
 * one state). done [R] out; real_steps (one number) counts the active runs; *slowest is the
 * fewest episodes a run not dropped has finished (E where all are dropped). Returns the
 * episodes that ended. */
EXPORT i64 NAME(record)(i64 R, i64 E, i64 K, const REAL *reward, const u8 *terminated,
                        const u8 *truncated, u8 *active, const u8 *dropped, i64 *episode,
                        REAL *episode_return, i64 *episode_length, REAL *returns, i64 *lengths,
                        u8 *terminations, i64 *real_steps, u8 *done, REAL *phi_next,
                        const REAL *phi_start, i64 *slowest)
{
    i64 ended = 0, live = 0;
    for (i64 r = 0; r < R; r++) {
        episode_return[r] += reward[r];
        episode_length[r] += active[r];
        live += active[r];
        done[r] = (terminated[r] || truncated[r]) && active[r];
        ended += done[r];
    }
    *real_steps += live;
    if (!ended)
        return 0;
    for (i64 r = 0; r < R; r++) {
        if (done[r]) {
            i64 slot = r * E + (episode[r] < E - 1 ? episode[r] : E - 1);
            returns[slot] = episode_return[r];
            lengths[slot] = episode_length[r];
            terminations[slot] = terminated[r];
            episode_return[r] = 0;
            episode_length[r] = 0;
            episode[r] += 1;
            if (phi_next)
                memcpy(phi_next + r * K, phi_start + r * K, K * sizeof(REAL));
        }
        active[r] = episode[r] < E && !dropped[r];
    }
    i64 fewest = E;
    for (i64 r = 0; r < R; r++)
        if (!dropped[r] && episode[r] < fewest)
            fewest = episode[r];
    *slowest = fewest;
    return ended;
}

/* --- the agent's learning step, fused (agent.DynaAgent.learn) -------------------------------- */

/* DynaAgent.learn with Q, a model, the reward model and Dyna-MG's sequential planner all
 * compiled, in one call: Q's TD update (delta [R] out), the reward model's update and the
 * queue's puts for every run; then, run by run, the model's update (kind 0: Simple's F, kind 1:
 * MixFS's dF, W, d and MixFS3's Am), its errors added to the agent's sums and, where n_plan > 0
 * and some active run has a feature queued, the refresh of the run's stale matrices and its
 * pops (n_plan = 0 touches no matrix, as DynaMG.plan does not). Each part is the function
 * above of its name (called for one run; see those for the arrays), except MixFS's refresh:
 * its stale pairs are marked partial and the pops compute the rows they read (lazy_entries),
 * which leaves every backup as the whole refresh would. The runs are
 * independent and the parts of one run touch one another's arrays only in the order of
 * DynaAgent.learn (the reward model's b before the pops, the model's before its refresh), so
 * this is its order for every run. */
EXPORT void NAME(dyna_learn)(
    i64 R, i64 A, i64 K, i64 D, const REAL *x, const REAL *phi, const i64 *action,
    const REAL *reward, const REAL *x_next, const REAL *phi_next, const u8 *active,
    REAL *theta, double q_alpha, double q_gamma, REAL *delta, REAL *b, double r_alpha,
    i64 kind, i64 constrain, double m_alpha, REAL *F, REAL *W, REAL *d, REAL *Am, double a_rate,
    const REAL *coef, const REAL *centres, u8 *stale, u8 *mirrored, i64 *recomputed,
    REAL *matrix, REAL *matrix_t, u8 *behind, u8 *partial, u8 *ok, i64 *guess, REAL *mono,
    REAL *top, REAL *queue, i64 *updates, i64 n_plan, double th1,
    double th2, double p_gamma, double p_alpha, REAL *feature_sq, REAL *state,
    REAL *sum_feature_sq, REAL *sum_feature_steps, REAL *job_feature_sq, REAL *job_steps,
    REAL *job_state, double floor_, double exp_floor, i64 threads)
{
    NAME(q_update)(R, A, K, theta, phi, action, reward, phi_next, active, q_alpha, q_gamma,
                   delta);
    NAME(reward_update)(R, A, K, b, phi, action, reward, active, r_alpha);
    NAME(put_features)(R, K, queue, phi, delta, active, th1);
    const i64 plan = n_plan > 0 && NAME(any_queued)(R, K, queue, active);
    const i64 M = D * D + D + 1;
    PARALLEL_RUNS(threads)
    for (i64 r = 0; r < R; r++) {
        const i64 RA = r * A, matrices = RA * K * K;
        if (kind == 0)
            NAME(simple_update)(1, A, K, F + matrices, constrain ? 0 : matrix_t + matrices,
                                phi + r * K, action + r, phi_next + r * K, active + r, m_alpha,
                                stale + RA, feature_sq + r, 1);
        else
            NAME(mixfs_update)(1, A, K, D, F + matrices, W + RA * D * K, d + RA * D,
                               Am ? Am + RA * D * D : 0, a_rate, coef + r * M * K, x + r * D,
                               phi + r * K, action + r, x_next + r * D, phi_next + r * K,
                               active + r, m_alpha, stale + RA, feature_sq + r, state + r,
                               floor_, exp_floor, 1);
        sum_feature_sq[r] += feature_sq[r];
        sum_feature_steps[r] += active[r];
        job_feature_sq[r] += feature_sq[r];
        job_steps[r] += active[r];
        if (kind == 1)
            job_state[r] += state[r];
        if (!plan)
            continue;
        if (kind == 0) {
            NAME(simple_refresh)(1, A, K, F + matrices, stale + RA, mirrored + RA,
                                 recomputed + RA, constrain, matrix + matrices,
                                 matrix_t + matrices);
            if (active[r])
                NAME(plan_run)(A, K, theta + RA * K,
                               constrain ? matrix + matrices : F + matrices,
                               matrix_t + matrices, b + RA * K, queue + r * K, updates + r, 0,
                               n_plan, (REAL)th2, (REAL)p_gamma, (REAL)p_alpha, 0);
            continue;
        }
        /* MixFS: the refresh of each stale pair is its marking; its rows follow as read */
        i64 used[M];
        NAME(lazy) m = NAME(lazy_run)(r, A, K, D, F, W, d, Am, centres, coef, constrain,
                                      matrix_t, partial, ok, guess, mono, top, floor_,
                                      exp_floor, used);
        for (i64 a = 0; a < A; a++)
            if (stale[RA + a]) {
                NAME(mark_partial)(&m, a);
                behind[RA + a] = 1;
                stale[RA + a] = 0;
                recomputed[RA + a] += 1;
            }
        if (active[r])
            NAME(plan_run)(A, K, theta + RA * K, 0, matrix_t + matrices, b + RA * K,
                           queue + r * K, updates + r, 0, n_plan, (REAL)th2, (REAL)p_gamma,
                           (REAL)p_alpha, &m);
    }
}
