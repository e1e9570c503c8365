/* Condensing of the RTI's multiple-shooting QP onto the inputs, its least-distance form and
 * the step back, in C calls per step: eshpc_condense, eshpc_ldp, eshpc_apply, and
 * eshpc_shift for the next step's warm start (the last three at the end of this file).
 *
 * eshpc_condense runs the same three sweeps as the numpy form in rti.py
 * (RtiSolver._condense_numpy), written as plain loops so that none of the ~100 small-matrix
 * calls per step pays an interpreter's overhead, and the zero upper block triangle is never
 * multiplied:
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
 * Portable C99, compiled with the flags of eshpc.numerics: by default for plain x86-64 with
 * -ffp-contract=off (and -mavx2 where the CPU has it, which rounds the same), so it gives the same
 * bits on any CPU. Only ESHPC_NUMERICS=native builds it with -march=native (the 4 x 8 register
 * blocks below then become AVX2/FMA code); that library's name carries a hash of the CPU's
 * identity, so another machine sharing the cache builds its own.
 */
#include <math.h>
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
        if (accumulate > 0)
            for (int j = 0; j < W; ++j) o[j] += acc[i][j];
        else if (accumulate < 0)
            for (int j = 0; j < W; ++j) o[j] -= acc[i][j];
        else
            for (int j = 0; j < W; ++j) o[j] = acc[i][j];
    }
}

/* out[i][c] (=, += or -= as accumulate is 0, > 0 or < 0) sum_{m < K} a[m as + i] z[m zs + c] for the rows i < NR (NR <= 4) and columns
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

/* ---- the condensed QP in least-distance form, and the step back ---------------------------
 *
 * eshpc_ldp turns the condensed QP (Qbuf from eshpc_condense, the CLF / CBF linearisations and
 * the rotor rows) into the data DAQP solves: with the Hessian H = U^T U (U upper triangular,
 * slacks' diagonal sqrt(qd)), z = U w makes the QP min |z|^2 / 2 + fz^T z subject to
 * bl <= M z <= bu, with M = A U^-1 and fz = U^-T f. eshpc_apply maps DAQP's z back
 * (w = U^-1 z) and moves the plan. Both are the numpy code of rti.py (RtiSolver._ldp_numpy,
 * _apply_numpy) in one call each, so the ~40 small array operations between the sweeps and
 * the QP pay no interpreter overhead. */

/* Q = U^T U for the symmetric positive definite n x n matrix whose upper triangle U holds on
 * entry (row-major, stride n); on return U's upper triangle is the factor. Only the upper
 * triangle is ever read. Right-looking in panels of four rows, each panel's update from the rows
 * above it one register-blocked product. Returns 0, or 1 + the row whose pivot is not positive. */
static int chol_upper(double *U, int n)
{
    for (int j0 = 0; j0 < n; j0 += 4) {
        const int w = n - j0 < 4 ? n - j0 : 4;
        if (j0 > 0) gemm_rows(U + (long)j0 * n + j0, n, w, U + j0, n, U + j0, n, j0, n - j0, -1);
        for (int a = 0; a < w; ++a) {
            const int r = j0 + a;
            double *ur = U + (long)r * n;
            for (int b = 0; b < a; ++b) {
                const double *ub = U + (long)(j0 + b) * n, f = ub[r];
                for (int c = r; c < n; ++c) ur[c] -= f * ub[c];
            }
            const double d = ur[r];
            if (!(d > 0.0)) return 1 + r;
            const double s = sqrt(d), inv = 1.0 / s;
            ur[r] = s;
            for (int c = r + 1; c < n; ++c) ur[c] *= inv;
        }
    }
    return 0;
}

/* Y := U^-T Y in place (forward substitution; Y is n x ncol, row-major). The first nfree columns
 * are dense; column nfree + r (r < nrot) is zero above row nus * (r / rps) -- a rotor row of
 * stage k only involves du_k -- so the rows of a panel only touch the columns that can be
 * nonzero there, and the entries outside them must be zero on entry. */
