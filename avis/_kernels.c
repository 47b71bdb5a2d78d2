/*
 * avis._kernels: the arithmetic of the hot path in C, for the pieces where numpy's per-call
 * overhead on four- to thirty-element arrays (0.3-1 us a call) costs more than the arithmetic.
 *
 * Each kernel does exactly what the Python code next to its caller does, with the same IEEE
 * operations in the same order wherever the result is compared bit for bit (saturation,
 * slew limiting, ADC rounding, row copies); the matrix-vector products sum in row order and
 * may differ from BLAS in the last bit. Callers keep the Python path as the reference and as
 * the fallback when this module was not built (it is an optional extension).
 *
 * Arrays are bound once where they live for a long time (the plant's buffers, the
 * controller's ping-pong buffers, the recorder's ring) into a context held by a PyCapsule;
 * the context keeps a Py_buffer of each, which keeps the arrays alive and their memory in
 * place. Arrays that change per call go through the buffer protocol on each call.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

/* -- buffers ------------------------------------------------------------------------------ */

/* A C-contiguous float64 buffer of exactly `n` elements (n < 0: any length), or an error
   that names the argument. */
static int get_f64(PyObject *obj, Py_buffer *view, const char *name, int writable, Py_ssize_t n) {
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) != 0) {
        PyErr_Format(PyExc_TypeError, "%s must be a C-contiguous%s float64 array", name,
                     writable ? " writable" : "");
        return -1;
    }
    if (view->itemsize != 8 || view->format == NULL || strcmp(view->format, "d") != 0) {
        PyBuffer_Release(view);
        PyErr_Format(PyExc_TypeError, "%s must have dtype float64", name);
        return -1;
    }
    if (n >= 0 && view->len != n * 8) {
        Py_ssize_t got = view->len / 8;
        PyBuffer_Release(view);
        PyErr_Format(PyExc_ValueError, "%s must have %zd elements, got %zd", name, n, got);
        return -1;
    }
    return 0;
}

static int get_u8(PyObject *obj, Py_buffer *view, const char *name, Py_ssize_t n) {
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE | PyBUF_FORMAT) != 0) {
        PyErr_Format(PyExc_TypeError, "%s must be a C-contiguous writable bool array", name);
        return -1;
    }
    if (view->itemsize != 1 || view->format == NULL || strcmp(view->format, "?") != 0 || view->len != n) {
        PyBuffer_Release(view);
        PyErr_Format(PyExc_ValueError, "%s must be a bool array of %zd elements", name, n);
        return -1;
    }
    return 0;
}

/* Conversions that stop at the first failure (the C API forbids calling on with an error set). */
static int as_index(PyObject *obj, Py_ssize_t *out) {
    *out = PyLong_AsSsize_t(obj);
    return (*out == -1 && PyErr_Occurred()) ? -1 : 0;
}

