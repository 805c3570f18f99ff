/* The DP's kernels (kernels.py) in C: the same entry points, operation for operation in the
   float types numba infers for the passes' calls (passes.py), so that they return the same
   numbers bit for bit (tests/unit/test_dp_aot.py). Built by setuptools as an optional
   extension of the package (setup.py: -O3 -ffp-contract=off, never -ffast-math: numba
   fuses no multiply-adds and keeps IEEE semantics); loaded by passes.compiled without
   numba.

   Types, as numba has them: a value array is float32 or float64 (its arithmetic in that
   type; float(vals[o]) and a double scalar promote to double, a store into it rounds);
   scalar parameters and par are float64; integers are int64 (int * double converts the
   int first); min/max are Python's: max(a, b) = b if b > a else a, left to right;
   math.floor / math.ceil return int64.

   Arguments are read through the buffer protocol (no numpy headers, so no numpy ABI to
   follow): arrays must be C-contiguous, aligned, native-endian, of the dtype and number
   of dimensions the signature names, and writable where the kernel writes. A call whose
   arguments are anything else returns NotImplemented, and the caller runs numba's JIT
   (passes.compiled), as for a signature not built. Each call releases the GIL while it
   computes. */

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

typedef unsigned char npy_bool_;

/* grid.py's constants, and its indices into model_params (checked when the module is
   loaded against grid.py: passes.KERNEL_SPEC) */
#define BIG 1e30
#define TOL_E 1e-9
#define TOL_T 1e-9
#define EDGE 1e-6
#define CLIP_EPS 1e-12
enum { E_LO, E_HI, ETA_C, ETA_D, UNIT, W_BAT, W_GAM, W_FAST, W_SEC, T_LO, FR_A, FR_B, FR_D,
       E_ON, ETA_INV, G_MIN, G_MAX, DIS_LIM, N_PAR };
static const char *const PAR_NAMES[N_PAR] = {
    "E_LO", "E_HI", "ETA_C", "ETA_D", "UNIT", "W_BAT", "W_GAM", "W_FAST", "W_SEC", "T_LO",
    "FR_A", "FR_B", "FR_D", "E_ON", "ETA_INV", "G_MIN", "G_MAX", "DIS_LIM"};

static inline double maxd(double a, double b) { return b > a ? b : a; }
static inline double mind(double a, double b) { return b < a ? b : a; }
static inline int64_t maxi(int64_t a, int64_t b) { return b > a ? b : a; }
static inline int64_t mini(int64_t a, int64_t b) { return b < a ? b : a; }

/* ---- shared steps ------------------------------------------------------------------- */

typedef struct {
    double e, cost, shortfall;
} Succ;

static inline Succ successor(double e, double net, double cap, double cost, int64_t u_s,
                             int64_t k, int64_t n, const double *par)
{
    double eta_c = par[ETA_C], eta_d = par[ETA_D];
    Succ r;
    if (net >= 0.0) {
        double headroom = maxd(par[E_HI] - e, 0.0) / eta_c;
        double charge = maxd(mind(mind(net, headroom), cap), 0.0);
        r.e = e + eta_c * charge - 0.0 / eta_d;
        if (charge < mind(net, cap)) {
            double gamma = charge / par[UNIT];
            cost = (par[W_GAM] * gamma + par[W_FAST] * maxd(gamma - 1.0, 0.0)
                    - par[W_SEC] * (double)(n - k) * (double)u_s);
        }
        r.cost = cost;
        r.shortfall = 0.0;
        return r;
    }
    r.e = e + eta_c * 0.0 - (-net) / eta_d;
    r.cost = cost;
    r.shortfall = maxd(par[E_LO] - TOL_E - r.e, 0.0);
    return r;
}

static inline double next_temperature(double t, int64_t u, double t_house, const double *par)
{
    return par[FR_A] * t + par[FR_B] * (double)u + par[FR_D] * t_house;
}

static inline double lerp(double a, double b, double f)
{
    return f == 1.0 ? b : a + f * (b - a);
}

static double interp_1d(const double *vals, int64_t base, int64_t n_cols, double x)
{
    int64_t last = n_cols - 1;
    if (x < -EDGE || x > (double)last + EDGE || last < 1)
        return BIG;
    int64_t j = mini(maxi((int64_t)floor(x), 0), last - 1);
    double f = mind(maxd(x - (double)j, 0.0), 1.0);
    return lerp(vals[base + j], vals[base + j + 1], f);
}

