/* The structured NPGMV step in one compiled kernel: the fused linear product (law/fused.py)
 * and the structured solve of condition (40) (law/structured.py), with the torque limit's
 * applied u0 and the commit of the fused state. Python keeps the buffers and the Pinocchio
 * calls; see npgmv_robotics/law/compiled.py, which builds an `ArmStep` and documents the maths.
 *
 * Plain C on the buffer protocol (no NumPy headers). LAPACK's dsyev and dposv and BLAS's
 * dgemm come from SciPy's cython_lapack / cython_blas capsules, so the kernel links against
 * nothing and uses the LAPACK SciPy ships. Every array is row-major float64.
 *
 * Memory: no Python call can make the kernel touch memory that is gone. The design data (Ys,
 * d, sqrt_d, inv_sqrt_d, half_ts_b, b_v, tau_limit) are copied into the kernel's own
 * allocation; every buffer it shares with Python (M, s, out and their views, tau, u0) must lie
 * inside one of the bytearrays of `memory`, whose buffer exports the kernel holds for its
 * life, so that none of them can be resized or freed under it (a bytearray refuses to be
 * resized while exported). Every method refuses an object whose __init__ did not run or
 * failed (`ready`), and the copies between shared buffers are memmoves.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <float.h>
#include <limits.h>
#include <math.h>
#include <string.h>

typedef void (*dsyev_t)(char *, char *, int *, double *, int *, double *, double *, int *,
                        int *);
typedef void (*dposv_t)(char *, int *, int *, double *, int *, double *, int *, int *);
typedef void (*dgemm_t)(char *, char *, int *, int *, int *, double *, double *, int *,
                        double *, int *, double *, double *, int *);

/* The interface version: law/compiled.py refuses a module whose ABI_VERSION differs (a stale
 * build). Raise it with every change of ArmStep's arguments or of what they mean. */
#define ARMSTEP_ABI_VERSION 2
#define MAX_MEMORY 4 /* bytearrays in `memory` */

static dsyev_t dsyev_ptr;
static dposv_t dposv_ptr;
static dgemm_t dgemm_ptr;
static PyObject *LinAlgError;      /* numpy.linalg.LinAlgError */
static PyObject *as_float_vector;  /* numpy.ascontiguousarray, for inputs that are not float64 */

/* ---------------------------------------------------------------- buffers held by the kernel */

enum { B_M, B_S, B_OUT, B_Y, B_R, B_XPRED, B_STATE_SRC, B_STATE_DST, B_WINDOW, B_RP, B_U0_SLOT,
       B_B, B_YS, B_D, B_SQRT_D, B_INV_SQRT_D, B_HALF_TS_B, B_B_V, B_V, B_DIST, B_LIMIT, B_TAU,
       B_U0, N_BUFFERS };

static const char *buffer_names[N_BUFFERS] = {
    "M", "s", "out", "y", "r", "x_pred", "state_src", "state_dst", "window", "rp", "u0_slot",
    "b", "Ys", "d", "sqrt_d", "inv_sqrt_d", "half_ts_b", "b_v", "v", "disturbance",
    "tau_limit", "tau", "u0"};

/* the design data, copied into the kernel's own allocation at __init__ */
static const int owned_buffers[] = {B_YS, B_D, B_SQRT_D, B_INV_SQRT_D, B_HALF_TS_B, B_B_V,
                                    B_LIMIT};
#define N_OWNED ((int)(sizeof owned_buffers / sizeof owned_buffers[0]))

typedef struct {
    PyObject_HEAD
    int ready;        /* __init__ completed: every method checks it */
    int initialising; /* __init__ running (refuses a re-entrant one) */
    Py_buffer memory[MAX_MEMORY]; /* the exports of the bytearrays shared buffers lie in */
    int n_memory;
    Py_buffer view[N_BUFFERS];
    int held[N_BUFFERS];
    double *owned; /* the copies of owned_buffers */
    double *p[N_BUFFERS];
    int m, mp, n_blocks, channels, rows, ns, offset, lwork; /* mp: m padded to 4k */
    Py_ssize_t pc;
    double *work; /* one allocation: Hw, A, mu, s, n_w, rhs and the inverse pivots ((n_blocks x mp) each), applied, lapack */
    double *Hw, *A, *mu, *sv, *nw, *rhs, *applied, *lwork_buf;
    double *V, *B, *T; /* the last step's eigenvectors (the warm start), Jacobi's scratch */
    double *outer;     /* sqrt(d_i d_j), formed once: the weighting of H */
    long warm_steps, cold_steps; /* eigendecompositions by warm Jacobi, by dsyev */
    PyObject *tau_copy; /* tau.copy, bound once */
} ArmStep;