static int as_double(PyObject *obj, double *out) {
    *out = PyFloat_AsDouble(obj);
    return (*out == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

#define N_CH 4

/* Four float64 values from a buffer into dst. */
static int copy4(PyObject *obj, double *dst, const char *name) {
    Py_buffer v;
    if (get_f64(obj, &v, name, 0, N_CH) < 0) return -1;
    memcpy(dst, v.buf, N_CH * sizeof(double));
    PyBuffer_Release(&v);
    return 0;
}

/* y = W x for a row-major (nrow x ncol) W, summed in column order. */
static inline void matvec(const double *W, Py_ssize_t nrow, Py_ssize_t ncol, const double *x, double *y) {
    for (Py_ssize_t i = 0; i < nrow; ++i) {
        const double *w = W + i * ncol;
        double acc = 0.0;
        for (Py_ssize_t j = 0; j < ncol; ++j) acc += w[j] * x[j];
        y[i] = acc;
    }
}

/* -- plant: the linear, undelayed step of avis.drivers.sim.plant.SimulatedPlant ------------------ */

typedef struct {
    Py_buffer W, buf[2], reading, in_range, fl, nz;
    int have_blocks;
    Py_ssize_t nrow, ncol, off_new, off_a1, off_o8, n_block;
    double sat, qinv, adc_step, range;
    int quantize;
} PlantCtx;

static void plant_free(PyObject *cap) {
    PlantCtx *c = (PlantCtx *)PyCapsule_GetPointer(cap, "avis.plant");
    if (c == NULL) return;
    PyBuffer_Release(&c->W);
    PyBuffer_Release(&c->buf[0]);
    PyBuffer_Release(&c->buf[1]);
    PyBuffer_Release(&c->reading);
    PyBuffer_Release(&c->in_range);
    if (c->have_blocks) {
        PyBuffer_Release(&c->fl);
        PyBuffer_Release(&c->nz);
    }
    PyMem_Free(c);
}

PyDoc_STRVAR(plant_new_doc,
"plant_new(W, buf0, buf1, reading, in_range, nrow, off_new, off_a1, off_o8, sat, quantize, qinv, adc_step, range)\n"
"--\n\n"
"Bind the plant's step matrix W (nrow x len(buf)), its two state buffers, its readings (8)\n"
"and range flags (8 bools); returns the context for plant_step.");

static PyObject *plant_new(PyObject *self, PyObject *args) {
    PyObject *W, *b0, *b1, *reading, *in_range;
    Py_ssize_t nrow, off_new, off_a1, off_o8;
    double sat, qinv, adc_step, range;
    int quantize;
    if (!PyArg_ParseTuple(args, "OOOOOnnnndpddd", &W, &b0, &b1, &reading, &in_range, &nrow, &off_new,
                          &off_a1, &off_o8, &sat, &quantize, &qinv, &adc_step, &range))
        return NULL;
    PlantCtx *c = PyMem_Calloc(1, sizeof(PlantCtx));
    if (c == NULL) return PyErr_NoMemory();
    int got = 0;  /* how many buffers are held, to release them on an error */
    Py_buffer *held[5] = {&c->buf[0], &c->buf[1], &c->reading, &c->in_range, &c->W};
    if (get_f64(b0, &c->buf[0], "buf0", 1, -1) < 0) goto fail;
    got = 1;
    Py_ssize_t nv = c->buf[0].len / 8;
    if (get_f64(b1, &c->buf[1], "buf1", 1, nv) < 0) goto fail;
    got = 2;
    if (get_f64(reading, &c->reading, "reading", 1, 8) < 0) goto fail;
    got = 3;
    if (get_u8(in_range, &c->in_range, "in_range", 8) < 0) goto fail;
    got = 4;
    if (nrow <= 0 || nrow > nv || off_new < 0 || off_new + N_CH > nv || off_a1 < 0 || off_a1 + N_CH > nv ||
        off_o8 < 0 || off_o8 + 8 > nrow) {
        PyErr_SetString(PyExc_ValueError, "plant_new: offsets or row count outside the buffers");
        goto fail;
    }
    if (get_f64(W, &c->W, "W", 0, nrow * nv) < 0) goto fail;
    got = 5;
    c->nrow = nrow;
    c->ncol = nv;
    c->off_new = off_new;
    c->off_a1 = off_a1;
    c->off_o8 = off_o8;
    c->sat = sat;
    c->quantize = quantize;
    c->qinv = qinv;
    c->adc_step = adc_step;
    c->range = range;
    PyObject *cap = PyCapsule_New(c, "avis.plant", plant_free);
    if (cap == NULL) goto fail;
    return cap;
fail:
    for (int k = 0; k < got; ++k) PyBuffer_Release(held[k]);
    PyMem_Free(c);
    return NULL;
}

PyDoc_STRVAR(plant_blocks_doc,
"plant_blocks(ctx, floor, noise)\n--\n\n"
"Bind a new block of floor samples (n x 4) and sensor noise (n x 8).");

static PyObject *plant_blocks(PyObject *self, PyObject *args) {
    PyObject *cap, *fl, *nz;
    if (!PyArg_ParseTuple(args, "OOO", &cap, &fl, &nz)) return NULL;
    PlantCtx *c = (PlantCtx *)PyCapsule_GetPointer(cap, "avis.plant");
    if (c == NULL) return NULL;
    Py_buffer vf, vn;
    if (get_f64(fl, &vf, "floor", 0, -1) < 0) return NULL;
    if (vf.len % (8 * N_CH) != 0 || get_f64(nz, &vn, "noise", 0, (vf.len / (8 * N_CH)) * 8) < 0) {
        if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "floor must have 4 columns");
        PyBuffer_Release(&vf);
        return NULL;
    }
    if (c->have_blocks) {
        PyBuffer_Release(&c->fl);
        PyBuffer_Release(&c->nz);
    }
    c->fl = vf;
    c->nz = vn;
    c->n_block = vf.len / (8 * N_CH);
    c->have_blocks = 1;
    Py_RETURN_NONE;
}

PyDoc_STRVAR(plant_step_doc,
"plant_step(ctx, cur, i, force) -> bool\n--\n\n"
"One sample: force (4) saturated and floor sample i into buffer cur, the step into the\n"
"other buffer, then the readings (noise row i, ADC rounding). True when every reading is\n"
"finite and inside the range (range flags all set); False leaves the clipping and flagging\n"
"to the caller.");

static PyObject *plant_step(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "plant_step(ctx, cur, i, force) takes 4 arguments");
        return NULL;
    }
    PlantCtx *c = (PlantCtx *)PyCapsule_GetPointer(args[0], "avis.plant");
    if (c == NULL) return NULL;
    Py_ssize_t cur, i;
    if (as_index(args[1], &cur) < 0 || as_index(args[2], &i) < 0) return NULL;
    if ((cur != 0 && cur != 1) || !c->have_blocks || i < 0 || i >= c->n_block) {
        PyErr_SetString(PyExc_IndexError, "plant_step: buffer must be 0 or 1 and the sample inside the bound block");
        return NULL;
    }
    double f[N_CH];
    if (copy4(args[3], f, "force") < 0) return NULL;
    double *v = (double *)c->buf[cur].buf, *o = (double *)c->buf[1 - cur].buf;
    const double *fl = (const double *)c->fl.buf + i * N_CH;
    const double *nz = (const double *)c->nz.buf + i * 8;
    double sat = c->sat;
    for (int k = 0; k < N_CH; ++k) {  /* amplifier saturation; NaN passes, as in Python */
        double x = f[k];
        v[c->off_new + k] = x > sat ? sat : (x < -sat ? -sat : x);
        v[c->off_a1 + k] = fl[k];
    }
    matvec((const double *)c->W.buf, c->nrow, c->ncol, v, o);
    double *raw = (double *)c->reading.buf, r = c->range;
    const double *o8 = o + c->off_o8;
    int ok = 1;
    for (int k = 0; k < 8; ++k) {
        double x = o8[k] + nz[k];
        if (c->quantize) x = nearbyint(x * c->qinv) * c->adc_step;  /* np.rint: half to even */
        raw[k] = x;
        if (!(x < r && x > -r)) ok = 0;  /* also NaN */
    }
    if (ok) memset(c->in_range.buf, 1, 8);
    return PyBool_FromLong(ok);
}

