/* Example: evaluate the exported keyframe problem once and print the results.
 *
 * Build: cc -O2 -o example main.c @NAME@.c -lm       Run: ./example [@NAME@_data.txt]
 *
 * The data file holds "n_controls n_parameters", then u and p, one value per line.
 * Every function uses CasADi's calling convention: arrays of input and output
 * pointers plus integer and real work arrays sized by <function>_work().
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "@NAME@.h"

typedef int (*eval_t)(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);
typedef int (*work_t)(casadi_int *sz_arg, casadi_int *sz_res, casadi_int *sz_iw, casadi_int *sz_w);

/* Call one generated function on n_in inputs and n_out outputs; 0 on success. */
static int call(eval_t eval, work_t work, int (*checkout)(void), void (*release)(int),
                const casadi_real **in, int n_in, casadi_real **out, int n_out) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w, i;
  int mem, flag;
  const casadi_real **arg;
  casadi_real **res, *w;
  casadi_int *iw;
  if (work(&sz_arg, &sz_res, &sz_iw, &sz_w)) return 1;
  arg = malloc((sz_arg > 0 ? sz_arg : 1) * sizeof *arg);
  res = malloc((sz_res > 0 ? sz_res : 1) * sizeof *res);
  iw = malloc((sz_iw > 0 ? sz_iw : 1) * sizeof *iw);
  w = malloc((sz_w > 0 ? sz_w : 1) * sizeof *w);
  if (!arg || !res || !iw || !w) return 1;
  for (i = 0; i < sz_arg; ++i) arg[i] = i < n_in ? in[i] : 0;
  for (i = 0; i < sz_res; ++i) res[i] = i < n_out ? out[i] : 0;
  mem = checkout();
  flag = eval(arg, res, iw, w, mem);
  release(mem);
  free(arg); free(res); free(iw); free(w);
  return flag;
}

#define CALL(f, in, n_in, out, n_out) \
  call(f, f##_work, f##_checkout, f##_release, in, n_in, out, n_out)

int main(int argc, char **argv) {
  const char *data = argc > 1 ? argv[1] : "@NAME@_data.txt";
  FILE *fh = fopen(data, "r");
  long n_u, n_p, i;
  casadi_int n_state, n_cols;
  casadi_real *u, *p, *grad, *Q, phi = 0, norm = 0;
  if (!fh) { fprintf(stderr, "cannot open %s\n", data); return 1; }
  if (fscanf(fh, "%ld %ld", &n_u, &n_p) != 2) { fprintf(stderr, "bad header in %s\n", data); return 1; }
  if (n_u != @NAME@_objective_gradient_sparsity_in(0)[0] || n_p != @NAME@_objective_gradient_sparsity_in(1)[0]) {
    fprintf(stderr, "%s holds %ld controls and %ld parameters; this code expects %lld and %lld\n", data, n_u,
            n_p, (long long) @NAME@_objective_gradient_sparsity_in(0)[0],
            (long long) @NAME@_objective_gradient_sparsity_in(1)[0]);
    return 1;
  }
  u = malloc(n_u * sizeof *u);
  p = malloc(n_p * sizeof *p);
  grad = malloc(n_u * sizeof *grad);
  n_state = @NAME@_simulate_sparsity_out(0)[0];
  n_cols = @NAME@_simulate_sparsity_out(0)[1];
  Q = malloc(n_state * n_cols * sizeof *Q);
  if (!u || !p || !grad || !Q) { fprintf(stderr, "out of memory\n"); return 1; }
  for (i = 0; i < n_u; ++i) if (fscanf(fh, "%lf", &u[i]) != 1) { fprintf(stderr, "short data\n"); return 1; }
  for (i = 0; i < n_p; ++i) if (fscanf(fh, "%lf", &p[i]) != 1) { fprintf(stderr, "short data\n"); return 1; }
  fclose(fh);

  {  /* rollout: Q = [q_0 ... q_N], (n_state, N+1), column-major */
    const casadi_real *in[2] = {u, p};
    casadi_real *out[1] = {Q};
    if (CALL(@NAME@_simulate, in, 2, out, 1)) { fprintf(stderr, "simulate failed\n"); return 1; }
  }
  {  /* objective and gradient in one forward and one backward sweep */
    const casadi_real *in[2] = {u, p};
    casadi_real *out[2] = {&phi, grad};
    if (CALL(@NAME@_objective_gradient, in, 2, out, 2)) { fprintf(stderr, "objective_gradient failed\n"); return 1; }
  }
  for (i = 0; i < n_u; ++i) norm += grad[i] * grad[i];
  printf("n_controls = %ld\n", n_u);
  printf("n_parameters = %ld\n", n_p);
  printf("objective = %.17g\n", phi);
  for (i = 0; i < 3 && i < n_u; ++i) printf("gradient[%ld] = %.17g\n", i, grad[i]);
  printf("gradient[%ld] = %.17g\n", n_u - 1, grad[n_u - 1]);
  printf("gradient_norm = %.17g\n", sqrt(norm));
  printf("final_x0 = %.17g\n", Q[n_state * (n_cols - 1)]);
  free(u); free(p); free(grad); free(Q);
  return 0;
}