static int hold(ArmStep *self, int which, PyObject *obj, Py_ssize_t size, int writable)
{
    if (obj == NULL || obj == Py_None) {
        self->p[which] = NULL;
        return 0;
    }
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, &self->view[which], flags) < 0)
        return -1;
    self->held[which] = 1;
    Py_buffer *v = &self->view[which];
    if (v->format == NULL || strcmp(v->format, "d") != 0 || v->itemsize != 8) {
        PyErr_Format(PyExc_TypeError, "ArmStep: %s must be float64", buffer_names[which]);
        return -1;
    }
    if (size >= 0 && v->len != size * 8) {
        PyErr_Format(PyExc_ValueError, "ArmStep: %s has %zd values, expected %zd",
                     buffer_names[which], v->len / 8, size);
        return -1;
    }
    self->p[which] = (double *)v->buf;
    return 0;
}

static Py_ssize_t length(ArmStep *self, int which) { return self->view[which].len / 8; }

/* Everything __init__ acquired, released: the object is back to its state after tp_new. */
static void clear(ArmStep *self)
{
    self->ready = 0;
    for (int i = 0; i < N_BUFFERS; i++) {
        if (self->held[i])
            PyBuffer_Release(&self->view[i]);
        self->held[i] = 0;
        self->p[i] = NULL;
    }
    for (int i = 0; i < self->n_memory; i++)
        PyBuffer_Release(&self->memory[i]);
    self->n_memory = 0;
    PyMem_Free(self->work);
    PyMem_Free(self->owned);
    self->work = self->owned = NULL;
    Py_CLEAR(self->tau_copy);
}

