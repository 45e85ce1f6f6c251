/* Generic batch driver for the CasADi-generated functions in the same library, and a one-argument
 * trampoline for single calls from Python.
 *
 * gbmpc_map calls f n times; call k reads input i at arg[i] + k*arg_stride[i] and writes output j at
 * res[j] + k*res_stride[j] (a stride of 0 broadcasts one value to every call). It returns 0 when all
 * calls succeed, otherwise 1 + the index of the first failing call (capped at INT_MAX), or
 * -1 when the function has more inputs or outputs than GBMPC_MAP_MAX_ARG.
 *
 * gbmpc_map_until is gbmpc_map from call `start` on that stops after the first call whose output `out`
 * (m entries) lies within bounds: lo[i] < y[i] (strict[i]) or lo[i] <= y[i], and y[i] <= hi[i], for
 * every i (NaN is never within). It returns that call's index, n when none is, or what gbmpc_map would
 * for a failure (-1 - 1 - k for call k, so any negative value is an error). The level-2/3 search checks
 * its ranked candidates with it in one C call and stops at the first feasible one.
 *
 * casadi_int and casadi_real come from the generated header, so the types always match.
 */
#include <limits.h>

#include "gbmpc_model.h"

#define GBMPC_MAP_MAX_ARG 64

typedef int (*gbmpc_fn)(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w,
                        int mem);

/* One call's prebound arguments: ctypes calls a one-pointer function about 0.25 us faster than the
 * five-argument generated one, which is most of the runtime's per-call cost. */
typedef struct {
  gbmpc_fn f;
  const casadi_real** arg;
  casadi_real** res;
  casadi_int* iw;
  casadi_real* w;
  int mem;
} gbmpc_call_t;

int gbmpc_call(const gbmpc_call_t* c);
int gbmpc_map_max_arg(void);
int gbmpc_map(gbmpc_fn f, casadi_int n, casadi_int n_in, const casadi_real** arg,
              const casadi_int* arg_stride, casadi_int n_out, casadi_real** res,
              const casadi_int* res_stride, casadi_int* iw, casadi_real* w);

casadi_int gbmpc_map_until(gbmpc_fn f, casadi_int start, casadi_int n, casadi_int n_in,
                            const casadi_real** arg, const casadi_int* arg_stride, casadi_int n_out,
                            casadi_real** res, const casadi_int* res_stride, casadi_int* iw, casadi_real* w,
                            casadi_int out, casadi_int m, const casadi_real* lo, const int* strict,
                            const casadi_real* hi);

int gbmpc_call(const gbmpc_call_t* c) { return c->f(c->arg, c->res, c->iw, c->w, c->mem); }

int gbmpc_map_max_arg(void) { return GBMPC_MAP_MAX_ARG; }

int gbmpc_map(gbmpc_fn f, casadi_int n, casadi_int n_in, const casadi_real** arg,
              const casadi_int* arg_stride, casadi_int n_out, casadi_real** res,
              const casadi_int* res_stride, casadi_int* iw, casadi_real* w) {
  const casadi_real* a[GBMPC_MAP_MAX_ARG];
  casadi_real* r[GBMPC_MAP_MAX_ARG];
  casadi_int i, k;
  if (n_in < 0 || n_out < 0 || n_in > GBMPC_MAP_MAX_ARG || n_out > GBMPC_MAP_MAX_ARG) return -1;
  /* Entries past n_in/n_out stay null: CasADi reads a null input as zeros and skips a null output. */
  for (i = 0; i < GBMPC_MAP_MAX_ARG; ++i) {
    a[i] = 0;
    r[i] = 0;
  }
  for (k = 0; k < n; ++k) {
    for (i = 0; i < n_in; ++i) a[i] = arg[i] ? arg[i] + k * arg_stride[i] : 0;
    for (i = 0; i < n_out; ++i) r[i] = res[i] ? res[i] + k * res_stride[i] : 0;
    if (f(a, r, iw, w, 0)) return k < INT_MAX ? (int)(k + 1) : INT_MAX;
  }
  return 0;
}

casadi_int gbmpc_map_until(gbmpc_fn f, casadi_int start, casadi_int n, casadi_int n_in,
                            const casadi_real** arg, const casadi_int* arg_stride, casadi_int n_out,
                            casadi_real** res, const casadi_int* res_stride, casadi_int* iw, casadi_real* w,
                            casadi_int out, casadi_int m, const casadi_real* lo, const int* strict,
                            const casadi_real* hi) {
  const casadi_real* a[GBMPC_MAP_MAX_ARG];
  casadi_real* r[GBMPC_MAP_MAX_ARG];
  casadi_int i, k;
  if (n_in < 0 || n_out < 0 || n_in > GBMPC_MAP_MAX_ARG || n_out > GBMPC_MAP_MAX_ARG || out < 0 ||
      out >= n_out || !res[out] || start < 0)
    return -1;
  for (i = 0; i < GBMPC_MAP_MAX_ARG; ++i) {
    a[i] = 0;
    r[i] = 0;
  }
  for (k = start; k < n; ++k) {
    const casadi_real* y;
    int ok = 1;
    for (i = 0; i < n_in; ++i) a[i] = arg[i] ? arg[i] + k * arg_stride[i] : 0;
    for (i = 0; i < n_out; ++i) r[i] = res[i] ? res[i] + k * res_stride[i] : 0;
    if (f(a, r, iw, w, 0)) return -2 - k;
    y = r[out];
    for (i = 0; i < m && ok; ++i)
      ok = (strict[i] ? lo[i] < y[i] : lo[i] <= y[i]) && y[i] <= hi[i];
    if (ok) return k;
  }
  return n;
}
