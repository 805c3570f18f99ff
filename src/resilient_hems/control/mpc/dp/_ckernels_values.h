/* The kernels of the 2-D DP that store values of the pass's value type: included twice by
   _ckernels.c, with T float (suffix _f32) and double (_f64). Each function is its namesake
   of kernels.py, operation for operation, in the same float types as numba's (see
   _ckernels.c). */

static void S(gather_rows)(const T *vals, int64_t bn, int64_t wn, const int64_t *t_idx,
                           const T *t_wt, int64_t tix, int64_t k, int64_t u, int64_t fr,
                           int64_t r1, int64_t r0n, T *g, int64_t gw)
{
    /* tix: offset of t_idx[k, u, 0] and t_wt[k, u, 0] */
    (void)k; (void)u;
    for (int64_t ii = 0; ii < r1 - fr + 1; ii++) {
        int64_t il = t_idx[tix + fr + ii] - r0n;
        T wt = t_wt[tix + fr + ii];
        const T *lower = vals + bn + il * wn;
        const T *upper = vals + bn + (il + 1) * wn;
        T *gi = g + ii * gw;
        for (int64_t j = 0; j < wn; j++)
            gi[j] = lower[j] + (upper[j] - lower[j]) * wt;
    }
}

static void S(relax)(T *vals, int64_t row0, int64_t wk, int64_t nsub, const T *g, int64_t gw,
                     int64_t whole, double f, int64_t first, int64_t stop, double c)
{
    const T f_ = (T)f, c_ = (T)c;
    int64_t n = stop - first;
    if (n <= 0)
        return;
    for (int64_t ii = 0; ii < nsub; ii++) {
        T *dst = vals + row0 + ii * wk + first;
        const T *src = g + ii * gw + first + whole;
        if (f > 0.0) {
            const T *nxt = src + 1;
            if (c != 0.0) {
                for (int64_t j = 0; j < n; j++) {
                    T v = ((nxt[j] - src[j]) * f_ + src[j]) + c_;
                    T d = dst[j];
                    dst[j] = d < v ? d : v;
                }
            } else {
                for (int64_t j = 0; j < n; j++) {
                    T v = (nxt[j] - src[j]) * f_ + src[j];
                    T d = dst[j];
                    dst[j] = d < v ? d : v;
                }
            }
        } else if (c != 0.0) {
            for (int64_t j = 0; j < n; j++) {
                T v = src[j] + c_;
                T d = dst[j];
                dst[j] = d < v ? d : v;
            }
        } else {
            for (int64_t j = 0; j < n; j++) {
                T v = src[j];
                T d = dst[j];
                dst[j] = d < v ? d : v;
            }
        }
    }
}

static void S(relax_clipped)(T *vals, int64_t row0, int64_t wk, int64_t nsub, const T *g,
                             int64_t gw, int64_t col, const int64_t *clip_jc,
                             const double *clip_c, int64_t n_clips, int64_t j_min,
                             int64_t j_max, int64_t lo_k, double he, const double *par)
{
    double denom = par[ETA_C] * par[UNIT];
    for (int64_t j = j_min; j < j_max + 1; j++) {
        double mc = BIG;
        int found = 0;
        for (int64_t ci = 0; ci < n_clips; ci++) {
            if (clip_jc[ci] <= j && (!found || clip_c[ci] < mc)) {
                mc = clip_c[ci];
                found = 1;
            }
        }
        double gc = (par[E_HI] - (par[E_LO] + he * (double)j)) / denom;
        T q = (T)((par[W_GAM] * gc + par[W_FAST] * maxd(gc - 1.0, 0.0)) + mc);
        for (int64_t ii = 0; ii < nsub; ii++) {
            int64_t o = row0 + ii * wk + (j - lo_k);
            T v = g[ii * gw + col] + q;
            T d = vals[o];
            vals[o] = d < v ? d : v;
        }
    }
}

static void S(landing)(T *vals, int64_t bk, int64_t nr, int64_t wk, int64_t lo_k, double he,
                       double offset, const T *slack, int64_t nts, int64_t k, int64_t r0,
                       const double *par, T *col)
{
    /* slack: (n, nts) */
    const T off = (T)offset;
    for (int64_t j = 0; j < wk; j++)
        col[j] = (T)(-par[W_BAT] * (par[E_LO] + he * (double)(lo_k + j)));
    for (int64_t j = 0; j < wk; j++)
        col[j] = col[j] - off;
    for (int64_t i = 0; i < nr; i++) {
        T *row = vals + bk + i * wk;
        for (int64_t j = 0; j < wk; j++)
            row[j] = row[j] + col[j];
        if (k > 0) {
            T sl = slack[(k - 1) * nts + r0 + i];
            for (int64_t j = 0; j < wk; j++)
                row[j] = row[j] + sl;
        }
    }
}

