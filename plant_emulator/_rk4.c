/* The RK4 substeps of plant_emulator.plant in C: the same operations, in the same order, on doubles.
 *
 * plant_emulator/plant.py holds the reference (``Pioneer3DX._rk4_step``, ``Arm2._rk4_step``,
 * ``_Disturbance.pair``); this file repeats those expressions term for term, so that with IEEE
 * double arithmetic, no contraction into fused multiply-adds (built with -ffp-contract=off), sin and
 * cos called one by one (-fno-builtin-sin/cos: no merged sincos) and the
 * same libm (Python's math.sin/cos/tanh call it too) the results are bit for bit those of the
 * Python code: tests/unit/plant_emulator/test_plant_core.py checks it. It only speeds up ``advance``: one call
 * integrates all the substeps of an interval (the Python loop paid the interpreter per substep).
 *
 * Both functions take (params, terms, state..., tau0, tau1, t_start_s, h_s, n_sub) and return the
 * new state as a tuple of floats:
 *   params: bytes of float64, the plant's constants (layout below, packed by plant.py);
 *   terms:  bytes of float64, the disturbance terms (weight, 2*pi*f, phase) of axis 0, then of
 *           axis 1, K per axis (K = 0: no disturbance).
 * Substep k starts at t_start_s + k * h_s, as in ``_TwoAxisPlant.advance``.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

typedef struct {
    const double *terms; /* 3 * k per axis: axis 0 first */
    Py_ssize_t k;
} Disturbance;

static void dist_pair(const Disturbance *d, double t, double *d0, double *d1) {
    const double *a0 = d->terms, *a1 = d->terms + 3 * d->k;
    double s0 = 0.0, s1 = 0.0;
    for (Py_ssize_t i = 0; i < d->k; i++) {
        s0 += a0[3 * i] * sin(a0[3 * i + 1] * t + a0[3 * i + 2]);
    }
    for (Py_ssize_t i = 0; i < d->k; i++) {
        s1 += a1[3 * i] * sin(a1[3 * i + 1] * t + a1[3 * i + 2]);
    }
    *d0 = s0;
    *d1 = s1;
}

/* d at the three RK4 stage times t, t + h/2, t + h (axis 0 then 1 at each), as _rk4_step evaluates them. */
static void dist_stages(const Disturbance *dist, double t_s, double hh, double h, double d[6]) {
    dist_pair(dist, t_s, &d[0], &d[1]);
    dist_pair(dist, t_s + hh, &d[2], &d[3]);
    dist_pair(dist, t_s + h, &d[4], &d[5]);
}

static int read_buffers(PyObject *params, Py_ssize_t n_params, PyObject *terms, const double **p, Disturbance *d) {
    if (!PyBytes_Check(params) || PyBytes_GET_SIZE(params) != n_params * (Py_ssize_t)sizeof(double)) {
        PyErr_Format(PyExc_ValueError, "params must be bytes of %zd float64", n_params);
        return -1;
    }
    if (!PyBytes_Check(terms) || PyBytes_GET_SIZE(terms) % (6 * (Py_ssize_t)sizeof(double)) != 0) {
        PyErr_SetString(PyExc_ValueError, "terms must be bytes of 2 x K x 3 float64");
        return -1;
    }
    *p = (const double *)PyBytes_AS_STRING(params);
    d->terms = (const double *)PyBytes_AS_STRING(terms);
    d->k = PyBytes_GET_SIZE(terms) / (6 * (Py_ssize_t)sizeof(double));
    return 0;
}

static int read_doubles(PyObject *const *args, Py_ssize_t n, double *out) {
    for (Py_ssize_t i = 0; i < n; i++) {
        out[i] = PyFloat_AsDouble(args[i]);
        if (out[i] == -1.0 && PyErr_Occurred()) {
            return -1;
        }
    }
    return 0;
}

/* (params, terms, n_doubles floats, n_sub): the arguments both functions take. */
static int read_args(const char *name, PyObject *const *args, Py_ssize_t nargs, Py_ssize_t n_params,
                     Py_ssize_t n_doubles, const double **p, Disturbance *d, double *v, long *n_sub) {
    if (nargs != n_doubles + 3) {
        PyErr_Format(PyExc_TypeError, "%s takes %zd arguments, got %zd", name, n_doubles + 3, nargs);
        return -1;
    }
    if (read_buffers(args[0], n_params, args[1], p, d) < 0 || read_doubles(args + 2, n_doubles, v) < 0) return -1;
    *n_sub = PyLong_AsLong(args[nargs - 1]);
    if (*n_sub == -1 && PyErr_Occurred()) return -1;
    return 0;
}

