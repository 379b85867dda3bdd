// The SE GP-FL-DCE pass's per-point work written by hand with GCC's 8-double vector types, to
// measure what a hand-written kernel would buy over the numba pass (benchmarks/README.md, fifth
// round of #10) and what limits it. Not part of the library. Three builds of the same sums on
// synthetic data of the iiwa's sizes (7 outputs, 14 exponent inputs, 9 weight rows, N = 5000,
// blocks of 512 points), each timed as the median of 400 calls with EVICT_MB of other memory read
// before each call:
//   rows         the numba pass's layout (one row per input and weight) and exp;
//   interleaved  the same with each point's 14 inputs and 9 weights adjacent (2 streams per
//                output instead of 23);
//   narrow rows  the rows with both exponentials as polynomials on narrow ranges (every block
//                taken narrow: the data keep every exponent within them), the exp's own degree-11
//                polynomial and a degree-8 fit on +-0.125 (gpfl_drake/fastpath/_sekernel.py's
//                EXP_POLYNOMIAL; the fit as in benchmarks/README.md).
//
//   gcc -O3 -march=native -mprefer-vector-width=512 -ffp-contract=fast -o /tmp/c_kernel_dce benchmarks/c_kernel_dce.c -lm
//   taskset -c 1 /tmp/c_kernel_dce 4     # EVICT_MB = 4; 0: warm
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <stdint.h>
#include <time.h>
#include <math.h>
typedef double v8d __attribute__((vector_size(64)));
typedef int64_t v8l __attribute__((vector_size(64)));
#define NJ 7
#define NQ 7
#define D 14
#define NW 9
#define NPTS 5000
#define NB8 ((NPTS + 7) / 8)
#define BLK 512
static const double P[12] = {2.5110037721946562e-08, 2.7632639789868395e-07, 2.7557240918265525e-06, 2.480148548192088e-05,
  0.00019841269890047406, 0.0013888888952315155, 0.008333333333319601, 0.04166666666648809, 0.1666666666666668, 0.5000000000000019, 1.0, 1.0};
static inline v8d vexp(v8d x) {
  const double shift = 1.5 * 4503599627370496.0 + 1023.0;
  v8d y = (v8d)(((v8l)(x < -700.0) & (v8l)((v8d){0} - 700.0)) | (~(v8l)(x < -700.0) & (v8l)x));
  v8d t = y * 1.4426950408889634 + shift;
  v8d kf = t - shift;
  v8d r = (y - kf * 6.93147180369123816490e-01) - kf * 1.90821492927058770002e-10;
  v8d p = (v8d){0} + P[0];
  for (int i = 1; i < 12; i++) p = p * r + P[i];
  v8l bits = ((v8l)t) << 52;
  return p * (v8d)bits;
}
static inline v8d ld(const double *p) { v8d v; memcpy(&v, p, 64); return v; }
static inline double hsum(v8d v) { double s = 0; for (int i = 0; i < 8; i++) s += v[i]; return s; }
static const double PV[9] = {2.481127716138855e-05, 0.0001985096004518549, 0.00138888877532927, 0.008333332197684121,
  0.04166666666715956, 0.16666666667159585, 0.49999999999999944, 0.9999999999999942, 1.0};
static inline v8d pq(v8d r) { v8d p = (v8d){0} + P[0]; for (int i = 1; i < 12; i++) p = p * r + P[i]; return p; }
static inline v8d pv(v8d r) { v8d p = (v8d){0} + PV[0]; for (int i = 1; i < 9; i++) p = p * r + PV[i]; return p; }
// rows: U[D][N], H[J][NW][N] (8 rows of H then Pn as row 8). narrow: both exponentials as the
// polynomials on centred exponents (every block narrow; here the centres are 0); a constant
// argument, so each caller gets its own specialised loop.
static inline void dce_rows_as(const double *z, const double *c, const double *U, const double *H, double *acc, const int narrow) {
  memset(acc, 0, sizeof(double) * NJ * NW);
  for (int b0 = 0; b0 < NPTS; b0 += BLK) {
    int b1 = b0 + BLK < NPTS ? b0 + BLK : NPTS;
    for (int j = 0; j < NJ; j++) {
      v8d t[NW] = {0};
      const double *zj = z + j * D;
      for (int k = b0; k + 8 <= b1; k += 8) {
        v8d e = (v8d){0} + c[2 * j], g = (v8d){0} + c[2 * j + 1];
        for (int d = 0; d < NQ; d++) e += zj[d] * ld(U + d * NPTS + k);
        for (int d = NQ; d < D; d++) g += zj[d] * ld(U + d * NPTS + k);
        v8d a = narrow ? pq(e) : vexp(e);
        for (int i = 0; i < NW - 1; i++) t[i] += a * ld(H + (j * NW + i) * NPTS + k);
        t[NW - 1] += (narrow ? a * pv(g) : vexp(g + e)) * ld(H + (j * NW + NW - 1) * NPTS + k);
      }
      for (int i = 0; i < NW; i++) acc[j * NW + i] += hsum(t[i]);
    }
  }
}
void dce_rows(const double *z, const double *c, const double *U, const double *H, double *acc) { dce_rows_as(z, c, U, H, acc, 0); }
void dce_narrow(const double *z, const double *c, const double *U, const double *H, double *acc) { dce_rows_as(z, c, U, H, acc, 1); }
// interleaved: Ui[NB8][D][8], Hi[J][NB8][NW][8]
void dce_inter(const double *z, const double *c, const double *Ui, const double *Hi, double *acc) {
  memset(acc, 0, sizeof(double) * NJ * NW);
  for (int g0 = 0; g0 < NB8; g0 += BLK / 8) {
    int g1 = g0 + BLK / 8 < NB8 ? g0 + BLK / 8 : NB8;
    for (int j = 0; j < NJ; j++) {
      v8d t[NW] = {0};
      const double *zj = z + j * D;
      for (int g = g0; g < g1; g++) {
        const double *u = Ui + (size_t)g * D * 8, *h = Hi + ((size_t)j * NB8 + g) * NW * 8;
        v8d e = (v8d){0} + c[2 * j], f = (v8d){0} + c[2 * j + 1];
        for (int d = 0; d < NQ; d++) e += zj[d] * ld(u + d * 8);
        for (int d = NQ; d < D; d++) f += zj[d] * ld(u + d * 8);
        f += e;
        v8d a = vexp(e);
        for (int i = 0; i < NW - 1; i++) t[i] += a * ld(h + i * 8);
        t[NW - 1] += vexp(f) * ld(h + (NW - 1) * 8);
      }
      for (int i = 0; i < NW; i++) acc[j * NW + i] += hsum(t[i]);
    }
  }
}