/* 0, or -1 when out of memory (no Python call: it runs without the GIL) */
static int S(backward_2d)(const int64_t *rows, const int64_t *first_ok, const npy_bool_ *has_u,
                          const int64_t *t_idx, const T *t_wt, int64_t t_s1, int64_t t_s2,
                          const T *slack, int64_t nts, const double *offsets,
                          const int64_t *a_start, const int64_t *a_u, const int64_t *a_us,
                          int64_t n_actions, const double *a_delta, const double *a_cost,
                          double he, int64_t m_e, const int64_t *lo, const int64_t *hi,
                          int64_t n1, const double *par, double snap, const int64_t *base,
                          T *vals, T *g, int64_t gw)
{
    int64_t n = n1 - 1;
    T *col = malloc(sizeof(T) * (size_t)(gw > 0 ? gw : 1));
    int64_t *clip_jc = malloc(sizeof(int64_t) * (size_t)(n_actions + 1));
    double *clip_c = malloc(sizeof(double) * (size_t)(n_actions + 1));
    if (col == NULL || clip_jc == NULL || clip_c == NULL) {
        free(col);
        free(clip_jc);
        free(clip_c);
        return -1;
    }
    int64_t r0 = rows[2 * n], r1 = rows[2 * n + 1];
    int64_t wn = hi[n] - lo[n] + 1;
    for (int64_t o = base[n]; o < base[n + 1]; o++)
        vals[o] = (T)0.0;
    S(landing)(vals, base[n], r1 - r0 + 1, wn, lo[n], he, 0.0, slack, nts, n, r0, par, col);
    for (int64_t k = n - 1; k > -1; k--) {
        r0 = rows[2 * k];
        r1 = rows[2 * k + 1];
        int64_t r0n = rows[2 * (k + 1)];
        int64_t wk = hi[k] - lo[k] + 1;
        wn = hi[k + 1] - lo[k + 1] + 1;
        int64_t bk = base[k], bn = base[k + 1];
        const T big = (T)BIG;
        for (int64_t o = bk; o < bn; o++)
            vals[o] = big;
        int64_t dm = lo[k] - lo[k + 1];
        double reward = par[W_SEC] * (double)(n - k);
        int clip_reaches = hi[k + 1] == m_e;
        for (int64_t u = 0; u < 2; u++) {
            int64_t fr = maxi(r0, first_ok[2 * k + u]);
            if (!has_u[2 * k + u] || fr > r1)
                continue;
            int64_t nsub = r1 - fr + 1;
            int64_t tix = (k * t_s1 + u) * t_s2;
            S(gather_rows)(vals, bn, wn, t_idx, t_wt, tix, k, u, fr, r1, r0n, g, gw);
            int64_t row0 = bk + (fr - r0) * wk;
            int64_t n_clips = 0;
            for (int64_t ai = a_start[k]; ai < a_start[k + 1]; ai++) {
                if (a_u[ai] != u)
                    continue;
                Shift sh = shift(a_delta[ai], he, dm, wk, wn, snap);
                /* the stage's offset O_k is subtracted once, in landing */
                S(relax)(vals, row0, wk, nsub, g, gw, sh.whole, sh.f, sh.first, sh.stop,
                         a_cost[ai]);
                if (sh.s > 0.0 && clip_reaches) {
                    clip_jc[n_clips] = maxi(0, (int64_t)ceil((double)m_e - sh.s - CLIP_EPS));
                    clip_c[n_clips] = -reward * (double)a_us[ai];
                    n_clips++;
                }
            }
            if (n_clips > 0) {
                int64_t jc_min = clip_jc[0];
                for (int64_t ci = 1; ci < n_clips; ci++)
                    jc_min = clip_jc[ci] < jc_min ? clip_jc[ci] : jc_min;
                int64_t j_min = maxi(jc_min, lo[k]);
                if (j_min <= hi[k])
                    S(relax_clipped)(vals, row0, wk, nsub, g, gw, m_e - lo[k + 1], clip_jc,
                                     clip_c, n_clips, j_min, hi[k], lo[k], he, par);
            }
        }
        S(landing)(vals, bk, r1 - r0 + 1, wk, lo[k], he, offsets[k], slack, nts, k, r0, par,
                   col);
    }
    free(col);
    free(clip_jc);
    free(clip_c);
    return 0;
}

