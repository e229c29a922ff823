/*
 * lapctl.policies.dqn._native: the DQN network of Table 1 for one frame at a
 * time on one CPU core, in AVX2/FMA code written for its shapes.
 *
 * The Python side (native.py) packs the weights and calls prepare() once and
 * forward() per batch. Layout: images channels-last (H, W, C) as the envs
 * render them. Each block is conv 3x3 (padding 1) + bias, then ReLU and 2x2
 * max-pooling (the same function in either order), fused: two conv rows are
 * computed into a small buffer that stays in L1, then pooled into the
 * zero-bordered input of the next block. The heads are two matrix-vector
 * products. Every output is the float32 sum of the same products as torch's,
 * in another order.
 *
 * The micro-kernel computes 2 rows x 3 columns x 16 output channels (12 ymm
 * accumulators); for each (ky, kx, ci) it loads two weight vectors and
 * broadcasts six inputs. The first block (3 input channels) reads the three
 * kx taps of one row as nine contiguous values.
 *
 * Only the kernels are compiled for AVX2/FMA (a target attribute on each, which
 * GCC and Clang both honour): the module imports on any CPU and available()
 * says whether this one can run them.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define N_BLOCKS 5
static const int CHANNELS[N_BLOCKS + 1] = {3, 16, 16, 32, 32, 64};

#if (defined(__x86_64__) || defined(_M_X64)) && (defined(__GNUC__) || defined(__clang__))
#define LAPCTL_X86 1
#else
#define LAPCTL_X86 0
#endif

typedef struct {
    int size;                  /* input side, a multiple of 32 */
    int n_hidden, n_out;       /* joined heads: feat -> n_hidden -> n_out */
    int feat;                  /* (size/32)^2 * 64 */
    float *w[N_BLOCKS];        /* [ky][kx][ci][co] */
    float *b[N_BLOCKS];
    float *pad[N_BLOCKS];      /* block inputs, (s+2) x (s+2) x ci, zero border */
    float *feat_buf;           /* last block's output (s x s x 64) */
    float *hidden;             /* n_hidden */
    float *rows;               /* 2 conv rows x size x 16 */
    float *w1, *b1, *w2, *b2;  /* w1: n_hidden x feat (channels-last order), w2: n_out x n_hidden */
} net_t;

#if LAPCTL_X86
#include <immintrin.h>
#define KERNEL __attribute__((target("avx2,fma")))

#define NCOL 3

/* 2 conv rows x ncols columns x 16 channels into rows[] (stride bs per row). */
static inline __attribute__((always_inline)) KERNEL void
micro(const float *in, int rs, int ps, int KX, int CI, const float *w, int cout,
      const float *bias, float *rows, int bs, int ncols)
{
    __m256 a[2][NCOL][2];
    __m256 b0 = _mm256_loadu_ps(bias), b1 = _mm256_loadu_ps(bias + 8);
    for (int r = 0; r < 2; r++)
        for (int c = 0; c < NCOL; c++) {
            a[r][c][0] = b0;
            a[r][c][1] = b1;
        }
#pragma GCC unroll 1
    for (int ky = 0; ky < 3; ky++)
#pragma GCC unroll 1
        for (int kx = 0; kx < KX; kx++) {
            const float *wt = w + (ky * KX + kx) * CI * cout;
            const float *i0 = in + ky * rs + kx * ps;
            for (int ci = 0; ci < CI; ci++) {
                __m256 w0 = _mm256_loadu_ps(wt + ci * cout);
                __m256 w1 = _mm256_loadu_ps(wt + ci * cout + 8);
                for (int r = 0; r < 2; r++)
                    for (int c = 0; c < NCOL; c++)
                        if (c < ncols) {
                            __m256 x = _mm256_broadcast_ss(i0 + r * rs + c * ps + ci);
                            a[r][c][0] = _mm256_fmadd_ps(x, w0, a[r][c][0]);
                            a[r][c][1] = _mm256_fmadd_ps(x, w1, a[r][c][1]);
                        }
            }
        }
    for (int r = 0; r < 2; r++)
        for (int c = 0; c < NCOL; c++)
            if (c < ncols) {
                _mm256_storeu_ps(rows + r * bs + c * 16, a[r][c][0]);
                _mm256_storeu_ps(rows + r * bs + c * 16 + 8, a[r][c][1]);
            }
}

