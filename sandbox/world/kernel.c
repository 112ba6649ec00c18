/* The world's physics step in C: the same arithmetic as the Python path of
 * sandbox/world/world.py (World._step_py, Actuators.advance, FastDipoleForce.force_and_field),
 * in the same order, so that both give the same bits. Compiled by sandbox/world/kernel.py with
 * -ffp-contract=off and without -ffast-math; loaded with cffi in ABI mode (no Python headers).
 * kernel.py hands the block between the "cdef" markers to cffi as is: the one place where
 * the shared structs are declared.
 *
 * pymunk's own C functions (cpSpaceStep, cpBodySet/GetPosition, cpBodySet/GetVelocity) are
 * reached through the pointers that kernel.py takes from pymunk's cffi module: exactly what
 * pymunk's Python properties call.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

/* Issue 25: the engine step's skip (its structs first: fm_world points to one) */
#include "engine_skip.c"

/* cdef: begin */
typedef struct { double x, y; } fm_vect;
typedef void (*fm_space_step_fn)(void *space, double dt);
typedef void (*fm_set_vect_fn)(void *body, fm_vect v);
typedef fm_vect (*fm_get_vect_fn)(void *body);

typedef struct {
    double x, y, px, py, vx, vy, vmx, vmy;
    double fmx, fmy, fcx, fcy, fdx, fdy, fex, fey;
    double c, mass, radius, magvol, decay, meanfac, dt_cache, sigma;
    int captured, ferro;
    void *body;
} fm_marble;

typedef struct {
    double current, commanded, tau, slew, resistance;
    double servo_rate, servo_hold, servo_move;
    double e_coil;
    double exp_dt, exp_tau, exp_v; /* exp(-dt / tau) of the last moving step and its dt, tau */
    int n_mag;
    double *angles, *commanded_angles, *e_mag;
    int *rotating;
} fm_act;

typedef double (*fm_k1_fn)(double x, int skip_dispatch);
typedef double (*fm_get_impulse_fn)(void *constraint);

typedef struct {           /* one bond of sandbox.world.bonds.Bonds (its tension lives here) */
    void *joint;           /* the SlideJoint's cpConstraint (set by the backend) */
    double tension, pull_off; /* the filtered tension and the pull-off, N */
} fm_bond;

typedef struct {           /* a world's held bonds (Bonds.c), filtered by fm_step when on */
    int n, on, done;       /* done: fm_step's last step filtered them */
    double dt, alpha, unit; /* the step (s) Python's alpha is for, alpha, IMPULSE_UNIT_N_S */
    fm_bond **b;           /* (n,) in Bonds.joints' order */
    fm_get_impulse_fn get_impulse; /* cpConstraintGetImpulse: what SlideJoint.impulse calls */
} fm_bonds;

typedef struct {           /* sandbox.magnetics.fieldtable.CylinderTable, one magnet */
    int nu, nw;
    double u0, du, w0, dw, pol; /* grid (ln rho, z/rho) and the polarisation, T */
    double *v;             /* (nu, nw, 4) per T: B_rho, B_z, dB_z/drho, dB_z/dz */
} fm_table;

