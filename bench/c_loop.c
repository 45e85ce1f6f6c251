/* Pure-C cost of one generated function: dlopen the library, call <name> in a tight loop.
 *
 * usage: c_loop LIBRARY NAME ITERATIONS TRIALS < inputs
 * stdin holds the values of all inputs in the manifest's order, each column-major, whitespace
 * separated. Prints one line per trial: nanoseconds per call. Exit status 2 on a usage or load error.
 */
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

typedef long long int casadi_int;
typedef int (*fn_t)(const double** arg, double** res, casadi_int* iw, double* w, int mem);
typedef int (*work_t)(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w);
typedef casadi_int (*count_t)(void);
typedef const casadi_int* (*sparsity_t)(casadi_int i);

static void* sym(void* lib, const char* name, const char* suffix) {
  char buf[256];
  void* p;
  snprintf(buf, sizeof buf, "%s%s", name, suffix);
  p = dlsym(lib, buf);
  if (!p) {
    fprintf(stderr, "c_loop: symbol %s not found\n", buf);
    exit(2);
  }
  return p;
}

/* CasADi's compressed sparsity: {nrow, ncol, 1} is dense, else {nrow, ncol, colind..., row...}. */
static casadi_int nnz(const casadi_int* sp) { return sp[2] == 1 ? sp[0] * sp[1] : sp[2 + sp[1]]; }

static double now(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

int main(int argc, char** argv) {
  void* lib;
  fn_t f;
  casadi_int sz_arg, sz_res, sz_iw, sz_w, n_in, n_out, i, j;
  long iterations, trials, k, t;
  const double** arg;
  double** res;
  casadi_int* iw;
  double* w;
  volatile double sink = 0;
  if (argc != 5) {
    fprintf(stderr, "usage: c_loop LIBRARY NAME ITERATIONS TRIALS < inputs\n");
    return 2;
  }
  lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
  if (!lib) {
    fprintf(stderr, "c_loop: %s\n", dlerror());
    return 2;
  }
  iterations = atol(argv[3]);
  trials = atol(argv[4]);
  *(void**)(&f) = sym(lib, argv[2], "");
  {
    work_t work;
    count_t c_in, c_out;
    *(void**)(&work) = sym(lib, argv[2], "_work");
    *(void**)(&c_in) = sym(lib, argv[2], "_n_in");
    *(void**)(&c_out) = sym(lib, argv[2], "_n_out");
    if (work(&sz_arg, &sz_res, &sz_iw, &sz_w)) return 2;
    n_in = c_in();
    n_out = c_out();
  }
  arg = calloc((size_t)sz_arg, sizeof *arg);
  res = calloc((size_t)sz_res, sizeof *res);
  iw = calloc((size_t)sz_iw + 1, sizeof *iw);
  w = calloc((size_t)sz_w + 1, sizeof *w);
  {
    sparsity_t sp_in, sp_out;
    *(void**)(&sp_in) = sym(lib, argv[2], "_sparsity_in");
    *(void**)(&sp_out) = sym(lib, argv[2], "_sparsity_out");
    for (i = 0; i < n_in; ++i) {
      casadi_int m = nnz(sp_in(i));
      double* a = calloc((size_t)m, sizeof *a);
      for (j = 0; j < m; ++j) {
        if (scanf("%lf", &a[j]) != 1) {
          fprintf(stderr, "c_loop: too few input values on stdin\n");
          return 2;
        }
      }
      arg[i] = a;
    }
    for (i = 0; i < n_out; ++i) res[i] = calloc((size_t)nnz(sp_out(i)), sizeof(double));
  }
  for (t = 0; t < trials; ++t) {
    double t0 = now(), t1;
    for (k = 0; k < iterations; ++k) {
      if (f(arg, res, iw, w, 0)) return 1;
    }
    t1 = now();
    sink += res[0][0];
    printf("%.3f\n", 1e9 * (t1 - t0) / (double)iterations);
  }
  return sink != sink ? 1 : 0;
}
