/* The C twin of sandbox/world/forces/magnetic.py (its plain-float form,
 * sandbox/magnetics/fastfield.py, operation for operation): included by sandbox/world/kernel.c,
 * which declares fm_world and fm_table. */

/* fastfield.langevin: L(x) = coth x - 1/x and L'(x), x >= 0 */
static void fm_langevin(double x, double *lx, double *dl)
{
    if (x < 0.1) {
        double x2 = x * x;
        *lx = x * (1.0 / 3.0 - x2 * (1.0 / 45.0 - x2 * (2.0 / 945.0 - x2 * (1.0 / 4725.0
                                                                       - x2 * (2.0 / 93555.0)))));
        *dl = 1.0 / 3.0 - x2 * (3.0 / 45.0 - x2 * (10.0 / 945.0 - x2 * (7.0 / 4725.0
                                                                       - x2 * (18.0 / 93555.0))));
        return;
    }
    double ct = 1.0 / tanh(x);
    double ix = 1.0 / x;
    *lx = ct - ix;
    *dl = ix * ix - (ct * ct - 1.0);
}

#define FM_NEWTON_MAX 60 /* fastfield.NEWTON_MAX */

/* fastfield.seen_at: the index i < n with xs[i] == x, -1 if none (or x == 0, so that equal
 * means the same bits: only +0.0 and -0.0 are equal with other bits; NaN equals nothing). */
static int fm_seen_at(const double *xs, int n, double x)
{
    if (x == 0.0)
        return -1;
    for (int i = 0; i < n; i++)
        if (xs[i] == x)
            return i;
    return -1;
}

/* fastfield.langevin_chi of n fields b[0..n-1] (T) into out: secant susceptibility
 * mu0 |M| / |B0| of a Langevin sphere, each solved alone, operation for operation.
 * Newton's method with a 1e-15 relative stop that the rounding of L(x) often cannot reach:
 * then the iterates wander over a few doubles until one repeats. The step x -> x - dx is a
 * function of x alone, so from a repeat (the next iterate equal to iterate j, no stop so far)
 * the iterates and their dx cycle with period p = k + 1 - j, no later stop can come, and the
 * 60th iterate is x_{j + (60 - j) mod p}: taken from the cycle instead of run to (issue 25:
 * 9 % of setup1's steps ran all 60 iterations, a tanh each). Repeats are looked for once the
 * step is down at the last bits (|dx| <= 1e-12 x; a repeat missed only costs iterations). The
 * final L(x) of an iterate already evaluated is reused. The same bits as running all
 * iterations (tests/magnetics/test_langevin_newton.py).
 *
 * Up to FM_LANES solves go through their iterations side by side (iteration k of each in
 * turn, a solve dropping out when it stops): each is a chain of dependent tanh calls and
 * divisions, so the processor overlaps the independent chains (issue 25: two marbles' two
 * solves in 0.6 of the time of one after the other). Each solve's own operations are the
 * same, in the same order: the same bits as one at a time. */
#define FM_LANES 4
static inline __attribute__((always_inline)) void fm_langevin_chis(
    const double *b, int n, const double *chi0, const double *sat_t, const double *demag_c,
    double *out)
{
    for (int g = 0; g < n; g += FM_LANES) {
        int m = n - g < FM_LANES ? n - g : FM_LANES;
        double h[FM_LANES], x[FM_LANES], lin[FM_LANES], c0[FM_LANES], dc[FM_LANES];
        double xs[FM_LANES][FM_NEWTON_MAX], ls[FM_LANES][FM_NEWTON_MAX]; /* iterate k, its L */
        int at[FM_LANES];            /* an evaluated iterate that is the last one, or -1 */
        unsigned live = 0, todo;     /* bit q: solve q iterates (h > 0); has not stopped */
        for (int q = 0; q < m; q++) {
            c0[q] = chi0[g + q];
            dc[q] = demag_c[g + q];
            h[q] = 3.0 * c0[q] * b[g + q] / sat_t[g + q];
            lin[q] = 1.0 + dc[q] / 3.0;
            at[q] = -1;
            if (h[q] <= 0.0) {
                out[g + q] = c0[q] / lin[q];
            } else {
                x[q] = h[q] / lin[q];
                live |= 1u << q;
            }
        }
        todo = live;
        for (int k = 0; todo && k < FM_NEWTON_MAX; k++) {
            for (int q = 0; q < m; q++) {
                if (!(todo >> q & 1u))
                    continue;
                double lx, dl, xq = x[q];
                fm_langevin(xq, &lx, &dl);
                xs[q][k] = xq;
                ls[q][k] = lx;
                double dx = (xq + dc[q] * lx - h[q]) / (1.0 + dc[q] * dl);
                double xn = xq - dx;
                if (!(dx > 1e-15 * xn) && !(dx < -1e-15 * xn)) {
                    if (xn == xq && xq != 0.0)
                        at[q] = k;
                    x[q] = xn;
                    todo &= ~(1u << q);
                    continue;
                }
                int j = dx > 1e-12 * xn || dx < -1e-12 * xn ? -1 : fm_seen_at(xs[q], k + 1, xn);
                x[q] = xn;
                if (j >= 0) {
                    at[q] = j + (FM_NEWTON_MAX - j) % (k + 1 - j);
                    todo &= ~(1u << q);
                }
            }
        }
        for (int q = 0; q < m; q++) {
            if (!(live >> q & 1u))
                continue;
            double lx, dl;
            if (at[q] >= 0)
                lx = ls[q][at[q]];
            else
                fm_langevin(x[q], &lx, &dl);
            out[g + q] = 3.0 * c0[q] * lx / h[q];
        }
    }
}