typedef struct {
    int n, mag_in_c, n_mag, needle, interact, cap_in_c, cap_on;
    fm_marble **marbles;
    unsigned char *bonded; /* (n, n) by marble index: the pair is held by a bond */
    fm_act *act;
    double *mag_pos;      /* (n_mag, 3), m */
    double *mag_strength; /* (n_mag,), A m^2 */
    double *moments;      /* (n_mag, 3) scratch */
    double k_t_per_a, chi_eff, mu0;
    int placed;                       /* placement errors on (FastDipoleForce.placed) */
    double tilt_s, tilt_c, coil_sx, coil_cz; /* sin/cos of the magnet tilt, channel angle */
    int langevin;            /* marble.magnetisation = langevin (fastfield.langevin_chi) */
    double chi0, sat_t, demag_c; /* chi0, mu0 Ms (T), 3 chi0 N */
    int mag_table;           /* magnets from the tabulated cylinder field (fastfield._cylinder) */
    fm_table *tabs;          /* (n_mag,) */
    double *turns;           /* (n_mag, 2) scratch: cos, sin of each magnet's angle */
    unsigned trig_ok;        /* bit k: trig[3k..3k+2] holds magnet k's angle (deg), cos, sin */
    double trig[24];         /* of the first FM_TRIG_N magnets at the last step */
    int loop_n, loop_ns;     /* > 0: the coil is the tabulated loop pair (Chebyshev terms) */
    double loop_k2;          /* 2 / s_max, 1/m^2 */
    double *loop_f, *loop_fs; /* (loop_n,) series of B_z(s) per A and of dB_z/ds */
    double icut;             /* induced marble-marble force cut-off, m */
    double cap_k, cap_cut, lc; /* capillary prefactor, cut-off (m), capillary length (m) */
    fm_k1_fn k1;             /* scipy.special.cython_special.k1: the Python path's K1 */
    double hw, hl, tol, tip, housing_half, housing_half_x, slop2, to_e, from_e;
    void *space;
    fm_space_step_fn space_step;
    fm_set_vect_fn set_pos, set_vel;
    fm_get_vect_fn get_pos, get_vel;
    int contact;             /* set by Bonds.on_begin: a marble contact began in this step */
    fm_skip *skip;           /* cpSpaceStep skipped when it would only integrate (or NULL) */
    fm_bonds *bonds;         /* the held bonds (Bonds.c, or NULL) */
    struct fm_needle *nd;    /* the needle's step in fm_step (needle.c), for one run, or NULL */
} fm_world;
/* cdef: end */

#define FM_TRIG_N 8 /* fm_world.trig's magnets */
#define FM_CAPTURED 1
#define FM_AT_MAGNET 2
#define FM_CAPTURED_NEW 2 /* fm_marble.captured: captured in this call, not yet reported */

/* sandbox.world.forces.registry.mid_x_m: x of the step's force-evaluation point, the
 * predicted mid-step x + vx dt/2 clamped to |x| <= hl - r (never inside a housing or beyond
 * a channel end, issue 27 item 2). */
static double fm_mid_x(const fm_world *w, const fm_marble *m, double half)
{
    double lim = w->hl - m->radius;
    double px = m->x + m->vx * half;
    if (px > lim)
        return lim;
    if (px < -lim)
        return -lim;
    return px;
}

/* Each force's C twin lives beside its Python definition (sandbox/world/forces/) and is
 * compiled into this one unit (kernel.py hashes them with this file). */
#include "forces/magnetic.c"
#include "forces/pair_induced.c"
#include "forces/capillary.c"

/* a and b are the same bits (a cache's key: the same input gives the same double out) */
static int fm_same(double a, double b)
{
    uint64_t ua, ub;
    memcpy(&ua, &a, sizeof ua);
    memcpy(&ub, &b, sizeof ub);
    return ua == ub;
}

/* cos and sin of magnet k's angle (deg -> rad as FastDipoleForce._moments), taken from the
 * last step's when the angle is the same bits (a magnet at rest: no two libm calls a step) */
static void fm_turn(fm_world *w, int k, double *c, double *s)
{
    const double pi = 3.141592653589793;
    double deg = w->act->angles[k];
    double *e = w->trig + 3 * k;
    if (k < FM_TRIG_N && (w->trig_ok >> k & 1u) && fm_same(e[0], deg)) {
        *c = e[1];
        *s = e[2];
        return;
    }
    double t = deg * (pi / 180.0);
    *c = cos(t);
    *s = sin(t);
    if (k < FM_TRIG_N) {
        e[0] = deg;
        e[1] = *c;
        e[2] = *s;
        w->trig_ok |= 1u << k;
    }
}

/* fm_pre's first part: the magnets' moments, and each ferrofluid marble (fm), its mid-step
 * point (px, py) and ferrofluid volume; returns their number. */