static double S(interp_2d)(const T *vals, int64_t base, int64_t n_cols, int64_t i, double wt,
                           double x)
{
    int64_t last = n_cols - 1;
    if (x < -EDGE || x > (double)last + EDGE)
        return BIG;
    int64_t j = mini(maxi((int64_t)floor(x), 0), last - 1);
    double we = mind(maxd(x - (double)j, 0.0), 1.0);
    int64_t o0 = base + i * n_cols + j;
    int64_t o1 = o0 + n_cols;
    double row0 = lerp((double)vals[o0], (double)vals[o0 + 1], we);
    double row1 = lerp((double)vals[o1], (double)vals[o1 + 1], we);
    return lerp(row0, row1, wt);
}

static int S(forward_2d)(double t0, double e0, const double *t_house, const double *tg,
                         int64_t ntg, const int64_t *rows, const int64_t *lo, const int64_t *hi,
                         int64_t n1, double he, const int64_t *base, const T *vals,
                         const int64_t *a_start, const int64_t *a_u, const int64_t *a_us,
                         const npy_bool_ *a_fast, const double *a_net, const double *a_cap,
                         const double *a_cost, const double *idle_net, double normal_cap,
                         const double *par, double *u_fr, double *u_s, npy_bool_ *fast)
{
    int64_t n = n1 - 1;
    int feasible = 1;
    double t_cur = t0, e_cur = e0;
    double unit = par[UNIT], e_lo = par[E_LO], t_lo = par[T_LO];
    for (int64_t k = 0; k < n; k++) {
        int64_t r0n = rows[2 * (k + 1)], r1n = rows[2 * (k + 1) + 1];
        int64_t wn = hi[k + 1] - lo[k + 1] + 1;
        double tn0 = next_temperature(t_cur, 0, t_house[k], par);
        double tn1 = next_temperature(t_cur, 1, t_house[k], par);
        int64_t i0, i1;
        double w0, w1;
        locate_t(tg, ntg, tn0, r0n, r1n, &i0, &w0);
        locate_t(tg, ntg, tn1, r0n, r1n, &i1, &w1);
        int64_t choice = -1;
        int b_flag = 0;
        double b_viol = 0.0, b_cost = 0.0;
        for (int64_t ai = a_start[k]; ai < a_start[k + 1]; ai++) {
            Succ sc = successor(e_cur, a_net[ai], a_cap[ai], a_cost[ai], a_us[ai], k, n, par);
            int on = a_u[ai] == 1;
            double viol = sc.shortfall / unit + maxd(t_lo - TOL_T - (on ? tn1 : tn0), 0.0);
            double x = (sc.e - e_lo) / he - (double)lo[k + 1];
            double cost = sc.cost + S(interp_2d)(vals, base[k + 1], wn, on ? i1 : i0,
                                                 on ? w1 : w0, x);
            int flag = viol > 0.0;
            int better;
            if (choice < 0)
                better = 1;
            else if (flag != b_flag)
                better = b_flag;
            else if (viol != b_viol)
                better = viol < b_viol;
            else
                better = cost < b_cost;
            if (better) {
                choice = ai;
                b_flag = flag;
                b_viol = viol;
                b_cost = cost;
            }
        }
        if (choice < 0) { /* no action passes the step limits on Gamma / discharge */
            feasible = 0;
            e_cur = successor(e_cur, idle_net[k], normal_cap, 0.0, 0, k, n, par).e;
            t_cur = tn0;
            continue;
        }
        feasible = feasible && !b_flag;
        u_fr[k] = (double)a_u[choice];
        u_s[k] = (double)a_us[choice];
        fast[k] = a_fast[choice] ? 1 : 0;
        e_cur = successor(e_cur, a_net[choice], a_cap[choice], a_cost[choice], a_us[choice], k,
                          n, par).e;
        t_cur = a_u[choice] == 1 ? tn1 : tn0;
    }
    return feasible;
}
