/* The calibrators' work at each star-tracker fix, compiled.
 *
 * The same arithmetic as the numpy forms in lsq.py (LsqCalibrator._propagate_numpy,
 * _update_numpy, _refresh_numpy, and the Python of _update and _step around them) on the
 * 22-state covariance and the calibration model, and in paper.py
 * (PaperCalibrator._anchor_numpy) on the reference chain's 3 x 3 terms:
 * one call each instead of some sixty numpy calls on small arrays, whose call overhead,
 * not their arithmetic, is what those cost. test/test_calibration_kernel.py checks every
 * function against its numpy form. All arrays are C-contiguous float64.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#define NX 22   /* error states */
#define XT 15   /* state index of the time offset */
#define XG 19   /* first state index of the bias wander */
#define NW 16   /* columns of the transition partials W (21 x 16) */

/* A float64 buffer of exactly n values (writable if asked). */
static int get_doubles(PyObject *o, Py_buffer *v, Py_ssize_t n, int writable,
                       const char *name)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(o, v, flags) < 0)
        return -1;
    const char *fmt = v->format ? v->format : "B";
    size_t lf = strlen(fmt);
    if (v->itemsize != 8 || lf == 0 || fmt[lf - 1] != 'd' || v->len != n * 8) {
        PyBuffer_Release(v);
        PyErr_Format(PyExc_ValueError, "%s: expected %zd contiguous float64 values", name, n);
        return -1;
    }
    return 0;
}

/* A function's array arguments: the buffers b[0..n) of objs, each of sizes[i] float64
 * values, writable where asked. Returns how many were taken (n, or fewer with an error
 * set); release_all gives back that many. */
typedef struct {
    PyObject *obj;
    Py_ssize_t size;
    int writable;
    const char *name;
} Arg;

static int get_all(const Arg *args, int n, Py_buffer *b)
{
    for (int i = 0; i < n; i++)
        if (get_doubles(args[i].obj, &b[i], args[i].size, args[i].writable, args[i].name) < 0)
            return i;
    return n;
}

static void release_all(Py_buffer *b, int got)
{
    while (got-- > 0)
        PyBuffer_Release(&b[got]);
}

/* n floats from a sequence (list or tuple) of numbers. */
static int seq_doubles(PyObject *o, double *out, Py_ssize_t n, const char *name)
{
    PyObject *f = PySequence_Fast(o, name);
    if (f == NULL)
        return -1;
    if (PySequence_Fast_GET_SIZE(f) != n) {
        Py_DECREF(f);
        PyErr_Format(PyExc_ValueError, "%s: expected %zd values", name, n);
        return -1;
    }
    PyObject **items = PySequence_Fast_ITEMS(f);
    for (Py_ssize_t i = 0; i < n; i++) {
        out[i] = PyFloat_AsDouble(items[i]);
        if (out[i] == -1.0 && PyErr_Occurred()) {
            Py_DECREF(f);
            return -1;
        }
    }
    Py_DECREF(f);
    return 0;
}

/* The inverse of a 3 x 3 matrix by its adjugate, as estimate.inv3 (the same operations). */
static void inv3(const double *m, double *out)
{
    double a = m[0], b = m[1], c = m[2], d = m[3], e = m[4], f = m[5];
    double g = m[6], h = m[7], i = m[8];
    double c0 = e * i - f * h, c1 = f * g - d * i, c2 = d * h - e * g;
    double r = 1.0 / (a * c0 + b * c1 + c * c2);
    out[0] = c0 * r; out[1] = (c * h - b * i) * r; out[2] = (b * f - c * e) * r;
    out[3] = c1 * r; out[4] = (a * i - c * g) * r; out[5] = (c * d - a * f) * r;
    out[6] = c2 * r; out[7] = (b * g - a * h) * r; out[8] = (a * e - b * d) * r;
}