static int fm_pre_points(fm_world *w, double half, fm_marble **fm, double *px, double *py,
                         double *vol)
{
    for (int k = 0; k < w->n_mag; k++) {
        double c, s;
        fm_turn(w, k, &c, &s);
        double mag = w->mag_strength[k];
        if (w->mag_table) { /* FastDipoleForce._moments */
            w->turns[2 * k] = c;
            w->turns[2 * k + 1] = s;
        }
        if (w->placed) {
            double mc = mag * w->tilt_c;
            w->moments[3 * k] = mag * w->tilt_s;
            w->moments[3 * k + 1] = -mc * s;
            w->moments[3 * k + 2] = mc * c;
        } else {
            w->moments[3 * k] = 0.0;
            w->moments[3 * k + 1] = -mag * s;
            w->moments[3 * k + 2] = mag * c;
        }
    }
    int a = 0;
    for (int i = 0; i < w->n; i++) {
        fm_marble *m = w->marbles[i];
        if (!m->ferro)
            continue;
        fm[a] = m;
        px[a] = fm_mid_x(w, m, half);
        py[a] = m->y + m->vy * half;
        vol[a] = m->magvol;
        a++;
    }
    return a;
}

/* fm_pre's last part, after the nf ferrofluid marbles' forces f, fields b and
 * susceptibilities chi (FastDipoleForce.forces): the induced pair forces summed in (a, b)
 * order as the Python path's near_pairs gives them, the marbles' magnetic forces, the
 * capillary force (cap_in_c), exact drag, and the bodies' new velocity and pre-shifted
 * position. */
static void fm_pre_rest(fm_world *w, double dt, int nf, fm_marble **fm, const double *px,
                        const double *py, const double *vol, const double *chi,
                        double (*b)[3], double (*f)[3])
{
    double half = 0.5 * dt;
    if (nf > 0) {
        if (w->interact && nf > 1)
            fm_pairs(w, nf, px, py, vol, chi, b, f);
        for (int a = 0; a < nf; a++) {
            fm[a]->fmx = f[a][0];
            fm[a]->fmy = f[a][1];
        }
    }
    if (w->cap_in_c && w->n > 1)
        fm_capillary(w, half);
    for (int i = 0; i < w->n; i++) {
        fm_marble *m = w->marbles[i];
        if (m->dt_cache != dt) {
            double kdt = m->c / m->mass * dt;
            m->decay = exp(-kdt);
            m->meanfac = -expm1(-kdt) / kdt;
            m->dt_cache = dt;
        }
        double c = m->c;
        double vix = (m->fmx + m->fcx + m->fdx + m->fex) / c;
        double viy = (m->fmy + m->fcy + m->fdy + m->fey) / c;
        double dx = m->vx - vix, dy = m->vy - viy;
        double vex = vix + dx * m->decay;
        double vey = viy + dy * m->decay;
        double vmx = vix + dx * m->meanfac;
        double vmy = viy + dy * m->meanfac;
        m->vmx = vmx;
        m->vmy = vmy;
        fm_vect pos = {m->px + (vmx - vex) * dt * w->to_e, m->py + (vmy - vey) * dt * w->to_e};
        fm_vect vel = {vex * w->to_e, vey * w->to_e};
        w->set_pos(m->body, pos);
        w->set_vel(m->body, vel);
    }
}

/* Forces (magnetic when mag_in_c, capillary when cap_in_c), exact drag, and the bodies' new
 * velocity and pre-shifted position. Returns FM_AT_MAGNET if a marble sits on a magnet's centre (nothing written). */
int fm_pre(fm_world *w, double dt)
{
    int n = w->n > 0 ? w->n : 1;
    fm_marble *fm[n];
    double f[n][3], b[n][3], px[n], py[n], vol[n], chi[n];
    int nf = 0;
    if (w->mag_in_c) {
        nf = fm_pre_points(w, 0.5 * dt, fm, px, py, vol);
        if (nf > 0 && fm_force(w, nf, px, py, vol, f, b, chi))
            return FM_AT_MAGNET;
    }
    fm_pre_rest(w, dt, nf, fm, px, py, vol, chi, b, f);
    return 0;
}