static void ArmStep_dealloc(ArmStep *self)
{
    clear(self);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* 1 when [buf, buf + len) lies inside one of the held bytearrays. */
static int inside_memory(ArmStep *self, const Py_buffer *v)
{
    const char *a = (const char *)v->buf;
    for (int i = 0; i < self->n_memory; i++) {
        const char *lo = (const char *)self->memory[i].buf;
        if (a >= lo && v->len <= self->memory[i].len && a - lo <= self->memory[i].len - v->len)
            return 1;
    }
    return 0;
}

/* 1 when the held buffers which and other share a byte. */
static int overlap(ArmStep *self, int which, int other)
{
    const char *a = (const char *)self->view[which].buf, *b = (const char *)self->view[other].buf;
    return a < b + self->view[other].len && b < a + self->view[which].len;
}

static int not_ready(ArmStep *self)
{
    if (self->ready)
        return 0;
    PyErr_SetString(PyExc_RuntimeError,
                    "ArmStep: not initialised (its __init__ did not run, or failed)");
    return 1;
}

static int init(ArmStep *self, PyObject *args, PyObject *kwds);

static int ArmStep_init(ArmStep *self, PyObject *args, PyObject *kwds)
{
    if (self->ready || self->initialising) { /* buffers held: __init__ runs once */
        PyErr_SetString(PyExc_RuntimeError, "ArmStep: already initialised");
        return -1;
    }
    clear(self);
    self->initialising = 1;
    int status = init(self, args, kwds);
    self->initialising = 0;
    if (status < 0)
        clear(self); /* no half-built object: every method refuses it */
    else
        self->ready = 1;
    return status;
}

static int init(ArmStep *self, PyObject *args, PyObject *kwds)
{
    static char *keywords[] = {
        "M", "s", "out", "y", "r", "x_pred", "state_src", "state_dst", "window", "rp", "u0_slot",
        "b", "Ys", "d", "sqrt_d", "inv_sqrt_d", "half_ts_b", "b_v", "v", "disturbance",
        "tau_limit", "tau", "u0", "memory", "channels", "offset", NULL};
    PyObject *o[N_BUFFERS], *memory;
    int channels, offset;
    if (!PyArg_ParseTupleAndKeywords(
            args, kwds, "OOOOOOOOOOOOOOOOOOOOOOOO!ip:ArmStep", keywords, &o[0], &o[1], &o[2],
            &o[3], &o[4], &o[5], &o[6], &o[7], &o[8], &o[9], &o[10], &o[11], &o[12], &o[13],
            &o[14], &o[15], &o[16], &o[17], &o[18], &o[19], &o[20], &o[21], &o[22],
            &PyTuple_Type, &memory, &channels, &offset))
        return -1;
    /* the bytearrays every shared buffer must lie in, held for the object's life */
    Py_ssize_t n_memory = PyTuple_GET_SIZE(memory);
    if (n_memory < 1 || n_memory > MAX_MEMORY) {
        PyErr_Format(PyExc_ValueError, "ArmStep: memory must be 1 to %d bytearrays", MAX_MEMORY);
        return -1;
    }
    for (Py_ssize_t i = 0; i < n_memory; i++) {
        PyObject *item = PyTuple_GET_ITEM(memory, i);
        if (!PyByteArray_CheckExact(item)) {
            PyErr_SetString(PyExc_TypeError, "ArmStep: memory must hold bytearrays");
            return -1;
        }
        if (PyObject_GetBuffer(item, &self->memory[i], PyBUF_SIMPLE | PyBUF_WRITABLE) < 0)
            return -1;
        self->n_memory = (int)i + 1;
    }
    if (o[B_TAU] == Py_None) {
        PyErr_SetString(PyExc_TypeError, "ArmStep: tau is required");
        return -1;
    }
    self->tau_copy = PyObject_GetAttrString(o[B_TAU], "copy");
    if (self->tau_copy == NULL || !PyCallable_Check(self->tau_copy)) {
        PyErr_Clear();
        PyErr_SetString(PyExc_TypeError, "ArmStep: tau must be a NumPy array (it has no copy())");
        return -1;
    }
    /* sizes follow from d (m), Ys (N+1)^2, M's rows x columns and the channels */
    if (hold(self, B_D, o[B_D], -1, 0) < 0 || hold(self, B_YS, o[B_YS], -1, 0) < 0)
        return -1;
    Py_ssize_t m = length(self, B_D), N1 = (Py_ssize_t)sqrt((double)length(self, B_YS));
    if (m < 1 || N1 < 1 || N1 * N1 != length(self, B_YS) || channels < 1) {
        PyErr_SetString(PyExc_ValueError, "ArmStep: d, Ys or channels have no valid size");
        return -1;
    }
    if (m > 20000 || N1 > 20000) { /* the loops index with int: m^2, (N+1)^2 stay below it */
        PyErr_SetString(PyExc_ValueError, "ArmStep: more than 20000 joints or blocks");
        return -1;
    }
    if (hold(self, B_S, o[B_S], -1, 1) < 0 || hold(self, B_OUT, o[B_OUT], -1, 1) < 0 ||
        hold(self, B_M, o[B_M], -1, 0) < 0)
        return -1;
    Py_ssize_t ns = length(self, B_S) / channels, rows = length(self, B_OUT) / channels;
    if (length(self, B_M) > INT_MAX || length(self, B_S) > INT_MAX || length(self, B_OUT) > INT_MAX) {
        PyErr_SetString(PyExc_ValueError, "ArmStep: M, s or out beyond the kernel's int sizes");
        return -1;
    }
    if (ns * channels != length(self, B_S) || rows * channels != length(self, B_OUT) ||
        rows * ns != length(self, B_M)) {
        PyErr_SetString(PyExc_ValueError, "ArmStep: M, s and out do not agree");
        return -1;
    }
    const Py_ssize_t sizes[N_BUFFERS] = {
        [B_Y] = -1, [B_R] = -1, [B_XPRED] = -1, [B_STATE_SRC] = -1, [B_STATE_DST] = -1,
        [B_WINDOW] = -1, [B_RP] = -1, [B_U0_SLOT] = m, [B_B] = N1 * m, [B_SQRT_D] = m,
        [B_INV_SQRT_D] = m, [B_HALF_TS_B] = m, [B_B_V] = m, [B_V] = m, [B_DIST] = m,
        [B_LIMIT] = m, [B_TAU] = m, [B_U0] = m};
    const int writable[N_BUFFERS] = {
        [B_Y] = 1, [B_R] = 1, [B_STATE_DST] = 1, [B_WINDOW] = 1, [B_U0_SLOT] = 1, [B_TAU] = 1,
        [B_U0] = 1};
    for (int i = B_Y; i < N_BUFFERS; i++) {
        if (i == B_YS || i == B_D)
            continue;
        if (hold(self, i, o[i], sizes[i], writable[i]) < 0)
            return -1;
    }
    const int required[] = {B_Y, B_R, B_XPRED, B_STATE_SRC, B_STATE_DST, B_WINDOW, B_RP,
                            B_U0_SLOT, B_B, B_SQRT_D, B_INV_SQRT_D, B_TAU, B_U0};
    for (size_t i = 0; i < sizeof required / sizeof required[0]; i++)
        if (self->p[required[i]] == NULL) {
            PyErr_Format(PyExc_TypeError, "ArmStep: %s is required", buffer_names[required[i]]);
            return -1;
        }
    if ((self->p[B_HALF_TS_B] == NULL) != (self->p[B_B_V] == NULL) ||
        (self->p[B_B_V] != NULL && self->p[B_V] == NULL) ||
        length(self, B_STATE_SRC) != length(self, B_STATE_DST) ||
        length(self, B_WINDOW) < length(self, B_RP)) {
        PyErr_SetString(PyExc_ValueError, "ArmStep: inconsistent optional buffers");
        return -1;
    }
    /* the buffers shared with Python lie in `memory`; the product's output overlaps neither
     * of its factors (BLAS would read what it writes) */
    for (int i = 0; i < N_BUFFERS; i++) {
        int owned = 0;
        for (int j = 0; j < N_OWNED; j++)
            owned |= owned_buffers[j] == i;
        if (!owned && self->held[i] && !inside_memory(self, &self->view[i])) {
            PyErr_Format(PyExc_ValueError,
                         "ArmStep: %s must be a view of one of memory's bytearrays",
                         buffer_names[i]);
            return -1;
        }
    }
    if (overlap(self, B_OUT, B_M) || overlap(self, B_OUT, B_S)) {
        PyErr_SetString(PyExc_ValueError, "ArmStep: out overlaps M or s");
        return -1;
    }
    self->m = (int)m, self->n_blocks = (int)N1, self->channels = channels;
    self->rows = (int)rows, self->ns = (int)ns, self->offset = offset;
    self->pc = length(self, B_RP);

    /* dsyev's workspace, asked of LAPACK once */
    int mi = (int)m, query = -1, info = 0;
    double best = 0.0, dummy = 0.0;
    dsyev_ptr("V", "U", &mi, &dummy, &mi, &dummy, &best, &query, &info);
    self->lwork = info == 0 && best >= 3 * m - 1 ? (int)best : (int)(3 * m - 1 > 1 ? 3 * m - 1 : 1);
    self->mp = (int)((m + 3) / 4 * 4);
    Py_ssize_t total = 7 * m * m + 3 * m + m + 2 * N1 * self->mp + self->lwork;
    self->work = PyMem_Calloc((size_t)total, sizeof(double));
    Py_ssize_t n_owned = 0;
    for (int j = 0; j < N_OWNED; j++)
        n_owned += self->held[owned_buffers[j]] ? length(self, owned_buffers[j]) : 0;
    self->owned = PyMem_Calloc((size_t)(n_owned > 0 ? n_owned : 1), sizeof(double));
    if (self->work == NULL || self->owned == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    /* the design data into the kernel's own memory; their exports are released */
    double *own = self->owned;
    for (int j = 0; j < N_OWNED; j++) {
        int i = owned_buffers[j];
        if (!self->held[i])
            continue;
        Py_ssize_t len = length(self, i);
        memcpy(own, self->view[i].buf, (size_t)len * sizeof(double));
        self->p[i] = own;
        own += len;
        PyBuffer_Release(&self->view[i]);
        self->held[i] = 0;
    }
    double *w = self->work;
    self->Hw = w, w += m * m;
    self->A = w, w += m * m;
    self->mu = w, w += m;
    self->sv = w, w += m;
    self->nw = w, w += m;
    self->applied = w, w += m * m + m; /* scratch: D^-1/2 Q, the clipped solve */
    self->rhs = w, w += 2 * N1 * self->mp; /* and the inverse pivots */
    self->V = w, w += m * m;
    self->B = w, w += m * m;
    self->T = w, w += m * m;
    self->outer = w, w += m * m;
    for (Py_ssize_t i = 0; i < m * m; i++)
        self->outer[i] = self->p[B_SQRT_D][i / m] * self->p[B_SQRT_D][i % m];
    for (Py_ssize_t i = 0; i < m; i++) /* the first warm start: the identity */
        self->V[i * m + i] = 1.0;
    self->lwork_buf = w;
    return 0;
}

/* -------------------------------------------------------------------------- reading inputs */

/* Copies a length-n vector of any float64 buffer (any stride), or of anything
 * numpy.ascontiguousarray makes float64, into dst. */
static int read_vector(PyObject *obj, Py_ssize_t n, double *dst, const char *name)
{
    Py_buffer v;
    PyObject *converted = NULL;
    int held = PyObject_GetBuffer(obj, &v, PyBUF_STRIDES | PyBUF_FORMAT) == 0;
    if (!held || v.ndim != 1 || v.format == NULL || strcmp(v.format, "d") != 0) {
        if (held)
            PyBuffer_Release(&v);
        PyErr_Clear();
        converted = PyObject_CallFunction(as_float_vector, "Os", obj, "float64");
        if (converted == NULL)
            return -1;
        if (PyObject_GetBuffer(converted, &v, PyBUF_STRIDES | PyBUF_FORMAT) < 0) {
            Py_DECREF(converted);
            return -1;
        }
    }
    int ok = v.ndim == 1 && v.shape[0] == n;
    if (ok)
        for (Py_ssize_t i = 0; i < n; i++)
            dst[i] = *(double *)((char *)v.buf + i * v.strides[0]);
    PyBuffer_Release(&v);
    Py_XDECREF(converted);
    if (!ok)
        PyErr_Format(PyExc_ValueError, "%s must have %zd values", name, n);
    return ok ? 0 : -1;
}

/* The upper triangle of an n x n float64 matrix (any strides) into the full symmetric dst. */
static int read_upper(PyObject *obj, int n, double *dst)
{
    Py_buffer v;
    if (PyObject_GetBuffer(obj, &v, PyBUF_STRIDES | PyBUF_FORMAT) < 0)
        return -1;
    int ok = v.ndim == 2 && v.shape[0] == n && v.shape[1] == n && v.format != NULL &&
             strcmp(v.format, "d") == 0;
    if (ok)
        for (int i = 0; i < n; i++)
            for (int j = i; j < n; j++)
                dst[i * n + j] = dst[j * n + i] =
                    *(double *)((char *)v.buf + i * v.strides[0] + j * v.strides[1]);
    PyBuffer_Release(&v);
    if (!ok)
        PyErr_Format(PyExc_ValueError, "H must be a %d x %d float64 matrix", n, n);
    return ok ? 0 : -1;
}

/* ------------------------------------------------------------------------------- the step */

static PyObject *ArmStep_advance(ArmStep *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (not_ready(self))
        return NULL;
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "advance(y, r_newest) takes 2 arguments");
        return NULL;
    }
    if (read_vector(args[0], length(self, B_Y), self->p[B_Y], "y") < 0 ||
        read_vector(args[1], length(self, B_R), self->p[B_R], "r_newest") < 0)
        return NULL;
    /* Out (rows x c) = M (rows x ns) S (ns x c), row-major: column-major Out^T = S^T M^T */
    int c = self->channels, rows = self->rows, ns = self->ns;
    double one = 1.0, zero = 0.0;
    dgemm_ptr("N", "N", &c, &rows, &ns, &one, self->p[B_S], &c, self->p[B_M], &ns, &zero,
              self->p[B_OUT], &c);
    const double *x = self->p[B_XPRED];
    double squares = 0.0;
    for (Py_ssize_t i = 0, n = length(self, B_XPRED); i < n; i++)
        squares += x[i] * x[i];
    return PyBool_FromLong(isfinite(squares));
}