PyDoc_STRVAR(propagate_doc,
"propagate(P, r_dq, acc_r, acc_w, wfull, noise, gm, gm_var, decay, span)\n\n"
"The covariance step of LsqCalibrator._propagate, in place: P <- phi P phi^T plus the\n"
"gyro angle noise over the span (s) and the bias wander's, gm <- decay gm.\n"
"r_dq: R(dq) (9,), row-major; acc_r, acc_w: the accumulated terms, sequences of 9 and 7\n"
"floats each; wfull (21, 16), noise (3, 3) rad^2/s, gm (3,) rad/s, gm_var (3,).");

static PyObject *propagate(PyObject *self, PyObject *args)
{
    PyObject *o_p, *o_rdq, *o_accr, *o_accw, *o_w, *o_noise, *o_gm, *o_gmv;
    double decay, span;
    if (!PyArg_ParseTuple(args, "OOOOOOOOdd", &o_p, &o_rdq, &o_accr, &o_accw, &o_w,
                          &o_noise, &o_gm, &o_gmv, &decay, &span))
        return NULL;
    double rdq[9];
    if (seq_doubles(o_rdq, rdq, 9, "r_dq") < 0)
        return NULL;
    PyObject *fr = PySequence_Fast(o_accr, "acc_r");
    if (fr == NULL)
        return NULL;
    PyObject *fw = PySequence_Fast(o_accw, "acc_w");
    if (fw == NULL) {
        Py_DECREF(fr);
        return NULL;
    }
    const Arg arrays[5] = {{o_p, NX * NX, 1, "P"}, {o_w, 21 * NW, 0, "wfull"},
                           {o_noise, 9, 0, "noise"}, {o_gm, 3, 1, "gm"},
                           {o_gmv, 3, 0, "gm_var"}};
    Py_buffer b[5];
    int got = 0;
    PyObject *result = NULL;
    Py_ssize_t nt = PySequence_Fast_GET_SIZE(fr);
    if (PySequence_Fast_GET_SIZE(fw) != nt) {
        PyErr_SetString(PyExc_ValueError, "acc_r and acc_w differ in length");
        goto done;
    }
    if ((got = get_all(arrays, 5, b)) < 5)
        goto done;
    double *P = b[0].buf, *gm = b[3].buf;
    const double *W = b[1].buf, *N = b[2].buf, *gv = b[4].buf;

    /* acc[r c, k] = sum over the terms of dt R(dq)[r, c] [1, w, |u|][k] */
    double acc[9][7];
    memset(acc, 0, sizeof acc);
    PyObject **ir = PySequence_Fast_ITEMS(fr), **iw = PySequence_Fast_ITEMS(fw);
    for (Py_ssize_t n = 0; n < nt; n++) {
        double r9[9], w7[7];
        if (seq_doubles(ir[n], r9, 9, "acc_r item") < 0 ||
            seq_doubles(iw[n], w7, 7, "acc_w item") < 0)
            goto done;
        for (int i = 0; i < 9; i++)
            for (int k = 0; k < 7; k++)
                acc[i][k] += r9[i] * w7[k];
    }
    /* a = R(dq)^T; y = a M with M[r, 3 k + c] = acc[3 r + c, k] */
    double a[3][3], y[3][21];
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < 3; c++)
            a[r][c] = rdq[3 * c + r];
    for (int i = 0; i < 3; i++)
        for (int k = 0; k < 7; k++)
            for (int c = 0; c < 3; c++) {
                double s = 0.0;
                for (int r = 0; r < 3; r++)
                    s += a[i][r] * acc[3 * r + c][k];
                y[i][3 * k + c] = s;
            }
    /* the top rows of phi: [a, y W, (y W)[:, 3:6]]; below them diag(1, ..., decay) */
    double top[3][NX];
    for (int i = 0; i < 3; i++) {
        for (int c = 0; c < 3; c++)
            top[i][c] = a[i][c];
        for (int c = 0; c < NW; c++) {
            double s = 0.0;
            for (int j = 0; j < 21; j++)
                s += y[i][j] * W[j * NW + c];
            top[i][3 + c] = s;
        }
        for (int c = 0; c < 3; c++)
            top[i][XG + c] = top[i][6 + c];
    }
    double d[NX];
    for (int k = 0; k < NX; k++)
        d[k] = k < XG ? 1.0 : decay;
    /* U = top P (3 x 22), from P before the step */
    double U[3][NX];
    for (int i = 0; i < 3; i++)
        for (int l = 0; l < NX; l++) {
            double s = 0.0;
            for (int k = 0; k < NX; k++)
                s += top[i][k] * P[k * NX + l];
            U[i][l] = s;
        }
    /* mbar N mbar^T / span, mbar = y[:, :3] */
    double mn[3][3], q[3][3];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            double s = 0.0;
            for (int k = 0; k < 3; k++)
                s += y[i][k] * N[3 * k + j];
            mn[i][j] = s;
        }
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            double s = 0.0;
            for (int k = 0; k < 3; k++)
                s += mn[i][k] * y[j][k];
            q[i][j] = s / span;
        }
    for (int i = 3; i < NX; i++)
        for (int j = 3; j < NX; j++)
            P[i * NX + j] *= d[i] * d[j];
    for (int i = 0; i < 3; i++)
        for (int j = 3; j < NX; j++)
            P[i * NX + j] = P[j * NX + i] = U[i][j] * d[j];
    for (int i = 0; i < 3; i++)  /* the upper triangle, mirrored: P stays symmetric */
        for (int j = i; j < 3; j++) {
            double s = 0.0;
            for (int l = 0; l < NX; l++)
                s += U[i][l] * top[j][l];
            P[i * NX + j] = P[j * NX + i] = s + q[i][j];
        }
    for (int i = 0; i < 3; i++) {
        P[(XG + i) * NX + XG + i] += gv[i] * (1.0 - decay * decay);
        gm[i] *= decay;
    }
    result = Py_None;
    Py_INCREF(result);