/* The same, for the tests (tests/magnetics/test_langevin_newton.py): C against Python. */
void fm_susceptibilities(const double *b, int n, double chi0, double sat_t, double demag_c,
                         double *out)
{
    double c0[n], st[n], dc[n];
    for (int a = 0; a < n; a++) {
        c0[a] = chi0;
        st[a] = sat_t;
        dc[a] = demag_c;
    }
    fm_langevin_chis(b, n, c0, st, dc, out);
}

/* fastfield.lagrange4 */
static void fm_lag4(double t, double *a)
{
    double tm1 = t - 1.0;
    double tm2 = t - 2.0;
    double tp1 = t + 1.0;
    a[0] = -t * tm1 * tm2 / 6.0;
    a[1] = tp1 * tm1 * tm2 / 2.0;
    a[2] = -tp1 * t * tm2 / 2.0;
    a[3] = tp1 * t * tm1 / 6.0;
}

/* fastfield._cell */
static int fm_cell(double f, int n, double *t)
{
    double fi = floor(f);
    if (fi < 1.0)
        fi = 1.0;
    else if (fi > n - 3.0)
        fi = n - 3.0;
    *t = f - fi;
    return (int)fi;
}

/* fastfield.clenshaw */
static double fm_cheb(const double *c, int n, double t)
{
    double b1 = 0.0, b2 = 0.0;
    for (int k = n - 1; k > 0; k--) {
        double b0 = 2.0 * t * b1 - b2 + c[k];
        b2 = b1;
        b1 = b0;
    }
    return t * b1 - b2 + c[0];
}

/* fastfield._cylinder: field b and Jacobian j (j00, j01, j02, j11, j12, j22) of one tabulated
 * cylinder turned by (c, s) about x and tilted by (tc, ts) about its y' (the frame
 * R_x(theta) R_y(tau)), at the offset (dx, dy, dz) from its centre; FM_AT_MAGNET on its axis
 * through the centre. Untilted (ts == 0) the tilt's operations are skipped. */
