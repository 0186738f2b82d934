/* The fused flattening energy as compiled loops: the kernel behind freeshell_fab.flatten.fused.
 *
 * One call is a few microseconds where numpy's gathers, scatters and per-call dispatch cost
 * about a hundred at the paper models' sizes (issue 19). The terms are those of FusedEnergy:
 *
 *   pair k:   w (min(l - lower, 0) + max(l - upper, 0))^2 with l = |Q_a - Q_b|
 *   edge k:   w min(s - target, 0)^2 with s = outward ((q - a) x (b - a)) / |b - a|,
 *             outward = sign((a - apex) x (b - a))
 *
 * over the point set Q: the 3 n tile corners (x, y interleaved), then, when a pair names one,
 * the n tile centroids. Kernel(n_tiles, a, b, lower, upper, weight, lines, points, target,
 * edge_weight) keeps the term arrays (int64 ids, float64 mm) and two scratch point vectors;
 *
 *   kernel.corners(x, grad)             x (6 n,) mm corners -> energy, grad (6 n,) written
 *   kernel.poses(p, local, fixed, grad) p (3 k,) poses (angle rad, x mm, y mm) of the first k
 *                                       tiles, local (6 k,) their corners about their centroid,
 *                                       fixed (6 n,) the corners of the others -> energy,
 *                                       grad (3 k,) written (the pose gradient)
 *
 * Only the standard library and the buffer protocol: no numpy headers at build time.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

typedef struct {
    PyObject_HEAD
    Py_ssize_t n_tiles, n_points, n_pairs, n_edges;
    int centroids;
    Py_buffer a, b, lower, upper, weight, lines, points, target, edge_weight;
    double *Q, *G; /* points and their gradient, 2 n_points each */
} Kernel;

/* A C-contiguous buffer of ``count`` (any, if negative) int64 (``kind`` 'i') or float64 ('f')
 * values, writable if asked; on failure a ValueError naming ``name`` and no buffer held. */
static int get_array(PyObject *obj, Py_buffer *view, char kind, Py_ssize_t count, const char *name, int writable) {
    view->obj = NULL;
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0)) < 0)
        return -1;
    const char *f = view->format ? view->format : "B";
    int is_int = (f[0] == 'q' || f[0] == 'l') && f[1] == '\0';
    int is_float = f[0] == 'd' && f[1] == '\0';
    if (view->itemsize != 8 || (kind == 'i' ? !is_int : !is_float) || (count >= 0 && view->len / 8 != count)) {
        const char *type = kind == 'i' ? "int64" : "float64";
        if (count >= 0)
            PyErr_Format(PyExc_ValueError, "%s: expected %zd contiguous %s values", name, count, type);
        else
            PyErr_Format(PyExc_ValueError, "%s: expected contiguous %s values", name, type);
        PyBuffer_Release(view);
        view->obj = NULL;
        return -1;
    }
    return 0;
}

static void release_all(Kernel *self) {
    Py_buffer *views[] = {&self->a, &self->b, &self->lower, &self->upper, &self->weight,
                          &self->lines, &self->points, &self->target, &self->edge_weight};
    for (size_t i = 0; i < sizeof(views) / sizeof(views[0]); i++)
        if (views[i]->obj)
            PyBuffer_Release(views[i]);
    PyMem_Free(self->Q);
    PyMem_Free(self->G);
    self->Q = self->G = NULL;
}