done:
    release_all(b, got);
    Py_DECREF(fr);
    Py_DECREF(fw);
    return result;
}

PyDoc_STRVAR(update_doc,
"update(P, w, z, r_st, grow2, f, dx) -> (f z / sqrt(grow2), diag(f HPH^T f^T) / grow2)\n\n"
"The star-tracker update of LsqCalibrator._update, in place: H = [I, 0, -w (tau), 0],\n"
"R = r_st grow2; P <- sym(P - K (P H^T)^T) and dx (22,) <- K z. w: the body rate over the\n"
"lag (3,) rad/s; z: the attitude residual (3,) rad; f: the star tracker's frame (3, 3).\n"
"Returns the innovation in that frame on the rate-free noise law and the predicted\n"
"attitude variance there (formula (11) statistics), 3 floats each.");

static void do_update(double *P, const double *w, const double *z, const double *R,
                      double grow2, const double *F, double *dx, double *innov, double *pred);

static PyObject *update(PyObject *self, PyObject *args)
{
    PyObject *o_p, *o_w, *o_z, *o_r, *o_f, *o_dx;
    double grow2;
    if (!PyArg_ParseTuple(args, "OOOOdOO", &o_p, &o_w, &o_z, &o_r, &grow2, &o_f, &o_dx))
        return NULL;
    double w[3], z[3];
    if (seq_doubles(o_w, w, 3, "w") < 0 || seq_doubles(o_z, z, 3, "z") < 0)
        return NULL;
    const Arg arrays[4] = {{o_p, NX * NX, 1, "P"}, {o_r, 9, 0, "r_st"}, {o_f, 9, 0, "f"},
                           {o_dx, NX, 1, "dx"}};
    Py_buffer b[4];
    PyObject *result = NULL;
    int got = get_all(arrays, 4, b);
    if (got < 4)
        goto done;
    double innov[3], pred[3];
    do_update(b[0].buf, w, z, b[1].buf, grow2, b[2].buf, b[3].buf, innov, pred);
    result = Py_BuildValue("(ddd)(ddd)", innov[0], innov[1], innov[2],
                           pred[0], pred[1], pred[2]);
done:
    release_all(b, got);
    return result;
}