static void fm_guard(const fm_world *w, fm_marble *m, double old_x)
{
    double hw = w->hw, hl = w->hl, r = m->radius;
    double x = m->x, y = m->y, vx = m->vx, vy = m->vy;
    if (x > hl - r) {
        x = hl - r;
        vx = 0.0 < vx ? 0.0 : vx; /* Python's min(vx, 0.0) */
    } else if (x < -(hl - r)) {
        x = -(hl - r);
        vx = 0.0 > vx ? 0.0 : vx; /* max(vx, 0.0) */
    }
    if (y > hw - r) {
        y = hw - r;
        vy = 0.0 < vy ? 0.0 : vy;
    } else if (y < -(hw - r)) {
        y = -(hw - r);
        vy = 0.0 > vy ? 0.0 : vy;
    }
    if (w->needle && old_x < w->tip && fabs(y) < r) {
        double lim = w->tip - sqrt(r * r - y * y);
        if (x > lim) {
            x = lim;
            vx = 0.0 < vx ? 0.0 : vx; /* Python's min(vx, 0.0) */
        }
    }
    m->x = x;
    m->y = y;
    m->vx = vx;
    m->vy = vy;
    fm_vect pos = {x * w->to_e, y * w->to_e};
    fm_vect vel = {vx * w->to_e, vy * w->to_e};
    w->set_pos(m->body, pos);
    w->set_vel(m->body, vel);
    fm_vect q = w->get_pos(m->body);
    m->px = q.x;
    m->py = q.y;
}

static int fm_check_capture(const fm_world *w, fm_marble *m)
{
    double h = w->housing_half, hx = w->housing_half_x;
    double reach = m->radius + w->slop2;
    for (int k = 0; k < w->n_mag; k++) {
        double dx = fabs(m->x - w->mag_pos[3 * k]) - hx;
        double dy = fabs(m->y - w->mag_pos[3 * k + 1]) - h;
        dx = 0.0 > dx ? 0.0 : dx; /* max(dx, 0.0), signed zeros included */
        dy = 0.0 > dy ? 0.0 : dy;
        if (dx * dx + dy * dy <= reach * reach) {
            m->captured = FM_CAPTURED_NEW; /* Python reports it, then sets 1 */
            return 1;
        }
    }
    return 0;
}

/* Actuators.advance */
static void fm_actuators(fm_act *a, double dt)
{
    double i0 = a->current, ic = a->commanded, i1;
    if (i0 != ic) {
        double target;
        if (a->tau > 0.0) {
            /* the same dt and tau (bits) as the last moving step: the same exp */
            if (!fm_same(a->exp_dt, dt) || !fm_same(a->exp_tau, a->tau)) {
                a->exp_v = exp(-dt / a->tau);
                a->exp_dt = dt;
                a->exp_tau = a->tau;
            }
            target = ic + (i0 - ic) * a->exp_v;
        } else
            target = ic;
        double step = a->slew * dt;
        double d = target - i0;
        if (d > step)
            d = step;
        else if (d < -step)
            d = -step;
        i1 = i0 + d;
        if ((ic - i1) * (ic - i0) < 0.0)
            i1 = ic;
        a->current = i1;
    } else {
        i1 = i0;
    }
    a->e_coil += a->resistance * dt * (i0 * i0 + i0 * i1 + i1 * i1) / 3.0;
    if (a->n_mag) {
        int moving = 0;
        for (int k = 0; k < a->n_mag; k++)
            if (a->angles[k] != a->commanded_angles[k])
                moving = 1;
        if (moving) {
            double step = a->servo_rate * dt;
            for (int k = 0; k < a->n_mag; k++) {
                double ang = a->angles[k], ac = a->commanded_angles[k], a1;
                double d = ac - ang;
                if (d > step)
                    a1 = ang + step;
                else if (d < -step)
                    a1 = ang - step;
                else
                    a1 = ac;
                if (a->rotating[k])
                    a->e_mag[k] += a->servo_move * fabs(a1 - ang);
                a->angles[k] = a1;
            }
        }
        double hold = a->servo_hold * dt;
        for (int k = 0; k < a->n_mag; k++)
            if (a->rotating[k])
                a->e_mag[k] += hold;
    }
}

