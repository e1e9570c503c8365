/* Condensing of the RTI's multiple-shooting QP onto the inputs, in one C call.
 *
 * The same three sweeps as the numpy form in rti.py (RtiSolver._condense_numpy), written as
 * plain loops so that none of the ~100 small-matrix calls per step pays an interpreter's
 * overhead, and the zero upper block triangle is never multiplied:
 *
 *   forward   S_{k+1} = [A_k | d_k] [S_k; e_0],  the B_k block appended     (S_k: nx x C)
 *   backward  P_k = W_k + At_k^T P_{k+1} At_k on the augmented state [x; 1]  (n = nx + 1)
 *   rows      [q_i | Q_i,:] = B_i^T P_{i+1}[:nx, :] [S_{i+1}; e_0]
 *
 * with C = 1 + nu N columns (the affine column, then du_0 .. du_{N-1}), At_k = [[A_k, d_k],
 * [0, 1]], d_k = f(x_k, u_k) - x_{k+1} and W_k = w_k [[H_k, g_k], [g_k^T, 0]].
 *
 * Layouts (row-major, as the numpy buffers): At (n1, nx, nx) holds A_k^T, Bt (n1, nu, nx)
 * holds B_k^T, Hc (n1, nx, nx), g, xn, X (n1, nx), x0 (nx), wt (n1); outputs Z (n1, n, C)
 * whose row nx is e_0, P (n1, n, n) and Qbuf (N, nu, C); work holds 3 n^2 + nu n doubles. Entries of Z and Qbuf above the
 * block triangle are never written: the caller allocates them zero once.
 *
 * Portable C99. It is compiled for the machine it runs on (-march=native: the 4 x 8 register
 * blocks below then become AVX2/FMA code where the CPU has it); the cached library's name
 * carries a hash of the CPU's identity, so another machine sharing the cache builds its own.
 */
#include <string.h>

/* One block of W columns (W = 8 or 4, or the last few) of the product below: NR x W
 * accumulators held in registers over the whole sum, so each load of z feeds NR multiply-adds;
 * an m whose NR coefficients are all zero (the structural zeros of A_k) is skipped. */
static inline __attribute__((always_inline)) void
gemm_blk(const int NR, const int W, double *restrict out, long os, const double *restrict a, long as,
         const double *restrict z, long zs, int K, int accumulate)
{
    double acc[4][8] = {{0.0}};
    for (int m = 0; m < K; ++m) {
        const double *am = a + m * as, *zm = z + m * zs;
        int any = 0;
        for (int i = 0; i < NR; ++i) any |= am[i] != 0.0;
        if (!any) continue;
        for (int i = 0; i < NR; ++i)
            for (int j = 0; j < W; ++j) acc[i][j] += am[i] * zm[j];
    }
    for (int i = 0; i < NR; ++i) {
        double *o = out + i * os;
        if (accumulate)
            for (int j = 0; j < W; ++j) o[j] += acc[i][j];
        else
            for (int j = 0; j < W; ++j) o[j] = acc[i][j];
    }
}

/* out[i][c] (+)= sum_{m < K} a[m as + i] z[m zs + c] for the rows i < NR (NR <= 4) and columns
 * c < len of out (row stride os): a product A^T Z with A's rows read NR coefficients at a time,
 * in column blocks of 8, then 4, then one at a time. NR is a literal at every call site. */
static inline __attribute__((always_inline)) void
gemm_tn(const int NR, double *restrict out, long os, const double *restrict a, long as,
        const double *restrict z, long zs, int K, int len, int accumulate)
{
    int c0 = 0;
    for (; c0 + 8 <= len; c0 += 8) gemm_blk(NR, 8, out + c0, os, a, as, z + c0, zs, K, accumulate);
    if (c0 + 4 <= len) {
        gemm_blk(NR, 4, out + c0, os, a, as, z + c0, zs, K, accumulate);
        c0 += 4;
    }
    for (; c0 < len; ++c0) gemm_blk(NR, 1, out + c0, os, a, as, z + c0, zs, K, accumulate);
}

/* gemm_tn over all rows r < nr, in blocks of four (the last block smaller) */
static void gemm_rows(double *out, long os, int nr, const double *a, long as, const double *z, long zs, int K,
                      int len, int accumulate)
{
    int r0 = 0;
    for (; r0 + 4 <= nr; r0 += 4) gemm_tn(4, out + r0 * os, os, a + r0, as, z, zs, K, len, accumulate);
    switch (nr - r0) {
    case 3: gemm_tn(3, out + r0 * os, os, a + r0, as, z, zs, K, len, accumulate); break;
    case 2: gemm_tn(2, out + r0 * os, os, a + r0, as, z, zs, K, len, accumulate); break;
    case 1: gemm_tn(1, out + r0 * os, os, a + r0, as, z, zs, K, len, accumulate); break;
    default: break;
    }
}