/* The arithmetic of update: P, dx in place; innov, pred (3 each) out. */
static void do_update(double *P, const double *w, const double *z, const double *R,
                      double grow2, const double *F, double *dx, double *innov, double *pred)
{
    double ph[NX][3], hph[9], s[9], si[9], k[NX][3];
    for (int i = 0; i < NX; i++)
        for (int c = 0; c < 3; c++)
            ph[i][c] = P[i * NX + c] - P[i * NX + XT] * w[c];
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < 3; c++) {
            hph[3 * r + c] = ph[r][c] - w[r] * ph[XT][c];
            s[3 * r + c] = hph[3 * r + c] + R[3 * r + c] * grow2;
        }
    inv3(s, si);
    for (int i = 0; i < NX; i++) {
        double acc = 0.0;
        for (int c = 0; c < 3; c++) {
            k[i][c] = ph[i][0] * si[c] + ph[i][1] * si[3 + c] + ph[i][2] * si[6 + c];
            acc += k[i][c] * z[c];
        }
        dx[i] = acc;
    }
    for (int i = 0; i < NX; i++)
        for (int j = 0; j < NX; j++)
            P[i * NX + j] -= k[i][0] * ph[j][0] + k[i][1] * ph[j][1] + k[i][2] * ph[j][2];
    for (int i = 0; i < NX; i++)
        for (int j = i + 1; j < NX; j++) {
            double v = 0.5 * (P[i * NX + j] + P[j * NX + i]);
            P[i * NX + j] = P[j * NX + i] = v;
        }
    double root = sqrt(grow2);
    for (int i = 0; i < 3; i++) {
        innov[i] = (F[3 * i] * z[0] + F[3 * i + 1] * z[1] + F[3 * i + 2] * z[2]) / root;
        double acc = 0.0;
        for (int j = 0; j < 3; j++) {
            double fh = F[3 * i] * hph[j] + F[3 * i + 1] * hph[3 + j] + F[3 * i + 2] * hph[6 + j];
            acc += fh * F[3 * i + j];
        }
        pred[i] = acc / grow2;
    }
}

PyDoc_STRVAR(refresh_doc,
"refresh(p, g0, lin, mrow, arw2, wfull, noise) -> G^-1 as 9 floats (row-major)\n\n"
"The parameter-dependent quantities of LsqCalibrator._refresh with no channel excluded:\n"
"G = g0 + lin p[:12] (3, 3), the transition partials written into wfull (21, 16) (the\n"
"blocks -G^-1 M_m and the asymmetric factors' -G^-1[:, i]) and noise (3, 3) <-\n"
"G^-1 diag(arw2) G^-T, rad^2/s. p (16,), g0 (9,), lin (9, 12), mrow (4, 12), arw2 (3,).");

static void do_refresh(const double *p, const double *g0, const double *lin,
                       const double *mrow, const double *arw2, double *W, double *N,
                       double *gi);

