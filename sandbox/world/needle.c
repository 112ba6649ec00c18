/* Issue 25: the microneedle's step in C (sandbox/world/needle.py, Microneedle.update with
 * the pulled pipette's law of sandbox/world/capillary_law.py and Bodies.set_volume): the same
 * floating-point operations in the same order, so that both give the same bits.
 *
 * #included by kernel.c after fm_world (one hook in fm_step calls fm_needle_step while
 * fm_world.nd is set) and hashed with it. The block between the "cdef" markers is handed to
 * cffi as is (kernel.py). Microneedle.kernel_run sets fm_world.nd for one kernel run
 * (fm_run) and copies the marbles' needle state in before and out after; the ensemble's
 * fm_run_many and the per-step paths never see it (nd NULL), so Python steps the needle
 * there.
 *
 * What stays in Python (FM_NEEDLE_PY: the kernel stops after that step, nothing of it done
 * here, and Python does the step's needle as its own path does):
 *   - a marble not yet through the shell touching the needle (the pressing force is
 *     math.hypot of pymunk's contact impulse, in Python's own algorithm; Microneedle.on_post
 *     sets fm_needle.touch);
 *   - a step that raised another flag or began a marble contact (Python's order: the bonds,
 *     the captures, then the needle);
 *   - the modes tapered, washburn, poiseuille (the world then stays on the per-step path).
 * The events (penetrate, needle_full, extraction_complete) are raised here and emitted by
 * Python (FM_NEEDLE: the run stops after that step).
 *
 * The powers of constants (a0^3, A^3, A^4, the tip's outer radius squared) are Python's,
 * computed once; pow(x, 1/3) and pow(l, 2) go to libm's pow through a volatile pointer (GCC
 * turns a literal pow(l, 2.0) into l * l; Python's float ** calls pow).
 */

/* cdef: begin */
typedef void (*fm_cp_set_double_fn)(void *obj, double v);

typedef struct {                  /* one marble's needle state (Python's _Marble fields) */
    double volume, volume0;       /* m^3, now and at creation */
    double density, beta, viscosity, mag_scale; /* kg/m^3, -, Pa s, - (set_volume's) */
    double force;                 /* N, the filtered pressing force (needle_force) */
    int penetrated, extracting;
    int event;                    /* raised in the run's last step (FM_NEEDLE_EV_*), or 0 */
    double ev_value, ev_needle;   /* the event's force (N) or volume (m^3); needle volume */
    void *shape;                  /* the marble's cpCircleShape */
} fm_needle_marble;

typedef struct fm_needle {
    int mode;                     /* 0 pipette, 1 constant */
    int fixed;                    /* penetration_model fixed: penetration_n */
    double penetration_n;         /* N */
    double gamma;                 /* liquid_surface_tension_n_m, N/m */
    double tip_area2;             /* tip_outer_radius_m ** 2, m^2 */
    double a0, big, lp, mu;       /* tip radius, bore (capillary_id_m / 2), pull length (m), Pa s */
    double a03, big3, big4;       /* a0 ** 3, big ** 3, big ** 4 */
    double cap_c;                 /* 2 gamma cos(radians(wetting_angle_deg)), N/m */
    double rate;                  /* rate_m3_s (mode constant) */
    double capacity;              /* m^3 (inf without finite_capacity) */
    double volume;                /* m^3 the needle holds */
    double tau, done_frac;        /* FORCE_FILTER_TAU_S (s), EXTRACTION_DONE_FRACTION */
    double m_unit, to_e;          /* M_UNIT_KG, m -> engine length */
    int touch;                    /* on_post: a marble not yet through touched the needle */
    int n;                        /* marbles in ms (fm_world.marbles' order) */
    fm_needle_marble *ms;
    fm_cp_set_double_fn set_mass;   /* cpBodySetMass */
    fm_cp_set_double_fn set_radius; /* cpCircleShapeSetRadius */
} fm_needle;

double fm_needle_pipette_dv(const fm_needle *k, double v0, double marble_volume, double dt);
/* cdef: end */

#define FM_NEEDLE 64     /* the needle raised an event in this step (Python emits it) */
#define FM_NEEDLE_PY 128 /* this step's needle is left to Python (nothing done here) */
#define FM_NEEDLE_EV_PENETRATE 1
#define FM_NEEDLE_EV_FULL 2
#define FM_NEEDLE_EV_COMPLETE 3

static double (*volatile fm_needle_pow)(double, double) = pow;

static const double fm_needle_pi = 3.141592653589793; /* math.pi */

/* capillary_law.pipette_radius_m */
static double fm_pip_radius(const fm_needle *k, double l)
{
    if (l >= k->lp)
        return k->big;
    return k->a0 + (k->big - k->a0) * (l / k->lp);
}

/* capillary_law.pipette_volume_m3 */
static double fm_pip_volume(const fm_needle *k, double l)
{
    const double pi = fm_needle_pi;
    double a0 = k->a0, big = k->big, lp = k->lp;
    double lc = lp < l ? lp : l; /* min(l_m, pull_m) */
    double a = fm_pip_radius(k, lc);
    double v = pi * lc * (a * a + a * a0 + a0 * a0) / 3.0;
    if (l > lp)
        v += pi * big * big * (l - lp);
    return v;
}

/* capillary_law.pipette_length_m */
static double fm_pip_length(const fm_needle *k, double v)
{
    const double pi = fm_needle_pi;
    double a0 = k->a0, big = k->big, lp = k->lp;
    double cone = fm_pip_volume(k, lp);
    if (v >= cone)
        return lp + (v - cone) / (pi * big * big);
    double kk = (big - a0) / lp;
    if (kk == 0.0)
        return v / (pi * a0 * a0);
    double a = fm_needle_pow(k->a03 + 3.0 * kk * v / pi, 1.0 / 3.0);
    double l = (a - a0) / kk;
    return lp < l ? lp : l; /* min(..., pull_m) */
}