/* The eigendecomposition A = V diag(mu) V^T of a symmetric m x m matrix A (full, so row- and
 * column-major agree) by cyclic Jacobi rotations started from V, the last step's eigenvectors
 * (column-major), which are re-orthonormalised first (modified Gram-Schmidt, so that rounding
 * does not accumulate from step to step). A changes little from one sample to the next
 * (H(q) at consecutive predicted states), so V^T A V starts nearly diagonal and two or three
 * sweeps bring every off-diagonal entry below 2 eps sqrt(b_pp b_qq), where LAPACK's dsyev would
 * start from scratch. B, T: m x m scratch. Returns 0, or -1 if it did not converge in
 * JACOBI_SWEEPS sweeps (the caller then takes dsyev, as it does above JACOBI_MAX_M). */
#define JACOBI_SWEEPS 12
/* the warm Jacobi for m up to this, dsyev above: by instruction count (callgrind, along a whole
 * closed loop) the warm Jacobi takes 40 % fewer than dsyev on panda (m = 7) and 20 % more on the
 * 24-joint chain, whose sweeps cost m^3 each where dsyev's blocked reduction is cheaper */
#ifndef JACOBI_MAX_M
#define JACOBI_MAX_M 16
#endif
static int warm_jacobi(int m, const double *restrict A, double *restrict V, double *restrict mu,
                       double *restrict B, double *restrict T)
{
    for (int j = 0; j < m; j++) {
        double *vj = V + (size_t)j * m;
        for (int k = 0; k < j; k++) {
            const double *vk = V + (size_t)k * m;
            double dot = 0.0;
            for (int i = 0; i < m; i++)
                dot += vk[i] * vj[i];
            for (int i = 0; i < m; i++)
                vj[i] -= dot * vk[i];
        }
        double norm = 0.0;
        for (int i = 0; i < m; i++)
            norm += vj[i] * vj[i];
        if (!(norm > 0.25)) /* a direction lost (or NaN): start again from dsyev */
            return -1;
        norm = 1.0 / sqrt(norm);
        for (int i = 0; i < m; i++)
            vj[i] *= norm;
    }
    for (int j = 0; j < m; j++) /* T = A V, B = V^T T (column-major) */
        for (int i = 0; i < m; i++) {
            double acc = 0.0;
            for (int k = 0; k < m; k++)
                acc += A[i * m + k] * V[k + j * m];
            T[i + j * m] = acc;
        }
    for (int q = 0; q < m; q++)
        for (int p = 0; p <= q; p++) {
            double acc = 0.0;
            for (int i = 0; i < m; i++)
                acc += V[i + p * m] * T[i + q * m];
            B[p + q * m] = B[q + p * m] = acc;
        }
    for (int sweep = 0; sweep < JACOBI_SWEEPS; sweep++) {
        int rotated = 0;
        for (int p = 0; p < m - 1; p++)
            for (int q = p + 1; q < m; q++) {
                const double bpq = B[p + q * m], bpp = B[p + p * m], bqq = B[q + q * m];
                if (!isfinite(bpq))
                    return -1;
                if (fabs(bpq) <= 2.0 * DBL_EPSILON * sqrt(fabs(bpp * bqq)))
                    continue;
                rotated = 1;
                /* the rotation J (c, s; -s, c) in the (p, q) plane that zeroes b_pq of J^T B J
                 * (Golub & Van Loan, Algorithm 8.5.1) */
                const double theta = (bqq - bpp) / (2.0 * bpq);
                const double t = (theta >= 0.0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1.0));
                const double c = 1.0 / sqrt(t * t + 1.0), sn = t * c;
                for (int k = 0; k < m; k++) { /* B J: columns p, q */
                    const double x = B[k + p * m], y = B[k + q * m];
                    B[k + p * m] = c * x - sn * y;
                    B[k + q * m] = sn * x + c * y;
                }
                for (int k = 0; k < m; k++) { /* J^T (B J): rows p, q */
                    const double x = B[p + k * m], y = B[q + k * m];
                    B[p + k * m] = c * x - sn * y;
                    B[q + k * m] = sn * x + c * y;
                }
                B[p + q * m] = B[q + p * m] = 0.0;
                for (int k = 0; k < m; k++) { /* V J */
                    const double x = V[k + p * m], y = V[k + q * m];
                    V[k + p * m] = c * x - sn * y;
                    V[k + q * m] = sn * x + c * y;
                }
            }
        if (!rotated) {
            for (int i = 0; i < m; i++)
                mu[i] = B[i + i * m];
            return 0;
        }
    }
    return -1;
}

