/* The condensing of one RTI refresh in C (flexjoint.control.condense, ``mpc.condensing:
   compiled``; compiled once per machine by flexjoint.control.native). Every matrix is dense
   and C order unless said otherwise; nU = n N.

   fj_condense: the sensitivities G[k] = d x_{k+1} / dU (causal: columns beyond block k stay
   as they are, zero), and, with P_N = L'L, P_k = C'C + A_k' P_{k+1} A_k and W_k = B_k' P_{k+1},
   the Hessian's block (i, j <= i) of 2 Y'Y as 2 W_i G_i[:, block j] (mirrored; diagonal
   blocks symmetrised) plus Hc, and g = 2 Y'r = 2 sum_k G_k' q_k (q_k = C'C (x_{k+1} - x_ref)
   for k < N-1, L'L (x_N - x_ref) last). fj_sensitivities: Gx[k] = d x_{k+1} / d x_0 and
   Wx = 2 Y' Yx = 2 W Gx (block row k: 2 W_k Gx[k]). fj_factor: below. fj_spin_for: the
   paced loop's wait, at the end (not the condensing's; it shares this library's build). */
#include <math.h>
#include <string.h>
#include <time.h>

/* A: N stages of nx*nx column-major; B: N of nx*n column-major; q: (N, nx) C order;
   Q: (nx, nx) stage weight C'C, QN: terminal L'L, both C order (symmetric);
   G: (N, nx, nU) C order, zero beyond the causal part on entry (kept so);
   H: nU x nU block of a (ld x ld) C-order matrix: 2 Y'Y + Hc (Hc: (nU, nU) C order);
   g: (nU,) 2 Y'r; W: (N, n, nx) work: B_k' P_{k+1}; P, T: (nx, nx) work. */
void fj_condense(int N, int nx, int n, const double *A, const double *B, const double *q,
                 const double *Q, const double *QN, double *G, double *H, int ld,
                 const double *Hc, double *g, double *W, double *P, double *T)
{
    const int nU = n * N;
    /* G[k][:, block k] = B_k; G[k][:, :kn] = A_k G[k-1][:, :kn] */
    for (int k = 0; k < N; ++k) {
        double *Gk = G + (size_t)k * nx * nU;
        const double *Ak = A + (size_t)k * nx * nx, *Bk = B + (size_t)k * nx * n;
        for (int r = 0; r < nx; ++r)
            for (int c = 0; c < n; ++c) Gk[r * nU + k * n + c] = Bk[c * nx + r];
        if (k == 0) continue;
        const double *Gp = Gk - (size_t)nx * nU;
        const int w = k * n;
        for (int r = 0; r < nx; ++r) {
            double *row = Gk + r * nU;
            for (int c = 0; c < w; ++c) row[c] = 0.0;
            for (int m = 0; m < nx; ++m) {
                const double a = Ak[m * nx + r];
                const double *src = Gp + m * nU;
                for (int c = 0; c < w; ++c) row[c] += a * src[c];
            }
        }
    }
    /* backward: P = QN; W_i = B_i' P; P = Q + A_i' P A_i (symmetrised) */
    memcpy(P, QN, sizeof(double) * nx * nx);
    for (int i = N - 1; i >= 0; --i) {
        const double *Ai = A + (size_t)i * nx * nx, *Bi = B + (size_t)i * nx * n;
        double *Wi = W + (size_t)i * n * nx;
        for (int a = 0; a < n; ++a)
            for (int c = 0; c < nx; ++c) {
                double s = 0.0;
                for (int m = 0; m < nx; ++m) s += Bi[a * nx + m] * P[m * nx + c];
                Wi[a * nx + c] = s;
            }
        if (i == 0) break;
        /* T = P A_i */
        for (int r = 0; r < nx; ++r)
            for (int c = 0; c < nx; ++c) {
                double s = 0.0;
                for (int m = 0; m < nx; ++m) s += P[r * nx + m] * Ai[c * nx + m];
                T[r * nx + c] = s;
            }
        /* P = Q + A_i' T */
        for (int r = 0; r < nx; ++r)
            for (int c = 0; c <= r; ++c) {
                double s = 0.0;
                for (int m = 0; m < nx; ++m) s += Ai[r * nx + m] * T[m * nx + c];
                P[r * nx + c] = s;
            }
        /* symmetrise from the lower triangle (A'PA computed there) and add Q */
        for (int r = 0; r < nx; ++r)
            for (int c = 0; c <= r; ++c) {
                const double v = P[r * nx + c] + Q[r * nx + c];
                P[r * nx + c] = v;
                P[c * nx + r] = v;
            }
    }
    /* H rows of block i, columns <= block i: W_i G_i; mirrored; x2; + Hc */
    for (int i = 0; i < N; ++i) {
        const double *Wi = W + (size_t)i * n * nx, *Gi = G + (size_t)i * nx * nU;
        const int w = (i + 1) * n;
        for (int a = 0; a < n; ++a) {
            double *row = H + (size_t)(i * n + a) * ld;
            for (int c = 0; c < w; ++c) row[c] = 0.0;
            for (int m = 0; m < nx; ++m) {
                const double s = 2.0 * Wi[a * nx + m];
                const double *src = Gi + m * nU;
                for (int c = 0; c < w; ++c) row[c] += s * src[c];
            }
        }
    }
    for (int r = n; r < nU; ++r) {  /* the upper blocks from the lower */
        const int w = (r / n) * n;
        for (int c = 0; c < w; ++c) H[(size_t)c * ld + r] = H[(size_t)r * ld + c];
    }
    for (int i = 0; i < N; ++i)  /* diagonal blocks: (R + R')/2 */
        for (int a = 0; a < n; ++a)
            for (int b = 0; b < a; ++b) {
                double *x = H + (size_t)(i * n + a) * ld + i * n + b;
                double *y = H + (size_t)(i * n + b) * ld + i * n + a;
                const double v = 0.5 * (*x + *y);
                *x = v; *y = v;
            }
    for (int r = 0; r < nU; ++r) {
        double *row = H + (size_t)r * ld;
        const double *hc = Hc + (size_t)r * nU;
        for (int c = 0; c < nU; ++c) row[c] += hc[c];
    }
    /* g = 2 sum_k G_k' q_k */
    for (int c = 0; c < nU; ++c) g[c] = 0.0;
    for (int k = 0; k < N; ++k) {
        const double *Gk = G + (size_t)k * nx * nU;
        const int w = (k + 1) * n;
        for (int m = 0; m < nx; ++m) {
            const double s = 2.0 * q[k * nx + m];
            const double *src = Gk + m * nU;
            for (int c = 0; c < w; ++c) g[c] += s * src[c];
        }
    }
}