typedef struct {
    double s, f;
    int64_t whole, first, stop;
} Shift;

static inline Shift shift(double delta, double he, int64_t dm, int64_t wk, int64_t wn,
                          double snap)
{
    Shift r;
    double s = delta / he;
    if (fabs(s - rint(s)) < snap)
        s = rint(s);
    int64_t m = (int64_t)floor(s);
    r.s = s;
    r.f = s - (double)m;
    r.whole = m + dm;
    r.first = maxi(0, -r.whole);
    r.stop = mini(wk, wn - r.whole - (r.f > 0.0 ? 1 : 0));
    return r;
}

static inline void locate_t(const double *tg, int64_t ntg, double t, int64_t r0, int64_t r1,
                            int64_t *i_out, double *w_out)
{
    /* np.searchsorted(tg, t, side="right") as numba has it */
    int64_t min_idx = 0, max_idx = ntg;
    while (min_idx < max_idx) {
        int64_t mid = min_idx + ((max_idx - min_idx) >> 1);
        if (isnan(t) || tg[mid] <= t)
            min_idx = mid + 1;
        else
            max_idx = mid;
    }
    int64_t i = mini(maxi(min_idx - 1, r0), r1 - 1);
    double wt = (t - tg[i]) / (tg[i + 1] - tg[i]);
    *i_out = i - r0;
    *w_out = mind(maxd(wt, 0.0), 1.0);
}

/* ---- the two-dimensional DP ----------------------------------------------------------- */

static void reachable_rows(const int64_t *t_idx, int64_t n, int64_t s1, int64_t nt,
                           const int64_t *first_ok, const npy_bool_ *has_u, int64_t i0,
                           int64_t *rows)
{
    rows[0] = i0;
    rows[1] = i0 + 1;
    for (int64_t k = 0; k < n; k++) {
        int64_t r0 = rows[2 * k], r1 = rows[2 * k + 1];
        int64_t lo_i = nt, hi_i = -1;
        for (int64_t u = 0; u < 2; u++) {
            int64_t fr = maxi(r0, first_ok[2 * k + u]);
            if (fr <= r1 && has_u[2 * k + u]) {
                int64_t at = (k * s1 + u) * nt;
                lo_i = mini(lo_i, t_idx[at + fr]);
                hi_i = maxi(hi_i, t_idx[at + r1] + 1);
            }
        }
        if (hi_i >= 0) {
            rows[2 * (k + 1)] = lo_i;
            rows[2 * (k + 1) + 1] = hi_i;
        } else {
            rows[2 * (k + 1)] = r0;
            rows[2 * (k + 1) + 1] = r1;
        }
    }
}

#define T float
#define S(name) name##_f32
#include "_ckernels_values.h"
#undef T
#undef S
#define T double
#define S(name) name##_f64
#include "_ckernels_values.h"
#undef T
#undef S

/* ---- the refinement (one-dimensional, float64) ---------------------------------------- */