/* Read the bodies back after the engine's step, hard-wall guard, capture test. With
 * `actuators`, also advance the actuators (the Python path does it after its own
 * bookkeeping, which does not touch them). Returns FM_CAPTURED if a marble was captured. */
int fm_post(fm_world *w, double dt, int actuators)
{
    int flags = 0;
    double hw = w->hw, hl = w->hl, tol = w->tol, tip = w->tip;
    for (int i = 0; i < w->n; i++) {
        fm_marble *m = w->marbles[i];
        double old_x = m->x;
        fm_vect v = w->get_vel(m->body);
        fm_vect q = w->get_pos(m->body);
        m->px = q.x;
        m->py = q.y;
        m->vx = v.x * w->from_e;
        m->vy = v.y * w->from_e;
        m->x = m->px * w->from_e;
        m->y = m->py * w->from_e;
        double r = m->radius;
        if (fabs(m->x) > hl - r + tol || fabs(m->y) > hw - r + tol
            || (w->needle && old_x < tip && fabs(m->y) < r
                && m->x > tip - sqrt(r * r - m->y * m->y) + tol))
            fm_guard(w, m, old_x);
        if (w->n_mag && !m->captured && fm_check_capture(w, m))
            flags |= FM_CAPTURED;
    }
    if (actuators)
        fm_actuators(w->act, dt);
    return flags;
}

#include "needle.c" /* issue 25: the needle's step (fm_needle_step) */

/* Bonds.check_detach's filter of each held bond's tension after the engine's step of dt:
 * the same arithmetic in the same order, with Python's alpha for this dt. FM_BOND: a bond's
 * tension is above its pull-off, or Python's alpha is for another dt (then nothing is done
 * here, k->done 0, and Python filters this step itself); Python breaks it (Bonds.after_step). */
#define FM_BOND 8
static int fm_bond_filter(fm_bonds *k, double dt)
{
    k->done = 0;
    if (!fm_same(dt, k->dt))
        return FM_BOND;
    int r = 0;
    for (int i = 0; i < k->n; i++) {
        fm_bond *b = k->b[i];
        double f = b->tension;
        f += (k->get_impulse(b->joint) * k->unit / dt - f) * k->alpha;
        b->tension = f;
        if (f > b->pull_off)
            r = FM_BOND;
    }
    k->done = 1;
    return r;
}

/* One whole step: fm_pre, the engine's step, fm_post (actuators included), the bonds'
 * filter. FM_CONTACT: two marbles began to touch in the engine's step (pymunk's callback,
 * Bonds.on_begin, set w->contact), so Python does that step's bonds (Bonds.after_step)
 * before the next one. */
#define FM_CONTACT 4
static int fm_step_rest(fm_world *w, double dt) /* fm_step after fm_pre */
{
    fm_engine_step(w->skip, w->space, w->space_step, dt);
    int r = fm_post(w, dt, 1);
    if (w->bonds && w->bonds->on)
        r |= fm_bond_filter(w->bonds, dt);
    if (w->nd) r = fm_needle_step(w, dt, r);
    return w->contact ? r | FM_CONTACT : r;
}

int fm_step(fm_world *w, double dt)
{
    w->contact = 0;
    int r = fm_pre(w, dt);
    if (r)
        return r;
    return fm_step_rest(w, dt);
}

/* One fm_step of each of two independent worlds (an ensemble's members: nothing is shared),
 * r[q] world q's result: their ferrofluid marbles' Langevin solves side by side in one
 * fm_langevin_chis (issue 25: a world of one such marble has no second solve to overlap
 * with), each world's operations otherwise fm_step's in its order: the same bits. Worlds
 * that do not fit the lanes (or without the Langevin law in C) step one after the other. */
