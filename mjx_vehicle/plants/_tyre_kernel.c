/* The MuJoCo car's tyre substep in C: TyreContact._tyre_wrench_numpy (car_contact.py) and
 * MagicFormula.__call__ (tyres.py), operation for operation, for nsim copies of W wheels.
 *
 * Why it exists: on one car the numpy form is a few hundred operations on 4-element arrays, and
 * numpy's per-call cost made it 93% of a car step (MuJoCo's own substep: 7%). Every expression
 * below keeps the numpy form's order of operations and calls the same libm functions, and the
 * build turns off floating-point contraction (setup.py), so where numpy's sin, cos, atan, exp,
 * expm1 and hypot are libm's (as on x86-64 without AVX-512) the two agree to the bit;
 * tests/test_tyre_kernel.py checks them against each other in every scenario.
 *
 * wrench(consts, wheel_consts, index, geom_xpos, xaxis, cvel, subtree_com, site_xpos, xipos,
 *        normal, heights, grips, deflection, load, wrench, tyre_force, tyre_contact, tyre_slip,
 *        rolling, grip)
 * consts (float64, layout K_* below); wheel_consts (float64 [5, W]: sign, radius, r_hx1, r_by3,
 * r_vy1); index (int64 [3 W + 2]: the wheels' geoms, joints and bodies, the root body, the rear
 * axle site); the MuJoCo fields as bound ([nsim, n, k], C order); normal [nsim, W, 3] (the
 * ground's, on a terrain); heights and grips the terrain's and the grip map's grids (flat; may be
 * empty). Updates deflection [nsim, W, 2] and, on a terrain, load [nsim, W]; writes the rest.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

static const double PI = 3.141592653589793; /* math.pi, np.pi */

enum {
    K_H, K_RELAX, K_LOW_SPEED, K_DAMP_X, K_DAMP_Y, K_K_RADIAL, K_C_RADIAL,
    K_RADIAL, K_ROAD, K_GRIP, K_D0, K_D1, K_D2,
    K_P_HX1, K_P_VX1, K_R_BX1, K_R_BX2, K_R_BY1, K_R_BY2, K_R_HY1, K_R_VY4, K_R_VY5, K_R_VY6,
    K_MU_X, K_MU_Y, K_B_X, K_B_Y, K_C0, K_E0 = K_C0 + 6,
    K_T_X0 = K_E0 + 6, K_T_Y0, K_T_INV0, K_T_INV1, K_T_UMAX, K_T_VMAX, K_T_NCOL,
    K_G_X0, K_G_Y0, K_G_INV0, K_G_INV1, K_G_UMAX, K_G_VMAX, K_G_NCOL,
    K_COUNT
};

typedef struct {
    double x0, y0, inv0, inv1, umax, vmax;
    Py_ssize_t ncol, size;
    const double *h;
} Grid;

/* numpy's clip, maximum and minimum on floats: NaN propagates, ties keep the first operand */
static inline double np_clip(double x, double lo, double hi) {
    if (isnan(x)) return x;
    x = x > lo ? x : lo;
    return x < hi ? x : hi;
}
static inline double np_maximum(double a, double b) { return (a >= b || isnan(a)) ? a : b; }
static inline double np_minimum(double a, double b) { return (a <= b || isnan(a)) ? a : b; }

/* Terrain.height: MuJoCo's triangles of the cell under (x, y), clamped onto the grid's edge */
static double grid_height(const Grid *g, double x, double y) {
    double u = np_clip((x - g->x0) * g->inv0, 0.0, g->umax);
    double v = np_clip((y - g->y0) * g->inv1, 0.0, g->vmax);
    if (isnan(u) || isnan(v)) return NAN;
    Py_ssize_t c = (Py_ssize_t)u, r = (Py_ssize_t)v, i = r * g->ncol + c;
    if (c + 1 >= g->ncol || i < 0 || i + g->ncol + 1 >= g->size) return NAN;
    double fu = u - (double)c, fv = v - (double)r;
    double h00 = g->h[i], h01 = g->h[i + 1], h10 = g->h[i + g->ncol], h11 = g->h[i + g->ncol + 1];
    double lower = h00 + fu * (h01 - h00) + fv * (h11 - h01);
    double upper = h00 + fv * (h10 - h00) + fu * (h11 - h10);
    return fu >= fv ? lower : upper;
}