/* 1 or 0 (a stage without actions), -1 when out of memory */
static int backward_1d(const int64_t *a_start, const int64_t *a_u, const int64_t *a_us,
                       const double *a_delta, const double *a_cost, const int64_t *plan_u_fr,
                       const int64_t *lo, const int64_t *hi, int64_t n1, double he,
                       int64_t cells, const double *par, double snap, const int64_t *base,
                       double *vals)
{
    int64_t n = n1 - 1;
    double e_lo = par[E_LO], e_hi = par[E_HI];
    double w_bat = par[W_BAT], denom = par[ETA_C] * par[UNIT];
    int64_t width = hi[0] - lo[0];
    for (int64_t i = 1; i < n1; i++)
        width = maxi(width, hi[i] - lo[i]);
    width += 1;
    /* V_{k+1} and its differences, as numpy's */
    double *vn = malloc(sizeof(double) * (size_t)(width > 0 ? width : 1));
    double *dvn = malloc(sizeof(double) * (size_t)(width > 0 ? width : 1));
    if (vn == NULL || dvn == NULL) {
        free(vn);
        free(dvn);
        return -1;
    }
    int ok = 1;
    for (int64_t o = base[n]; o < base[n + 1]; o++)
        vals[o] = 0.0;
    for (int64_t k = n - 1; k > -1; k--) {
        int64_t bk = base[k], bn = base[k + 1];
        int64_t wk = hi[k] - lo[k] + 1, wn = hi[k + 1] - lo[k + 1] + 1;
        int64_t dm = lo[k] - lo[k + 1];
        memcpy(vn, vals + bn, sizeof(double) * (size_t)(wn > 0 ? wn : 0));
        for (int64_t j = 0; j < wn - 1; j++)
            dvn[j] = vn[j + 1] - vn[j];
        double *best = vals + bk;
        for (int64_t j = 0; j < wk; j++)
            best[j] = BIG;
        int top = hi[k + 1] == cells;
        int64_t n_used = 0;
        for (int64_t ai = a_start[k]; ai < a_start[k + 1]; ai++) {
            if (a_u[ai] != plan_u_fr[k])
                continue;
            n_used++;
            Shift sh = shift(a_delta[ai], he, dm, wk, wn, snap);
            double c = a_cost[ai] - w_bat * a_delta[ai];
            int64_t m = sh.stop - sh.first;
            double *dst = best + sh.first;
            const double *src = vn + sh.first + sh.whole, *dsrc = dvn + sh.first + sh.whole;
            if (sh.f > 0.0) {
                double f = sh.f;
                for (int64_t j = 0; j < m; j++) {
                    double v = (dsrc[j] * f + src[j]) + c;
                    double d = dst[j];
                    dst[j] = d < v ? d : v;
                }
            } else {
                for (int64_t j = 0; j < m; j++) {
                    double v = src[j] + c;
                    double d = dst[j];
                    dst[j] = d < v ? d : v;
                }
            }
            if (sh.s > 0.0 && top) { /* clipped charges land on e_hi */
                int64_t jc = maxi((int64_t)ceil((double)cells - sh.s - CLIP_EPS), lo[k]);
                double tail = vn[cells - lo[k + 1]]
                              - par[W_SEC] * (double)(n - k) * (double)a_us[ai];
                for (int64_t j = jc; j < hi[k] + 1; j++) {
                    double node = e_lo + he * (double)j;
                    double gc = (e_hi - node) / denom;
                    double q = (par[W_GAM] * gc + par[W_FAST] * maxd(gc - 1.0, 0.0)
                                - w_bat * (e_hi - node)) + tail;
                    double d = best[j - lo[k]];
                    best[j - lo[k]] = d < q ? d : q;
                }
            }
        }
        if (n_used == 0) {
            ok = 0;
            break;
        }
        for (int64_t j = 0; j < wk; j++)
            best[j] = best[j] - w_bat * (e_lo + he * (double)(lo[k] + j));
    }
    free(vn);
    free(dvn);
    return ok;
}

static int forward_1d(double e0, const int64_t *a_start, const int64_t *a_u, const int64_t *a_us,
                      const npy_bool_ *a_fast, const double *a_net, const double *a_cap,
                      const double *a_cost, const int64_t *plan_u_fr, const int64_t *lo,
                      const int64_t *hi, int64_t n1, double he, const int64_t *base,
                      const double *vals, const double *par, double *u_s, npy_bool_ *fast)
{
    int64_t n = n1 - 1;
    double e_cur = e0;
    for (int64_t k = 0; k < n; k++) {
        int64_t wn = hi[k + 1] - lo[k + 1] + 1;
        double best = BIG, e_next = e_cur;
        int64_t choice = -1;
        for (int64_t ai = a_start[k]; ai < a_start[k + 1]; ai++) {
            if (a_u[ai] != plan_u_fr[k])
                continue;
            Succ sc = successor(e_cur, a_net[ai], a_cap[ai], a_cost[ai], a_us[ai], k, n, par);
            if (sc.shortfall > 0.0)
                continue;
            double total = sc.cost - par[W_BAT] * sc.e
                           + interp_1d(vals, base[k + 1], wn, (sc.e - par[E_LO]) / he
                                       - (double)lo[k + 1]);
            if (total < best) {
                best = total;
                choice = ai;
                e_next = sc.e;
            }
        }
        if (choice < 0 || best >= BIG / 2)
            return 0;
        u_s[k] = (double)a_us[choice];
        fast[k] = a_fast[choice] ? 1 : 0;
        e_cur = e_next;
    }
    return 1;
}