#define FM_PAIR_M (FM_LANES / 2) /* marbles a world may have */
static void fm_step2(fm_world *w1, fm_world *w2, double dt, int *r)
{
    fm_world *ws[2] = {w1, w2};
    if (!(w1->mag_in_c && w2->mag_in_c && w1->langevin && w2->langevin
          && w1->n <= FM_PAIR_M && w2->n <= FM_PAIR_M)) {
        r[0] = fm_step(w1, dt);
        r[1] = fm_step(w2, dt);
        return;
    }
    fm_marble *fm[2][FM_PAIR_M];
    double px[2][FM_PAIR_M], py[2][FM_PAIR_M], vol[2][FM_PAIR_M], chi[2][FM_PAIR_M];
    double f[2][FM_PAIR_M][3], b[2][FM_PAIR_M][3], bj[2][FM_PAIR_M][9];
    double bm[FM_LANES], c0[FM_LANES], st[FM_LANES], dc[FM_LANES], ch[FM_LANES];
    int nf[2], ok[2], m = 0;
    for (int q = 0; q < 2; q++) {
        fm_world *w = ws[q];
        w->contact = 0;
        nf[q] = fm_pre_points(w, 0.5 * dt, fm[q], px[q], py[q], vol[q]);
        ok[q] = nf[q] == 0 || !fm_fields(w, nf[q], px[q], py[q], bj[q]);
        if (ok[q] && nf[q] > 0) {
            fm_lanes(w, nf[q], bj[q], bm + m, c0 + m, st + m, dc + m);
            m += nf[q];
        }
    }
    fm_langevin_chis(bm, m, c0, st, dc, ch);
    m = 0;
    for (int q = 0; q < 2; q++) {
        fm_world *w = ws[q];
        if (!ok[q]) {
            r[q] = FM_AT_MAGNET; /* (fm_pre's: nothing written) */
            continue;
        }
        for (int a = 0; a < nf[q]; a++)
            chi[q][a] = ch[m++];
        fm_laws(w, nf[q], bj[q], vol[q], chi[q], f[q], b[q]);
        fm_pre_rest(w, dt, nf[q], fm[q], px[q], py[q], vol[q], chi[q], b[q], f[q]);
        r[q] = fm_step_rest(w, dt);
    }
}

/* Up to n whole steps; stops after a step that returned flags. Returns the flags in the low
 * byte and the number of steps taken above it (steps << 8). */
int fm_run(fm_world *w, double dt, int n)
{
    for (int k = 0; k < n; k++) {
        int r = fm_step(w, dt);
        if (r)
            return r | ((r == FM_AT_MAGNET ? k : k + 1) << 8);
    }
    return n << 8;
}

/* Issue 15 (ensembles): step many independent worlds in one call, n[i] steps of world i, each
   exactly as fm_run would (out[i] is fm_run's result for world i). */
void fm_run_many(fm_world **ws, int m, double dt, const int *n, int *out)
{
    for (int i = 0; i < m; i++)
        out[i] = fm_run(ws[i], dt, n[i]);
}

/* Issue 25: a kernel pass's camera noise (sandbox.world.camera.draw_rows): for each k, cnt
   standard normals from bit generator bitgens[k] (a numpy bitgen_t *) into out + cnt * rows[k],
   in order, by numpy's own random_standard_normal_fill (fill: its address, the C function
   Generator.standard_normal calls: the same numbers and generator state). */
typedef void (*fm_normal_fill_fn)(void *bitgen, intptr_t cnt, double *out);
void fm_normal_rows(fm_normal_fill_fn fill, const uintptr_t *bitgens, const int *rows, int m,
                    intptr_t cnt, double *out)
{
    for (int k = 0; k < m; k++)
        fill((void *)bitgens[k], cnt, out + cnt * rows[k]);
}

/* Issue 15: the lean closed loop of an ensemble (fm_lockstep_run), in its own file. */
#include "lockstep.c"

/* Issue 25: many worlds' structs read and written in one call (the batched vector env). */
#include "batch.c"

/* Issue 25: the hash of these sources, compiled in by the package's build (setup.py) so
 * that kernel.py takes a prebuilt library only when it is built from its own sources. */
#ifndef FM_SOURCE_HASH
#define FM_SOURCE_HASH ""
#endif
const char *fm_source_hash(void) { return FM_SOURCE_HASH; }