/* -- controller: avis.controllers.step.StepController.step ------------------------------- */

typedef struct {
    Py_buffer M, buf[2], out;
    Py_ssize_t n;  /* states; buffers hold n + 4 */
} SSCtx;

static void ss_free(PyObject *cap) {
    SSCtx *c = (SSCtx *)PyCapsule_GetPointer(cap, "avis.ss");
    if (c == NULL) return;
    PyBuffer_Release(&c->M);
    PyBuffer_Release(&c->buf[0]);
    PyBuffer_Release(&c->buf[1]);
    PyBuffer_Release(&c->out);
    PyMem_Free(c);
}

PyDoc_STRVAR(ss_new_doc,
"ss_new(M, buf0, buf1, out)\n--\n\n"
"Bind the fused [[A, B], [C, D]] (n+4 square), the two [state; input] buffers and the output.");

static PyObject *ss_new(PyObject *self, PyObject *args) {
    PyObject *M, *b0, *b1, *out;
    if (!PyArg_ParseTuple(args, "OOOO", &M, &b0, &b1, &out)) return NULL;
    SSCtx *c = PyMem_Calloc(1, sizeof(SSCtx));
    if (c == NULL) return PyErr_NoMemory();
    int got = 0;
    Py_buffer *held[4] = {&c->buf[0], &c->buf[1], &c->out, &c->M};
    if (get_f64(b0, &c->buf[0], "buf0", 1, -1) < 0) goto fail;
    got = 1;
    Py_ssize_t m = c->buf[0].len / 8;
    if (m <= N_CH) {
        PyErr_SetString(PyExc_ValueError, "ss_new: buffers must hold the state and 4 inputs");
        goto fail;
    }
    if (get_f64(b1, &c->buf[1], "buf1", 1, m) < 0) goto fail;
    got = 2;
    if (get_f64(out, &c->out, "out", 1, N_CH) < 0) goto fail;
    got = 3;
    if (get_f64(M, &c->M, "M", 0, m * m) < 0) goto fail;
    got = 4;
    c->n = m - N_CH;
    PyObject *cap = PyCapsule_New(c, "avis.ss", ss_free);
    if (cap == NULL) goto fail;
    return cap;
fail:
    for (int k = 0; k < got; ++k) PyBuffer_Release(held[k]);
    PyMem_Free(c);
    return NULL;
}