static int fm_cylinder(const fm_table *tab, double c, double s, double tc, double ts,
                       double dx, double dy, double dz, double *b, double *j)
{
    double xl = dx;
    double yl = c * dy + s * dz;
    double zl = -s * dy + c * dz;
    int tilted = ts != 0.0;
    if (tilted) {
        double xt = tc * xl - ts * zl;
        zl = ts * xl + tc * zl;
        xl = xt;
    }
    double rho = sqrt(xl * xl + yl * yl);
    if (rho < 1e-6)
        return FM_AT_MAGNET;
    double t, q;
    int i = fm_cell((log(rho) - tab->u0) / tab->du, tab->nu, &t);
    int jj = fm_cell((zl / rho - tab->w0) / tab->dw, tab->nw, &q);
    double a[4], bw[4];
    fm_lag4(t, a);
    fm_lag4(q, bw);
    double br = 0.0, bzl = 0.0, bzr = 0.0, bzz = 0.0;
    int nw = tab->nw;
    const double *v = tab->v;
    for (int m = 0; m < 4; m++) {
        int row = ((i - 1 + m) * nw + (jj - 1)) * 4;
        double am = a[m];
        for (int n = 0; n < 4; n++) {
            double wt = am * bw[n];
            int k = row + 4 * n;
            br += wt * v[k];
            bzl += wt * v[k + 1];
            bzr += wt * v[k + 2];
            bzz += wt * v[k + 3];
        }
    }
    double pol = tab->pol;
    br = br * pol;
    bzl = bzl * pol;
    bzr = bzr * pol;
    bzz = bzz * pol;
    double ex = xl / rho;
    double ey = yl / rho;
    double bro = br / rho;
    double brr = -bro - bzz;
    double bxl = br * ex;
    double byl = br * ey;
    double lxx = brr * ex * ex + bro * ey * ey;
    double lyy = brr * ey * ey + bro * ex * ex;
    double lxy = (brr - bro) * ex * ey;
    double lxz = bzr * ex;
    double lyz = bzr * ey;
    double lzz = bzz;
    if (tilted) { /* back through the tilt: B'' = R_y B', J'' = R_y J' R_y^T */
        double bxt = tc * bxl + ts * bzl;
        bzl = -ts * bxl + tc * bzl;
        bxl = bxt;
        double tcs = tc * ts;
        double tcc = tc * tc;
        double tss = ts * ts;
        double kxx = tcc * lxx + 2.0 * tcs * lxz + tss * lzz;
        double kxz = -tcs * lxx + (tcc - tss) * lxz + tcs * lzz;
        double kzz = tss * lxx - 2.0 * tcs * lxz + tcc * lzz;
        double kxy = tc * lxy + ts * lyz;
        lyz = -ts * lxy + tc * lyz;
        lxx = kxx;
        lxy = kxy;
        lxz = kxz;
        lzz = kzz;
    }
    double cs = c * s;
    double cc = c * c;
    double ss = s * s;
    b[0] = bxl;
    b[1] = c * byl - s * bzl;
    b[2] = s * byl + c * bzl;
    j[0] = lxx;
    j[1] = c * lxy - s * lxz;
    j[2] = s * lxy + c * lxz;
    j[3] = cc * lyy - 2.0 * cs * lyz + ss * lzz;
    j[4] = cs * lyy + (cc - ss) * lyz - cs * lzz;
    j[5] = ss * lyy + 2.0 * cs * lyz + cc * lzz;
    return 0;
}

/* FastDipoleForce.field_and_jacobian at one point, z = 0: bj = (bx, by, bz, j00, j01, j02,
 * j11, j12, j22), T and T/m; FM_AT_MAGNET on a magnet's centre. */
static int fm_field(const fm_world *w, double x, double y, double *bj)
{
    const double pi = 3.141592653589793;
    double bx = 0.0, by = 0.0, bz = w->k_t_per_a * w->act->current;
    if (w->placed) { /* placement errors (issue 17): the coil field tilted in x-z */
        double b0 = bz;
        bx = b0 * w->coil_sx;
        bz = b0 * w->coil_cz;
    }
    double j00 = 0.0, j01 = 0.0, j02 = 0.0, j11 = 0.0, j12 = 0.0, j22 = 0.0;
    double z = 0.0;
    if (w->mag_table) {
        for (int k = 0; k < w->n_mag; k++) {
            const double *p = w->mag_pos + 3 * k;
            double bk[3], jk[6];
            if (fm_cylinder(w->tabs + k, w->turns[2 * k], w->turns[2 * k + 1], w->tilt_c,
                            w->tilt_s, x - p[0], y - p[1], z - p[2], bk, jk))
                return FM_AT_MAGNET;
            bx += bk[0];
            by += bk[1];
            bz += bk[2];
            j00 += jk[0];
            j01 += jk[1];
            j02 += jk[2];
            j11 += jk[3];
            j12 += jk[4];
            j22 += jk[5];
        }
    } else {
        double c0 = w->mu0 / (4.0 * pi);
        for (int k = 0; k < w->n_mag; k++) {
            const double *p = w->mag_pos + 3 * k;
            const double *m = w->moments + 3 * k;
            double mx = m[0], my = m[1], mz = m[2];
            double dx = x - p[0], dy = y - p[1], dz = z - p[2];
            double r = sqrt(dx * dx + dy * dy + dz * dz);
            if (r < 1e-6)
                return FM_AT_MAGNET;
            double inv = 1.0 / r;
            double ux = dx * inv, uy = dy * inv, uz = dz * inv;
            double mu = mx * ux + my * uy + mz * uz;
            double c3 = c0 * inv * inv * inv;
            bx += c3 * (3.0 * ux * mu - mx);
            by += c3 * (3.0 * uy * mu - my);
            bz += c3 * (3.0 * uz * mu - mz);
            double c4 = 3.0 * c0 * inv * inv * inv * inv;
            double f5 = 5.0 * mu;
            j00 += c4 * (2.0 * mx * ux + mu - f5 * ux * ux);
            j11 += c4 * (2.0 * my * uy + mu - f5 * uy * uy);
            j22 += c4 * (2.0 * mz * uz + mu - f5 * uz * uz);
            j01 += c4 * (mx * uy + ux * my - f5 * ux * uy);
            j02 += c4 * (mx * uz + ux * mz - f5 * ux * uz);
            j12 += c4 * (my * uz + uy * mz - f5 * uy * uz);
        }
    }
    if (w->loop_n > 0) { /* the loop pair in the water plane */
        double t = (x * x + y * y) * w->loop_k2 - 1.0;
        double i = w->act->current;
        bz += i * fm_cheb(w->loop_f, w->loop_n, t);
        double gs = 2.0 * i * fm_cheb(w->loop_fs, w->loop_ns, t);
        j02 += gs * x;
        j12 += gs * y;
    }
    bj[0] = bx;
    bj[1] = by;
    bj[2] = bz;
    bj[3] = j00;
    bj[4] = j01;
    bj[5] = j02;
    bj[6] = j11;
    bj[7] = j12;
    bj[8] = j22;
    return 0;
}

