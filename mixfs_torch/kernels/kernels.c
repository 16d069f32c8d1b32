/* The compiled kernels of mixfs_torch: one real step's operations, fused, run by run.
 *
 * Built on first use by mixfs_torch.kernels (plain C, no torch headers) and called through
 * ctypes; each function is the twin of a torch method, which stays the reference. The learner's
 * kernels (step.h) exist for double and float; the maze's for double, in the arithmetic of its
 * Python reference (Maze2DTask.act), which it reproduces bit for bit.
 *
 * Compiled with -ffp-contract=off: a product and a sum stay two roundings unless MADD asks
 * for a fused multiply-add. */

#include <math.h>
#include <stdint.h>
#include <string.h>

typedef int64_t i64;
typedef uint8_t u8;

#define EXPORT __attribute__((visibility("default")))

#ifdef __FMA__
#define MADD(a, b, c) fma((a), (b), (c))
#define MADDF(a, b, c) fmaf((a), (b), (c))
#else
#define MADD(a, b, c) ((a) * (b) + (c))
#define MADDF(a, b, c) ((a) * (b) + (c))
#endif

#ifdef _OPENMP
#define PRAGMA(x) _Pragma(#x)
#define PARALLEL_RUNS(threads) PRAGMA(omp parallel for if (threads > 1) num_threads(threads) schedule(static))
#else
#define PARALLEL_RUNS(threads)
#endif

/* exp(x) for -708 <= x <= 0 (NGnet's clamped log-densities), within 2 ulp: x = n ln2 + r with
 * |r| <= ln2 / 2, exp(r) by its Taylor polynomial to r^13, times 2^n built from its bits. Pure
 * arithmetic, so that a loop of it vectorizes. */
static inline double exp_below_zero(double x)
{
    const double shifter = 6755399441055744.0; /* 1.5 * 2^52: t's low bits hold round(x / ln2) */
    const double ln2_hi = 6.93147180369123816490e-01, ln2_lo = 1.90821492927058770002e-10;
    double t = x * 1.4426950408889634 + shifter;
    double n = t - shifter;
    double r = (x - n * ln2_hi) - n * ln2_lo;
    double p = 1.0 / 6227020800.0;
    p = MADD(p, r, 1.0 / 479001600.0);
    p = MADD(p, r, 1.0 / 39916800.0);
    p = MADD(p, r, 1.0 / 3628800.0);
    p = MADD(p, r, 1.0 / 362880.0);
    p = MADD(p, r, 1.0 / 40320.0);
    p = MADD(p, r, 1.0 / 5040.0);
    p = MADD(p, r, 1.0 / 720.0);
    p = MADD(p, r, 1.0 / 120.0);
    p = MADD(p, r, 1.0 / 24.0);
    p = MADD(p, r, 1.0 / 6.0);
    p = MADD(p, r, 0.5);
    p = MADD(p, r, 1.0);
    p = MADD(p, r, 1.0);
    uint64_t bits;
    memcpy(&bits, &t, sizeof bits);
    bits = (bits + 1023) << 52; /* 2^n */
    double scale;
    memcpy(&scale, &bits, sizeof scale);
    return p * scale;
}

EXPORT double exp_below_zero_f64(double x) { return exp_below_zero(x); }

#define REAL double
#define NAME(f) f##_f64
#include "step.h"
#undef REAL
#undef NAME
#undef MADD

#define MADD MADDF
#define REAL float
#define NAME(f) f##_f32
#include "step.h"
#undef REAL
#undef NAME

/* --- the maze (envs.maze2d) ----------------------------------------------------------------- */

/* A wall as Maze2DTask._segments has it: ax, ay, bx, by, wx, wy, |w|^2, x_lo, x_hi, y_lo, y_hi. */
enum { WALL = 11 };

/* _touches: whether the closed segment (x, y) -> (x + dx, y + dy) meets the closed wall. */
static int touches(double x, double y, double dx, double dy, const double *w)
{
    double ax = w[0], ay = w[1], bx = w[2], by = w[3], wx = w[4], wy = w[5];
    double qx = x + dx, qy = y + dy;
    if ((wx * (y - ay) - wy * (x - ax)) * (wx * (qy - ay) - wy * (qx - ax)) > 0)
        return 0;
    if ((dx * (ay - y) - dy * (ax - x)) * (dx * (by - y) - dy * (bx - x)) > 0)
        return 0;
    return (x <= w[8] || qx <= w[8]) && (x >= w[7] || qx >= w[7]) &&
           (y <= w[10] || qy <= w[10]) && (y >= w[9] || qy >= w[9]);
}

/* Maze2DTask._slide: the displacement of one sub-step that wants to move by (dx, dy). */
static void slide(double x, double y, double dx, double dy, const double *walls, i64 n_walls,
                  double *mx, double *my)
{
    for (i64 w = 0; w < n_walls; w++) {
        const double *wall = walls + w * WALL;
        if (touches(x, y, dx, dy, wall)) {
            double k = (dx * wall[4] + dy * wall[5]) / wall[6];
            double sx = k * wall[4], sy = k * wall[5];
            for (i64 o = 0; o < n_walls; o++)
                if (touches(x, y, sx, sy, walls + o * WALL)) {
                    *mx = *my = 0.0;
                    return;
                }
            *mx = sx;
            *my = sy;
            return;
        }
    }
    *mx = dx;
    *my = dy;
}

/* BatchedMaze2D.step: every active run's action by Maze2DTask.act, sub-step by sub-step.
 * task = moves [4][2], goal x, y, goal_r2, bound, action_cost, out_reward, goal_reward;
 * position [R, 2] -> moved [R, 2]; t [R] advances where active. */
EXPORT void maze_step(i64 R, const double *position, double *moved, i64 *t, const i64 *action,
                      const u8 *active, const double *walls, i64 n_walls, const double *task,
                      i64 n_substeps, i64 max_steps, double *reward, u8 *terminated,
                      u8 *truncated)
{
    const double gx = task[8], gy = task[9], goal_r2 = task[10], bound = task[11];
    const double cost = task[12], out_reward = task[13], goal_reward = task[14];
    for (i64 r = 0; r < R; r++) {
        double x = position[2 * r], y = position[2 * r + 1], rew = cost;
        int ended = 0;
        if (!active[r]) {
            moved[2 * r] = x;
            moved[2 * r + 1] = y;
            reward[r] = 0;
            terminated[r] = truncated[r] = 0;
            continue;
        }
        double dx = task[2 * action[r]], dy = task[2 * action[r] + 1];
        for (i64 s = 0; s < n_substeps; s++) {
            double mx, my;
            slide(x, y, dx, dy, walls, n_walls, &mx, &my);
            x = x + mx;
            y = y + my;
            if (fabs(x) > bound || fabs(y) > bound) {
                rew = rew + out_reward;
                ended = 1;
                break;
            }
            if ((x - gx) * (x - gx) + (y - gy) * (y - gy) <= goal_r2) {
                rew = rew + goal_reward;
                ended = 1;
                break;
            }
            if (mx == 0.0 && my == 0.0)
                break;
        }
        moved[2 * r] = x;
        moved[2 * r + 1] = y;
        reward[r] = rew;
        t[r] += 1;
        terminated[r] = (u8)ended;
        truncated[r] = (u8)(t[r] >= max_steps && !ended);
    }
}