/* capillary_law.pipette_fill_rate_m2_s (with pipette_resistance_pa_s_m3 beyond the cone,
 * where its a(lc) is the bore's A) */
static double fm_pip_rate(const fm_needle *k, double l, double drive)
{
    const double pi = fm_needle_pi;
    double a0 = k->a0, lp = k->lp, mu = k->mu;
    double a = fm_pip_radius(k, l);
    double dp = k->cap_c / a + drive;
    if (l <= lp)
        return 3.0 * dp * k->a03 * a / (4.0 * mu * (a * a + a * a0 + a0 * a0));
    double lc = lp < l ? lp : l, ac = fm_pip_radius(k, lc);
    double r = 8.0 * mu * lc * (ac * ac + ac * a0 + a0 * a0) / (3.0 * pi * k->a03 * k->big3);
    r += 8.0 * mu * (l - lp) / (pi * k->big4);
    return 2.0 * l * dp / (pi * a * a * r);
}

/* physics.sphere_radius_m */
static double fm_needle_sphere_r(double v)
{
    return fm_needle_pow(3.0 * v / (4.0 * fm_needle_pi), 1.0 / 3.0);
}

/* Microneedle._pipette_dv's g: d(l^2)/dt at s = l^2 */
static double fm_pip_g(const fm_needle *k, double s, double v0, double mv, double floor_)
{
    double l = sqrt(0.0 > s ? 0.0 : s); /* max(s_, 0.0) */
    double left = mv - (fm_pip_volume(k, l) - v0);
    left = floor_ > left ? floor_ : left; /* max(..., floor) */
    double drive = 2.0 * k->gamma / fm_needle_sphere_r(left);
    return fm_pip_rate(k, l, drive);
}

/* Microneedle._pipette_dv: the volume taken up over dt from the fill v0 (RK4 in l^2) */
double fm_needle_pipette_dv(const fm_needle *k, double v0, double marble_volume, double dt)
{
    double l0 = fm_pip_length(k, v0);
    double s = fm_needle_pow(l0, 2.0);
    double floor_ = 1e-3 * marble_volume;
    double k1 = fm_pip_g(k, s, v0, marble_volume, floor_);
    double k2 = fm_pip_g(k, s + 0.5 * dt * k1, v0, marble_volume, floor_);
    double k3 = fm_pip_g(k, s + 0.5 * dt * k2, v0, marble_volume, floor_);
    double k4 = fm_pip_g(k, s + dt * k3, v0, marble_volume, floor_);
    double s1 = s + dt * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0;
    return fm_pip_volume(k, sqrt(s1)) - v0;
}

/* Bodies.set_volume (_Marble.set_volume, then the body's mass and the circle's radius) */
static void fm_needle_set_volume(const fm_needle *k, fm_marble *m, fm_needle_marble *e,
                                 double v)
{
    e->volume = v;
    m->radius = fm_needle_sphere_r(v);
    m->mass = e->density * v;
    m->c = 6.0 * fm_needle_pi * e->beta * m->radius * e->viscosity;
    m->magvol = v * e->mag_scale;
    m->dt_cache = -1.0;
    k->set_mass(m->body, m->mass / k->m_unit);
    k->set_radius(e->shape, m->radius * k->to_e);
}

/* Microneedle.update after the engine's step of dt (fm_step's flags so far r): filter the
 * pressing force, penetrate, take the cores up. Returns r with FM_NEEDLE (an event: see
 * fm_needle_marble.event) or FM_NEEDLE_PY (nothing done: Python's). */
static int fm_needle_step(fm_world *w, double dt, int r)
{
    fm_needle *k = w->nd;
    if (r || w->contact || k->touch || k->n != w->n)
        return r | FM_NEEDLE_PY;
    double alpha = -expm1(-dt / k->tau);
    int flags = 0;
    for (int i = 0; i < w->n; i++) {
        fm_marble *m = w->marbles[i];
        fm_needle_marble *e = k->ms + i;
        if (!e->penetrated) {
            if (e->force != 0.0) { /* needle_raw is 0.0: no contact in this step */
                double raw = 0.0;
                e->force += (raw - e->force) * alpha;
                double thr = k->fixed ? k->penetration_n
                                      : 2.0 * k->gamma / m->radius * fm_needle_pi * k->tip_area2;
                if (e->force > thr) {
                    e->penetrated = 1;
                    e->extracting = 1;
                    e->event = FM_NEEDLE_EV_PENETRATE;
                    e->ev_value = e->force;
                    flags = FM_NEEDLE;
                }
            }
            continue;
        }
        if (!e->extracting)
            continue;
        double dv = k->mode == 0 ? fm_needle_pipette_dv(k, k->volume, e->volume, dt)
                                 : k->rate * dt;
        double lim = 0.999 * e->volume;
        dv = lim < dv ? lim : dv; /* min(dv, 0.999 * m.volume) */
        double room = k->capacity - k->volume;
        int full = dv >= room;
        if (full)
            dv = room;
        fm_needle_set_volume(k, m, e, e->volume - dv);
        k->volume += dv;
        if (full || e->volume < k->done_frac * e->volume0) {
            e->extracting = 0;
            e->event = full ? FM_NEEDLE_EV_FULL : FM_NEEDLE_EV_COMPLETE;
            e->ev_value = e->volume;
            e->ev_needle = k->volume;
            flags = FM_NEEDLE;
        }
    }
    return r | flags;
}