/* One block: conv + bias, ReLU, 2x2 max-pool. in: (h+2) x (w+2) x cin;
 * out: pooled pixel (py, px) at out + py * orow + px * cout. */
static inline __attribute__((always_inline)) KERNEL void
block(const float *in, int h, int w, int cin, int KX, int CI, const float *wts,
      const float *bias, int cout, float *rows, float *out, int orow)
{
    const int rs = (w + 2) * cin, ps = cin, bs = w * 16;
    const __m256 zero = _mm256_setzero_ps();
    for (int py = 0; py < h / 2; py++) {
        const float *rin = in + 2 * py * rs;
        for (int co = 0; co < cout; co += 16) {
            int x = 0;
            for (; x + NCOL <= w; x += NCOL)
                micro(rin + x * ps, rs, ps, KX, CI, wts + co, cout, bias + co, rows + x * 16, bs, 3);
            if (w - x == 2)
                micro(rin + x * ps, rs, ps, KX, CI, wts + co, cout, bias + co, rows + x * 16, bs, 2);
            else if (w - x == 1)
                micro(rin + x * ps, rs, ps, KX, CI, wts + co, cout, bias + co, rows + x * 16, bs, 1);
            float *o = out + py * orow + co;
            for (int px = 0; px < w / 2; px++)
                for (int k = 0; k < 16; k += 8) {
                    const float *p = rows + 2 * px * 16 + k;
                    __m256 m = _mm256_max_ps(
                        _mm256_max_ps(_mm256_loadu_ps(p), _mm256_loadu_ps(p + 16)),
                        _mm256_max_ps(_mm256_loadu_ps(p + bs), _mm256_loadu_ps(p + bs + 16)));
                    _mm256_storeu_ps(o + px * cout + k, _mm256_max_ps(m, zero));
                }
        }
    }
}

static KERNEL void
run_block(const float *in, int s, int cin, const float *w, const float *b, int cout,
          float *rows, float *out, int orow)
{
    /* constant channel counts let the compiler unroll the innermost loop */
    if (cin == 3)  /* (kx, ci) of one row are 9 contiguous values */
        block(in, s, s, 3, 1, 9, w, b, cout, rows, out, orow);
    else if (cin == 16)
        block(in, s, s, 16, 3, 16, w, b, cout, rows, out, orow);
    else if (cin == 32)
        block(in, s, s, 32, 3, 32, w, b, cout, rows, out, orow);
    else
        block(in, s, s, cin, 3, cin, w, b, cout, rows, out, orow);
}

static inline KERNEL float
hsum(__m256 v)
{
    __m128 x = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
    x = _mm_add_ps(x, _mm_movehl_ps(x, x));
    x = _mm_add_ss(x, _mm_shuffle_ps(x, x, 1));
    return _mm_cvtss_f32(x);
}