/* sensitivities: Gx[0] = A_0, Gx[k] = A_k Gx[k-1] ((N, nx, nx) C order); Wx (nU, nx) = 2 W Gx */
void fj_sensitivities(int N, int nx, int n, const double *A, const double *W, double *Gx,
                      double *Wx)
{
    for (int r = 0; r < nx; ++r)
        for (int c = 0; c < nx; ++c) Gx[r * nx + c] = A[c * nx + r];
    for (int k = 1; k < N; ++k) {
        const double *Ak = A + (size_t)k * nx * nx, *Gp = Gx + (size_t)(k - 1) * nx * nx;
        double *Gk = Gx + (size_t)k * nx * nx;
        for (int r = 0; r < nx; ++r) {
            double *row = Gk + r * nx;
            for (int c = 0; c < nx; ++c) row[c] = 0.0;
            for (int m = 0; m < nx; ++m) {
                const double a = Ak[m * nx + r];
                for (int c = 0; c < nx; ++c) row[c] += a * Gp[m * nx + c];
            }
        }
    }
    for (int i = 0; i < N; ++i) {
        const double *Wi = W + (size_t)i * n * nx, *Gi = Gx + (size_t)i * nx * nx;
        for (int a = 0; a < n; ++a) {
            double *row = Wx + (size_t)(i * n + a) * nx;
            for (int c = 0; c < nx; ++c) row[c] = 0.0;
            for (int m = 0; m < nx; ++m) {
                const double s = 2.0 * Wi[a * nx + m];
                for (int c = 0; c < nx; ++c) row[c] += s * Gi[m * nx + c];
            }
        }
    }
}

/* fj_factor: H (nv, nv) = U'U (Cholesky, U upper: L = U'), Li = L^-1 = (U^-1)' (lower) and
   M (nv, nv) = U^-1 = L^-T, the bound rows of the QP in w = L'v (its other rows, A L^-T, are
   a BLAS product on the Python side). Only the lower triangle of H is read. Every inner loop
   runs along a row (an axpy, which vectorises; a dot product's sum would not be reordered).
   U: (nv, nv) work. Returns 0, or k + 1 when the k-th pivot is not positive (or NaN). */