/* ------------------------------------------------------------------ Pioneer-3 DX */
/* params: mi11, mi12, mi22, cV, kphi, kv, bv, bc, inv_eps */
enum { P_MI11, P_MI12, P_MI22, P_CV, P_KPHI, P_KV, P_BV, P_BC, P_IE, P_PIONEER };

static inline void pioneer_acc(const double *p, double wR, double wL, double tR, double tL, double dR, double dL,
                               double *aR, double *aL) {
    double phid = p[P_KPHI] * (wR - wL);
    double cphi = p[P_CV] * phid;
    double bv = p[P_BV], bc = p[P_BC], ie = p[P_IE];
    double rR = tR - cphi * wL - bv * wR - bc * tanh(wR * ie) - dR;
    double rL = tL + cphi * wR - bv * wL - bc * tanh(wL * ie) - dL;
    *aR = p[P_MI11] * rR + p[P_MI12] * rL;
    *aL = p[P_MI12] * rR + p[P_MI22] * rL;
}

/* One RK4 stage at (wR, wL, phi = f): the accelerations and the pose rates (the Python stage's lines). */
static inline void pioneer_stage(const double *p, double wR, double wL, double f, double tR, double tL, double dR,
                                 double dL, double *aR, double *aL, double *pd, double *xd, double *yd) {
    pioneer_acc(p, wR, wL, tR, tL, dR, dL, aR, aL);
    *pd = p[P_KPHI] * (wR - wL);
    double v = p[P_KV] * (wR + wL);
    *xd = v * cos(f);
    *yd = v * sin(f);
}

static PyObject *pioneer_advance(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    /* params, terms, q0, q1, w0, w1, x, y, phi, tR, tL, t_start_s, h_s, n_sub */
    const double *p;
    Disturbance dist;
    double v[11];
    long n_sub;
    if (read_args("pioneer_advance", args, nargs, P_PIONEER, 11, &p, &dist, v, &n_sub) < 0) return NULL;
    double q0 = v[0], q1 = v[1], wR = v[2], wL = v[3], x = v[4], y = v[5], phi = v[6];
    double tR = v[7], tL = v[8], t_start = v[9], h = v[10];
    for (long k = 0; k < n_sub; k++) {
        double t_s = t_start + (double)k * h;
        double hh = 0.5 * h;
        double d[6];
        dist_stages(&dist, t_s, hh, h, d);
        double a1R, a1L, p1, x1, y1, a2R, a2L, p2, x2, y2, a3R, a3L, p3, x3, y3, a4R, a4L, p4, x4, y4;
        pioneer_stage(p, wR, wL, phi, tR, tL, d[0], d[1], &a1R, &a1L, &p1, &x1, &y1);
        double w2R = wR + hh * a1R, w2L = wL + hh * a1L;
        pioneer_stage(p, w2R, w2L, phi + hh * p1, tR, tL, d[2], d[3], &a2R, &a2L, &p2, &x2, &y2);
        double w3R = wR + hh * a2R, w3L = wL + hh * a2L;
        pioneer_stage(p, w3R, w3L, phi + hh * p2, tR, tL, d[2], d[3], &a3R, &a3L, &p3, &x3, &y3);
        double w4R = wR + h * a3R, w4L = wL + h * a3L;
        pioneer_stage(p, w4R, w4L, phi + h * p3, tR, tL, d[4], d[5], &a4R, &a4L, &p4, &x4, &y4);
        double h6 = h / 6.0;
        q0 = q0 + h6 * (wR + 2.0 * (w2R + w3R) + w4R);
        q1 = q1 + h6 * (wL + 2.0 * (w2L + w3L) + w4L);
        double nR = wR + h6 * (a1R + 2.0 * (a2R + a3R) + a4R);
        double nL = wL + h6 * (a1L + 2.0 * (a2L + a3L) + a4L);
        x = x + h6 * (x1 + 2.0 * (x2 + x3) + x4);
        y = y + h6 * (y1 + 2.0 * (y2 + y3) + y4);
        phi = phi + h6 * (p1 + 2.0 * (p2 + p3) + p4);
        wR = nR;
        wL = nL;
    }
    return Py_BuildValue("(ddddddd)", q0, q1, wR, wL, x, y, phi);
}

/* ------------------------------------------------------------------ 2-link arm */
/* params: a, b, c, g1, g2, bv, bc, inv_eps */
enum { A_A, A_B, A_C, A_G1, A_G2, A_BV, A_BC, A_IE, P_ARM };