/* y = W x + b (W: m x n, n % 16 == 0), with ReLU when relu. */
static KERNEL void
gemv(const float *W, const float *x, const float *b, float *y, int m, int n, int relu)
{
    int o = 0;
    for (; o + 4 <= m; o += 4) {
        __m256 a[4][2];
        for (int r = 0; r < 4; r++)
            a[r][0] = a[r][1] = _mm256_setzero_ps();
        for (int i = 0; i < n; i += 16) {
            __m256 x0 = _mm256_loadu_ps(x + i), x1 = _mm256_loadu_ps(x + i + 8);
            for (int r = 0; r < 4; r++) {
                const float *wr = W + (size_t)(o + r) * n + i;
                a[r][0] = _mm256_fmadd_ps(_mm256_loadu_ps(wr), x0, a[r][0]);
                a[r][1] = _mm256_fmadd_ps(_mm256_loadu_ps(wr + 8), x1, a[r][1]);
            }
        }
        for (int r = 0; r < 4; r++) {
            float v = hsum(_mm256_add_ps(a[r][0], a[r][1])) + b[o + r];
            y[o + r] = relu && v < 0.0f ? 0.0f : v;
        }
    }
    for (; o < m; o++) {
        __m256 a0 = _mm256_setzero_ps(), a1 = _mm256_setzero_ps();
        const float *wr = W + (size_t)o * n;
        for (int i = 0; i < n; i += 16) {
            a0 = _mm256_fmadd_ps(_mm256_loadu_ps(wr + i), _mm256_loadu_ps(x + i), a0);
            a1 = _mm256_fmadd_ps(_mm256_loadu_ps(wr + i + 8), _mm256_loadu_ps(x + i + 8), a1);
        }
        float v = hsum(_mm256_add_ps(a0, a1)) + b[o];
        y[o] = relu && v < 0.0f ? 0.0f : v;
    }
}

static KERNEL void
forward_one(net_t *net, const uint8_t *frame, float *out)
{
    const int s0 = net->size;
    /* uint8 -> float into the first block's bordered input (the 1/255 is in its weights) */
    float *p0 = net->pad[0];
    for (int y = 0; y < s0; y++) {
        const uint8_t *src = frame + (size_t)y * s0 * 3;
        float *dst = p0 + ((size_t)(y + 1) * (s0 + 2) + 1) * 3;
        for (int i = 0; i < s0 * 3; i++)
            dst[i] = (float)src[i];
    }
    int s = s0;
    for (int k = 0; k < N_BLOCKS; k++) {
        const int cout = CHANNELS[k + 1], sn = s / 2;
        float *dst;
        int orow;
        if (k + 1 < N_BLOCKS) {
            dst = net->pad[k + 1] + (size_t)(sn + 2 + 1) * cout;  /* interior of the next input */
            orow = (sn + 2) * cout;
        } else {
            dst = net->feat_buf;
            orow = sn * cout;
        }
        run_block(net->pad[k], s, CHANNELS[k], net->w[k], net->b[k], cout, net->rows, dst, orow);
        s = sn;
    }
    gemv(net->w1, net->feat_buf, net->b1, net->hidden, net->n_hidden, net->feat, 1);
    gemv(net->w2, net->hidden, net->b2, out, net->n_out, net->n_hidden, 0);
}
#endif /* LAPCTL_X86 */

/* ------------------------------------------------------------------ Python */

static const char *
unavailable_reason(void)
{
#if LAPCTL_X86
    __builtin_cpu_init();
    if (!__builtin_cpu_supports("avx2") || !__builtin_cpu_supports("fma"))
        return "this CPU (or its operating system) lacks AVX2/FMA";
    return NULL;
#else
    return "the native kernels are written for x86-64 (AVX2/FMA) and this build is not";
#endif
}

static PyObject *
py_available(PyObject *self, PyObject *args)
{
    (void)self;
    (void)args;
    const char *why = unavailable_reason();
    if (why == NULL)
        return Py_BuildValue("(Os)", Py_True, "");
    return Py_BuildValue("(Os)", Py_False, why);
}

static void
net_free(net_t *net)
{
    if (net == NULL)
        return;
    for (int k = 0; k < N_BLOCKS; k++) {
        free(net->w[k]);
        free(net->b[k]);
        free(net->pad[k]);
    }
    free(net->feat_buf);
    free(net->hidden);
    free(net->rows);
    free(net->w1);
    free(net->b1);
    free(net->w2);
    free(net->b2);
    free(net);
}

static void
capsule_free(PyObject *capsule)
{
    net_free((net_t *)PyCapsule_GetPointer(capsule, "lapctl.dqn_native"));
}