/* ---- a plan's roll-out ------------------------------------------------------------------ */

static void rollout(double t0, double e0, int64_t n, const double *u_fr, const double *u_s,
                    const npy_bool_ *fast, const double *pv, const double *t_house,
                    const double *secondary, const double *par, double *gamma, double *t_out,
                    double *e_out, npy_bool_ *ok)
{
    double unit = par[UNIT], eta_c = par[ETA_C], eta_d = par[ETA_D];
    double t_prev = t0, e_prev = e0;
    for (int64_t k = 0; k < n; k++) {
        double load = u_fr[k] * par[E_ON] + u_s[k] * secondary[k];
        double net = pv[k] - load / par[ETA_INV];
        double cap = (fast[k] ? par[G_MAX] : mind(1.0, par[G_MAX])) * unit;
        int okk;
        if (net >= 0.0) {
            double headroom = maxd(par[E_HI] - e_prev, 0.0) / eta_c;
            double charge = maxd(mind(mind(net, headroom), cap), 0.0);
            e_prev = e_prev + eta_c * charge - 0.0 / eta_d;
            gamma[k] = charge / unit;
            okk = 1;
        } else {
            e_prev = e_prev + eta_c * 0.0 - (-net) / eta_d;
            gamma[k] = net / unit;
            okk = (e_prev >= par[E_LO] - 1e-9 && gamma[k] >= par[G_MIN] - 1e-12
                   && -net <= par[DIS_LIM] + 1e-9);
        }
        t_prev = par[FR_A] * t_prev + par[FR_B] * u_fr[k] + par[FR_D] * t_house[k];
        okk = okk && t_prev >= par[T_LO] - 1e-9;
        ok[k] = (npy_bool_)okk;
        t_out[k] = t_prev;
        e_out[k] = e_prev;
    }
}

/* ---- arguments -------------------------------------------------------------------------- */

enum { F64, F32, I64, BOOL };

typedef struct {
    Py_buffer b[24];
    int held;
    int mismatch; /* an argument of another type: NotImplemented */
} Args;

static void release(Args *a)
{
    for (int i = 0; i < a->held; i++)
        PyBuffer_Release(&a->b[i]);
    a->held = 0;
}

static int format_is(const Py_buffer *b, int kind)
{
    const char *f = b->format;
    if (f == NULL)
        return 0;
    if (*f == '@' || *f == '=')
        f++;
    if (f[0] == '\0' || f[1] != '\0')
        return 0;
    switch (kind) {
    case F64: return f[0] == 'd' && b->itemsize == 8;
    case F32: return f[0] == 'f' && b->itemsize == 4;
    case I64: return (f[0] == 'l' || f[0] == 'q') && b->itemsize == 8;
    default: return f[0] == '?' && b->itemsize == 1;
    }
}

/* The data of array argument o, or NULL (a->mismatch set; any Python error cleared). */
static void *array(Args *a, PyObject *o, int kind, int ndim, int writable, Py_ssize_t **shape)
{
    if (a->mismatch)
        return NULL;
    Py_buffer *b = &a->b[a->held];
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(o, b, flags) != 0) {
        PyErr_Clear();
        a->mismatch = 1;
        return NULL;
    }
    a->held++;
    if (b->ndim != ndim || !format_is(b, kind) || ((uintptr_t)b->buf % (uintptr_t)b->itemsize)) {
        a->mismatch = 1;
        return NULL;
    }
    if (shape != NULL)
        *shape = b->shape;
    return b->buf;
}

/* array() of shape (., 2), as the kernels index it */
static void *pairs(Args *a, PyObject *o, int kind, int writable)
{
    Py_ssize_t *shape;
    void *p = array(a, o, kind, 2, writable, &shape);
    if (p != NULL && shape[1] != 2) {
        a->mismatch = 1;
        return NULL;
    }
    return p;
}

static double scalar_f64(Args *a, PyObject *o)
{
    if (a->mismatch || !PyFloat_Check(o)) {
        a->mismatch = 1;
        return 0.0;
    }
    return PyFloat_AS_DOUBLE(o);
}