static void fwd_solve(const double *U, int n, double *Y, int ncol, int nfree, int rps, int nus)
{
    for (int i0 = 0; i0 < n; i0 += 4) {
        const int w = n - i0 < 4 ? n - i0 : 4;
        int len = nfree + rps * ((i0 + w - 1) / nus + 1);
        if (len > ncol) len = ncol;
        if (i0 > 0) gemm_rows(Y + (long)i0 * ncol, ncol, w, U + i0, n, Y, ncol, i0, len, -1);
        for (int a = 0; a < w; ++a) {
            const int r = i0 + a;
            double *yr = Y + (long)r * ncol;
            for (int b = 0; b < a; ++b) {
                const double f = U[(long)(i0 + b) * n + r], *yb = Y + (long)(i0 + b) * ncol;
                for (int c = 0; c < len; ++c) yr[c] -= f * yb[c];
            }
            const double inv = 1.0 / U[(long)r * n + r];
            for (int c = 0; c < len; ++c) yr[c] *= inv;
        }
    }
}

/* The least-distance QP of one RTI step.
 *
 * Sizes: nv = nu N inputs, nw = nv + 2 N variables (du, CLF slacks, CBF slacks), m = 4 N + nc + nb
 * rows [rotor (4 per stage); CLF nodes 0..nc-1; CBF nodes 1..nb], C = 1 + nv.
 * In: Z (N+1, nx+1, C) and Qbuf (nv, C) from eshpc_condense; rd (nv) added to Q's diagonal;
 * rw, U, Uref (nv): q += rw (U - Uref); clf (N+1), clf_x (N+1, nx), clf_u (N+1, nu), cbf (N+1),
 * cbf_x (N+1, nx); alloc (4, nu) maps an input to the rotor thrusts, in [tmin, tmax]; sqd, fd (2N)
 * the slacks' sqrt Hessian and linear cost. Aq (m, nw) holds the rotor rows (scaled) and the slack
 * columns' zeros on entry; the CLF / CBF rows are written (as rti.py's numpy code writes them).
 * Out: Aq's CLF / CBF rows, bu, bl (nw + m; the first nw, the variables' own bounds, untouched),
 * M (m, nw; zero outside the entries written here on the first call), fz (nw), Uf (nv, nv) the
 * factor, Y (nv, nc + nb + 1 + 4N) work. Returns 0; 1 if the data are not finite; 2 + r if
 * Q's pivot r is not positive. */