/* (Y_s + mu_i I) z_i = rhs_i in place for the m columns z_i of Z ((N+1) x mp, row-major, the
 * channels padded to mp, a multiple of 4, with zeros), Y_s upper triangular (row-major), inv
 * ((N+1) x mp) the inverse pivots 1 / (Y_s,jj + mu_i). Row by row from the last: row j of Z is
 * rhs_j - sum_{l>j} Y_s,jl Z_l, times inv_j, in blocks of BACK_BLOCK rows from the bottom: the
 * sum over the rows below a block, already final, is one BLAS dgemm for the whole block (the
 * bulk of the m (N+1)^2 / 2 flops at long horizons), the rest row by row inside the block, the
 * channels four at a time held in registers over the sum, which runs in two interleaved halves
 * (even and odd l) so that consecutive updates do not wait for each other. */
#define BACK_BLOCK 16
static void back_substitute(double *restrict Z, const double *restrict Ys, int N1, int mp,
                            const double *restrict inv)
{
    for (int end = N1; end > 0; end -= BACK_BLOCK) {
        const int begin = end > BACK_BLOCK ? end - BACK_BLOCK : 0;
        int below = N1 - end, rows = end - begin;
        if (below > 0) {
            /* Z[begin:end] -= Ys[begin:end, end:] Z[end:]; column-major: Z^T is mp x (N+1)
             * (leading dimension mp), Ys^T[end:, begin:end] is below x rows (leading N+1) */
            double minus_one = -1.0, one = 1.0;
            int ld = N1, mpi = mp;
            dgemm_ptr("N", "N", &mpi, &rows, &below, &minus_one, Z + (size_t)end * mp, &mpi,
                      (double *)Ys + (size_t)begin * N1 + end, &ld, &one, Z + (size_t)begin * mp,
                      &mpi);
        }
        for (int j = end - 1; j >= begin; j--) {
            const double *restrict yj = Ys + (size_t)j * N1;
            double *restrict zj = Z + (size_t)j * mp;
            for (int i = 0; i < mp; i += 4) {
                double a0 = zj[i], a1 = zj[i + 1], a2 = zj[i + 2], a3 = zj[i + 3];
                double b0 = 0.0, b1 = 0.0, b2 = 0.0, b3 = 0.0;
                int l = j + 1;
                for (; l + 1 < end; l += 2) {
                    const double *z = Z + (size_t)l * mp + i, *w = z + mp;
                    const double c = yj[l], e = yj[l + 1];
                    a0 -= c * z[0], a1 -= c * z[1], a2 -= c * z[2], a3 -= c * z[3];
                    b0 -= e * w[0], b1 -= e * w[1], b2 -= e * w[2], b3 -= e * w[3];
                }
                if (l < end) {
                    const double *z = Z + (size_t)l * mp + i, c = yj[l];
                    a0 -= c * z[0], a1 -= c * z[1], a2 -= c * z[2], a3 -= c * z[3];
                }
                const double *p = inv + (size_t)j * mp + i;
                zj[i] = (a0 + b0) * p[0], zj[i + 1] = (a1 + b1) * p[1];
                zj[i + 2] = (a2 + b2) * p[2], zj[i + 3] = (a3 + b3) * p[3];
            }
        }
    }
}