static inline void arm_acc(const double *p, double q1, double q2, double w1, double w2, double t1, double t2,
                           double d1, double d2, double *a1, double *a2) {
    double c2 = cos(q2);
    double s2 = sin(q2);
    double b = p[A_B];
    double bc2 = b * c2;
    double m11 = p[A_A] + 2.0 * bc2;
    double m12 = p[A_C] + bc2;
    double m22 = p[A_C];
    double hs = b * s2;
    double c12 = cos(q1 + q2);
    double g2 = p[A_G2] * c12;
    double g1 = p[A_G1] * cos(q1) + g2;
    double bv = p[A_BV], bc = p[A_BC], ie = p[A_IE];
    double r1 = t1 + hs * (2.0 * w1 * w2 + w2 * w2) - g1 - bv * w1 - bc * tanh(w1 * ie) - d1;
    double r2 = t2 - hs * w1 * w1 - g2 - bv * w2 - bc * tanh(w2 * ie) - d2;
    double inv_det = 1.0 / (m11 * m22 - m12 * m12);
    *a1 = (m22 * r1 - m12 * r2) * inv_det;
    *a2 = (m11 * r2 - m12 * r1) * inv_det;
}

static PyObject *arm2_advance(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    /* params, terms, q0, q1, w0, w1, t1, t2, t_start_s, h_s, n_sub */
    const double *p;
    Disturbance dist;
    double v[8];
    long n_sub;
    if (read_args("arm2_advance", args, nargs, P_ARM, 8, &p, &dist, v, &n_sub) < 0) return NULL;
    double q1 = v[0], q2 = v[1], w1 = v[2], w2 = v[3], t1 = v[4], t2 = v[5], t_start = v[6], h = v[7];
    for (long k = 0; k < n_sub; k++) {
        double t_s = t_start + (double)k * h;
        double hh = 0.5 * h;
        double d[6];
        dist_stages(&dist, t_s, hh, h, d);
        double a11, a12, a21, a22, a31, a32, a41, a42;
        arm_acc(p, q1, q2, w1, w2, t1, t2, d[0], d[1], &a11, &a12);
        double q21 = q1 + hh * w1;
        double q22 = q2 + hh * w2;
        double w21 = w1 + hh * a11;
        double w22 = w2 + hh * a12;
        arm_acc(p, q21, q22, w21, w22, t1, t2, d[2], d[3], &a21, &a22);
        double q31 = q1 + hh * w21;
        double q32 = q2 + hh * w22;
        double w31 = w1 + hh * a21;
        double w32 = w2 + hh * a22;
        arm_acc(p, q31, q32, w31, w32, t1, t2, d[2], d[3], &a31, &a32);
        double q41 = q1 + h * w31;
        double q42 = q2 + h * w32;
        double w41 = w1 + h * a31;
        double w42 = w2 + h * a32;
        arm_acc(p, q41, q42, w41, w42, t1, t2, d[4], d[5], &a41, &a42);
        double h6 = h / 6.0;
        double n_q1 = q1 + h6 * (w1 + 2.0 * (w21 + w31) + w41);
        double n_q2 = q2 + h6 * (w2 + 2.0 * (w22 + w32) + w42);
        double n_w1 = w1 + h6 * (a11 + 2.0 * (a21 + a31) + a41);
        double n_w2 = w2 + h6 * (a12 + 2.0 * (a22 + a32) + a42);
        q1 = n_q1;
        q2 = n_q2;
        w1 = n_w1;
        w2 = n_w2;
    }
    return Py_BuildValue("(dddd)", q1, q2, w1, w2);
}

static PyMethodDef methods[] = {
    {"pioneer_advance", (PyCFunction)(void (*)(void))pioneer_advance, METH_FASTCALL,
     "pioneer_advance(params, terms, q0, q1, w0, w1, x, y, phi, tau0, tau1, t_start_s, h_s, n_sub) -> "
     "(q0, q1, w0, w1, x, y, phi): n_sub RK4 substeps of Pioneer3DX._rk4_step"},
    {"arm2_advance", (PyCFunction)(void (*)(void))arm2_advance, METH_FASTCALL,
     "arm2_advance(params, terms, q0, q1, w0, w1, tau0, tau1, t_start_s, h_s, n_sub) -> (q0, q1, w0, w1): "
     "n_sub RK4 substeps of Arm2._rk4_step"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "plant_emulator._rk4",
    "RK4 substeps of the n = 2 plants in C, bit for bit those of plant_emulator.plant (see the source).", -1,
    methods,
};

PyMODINIT_FUNC PyInit__rk4(void) { return PyModule_Create(&module); }