static int64_t scalar_i64(Args *a, PyObject *o)
{
    if (a->mismatch || !PyLong_Check(o) || PyBool_Check(o)) {
        a->mismatch = 1;
        return 0;
    }
    int overflow = 0;
    long long v = PyLong_AsLongLongAndOverflow(o, &overflow);
    if (overflow || (v == -1 && PyErr_Occurred())) {
        PyErr_Clear();
        a->mismatch = 1;
        return 0;
    }
    return (int64_t)v;
}

/* F32 or F64: the value type of the pass, from its value array; -1 for another */
static int value_type(PyObject *vals)
{
    Py_buffer probe;
    if (PyObject_GetBuffer(vals, &probe, PyBUF_FORMAT | PyBUF_ND) != 0) {
        PyErr_Clear();
        return -1;
    }
    int vt = format_is(&probe, F32) ? F32 : format_is(&probe, F64) ? F64 : -1;
    PyBuffer_Release(&probe);
    return vt;
}

/* a call with arguments of other types: the buffers held so far released, NotImplemented */
static PyObject *not_matched(Args *a)
{
    release(a);
    Py_RETURN_NOTIMPLEMENTED;
}

static int check_nargs(Py_ssize_t nargs, Py_ssize_t want, const char *name)
{
    if (nargs == want)
        return 1;
    PyErr_Format(PyExc_TypeError, "%s takes %zd arguments (%zd given)", name, want, nargs);
    return 0;
}

/* ---- entry points ----------------------------------------------------------------------- */

static PyObject *np_empty; /* numpy.empty, for the one kernel that returns an array */

static PyObject *py_reachable_rows(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (!check_nargs(nargs, 4, "reachable_rows"))
        return NULL;
    Args a = {.held = 0, .mismatch = 0};
    Py_ssize_t *ts, *rs;
    const int64_t *t_idx = array(&a, args[0], I64, 3, 0, &ts);
    const int64_t *first_ok = pairs(&a, args[1], I64, 0);
    const npy_bool_ *has_u = pairs(&a, args[2], BOOL, 0);
    int64_t i0 = scalar_i64(&a, args[3]);
    if (a.mismatch)
        return not_matched(&a);
    PyObject *out = PyObject_CallFunction(np_empty, "(nn)s", ts[0] + 1, (Py_ssize_t)2, "int64");
    int64_t *rows = out == NULL ? NULL : array(&a, out, I64, 2, 1, &rs);
    if (rows == NULL || rs[0] != ts[0] + 1) {
        release(&a);
        if (out != NULL && !PyErr_Occurred())
            PyErr_SetString(PyExc_RuntimeError, "numpy.empty gave no int64 (n + 1, 2) array");
        Py_XDECREF(out);
        return NULL;
    }
    Py_BEGIN_ALLOW_THREADS
    reachable_rows(t_idx, ts[0], ts[1], ts[2], first_ok, has_u, i0, rows);
    Py_END_ALLOW_THREADS
    release(&a);
    return out;
}