static float *
zeros(size_t n)
{
    /* 32-byte aligned, so that the 8-wide loads do not straddle cache lines (about 7 %
     * faster than calloc's 16 bytes, timed side by side); freed with free() */
    const size_t bytes = ((n * sizeof(float) + 31) / 32) * 32;
    void *p = NULL;
#if defined(_WIN32)
    p = calloc(bytes / sizeof(float), sizeof(float));
#else
    if (posix_memalign(&p, 32, bytes) != 0)
        return NULL;
    memset(p, 0, bytes);
#endif
    return (float *)p;
}

/* a copy of a C-contiguous float32 buffer of exactly n values */
static float *
copy_floats(PyObject *obj, size_t n, const char *what)
{
    Py_buffer view;
    if (PyObject_GetBuffer(obj, &view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0)
        return NULL;
    float *out = NULL;
    if (view.format == NULL || strcmp(view.format, "f") != 0 || view.itemsize != 4)
        PyErr_Format(PyExc_ValueError, "%s must be float32", what);
    else if ((size_t)view.len != n * sizeof(float))
        PyErr_Format(PyExc_ValueError, "%s has %zd values, expected %zu", what,
                     view.len / 4, n);
    else if ((out = zeros(n)) == NULL)
        PyErr_NoMemory();
    else
        memcpy(out, view.buf, n * sizeof(float));
    PyBuffer_Release(&view);
    return out;
}

PyDoc_STRVAR(prepare_doc,
"prepare(size, conv_weights, conv_biases, w1, b1, w2, b2, n_hidden, n_out) -> capsule\n\n"
"Copy packed float32 weights: conv_weights[k] as [ky][kx][ci][co], w1 as\n"
"(n_hidden, feat) in channels-last feature order, w2 as (n_out, n_hidden).");

static PyObject *
py_prepare(PyObject *self, PyObject *args)
{
    int size;
    PyObject *ws, *bs, *w1, *b1, *w2, *b2;
    int n_hidden, n_out;
    (void)self;
    if (!PyArg_ParseTuple(args, "iOOOOOOii", &size, &ws, &bs, &w1, &b1, &w2, &b2, &n_hidden,
                          &n_out))
        return NULL;
    const char *why = unavailable_reason();
    if (why != NULL) {
        PyErr_SetString(PyExc_RuntimeError, why);
        return NULL;
    }
    if (size < 32 || size % 32 != 0 || size > 4096) {
        PyErr_Format(PyExc_ValueError, "size must be a multiple of 32 in [32, 4096], got %d", size);
        return NULL;
    }
    if (n_hidden < 16 || n_hidden % 16 != 0 || n_out < 1) {
        PyErr_Format(PyExc_ValueError, "bad head sizes %d, %d", n_hidden, n_out);
        return NULL;
    }
    if (!PyTuple_Check(ws) || !PyTuple_Check(bs) || PyTuple_GET_SIZE(ws) != N_BLOCKS ||
        PyTuple_GET_SIZE(bs) != N_BLOCKS) {
        PyErr_SetString(PyExc_ValueError, "conv_weights and conv_biases must be 5-tuples");
        return NULL;
    }
    net_t *net = (net_t *)calloc(1, sizeof(net_t));
    if (net == NULL)
        return PyErr_NoMemory();
    net->size = size;
    net->n_hidden = n_hidden;
    net->n_out = n_out;
    const int last = size >> N_BLOCKS;
    net->feat = last * last * CHANNELS[N_BLOCKS];
    int s = size;
    for (int k = 0; k < N_BLOCKS; k++) {
        const int ci = CHANNELS[k], co = CHANNELS[k + 1];
        net->w[k] = copy_floats(PyTuple_GET_ITEM(ws, k), (size_t)9 * ci * co, "a conv weight");
        if (net->w[k] == NULL)
            goto fail;
        net->b[k] = copy_floats(PyTuple_GET_ITEM(bs, k), (size_t)co, "a conv bias");
        if (net->b[k] == NULL)
            goto fail;
        if ((net->pad[k] = zeros((size_t)(s + 2) * (s + 2) * ci)) == NULL)
            goto nomem;
        s /= 2;
    }
    if ((net->w1 = copy_floats(w1, (size_t)n_hidden * net->feat, "w1")) == NULL ||
        (net->b1 = copy_floats(b1, (size_t)n_hidden, "b1")) == NULL ||
        (net->w2 = copy_floats(w2, (size_t)n_out * n_hidden, "w2")) == NULL ||
        (net->b2 = copy_floats(b2, (size_t)n_out, "b2")) == NULL)
        goto fail;
    if ((net->feat_buf = zeros((size_t)net->feat)) == NULL ||
        (net->hidden = zeros((size_t)n_hidden)) == NULL ||
        (net->rows = zeros((size_t)2 * size * 16)) == NULL)
        goto nomem;
    PyObject *capsule = PyCapsule_New(net, "lapctl.dqn_native", capsule_free);
    if (capsule == NULL)
        goto fail;
    return capsule;
nomem:
    PyErr_NoMemory();
fail:
    net_free(net);
    return NULL;
}

PyDoc_STRVAR(forward_doc,
"forward(capsule, frames, out)\n\n"
"frames: C-contiguous uint8 (B, size, size, 3); out: C-contiguous float32\n"
"(B, n_out), written. Releases the GIL; one call at a time per capsule.");

static PyObject *
py_forward(PyObject *self, PyObject *args)
{
    PyObject *capsule, *fobj, *oobj;
    (void)self;
    if (!PyArg_ParseTuple(args, "OOO", &capsule, &fobj, &oobj))
        return NULL;
    net_t *net = (net_t *)PyCapsule_GetPointer(capsule, "lapctl.dqn_native");
    if (net == NULL)
        return NULL;
    Py_buffer fv, ov;
    if (PyObject_GetBuffer(fobj, &fv, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0)
        return NULL;
    if (PyObject_GetBuffer(oobj, &ov, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) < 0) {
        PyBuffer_Release(&fv);
        return NULL;
    }
    const Py_ssize_t frame_bytes = (Py_ssize_t)net->size * net->size * 3;
    PyObject *result = NULL;
    if (fv.itemsize != 1 || fv.format == NULL || strcmp(fv.format, "B") != 0 ||
        fv.len == 0 || fv.len % frame_bytes != 0 || fv.ndim != 4 || fv.shape[1] != net->size ||
        fv.shape[2] != net->size || fv.shape[3] != 3) {
        PyErr_Format(PyExc_ValueError, "frames must be uint8 (B, %d, %d, 3)", net->size,
                     net->size);
    } else if (ov.itemsize != 4 || ov.format == NULL || strcmp(ov.format, "f") != 0 ||
               ov.len != (fv.len / frame_bytes) * net->n_out * 4 || ov.ndim != 2 ||
               ov.shape[1] != net->n_out) {
        PyErr_Format(PyExc_ValueError, "out must be float32 (B, %d)", net->n_out);
    } else {
#if LAPCTL_X86
        const Py_ssize_t n = fv.len / frame_bytes;
        const uint8_t *frames = (const uint8_t *)fv.buf;
        float *out = (float *)ov.buf;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t i = 0; i < n; i++)
            forward_one(net, frames + i * frame_bytes, out + i * net->n_out);
        Py_END_ALLOW_THREADS
        result = Py_None;
        Py_INCREF(result);
#else
        PyErr_SetString(PyExc_RuntimeError, unavailable_reason());
#endif
    }
    PyBuffer_Release(&fv);
    PyBuffer_Release(&ov);
    return result;
}

static PyMethodDef methods[] = {
    {"available", py_available, METH_NOARGS,
     "available() -> (bool, reason): whether this CPU runs the kernels, and why not."},
    {"prepare", py_prepare, METH_VARARGS, prepare_doc},
    {"forward", py_forward, METH_VARARGS, forward_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "_native",
    .m_doc = "AVX2/FMA kernels for the DQN network of Table 1 (see native.py).",
    .m_size = -1,
    .m_methods = methods,
};

PyMODINIT_FUNC
PyInit__native(void)
{
    return PyModule_Create(&module);
}