static PyObject *refresh(PyObject *self, PyObject *args)
{
    PyObject *o_p, *o_g0, *o_lin, *o_m, *o_a, *o_w, *o_n;
    if (!PyArg_ParseTuple(args, "OOOOOOO", &o_p, &o_g0, &o_lin, &o_m, &o_a, &o_w, &o_n))
        return NULL;
    const Arg arrays[7] = {{o_p, 16, 0, "p"}, {o_g0, 9, 0, "g0"}, {o_lin, 9 * 12, 0, "lin"},
                           {o_m, 4 * 12, 0, "mrow"}, {o_a, 3, 0, "arw2"},
                           {o_w, 21 * NW, 1, "wfull"}, {o_n, 9, 1, "noise"}};
    Py_buffer b[7];
    PyObject *result = NULL;
    int got = get_all(arrays, 7, b);
    if (got < 7)
        goto done;
    double gi[9];
    do_refresh(b[0].buf, b[1].buf, b[2].buf, b[3].buf, b[4].buf, b[5].buf, b[6].buf, gi);
    result = Py_BuildValue("(ddddddddd)", gi[0], gi[1], gi[2], gi[3], gi[4], gi[5],
                           gi[6], gi[7], gi[8]);
done:
    release_all(b, got);
    return result;
}

/* The arithmetic of refresh: W, N in place; G^-1 (9) out. */
static void do_refresh(const double *p, const double *g0, const double *lin,
                       const double *mrow, const double *arw2, double *W, double *N,
                       double *gi)
{
    double g[9];
    for (int r = 0; r < 9; r++) {
        double s = 0.0;
        for (int c = 0; c < 12; c++)
            s += lin[12 * r + c] * p[c];
        g[r] = g0[r] + s;
    }
    inv3(g, gi);
    for (int m = 0; m < 4; m++)
        for (int j = 0; j < 3; j++)
            for (int c = 0; c < 12; c++)
                W[(3 * m + j) * NW + c] = (-gi[3 * j + c % 3]) * mrow[12 * m + c];
    for (int i = 0; i < 3; i++)
        for (int c = 0; c < 3; c++)
            W[(12 + 3 * i + c) * NW + 13 + i] = -gi[3 * c + i];
    for (int r = 0; r < 3; r++)
        for (int s = 0; s < 3; s++)
            N[3 * r + s] = gi[3 * r] * arw2[0] * gi[3 * s] + gi[3 * r + 1] * arw2[1] * gi[3 * s + 1]
                           + gi[3 * r + 2] * arw2[2] * gi[3 * s + 2];
}

/* Quaternions (x, y, z, w) as common/quaternion.py computes them (the same operations in
 * the same order, so the same doubles). */
static void q_exp(double rx, double ry, double rz, double *q)
{
    double h2 = 0.25 * (rx * rx + ry * ry + rz * rz);
    if (h2 == 0.0) {
        q[0] = q[1] = q[2] = 0.0;
        q[3] = 1.0;
        return;
    }
    double h = sqrt(h2), s = 0.5 * sin(h) / h;
    q[0] = s * rx; q[1] = s * ry; q[2] = s * rz; q[3] = cos(h);
}

static void q_mul(const double *a, const double *b, double *out)
{
    double ax = a[0], ay = a[1], az = a[2], aw = a[3];
    double bx = b[0], by = b[1], bz = b[2], bw = b[3];
    out[0] = aw * bx + ax * bw + ay * bz - az * by;
    out[1] = aw * by - ax * bz + ay * bw + az * bx;
    out[2] = aw * bz + ax * by - ay * bx + az * bw;
    out[3] = aw * bw - ax * bx - ay * by - az * bz;
}

static void q_log(const double *q, double *r)
{
    double x = q[0], y = q[1], z = q[2], w = q[3];
    if (w < 0.0) {
        x = -x; y = -y; z = -z; w = -w;
    }
    double s = sqrt(x * x + y * y + z * z);
    double f = s > 1e-300 ? 2.0 * atan2(s, w) / s : 2.0 / w;
    r[0] = f * x; r[1] = f * y; r[2] = f * z;
}

PyDoc_STRVAR(step_doc,
"step(gi, b, e, a, y, span, dq) -> (w, dq, r, acc_w)\n\n"
"The arithmetic of LsqCalibrator._step, in its order: the body rate w = G^-1 (y - b),\n"
"less G^-1 (a |u|) with u = e w (the rate along each FOG's nominal axis) unless a is None,\n"
"the running rotation dq (x) exp(w span), its matrix R (9 floats, row-major) and the\n"
"accumulated row (span, w span, |u| span). gi, e: 9 floats (G^-1 and the nominal axes as\n"
"rows); b, y and a: 3; dq: 4 (x, y, z, w); span: s.");