static double now(void) { struct timespec ts; clock_gettime(CLOCK_MONOTONIC, &ts); return ts.tv_sec + 1e-9 * ts.tv_nsec; }
static int cmp(const void *a, const void *b) { double x = *(double *)a, y = *(double *)b; return (x > y) - (x < y); }
int main(int argc, char **argv) {
  int evict = argc > 1 ? atoi(argv[1]) : 4;
  srand(1);
  double *U = aligned_alloc(64, sizeof(double) * D * NPTS), *H = aligned_alloc(64, sizeof(double) * NJ * NW * NPTS);
  double *Ui = aligned_alloc(64, sizeof(double) * D * NB8 * 8), *Hi = aligned_alloc(64, sizeof(double) * NJ * NW * NB8 * 8);
  memset(Ui, 0, sizeof(double) * D * NB8 * 8); memset(Hi, 0, sizeof(double) * NJ * NW * NB8 * 8);
  for (int i = 0; i < D * NPTS; i++) U[i] = (rand() / (double)RAND_MAX - 0.5);
  for (int i = 0; i < NJ * NW * NPTS; i++) H[i] = (rand() / (double)RAND_MAX - 0.5) * 1e4;
  for (int k = 0; k < NPTS; k++) for (int d = 0; d < D; d++) Ui[(k / 8) * D * 8 + d * 8 + k % 8] = U[d * NPTS + k];
  for (int j = 0; j < NJ; j++) for (int k = 0; k < NPTS; k++) for (int i = 0; i < NW; i++)
    Hi[((size_t)j * NB8 + k / 8) * NW * 8 + i * 8 + k % 8] = H[(j * NW + i) * NPTS + k];
  double z[NJ * D], c[2 * NJ];
  for (int i = 0; i < NJ * D; i++) z[i] = (rand() / (double)RAND_MAX - 0.5) * 0.06;  // |z.U| <= 7 * 0.03 * 0.5
  for (int j = 0; j < NJ; j++) { c[2 * j] = -0.05; c[2 * j + 1] = 0.0; }  // positions' exponent within +-0.16, velocities' within +-0.105
  size_t nj = (size_t)evict * (1 << 20) / 8; double *junk = malloc(sizeof(double) * (nj + 1)); for (size_t i = 0; i < nj; i++) junk[i] = 1.0;
  double a1[NJ * NW], a2[NJ * NW];
  dce_rows(z, c, U, H, a1); dce_inter(z, c, Ui, Hi, a2);
  double a3[NJ * NW]; dce_narrow(z, c, U, H, a3);
  double md = 0, mn = 0, big = 0;
  for (int i = 0; i < NJ * NW; i++) { md = fmax(md, fabs(a1[i] - a2[i])); mn = fmax(mn, fabs(a1[i] - a3[i])); big = fmax(big, fabs(a1[i])); }
  enum { CALLS = 400 };
  static double t1[CALLS], t2[CALLS], t3[CALLS]; volatile double sink = 0;
  for (int r = 0; r < CALLS; r++) {
    double s = 0; for (size_t i = 0; i < nj; i++) s += junk[i]; sink += s;
    double t0 = now(); dce_rows(z, c, U, H, a1); t1[r] = now() - t0;
    s = 0; for (size_t i = 0; i < nj; i++) s += junk[i]; sink += s;
    t0 = now(); dce_inter(z, c, Ui, Hi, a2); t2[r] = now() - t0;
    s = 0; for (size_t i = 0; i < nj; i++) s += junk[i]; sink += s;
    t0 = now(); dce_narrow(z, c, U, H, a2); t3[r] = now() - t0;
  }
  qsort(t3, CALLS, sizeof(double), cmp);
  qsort(t1, CALLS, sizeof(double), cmp); qsort(t2, CALLS, sizeof(double), cmp);
  printf("evict %d MB: rows %.1f us, interleaved %.1f us (%.3f), narrow rows %.1f us (%.3f); max |difference| from rows: interleaved %.1e, narrow %.1e (largest sum %.1e)\n",
         evict, t1[CALLS / 2] * 1e6, t2[CALLS / 2] * 1e6, t2[CALLS / 2] / t1[CALLS / 2], t3[CALLS / 2] * 1e6, t3[CALLS / 2] / t1[CALLS / 2], md, mn, big);
  return 0;
}