static void Kernel_dealloc(Kernel *self) {
    release_all(self);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int Kernel_init(Kernel *self, PyObject *args, PyObject *kwds) {
    Py_ssize_t n_tiles;
    PyObject *a, *b, *lower, *upper, *weight, *lines, *points, *target, *edge_weight;
    if (!PyArg_ParseTuple(args, "nOOOOOOOOO", &n_tiles, &a, &b, &lower, &upper, &weight, &lines, &points,
                          &target, &edge_weight))
        return -1;
    (void)kwds; /* positional only */
    release_all(self);
    if (get_array(a, &self->a, 'i', -1, "a", 0) < 0)
        return -1;
    Py_ssize_t P = self->a.len / 8;
    if (get_array(b, &self->b, 'i', P, "b", 0) < 0 || get_array(lower, &self->lower, 'f', P, "lower", 0) < 0 ||
        get_array(upper, &self->upper, 'f', P, "upper", 0) < 0 || get_array(weight, &self->weight, 'f', P, "weight", 0) < 0 ||
        get_array(points, &self->points, 'i', -1, "points", 0) < 0)
        return -1;
    Py_ssize_t K = self->points.len / 8;
    if (get_array(lines, &self->lines, 'i', 3 * K, "lines", 0) < 0 || get_array(target, &self->target, 'f', K, "target", 0) < 0 ||
        get_array(edge_weight, &self->edge_weight, 'f', K, "edge_weight", 0) < 0)
        return -1;
    self->n_tiles = n_tiles;
    self->n_pairs = P;
    self->n_edges = K;
    self->n_points = 4 * n_tiles; /* corners, then centroids (unused without centroid pairs) */
    const long long *ia = self->a.buf, *ib = self->b.buf, *il = self->lines.buf, *ip = self->points.buf;
    self->centroids = 0;
    for (Py_ssize_t k = 0; k < P; k++) {
        if (ia[k] < 0 || ib[k] < 0 || ia[k] >= self->n_points || ib[k] >= self->n_points) {
            PyErr_SetString(PyExc_ValueError, "a pair names a point beyond the tiles");
            return -1;
        }
        if (ia[k] >= 3 * n_tiles || ib[k] >= 3 * n_tiles)
            self->centroids = 1;
    }
    for (Py_ssize_t k = 0; k < 3 * K; k++)
        if (il[k] < 0 || il[k] >= 3 * n_tiles || (k < K && (ip[k] < 0 || ip[k] >= 3 * n_tiles))) {
            PyErr_SetString(PyExc_ValueError, "an edge clearance names a corner beyond the tiles");
            return -1;
        }
    self->Q = PyMem_Calloc((size_t)(2 * self->n_points) + 1, sizeof(double));
    self->G = PyMem_Calloc((size_t)(2 * self->n_points) + 1, sizeof(double));
    if (!self->Q || !self->G) {
        PyErr_NoMemory();
        return -1;
    }
    return 0;
}

/* Energy of the points in self->Q (corners already in place); their gradient in self->G, the
 * centroids' share folded onto the corners. */
static double evaluate(Kernel *self) {
    const Py_ssize_t n = self->n_tiles, P = self->n_pairs, K = self->n_edges;
    double *Q = self->Q, *G = self->G;
    if (self->centroids) {
        double *C = Q + 6 * n;
        for (Py_ssize_t t = 0; t < n; t++) {
            const double *X = Q + 6 * t;
            C[2 * t] = (X[0] + X[2] + X[4]) * (1.0 / 3.0);
            C[2 * t + 1] = (X[1] + X[3] + X[5]) * (1.0 / 3.0);
        }
    }
    memset(G, 0, sizeof(double) * (size_t)(2 * self->n_points));
    const long long *ia = self->a.buf, *ib = self->b.buf;
    const double *lower = self->lower.buf, *upper = self->upper.buf, *weight = self->weight.buf;
    double energy = 0.0;
    for (Py_ssize_t k = 0; k < P; k++) {
        const long long i = 2 * ia[k], j = 2 * ib[k];
        const double dx = Q[i] - Q[j], dy = Q[i + 1] - Q[j + 1];
        const double l = sqrt(dx * dx + dy * dy);
        const double below = l - lower[k], above = l - upper[k];
        /* how far outside its window; a window whose lower end lies above its upper one costs both */
        const double r = (below < 0.0 ? below : 0.0) + (above > 0.0 ? above : 0.0);
        const double wr = weight[k] * r;
        energy += wr * r;
        /* w r / |d| stays finite for target 0 (welded copies) as |d| -> 0 */
        const double coef = 2.0 * wr / (l > 1e-12 ? l : 1e-12);
        G[i] += coef * dx;
        G[i + 1] += coef * dy;
        G[j] -= coef * dx;
        G[j + 1] -= coef * dy;
    }
    const long long *il = self->lines.buf, *ip = self->points.buf;
    const double *target = self->target.buf, *ew = self->edge_weight.buf;
    for (Py_ssize_t k = 0; k < K; k++) {
        const long long a = 2 * il[3 * k], b = 2 * il[3 * k + 1], o = 2 * il[3 * k + 2], q = 2 * ip[k];
        const double ex = Q[b] - Q[a], ey = Q[b + 1] - Q[a + 1];
        const double wx = Q[q] - Q[a], wy = Q[q + 1] - Q[a + 1];
        const double fx = Q[a] - Q[o], fy = Q[a + 1] - Q[o + 1];
        const double side = fx * ey - fy * ex;
        const double outward = (side > 0.0) - (side < 0.0);
        const double cross = wx * ey - wy * ex;
        double length = sqrt(ex * ex + ey * ey);
        length = length > 1e-12 ? length : 1e-12;
        const double r = outward * cross / length - target[k];
        if (!(r < 0.0))
            continue;
        energy += ew[k] * (r * r);
        /* s = outward (w x e) / |e|: ds/dw = outward (e_y, -e_x) / |e|,
           ds/de = outward ((-w_y, w_x) / |e| - (w x e) e / |e|^3) */
        const double coef = 2.0 * ew[k] * r * outward / length, bend = cross / (length * length);
        const double gex = coef * (-wy - bend * ex), gey = coef * (wx - bend * ey);
        const double gwx = coef * ey, gwy = -coef * ex;
        G[b] += gex;
        G[b + 1] += gey;
        G[a] -= gex + gwx;
        G[a + 1] -= gey + gwy;
        G[q] += gwx;
        G[q + 1] += gwy;
    }
    if (self->centroids) { /* a centroid's gradient goes a third to each of its tile's corners */
        const double *GC = G + 6 * n;
        for (Py_ssize_t t = 0; t < n; t++)
            for (int c = 0; c < 3; c++) {
                G[6 * t + 2 * c] += GC[2 * t] / 3.0;
                G[6 * t + 2 * c + 1] += GC[2 * t + 1] / 3.0;
            }
    }
    return energy;
}

static PyObject *Kernel_corners(Kernel *self, PyObject *args) {
    PyObject *x_obj, *grad_obj;
    if (!PyArg_ParseTuple(args, "OO", &x_obj, &grad_obj))
        return NULL;
    Py_buffer x, grad;
    const Py_ssize_t values = 6 * self->n_tiles;
    if (get_array(x_obj, &x, 'f', values, "x", 0) < 0)
        return NULL;
    if (get_array(grad_obj, &grad, 'f', values, "grad", 1) < 0) {
        PyBuffer_Release(&x);
        return NULL;
    }
    memcpy(self->Q, x.buf, sizeof(double) * (size_t)values);
    const double energy = evaluate(self);
    memcpy(grad.buf, self->G, sizeof(double) * (size_t)values);
    PyBuffer_Release(&x);
    PyBuffer_Release(&grad);
    return PyFloat_FromDouble(energy);
}

static PyObject *Kernel_poses(Kernel *self, PyObject *args) {
    PyObject *p_obj, *local_obj, *fixed_obj, *grad_obj;
    if (!PyArg_ParseTuple(args, "OOOO", &p_obj, &local_obj, &fixed_obj, &grad_obj))
        return NULL;
    Py_buffer p, local = {0}, fixed = {0}, grad = {0};
    PyObject *result = NULL;
    if (get_array(p_obj, &p, 'f', -1, "p", 0) < 0)
        return NULL;
    const Py_ssize_t k = p.len / (Py_ssize_t)sizeof(double) / 3, n = self->n_tiles;
    if (k > n || p.len != 3 * k * (Py_ssize_t)sizeof(double)) {
        PyErr_Format(PyExc_ValueError, "p: expected 3 values a pose for at most %zd tiles", n);
        goto done;
    }
    if (get_array(local_obj, &local, 'f', 6 * k, "local", 0) < 0 || get_array(fixed_obj, &fixed, 'f', 6 * n, "fixed", 0) < 0 ||
        get_array(grad_obj, &grad, 'f', 3 * k, "grad", 1) < 0)
        goto done;
    const double *pose = p.buf, *L = local.buf;
    double *Q = self->Q;
    memcpy(Q + 6 * k, (const double *)fixed.buf + 6 * k, sizeof(double) * (size_t)(6 * (n - k)));
    for (Py_ssize_t t = 0; t < k; t++) {
        const double c = cos(pose[3 * t]), s = sin(pose[3 * t]);
        for (int j = 0; j < 3; j++) {
            const double lx = L[6 * t + 2 * j], ly = L[6 * t + 2 * j + 1];
            Q[6 * t + 2 * j] = (c * lx - s * ly) + pose[3 * t + 1];
            Q[6 * t + 2 * j + 1] = (s * lx + c * ly) + pose[3 * t + 2];
        }
    }
    const double energy = evaluate(self);
    double *g = grad.buf;
    const double *G = self->G;
    for (Py_ssize_t t = 0; t < k; t++) { /* chain rule: d/dangle = sum_j g_j . perp(X_j - t) */
        double angle = 0.0, gx = 0.0, gy = 0.0;
        for (int j = 0; j < 3; j++) {
            const double ax = Q[6 * t + 2 * j] - pose[3 * t + 1], ay = Q[6 * t + 2 * j + 1] - pose[3 * t + 2];
            const double cx = G[6 * t + 2 * j], cy = G[6 * t + 2 * j + 1];
            angle += cy * ax - cx * ay;
            gx += cx;
            gy += cy;
        }
        g[3 * t] = angle;
        g[3 * t + 1] = gx;
        g[3 * t + 2] = gy;
    }
    result = PyFloat_FromDouble(energy);
done:
    PyBuffer_Release(&p);
    if (local.obj)
        PyBuffer_Release(&local);
    if (fixed.obj)
        PyBuffer_Release(&fixed);
    if (grad.obj)
        PyBuffer_Release(&grad);
    return result;
}

static PyMethodDef Kernel_methods[] = {
    {"corners", (PyCFunction)Kernel_corners, METH_VARARGS,
     "corners(x, grad) -> energy: x (6 n,) mm tile corners; writes the gradient (6 n,) into grad"},
    {"poses", (PyCFunction)Kernel_poses, METH_VARARGS,
     "poses(p, local, fixed, grad) -> energy: p (3 k,) poses of the first k tiles, local (6 k,) their "
     "centred corners mm, fixed (6 n,) the other tiles' corners mm; writes the pose gradient (3 k,) into grad"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject KernelType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "freeshell_fab.flatten._fused.Kernel",
    .tp_doc = "Kernel(n_tiles, a, b, lower, upper, weight, lines, points, target, edge_weight): "
              "the fused flattening energy on n_tiles tiles",
    .tp_basicsize = sizeof(Kernel),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Kernel_init,
    .tp_dealloc = (destructor)Kernel_dealloc,
    .tp_methods = Kernel_methods,
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_fused", "The fused flattening energy as compiled loops.", -1, NULL,
};

PyMODINIT_FUNC PyInit__fused(void) {
    if (PyType_Ready(&KernelType) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&module);
    if (!m)
        return NULL;
    Py_INCREF(&KernelType);
    if (PyModule_AddObject(m, "Kernel", (PyObject *)&KernelType) < 0) {
        Py_DECREF(&KernelType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
