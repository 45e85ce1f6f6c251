/* Generic batch driver for the CasADi-generated functions in the same library, and a one-argument
 * trampoline for single calls from Python.
 *
 * gbmpc_map calls f n times; call k reads input i at arg[i] + k*arg_stride[i] and writes output j at
 * res[j] + k*res_stride[j] (a stride of 0 broadcasts one value to every call). It returns 0 when all
 * calls succeed, otherwise 1 + the index of the first failing call (capped at INT_MAX), or
 * -1 when the function has more inputs or outputs than GBMPC_MAP_MAX_ARG.
 *
 * gbmpc_map_grid calls f n_outer x n_inner times, the inner index fastest: call (o, k) reads input i
 * at arg[i] + o*arg_outer[i] + k*arg_inner[i] and writes output j at res[j] + o*res_outer[j] +
 * k*res_inner[j]. It returns what gbmpc_map does, with call (o, k) counted as o*n_inner + k. The
 * robust design's sample probe calls a lane variant (codegen/lanes.py) with it: o a group of sample
 * robots, k a planned point.
 *
 * gbmpc_map_until is gbmpc_map from call `start` on that stops after the first call whose output `out`
 * (m entries) lies within bounds: lo[i] < y[i] (strict[i]) or lo[i] <= y[i], and y[i] <= hi[i], for
 * every i (NaN is never within). It returns that call's index, n when none is, or what gbmpc_map would
 * for a failure (-1 - 1 - k for call k, so any negative value is an error). The level-2/3 search checks
 * its ranked candidates with it in one C call and stops at the first feasible one.
 *
 * gbmpc_region_first is the online region check of rows start..n-1 (xf + 10 k, h[k], from xs) with an
 * early exit: the first row whose segment is within the limits, or n. It evaluates region_point at
 * both ends, then at the grid's points in order, and leaves a row at its first point outside them, so
 * an infeasible candidate costs a few points instead of all. Within the limits is what region_<mode>'s
 * margins and runtime.core.replanning's feasible say: lambda_y >= lim[0], CoP use <= lim[1], friction
 * <= lim[2] at every point, and at every interior point the clearance above the profile
 * (model/closed_loop.py region: height clr[0], quadratic ramp over clr[1] s from an end on the ground)
 * plus the tolerance lim[3] > 0; a NaN point counts as within, as the margins' fmin/fmax skip it. ix: the point's entries
 * (lambda_y, cop_use, friction, clearance) by position. Returns -2 - k when call k fails.
 *
 * gbmpc_normal_update is the online estimator's linearization (runtime/core/estimation.py). The first
 * n_new of slots[0..n-1] receive new samples, each formed from its raw row (contract.layouts.
 * ESTIMATOR_ROW, at the offsets row[0..4] of x0, x1, the torque, dt and the mode, row[5] entries a row:
 * the measured states at both ends of a tick, the torque applied over it, its length and the stance
 * mode): q, v = (x0 + x1) / 2 and u_hat = (v1 - v0) / dt go to qva (15 per slot), the torque to u
 * (5 per slot), the mode to md. Then, for every slot in order, it evaluates normal_rows_<mode> (f[0]
 * for mode L, f[1] for R) with the inputs p, dp, theta and scale shared, and lets the sample's [H | b]
 * (m estimated entries: m rows of m + 1, row-major) replace the contribution stored for the slot
 * (store: m (m + 1) per slot; sq_store: the squared residual) in the running sum HB. A sample with
 * an entry that is not finite contributes zero; a slot that comes twice adds nothing the second time.
 * It returns 0, or 1 + i when evaluation i fails (the sums then hold the samples before it).
 *
 * gbmpc_raw_pairs forms the estimator's raw rows (the row layout as above) from K measurements of
 * one stance mode (t, x: 10, u: 5 per row), preceded by `last` (t, x, u of the measurement before,
 * 16 entries) unless it is null: every consecutive pair dt_min < dt < dt_max apart counts, and
 * the counted ones whose running count (*count, updated) is a multiple of `every` become rows (mode
 * `right`: 0 L, 1 R) in out. It returns the number of rows written.
 *
 * gbmpc_estimator_block is the estimator's add of one block of K measurements of one mode
 * (runtime/core/estimation.py, Estimator.add's path for the simulator's blocks): gbmpc_raw_pairs
 * into e->raw, then, when that formed at least `chunk` samples, what Estimator._store_and_linearize
 * and _advance do with them (state: head, n, n_samples, rr, window, refresh, chunk; the new samples'
 * slots, then the round robin's, written to e->slots, which holds (refresh + 1) min(K, window)) and
 * gbmpc_normal_update on them. It returns the rows formed (fewer than chunk: left to the caller,
 * which keeps them pending), or -1 - i when evaluation i fails (the state then already advanced,
 * as Python's).
 *
 * gbmpc_impact_scan is the landing rule's scan (runtime/core/controller.py pre_impact) over n
 * measurements in time order within one segment (xs, xf, h from t0): the plan's acceleration at
 * each (trajectory, inputs xs, xf, h, t with t = min(max(ts[k] - t0, 0), h); its third output, 5
 * entries, into A + 5 k), then the first consecutive pair dt = ts[k+1] - ts[k] > 0 whose velocity
 * (v of row k: x + 10 k + 5) changed by more than rate * dt beyond what the plan explains,
 * |v[k+1] - v[k] - 0.5 dt (A[k] + A[k+1])| in some entry (NaN: no jump), in numpy's order of
 * operations. It returns that k, n - 1 when there is none, or -2 - k when evaluation k fails.
 *
 * gbmpc_place_swing is the target correction's placement (runtime/core/targets.py placed_waypoints):
 * for n postures q (n x 5, changed in place), stance[k] 0 (L) or 1 (R), the swing hip and knee at
 * q[k][cols[2 k]], q[k][cols[2 k + 1]], it moves those two so that the swing ankle's offset from the
 * stance ankle (feet, inputs q and p, output 2 x 2 column-major: leg r's x at r, y at r + 2) for
 * parameters p is the wanted one: the offset for p_ref (want_ref nonzero), else the offset for
 * p_graph with its height 0 (the ankle on the ground). Newton with forward differences (step fd) on
 * both ankle coordinates, all postures together, up to `iterations` steps, stopping when every
 * offset is within tol of the wanted one (a NaN never is); the 2 x 2 systems by elimination with
 * partial pivoting. When the steps run out first, each posture whose offset is not within `accept`
 * of the wanted one is set back to q0's row (*kept counts them). scratch: 8 n entries. It returns
 * the steps taken, or -2 - k when evaluation k fails.
 *
 * gbmpc_ticks is the simulator's chunk (runtime/sim/loop.py TickLoop.run_checked): gbmpc_map's
 * chained ticks that first write each tick's time and length, t[k] = tau + step k and dt[k] =
 * hold[k] = step (the last one's `last` when last >= 0), then check the row each tick made and stop
 * after the first one flagged. A row is flagged when its end state (res[col[0]], nx entries), its
 * torque (res[col[1]], nu) or its start's margins (res[col[2]], nm) are not all finite, or the margins'
 * lambda_y (entry mi[0]) <= 0, toe margin (mi[1]) < 0, heel margin (mi[2]) < 0 or, with fl >= 0,
 * friction ratio (mi[3]) > fl, or its end's clearance (res[col[3]]) <= 0 or hip height (res[col[4]])
 * < hip_min: the simulator's checks of a chunk, row by row. It returns the ticks run (all n when none
 * is flagged; *flagged says whether the last one was), -2 - k when tick k fails, or -1 when the
 * function has more inputs or outputs than GBMPC_MAP_MAX_ARG.
 *
 * gbmpc_chunk is one chunk of the simulator with what follows it in the same call (runtime/sim/
 * simulator.py Simulator._chunk): gbmpc_ticks with the arguments in *L (the scalars in sc: tau, step,
 * last, fl, hip_min, then t0, seg_end and right), the rows' times t0 + t[k] into tlog, then, with e,
 * gbmpc_estimator_block on the rows run (tlog, xlog, ulog; has_last, right; *formed: its result),
 * then, with c, no row flagged and all n run, the region check at the chunk's end: the state after
 * the last tick (xlog + nx n) and the time left seg_end - (t0 + t[n-1] + dt[n-1]) into the bound
 * call's inputs, the call, and the controller's decision on the margins it wrote (entries ix[0..3]:
 * clearance, lambda_y, cop use, friction): clearance + lim[0] > 0, lambda_y >= lim[1], cop use <=
 * lim[2], friction <= lim[3]. *checked: 1 within, 0 not, -1 not checked (or the call failed). It
 * returns what gbmpc_ticks returns for the last chunk run.
 * With a schedule S (levels 2/3 without re-anchoring and without noise), the check is made only
 * when due (the time after the chunk >= S->tc - 1e-12), and the call goes on as Simulator._run
 * would: while a chunk ran all its ticks unflagged, its due check passed and the estimator has
 * nothing pending (0 < *formed < its chunk) or failed, the check is taken (S->tc = that time +
 * S->period, S->checks counted, S->passed), and the next chunk is laid out as _run and _chunk lay
 * it out (to the next check when S->tc <= S->check_end, else to S->end_cap, in ticks of sc[1], the
 * last one shortened) and run on the next rows of the log; it stops before a chunk when the time
 * has reached S->max_time, nothing is left, the chunk would be a late landing's short one
 * (S->late), or it would not fit the loop's buffers (S->capacity ticks) or the rows bound
 * (S->rows), or, with noise drawn ahead (S->noise: S->noise_rows of S->nw, the first chunk's
 * rows first), there are too few left for it: each chunk's rows are copied into the loop's (S->w)
 * in turn, and S->drawn counts those used. S->done: the rows before the last chunk run; S->passed:
 * nothing ran after the last check taken.
 * With S->handover and no check (level 1 and tracking), the call also makes the controller's
 * arrivals at ordinary targets and its planned landings, an impact edge's late stretch, and runs
 * each next segment's first chunk, switching to the other stance's loop at a landing
 * (gbmpc_handovers, below).
 *
 * gbmpc_locate is the impact's time inside one tick (runtime/sim/simulator.py, TickLoop.locate):
 * Illinois on the tick's length s in (0, dt], the tick's torque held, of the clearance at the tick's
 * end (res[col[1]]) from the clearance margin at its start (res[col[0]], entry mc) at s = 0. f's
 * inputs are arg (one tick's) with the length read from *s, which is written here; x_out receives
 * the end state (res[col[2]], nx entries) of the accepted length, *b_out that length. It stops when
 * the bracket is shorter than tol, a clearance is within 1e-13 of zero or after 100 steps, in the
 * order of operations of the Python it replaced. It returns the steps taken, or -1 when an
 * evaluation fails.
 *
 * gbmpc_edge_check is the graph build's check of a few edges of fixed size (runtime/core/feasibility.py
 * EdgeMargins; the gait and stop designs' objectives): for edge e (xs + 10 e, xf + 10 e, h[e]), the
 * probe (D->probe: u, lam, feet) at each of its S points s (the grid's n_grid, then 0 and 1), the
 * contact quantities and the clearance above its profile, reduced to the edge's margins (D->mi: the
 * positions of clearance_min, lambda_y_min, cop_use_max and friction_max in its 4 entries); with
 * D->violation, each edge's violation of D->lim (lambda_y_min, cop_fraction, friction_max) summed
 * into *bad; with D->jstar, the edges' J* (R, column-major) summed into *J; with D->impact, the impact
 * margins (n_imp entries into imp) at the last edge's end state and, with D->violation, the impact's
 * shortfall below the floors lim[3] (approach and lift-off speed) and lim[4] (impulse) added to *bad.
 * Every operation is the numpy one of feasibility.edge_margins, violation and the objectives', in its
 * order (minimum and maximum let a NaN through, sums run left to right), so the numbers are the same
 * bit for bit. It returns 0, -1 when an input entry is not finite (nothing evaluated: the caller's
 * general path gives the error), or -2 - k when evaluation k fails.
 *
 * gbmpc_worker_new / _wait / _free / _jobs are the estimator's linearizations on a second thread
 * (gbmpc_chunk with e->worker queues them; the section before gbmpc_worker_new says how).
 *
 * casadi_int and casadi_real come from the generated header, so the types always match.
 */