static PyObject *py_backward_2d(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (!check_nargs(nargs, 21, "backward_2d"))
        return NULL;
    Args a = {.held = 0, .mismatch = 0};
    int vt = value_type(args[19]);
    if (vt < 0)
        Py_RETURN_NOTIMPLEMENTED;
    Py_ssize_t *ts, *ss, *as, *ls, *gs;
    const int64_t *rows = pairs(&a, args[0], I64, 0);
    const int64_t *first_ok = pairs(&a, args[1], I64, 0);
    const npy_bool_ *has_u = pairs(&a, args[2], BOOL, 0);
    const int64_t *t_idx = array(&a, args[3], I64, 3, 0, &ts);
    Py_ssize_t *ws;
    const void *t_wt = array(&a, args[4], vt, 3, 0, &ws);
    if (t_wt != NULL && memcmp(ws, ts, 3 * sizeof(Py_ssize_t)) != 0)
        a.mismatch = 1;
    const void *slack = array(&a, args[5], vt, 2, 0, &ss);
    const double *offsets = array(&a, args[6], F64, 1, 0, NULL);
    const int64_t *a_start = array(&a, args[7], I64, 1, 0, NULL);
    const int64_t *a_u = array(&a, args[8], I64, 1, 0, &as);
    const int64_t *a_us = array(&a, args[9], I64, 1, 0, NULL);
    const double *a_delta = array(&a, args[10], F64, 1, 0, NULL);
    const double *a_cost = array(&a, args[11], F64, 1, 0, NULL);
    double he = scalar_f64(&a, args[12]);
    int64_t m_e = scalar_i64(&a, args[13]);
    const int64_t *lo = array(&a, args[14], I64, 1, 0, &ls);
    const int64_t *hi = array(&a, args[15], I64, 1, 0, NULL);
    const double *par = array(&a, args[16], F64, 1, 0, NULL);
    double snap = scalar_f64(&a, args[17]);
    const int64_t *base = array(&a, args[18], I64, 1, 0, NULL);
    void *vals = array(&a, args[19], vt, 1, 1, NULL);
    void *g = array(&a, args[20], vt, 2, 1, &gs);
    if (a.mismatch)
        return not_matched(&a);
    int rc;
    Py_BEGIN_ALLOW_THREADS
    if (vt == F32)
        rc = backward_2d_f32(rows, first_ok, has_u, t_idx, t_wt, ts[1], ts[2], slack, ss[1],
                             offsets, a_start, a_u, a_us, as[0], a_delta, a_cost, he, m_e, lo,
                             hi, ls[0], par, snap, base, vals, g, gs[1]);
    else
        rc = backward_2d_f64(rows, first_ok, has_u, t_idx, t_wt, ts[1], ts[2], slack, ss[1],
                             offsets, a_start, a_u, a_us, as[0], a_delta, a_cost, he, m_e, lo,
                             hi, ls[0], par, snap, base, vals, g, gs[1]);
    Py_END_ALLOW_THREADS
    release(&a);
    if (rc < 0)
        return PyErr_NoMemory();
    Py_RETURN_NONE;
}

static PyObject *py_forward_2d(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (!check_nargs(nargs, 23, "forward_2d"))
        return NULL;
    Args a = {.held = 0, .mismatch = 0};
    int vt = value_type(args[9]);
    if (vt < 0)
        Py_RETURN_NOTIMPLEMENTED;
    Py_ssize_t *tgs, *ls;
    double t0 = scalar_f64(&a, args[0]);
    double e0 = scalar_f64(&a, args[1]);
    const double *t_house = array(&a, args[2], F64, 1, 0, NULL);
    const double *tg = array(&a, args[3], F64, 1, 0, &tgs);
    const int64_t *rows = pairs(&a, args[4], I64, 0);
    const int64_t *lo = array(&a, args[5], I64, 1, 0, &ls);
    const int64_t *hi = array(&a, args[6], I64, 1, 0, NULL);
    double he = scalar_f64(&a, args[7]);
    const int64_t *base = array(&a, args[8], I64, 1, 0, NULL);
    const void *vals = array(&a, args[9], vt, 1, 0, NULL);
    const int64_t *a_start = array(&a, args[10], I64, 1, 0, NULL);
    const int64_t *a_u = array(&a, args[11], I64, 1, 0, NULL);
    const int64_t *a_us = array(&a, args[12], I64, 1, 0, NULL);
    const npy_bool_ *a_fast = array(&a, args[13], BOOL, 1, 0, NULL);
    const double *a_net = array(&a, args[14], F64, 1, 0, NULL);
    const double *a_cap = array(&a, args[15], F64, 1, 0, NULL);
    const double *a_cost = array(&a, args[16], F64, 1, 0, NULL);
    const double *idle_net = array(&a, args[17], F64, 1, 0, NULL);
    double normal_cap = scalar_f64(&a, args[18]);
    const double *par = array(&a, args[19], F64, 1, 0, NULL);
    double *u_fr = array(&a, args[20], F64, 1, 1, NULL);
    double *u_s = array(&a, args[21], F64, 1, 1, NULL);
    npy_bool_ *fast = array(&a, args[22], BOOL, 1, 1, NULL);
    if (a.mismatch)
        return not_matched(&a);
    int feasible;
    Py_BEGIN_ALLOW_THREADS
    if (vt == F32)
        feasible = forward_2d_f32(t0, e0, t_house, tg, tgs[0], rows, lo, hi, ls[0], he, base,
                                  vals, a_start, a_u, a_us, a_fast, a_net, a_cap, a_cost,
                                  idle_net, normal_cap, par, u_fr, u_s, fast);
    else
        feasible = forward_2d_f64(t0, e0, t_house, tg, tgs[0], rows, lo, hi, ls[0], he, base,
                                  vals, a_start, a_u, a_us, a_fast, a_net, a_cap, a_cost,
                                  idle_net, normal_cap, par, u_fr, u_s, fast);
    Py_END_ALLOW_THREADS
    release(&a);
    return PyBool_FromLong(feasible);
}