static PyObject *ArmStep_finish(ArmStep *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (not_ready(self))
        return NULL;
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "finish(H, n, g) takes 3 arguments");
        return NULL;
    }
    const int m = self->m, N1 = self->n_blocks;
    double *Hw = self->Hw, *A = self->A, *mu = self->mu, *s = self->sv, *nw = self->nw;
    double *rhs = self->rhs, *u0 = self->p[B_U0], *tau = self->p[B_TAU];
    const double *d = self->p[B_D], *sqrt_d = self->p[B_SQRT_D];
    const double *inv_sqrt_d = self->p[B_INV_SQRT_D], *Ys = self->p[B_YS];
    const double *b = self->p[B_B];
    if (read_upper(args[0], m, Hw) < 0 || read_vector(args[1], m, nw, "n") < 0)
        return NULL;
    if (self->p[B_B_V] != NULL) /* mild damping: H + B_v Ts / 2, n + B_v q_dot */
        for (int i = 0; i < m; i++) {
            Hw[i * m + i] += self->p[B_HALF_TS_B][i];
            nw[i] += self->p[B_B_V][i] * self->p[B_V][i];
        }
    /* s = d (u_bar - n), u_bar = g - H d_est (the offset) or zero */
    if (self->offset) {
        if (read_vector(args[2], m, s, "g") < 0)
            return NULL;
        const double *dist = self->p[B_DIST];
        if (dist != NULL)
            for (int i = 0; i < m; i++) {
                double h = 0.0;
                for (int j = 0; j < m; j++)
                    h += Hw[i * m + j] * dist[j];
                s[i] -= h;
            }
    } else
        memset(s, 0, (size_t)m * sizeof(double));
    for (int i = 0; i < m; i++)
        s[i] = d[i] * (s[i] - nw[i]);
    /* D^1/2 H D^1/2 = Q diag(mu) Q^T; symmetric, so row- and column-major agree */
    for (int i = 0; i < m * m; i++)
        A[i] = Hw[i] * self->outer[i];
    int mi = m, info = 0;
    if (m <= JACOBI_MAX_M && warm_jacobi(m, A, self->V, mu, self->B, self->T) == 0) {
        memcpy(A, self->V, (size_t)m * m * sizeof(double));
        self->warm_steps++;
    } else {
        dsyev_ptr("V", "U", &mi, A, &mi, mu, self->lwork_buf, &self->lwork, &info);
        if (info != 0) {
            PyErr_SetString(LinAlgError, "eigendecomposition of the weighted inertia failed");
            return NULL;
        }
        memcpy(self->V, A, (size_t)m * m * sizeof(double)); /* the next warm start */
        self->cold_steps++;
    }
    /* A now holds Q column-major: Q[l][i] = A[l + i m]. Column i of rhs ((N+1) x mp) is
     * (Q^T D^-1/2 C)_i with C^T = b + 1 s^T, then z_i of (Y_s + mu_i I) z_i = rhs_i; only
     * row 0 of the solution is used */
    const int mp = self->mp;
    double *w = self->applied, *inv = rhs + (size_t)N1 * mp; /* w[i m + l]: D^-1/2 Q[l][i] */
    for (int i = 0; i < m; i++) {
        double ws = 0.0;
        for (int l = 0; l < m; l++) {
            w[i * m + l] = inv_sqrt_d[l] * A[l + i * m];
            ws += s[l] * w[i * m + l];
        }
        for (int j = 0; j < N1; j++) {
            const double *bj = b + (size_t)j * m, *wi = w + i * m;
            double acc = ws;
            for (int l = 0; l < m; l++)
                acc += bj[l] * wi[l];
            rhs[(size_t)j * mp + i] = acc;
        }
        for (int j = 0; j < N1; j++) {
            const double pivot = Ys[(size_t)j * N1 + j] + mu[i];
            if (pivot == 0.0 || !isfinite(pivot)) {
                PyErr_SetString(LinAlgError, "singular triangular system in the structured solve");
                return NULL;
            }
            inv[(size_t)j * mp + i] = 1.0 / pivot;
        }
    }
    back_substitute(rhs, Ys, N1, mp, inv); /* the padding columns stay zero */
    /* u0 = D^1/2 Q z_0 and u = H u0 + n */
    for (int l = 0; l < m; l++) {
        double acc = 0.0;
        for (int i = 0; i < m; i++)
            acc += A[l + i * m] * rhs[i];
        u0[l] = sqrt_d[l] * acc;
    }
    int clipped = 0;
    const double *limit = self->p[B_LIMIT];
    for (int i = 0; i < m; i++) {
        double acc = nw[i];
        for (int j = 0; j < m; j++)
            acc += Hw[i * m + j] * u0[j];
        tau[i] = acc;
        if (limit != NULL && fabs(acc) > limit[i])
            clipped = 1;
    }
    /* the u0 the model believes applied (the torque limit it knows), then the commit */
    double *slot = self->p[B_U0_SLOT];
    if (clipped) {
        double *x = self->applied;
        for (int i = 0; i < m; i++) {
            double t = tau[i] > limit[i] ? limit[i] : (tau[i] < -limit[i] ? -limit[i] : tau[i]);
            x[i] = t - nw[i];
        }
        memcpy(A, Hw, (size_t)m * m * sizeof(double));
        int one = 1;
        dposv_ptr("U", &mi, &one, A, &mi, x, &mi, &info);
        if (info != 0) {
            PyErr_SetString(LinAlgError, "the inertia is not positive definite");
            return NULL;
        }
        memcpy(slot, x, (size_t)m * sizeof(double)); /* x: the kernel's own scratch */
    } else
        memmove(slot, u0, (size_t)m * sizeof(double)); /* both shared: may alias */
    memmove(self->p[B_STATE_DST], self->p[B_STATE_SRC],
            (size_t)length(self, B_STATE_DST) * sizeof(double));
    double *window = self->p[B_WINDOW];
    Py_ssize_t n_window = length(self, B_WINDOW), pc = self->pc;
    memmove(window, window + pc, (size_t)(n_window - pc) * sizeof(double));
    memmove(window + n_window - pc, self->p[B_RP], (size_t)pc * sizeof(double));
    return PyObject_CallNoArgs(self->tau_copy);
}

