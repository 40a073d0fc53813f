/* The per-step reductions over bodies of the damage accounting, in one pass over a chunk.

   DamageAccumulator.update (ballbot_lab/humanoid/damage.py) folds chunks of n simulations x K
   physics steps x nbody bodies x 3 components of sensed contact force and body acceleration. Done
   with numpy, each reduction is a pass over the whole (n, K, nbody, 3) arrays (and the strided
   views of MuJoCo's sensordata are gathered first): 13 % of a 12.5 Hz training step. This function
   reads each value once and writes only what is per step, per simulation or per body; the rest of
   the accounting (maxima over steps, the impact step, top-k, the yank) stays in Python on those.

   For simulation i and step t with valid[i, t], and the bodies b with mask[b]:
     norm2[i, t] = max_b |F|^2,  sc[i, t] = sum_b |F|^2,
     fz[i, t] = max_b F_z, body[i, t] = the first b attaining it,
     sm[i, t] = sum_b mass2[b] |a + g|^2   (mass2 is zero off the mask),
     body_max[i, b] = max over valid t of F_z, for every body (-inf where no step is valid),
   with F = -force (the sensor reports minus the floor's force on the body) and a = acc, g = gravity.
   An invalid step gives what the zeroed record gives: 0, 0, 0, the first masked body, 0.

   Optionally (records, joint, finite: the whole (n, K, columns) record force and acc are views of,
   the (n, K, njoint) joint torques, and an (n, K) output) the same pass checks the records, which
   it reads anyway, instead of a numpy pass of its own over them:
     finite[i, t] = every value of records[i, t] and joint[i, t] is finite (valid or not),
   and a step then counts only if it is valid and it and every earlier step of the chunk are finite
   (after a NaN or an infinity a simulation's records are not to be trusted). */

#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <float.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

typedef struct {
  Py_buffer view;
  int held;
} Buffer;

static int get(PyObject* obj, Buffer* buf, int flags, int ndim, const char* format, const char* name) {
  if (PyObject_GetBuffer(obj, &buf->view, flags) < 0) {
    return -1;
  }
  buf->held = 1;
  /* numpy names int64 'l' where C long is 64 bits, 'q' elsewhere */
  const char* got = buf->view.format;
  const int int64 = strcmp(format, "q") == 0 && got != NULL && buf->view.itemsize == 8 &&
                    (strcmp(got, "l") == 0 || strcmp(got, "q") == 0);
  if (buf->view.ndim != ndim || got == NULL || (strcmp(got, format) != 0 && !int64)) {
    PyErr_Format(PyExc_ValueError, "%s must be a %d-d array of format '%s'", name, ndim, format);
    return -1;
  }
  return 0;
}

static void release(Buffer* bufs, int count) {
  for (int i = 0; i < count; i++) {
    if (bufs[i].held) {
      PyBuffer_Release(&bufs[i].view);
    }
  }
}

#define AT(array, type, offset) (*(type*)((char*)(array).view.buf + (offset)))

/* Whether every value of row (i, t) of a 3-d float64 buffer is finite: |x| <= DBL_MAX is false for
   infinities and NaN; an AND over the row, branch-free, which the compiler may vectorise where the
   row is contiguous (a simulator record's always is). */
static int all_values_finite(const Buffer* array, Py_ssize_t i, Py_ssize_t t) {
  const Py_ssize_t* st = array->view.strides;
  const Py_ssize_t m = array->view.shape[2];
  const char* row = (const char*)array->view.buf + i * st[0] + t * st[1];
  int ok = 1;
  if (st[2] == (Py_ssize_t)sizeof(double)) {
    const double* x = (const double*)row;
    for (Py_ssize_t c = 0; c < m; c++) {
      ok &= fabs(x[c]) <= DBL_MAX;
    }
  } else {
    for (Py_ssize_t c = 0; c < m; c++) {
      ok &= fabs(*(const double*)(row + c * st[2])) <= DBL_MAX;
    }
  }
  return ok;
}