PyDoc_STRVAR(ss_step_doc,
"ss_step(ctx, cur, y)\n--\n\n"
"y (4) into the input slots of buffer cur, [s'; v] = M [s; y] into the other buffer, v to out.");

static PyObject *ss_step(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "ss_step(ctx, cur, y) takes 3 arguments");
        return NULL;
    }
    SSCtx *c = (SSCtx *)PyCapsule_GetPointer(args[0], "avis.ss");
    if (c == NULL) return NULL;
    Py_ssize_t cur;
    if (as_index(args[1], &cur) < 0) return NULL;
    if (cur != 0 && cur != 1) {
        PyErr_SetString(PyExc_IndexError, "ss_step: buffer must be 0 or 1");
        return NULL;
    }
    Py_buffer vy;
    if (get_f64(args[2], &vy, "y", 0, N_CH) < 0) return NULL;
    Py_ssize_t n = c->n, m = n + N_CH;
    double *z = (double *)c->buf[cur].buf, *w = (double *)c->buf[1 - cur].buf;
    memcpy(z + n, vy.buf, N_CH * sizeof(double));
    PyBuffer_Release(&vy);
    matvec((const double *)c->M.buf, m, m, z, w);
    memcpy(c->out.buf, w + n, N_CH * sizeof(double));
    Py_RETURN_NONE;
}

/* -- limiter: avis.runtime.limits.ForceLimiter.apply (finite requests) ------------------------- */

PyDoc_STRVAR(limit_doc,
"limit(request, out, force_limit, max_step) -> (peak, flags) or None\n--\n\n"
"Clip the request to +-force_limit, then move out towards it by at most max_step per channel.\n"
"flags: 1 saturated, 2 slewed. None (out untouched) when the request is not finite.");

static PyObject *limit(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "limit(request, out, force_limit, max_step) takes 4 arguments");
        return NULL;
    }
    double lim, step;
    if (as_double(args[2], &lim) < 0 || as_double(args[3], &step) < 0) return NULL;
    Py_buffer vr, vo;
    if (get_f64(args[0], &vr, "request", 0, N_CH) < 0) return NULL;
    if (get_f64(args[1], &vo, "out", 1, N_CH) < 0) {
        PyBuffer_Release(&vr);
        return NULL;
    }
    double r[N_CH], *o = (double *)vo.buf;
    memcpy(r, vr.buf, sizeof r);
    PyBuffer_Release(&vr);
    double sum = r[0] + r[1] + r[2] + r[3];
    if (!isfinite(sum)) {  /* NaN, inf or an overflow: the caller's array path decides */
        PyBuffer_Release(&vo);
        Py_RETURN_NONE;
    }
    double peak = 0.0;
    for (int k = 0; k < N_CH; ++k) {
        double a = fabs(r[k]);
        if (a > peak) peak = a;
    }
    long flags = 0;
    if (peak > lim) {
        flags |= 1;
        for (int k = 0; k < N_CH; ++k) r[k] = r[k] < -lim ? -lim : (r[k] > lim ? lim : r[k]);
    }
    double d[N_CH];
    int slew = 0;
    for (int k = 0; k < N_CH; ++k) {
        d[k] = r[k] - o[k];
        if (d[k] > step || d[k] < -step) slew = 1;
    }
    if (slew) {
        flags |= 2;
        for (int k = 0; k < N_CH; ++k) {
            double dk = d[k] < -step ? -step : (d[k] > step ? step : d[k]);
            o[k] = o[k] + dk;
        }
    } else {
        memcpy(o, r, sizeof r);  /* exactly the request: the controller sees nothing was limited */
    }
    PyBuffer_Release(&vo);
    return Py_BuildValue("(dl)", peak, flags);
}