static PyObject *py_backward_1d(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (!check_nargs(nargs, 14, "backward_1d"))
        return NULL;
    Args a = {.held = 0, .mismatch = 0};
    Py_ssize_t *ls;
    const int64_t *a_start = array(&a, args[0], I64, 1, 0, NULL);
    const int64_t *a_u = array(&a, args[1], I64, 1, 0, NULL);
    const int64_t *a_us = array(&a, args[2], I64, 1, 0, NULL);
    const double *a_delta = array(&a, args[3], F64, 1, 0, NULL);
    const double *a_cost = array(&a, args[4], F64, 1, 0, NULL);
    const int64_t *plan_u_fr = array(&a, args[5], I64, 1, 0, NULL);
    const int64_t *lo = array(&a, args[6], I64, 1, 0, &ls);
    const int64_t *hi = array(&a, args[7], I64, 1, 0, NULL);
    double he = scalar_f64(&a, args[8]);
    int64_t cells = scalar_i64(&a, args[9]);
    const double *par = array(&a, args[10], F64, 1, 0, NULL);
    double snap = scalar_f64(&a, args[11]);
    const int64_t *base = array(&a, args[12], I64, 1, 0, NULL);
    double *vals = array(&a, args[13], F64, 1, 1, NULL);
    if (a.mismatch)
        return not_matched(&a);
    int rc;
    Py_BEGIN_ALLOW_THREADS
    rc = backward_1d(a_start, a_u, a_us, a_delta, a_cost, plan_u_fr, lo, hi, ls[0], he, cells,
                     par, snap, base, vals);
    Py_END_ALLOW_THREADS
    release(&a);
    if (rc < 0)
        return PyErr_NoMemory();
    return PyBool_FromLong(rc);
}

static PyObject *py_forward_1d(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (!check_nargs(nargs, 17, "forward_1d"))
        return NULL;
    Args a = {.held = 0, .mismatch = 0};
    Py_ssize_t *ls;
    double e0 = scalar_f64(&a, args[0]);
    const int64_t *a_start = array(&a, args[1], I64, 1, 0, NULL);
    const int64_t *a_u = array(&a, args[2], I64, 1, 0, NULL);
    const int64_t *a_us = array(&a, args[3], I64, 1, 0, NULL);
    const npy_bool_ *a_fast = array(&a, args[4], BOOL, 1, 0, NULL);
    const double *a_net = array(&a, args[5], F64, 1, 0, NULL);
    const double *a_cap = array(&a, args[6], F64, 1, 0, NULL);
    const double *a_cost = array(&a, args[7], F64, 1, 0, NULL);
    const int64_t *plan_u_fr = array(&a, args[8], I64, 1, 0, NULL);
    const int64_t *lo = array(&a, args[9], I64, 1, 0, &ls);
    const int64_t *hi = array(&a, args[10], I64, 1, 0, NULL);
    double he = scalar_f64(&a, args[11]);
    const int64_t *base = array(&a, args[12], I64, 1, 0, NULL);
    const double *vals = array(&a, args[13], F64, 1, 0, NULL);
    const double *par = array(&a, args[14], F64, 1, 0, NULL);
    double *u_s = array(&a, args[15], F64, 1, 1, NULL);
    npy_bool_ *fast = array(&a, args[16], BOOL, 1, 1, NULL);
    if (a.mismatch)
        return not_matched(&a);
    int rc;
    Py_BEGIN_ALLOW_THREADS
    rc = forward_1d(e0, a_start, a_u, a_us, a_fast, a_net, a_cap, a_cost, plan_u_fr, lo, hi,
                    ls[0], he, base, vals, par, u_s, fast);
    Py_END_ALLOW_THREADS
    release(&a);
    return PyBool_FromLong(rc);
}