static PyObject *step(PyObject *self, PyObject *args)
{
    PyObject *o_gi, *o_b, *o_e, *o_a, *o_y, *o_dq;
    double span;
    if (!PyArg_ParseTuple(args, "OOOOOdO", &o_gi, &o_b, &o_e, &o_a, &o_y, &span, &o_dq))
        return NULL;
    double gi[9], b[3], e[9], a[3], y[3], dq[4];
    int asym = o_a != Py_None;
    if (seq_doubles(o_gi, gi, 9, "gi") < 0 || seq_doubles(o_b, b, 3, "b") < 0
            || seq_doubles(o_e, e, 9, "e") < 0 || seq_doubles(o_y, y, 3, "y") < 0
            || seq_doubles(o_dq, dq, 4, "dq") < 0 || (asym && seq_doubles(o_a, a, 3, "a") < 0))
        return NULL;
    double d0 = y[0] - b[0], d1 = y[1] - b[1], d2 = y[2] - b[2];
    double w0 = gi[0] * d0 + gi[1] * d1 + gi[2] * d2;
    double w1 = gi[3] * d0 + gi[4] * d1 + gi[5] * d2;
    double w2 = gi[6] * d0 + gi[7] * d1 + gi[8] * d2;
    double u0 = fabs(e[0] * w0 + e[1] * w1 + e[2] * w2);
    double u1 = fabs(e[3] * w0 + e[4] * w1 + e[5] * w2);
    double u2 = fabs(e[6] * w0 + e[7] * w1 + e[8] * w2);
    if (asym) {
        double c0 = a[0] * u0, c1 = a[1] * u1, c2 = a[2] * u2;
        w0 = w0 - (gi[0] * c0 + gi[1] * c1 + gi[2] * c2);
        w1 = w1 - (gi[3] * c0 + gi[4] * c1 + gi[5] * c2);
        w2 = w2 - (gi[6] * c0 + gi[7] * c1 + gi[8] * c2);
    }
    double ex[4], q[4];
    q_exp(w0 * span, w1 * span, w2 * span, ex);
    q_mul(dq, ex, q);
    double x = q[0], yq = q[1], z = q[2], w = q[3];
    double xx = x * x, yy = yq * yq, zz = z * z;
    double xy = x * yq, xz = x * z, yz = yq * z, xw = x * w, yw = yq * w, zw = z * w;
    return Py_BuildValue("(ddd)(dddd)(ddddddddd)(ddddddd)", w0, w1, w2, q[0], q[1], q[2], q[3],
                         1.0 - 2.0 * (yy + zz), 2.0 * (xy - zw), 2.0 * (xz + yw),
                         2.0 * (xy + zw), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - xw),
                         2.0 * (xz - yw), 2.0 * (yz + xw), 1.0 - 2.0 * (xx + yy),
                         span, w0 * span, w1 * span, w2 * span, u0 * span, u1 * span,
                         u2 * span);
}

PyDoc_STRVAR(fix_doc,
"fix(P, p, gm, q0, q, w, inv_wc2, r_st, f, dx, g0, lin, mrow, arw2, wfull, noise)\n"
"    -> (q0, innovation, predicted, G^-1, b)\n\n"
"LsqCalibrator._update after its covariance step, with no channel excluded, in one call:\n"
"the residual z = rotvec((q0 (x) exp(-w tau))^-1 (x) q) with tau = p[12], grow2 =\n"
"1 + |w|^2 inv_wc2, update (P, dx in place), the reset (q0 (x) exp(dx[:3]) normalised,\n"
"p += dx[3:19], gm += dx[19:22], in place), then refresh (wfull, noise in place).\n"
"q0, q (4,): (x, y, z, w) as sequences; w (3,) rad/s. Returns the new q0 (4 floats), the\n"
"innovation and predicted variance of update, G^-1 (9 floats) and the bias in use\n"
"p[3:6] + gm (3 floats).");