int eshpc_ldp(int N, int nx, int nu, int nc, int nb, const double *Z, const double *Qbuf, const double *rd,
              const double *rw, const double *U, const double *Uref, const double *clf, const double *clf_x,
              const double *clf_u, const double *cbf, const double *cbf_x, const double *alloc,
              const double *rscale, double tmin, double tmax, const double *sqd, const double *fd,
              double *Aq, double *bu, double *bl, double *M, double *fz, double *Uf, double *Y)
{
    const int n = nx + 1, C = 1 + nu * N, nv = nu * N, nw = nv + 2 * N, nrot = 4 * N;
    const int nfree = nc + nb + 1, ncol = nfree + nrot;
    const long zs = (long)n * C;
    if (N < 1 || nx < 1 || nu < 1 || nc < 0 || nc > N || nb < 0 || nb > N) return -1;
    double sum = 0.0; /* NaN and inf propagate; an overflowing sum of finite entries is a diverged plan too */
    memset(Y, 0, sizeof(double) * nv * ncol);
    /* Q's upper triangle from the lower one written by the sweeps, plus the step damping */
    for (int r = 0; r < nv; ++r) {
        double *ur = Uf + (long)r * nv;
        for (int c = r; c < nv; ++c) {
            const double v = Qbuf[(long)c * C + 1 + r];
            sum += v;
            ur[c] = v;
        }
        ur[r] += rd[r];
        const double q = Qbuf[(long)r * C] + rw[r] * (U[r] - Uref[r]);
        sum += q;
        Y[(long)r * ncol + nc + nb] = q;
    }
    /* rotor rows: bounds on the thrusts of u_k + du_k; Y's rotor columns are Aq's rows, transposed */
    for (int k = 0; k < N; ++k)
        for (int a = 0; a < 4; ++a) {
            const int row = 4 * k + a;
            double t = 0.0;
            for (int j = 0; j < nu; ++j) t += alloc[a * nu + j] * U[k * nu + j];
            bu[nw + row] = (tmax - t) * rscale[row];
            bl[nw + row] = (tmin - t) * rscale[row];
            sum += bu[nw + row] + bl[nw + row];
            for (int j = 0; j < nu; ++j) Y[(long)(k * nu + j) * ncol + nfree + row] = Aq[(long)row * nw + k * nu + j];
        }
    /* CLF rows (nodes 0..nc-1): clf_k + clf_x (S_k du + m_k) + clf_u du_k - d_k <= 0, and CBF rows
     * (nodes 1..nb): cbf_k + cbf_x (S_k du + m_k) + d_k >= 0; each divided by the norm of its
     * [du, slack] gradient. S_k's columns beyond 1 + nu k are zero (du_j, j >= k, do not reach x_k). */
    for (int t = 0; t < nc + nb; ++t) {
        const int isclf = t < nc, k = isclf ? t : t - nc + 1, r = nrot + t;
        const double *gx = isclf ? clf_x + (long)k * nx : cbf_x + (long)k * nx;
        const double *Zk = Z + k * zs;
        double *ar = Aq + (long)r * nw;
        const int len = 1 + nu * k, lenu = isclf ? nu * (k + 1) : nu * k;
        double a0 = 0.0;
        for (int c = 0; c < lenu; ++c) ar[c] = 0.0;
        for (int mm = 0; mm < nx; ++mm) {
            const double gm = gx[mm], *zm = Zk + (long)mm * C;
            if (gm == 0.0) continue;
            a0 += gm * zm[0];
            for (int c = 1; c < len; ++c) ar[c - 1] += gm * zm[c];
        }
        if (isclf)
            for (int j = 0; j < nu; ++j) ar[nu * k + j] += clf_u[k * nu + j];
        double nn = 1.0;
        for (int c = 0; c < lenu; ++c) nn += ar[c] * ar[c];
        const double sc = 1.0 / sqrt(nn);
        for (int c = 0; c < lenu; ++c) {
            ar[c] *= sc;
            sum += ar[c];
            Y[(long)c * ncol + t] = ar[c];
        }
        if (isclf) {
            ar[nv + k] = -sc;
            bu[nw + r] = -(clf[k] + a0) * sc;
            sum += bu[nw + r] - sc;
        } else {
            ar[nv + N + t - nc] = sc;
            bl[nw + r] = -(cbf[k] + a0) * sc;
            sum += bl[nw + r] + sc;
        }
    }
    if (!isfinite(sum)) return 1;
    const int rc = chol_upper(Uf, nv);
    if (rc) return 1 + rc;
    fwd_solve(Uf, nv, Y, ncol, nfree, 4, nu);
    /* M = [A_u U^-1 | A_s / sqrt(qd)] (A_u U^-1 = Y^T by rows), fz = [U^-T q, fd / sqrt(qd)] */
    for (int i = 0; i < nv; ++i) {
        const double *yi = Y + (long)i * ncol;
        for (int rr = 0; rr < nrot; ++rr) M[(long)rr * nw + i] = yi[nfree + rr];
        for (int t = 0; t < nc + nb; ++t) M[(long)(nrot + t) * nw + i] = yi[t];
        fz[i] = yi[nc + nb];
    }
    for (int t = 0; t < nc; ++t) M[(long)(nrot + t) * nw + nv + t] = Aq[(long)(nrot + t) * nw + nv + t] / sqd[t];
    for (int t = 0; t < nb; ++t)
        M[(long)(nrot + nc + t) * nw + nv + N + t] = Aq[(long)(nrot + nc + t) * nw + nv + N + t] / sqd[N + t];
    for (int j = 0; j < 2 * N; ++j) fz[nv + j] = fd[j] / sqd[j];
    return 0;
}