#define _POSIX_C_SOURCE 200809L   /* pthreads and sched_yield under -std=c99 */

#include <limits.h>
#include <math.h>
#include <pthread.h>
#include <sched.h>
#include <stdlib.h>

#include "gbmpc_model.h"

#define GBMPC_MAP_MAX_ARG 64
#define GBMPC_LANDING_FNS 5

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
/* The pointer arrays of a strided call, all null to start: entries past n_in / n_out stay null
 * (CasADi reads a null input as zeros and skips a null output). -1 when the counts do not fit. */
static int gbmpc_start(casadi_int n_in, casadi_int n_out, const casadi_real** a, casadi_real** r) {
  casadi_int i;
  if (n_in < 0 || n_out < 0 || n_in > GBMPC_MAP_MAX_ARG || n_out > GBMPC_MAP_MAX_ARG) return -1;
  for (i = 0; i < GBMPC_MAP_MAX_ARG; ++i) {
    a[i] = 0;
    r[i] = 0;
  }
  return 0;
}

/* Call k's inputs and outputs: arg[i] + k arg_stride[i], res[j] + k res_stride[j] (null stays null). */
static void gbmpc_strided(casadi_int k, casadi_int n_in, const casadi_real** arg, const casadi_int* arg_stride,
                          casadi_int n_out, casadi_real** res, const casadi_int* res_stride, const casadi_real** a,
                          casadi_real** r) {
  casadi_int i;
  for (i = 0; i < n_in; ++i) a[i] = arg[i] ? arg[i] + k * arg_stride[i] : 0;
  for (i = 0; i < n_out; ++i) r[i] = res[i] ? res[i] + k * res_stride[i] : 0;
}

int gbmpc_map(gbmpc_fn f, casadi_int n, casadi_int n_in, const casadi_real** arg,
              const casadi_int* arg_stride, casadi_int n_out, casadi_real** res,
              const casadi_int* res_stride, casadi_int* iw, casadi_real* w);

int gbmpc_map_grid(gbmpc_fn f, casadi_int n_outer, casadi_int n_inner, casadi_int n_in, const casadi_real** arg,
                   const casadi_int* arg_outer, const casadi_int* arg_inner, casadi_int n_out, casadi_real** res,
                   const casadi_int* res_outer, const casadi_int* res_inner, casadi_int* iw, casadi_real* w);

casadi_int gbmpc_map_until(gbmpc_fn f, casadi_int start, casadi_int n, casadi_int n_in,
                            const casadi_real** arg, const casadi_int* arg_stride, casadi_int n_out,
                            casadi_real** res, const casadi_int* res_stride, casadi_int* iw, casadi_real* w,
                            casadi_int out, casadi_int m, const casadi_real* lo, const int* strict,
                            const casadi_real* hi);

casadi_int gbmpc_region_first(gbmpc_fn point, casadi_int start, casadi_int n, const casadi_real* xs,
                              const casadi_real* xf, const casadi_real* h, const casadi_real* p,
                              const casadi_real* clr, const casadi_real* grid, casadi_int n_grid,
                              const casadi_real* lim, const casadi_int* ix, casadi_int* iw, casadi_real* w);

int gbmpc_normal_update(const gbmpc_fn* f, casadi_int n_new, const casadi_real* raw, casadi_int n,
                        const casadi_int* row, const casadi_int* slots, signed char* md, casadi_real* qva, casadi_real* u,
                        const casadi_real* const* shared, casadi_int m, casadi_real* store,
                        casadi_real* sq_store, casadi_real* HB, casadi_real* scratch, casadi_int* iw,
                        casadi_real* w);

casadi_int gbmpc_raw_pairs(casadi_int K, const casadi_real* t, const casadi_real* x, const casadi_real* u,
                           const casadi_real* last, casadi_real right, casadi_real dt_min, casadi_real dt_max,
                           casadi_int every, casadi_int* count, const casadi_int* row, casadi_real* out);

typedef struct {
  casadi_real* last;   /* gbmpc_raw_pairs' measurement before the block (16 entries; gbmpc_chunk writes it) */
  casadi_real dt_min, dt_max;
  casadi_int every;
  casadi_int* count;
  const casadi_int* row;
  casadi_real* raw;
  casadi_int* state;          /* head, n, n_samples, rr, window, refresh, chunk */
  const gbmpc_fn* f;          /* gbmpc_normal_update's arguments from here on */
  casadi_int* slots;
  signed char* md;
  casadi_real* qva;
  casadi_real* u;
  const casadi_real* const* shared;
  casadi_int m;
  casadi_real* store;
  casadi_real* sq_store;
  casadi_real* HB;
  casadi_real* scratch;
  casadi_int* iw;
  casadi_real* w;
  struct gbmpc_worker* worker;   /* gbmpc_chunk only: the linearizations on its thread (null: in the call) */
} gbmpc_estimator_t;

typedef struct gbmpc_worker gbmpc_worker_t;
gbmpc_worker_t* gbmpc_worker_new(casadi_int jobs, casadi_int rows, casadi_int row_size, casadi_int slots,
                                 casadi_int spin, int start);
void gbmpc_worker_free(gbmpc_worker_t* W);
int gbmpc_worker_wait(gbmpc_worker_t* W);
casadi_int gbmpc_worker_jobs(const gbmpc_worker_t* W, int which);

casadi_int gbmpc_estimator_block(const gbmpc_estimator_t* e, casadi_int K, const casadi_real* t,
                                 const casadi_real* x, const casadi_real* u, int has_last, casadi_real right);

casadi_int gbmpc_ticks(gbmpc_fn f, casadi_int n, casadi_int n_in, const casadi_real** arg,
                       const casadi_int* arg_stride, casadi_int n_out, casadi_real** res,
                       const casadi_int* res_stride, casadi_int* iw, casadi_real* w, casadi_real* t,
                       casadi_real* dt, casadi_real* hold, casadi_real tau, casadi_real step,
                       casadi_real last, const casadi_int* col, casadi_int nx, casadi_int nu, casadi_int nm,
                       const casadi_int* mi, casadi_real fl, casadi_real hip_min, int* flagged);

casadi_int gbmpc_locate(gbmpc_fn f, const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w,
                        casadi_real* s, casadi_real dt, const casadi_int* col, casadi_int mc, casadi_int nx,
                        casadi_real tol, casadi_real* x_out, casadi_real* b_out);

typedef struct {   /* the graph build's edge check of fixed size (runtime/core/feasibility.py EdgeMargins) */
  gbmpc_fn probe;               /* probe_<mode>(xs, xf, h, s, p) -> u, lam, feet (its fourth output skipped) */
  casadi_int* probe_iw;
  casadi_real* probe_w;
  gbmpc_fn jstar;               /* jstar_<mode>(xs, xf, h, R, p), or null: no J* */
  casadi_int* jstar_iw;
  casadi_real* jstar_w;
  gbmpc_fn impact;              /* impact_margins_<event>(q, v, p) at the last edge's end, or null */
  casadi_int* impact_iw;
  casadi_real* impact_w;
  casadi_int E, S, n_grid;      /* edges; points per edge: the grid's n_grid, then 0 and 1 */
  const casadi_real* s;         /* the S normalized times */
  const casadi_real* p;
  const casadi_real* R;         /* 25 entries, column-major */
  casadi_int leg, ankle, lam_x, lam_y;   /* the stance foot's row of feet; u's and lam's entries */
  casadi_real w_heel, w_toe, height, ramp;
  casadi_int mi[4];             /* positions of clearance_min, lambda_y_min, cop_use_max, friction_max */
  casadi_int violation;
  casadi_real lim[5];           /* lambda_y_min, cop_fraction, friction_max, lift_off, impulse */
  casadi_int ii[3];             /* positions of approach_speed, impulse_y, lift_off_speed in imp */
  casadi_real* pts;             /* scratch: 4 S entries */
} gbmpc_edges_t;

casadi_int gbmpc_edge_check(const gbmpc_edges_t* D, const casadi_real* xs, const casadi_real* xf, const casadi_real* h,
                            casadi_real* J, casadi_real* margins, casadi_real* bad, casadi_real* imp);

typedef struct {   /* gbmpc_ticks' arguments that hold between chunks (runtime/sim/loop.py TickLoop) */
  gbmpc_fn f;
  casadi_int n_in;
  const casadi_real** arg;
  const casadi_int* arg_stride;
  casadi_int n_out;
  casadi_real** res;
  const casadi_int* res_stride;
  casadi_int* iw;
  casadi_real* w;
  casadi_real* t;
  casadi_real* dt;
  casadi_real* hold;
  const casadi_int* col;
  casadi_int nx, nu, nm;
  const casadi_int* mi;
  int* flagged;
} gbmpc_loop_t;