static PyObject *fix(PyObject *self, PyObject *args)
{
    PyObject *o_P, *o_p, *o_gm, *o_q0, *o_q, *o_w, *o_r, *o_f, *o_dx, *o_g0, *o_lin, *o_m;
    PyObject *o_a, *o_wf, *o_n;
    double inv_wc2;
    if (!PyArg_ParseTuple(args, "OOOOOOdOOOOOOOOO", &o_P, &o_p, &o_gm, &o_q0, &o_q, &o_w,
                          &inv_wc2, &o_r, &o_f, &o_dx, &o_g0, &o_lin, &o_m, &o_a, &o_wf,
                          &o_n))
        return NULL;
    double q0[4], q[4], w[3];
    if (seq_doubles(o_q0, q0, 4, "q0") < 0 || seq_doubles(o_q, q, 4, "q") < 0
            || seq_doubles(o_w, w, 3, "w") < 0)
        return NULL;
    const Arg arrays[12] = {
        {o_P, NX * NX, 1, "P"}, {o_p, 16, 1, "p"}, {o_gm, 3, 1, "gm"}, {o_r, 9, 0, "r_st"},
        {o_f, 9, 0, "f"}, {o_dx, NX, 1, "dx"}, {o_g0, 9, 0, "g0"}, {o_lin, 9 * 12, 0, "lin"},
        {o_m, 4 * 12, 0, "mrow"}, {o_a, 3, 0, "arw2"}, {o_wf, 21 * NW, 1, "wfull"},
        {o_n, 9, 1, "noise"}};
    Py_buffer b[12];
    PyObject *result = NULL;
    int got = get_all(arrays, 12, b);
    if (got < 12)
        goto done;
    double *P = b[0].buf, *p = b[1].buf, *gm = b[2].buf, *dx = b[5].buf;
    /* the attitude the sample shows, tau before the state time: q0 (x) exp(-w tau) */
    double tau = p[12], e[4], c[4], pred_inv[4], d[4], z[3];
    q_exp(w[0] * tau, w[1] * tau, w[2] * tau, e);
    c[0] = -q0[0]; c[1] = -q0[1]; c[2] = -q0[2]; c[3] = q0[3];
    q_mul(e, c, pred_inv);
    q_mul(pred_inv, q, d);
    q_log(d, z);
    double grow2 = 1.0 + (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]) * inv_wc2;
    double innov[3], pred[3];
    do_update(P, w, z, b[3].buf, grow2, b[4].buf, dx, innov, pred);
    double r[4], n[4];
    q_exp(dx[0], dx[1], dx[2], e);
    q_mul(q0, e, r);
    double norm = 1.0 / sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2] + r[3] * r[3]);
    for (int i = 0; i < 4; i++)
        n[i] = r[i] * norm;
    for (int i = 0; i < 16; i++)
        p[i] += dx[3 + i];
    for (int i = 0; i < 3; i++)
        gm[i] += dx[XG + i];
    double gi[9];
    do_refresh(p, b[6].buf, b[7].buf, b[8].buf, b[9].buf, b[10].buf, b[11].buf, gi);
    result = Py_BuildValue("(dddd)(ddd)(ddd)(ddddddddd)(ddd)", n[0], n[1], n[2], n[3],
                           innov[0], innov[1], innov[2], pred[0], pred[1], pred[2],
                           gi[0], gi[1], gi[2], gi[3], gi[4], gi[5], gi[6], gi[7], gi[8],
                           p[3] + gm[0], p[4] + gm[1], p[5] + gm[2]);
done:
    release_all(b, got);
    return result;
}