static PyObject *ArmStep_eigensolves(ArmStep *self, PyObject *Py_UNUSED(ignored))
{
    if (not_ready(self))
        return NULL;
    return Py_BuildValue("(ll)", self->warm_steps, self->cold_steps);
}

static PyObject *ArmStep_reset(ArmStep *self, PyObject *Py_UNUSED(ignored))
{
    if (not_ready(self))
        return NULL;
    memset(self->V, 0, (size_t)self->m * self->m * sizeof(double));
    for (int i = 0; i < self->m; i++)
        self->V[i * self->m + i] = 1.0;
    Py_RETURN_NONE;
}

static PyMethodDef ArmStep_methods[] = {
    {"reset", (PyCFunction)ArmStep_reset, METH_NOARGS,
     "reset(): forget the warm start (a run from the start is then the same to the last bit)."},
    {"eigensolves", (PyCFunction)ArmStep_eigensolves, METH_NOARGS,
     "eigensolves() -> (warm, cold): the steps whose eigendecomposition was a warm-started "
     "Jacobi, and those that took dsyev."},
    {"advance", (PyCFunction)(void (*)(void))ArmStep_advance, METH_FASTCALL,
     "advance(y, r_newest) -> bool: the fused product; False when x^(t+k|t) is not finite."},
    {"finish", (PyCFunction)(void (*)(void))ArmStep_finish, METH_FASTCALL,
     "finish(H, n, g) -> tau: the structured solve, the applied u0 and the commit."},
    {NULL, NULL, 0, NULL}};