/* -- recorder: avis.runtime.recorder.Recorder.push (one row into the ring) --------------------- */

typedef struct {
    Py_buffer ring;
    Py_ssize_t capacity, ncols, iu, iy, ib, ie, ifault;
} RecCtx;

static void rec_free(PyObject *cap) {
    RecCtx *c = (RecCtx *)PyCapsule_GetPointer(cap, "avis.rec");
    if (c == NULL) return;
    PyBuffer_Release(&c->ring);
    PyMem_Free(c);
}

PyDoc_STRVAR(rec_new_doc,
"rec_new(ring, ncols, iu, iy, ib, ie, ifault)\n--\n\n"
"Bind the recorder's ring (capacity x ncols) and the first column of u, y, b (-1: none), e\n"
"and fault (seq follows fault).");

static PyObject *rec_new(PyObject *self, PyObject *args) {
    PyObject *ring;
    Py_ssize_t ncols, iu, iy, ib, ie, ifault;
    if (!PyArg_ParseTuple(args, "Onnnnnn", &ring, &ncols, &iu, &iy, &ib, &ie, &ifault)) return NULL;
    RecCtx *c = PyMem_Calloc(1, sizeof(RecCtx));
    if (c == NULL) return PyErr_NoMemory();
    if (get_f64(ring, &c->ring, "ring", 1, -1) < 0) {
        PyMem_Free(c);
        return NULL;
    }
    int bad = ncols <= 0 || c->ring.len % (8 * ncols) != 0 || ifault + 2 > ncols || iu < 1 || iu + N_CH > ncols ||
              iy < 1 || iy + N_CH > ncols || ie < 1 || ie + N_CH > ncols || ifault < 1 || ib + N_CH > ncols ||
              (ib >= 0 && ib < 1);
    if (bad) {
        PyBuffer_Release(&c->ring);
        PyMem_Free(c);
        PyErr_SetString(PyExc_ValueError, "rec_new: column offsets outside the ring's rows");
        return NULL;
    }
    c->ncols = ncols;
    c->capacity = c->ring.len / (8 * ncols);
    c->iu = iu;
    c->iy = iy;
    c->ib = ib;
    c->ie = ie;
    c->ifault = ifault;
    PyObject *cap = PyCapsule_New(c, "avis.rec", rec_free);
    if (cap == NULL) {
        PyBuffer_Release(&c->ring);
        PyMem_Free(c);
    }
    return cap;
}

PyDoc_STRVAR(rec_row_doc,
"rec_row(ctx, slot, tick, u, y, b, e, fault, seq)\n--\n\n"
"Write one row into ring slot `slot`; b None writes zeros in the base columns.");

static PyObject *rec_row(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 9) {
        PyErr_SetString(PyExc_TypeError, "rec_row(ctx, slot, tick, u, y, b, e, fault, seq) takes 9 arguments");
        return NULL;
    }
    RecCtx *c = (RecCtx *)PyCapsule_GetPointer(args[0], "avis.rec");
    if (c == NULL) return NULL;
    Py_ssize_t slot;
    double tick, fault, seq;
    if (as_index(args[1], &slot) < 0 || as_double(args[2], &tick) < 0 || as_double(args[7], &fault) < 0 ||
        as_double(args[8], &seq) < 0)
        return NULL;
    if (slot < 0 || slot >= c->capacity) {
        PyErr_SetString(PyExc_IndexError, "rec_row: slot outside the ring");
        return NULL;
    }
    /* Every argument read before the row is touched: a bad one leaves the ring's row as it was. */
    double u[N_CH], y[N_CH], e[N_CH], b[N_CH] = {0.0, 0.0, 0.0, 0.0};
    if (copy4(args[3], u, "u") < 0 || copy4(args[4], y, "y") < 0 || copy4(args[6], e, "e") < 0) return NULL;
    if (c->ib >= 0 && args[5] != Py_None && copy4(args[5], b, "b") < 0) return NULL;  /* None: zeros */
    double *dst = (double *)c->ring.buf + slot * c->ncols;
    dst[0] = tick;
    memcpy(dst + c->iu, u, sizeof u);
    memcpy(dst + c->iy, y, sizeof y);
    if (c->ib >= 0) memcpy(dst + c->ib, b, sizeof b);
    memcpy(dst + c->ie, e, sizeof e);
    dst[c->ifault] = fault;
    dst[c->ifault + 1] = seq;
    Py_RETURN_NONE;
}