static inline void cross(const double *a, const double *b, double *out) {
    out[0] = a[1] * b[2] - a[2] * b[1];
    out[1] = a[2] * b[0] - a[0] * b[2];
    out[2] = a[0] * b[1] - a[1] * b[0];
}
static inline double dot(const double *a, const double *b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

static inline double magic(double c, double e, double bx) { return c * atan(bx - e * (bx - atan(bx))); }

/* MagicFormula.__call__ for one tyre: (F_x, F_y) from s, α, F_z and the grip factor (1: none) */
static void formula(const double *k, double r_hx1, double r_by3, double r_vy1, double kappa, double alpha,
                    double fz, int has_grip, double grip, double *fx, double *fy) {
    double mu_x = k[K_MU_X], mu_y = k[K_MU_Y], b_x = k[K_B_X], b_y = k[K_B_Y];
    const double *c = k + K_C0, *e = k + K_E0;
    if (has_grip) {
        mu_x = mu_x * grip, mu_y = mu_y * grip, b_x = b_x / grip, b_y = b_y / grip;
    }
    double b_xa = k[K_R_BX1] * cos(atan(k[K_R_BX2] * kappa));
    double b_yk = k[K_R_BY1] * cos(atan(k[K_R_BY2] * (alpha - r_by3)));
    double t0 = magic(c[0], e[0], b_x * (k[K_P_HX1] - kappa));
    double t1 = magic(c[1], e[1], b_y * alpha);
    double t2 = magic(c[2], e[2], b_xa * (alpha + r_hx1));
    double t3 = magic(c[3], e[3], b_xa * r_hx1);
    double t4 = magic(c[4], e[4], b_yk * (kappa + k[K_R_HY1]));
    double t5 = magic(c[5], e[5], b_yk * k[K_R_HY1]);
    double pure_x = mu_x * fz * sin(t0 + k[K_P_VX1] * fz);
    double pure_y = mu_y * fz * sin(t1);
    double s_v = mu_y * fz * r_vy1 * cos(atan(k[K_R_VY4] * alpha)) * sin(k[K_R_VY5] * atan(k[K_R_VY6] * kappa));
    *fx = pure_x * (cos(t2) / cos(t3));
    *fy = pure_y * (cos(t4) / cos(t5)) + s_v;
}

typedef struct {
    Py_buffer b[20]; /* by argument position */
    int held[20];
} Buffers;

static void release(Buffers *bufs) {
    for (int i = 0; i < 20; i++)
        if (bufs->held[i]) PyBuffer_Release(&bufs->b[i]), bufs->held[i] = 0;
}

/* buffer i of args, C-contiguous, writable when asked, of at least ``need`` float64s (int64s for the index) */
static double *take(Buffers *bufs, PyObject *const *args, int i, int writable, Py_ssize_t need, const char *name) {
    const int integer = i == 2;
    Py_buffer *view = &bufs->b[i];
    if (PyObject_GetBuffer(args[i], view, (writable ? PyBUF_WRITABLE : 0) | PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0)
        return NULL;
    bufs->held[i] = 1;
    const char f = view->format ? view->format[0] : 'B';
    if (view->itemsize != 8 || (integer ? (f != 'l' && f != 'q') : f != 'd')) {
        PyErr_Format(PyExc_TypeError, "tyre kernel: %s must be %s", name, integer ? "int64" : "float64");
        return NULL;
    }
    if (view->len / 8 < need) {
        PyErr_Format(PyExc_ValueError, "tyre kernel: %s holds %zd numbers, needs %zd", name, view->len / 8, need);
        return NULL;
    }
    return (double *)view->buf;
}

static PyObject *wrench(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 20) {
        PyErr_SetString(PyExc_TypeError, "tyre kernel: wrench takes 20 arrays");
        return NULL;
    }
    Buffers bufs = {.held = {0}};
    PyObject *result = NULL;
    const double *k = take(&bufs, args, 0, 0, K_COUNT, "consts");
    const long long *index = (const long long *)take(&bufs, args, 2, 0, 5, "index");
    if (!k || !index) goto done;
    Py_ssize_t W = (bufs.b[2].len / 8 - 2) / 3;
    const double *wc = take(&bufs, args, 1, 0, 5 * W, "wheel_consts");
    double *wrench_out = take(&bufs, args, 14, 1, 6 * W, "wrench");
    if (!wc || !wrench_out) goto done;
    Py_ssize_t nsim = W > 0 ? bufs.b[14].len / 8 / (6 * W) : 0;
    if (W < 1 || nsim < 1) {
        PyErr_SetString(PyExc_ValueError, "tyre kernel: no wheels or no copies");
        goto done;
    }
    Py_ssize_t ngeom = 0, njnt = 0, nbody = 0, nsite = 0;
    for (Py_ssize_t j = 0; j < W; j++) {
        if (index[j] + 1 > ngeom) ngeom = index[j] + 1;
        if (index[W + j] + 1 > njnt) njnt = index[W + j] + 1;
        if (index[2 * W + j] + 1 > nbody) nbody = index[2 * W + j] + 1;
    }
    if (index[3 * W] + 1 > nbody) nbody = index[3 * W] + 1;
    nsite = index[3 * W + 1] + 1;
    for (Py_ssize_t j = 0; j < 3 * W + 2; j++) {
        if (index[j] < 0) {
            PyErr_SetString(PyExc_ValueError, "tyre kernel: a negative index");
            goto done;
        }
    }
    /* the fields' row lengths: each field's own size per copy (≥ the largest index used) */
    const double *geom_xpos = take(&bufs, args, 3, 0, 0, "geom_xpos");
    const double *xaxis = take(&bufs, args, 4, 0, 0, "xaxis");
    const double *cvel = take(&bufs, args, 5, 0, 0, "cvel");
    const double *com = take(&bufs, args, 6, 0, 0, "subtree_com");
    const double *site_xpos = take(&bufs, args, 7, 0, 0, "site_xpos");
    const double *xipos = take(&bufs, args, 8, 0, 0, "xipos");
    if (!geom_xpos || !xaxis || !cvel || !com || !site_xpos || !xipos) goto done;
    Py_ssize_t row_geom = bufs.b[3].len / 8 / nsim, row_jnt = bufs.b[4].len / 8 / nsim;
    Py_ssize_t row_cvel = bufs.b[5].len / 8 / nsim, row_com = bufs.b[6].len / 8 / nsim;
    Py_ssize_t row_site = bufs.b[7].len / 8 / nsim, row_xipos = bufs.b[8].len / 8 / nsim;
    if (nsim < 1 || row_geom < 3 * ngeom || row_jnt < 3 * njnt || row_cvel < 6 * nbody || row_com < 3 * nbody ||
        row_site < 3 * nsite || row_xipos < 3 * nbody) {
        PyErr_SetString(PyExc_ValueError, "tyre kernel: a MuJoCo field is smaller than its indices");
        goto done;
    }
    int radial = k[K_RADIAL] != 0.0, road = k[K_ROAD] != 0.0, has_grip = k[K_GRIP] != 0.0;
    Py_ssize_t nw = nsim * W;
    const double *normal = take(&bufs, args, 9, 0, radial ? 3 * nw : 0, "normal");
    const double *heights = take(&bufs, args, 10, 0, 0, "heights");
    const double *grips = take(&bufs, args, 11, 0, 0, "grips");
    double *deflection = take(&bufs, args, 12, 1, 2 * nw, "deflection");
    double *load = take(&bufs, args, 13, 1, nw, "load");
    double *tyre_force = take(&bufs, args, 15, 1, 3 * nw, "tyre_force");
    double *tyre_contact = take(&bufs, args, 16, 1, 3 * nw, "tyre_contact");
    double *tyre_slip = take(&bufs, args, 17, 1, 2 * nw, "tyre_slip");
    double *rolling_out = take(&bufs, args, 18, 1, nw, "rolling");
    double *grip_out = take(&bufs, args, 19, 1, has_grip ? nw : 0, "grip");
    if (!normal || !heights || !grips || !deflection || !load || !tyre_force || !tyre_contact || !tyre_slip ||
        !rolling_out || !grip_out)
        goto done;
    Grid terrain = {k[K_T_X0], k[K_T_Y0], k[K_T_INV0], k[K_T_INV1], k[K_T_UMAX], k[K_T_VMAX],
                    (Py_ssize_t)k[K_T_NCOL], bufs.b[10].len / 8, heights};
    Grid gripmap = {k[K_G_X0], k[K_G_Y0], k[K_G_INV0], k[K_G_INV1], k[K_G_UMAX], k[K_G_VMAX],
                    (Py_ssize_t)k[K_G_NCOL], bufs.b[11].len / 8, grips};
    if ((radial && (terrain.ncol < 2 || terrain.size < 2 * terrain.ncol)) ||
        (has_grip && (gripmap.ncol < 2 || gripmap.size < 2 * gripmap.ncol))) {
        PyErr_SetString(PyExc_ValueError, "tyre kernel: a grid smaller than 2 × 2");
        goto done;
    }
    const double h = k[K_H], relax = k[K_RELAX], h_relax = h / relax;
    const double *sign = wc, *radius = wc + W, *r_hx1 = wc + 2 * W, *r_by3 = wc + 3 * W, *r_vy1 = wc + 4 * W;
    const long long *geoms = index, *joints = index + W, *bodies = index + 2 * W;
    const long long root = index[3 * W], rear_site = index[3 * W + 1];

    for (Py_ssize_t i = 0; i < nsim; i++) {
        const double *com_i = com + i * row_com + 3 * root;
        const double *rear = site_xpos + i * row_site + 3 * rear_site;
        for (Py_ssize_t j = 0; j < W; j++) {
            Py_ssize_t iw = i * W + j;
            const double *centre = geom_xpos + i * row_geom + 3 * geoms[j];
            const double *axis = xaxis + i * row_jnt + 3 * joints[j];
            const double *cv = cvel + i * row_cvel + 6 * bodies[j];
            const double *n = radial ? normal + 3 * iw : NULL;
            double forward[3], left[3], down[3], contact[3];
            /* _wheel_frames */
            if (radial) {
                double c[3];
                cross(axis, n, c);
                for (int q = 0; q < 3; q++) forward[q] = sign[j] * c[q];
                double norm = sqrt(dot(forward, forward));
                for (int q = 0; q < 3; q++) forward[q] /= norm;
                double an = dot(axis, n);
                for (int q = 0; q < 3; q++) down[q] = (an * axis[q] - n[q]) / norm;
                cross(n, forward, left);
            } else {
                double norm = hypot(axis[0], axis[1]);
                forward[0] = sign[j] * axis[1] / norm, forward[1] = -sign[j] * axis[0] / norm, forward[2] = 0.0;
                left[0] = -forward[1], left[1] = forward[0], left[2] = 0.0;
                double tilt = axis[2] / norm;
                for (int q = 0; q < 3; q++) down[q] = axis[q] * tilt;
                down[2] -= 1.0 / norm;
            }
            /* slip_kinematics */
            double r[3], s[3], v_centre[3], v_contact[3];
            for (int q = 0; q < 3; q++) contact[q] = centre[q] + radius[j] * down[q];
            for (int q = 0; q < 3; q++) r[q] = centre[q] - com_i[q];
            cross(cv, r, s);
            for (int q = 0; q < 3; q++) v_centre[q] = cv[3 + q] + s[q];
            for (int q = 0; q < 3; q++) r[q] = contact[q] - centre[q];
            cross(cv, r, s);
            for (int q = 0; q < 3; q++) v_contact[q] = v_centre[q] + s[q];
            if (road) {
                double w[3], p0 = contact[0] - rear[0], p1 = contact[1] - rear[1];
                w[0] = k[K_D0] - k[K_D2] * p1, w[1] = k[K_D1] + k[K_D2] * p0, w[2] = 0.0;
                if (radial) {
                    double wn = dot(w, n);
                    for (int q = 0; q < 3; q++) w[q] = w[q] - wn * n[q];
                }
                for (int q = 0; q < 3; q++) v_centre[q] -= w[q], v_contact[q] -= w[q];
            }
            double vcx = dot(v_centre, forward), vsx = dot(v_contact, forward), vsy = dot(v_contact, left);
            /* _radial_load */
            if (radial) {
                double depth = (grid_height(&terrain, contact[0], contact[1]) - contact[2]) * n[2];
                double rate = -dot(v_centre, n);
                double l = k[K_K_RADIAL] * depth + k[K_C_RADIAL] * rate;
                load[iw] = depth > 0 ? np_maximum(l, 0.0) : 0.0;
            }
            /* _tyre_wrench */
            double rolling = fabs(vcx);
            double rate = rolling * h_relax;
            double decay = exp(-rate);
            double gain = h * (rate > 1e-9 ? -expm1(-rate) / np_maximum(rate, 1e-300) : 1.0);
            double *d = deflection + 2 * iw;
            d[0] *= decay, d[1] *= decay;
            d[0] += gain * vsx, d[1] += gain * vsy;
            double kappa = d[0] / relax, alpha = atan(d[1] / relax);
            double grip = has_grip ? grid_height(&gripmap, contact[0], contact[1]) : 1.0;
            double fx, fy, fz = load[iw];
            formula(k, r_hx1[j], r_by3[j], r_vy1[j], kappa, alpha, fz, has_grip, grip, &fx, &fy);
            rolling_out[iw] = vcx;
            if (has_grip) grip_out[iw] = grip;
            double fade = (fz > 0 ? 0.5 : 0.0) * (1.0 + cos(PI * np_minimum(rolling / k[K_LOW_SPEED], 1.0)));
            fx -= fade * k[K_DAMP_X] * vsx;
            fy -= fade * k[K_DAMP_Y] * vsy;
            double force[3], lever[3], torque[3];
            for (int q = 0; q < 3; q++) force[q] = fx * forward[q] + fy * left[q];
            for (int q = 0; q < 3; q++) tyre_force[3 * iw + q] = force[q], tyre_contact[3 * iw + q] = contact[q];
            tyre_slip[2 * iw] = kappa, tyre_slip[2 * iw + 1] = alpha;
            if (radial)
                for (int q = 0; q < 3; q++) force[q] = force[q] + fz * n[q];
            const double *xi = xipos + i * row_xipos + 3 * bodies[j];
            for (int q = 0; q < 3; q++) lever[q] = contact[q] - xi[q];
            cross(lever, force, torque);
            for (int q = 0; q < 3; q++) wrench_out[6 * iw + q] = force[q], wrench_out[6 * iw + 3 + q] = torque[q];
        }
    }
    result = Py_None;
    Py_INCREF(result);
done:
    release(&bufs);
    return result;
}

static PyMethodDef methods[] = {
    {"wrench", (PyCFunction)(void (*)(void))wrench, METH_FASTCALL, "The tyre wrenches of one substep (see the file)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, .m_name = "_tyre_kernel", .m_doc = NULL, .m_size = -1, .m_methods = methods,
};

PyMODINIT_FUNC PyInit__tyre_kernel(void) {
    PyObject *m = PyModule_Create(&module);
    if (m && PyModule_AddIntConstant(m, "CONSTS", K_COUNT) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