/* FastDipoleForce.forces' fields at n points (mid-step x px, y py, z = 0) into bj;
 * FM_AT_MAGNET when one sits on a magnet's centre. */
static int fm_fields(const fm_world *w, int n, const double *px, const double *py,
                     double (*bj)[9])
{
    for (int a = 0; a < n; a++)
        if (fm_field(w, px[a], py[a], bj[a]))
            return FM_AT_MAGNET;
    return 0;
}

/* The law's inputs of a Langevin world's n fields (one lane each: fm_langevin_chis): |B|
 * and the marble law's chi0, mu0 Ms and 3 chi0 N. */
static void fm_lanes(const fm_world *w, int n, double (*bj)[9], double *bm, double *c0,
                     double *st, double *dc)
{
    for (int a = 0; a < n; a++) {
        const double *q = bj[a];
        bm[a] = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2]);
        c0[a] = w->chi0;
        st[a] = w->sat_t;
        dc[a] = w->demag_c;
    }
}

/* ForceLaw.law of each of n points with ferrofluid volume vol and susceptibility chi (its
 * Langevin one, or chi_eff when the world's law is linear: chi NULL): force f (N), field b (T),
 * chi written back. */
static void fm_laws(const fm_world *w, int n, double (*bj)[9], const double *vol, double *chi,
                    double (*f)[3], double (*b)[3])
{
    for (int a = 0; a < n; a++) {
        const double *q = bj[a];
        double bx = q[0], by = q[1], bz = q[2];
        if (!w->langevin)
            chi[a] = w->chi_eff;
        double s = chi[a] * vol[a] / w->mu0;
        f[a][0] = s * (bx * q[3] + by * q[4] + bz * q[5]);
        f[a][1] = s * (bx * q[4] + by * q[6] + bz * q[7]);
        f[a][2] = s * (bx * q[5] + by * q[7] + bz * q[8]);
        b[a][0] = bx;
        b[a][1] = by;
        b[a][2] = bz;
    }
}

/* FastDipoleForce.forces' fields and ForceLaw.law of each of n points: force f (N), field b
 * (T) and secant susceptibility chi; FM_AT_MAGNET (nothing written) when a point sits on a
 * magnet's centre. Every point's field first (as forces does), then their Langevin
 * susceptibilities side by side (fm_langevin_chis), then each law. */
static int fm_force(const fm_world *w, int n, const double *px, const double *py,
                    const double *vol, double (*f)[3], double (*b)[3], double *chi)
{
    double bj[n][9];
    if (fm_fields(w, n, px, py, bj))
        return FM_AT_MAGNET;
    if (w->langevin) {
        double bm[n], c0[n], st[n], dc[n];
        fm_lanes(w, n, bj, bm, c0, st, dc);
        fm_langevin_chis(bm, n, c0, st, dc, chi);
    }
    fm_laws(w, n, bj, vol, chi, f, b);
    return 0;
}