/* -- recording text: avis.tools.recording.RecordingWriter.write_rows ---------------------------- */

PyDoc_STRVAR(format_rows_doc,
"format_rows(rows, precisions) -> str\n--\n\n"
"CSV lines of a C-contiguous float64 block (n x m), column j with '%.{precisions[j]}g', the\n"
"text Python's % formatting gives (the same PyOS_double_to_string), a newline after each row.");

static PyObject *format_rows(PyObject *self, PyObject *args) {
    PyObject *rows, *precs;
    if (!PyArg_ParseTuple(args, "OO!", &rows, &PyTuple_Type, &precs)) return NULL;
    Py_ssize_t m = PyTuple_GET_SIZE(precs);
    if (m <= 0 || m > 256) {
        PyErr_SetString(PyExc_ValueError, "format_rows: 1 to 256 columns");
        return NULL;
    }
    int prec[256];
    for (Py_ssize_t j = 0; j < m; ++j) {
        long p = PyLong_AsLong(PyTuple_GET_ITEM(precs, j));
        if (p == -1 && PyErr_Occurred()) return NULL;
        if (p < 1 || p > 17) {
            PyErr_SetString(PyExc_ValueError, "format_rows: precisions must be 1 to 17");
            return NULL;
        }
        prec[j] = (int)p;
    }
    Py_buffer v;
    if (get_f64(rows, &v, "rows", 0, -1) < 0) return NULL;
    if (v.len % (8 * m) != 0) {
        PyBuffer_Release(&v);
        PyErr_Format(PyExc_ValueError, "rows must have %zd columns", m);
        return NULL;
    }
    Py_ssize_t n = v.len / (8 * m), cap = n * m * 26 + 1, len = 0;  /* %.17g is at most 24 chars + sep */
    char *out = PyMem_Malloc(cap);
    if (out == NULL) {
        PyBuffer_Release(&v);
        return PyErr_NoMemory();
    }
    const double *x = (const double *)v.buf;
    for (Py_ssize_t i = 0; i < n; ++i) {
        for (Py_ssize_t j = 0; j < m; ++j) {
            char *s = PyOS_double_to_string(x[i * m + j], 'g', prec[j], 0, NULL);
            if (s == NULL) {
                PyMem_Free(out);
                PyBuffer_Release(&v);
                return NULL;
            }
            size_t k = strlen(s);
            memcpy(out + len, s, k);
            len += (Py_ssize_t)k;
            out[len++] = j + 1 < m ? ',' : '\n';
            PyMem_Free(s);
        }
    }
    PyBuffer_Release(&v);
    PyObject *res = PyUnicode_DecodeASCII(out, len, "strict");
    PyMem_Free(out);
    return res;
}

/* -- module ---------------------------------------------------------------------------------- */

static PyMethodDef methods[] = {
    {"plant_new", plant_new, METH_VARARGS, plant_new_doc},
    {"plant_blocks", plant_blocks, METH_VARARGS, plant_blocks_doc},
    {"plant_step", (PyCFunction)(void (*)(void))plant_step, METH_FASTCALL, plant_step_doc},
    {"ss_new", ss_new, METH_VARARGS, ss_new_doc},
    {"ss_step", (PyCFunction)(void (*)(void))ss_step, METH_FASTCALL, ss_step_doc},
    {"limit", (PyCFunction)(void (*)(void))limit, METH_FASTCALL, limit_doc},
    {"rec_new", rec_new, METH_VARARGS, rec_new_doc},
    {"rec_row", (PyCFunction)(void (*)(void))rec_row, METH_FASTCALL, rec_row_doc},
    {"format_rows", format_rows, METH_VARARGS, format_rows_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "avis._kernels",
    "Compiled arithmetic of the loop's hot path (see avis.kernels for the Python side).", -1, methods,
};

PyMODINIT_FUNC PyInit__kernels(void) { return PyModule_Create(&module); }