PyDoc_STRVAR(anchor_doc,
"anchor(r, j_in, p_prev, r_st, jr_inv, j_out, p)\n\n"
"The reference chain's terms at a star-tracker anchor (PaperCalibrator._anchor): for the\n"
"step r (3,) rad from the previous anchor, writes J_r^-1(r) into jr_inv, -J_l^-1(r) (the\n"
"previous anchor's j_out) into j_out and p_prev + m r_st m^T, m = j_out + j_in, into p\n"
"(the previous anchor's p); j_in, p_prev: the previous anchor's, (3, 3); r_st (3, 3) rad^2.");

static PyObject *anchor(PyObject *self, PyObject *args)
{
    PyObject *o_r, *o[6];
    if (!PyArg_ParseTuple(args, "OOOOOOO", &o_r, &o[0], &o[1], &o[2], &o[3], &o[4], &o[5]))
        return NULL;
    double r[3];
    if (seq_doubles(o_r, r, 3, "r") < 0)
        return NULL;
    const Arg arrays[6] = {{o[0], 9, 0, "j_in"}, {o[1], 9, 0, "p_prev"}, {o[2], 9, 0, "r_st"},
                           {o[3], 9, 1, "jr_inv"}, {o[4], 9, 1, "j_out"}, {o[5], 9, 1, "p"}};
    Py_buffer b[6];
    PyObject *result = NULL;
    int got = get_all(arrays, 6, b);
    if (got < 6)
        goto done;
    const double *j_in = b[0].buf, *p_prev = b[1].buf, *rst = b[2].buf;
    double *jr = b[3].buf, *jo = b[4].buf, *p = b[5].buf;
    /* rotvec_jacobians(r): I +- [r]x / 2 + c [r]x^2 */
    double x = r[0], y = r[1], z = r[2];
    double th2 = x * x + y * y + z * z, th = sqrt(th2), c;
    if (th < 1e-4)
        c = 1.0 / 12.0 + th2 / 720.0;
    else
        c = 1.0 / th2 - (1.0 + cos(th)) / (2.0 * th * sin(th));
    const double hk[9] = {0.0, -0.5 * z, 0.5 * y, 0.5 * z, 0.0, -0.5 * x,
                          -0.5 * y, 0.5 * x, 0.0};
    const double k2[9] = {(x * x - th2) * c, x * y * c, x * z * c,
                          x * y * c, (y * y - th2) * c, y * z * c,
                          x * z * c, y * z * c, (z * z - th2) * c};
    double m[9], t[9];
    for (int i = 0; i < 9; i++) {
        double eye = (i % 4 == 0) ? 1.0 : 0.0;
        jr[i] = eye + hk[i] + k2[i];
        jo[i] = -(eye - hk[i] + k2[i]);
        m[i] = jo[i] + j_in[i];
    }
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            t[3 * i + j] = m[3 * i] * rst[j] + m[3 * i + 1] * rst[3 + j]
                           + m[3 * i + 2] * rst[6 + j];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            p[3 * i + j] = p_prev[3 * i + j] + (t[3 * i] * m[3 * j] + t[3 * i + 1] * m[3 * j + 1]
                                                + t[3 * i + 2] * m[3 * j + 2]);
    result = Py_None;
    Py_INCREF(result);
done:
    release_all(b, got);
    return result;
}

static PyMethodDef methods[] = {
    {"anchor", anchor, METH_VARARGS, anchor_doc},
    {"propagate", propagate, METH_VARARGS, propagate_doc},
    {"update", update, METH_VARARGS, update_doc},
    {"refresh", refresh, METH_VARARGS, refresh_doc},
    {"fix", fix, METH_VARARGS, fix_doc},
    {"step", step, METH_VARARGS, step_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_kernel",
    "The calibrators' work at each star-tracker fix, compiled (see kernel.py).",
    -1, methods,
};

PyMODINIT_FUNC PyInit__kernel(void)
{
    return PyModule_Create(&module);
}