/* q (4 entries) scaled to unit norm, as rti.py's _normalize_quaternions does each node's */
static void unit_quaternion(double *q)
{
    double s = 0.0;
    for (int j = 0; j < 4; ++j) s += q[j] * q[j];
    s = 1.0 / sqrt(s);
    for (int j = 0; j < 4; ++j) q[j] *= s;
}

/* The step back from DAQP's z: w = [U^-1 z_u, z_s / sqrt(qd)] into sol (nw), then the plan
 * moves: U += du, X_k += S_k du + m_k (Z's rows), and each node's quaternion (state entries
 * q0 .. q0+3) is scaled back to unit norm. */
int eshpc_apply(int N, int nx, int nu, int q0, const double *Uf, const double *z, const double *sqd,
                const double *Z, double *sol, double *U, double *X)
{
    const int n = nx + 1, C = 1 + nu * N, nv = nu * N;
    const long zs = (long)n * C;
    if (N < 1 || nx < 1 || nu < 1 || q0 < 0 || q0 + 4 > nx) return -1;
    for (int r = nv - 1; r >= 0; --r) {
        const double *ur = Uf + (long)r * nv;
        double v = z[r];
        for (int c = r + 1; c < nv; ++c) v -= ur[c] * sol[c];
        sol[r] = v / ur[r];
    }
    for (int j = 0; j < 2 * N; ++j) sol[nv + j] = z[nv + j] / sqd[j];
    for (int i = 0; i < nv; ++i) U[i] += sol[i];
    for (int k = 0; k <= N; ++k) {
        const double *Zk = Z + k * zs;
        double *x = X + (long)k * nx;
        const int len = 1 + nu * k;
        for (int mm = 0; mm < nx; ++mm) {
            const double *zm = Zk + (long)mm * C;
            double v = zm[0];
            for (int c = 1; c < len; ++c) v += zm[c] * sol[c - 1];
            x[mm] += v;
        }
        unit_quaternion(x + q0);
    }
    return 0;
}

/* The plan moved forward by `fraction` of a stage for the next step's warm start (rti.py's
 * RtiSolver.shift, the numpy form): node k takes the linear interpolation at k + fraction
 * between nodes i = min(floor(k + fraction), N) and min(i + 1, N), the inputs likewise over
 * 0..N-1 (the last node, and the last input, held); each quaternion is scaled to unit norm.
 * X, Xn: (N+1, nx); U, Un: (N, nu). */
int eshpc_shift(int N, int nx, int nu, int q0, double fraction, const double *X, const double *U, double *Xn,
                double *Un)
{
    if (N < 1 || nx < 1 || nu < 1 || q0 < 0 || q0 + 4 > nx || !(fraction >= 0.0)) return -1;
    for (int k = 0; k <= N; ++k) {
        const double idx = k + fraction, fl = floor(idx);
        const int i = fl < N ? (int)fl : N, j = i + 1 < N ? i + 1 : N;
        const double a = idx - i, b = 1.0 - a;
        const double *xi = X + (long)i * nx, *xj = X + (long)j * nx;
        double *xn = Xn + (long)k * nx;
        for (int m = 0; m < nx; ++m) xn[m] = b * xi[m] + a * xj[m];
        unit_quaternion(xn + q0);
        if (k == N) break;
        const int iu = i < N - 1 ? i : N - 1, ju = iu + 1 < N - 1 ? iu + 1 : N - 1;
        const double *ui = U + (long)iu * nu, *uj = U + (long)ju * nu;
        double *un = Un + (long)k * nu;
        for (int m = 0; m < nu; ++m) un[m] = b * ui[m] + a * uj[m];
    }
    return 0;
}