int eshpc_condense(int N, int nx, int nu, const double *At, const double *Bt, const double *Hc,
                   const double *g, const double *xn, const double *X, const double *x0,
                   const double *wt, double *Z, double *P, double *Qbuf, double *work)
{
    const int n = nx + 1, C = 1 + nu * N, n1 = N + 1;
    const long zs = (long)n * C, ps = (long)n * n;
    if (N < 1 || nx < 1 || nu < 1) return -1;
    double *Ad = work;          /* n x n: [[A_k, d_k], [0, 1]] */
    double *T = work + ps;      /* n x n */
    double *PB = work + 2 * ps; /* nu x n */
    double *Um = work + 2 * ps + nu * n; /* n x n */

    /* forward sweep: Z[0] = [x0 - X_0, 0 ...; e_0] */
    for (int r = 0; r < nx; ++r) Z[(long)r * C] = x0[r] - X[r];
    for (int k = 0; k < n1; ++k) Z[k * zs + (long)nx * C] = 1.0;
    for (int k = 0; k < N; ++k) {
        const int c = 1 + nu * k;
        const double *Zk = Z + k * zs, *A = At + (long)k * nx * nx, *B = Bt + (long)k * nu * nx;
        double *Zn = Z + (k + 1) * zs;
        /* S_{k+1}[:, :c] = A_k [S_k[:, :c]] (A_k[r, m] = At[k][m][r]), then + d_k, then B_k */
        gemm_rows(Zn, C, nx, A, nx, Zk, C, nx, c, 0);
        for (int r = 0; r < nx; ++r) {
            double *out = Zn + (long)r * C;
            out[0] += xn[k * nx + r] - X[(k + 1) * nx + r];
            for (int i = 0; i < nu; ++i) out[c + i] = B[i * nx + r];
        }
    }

    /* backward sweep on the augmented state: P_N = W_N, P_k = W_k + Ad^T P_{k+1} Ad */
    for (int k = N; k >= 1; --k) {
        double *Pk = P + k * ps;
        const double w = wt[k], *H = Hc + (long)k * nx * nx, *gk = g + k * nx;
        for (int r = 0; r < nx; ++r) {
            for (int c2 = 0; c2 < nx; ++c2) Pk[r * n + c2] = w * H[r * nx + c2];
            Pk[r * n + nx] = w * gk[r];
            Pk[nx * n + r] = w * gk[r];
        }
        Pk[nx * n + nx] = 0.0;
        if (k == N) continue;
        const double *A = At + (long)k * nx * nx, *Pn = P + (k + 1) * ps;
        for (int m = 0; m < nx; ++m) {
            for (int c2 = 0; c2 < nx; ++c2) Ad[m * n + c2] = A[c2 * nx + m];
            Ad[m * n + nx] = xn[k * nx + m] - X[(k + 1) * nx + m];
        }
        memset(Ad + nx * n, 0, sizeof(double) * nx);
        Ad[nx * n + nx] = 1.0;
        /* U = Ad^T P_{k+1}, T = U^T = P_{k+1} Ad (P is symmetric),
         * P_k += Ad^T T: both products run over Ad's entries, so its zeros are skipped */
        gemm_rows(Um, n, n, Ad, n, Pn, n, n, n, 0);  /* U = Ad^T P_{k+1} */
        for (int r = 0; r < n; ++r)
            for (int c2 = 0; c2 < n; ++c2) T[c2 * n + r] = Um[r * n + c2];
        gemm_rows(Pk, n, n, Ad, n, T, n, n, n, 1);   /* P_k += Ad^T T */
    }

    /* rows of the condensed Hessian and gradient: Qbuf[i] = B_i^T P_{i+1}[:nx, :] Z[i+1] */
    for (int i = 0; i < N; ++i) {
        const double *B = Bt + (long)i * nu * nx, *Pn = P + (i + 1) * ps, *Zn = Z + (i + 1) * zs;
        const int c = 1 + nu * (i + 1);
        memset(PB, 0, sizeof(double) * nu * n);
        for (int a = 0; a < nu; ++a)
            for (int m = 0; m < nx; ++m) {
                const double b = B[a * nx + m], *pm = Pn + m * n;
                double *pa = PB + a * n;
                for (int c2 = 0; c2 < n; ++c2) pa[c2] += b * pm[c2];
            }
        /* Qbuf[i][a, :] = sum_m PB[a, m] Z[i+1][m, :] (PB transposed: nu contiguous coefficients) */
        double *out = Qbuf + (long)i * nu * C, *PBt = Um;
        for (int a = 0; a < nu; ++a)
            for (int m = 0; m < n; ++m) PBt[m * nu + a] = PB[a * n + m];
        gemm_rows(out, C, nu, PBt, nu, Zn, C, nx, c, 0);
        for (int a = 0; a < nu; ++a) out[(long)a * C] += PB[a * n + nx]; /* the e_0 row of Z */
    }
    return 0;
}