static PyTypeObject ArmStepType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "npgmv_robotics._armstep.ArmStep",
    .tp_basicsize = sizeof(ArmStep),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The compiled structured NPGMV step (npgmv_robotics/law/compiled.py).",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)ArmStep_init,
    .tp_dealloc = (destructor)ArmStep_dealloc,
    .tp_methods = ArmStep_methods,
};

/* --------------------------------------------------------------------------------- module */

static void *capsule_function(const char *module, const char *name)
{
    PyObject *mod = PyImport_ImportModule(module);
    if (mod == NULL)
        return NULL;
    PyObject *table = PyObject_GetAttrString(mod, "__pyx_capi__");
    Py_DECREF(mod);
    if (table == NULL)
        return NULL;
    PyObject *capsule = PyDict_GetItemString(table, name); /* borrowed */
    void *f = NULL;
    if (capsule == NULL)
        PyErr_Format(PyExc_ImportError, "%s has no %s", module, name);
    else
        f = PyCapsule_GetPointer(capsule, PyCapsule_GetName(capsule));
    Py_DECREF(table);
    return f;
}

static struct PyModuleDef armstep_module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "_armstep",
    .m_doc = "The compiled structured NPGMV step (npgmv_robotics/law/compiled.py).",
    .m_size = -1,
};

PyMODINIT_FUNC PyInit__armstep(void)
{
    dsyev_ptr = (dsyev_t)capsule_function("scipy.linalg.cython_lapack", "dsyev");
    dposv_ptr = (dposv_t)capsule_function("scipy.linalg.cython_lapack", "dposv");
    dgemm_ptr = (dgemm_t)capsule_function("scipy.linalg.cython_blas", "dgemm");
    if (dsyev_ptr == NULL || dposv_ptr == NULL || dgemm_ptr == NULL)
        return NULL;
    PyObject *linalg = PyImport_ImportModule("numpy.linalg");
    PyObject *numpy = PyImport_ImportModule("numpy");
    if (linalg == NULL || numpy == NULL) {
        Py_XDECREF(linalg);
        Py_XDECREF(numpy);
        return NULL;
    }
    LinAlgError = PyObject_GetAttrString(linalg, "LinAlgError");
    as_float_vector = PyObject_GetAttrString(numpy, "ascontiguousarray");
    Py_DECREF(linalg);
    Py_DECREF(numpy);
    if (LinAlgError == NULL || as_float_vector == NULL || PyType_Ready(&ArmStepType) < 0)
        return NULL;
    PyObject *module = PyModule_Create(&armstep_module);
    if (module == NULL)
        return NULL;
    if (PyModule_AddIntConstant(module, "ABI_VERSION", ARMSTEP_ABI_VERSION) < 0) {
        Py_DECREF(module);
        return NULL;
    }
    Py_INCREF(&ArmStepType);
    if (PyModule_AddObject(module, "ArmStep", (PyObject *)&ArmStepType) < 0) {
        Py_DECREF(&ArmStepType);
        Py_DECREF(module);
        return NULL;
    }
    return module;
}