static PyObject *py_rollout(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (!check_nargs(nargs, 13, "rollout"))
        return NULL;
    Args a = {.held = 0, .mismatch = 0};
    Py_ssize_t *us;
    double t0 = scalar_f64(&a, args[0]);
    double e0 = scalar_f64(&a, args[1]);
    const double *u_fr = array(&a, args[2], F64, 1, 0, &us);
    const double *u_s = array(&a, args[3], F64, 1, 0, NULL);
    const npy_bool_ *fast = array(&a, args[4], BOOL, 1, 0, NULL);
    const double *pv = array(&a, args[5], F64, 1, 0, NULL);
    const double *t_house = array(&a, args[6], F64, 1, 0, NULL);
    const double *secondary = array(&a, args[7], F64, 1, 0, NULL);
    const double *par = array(&a, args[8], F64, 1, 0, NULL);
    double *gamma = array(&a, args[9], F64, 1, 1, NULL);
    double *t_out = array(&a, args[10], F64, 1, 1, NULL);
    double *e_out = array(&a, args[11], F64, 1, 1, NULL);
    npy_bool_ *ok = array(&a, args[12], BOOL, 1, 1, NULL);
    if (a.mismatch)
        return not_matched(&a);
    Py_BEGIN_ALLOW_THREADS
    rollout(t0, e0, us[0], u_fr, u_s, fast, pv, t_house, secondary, par, gamma, t_out, e_out,
            ok);
    Py_END_ALLOW_THREADS
    release(&a);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"reachable_rows", (PyCFunction)(void (*)(void))py_reachable_rows, METH_FASTCALL,
      "kernels.reachable_rows"},
    {"backward_2d", (PyCFunction)(void (*)(void))py_backward_2d, METH_FASTCALL,
     "kernels.backward_2d"},
    {"forward_2d", (PyCFunction)(void (*)(void))py_forward_2d, METH_FASTCALL,
     "kernels.forward_2d"},
    {"backward_1d", (PyCFunction)(void (*)(void))py_backward_1d, METH_FASTCALL,
     "kernels.backward_1d"},
    {"forward_1d", (PyCFunction)(void (*)(void))py_forward_1d, METH_FASTCALL,
     "kernels.forward_1d"},
    {"rollout", (PyCFunction)(void (*)(void))py_rollout, METH_FASTCALL, "kernels.rollout"},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_ckernels",
    "The DP's kernels in C (see _ckernels.c); each returns NotImplemented for arguments of "
    "other types than the passes'.",
    -1, methods, NULL, NULL, NULL, NULL};

#ifndef SOURCE_SHA256
#define SOURCE_SHA256 ""
#endif

PyMODINIT_FUNC PyInit__ckernels(void)
{
    if (np_empty == NULL) {
        PyObject *np = PyImport_ImportModule("numpy");
        if (np == NULL)
            return NULL;
        np_empty = PyObject_GetAttrString(np, "empty");
        Py_DECREF(np);
        if (np_empty == NULL)
            return NULL;
    }
    PyObject *m = PyModule_Create(&module);
    if (m == NULL)
        return NULL;
    PyObject *par = PyDict_New();
    PyObject *consts = Py_BuildValue("{s:d,s:d,s:d,s:d,s:d}", "BIG", BIG, "TOL_E", TOL_E,
                                     "TOL_T", TOL_T, "EDGE", EDGE, "CLIP_EPS", CLIP_EPS);
    if (par == NULL || consts == NULL)
        goto fail;
    for (int i = 0; i < N_PAR; i++) {
        PyObject *v = PyLong_FromLong(i);
        if (v == NULL || PyDict_SetItemString(par, PAR_NAMES[i], v) < 0) {
            Py_XDECREF(v);
            goto fail;
        }
        Py_DECREF(v);
    }
    if (PyModule_AddObject(m, "PAR_INDEX", par) < 0)
        goto fail;
    par = NULL;
    if (PyModule_AddObject(m, "CONSTANTS", consts) < 0)
        goto fail;
    consts = NULL;
    if (PyModule_AddStringConstant(m, "SOURCE_SHA256", SOURCE_SHA256) < 0)
        goto fail;
    return m;
fail:
    Py_XDECREF(par);
    Py_XDECREF(consts);
    Py_DECREF(m);
    return NULL;
}