static PyObject* body_sums(PyObject* self, PyObject* args) {
  PyObject *o_force, *o_acc, *o_gravity, *o_mask, *o_mass2, *o_valid;
  PyObject *o_norm2, *o_sc, *o_fz, *o_body, *o_sm, *o_body_max;
  PyObject *o_records = Py_None, *o_joint = Py_None, *o_finite = Py_None;
  if (!PyArg_ParseTuple(args, "OOOOOOOOOOOO|OOO", &o_force, &o_acc, &o_gravity, &o_mask, &o_mass2, &o_valid,
                        &o_norm2, &o_sc, &o_fz, &o_body, &o_sm, &o_body_max, &o_records, &o_joint, &o_finite)) {
    return NULL;
  }
  Buffer b[15];
  memset(b, 0, sizeof(b));
  enum { FORCE, ACC, GRAVITY, MASK, MASS2, VALID, NORM2, SC, FZ, BODY, SM, BODY_MAX, RECORDS, JOINT, FINITE };
  const int in = PyBUF_RECORDS_RO, out = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE;
  if (get(o_force, &b[FORCE], in, 4, "d", "force") || get(o_acc, &b[ACC], in, 4, "d", "acc") ||
      get(o_gravity, &b[GRAVITY], in, 1, "d", "gravity") || get(o_mask, &b[MASK], in, 1, "?", "mask") ||
      get(o_mass2, &b[MASS2], in, 1, "d", "mass2") || get(o_valid, &b[VALID], in, 2, "?", "valid") ||
      get(o_norm2, &b[NORM2], out, 2, "d", "norm2") || get(o_sc, &b[SC], out, 2, "d", "sc") ||
      get(o_fz, &b[FZ], out, 2, "d", "fz") || get(o_body, &b[BODY], out, 2, "q", "body") ||
      get(o_sm, &b[SM], out, 2, "d", "sm") || get(o_body_max, &b[BODY_MAX], out, 2, "d", "body_max")) {
    release(b, 15);
    return NULL;
  }
  const int check = o_records != Py_None || o_joint != Py_None || o_finite != Py_None;
  if (check && (get(o_records, &b[RECORDS], in, 3, "d", "records") || get(o_joint, &b[JOINT], in, 3, "d", "joint") ||
                get(o_finite, &b[FINITE], out, 2, "?", "finite"))) {
    release(b, 15);
    return NULL;
  }
  const Py_ssize_t* shape = b[FORCE].view.shape;
  const Py_ssize_t n = shape[0], k = shape[1], nbody = shape[2];
  int ok = shape[3] == 3 && b[GRAVITY].view.shape[0] == 3 && b[MASK].view.shape[0] == nbody &&
           b[MASS2].view.shape[0] == nbody;
  for (int d = 0; d < 4; d++) {
    ok = ok && b[ACC].view.shape[d] == shape[d];
  }
  ok = ok && b[VALID].view.shape[0] == n && b[VALID].view.shape[1] == k;
  for (int o = NORM2; o <= SM; o++) {
    ok = ok && b[o].view.shape[0] == n && b[o].view.shape[1] == k;
  }
  ok = ok && b[BODY_MAX].view.shape[0] == n && b[BODY_MAX].view.shape[1] == nbody;
  if (check) {
    for (int o = RECORDS; o <= FINITE; o++) {
      ok = ok && b[o].view.shape[0] == n && b[o].view.shape[1] == k;
    }
  }
  if (!ok) {
    PyErr_SetString(PyExc_ValueError,
                    "shapes: force and acc (n, K, nbody, 3), gravity (3,), mask and mass2 (nbody,), "
                    "valid and the step outputs (n, K), body_max (n, nbody); records, joint (n, K, ...), "
                    "finite (n, K)");
    release(b, 15);
    return NULL;
  }

  const Py_ssize_t *fs = b[FORCE].view.strides, *as = b[ACC].view.strides, *vs = b[VALID].view.strides;
  const Py_ssize_t gs = b[GRAVITY].view.strides[0], ms = b[MASK].view.strides[0], m2s = b[MASS2].view.strides[0];
  const double g[3] = {AT(b[GRAVITY], double, 0), AT(b[GRAVITY], double, gs), AT(b[GRAVITY], double, 2 * gs)};
  double* norm2 = (double*)b[NORM2].view.buf;
  double* sc = (double*)b[SC].view.buf;
  double* fz = (double*)b[FZ].view.buf;
  int64_t* body = (int64_t*)b[BODY].view.buf;
  double* sm = (double*)b[SM].view.buf;
  double* body_max = (double*)b[BODY_MAX].view.buf;
  Py_ssize_t first = 0;
  while (first < nbody && !AT(b[MASK], char, first * ms)) {
    first++;
  }

  char* finite = check ? (char*)b[FINITE].view.buf : NULL;

  Py_BEGIN_ALLOW_THREADS;
  for (Py_ssize_t i = 0; i < n; i++) {
    double* bmax = body_max + i * nbody;
    for (Py_ssize_t j = 0; j < nbody; j++) {
      bmax[j] = -INFINITY;
    }
    int all_finite = 1; /* every step so far of simulation i */
    for (Py_ssize_t t = 0; t < k; t++) {
      const Py_ssize_t s = i * k + t;
      norm2[s] = 0.0, sc[s] = 0.0, fz[s] = 0.0, body[s] = first, sm[s] = 0.0;
      if (check) {
        finite[s] = (char)(all_values_finite(&b[RECORDS], i, t) && all_values_finite(&b[JOINT], i, t));
        all_finite = all_finite && finite[s];
      }
      if (!all_finite || !AT(b[VALID], char, i * vs[0] + t * vs[1])) {
        continue;
      }
      double best_norm2 = 0.0, sum_norm2 = 0.0, best_fz = -INFINITY, sum_m = 0.0;
      Py_ssize_t best_body = first;
      for (Py_ssize_t j = 0; j < nbody; j++) {
        const Py_ssize_t f0 = i * fs[0] + t * fs[1] + j * fs[2], a0 = i * as[0] + t * as[1] + j * as[2];
        const double fx = AT(b[FORCE], double, f0), fy = AT(b[FORCE], double, f0 + fs[3]),
                     fzj = -AT(b[FORCE], double, f0 + 2 * fs[3]);
        if (fzj > bmax[j]) {
          bmax[j] = fzj;
        }
        if (!AT(b[MASK], char, j * ms)) {
          continue;
        }
        const double f2 = fx * fx + fy * fy + fzj * fzj;
        sum_norm2 += f2;
        if (f2 > best_norm2) {
          best_norm2 = f2;
        }
        if (fzj > best_fz) {
          best_fz = fzj, best_body = j;
        }
        const double ax = AT(b[ACC], double, a0) + g[0], ay = AT(b[ACC], double, a0 + as[3]) + g[1],
                     az = AT(b[ACC], double, a0 + 2 * as[3]) + g[2];
        sum_m += AT(b[MASS2], double, j * m2s) * (ax * ax + ay * ay + az * az);
      }
      norm2[s] = best_norm2, sc[s] = sum_norm2, fz[s] = first < nbody ? best_fz : 0.0, body[s] = best_body;
      sm[s] = sum_m;
    }
  }
  Py_END_ALLOW_THREADS;

  release(b, 15);
  Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"body_sums", body_sums, METH_VARARGS,
     "body_sums(force, acc, gravity, mask, mass2, valid, norm2, sc, fz, body, sm, body_max[, records, joint, "
     "finite]): the per-step reductions over bodies of one chunk (see ballbot_lab/humanoid/_fold.c), written "
     "into the outputs; with records, joint and finite, also the records' finiteness per step."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_fold", NULL, -1, methods};

PyMODINIT_FUNC PyInit__fold(void) { return PyModule_Create(&module); }
