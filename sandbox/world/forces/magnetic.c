/* The C twin of sandbox/world/forces/magnetic.py (its plain-float form,
 * sandbox/world/fastfield.py): included by sandbox/world/kernel.c, which declares fm_world. */

/* FastDipoleForce.force_and_field for one point, z = 0: force f (N) and field b (T). */
static int fm_force(const fm_world *w, double x, double y, double volume, double *f, double *b)
{
    const double pi = 3.141592653589793;
    double bx = 0.0, by = 0.0, bz = w->k_t_per_a * w->act->current;
    if (w->placed) { /* placement errors (issue 17): the coil field tilted in x-z */
        double b0 = bz;
        bx = b0 * w->coil_sx;
        bz = b0 * w->coil_cz;
    }
    double j00 = 0.0, j01 = 0.0, j02 = 0.0, j11 = 0.0, j12 = 0.0, j22 = 0.0;
    double c0 = w->mu0 / (4.0 * pi);
    double z = 0.0;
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
    double s = w->chi_eff * volume / w->mu0;
    f[0] = s * (bx * j00 + by * j01 + bz * j02);
    f[1] = s * (bx * j01 + by * j11 + bz * j12);
    f[2] = s * (bx * j02 + by * j12 + bz * j22);
    b[0] = bx;
    b[1] = by;
    b[2] = bz;
    return 0;
}