int fj_factor(int nv, const double *H, double *U, double *Li, double *M)
{
    for (int i = 0; i < nv; ++i) {
        double *Ur = U + (size_t)i * nv;
        for (int k = 0; k < i; ++k) Ur[k] = 0.0;
        for (int k = i; k < nv; ++k) Ur[k] = H[(size_t)k * nv + i];
    }
    for (int j = 0; j < nv; ++j) {
        double *Uj = U + (size_t)j * nv;
        const double d = Uj[j];
        if (!(d > 0.0)) return j + 1;
        const double r = sqrt(d), inv = 1.0 / r;
        Uj[j] = r;
        for (int k = j + 1; k < nv; ++k) Uj[k] *= inv;
        for (int i = j + 1; i < nv; ++i) {  /* the trailing rows, upper parts */
            const double a = Uj[i];
            double *Ui = U + (size_t)i * nv;
            for (int k = i; k < nv; ++k) Ui[k] -= a * Uj[k];
        }
    }
    /* V = U^-1 (upper) into M[:nv], rows from the last: V[i] = (e_i - sum_{k>i} U[i][k] V[k]) / U[i][i] */
    for (int i = nv - 1; i >= 0; --i) {
        double *Vi = M + (size_t)i * nv;
        const double *Ui = U + (size_t)i * nv;
        for (int c = 0; c < nv; ++c) Vi[c] = 0.0;
        Vi[i] = 1.0;
        for (int k = i + 1; k < nv; ++k) {
            const double a = Ui[k];
            const double *Vk = M + (size_t)k * nv;
            for (int c = k; c < nv; ++c) Vi[c] -= a * Vk[c];
        }
        const double inv = 1.0 / Ui[i];
        for (int c = i; c < nv; ++c) Vi[c] *= inv;
    }
    for (int r = 0; r < nv; ++r)  /* Li = V' */
        for (int c = 0; c < nv; ++c) Li[(size_t)r * nv + c] = M[(size_t)c * nv + r];
    return 0;
}

/* fj_violation: the largest violation of the QP's bounds and rows by its solution v, the
   check of every RTI step before its torque is applied (CondensedQP.violation): av (nv +
   ncon) holds v in its first nv entries and gets the rows' values A v after them; lb, ub
   (nv + ncon) the bounds and the rows' bounds (+-inf where there is none). Returns 0 inside,
   NaN where an entry of v or of A v is not finite. Called through ctypes with
   the GIL kept (a few microseconds: releasing it would hand a worker thread the GIL). */
double fj_violation(int nv, int ncon, const double *A, double *av, const double *lb,
                    const double *ub)
{
    double m = 0.0;
    for (int i = 0; i < nv; ++i) {
        const double v = av[i];
        if (!isfinite(v)) return NAN;
        if (lb[i] - v > m) m = lb[i] - v;
        if (v - ub[i] > m) m = v - ub[i];
    }
    for (int j = 0; j < ncon; ++j) {
        const double *r = A + (size_t)j * nv;
        double s = 0.0;
        for (int i = 0; i < nv; ++i) s += r[i] * av[i];
        av[nv + j] = s;
        if (!isfinite(s)) return NAN;  /* (an overflow) */
        if (lb[nv + j] - s > m) m = lb[nv + j] - s;
        if (s - ub[nv + j] > m) m = s - ub[nv + j];
    }
    return m;
}

/* The paced loop's busy wait (sim.realtime_wait: spin_c; flexjoint.experiments.pacing):
   returns after `seconds` of the monotonic clock. Each turn only reads the clock (the vDSO on
   Linux: no system call), so the CPU enters no kernel and keeps the loop's caches and branch
   history (a Python spin of time.sleep(0) calls arms a timer in each: on a VM, an exit to the
   host each time). Called through ctypes, which releases Python's GIL for the call: a worker
   thread runs meanwhile. No PAUSE instruction: on a VM a loop of them exits to the host too
   (pause-loop exiting). */
void fj_spin_for(double seconds)
{
    struct timespec t0, t;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    do {
        clock_gettime(CLOCK_MONOTONIC, &t);
    } while ((double)(t.tv_sec - t0.tv_sec) + 1e-9 * (double)(t.tv_nsec - t0.tv_nsec) < seconds);
}