typedef struct {   /* the region check of levels 2/3 on a bound call (runtime/core/replanning.py) */
  const gbmpc_call_t* call;
  casadi_real* x;               /* the call's state input */
  casadi_real* h;               /* its time-left input */
  const casadi_real* margins;   /* its output */
  casadi_int ix[4];
  casadi_real lim[4];
} gbmpc_check_t;

typedef struct {   /* the simulator's schedule within a segment (runtime/sim/simulator.py Simulator._run) */
  casadi_real h, end_cap, check_end, period, max_time;
  casadi_real tc;               /* in: the controller's next check; out: after the checks passed here */
  casadi_int late, capacity, rows;
  casadi_int ix[6];             /* arg index of the state; res indices of x_next, u and the other bound outputs */
  casadi_real* w;               /* the loop's per-tick noise rows (nw entries each) */
  const casadi_real* noise;     /* null, or noise rows drawn ahead: the first chunk's first */
  casadi_int nw, noise_rows;
  casadi_int done, checks;      /* out: rows before the last chunk; checks passed */
  casadi_int drawn;             /* out: noise rows the chunks run took (each its ticks asked for) */
  int passed;                   /* out: the last thing done was a check passed */
  struct gbmpc_handover* handover;   /* null, or the hand-over at ordinary targets (no check c) */
} gbmpc_schedule_t;

typedef struct gbmpc_stance {   /* one stance mode's side of the hand-over (runtime/sim/loop.py Stance) */
  gbmpc_loop_t* loop;           /* its tick loop */
  casadi_int capacity;          /* the ticks its buffers hold */
  casadi_real* seg_xs;          /* its tick's segment inputs xs, xf, h, u_end (the loop's buffers) */
  casadi_real* seg_xf;
  casadi_real* seg_h;
  casadi_real* seg_u;
  casadi_real* seg;             /* and its seg (nseg entries), which a new segment's seg_new replaces */
  casadi_int nseg;
  const gbmpc_call_t* segment;  /* segment_<variant><mode> of final's xs, xf, h, u_end and the loop's fb, pc, pp */
  casadi_real* seg_new;         /* its output */
  const gbmpc_call_t* final;    /* final_torque_<mode> on buffers of its own, the controller's parameters bound */
  casadi_real* f_xs;            /* its inputs xs, xf, h and its output u_end (nu_end entries) */
  casadi_real* f_xf;
  casadi_real* f_h;
  const casadi_real* f_u;
  casadi_int nu_end;
  /* A landing in this stance (Simulator._impact's calls, the plant's parameters bound): forward_<mode>,
   * stance_margins_<mode>, feet, impact_margins_<event>, impact_<event> */
  const gbmpc_call_t* fn[GBMPC_LANDING_FNS];
  casadi_real* q_in[GBMPC_LANDING_FNS];    /* each one's q input */
  casadi_real* v_in[GBMPC_LANDING_FNS];    /* its v input (null: none) */
  casadi_real* u_in[GBMPC_LANDING_FNS];    /* its u input (null: none) */
  const casadi_real* out[GBMPC_LANDING_FNS];   /* the output read: lam, margins, feet, impact margins, v_plus */
  casadi_int n_out[GBMPC_LANDING_FNS];     /* its entries */
  casadi_real** one_res;        /* gbmpc_locate's outputs of one tick (the loop's own, TickLoop.locate's) */
  casadi_real* s;               /* its tick length input */
  const casadi_int* locate_col; /* its columns: margins, clearance_next, x_next */
  casadi_int dt_arg;            /* the tick's dt input */
  casadi_int clearance;         /* the clearance entry of the stance margins */
  casadi_real* x_out;           /* the state at the located impact */
} gbmpc_stance_t;

typedef struct {   /* a scenario's phase (runtime/sim/scenario.py Phase) as the hand-over reads it */
  const casadi_int* next;       /* per waypoint: the target of the phase graph's edge from it, -1: none */
  const casadi_real* next_h;    /* per waypoint: that edge's duration */
  casadi_int strides;           /* its impacts; -1: the phase rests */
  casadi_real rest, settle;     /* a phase that rests: its rest and settle times (s) */
} gbmpc_phase_t;

typedef struct gbmpc_handover {   /* Controller.arrive and land in the call (runtime/sim/simulator.py Simulator._chunk) */
  const casadi_int* next;       /* per waypoint: the target of the active graph's edge from it, -1: none */
  const casadi_real* next_h;    /* per waypoint: that edge's duration */
  const casadi_int* impact;     /* per waypoint: 1 an impact waypoint */
  const casadi_int* mode;       /* per waypoint: its stance mode's index */
  const casadi_int* dest;       /* per waypoint: the waypoint after its impact (impact waypoints), -1: none */
  const casadi_real* wp;        /* the controller's waypoints, nx entries each */
  gbmpc_stance_t* stance[2];    /* the two stance modes' sides */
  casadi_int target;            /* in: the segment's target; out: the last segment's */
  casadi_int loop_mode;         /* in: the called loop's stance mode's index; out: the last chunk's */
  casadi_real h;                /* the segment's duration */
  casadi_real late_limit;       /* s past an impact edge's planned end (SimConfig.late_limit) */
  casadi_int full;              /* in: the first chunk ran to its segment's end; out: whether the last did */
  casadi_int max_arrivals;
  casadi_int arrivals;          /* out: the hand-overs made */
  casadi_real* arrival_t;       /* out: each one's time */
  casadi_int* arrival_row;      /* out: the row of its state (a landing's: its row before the impact), from the call's first */
  casadi_int* arrival_kind;     /* out: 0 an arrival at an ordinary target, 1 a landing */
  casadi_int source;            /* in: the segment's source waypoint */
  casadi_int rest_phase;        /* 1: the scenario's phase rests (Simulator._arrival's clock below) */
  casadi_real rest, settle;     /* its rest and settle times (s) */
  casadi_real rest_since;       /* when its resting began (NaN: it has not) */
  casadi_real phase_start;      /* when the phase began */
  casadi_int landings;          /* 1: the call makes landings and late stretches */
  const gbmpc_phase_t* phases;  /* the scenario's phases */
  casadi_int n_phases;
  casadi_int phase;             /* in: the phase; out: the last one's */
  casadi_int impacts;           /* in: its impacts so far; out: the last phase's */
  casadi_real ground_tol;       /* a swing ankle this close to the ground at a tick's start is on it */
  casadi_real root_tol;         /* the impact time's bracket */
  casadi_int impulse_y, lift_off;   /* the impact margins' entries */
} gbmpc_handover_t;

casadi_int gbmpc_chunk(const gbmpc_loop_t* L, casadi_int n, const casadi_real* sc, casadi_real* tlog,
                       casadi_real* xlog, casadi_real* ulog, const gbmpc_estimator_t* e,
                       int has_last, casadi_int* formed, const gbmpc_check_t* c, int* checked,
                       gbmpc_schedule_t* S);

int gbmpc_call(const gbmpc_call_t* c) { return c->f(c->arg, c->res, c->iw, c->w, c->mem); }

int gbmpc_map_max_arg(void) { return GBMPC_MAP_MAX_ARG; }

int gbmpc_map(gbmpc_fn f, casadi_int n, casadi_int n_in, const casadi_real** arg,
              const casadi_int* arg_stride, casadi_int n_out, casadi_real** res,
              const casadi_int* res_stride, casadi_int* iw, casadi_real* w) {
  const casadi_real* a[GBMPC_MAP_MAX_ARG];
  casadi_real* r[GBMPC_MAP_MAX_ARG];
  casadi_int k;
  if (gbmpc_start(n_in, n_out, a, r)) return -1;
  for (k = 0; k < n; ++k) {
    gbmpc_strided(k, n_in, arg, arg_stride, n_out, res, res_stride, a, r);
    if (f(a, r, iw, w, 0)) return k < INT_MAX ? (int)(k + 1) : INT_MAX;
  }
  return 0;
}

int gbmpc_map_grid(gbmpc_fn f, casadi_int n_outer, casadi_int n_inner, casadi_int n_in, const casadi_real** arg,
                   const casadi_int* arg_outer, const casadi_int* arg_inner, casadi_int n_out, casadi_real** res,
                   const casadi_int* res_outer, const casadi_int* res_inner, casadi_int* iw, casadi_real* w) {
  const casadi_real* a[GBMPC_MAP_MAX_ARG];
  casadi_real* r[GBMPC_MAP_MAX_ARG];
  casadi_int i, o, k;
  if (gbmpc_start(n_in, n_out, a, r)) return -1;
  for (o = 0; o < n_outer; ++o) {
    for (k = 0; k < n_inner; ++k) {
      for (i = 0; i < n_in; ++i) a[i] = arg[i] ? arg[i] + o * arg_outer[i] + k * arg_inner[i] : 0;
      for (i = 0; i < n_out; ++i) r[i] = res[i] ? res[i] + o * res_outer[i] + k * res_inner[i] : 0;
      if (f(a, r, iw, w, 0)) {
        casadi_int c = o * n_inner + k;
        return c < INT_MAX ? (int)(c + 1) : INT_MAX;
      }
    }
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
  if (gbmpc_start(n_in, n_out, a, r) || out < 0 || out >= n_out || !res[out] || start < 0) return -1;
  for (k = start; k < n; ++k) {
    const casadi_real* y;
    int ok = 1;
    gbmpc_strided(k, n_in, arg, arg_stride, n_out, res, res_stride, a, r);
    if (f(a, r, iw, w, 0)) return -2 - k;
    y = r[out];
    for (i = 0; i < m && ok; ++i)
      ok = (strict[i] ? lo[i] < y[i] : lo[i] <= y[i]) && y[i] <= hi[i];
    if (ok) return k;
  }
  return n;
}

/* One point: 1 when outside the contact limits (a NaN entry compares false: within). */
static int gbmpc_contact_out(const casadi_real* y, const casadi_real* lim, const casadi_int* ix) {
  return y[ix[0]] < lim[0] || y[ix[1]] > lim[1] || y[ix[2]] > lim[2];
}

casadi_int gbmpc_region_first(gbmpc_fn point, casadi_int start, casadi_int n, const casadi_real* xs,
                              const casadi_real* xf, const casadi_real* h, const casadi_real* p,
                              const casadi_real* clr, const casadi_real* grid, casadi_int n_grid,
                              const casadi_real* lim, const casadi_int* ix, casadi_int* iw, casadi_real* w) {
  const casadi_real* a[5];
  casadi_real* r[1];
  casadi_real s, y0[4], y1[4], y[4];
  casadi_int j, k;
  const casadi_real zero = 0.0, one = 1.0;
  if (start < 0 || n_grid < 0) return -1;
  a[0] = xs;
  a[4] = p;
  for (k = start; k < n; ++k) {
    casadi_real c0, c1, hk = h[k];
    int out = 0;
    a[1] = xf + 10 * k;
    a[2] = h + k;
    a[3] = &zero;
    r[0] = y0;
    if (point(a, r, iw, w, 0)) return -2 - k;
    if (gbmpc_contact_out(y0, lim, ix)) continue;
    a[3] = &one;
    r[0] = y1;
    if (point(a, r, iw, w, 0)) return -2 - k;
    if (gbmpc_contact_out(y1, lim, ix)) continue;
    c0 = y0[ix[3]];
    c1 = y1[ix[3]];
    r[0] = y;
    for (j = 0; j < n_grid && !out; ++j) {
      casadi_real t0, t1, tg, ramp;
      s = grid[j];
      a[3] = &s;
      if (point(a, r, iw, w, 0)) return -2 - k;
      if (gbmpc_contact_out(y, lim, ix)) {
        out = 1;
        break;
      }
      /* the same operations as region_<mode>'s profile (model/closed_loop.py) */
      t0 = fabs(c0) < 1e-6 ? grid[j] * hk : HUGE_VAL;
      t1 = fabs(c1) < 1e-6 ? (1 - grid[j]) * hk : HUGE_VAL;
      tg = fmin(t0, t1);
      ramp = clr[1] > 0 ? fmin(1, (tg / clr[1]) * (tg / clr[1])) : 1;
      if ((y[ix[3]] - clr[0] * ramp) + lim[3] <= 0) out = 1;
    }
    if (!out) return k;
  }
  return n;
}

int gbmpc_normal_update(const gbmpc_fn* f, casadi_int n_new, const casadi_real* raw, casadi_int n,
                        const casadi_int* row, const casadi_int* slots, signed char* md, casadi_real* qva, casadi_real* u,
                        const casadi_real* const* shared, casadi_int m, casadi_real* store,
                        casadi_real* sq_store, casadi_real* HB, casadi_real* scratch, casadi_int* iw,
                        casadi_real* w) {
  /* normal_rows_<mode>: inputs q, v, u_hat, u, p, dp, theta, scale; outputs H (m x m, symmetric), b,
   * sq. scratch: m (m + 1) + 1 + m (m + 1) entries. */
  const casadi_real* a[8];
  casadi_real* r[3];
  casadi_real* nw = scratch + m * (m + 1) + 1;
  casadi_int i, j, k, c = m + 1, size = m * (m + 1);
  a[4] = shared[0];
  a[5] = shared[1];
  a[6] = shared[2];
  a[7] = shared[3];
  r[0] = scratch;
  r[1] = scratch + m * m;
  r[2] = scratch + m * (m + 1);
  for (i = 0; i < n_new && i < n; ++i) {
    const casadi_real* r0 = raw + row[5] * i;
    const casadi_real *x0 = r0 + row[0], *x1 = r0 + row[1];
    casadi_real* x = qva + 15 * slots[i];
    for (j = 0; j < 10; ++j) x[j] = 0.5 * (x0[j] + x1[j]);
    for (j = 0; j < 5; ++j) x[10 + j] = (x1[5 + j] - x0[5 + j]) / r0[row[3]];
    for (j = 0; j < 5; ++j) u[5 * slots[i] + j] = r0[row[2] + j];
    md[slots[i]] = (signed char)(r0[row[4]] != 0.0);
  }
  for (i = 0; i < n; ++i) {
    casadi_int slot = slots[i];
    const casadi_real* x = qva + 15 * slot;
    casadi_real* old = store + slot * size;
    int finite;
    a[0] = x;
    a[1] = x + 5;
    a[2] = x + 10;
    a[3] = u + 5 * slot;
    if (f[md[slot] != 0](a, r, iw, w, 0)) return i < INT_MAX ? (int)(i + 1) : INT_MAX;
    finite = isfinite(r[2][0]);
    for (j = 0; j < m; ++j) {
      for (k = 0; k < m; ++k) nw[j * c + k] = r[0][k * m + j];
      nw[j * c + m] = r[1][j];
    }
    for (j = 0; j < size && finite; ++j) finite = isfinite(nw[j]);
    for (j = 0; j < size; ++j) {
      casadi_real v = finite ? nw[j] : 0.0;
      HB[j] += v - old[j];
      old[j] = v;
    }
    sq_store[slot] = finite ? r[2][0] : 0.0;
  }
  return 0;
}

casadi_int gbmpc_raw_pairs(casadi_int K, const casadi_real* t, const casadi_real* x, const casadi_real* u,
                           const casadi_real* last, casadi_real right, casadi_real dt_min, casadi_real dt_max,
                           casadi_int every, casadi_int* count, const casadi_int* row, casadi_real* out) {
  casadi_int i, j, n = 0;
  for (i = last ? -1 : 0; i + 1 < K; ++i) {
    /* the pair (i, i + 1); row -1 is `last` */
    casadi_real t0 = i < 0 ? last[0] : t[i], dt = t[i + 1] - t0;
    const casadi_real* x0 = i < 0 ? last + 1 : x + 10 * i;
    const casadi_real* u0 = i < 0 ? last + 11 : u + 5 * i;
    casadi_real* r;
    if (!(dt > dt_min && dt < dt_max)) continue;
    if ((*count)++ % every) continue;
    r = out + row[5] * n++;
    for (j = 0; j < 10; ++j) r[row[0] + j] = x0[j];
    for (j = 0; j < 10; ++j) r[row[1] + j] = x[10 * (i + 1) + j];
    for (j = 0; j < 5; ++j) r[row[2] + j] = u0[j];
    r[row[3]] = dt;
    r[row[4]] = right;
  }
  return n;
}

static int gbmpc_worker_submit(gbmpc_worker_t* W, const gbmpc_estimator_t* e, casadi_int n_new,
                               const casadi_real* raw, casadi_int n);

/* gbmpc_normal_update on e's window and sums: n_new new samples from raw, n slots from `slots`. */
static int gbmpc_update_window(const gbmpc_estimator_t* e, casadi_int n_new, const casadi_real* raw, casadi_int n,
                               const casadi_int* slots) {
  return gbmpc_normal_update(e->f, n_new, raw, n, e->row, slots, e->md, e->qva, e->u, e->shared, e->m, e->store,
                             e->sq_store, e->HB, e->scratch, e->iw, e->w);
}

static casadi_int gbmpc_estimator_block_on(const gbmpc_estimator_t* e, gbmpc_worker_t* worker, casadi_int K,
                                           const casadi_real* t, const casadi_real* x, const casadi_real* u,
                                           int has_last, casadi_real right) {
  casadi_int* st = e->state;
  casadi_int n = gbmpc_raw_pairs(K, t, x, u, has_last ? e->last : 0, right, e->dt_min, e->dt_max, e->every,
                                 e->count, e->row, e->raw);
  casadi_int S = n, first = 0, W = st[4], head = st[0], nw, nre, rr, i;
  int rc;
  if (n < st[6]) return n;
  if (S > W) {   /* only the last W fit */
    first = S - W;
    S = W;
  }
  for (i = 0; i < S; ++i) e->slots[i] = (head + i) % W;
  st[0] = (head + S) % W;
  nw = st[1] + S < W ? st[1] + S : W;
  st[1] = nw;
  st[2] += S;
  nre = st[5] * S < nw ? st[5] * S : nw;
  rr = st[3];
  st[3] = (rr + nre) % nw;
  for (i = 0; i < nre; ++i) e->slots[S + i] = (rr + i) % nw;
  rc = worker ? gbmpc_worker_submit(worker, e, S, e->raw + e->row[5] * first, S + nre)
              : gbmpc_update_window(e, S, e->raw + e->row[5] * first, S + nre, e->slots);
  return rc ? -(casadi_int)rc : n;
}

casadi_int gbmpc_estimator_block(const gbmpc_estimator_t* e, casadi_int K, const casadi_real* t,
                                 const casadi_real* x, const casadi_real* u, int has_last, casadi_real right) {
  return gbmpc_estimator_block_on(e, 0, K, t, x, u, has_last, right);
}

casadi_int gbmpc_impact_scan(gbmpc_fn traj, casadi_int n, const casadi_real* ts, const casadi_real* x,
                             const casadi_real* xs, const casadi_real* xf, casadi_real h, casadi_real t0,
                             casadi_real rate, casadi_real* A, casadi_int* iw, casadi_real* w) {
  const casadi_real* a[4];
  casadi_real* r[3];
  casadi_real tk;
  casadi_int j, k;
  a[0] = xs;
  a[1] = xf;
  a[2] = &h;
  a[3] = &tk;
  r[0] = 0;
  r[1] = 0;
  for (k = 0; k < n; ++k) {
    tk = fmin(fmax(ts[k] - t0, 0.0), h);
    r[2] = A + 5 * k;
    if (traj(a, r, iw, w, 0)) return -2 - k;
  }
  for (k = 0; k + 1 < n; ++k) {
    casadi_real dt = ts[k + 1] - ts[k], half = 0.5 * dt, jump = -HUGE_VAL;
    const casadi_real *v0 = x + 10 * k + 5, *v1 = v0 + 10, *a0 = A + 5 * k, *a1 = a0 + 5;
    if (!(dt > 0)) continue;
    for (j = 0; j < 5; ++j) {
      casadi_real d = fabs((v1[j] - v0[j]) - half * (a0[j] + a1[j]));
      if (isnan(d)) {
        jump = d;
        break;
      }
      if (d > jump) jump = d;
    }
    if (jump > rate * dt) return k;
  }
  return n - 1;
}

/* The swing ankle minus the stance ankle (x, y) of posture q in stance `st` for parameters p. */
static int gbmpc_ankle_offset(gbmpc_fn feet_fn, const casadi_real* q, casadi_int st, const casadi_real* p,
                              casadi_real* out, casadi_int* iw, casadi_real* w) {
  const casadi_real* a[2];
  casadi_real* r[1];
  casadi_real F[4];
  a[0] = q;
  a[1] = p;
  r[0] = F;
  if (feet_fn(a, r, iw, w, 0)) return 1;
  out[0] = F[1 - st] - F[st];
  out[1] = F[1 - st + 2] - F[st + 2];
  return 0;
}

casadi_int gbmpc_place_swing(gbmpc_fn feet_fn, casadi_int n, casadi_real* q, const casadi_int* stance,
                             const casadi_int* cols, const casadi_real* p, const casadi_real* p_want,
                             casadi_int want_ref, casadi_int iterations, casadi_real tol, casadi_real fd,
                             const casadi_real* q0, casadi_real accept, casadi_int* kept,
                             casadi_real* scratch, casadi_int* iw, casadi_real* w) {
  casadi_real *want = scratch, *c = scratch + 2 * n;   /* c: 3 offsets (q, q + fd e_hip, q + fd e_knee) a posture */
  casadi_real qq[5];
  casadi_int it, k, j, v;
  for (k = 0; k < n; ++k) {
    if (gbmpc_ankle_offset(feet_fn, q + 5 * k, stance[k], p_want, want + 2 * k, iw, w)) return -2 - k;
    if (!want_ref) want[2 * k + 1] = 0.0;
  }
  for (it = 0; it < iterations; ++it) {
    int done = 1;
    for (k = 0; k < n; ++k) {
      for (v = 0; v < 3; ++v) {
        casadi_real* ck = c + 6 * k + 2 * v;
        for (j = 0; j < 5; ++j) qq[j] = q[5 * k + j];
        if (v) qq[cols[2 * k + v - 1]] += fd;
        if (gbmpc_ankle_offset(feet_fn, qq, stance[k], p, ck, iw, w)) return -2 - k;
        ck[0] -= want[2 * k];
        ck[1] -= want[2 * k + 1];
      }
      done = done && fabs(c[6 * k]) < tol && fabs(c[6 * k + 1]) < tol;
    }
    if (done) break;
    for (k = 0; k < n; ++k) {
      const casadi_real* ck = c + 6 * k;
      /* J (2 coordinates x 2 joints) dq = -c */
      casadi_real a = (ck[2] - ck[0]) / fd, b = (ck[4] - ck[0]) / fd;
      casadi_real cc = (ck[3] - ck[1]) / fd, d = (ck[5] - ck[1]) / fd;
      casadi_real r0 = -ck[0], r1 = -ck[1], t, l, x0, x1;
      if (fabs(cc) > fabs(a)) {
        t = a; a = cc; cc = t;
        t = b; b = d; d = t;
        t = r0; r0 = r1; r1 = t;
      }
      l = cc / a;
      x1 = (r1 - l * r0) / (d - l * b);
      x0 = (r0 - b * x1) / a;
      q[5 * k + cols[2 * k]] += x0;
      q[5 * k + cols[2 * k + 1]] += x1;
    }
  }
  *kept = 0;
  if (it < iterations) return it;
  /* Not every posture converged: one whose ankle is not within `accept` of the wanted place (no
   * posture of its swing hip and knee reaches it, or Newton left for another branch) is q0's. */
  for (k = 0; k < n; ++k) {
    casadi_real off[2];
    if (gbmpc_ankle_offset(feet_fn, q + 5 * k, stance[k], p, off, iw, w)) return -2 - k;
    if (!(fabs(off[0] - want[2 * k]) < accept && fabs(off[1] - want[2 * k + 1]) < accept)) {
      for (j = 0; j < 5; ++j) q[5 * k + j] = q0[5 * k + j];
      ++*kept;
    }
  }
  return it;
}

static int gbmpc_all_finite(const casadi_real* y, casadi_int m) {
  casadi_int i;
  for (i = 0; i < m; ++i)
    if (!isfinite(y[i])) return 0;
  return 1;
}

/* numpy's minimum and maximum: a NaN on either side comes through. */
static casadi_real gbmpc_np_min(casadi_real a, casadi_real b) { return (a <= b || isnan(a)) ? a : b; }
static casadi_real gbmpc_np_max(casadi_real a, casadi_real b) { return (a >= b || isnan(a)) ? a : b; }

/* feasibility.violation of one edge's margins m (positions mi), its parts summed left to right. */
static casadi_real gbmpc_violation(const casadi_real* m, const casadi_int* mi, const casadi_real* lim) {
  casadi_real part[4], sum;
  casadi_int i;
  part[0] = gbmpc_np_max(-m[mi[0]], 0) / 0.01;
  part[1] = gbmpc_np_max(lim[0] - m[mi[1]], 0) / (0.05 * (1.0 > lim[0] ? 1.0 : lim[0]));
  part[2] = gbmpc_np_max(m[mi[2]] - lim[1], 0) / 0.1;
  part[3] = gbmpc_np_max(m[mi[3]] - lim[2], 0) / 0.1;
  for (i = 0; i < 4; ++i)
    if (!(part[i] < HUGE_VAL)) part[i] = 1e6;   /* NaN and +inf */
  sum = part[0];
  for (i = 1; i < 4; ++i) sum += part[i];
  return sum;
}

casadi_int gbmpc_edge_check(const gbmpc_edges_t* D, const casadi_real* xs, const casadi_real* xf, const casadi_real* h,
                            casadi_real* J, casadi_real* margins, casadi_real* bad, casadi_real* imp) {
  const casadi_real* a[GBMPC_MAP_MAX_ARG];
  casadi_real* r[GBMPC_MAP_MAX_ARG];
  casadi_real u[5], lam[2], feet[4];
  casadi_int e, j, k = 0, S = D->S, ng = D->n_grid;
  const casadi_int* mi = D->mi;
  if (gbmpc_start(5, 4, a, r)) return -1;
  if (!gbmpc_all_finite(xs, 10 * D->E) || !gbmpc_all_finite(xf, 10 * D->E) || !gbmpc_all_finite(h, D->E))
    return -1;
  a[4] = D->p;
  for (e = 0; e < D->E; ++e) {
    casadi_real* m = margins + 4 * e;
    casadi_real* pt = D->pts;
    casadi_real c0, c1, clear = 0, lo = 0, cop = 0, fric = 0;
    a[0] = xs + 10 * e;
    a[1] = xf + 10 * e;
    a[2] = h + e;
    r[0] = u;
    r[1] = lam;
    r[2] = feet;
    for (j = 0; j < S; ++j, ++k) {
      casadi_real ly, c, use;
      a[3] = D->s + j;
      if (D->probe(a, r, D->probe_iw, D->probe_w, 0)) return -2 - k;
      /* feet is 2 x 2 column-major: leg i's height at i + 2 */
      ly = lam[D->lam_y];
      c = u[D->ankle] / ly;
      use = c >= 0 ? c / D->w_toe : -c / D->w_heel;
      pt[4 * j] = feet[1 - D->leg + 2] - feet[D->leg + 2];
      pt[4 * j + 1] = ly;
      pt[4 * j + 2] = ly > 0 ? use : HUGE_VAL;
      pt[4 * j + 3] = ly > 0 ? fabs(lam[D->lam_x]) / ly : HUGE_VAL;
    }
    c0 = pt[4 * ng];
    c1 = pt[4 * (ng + 1)];
    for (j = 0; j < ng; ++j) {   /* feasibility.clearance_profile at the grid's points */
      casadi_real sj = D->s[j], t0, t1, t, need, d;
      t0 = fabs(c0) < 1e-6 ? sj * h[e] : HUGE_VAL;
      t1 = fabs(c1) < 1e-6 ? (1 - sj) * h[e] : HUGE_VAL;
      t = gbmpc_np_min(t0, t1);
      if (D->ramp > 0) {
        casadi_real q = t / D->ramp;
        need = D->height * gbmpc_np_min(1.0, q * q);
      } else {
        need = D->height;
      }
      d = pt[4 * j] - need;
      clear = j ? gbmpc_np_min(clear, d) : d;
    }
    for (j = 0; j < S; ++j) {
      lo = j ? gbmpc_np_min(lo, pt[4 * j + 1]) : pt[4 * j + 1];
      cop = j ? gbmpc_np_max(cop, pt[4 * j + 2]) : pt[4 * j + 2];
      fric = j ? gbmpc_np_max(fric, pt[4 * j + 3]) : pt[4 * j + 3];
    }
    m[mi[0]] = clear;
    m[mi[1]] = lo;
    m[mi[2]] = cop;
    m[mi[3]] = fric;
    if (D->violation) {
      casadi_real v = gbmpc_violation(m, mi, D->lim);
      *bad = e ? *bad + v : v;
    }
  }
  if (D->jstar) {
    for (e = 0; e < D->E; ++e, ++k) {
      casadi_real Je;
      a[0] = xs + 10 * e;
      a[1] = xf + 10 * e;
      a[2] = h + e;
      a[3] = D->R;
      r[0] = &Je;
      r[1] = r[2] = 0;
      if (D->jstar(a, r, D->jstar_iw, D->jstar_w, 0)) return -2 - k;
      *J = e ? *J + Je : Je;
    }
  }
  if (D->impact) {
    const casadi_real* x = xf + 10 * (D->E - 1);
    a[0] = x;
    a[1] = x + 5;
    a[2] = D->p;
    a[3] = a[4] = 0;
    r[0] = imp;
    r[1] = r[2] = 0;
    if (D->impact(a, r, D->impact_iw, D->impact_w, 0)) return -2 - k;
    if (D->violation) {   /* the objective's floors on the heel strike, summed left to right */
      const casadi_real floor[3] = {D->lim[3], D->lim[4], D->lim[3]};
      casadi_real f = gbmpc_np_max(floor[0] - imp[D->ii[0]], 0);
      f += gbmpc_np_max(floor[1] - imp[D->ii[1]], 0);
      f += gbmpc_np_max(floor[2] - imp[D->ii[2]], 0);
      *bad += f * 100;
    }
  }
  return 0;
}

casadi_int gbmpc_ticks(gbmpc_fn f, casadi_int n, casadi_int n_in, const casadi_real** arg,
                       const casadi_int* arg_stride, casadi_int n_out, casadi_real** res,
                       const casadi_int* res_stride, casadi_int* iw, casadi_real* w, casadi_real* t,
                       casadi_real* dt, casadi_real* hold, casadi_real tau, casadi_real step,
                       casadi_real last, const casadi_int* col, casadi_int nx, casadi_int nu, casadi_int nm,
                       const casadi_int* mi, casadi_real fl, casadi_real hip_min, int* flagged) {
  const casadi_real* a[GBMPC_MAP_MAX_ARG];
  casadi_real* r[GBMPC_MAP_MAX_ARG];
  casadi_int k;
  *flagged = 0;
  if (gbmpc_start(n_in, n_out, a, r)) return -1;
  for (k = 0; k < n; ++k) {
    const casadi_real *x1, *u, *m;
    /* numpy's tau + step * arange(n): the product, then the sum */
    t[k] = tau + step * (casadi_real)k;
    dt[k] = hold[k] = (k == n - 1 && last >= 0) ? last : step;
    gbmpc_strided(k, n_in, arg, arg_stride, n_out, res, res_stride, a, r);
    if (f(a, r, iw, w, 0)) return -2 - k;
    x1 = r[col[0]];
    u = r[col[1]];
    m = r[col[2]];
    if (!gbmpc_all_finite(x1, nx) || !gbmpc_all_finite(u, nu) || !gbmpc_all_finite(m, nm) ||
        m[mi[0]] <= 0 || m[mi[1]] < 0 || m[mi[2]] < 0 || (fl >= 0 && m[mi[3]] > fl) ||
        r[col[3]][0] <= 0 || r[col[4]][0] < hip_min) {
      *flagged = 1;
      return k + 1;
    }
  }
  return n;
}

/* One chunk: the ticks, the rows' times, the estimator's block, the region check (gbmpc_chunk).
 * due >= 0: check only if the time after the chunk has reached due - 1e-12 (a negative due: always). */
static casadi_int gbmpc_one_chunk(const gbmpc_loop_t* L, casadi_int n, const casadi_real* sc, casadi_real* tlog,
                                  const casadi_real* xlog, const casadi_real* ulog, const gbmpc_estimator_t* e,
                                  int has_last, casadi_int* formed, const gbmpc_check_t* c, int* checked,
                                  casadi_real due, casadi_real* t_end) {
  casadi_int k, i;
  const casadi_real* m;
  *checked = -1;
  k = gbmpc_ticks(L->f, n, L->n_in, L->arg, L->arg_stride, L->n_out, L->res, L->res_stride, L->iw, L->w,
                  L->t, L->dt, L->hold, sc[0], sc[1], sc[2], L->col, L->nx, L->nu, L->nm, L->mi, sc[3], sc[4],
                  L->flagged);
  if (k < 0) return k;
  for (i = 0; i < k; ++i) tlog[i] = sc[5] + L->t[i];
  if (e) *formed = gbmpc_estimator_block_on(e, e->worker, k, tlog, xlog, ulog, has_last, sc[7]);
  /* the simulator's time after the chunk, t0 + t + dt */
  *t_end = (sc[5] + L->t[k - 1]) + L->dt[k - 1];
  if (!c || *L->flagged || k != n || (e && *formed < 0) || (due >= 0 && !(*t_end >= due - 1e-12))) return k;
  *c->h = sc[6] - *t_end;
  for (i = 0; i < L->nx; ++i) c->x[i] = xlog[L->nx * n + i];
  if (gbmpc_call(c->call)) return k;
  m = c->margins;
  *checked = m[c->ix[0]] + c->lim[0] > 0 && m[c->ix[1]] >= c->lim[1] && m[c->ix[2]] <= c->lim[2] &&
             m[c->ix[3]] <= c->lim[3];
  return k;
}

/* The next chunk as Simulator._chunk lays it out from segment time tau toward `end`, the segment's
 * planned end at h: up to the planned end in one go, past it (a late landing) in short chunks of
 * `late` ticks of `step`. 0 when nothing is left (*left <= 1e-12); else *kk ticks of the *kneed that
 * reach the end, *left the time to it. */
static int gbmpc_next_chunk(casadi_real tau, casadi_real h, casadi_real end, casadi_real step, casadi_int late,
                            casadi_int* kk, casadi_int* kneed, casadi_real* left) {
  casadi_int kh;
  *left = end - tau;
  if (*left <= 1e-12) return 0;
  *kneed = (casadi_int)ceil(*left / step - 1e-9);
  if (h - tau <= 1e-12 && *kneed <= late) {
    *kk = *kneed;
  } else {
    kh = (casadi_int)ceil((h - tau) / step - 1e-9);
    *kk = kh > late ? kh : late;
    if (*kneed < *kk) *kk = *kneed;
  }
  return 1;
}

/* The next chunk's rows: n rows on from the last chunk's first, for the state input of L, its
 * outputs (S->ix) and the log's t, x and u columns. */
static void gbmpc_advance(const gbmpc_loop_t* L, gbmpc_schedule_t* S, casadi_int n, casadi_real** tlog,
                          casadi_real** xlog, casadi_real** ulog) {
  casadi_int i;
  S->done += n;
  L->arg[S->ix[0]] += L->arg_stride[S->ix[0]] * n;
  for (i = 1; i < 6; ++i) L->res[S->ix[i]] += L->res_stride[S->ix[i]] * n;
  *tlog += n;
  *xlog += L->nx * n;
  *ulog += L->nu * n;
}

/* Simulator._chunk's reading of a chunk whose last tick (k - 1) is flagged, and the landing
 * Simulator._impact and Controller.land would make of it, without writing anything outside A's
 * scratch: 1 when the tick ends in an impact (no problem at its start, the swing ankle above the
 * ground there and on it at the end) located by gbmpc_locate as TickLoop.locate locates it, at the
 * planned end of an impact edge (the segment's target an impact waypoint whose next waypoint is of the
 * other stance and has an edge in `next`, the table of the graph active after the landing), before
 * S->max_time, valid (Simulator._impact's checks of the impact margins), and the call may make
 * landings (H->landings). Then *t_land is its time and x_plus the state
 * after it; A's landing outputs hold the landing's row (lam, margins, feet). Anything else: 0, and
 * Python makes the landing or the failure itself. */
static int gbmpc_landing(const gbmpc_loop_t* L, const gbmpc_schedule_t* S, const gbmpc_handover_t* H,
                         const gbmpc_stance_t* A, const casadi_int* next, casadi_int k, const casadi_real* q,
                         casadi_real* t_land, casadi_real* x_plus) {
  const casadi_real* a[GBMPC_MAP_MAX_ARG];
  const casadi_real *x1, *u, *m, *im;
  casadi_int kf = k - 1, i, j, node, nx = L->nx;
  casadi_real b;
  if (k < 1 || !H->landings || !H->impact[H->target] || nx > GBMPC_MAP_MAX_ARG) return 0;
  node = H->dest[H->target];
  if (node < 0 || H->mode[node] == H->loop_mode || next[node] < 0) return 0;
  x1 = L->res[L->col[0]] + L->res_stride[L->col[0]] * kf;
  u = L->res[L->col[1]] + L->res_stride[L->col[1]] * kf;
  m = L->res[L->col[2]] + L->res_stride[L->col[2]] * kf;
  if (!gbmpc_all_finite(x1, nx) || !gbmpc_all_finite(u, L->nu) || !gbmpc_all_finite(m, L->nm) ||
      m[L->mi[0]] <= 0 || m[L->mi[1]] < 0 || m[L->mi[2]] < 0 || (q[3] >= 0 && m[L->mi[3]] > q[3]))
    return 0;   /* a problem at the tick's start */
  if (!(L->res[L->col[3]][L->res_stride[L->col[3]] * kf] <= 0) || !(m[A->clearance] > H->ground_tol))
    return 0;   /* the hip low, or the swing ankle on the ground without a landing */
  for (i = 0; i < L->n_in; ++i) a[i] = L->arg[i] + L->arg_stride[i] * kf;
  a[A->dt_arg] = A->s;
  if (gbmpc_locate(L->f, a, A->one_res, L->iw, L->w, A->s, L->dt[kf], A->locate_col, A->clearance, nx,
                   H->root_tol, A->x_out, &b) < 0)
    return 0;
  *t_land = (q[5] + L->t[kf]) + b;
  if (*t_land >= S->max_time || !gbmpc_all_finite(A->x_out, nx)) return 0;
  for (j = 0; j < GBMPC_LANDING_FNS; ++j) {
    for (i = 0; i < 5; ++i) A->q_in[j][i] = A->x_out[i];
    if (A->v_in[j])
      for (i = 0; i < nx - 5; ++i) A->v_in[j][i] = A->x_out[5 + i];
    if (A->u_in[j])
      for (i = 0; i < L->nu; ++i) A->u_in[j][i] = u[i];
    if (gbmpc_call(A->fn[j])) return 0;
  }
  im = A->out[3];
  if (!gbmpc_all_finite(im, A->n_out[3]) || !(im[H->impulse_y] > 0) || !(im[H->lift_off] > 0)) return 0;
  for (i = 0; i < 5; ++i) x_plus[i] = A->x_out[i];
  for (i = 0; i < nx - 5; ++i) x_plus[5 + i] = A->out[4][i];
  return 1;
}

/* Simulator._run's arrivals at ordinary targets and its planned landings in the call (gbmpc_chunk
 * with S->handover): while a chunk ran to its segment's end unflagged and the segment's target is
 * not an impact waypoint, the controller's hand-over to the active graph's next edge (Controller.
 * arrive: the segment from the arrival's state and time to the edge's target waypoint in the edge's
 * duration, its final torque computed again); when a chunk's last tick ends in a landing that
 * gbmpc_landing accepts, the landing's row in the log, the state after the impact on the row after
 * it, and Controller.land's segment from the waypoint after the impact on the other stance's loop;
 * when an impact edge's chunk ran to its planned end, its late stretch in short chunks of S->late
 * ticks (H->landings). A landing that ends a walking phase begins the next one there (its graph's
 * table, its rest clock from the landing) as Simulator._next_phase does; one in a phase that rests
 * is made while the phase is within its settle time. Each new segment's first chunk is laid out as _chunk lays it out
 * (gbmpc_next_chunk) and run on the next rows of the log. It stops at a waypoint with no edge or of
 * another mode, at S->max_time, when the chunk would not fit its loop's buffers or the rows bound,
 * after H->max_arrivals, when a final torque fails, and at any flagged tick gbmpc_landing does not
 * accept: Python then makes that arrival, landing or failure itself. In a phase that rests it also
 * stops where Simulator._arrival would end the phase or the run: at a waypoint's self-loop whose
 * arrival completes the rest, or at another arrival past the phase's settle time (the clock kept
 * here as _arrival keeps it; Python keeps its own). n, k, q, the log pointers and t are the last
 * chunk's as gbmpc_chunk has them; H->loop_mode says whose loop ran it. */
static casadi_int gbmpc_handovers(const gbmpc_loop_t* L, gbmpc_schedule_t* S, gbmpc_handover_t* H, casadi_int n,
                                  casadi_int k, casadi_real* q, casadi_real* tlog, casadi_real* xlog,
                                  casadi_real* ulog, casadi_real t, casadi_int* formed, int* checked) {
  casadi_int node, nxt, kneed, kk, i, skip, nx = L->nx, nu = L->nu;
  casadi_real h, end, tau, left, t_land = 0, x_plus[GBMPC_MAP_MAX_ARG];
  const casadi_real* x;
  gbmpc_stance_t *A, *B;
  gbmpc_loop_t* LB;
  const gbmpc_phase_t *P, *Q = 0;
  const casadi_int* next;
  const casadi_real* next_h;
  int landing, ends = 0;
  H->arrivals = 0;
  for (;;) {
    A = H->stance[H->loop_mode];
    if (H->arrivals >= H->max_arrivals) break;
    landing = 0;
    next = H->next;
    next_h = H->next_h;
    if (*L->flagged) {
      /* Simulator._impact's phase bookkeeping: the landing that ends a walking phase begins the next
       * phase (its graph active at once); the one that ends the scenario is Python's */
      P = H->phases + H->phase;
      ends = P->strides >= 0 && H->impacts + 1 >= P->strides;
      Q = !ends ? P : H->phase + 1 < H->n_phases ? P + 1 : 0;
      if (!Q) break;
      next = Q->next;
      next_h = Q->next_h;
      if (!gbmpc_landing(L, S, H, A, next, k, q, &t_land, x_plus)) break;
      if (P->strides < 0 && !(t_land - H->phase_start <= H->settle)) break;   /* Simulator._unsettled */
      node = H->dest[H->target];
      B = H->stance[1 - H->loop_mode];
      skip = k + 1;   /* the chunk's rows up to its flagged tick, then the landing's */
      landing = 1;
    } else if (k != n) {
      break;
    } else if (!H->full) {   /* an impact edge past its planned end: the next short chunk of its late stretch */
      if (!H->landings || !H->impact[H->target] || t >= S->max_time) break;
      tau = t - q[5];
      if (!gbmpc_next_chunk(tau, H->h, H->h + H->late_limit, q[1], S->late, &kk, &kneed, &left)) break;
      if (kk > A->capacity || S->done + n + kk + 1 > S->rows) break;
      gbmpc_advance(L, S, n, &tlog, &xlog, &ulog);
      q[0] = tau;
      q[2] = kk == kneed ? left - q[1] * (casadi_real)(kk - 1) : -1.0;
      H->full = kk == kneed;
      n = kk;
      k = gbmpc_one_chunk(L, n, q, tlog, xlog, ulog, 0, 0, formed, 0, checked, -1.0, &t);
      if (k < 0) return k;
      continue;
    } else {   /* an arrival at the segment's target */
      node = H->target;
      if (H->impact[node]) break;   /* an impact edge that ran to its late limit */
      if (H->next[node] < 0 || H->mode[node] != H->loop_mode || t >= S->max_time) break;
      if (H->rest_phase) {   /* Simulator._arrival at this arrival, the segment from H->source begun at q[5] */
        if (H->source == node) {
          if (isnan(H->rest_since)) H->rest_since = q[5];
          if (t - H->rest_since >= H->rest - 1e-9) break;
        } else {
          H->rest_since = NAN;
          if (!(t - H->phase_start <= H->settle)) break;
        }
      }
      B = A;
      skip = n;
    }
    nxt = next[node];
    h = next_h[node];
    end = H->impact[nxt] ? h + H->late_limit : h;   /* from tau 0: Controller._begin's t0 is the time it begins */
    if (!gbmpc_next_chunk(0.0, h, end, q[1], S->late, &kk, &kneed, &left)) break;
    if (kk > B->capacity || S->done + skip + kk + 1 > S->rows) break;
    x = landing ? x_plus : xlog + nx * n;   /* the segment's start: after the impact, or the arrival's */
    for (i = 0; i < nx; ++i) {
      B->f_xs[i] = x[i];
      B->f_xf[i] = H->wp[nx * nxt + i];
    }
    *B->f_h = h;
    if (gbmpc_call(B->final)) break;
    if (gbmpc_call(B->segment)) break;
    /* made: the records, the log's rows, the new segment's inputs and rows */
    if (landing) t = t_land;
    H->arrival_t[H->arrivals] = t;
    H->arrival_row[H->arrivals] = S->done + (landing ? k : n);
    H->arrival_kind[H->arrivals] = landing;
    H->arrivals++;
    if (landing) {   /* Simulator._log_state's row at the landing, then the state after the impact */
      const casadi_real* u = ulog + nu * (k - 1);
      tlog[k] = t_land;
      for (i = 0; i < nx; ++i) xlog[nx * k + i] = A->x_out[i];
      for (i = 0; i < nu; ++i) ulog[nu * k + i] = u[i];
      for (i = 0; i < 3; ++i) {   /* lam, margins, feet: BOUND's last three */
        casadi_int r = S->ix[3 + i], j;
        casadi_real* row = L->res[r] + L->res_stride[r] * k;
        for (j = 0; j < A->n_out[i]; ++j) row[j] = A->out[i][j];
      }
      for (i = 0; i < nx; ++i) xlog[nx * (k + 1) + i] = x_plus[i];
      LB = B->loop;   /* the other stance's loop on the rows after them */
      LB->arg[S->ix[0]] = xlog + nx * skip;
      LB->res[S->ix[1]] = xlog + nx * (skip + 1);
      for (i = 2; i < 6; ++i) LB->res[S->ix[i]] = L->res[S->ix[i]] + L->res_stride[S->ix[i]] * skip;
      H->impacts++;
      if (ends) {   /* Simulator._next_phase */
        H->phase++;
        H->impacts = 0;
        H->next = Q->next;
        H->next_h = Q->next_h;
        H->rest_phase = Q->strides < 0;
        H->rest = Q->rest;
        H->settle = Q->settle;
        H->rest_since = NAN;
        H->phase_start = t_land;
      }
      H->loop_mode = 1 - H->loop_mode;
      L = LB;
    }
    for (i = 0; i < nx; ++i) {
      B->seg_xs[i] = x[i];
      B->seg_xf[i] = H->wp[nx * nxt + i];
    }
    *B->seg_h = h;
    for (i = 0; i < B->nu_end; ++i) B->seg_u[i] = B->f_u[i];
    for (i = 0; i < B->nseg; ++i) B->seg[i] = B->seg_new[i];
    H->source = node;
    H->target = nxt;
    H->h = h;
    if (landing) {   /* the other loop's pointers are set: the log's rows on alone */
      S->done += skip;
      tlog += skip;
      xlog += nx * skip;
      ulog += nu * skip;
    } else {
      gbmpc_advance(L, S, skip, &tlog, &xlog, &ulog);
    }
    q[0] = 0.0;
    q[2] = kk == kneed ? left - q[1] * (casadi_real)(kk - 1) : -1.0;
    q[5] = t;
    q[6] = t + h;
    H->full = kk == kneed;
    n = kk;
    k = gbmpc_one_chunk(L, n, q, tlog, xlog, ulog, 0, 0, formed, 0, checked, -1.0, &t);
    if (k < 0) return k;
  }
  return k;
}

casadi_int gbmpc_chunk(const gbmpc_loop_t* L, casadi_int n, const casadi_real* sc, casadi_real* tlog,
                       casadi_real* xlog, casadi_real* ulog, const gbmpc_estimator_t* e,
                       int has_last, casadi_int* formed, const gbmpc_check_t* c, int* checked,
                       gbmpc_schedule_t* S) {
  casadi_real t = 0, tau, end, left, last, q[8];
  casadi_int k, kneed, kk, i, nu = L->nu;
  k = gbmpc_one_chunk(L, n, sc, tlog, xlog, ulog, e, has_last, formed, c, checked, S && c ? S->tc : -1.0, &t);
  if (!S) return k;
  S->done = S->checks = 0;
  S->drawn = n;
  S->passed = 0;
  for (i = 0; i < 8; ++i) q[i] = sc[i];
  /* Simulator._run's loop while each chunk ends at a due check its plan passes */
  while (k == n && !*L->flagged && *checked == 1 && !(e && (*formed < 0 || (*formed > 0 && *formed < e->state[6])))) {
    S->tc = t + S->period;   /* Controller.recheck: the next check */
    S->checks++;
    S->passed = 1;
    tau = t - q[5];
    end = S->end_cap;
    if (S->tc <= S->check_end && S->tc - q[5] < end) end = S->tc - q[5];
    if (t >= S->max_time) break;
    if (!gbmpc_next_chunk(tau, S->h, end, q[1], S->late, &kk, &kneed, &left)) break;
    if (kk != kneed || kk > S->capacity || S->done + n + kk + 1 > S->rows ||
        (S->noise && S->drawn + kk > S->noise_rows))
      break;
    if (S->noise) {   /* the chunk's noise rows, next in the order they were drawn */
      for (i = 0; i < S->nw * kk; ++i) S->w[i] = S->noise[S->nw * S->drawn + i];
      S->drawn += kk;
    }
    if (e) {   /* the block's last row is the next one's measurement before (Estimator.block_start) */
      casadi_real* prev = e->last;
      prev[0] = tlog[n - 1];
      for (i = 0; i < 10; ++i) prev[1 + i] = xlog[L->nx * (n - 1) + i];
      for (i = 0; i < 5; ++i) prev[11 + i] = ulog[nu * (n - 1) + i];
    }
    /* the next rows of the log: the state input at the last one written, the outputs after them */
    gbmpc_advance(L, S, n, &tlog, &xlog, &ulog);
    last = left - q[1] * (casadi_real)(kk - 1);
    q[0] = tau;
    q[2] = last;
    n = kk;
    S->passed = 0;
    k = gbmpc_one_chunk(L, n, q, tlog, xlog, ulog, e, 1, formed, S->tc <= S->check_end ? c : 0, checked, S->tc,
                        &t);
  }
  if (S->handover && !c && !e) return gbmpc_handovers(L, S, S->handover, n, k, q, tlog, xlog, ulog, t, formed,
                                                      checked);
  return k;
}


static void gbmpc_copy(const casadi_real* from, casadi_int n, casadi_real* to) {
  casadi_int i;
  for (i = 0; i < n; ++i) to[i] = from[i];
}

casadi_int gbmpc_locate(gbmpc_fn f, const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w,
                        casadi_real* s, casadi_real dt, const casadi_int* col, casadi_int mc, casadi_int nx,
                        casadi_real tol, casadi_real* x_out, casadi_real* b_out) {
  casadi_real a = 0, b = dt, fa, fb, c, fc;
  const casadi_real* clr = res[col[1]];
  casadi_int it;
  int side = 0;
  *s = 0;
  if (f(arg, res, iw, w, 0)) return -1;
  fa = res[col[0]][mc];
  *s = b;
  if (f(arg, res, iw, w, 0)) return -1;
  fb = clr[0];
  gbmpc_copy(res[col[2]], nx, x_out);
  for (it = 0; it < 100; ++it) {
    if (b - a < tol) break;
    c = fb != fa ? b - fb * (b - a) / (fb - fa) : 0.5 * (a + b);
    if (!(a < c && c < b)) c = 0.5 * (a + b);
    *s = c;
    if (f(arg, res, iw, w, 0)) return -1;
    fc = clr[0];
    if (fabs(fc) < 1e-13) {
      b = c;
      gbmpc_copy(res[col[2]], nx, x_out);
      break;
    }
    if (fc <= 0) {
      b = c;
      fb = fc;
      gbmpc_copy(res[col[2]], nx, x_out);
      if (side == -1) fa *= 0.5;
      side = -1;
    } else {
      a = c;
      fa = fc;
      if (side == 1) fb *= 0.5;
      side = 1;
    }
  }
  *b_out = b;
  return it;
}

/* The estimator's linearizations on a second thread (gbmpc_worker_*; runtime/sim/worker.py). With
 * e->worker, a chunk's block (gbmpc_estimator_block_on) forms its samples and advances the window's
 * state in the calling thread, then queues gbmpc_normal_update on copies of the block's raw rows and
 * slots; the worker runs the queue in order while the caller goes on (the next chunks' ticks, then
 * Python's work between calls). gbmpc_worker_wait returns when the queue is empty: the caller makes
 * it before anything reads or changes the estimator's window, sums or shared inputs, or frees them
 * (runtime/core/estimation.py Estimator._wait). The same calls on the same numbers in the same
 * order as in line, so the sums are the same bit for bit.
 * Whoever finds the next job queued and none running runs it: the worker, or the caller while it
 * waits (for the queue to empty, or for room in it), so a worker the machine gives no CPU to delays
 * nothing but itself. One job runs at a time: completed <= claimed <= completed + 1, and a job is
 * taken by moving `claimed` from `completed` on (compare and swap). While idle the worker yields
 * `spin` times, then sleeps until the next job. One caller thread per worker: `submitted` is
 * written by it only (GCC's __atomic builtins, sequentially consistent: with `sleeping`, no lost
 * wake-up). gbmpc_worker_wait returns the first failure since the last wait (1 + i,
 * gbmpc_normal_update's), else 0. */
typedef struct {
  const gbmpc_estimator_t* e;
  casadi_int n_new, n;
} gbmpc_job_t;

struct gbmpc_worker {
  pthread_t thread;
  pthread_mutex_t mu;
  pthread_cond_t cv;
  int started, sleeping, quit;
  int rc;                                  /* the first failure since the last wait (1 + i), else 0 */
  casadi_int jobs, rows, row_size, slots;  /* the ring's jobs; raw rows and slots a job holds */
  casadi_int spin;                         /* yields while idle before the worker sleeps */
  casadi_int submitted, claimed, completed;
  casadi_int by_caller;                    /* jobs the caller ran itself */
  gbmpc_job_t* job;
  casadi_real* raw;
  casadi_int* slot;
};

#define GBMPC_LOAD(p) __atomic_load_n(p, __ATOMIC_SEQ_CST)
#define GBMPC_STORE(p, v) __atomic_store_n(p, v, __ATOMIC_SEQ_CST)

/* The next job, if one is queued and none is running: 1 when this thread ran it. */
static int gbmpc_worker_run_next(gbmpc_worker_t* W) {
  casadi_int c = GBMPC_LOAD(&W->completed), expect = c, i;
  const gbmpc_job_t* j;
  const gbmpc_estimator_t* e;
  int rc;
  if (c == GBMPC_LOAD(&W->submitted) ||
      !__atomic_compare_exchange_n(&W->claimed, &expect, c + 1, 0, __ATOMIC_SEQ_CST, __ATOMIC_SEQ_CST))
    return 0;
  i = c % W->jobs;
  j = W->job + i;
  e = j->e;
  rc = gbmpc_update_window(e, j->n_new, W->raw + i * W->rows * W->row_size, j->n, W->slot + i * W->slots);
  if (rc && !W->rc) W->rc = rc;
  GBMPC_STORE(&W->completed, c + 1);
  return 1;
}

static void* gbmpc_worker_main(void* arg) {
  gbmpc_worker_t* W = (gbmpc_worker_t*)arg;
  casadi_int spins = 0;
  for (;;) {
    if (gbmpc_worker_run_next(W)) {
      spins = 0;
      continue;
    }
    if (GBMPC_LOAD(&W->quit)) return 0;
    if (++spins < W->spin) {
      sched_yield();
      continue;
    }
    pthread_mutex_lock(&W->mu);
    GBMPC_STORE(&W->sleeping, 1);
    while (GBMPC_LOAD(&W->claimed) == GBMPC_LOAD(&W->submitted) && !GBMPC_LOAD(&W->quit))
      pthread_cond_wait(&W->cv, &W->mu);
    GBMPC_STORE(&W->sleeping, 0);
    pthread_mutex_unlock(&W->mu);
    spins = 0;
  }
}

/* The caller waits until fewer than `left` jobs are queued or running, running the next ones itself
 * whenever none is running. */
static void gbmpc_worker_until(gbmpc_worker_t* W, casadi_int left) {
  while (W->submitted - GBMPC_LOAD(&W->completed) > left) {
    if (gbmpc_worker_run_next(W))
      W->by_caller++;
    else
      sched_yield();
  }
}

int gbmpc_worker_wait(gbmpc_worker_t* W) {
  int rc;
  gbmpc_worker_until(W, 0);
  rc = W->rc;
  W->rc = 0;
  return rc;
}

/* Queue gbmpc_update_window(e, n_new, raw, n, e->slots). A job
 * larger than the ring's (rows, slots) runs here once the queue is empty: the same order. */
static int gbmpc_worker_submit(gbmpc_worker_t* W, const gbmpc_estimator_t* e, casadi_int n_new,
                               const casadi_real* raw, casadi_int n) {
  casadi_int s = W->submitted, i = s % W->jobs, j, size = e->row[5];
  if (n_new > W->rows || n > W->slots || size > W->row_size) {
    int rc = gbmpc_worker_wait(W);
    if (rc) return rc;
    return gbmpc_update_window(e, n_new, raw, n, e->slots);
  }
  gbmpc_worker_until(W, W->jobs - 1);   /* room for one */
  for (j = 0; j < n_new * size; ++j) W->raw[i * W->rows * W->row_size + j] = raw[j];
  for (j = 0; j < n; ++j) W->slot[i * W->slots + j] = e->slots[j];
  W->job[i].e = e;
  W->job[i].n_new = n_new;
  W->job[i].n = n;
  GBMPC_STORE(&W->submitted, s + 1);
  if (GBMPC_LOAD(&W->sleeping)) {
    pthread_mutex_lock(&W->mu);
    pthread_cond_signal(&W->cv);
    pthread_mutex_unlock(&W->mu);
  }
  return 0;
}

/* Jobs queued so far (which 0) and of them those the caller ran itself (1): counts for the tests. */
casadi_int gbmpc_worker_jobs(const gbmpc_worker_t* W, int which) { return which ? W->by_caller : W->submitted; }

/* start 0: no thread (the caller runs every job itself when it waits: the tests' check of that path). */
gbmpc_worker_t* gbmpc_worker_new(casadi_int jobs, casadi_int rows, casadi_int row_size, casadi_int slots,
                                 casadi_int spin, int start) {
  gbmpc_worker_t* W;
  if (jobs < 1 || rows < 1 || row_size < 1 || slots < 1 || spin < 0) return 0;
  W = (gbmpc_worker_t*)calloc(1, sizeof *W);
  if (!W) return 0;
  W->jobs = jobs;
  W->rows = rows;
  W->row_size = row_size;
  W->slots = slots;
  W->spin = spin;
  W->job = (gbmpc_job_t*)calloc((size_t)jobs, sizeof *W->job);
  W->raw = (casadi_real*)calloc((size_t)(jobs * rows * row_size), sizeof *W->raw);
  W->slot = (casadi_int*)calloc((size_t)(jobs * slots), sizeof *W->slot);
  if (!W->job || !W->raw || !W->slot || pthread_mutex_init(&W->mu, 0)) goto fail;
  if (pthread_cond_init(&W->cv, 0)) {
    pthread_mutex_destroy(&W->mu);
    goto fail;
  }
  if (start && pthread_create(&W->thread, 0, gbmpc_worker_main, W)) {
    pthread_cond_destroy(&W->cv);
    pthread_mutex_destroy(&W->mu);
    goto fail;
  }
  W->started = start != 0;
  return W;
fail:
  free(W->job);
  free(W->raw);
  free(W->slot);
  free(W);
  return 0;
}

void gbmpc_worker_free(gbmpc_worker_t* W) {
  if (!W) return;
  gbmpc_worker_wait(W);
  if (W->started) {
    pthread_mutex_lock(&W->mu);
    GBMPC_STORE(&W->quit, 1);
    pthread_cond_signal(&W->cv);
    pthread_mutex_unlock(&W->mu);
    pthread_join(W->thread, 0);
  }
  pthread_cond_destroy(&W->cv);
  pthread_mutex_destroy(&W->mu);
  free(W->job);
  free(W->raw);
  free(W->slot);
  free(W);
}
