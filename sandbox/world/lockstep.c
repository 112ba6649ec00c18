/* Issue 15/25: the plant's part of an ensemble's lean loop (sandbox/ensemble.py, _Lockstep),
 * #included at the end of kernel.c (so it sees fm_world, fm_step and fm_step2) and hashed
 * with it by kernel.py.
 *
 * Only the plant is here: each member's physics steps to the tick (fm_step; two members'
 * steps together, fm_step2; a capture is recorded and the steps go on, as the Python side
 * reports it and goes on; after a step whose bonds are Python's, a contact or a break, the
 * member stops there for Python's
 * Bonds.after_step and fm_lockstep_member runs the rest of its tick) and its state read
 * into the tick's columns; the members' actuator set-points written back. The tick itself
 * (camera frame, controller, actuation map, saturation feedback) is the array-first Python
 * objects a single run uses (issue 25: no hand-written twin of them here).
 *
 * Arrays of shape (T, n) are tick-major: [k * n + i]; the marbles' columns are (T, n, n_m)
 * (issue 25: two-marbles, every member's marbles in world order). Columns that are NULL are
 * not written.
 */

/* cdef: begin */
typedef struct {
    int n;
    int n_mag;                 /* magnets per world (act_ang's last axis) */
    int n_m;                   /* marbles per world (x_true's, y_true's, cap_*'s last axis) */
    fm_world **ws;
    double dt;
    const int *steps;          /* (T,) physics steps before tick k */
    /* columns (T, n); x_true, y_true (T, n, n_m); act_ang (T, n, n_mag) */
    double *x_true, *y_true, *act_cur, *act_ang;
    /* per member (n,) */
    int *status;       /* 0 running, 1 at a magnet (ended); others: Python's (ensemble._LS_*) */
    int *end_tick;     /* the tick a member ended at */
    int *cap_tick;     /* (n, n_m) the tick whose steps captured that marble, -1 */
    int *cap_step;     /* (n, n_m) steps of that tick up to and including the capturing one */
    int *bond_step;    /* steps of the tick up to and including one whose bonds or needle are
                          Python's (FM_CONTACT, FM_BOND, FM_NEEDLE, FM_NEEDLE_PY: the member
                          stopped there), else -1 */
    int *py_flags;     /* that step's flags (fm_run's low byte) */
} fm_lockstep;
/* cdef: end */

#define FM_LS_MAGNET 1

/* Member i's step result r (fm_step's flags), the tick's steps up to and including that
 * step upto: 1 when its tick's steps go on (none, a capture: recorded, as the Python side
 * reports it and goes on), 0 when it stops there: at a magnet (ended), or after a step whose
 * bonds or needle are Python's, FM_CONTACT or FM_BOND, a needle's event FM_NEEDLE or its
 * step in Python FM_NEEDLE_PY (needle.c: bond_step[i], py_flags[i]). */
static int fm_ls_flags(fm_lockstep *e, int i, int kk, int r, int upto)
{
    if (r & FM_AT_MAGNET) {
        e->status[i] = FM_LS_MAGNET;
        e->end_tick[i] = kk;
        return 0;
    }
    if (r & FM_CAPTURED) {
        /* Stepper.kernel_flags: captured once, reported, the steps go on */
        fm_world *w = e->ws[i];
        for (int j = 0; j < e->n_m; j++) {
            fm_marble *mb = w->marbles[j];
            if (mb->captured == FM_CAPTURED_NEW) {
                mb->captured = 1;
                e->cap_tick[i * e->n_m + j] = kk;
                e->cap_step[i * e->n_m + j] = upto;
            }
        }
    }
    if (r & (FM_CONTACT | FM_BOND | FM_NEEDLE | FM_NEEDLE_PY)) {
        /* Python: Stepper.kernel_flags' bonds and needle of that step, then the rest */
        e->bond_step[i] = upto;
        e->py_flags[i] = r & 0xFF;
        return 0;
    }
    return 1;
}

/* Member i's state at the end of tick kk into the columns: the marbles' x, y, the coil
 * current and the magnets' angles. */
static void fm_ls_columns(fm_lockstep *e, int i, int kk)
{
    const fm_world *w = e->ws[i];
    const long at = (long)kk * e->n + i;
    for (int j = 0; j < e->n_m; j++) {
        e->x_true[at * e->n_m + j] = w->marbles[j]->x;
        if (e->y_true)
            e->y_true[at * e->n_m + j] = w->marbles[j]->y;
    }
    if (e->act_cur)
        e->act_cur[at] = w->act->current;
    if (e->act_ang)
        for (int j = 0; j < e->n_mag; j++)
            e->act_ang[at * e->n_mag + j] = j < w->act->n_mag ? w->act->angles[j] : 0.0;
}

/* Member i's steps done .. done + count - 1 of tick kk (fm_run's steps, each step's flags
 * handled by fm_ls_flags); when they are the tick's last (done + count == steps[kk]), its
 * columns (fm_ls_columns). */
static void fm_ls_member(fm_lockstep *e, int i, int kk, int done, int count)
{
    fm_world *w = e->ws[i];
    for (int s = 0; s < count; s++) {
        int r = fm_step(w, e->dt);
        if (r && !fm_ls_flags(e, i, kk, r, done + s + 1))
            return;
    }
    if (done + count == e->steps[kk])
        fm_ls_columns(e, i, kk);
}

/* fm_ls_member of members i and j, their steps two at a time (fm_step2); from a step that
 * stops one of them, the other's rest alone. */
static void fm_ls_pair(fm_lockstep *e, int i, int j, int kk, int done, int count)
{
    fm_world *wi = e->ws[i], *wj = e->ws[j];
    for (int s = 0; s < count; s++) {
        int r[2];
        fm_step2(wi, wj, e->dt, r);
        int gi = !r[0] || fm_ls_flags(e, i, kk, r[0], done + s + 1);
        int gj = !r[1] || fm_ls_flags(e, j, kk, r[1], done + s + 1);
        if (!gi || !gj) {
            if (gi)
                fm_ls_member(e, i, kk, done + s + 1, count - s - 1);
            if (gj)
                fm_ls_member(e, j, kk, done + s + 1, count - s - 1);
            return;
        }
    }
    if (done + count == e->steps[kk]) {
        fm_ls_columns(e, i, kk);
        fm_ls_columns(e, j, kk);
    }
}

/* The memory a member's step reads, asked of the cache ahead of the member's turn (issue 25:
 * an ensemble of 250 worlds does not stay in the cache from one tick to the next, and a step
 * chases pointers through Chipmunk's space). Only prefetches: nothing is read into a result
 * or written. Stage 0 the world's struct, stage 1 what it points to (marbles, actuators,
 * space), stage 2 what those point to, stage 3 the bodies and the shapes' tree (each stage's
 * pointers were fetched by the stage before, a member earlier). */
static void fm_ls_prefetch(const fm_world *w, int stage)
{
    if (stage == 0) {
        for (int b = 0; b < (int)sizeof *w; b += 64)
            __builtin_prefetch((const char *)w + b);
        return;
    }
    const fm_cp_space *sp = (const fm_cp_space *)w->space;
    if (stage == 1) {
        for (int j = 0; j < w->n; j++)
            __builtin_prefetch(w->marbles + j);
        __builtin_prefetch(w->act);
        __builtin_prefetch(w->mag_pos);
        __builtin_prefetch(w->moments);
        __builtin_prefetch(w->skip);
        __builtin_prefetch(w->bonds);
        for (int b = 0; b < (int)sizeof *sp; b += 64)
            __builtin_prefetch((const char *)sp + b);
        return;
    }
    for (int j = 0; j < w->n; j++) {
        const fm_marble *m = w->marbles[j];
        for (int b = 0; b < (int)sizeof *m; b += 64)
            __builtin_prefetch((const char *)m + b);
    }
    __builtin_prefetch(w->act->angles);
    __builtin_prefetch(sp->arbiters);
    __builtin_prefetch(sp->constraints);
    __builtin_prefetch(sp->cachedArbiters);
    __builtin_prefetch(sp->postStepCallbacks);
    __builtin_prefetch(sp->rousedBodies);
    __builtin_prefetch(sp->contactBuffersHead);
    __builtin_prefetch(sp->dynamicShapes);
    __builtin_prefetch(sp->dynamicBodies);
    if (stage == 2)
        return;
    const fm_cp_array *bodies = sp->dynamicBodies;
    for (int j = 0; j < bodies->num && j < FM_SKIP_MAX_BODIES; j++)
        for (int b = 0; b < (int)sizeof(fm_cp_body); b += 64)
            __builtin_prefetch((const char *)bodies->arr[j] + b);
    const fm_cp_tree *tree = (const fm_cp_tree *)sp->dynamicShapes;
    if (w->skip && tree->klass == w->skip->tree_klass) { /* (a BB tree: fm_skip_step's test) */
        __builtin_prefetch(tree->leafArray);
        __builtin_prefetch(tree->root);
    }
    if (sp->contactBuffersHead)
        __builtin_prefetch(sp->contactBuffersHead->next);
}

/* Steps done .. done + count - 1 of tick kk for every running member (fm_ls_member). Called
 * with the whole tick (fm_lockstep_plant), or a step at a time when Python forces act between
 * the steps (the added forces of sandbox/world/forces, batched over the members). */
void fm_lockstep_steps(fm_lockstep *e, int kk, int done, int count)
{
    int held = -1; /* a running member waiting for the next one: the two step together */
    for (int i = 0; i < e->n; i++) {
        for (int s = 0; s < 4; s++)
            if (i + 4 - s < e->n && e->status[i + 4 - s] == 0)
                fm_ls_prefetch(e->ws[i + 4 - s], s);
        if (e->status[i] != 0 || e->bond_step[i] >= 0)
            continue;
        if (held < 0) {
            held = i;
            continue;
        }
        fm_ls_pair(e, held, i, kk, done, count);
        held = -1;
    }
    if (held >= 0)
        fm_ls_member(e, held, kk, done, count);
}

/* Member i's steps done .. done + count - 1 of tick kk alone: the rest of its tick after
 * Python did the bonds of the step it stopped at. */
void fm_lockstep_member(fm_lockstep *e, int i, int kk, int done, int count)
{
    if (e->status[i] == 0)
        fm_ls_member(e, i, kk, done, count);
}

/* Tick kk's plant part for every running member: plant.advance_to, then the marble's x, y,
 * the coil current and the magnets' angles into the columns. */
void fm_lockstep_plant(fm_lockstep *e, int kk)
{
    fm_lockstep_steps(e, kk, 0, e->steps[kk]);
}

/* What the added forces of every running member see at the start of its next step (one
 * marble): out (n, 5 + n_mag) = x, y (m), vx, vy (m/s), the actual coil current (A), the
 * magnets' actual angles (deg). An ended member's row is not written. */
void fm_lockstep_state(fm_lockstep *e, double *out)
{
    const int k = 5 + e->n_mag;
    for (int i = 0; i < e->n; i++) {
        if (e->status[i] != 0)
            continue;
        const fm_world *w = e->ws[i];
        const fm_marble *m = w->marbles[0];
        double *o = out + (long)i * k;
        o[0] = m->x;
        o[1] = m->y;
        o[2] = m->vx;
        o[3] = m->vy;
        o[4] = w->act->current;
        for (int j = 0; j < e->n_mag; j++)
            o[5 + j] = j < w->act->n_mag ? w->act->angles[j] : 0.0;
    }
}

/* Every running member's external force beside the added forces, (n, 2) N: the marble's
 * fex, fey (what World._sum_beside_external writes on a world's own step). */
void fm_lockstep_external(fm_lockstep *e, const double *fe)
{
    for (int i = 0; i < e->n; i++) {
        if (e->status[i] != 0)
            continue;
        fm_marble *m = e->ws[i]->marbles[0];
        m->fex = fe[2L * i];
        m->fey = fe[2L * i + 1];
    }
}

/* Actuators.command's set-points of every running member: the coil current (already
 * clipped) and, when n_ang > 0, the first n_ang magnets' angles (deg, (n, n_ang)). */
void fm_lockstep_command(fm_lockstep *e, const double *current_a, const double *angles_deg,
                         int n_ang)
{
    for (int i = 0; i < e->n; i++) {
        if (e->status[i] != 0)
            continue;
        fm_act *a = e->ws[i]->act;
        a->commanded = current_a[i];
        for (int j = 0; j < n_ang; j++)
            a->commanded_angles[j] = angles_deg[(long)i * n_ang + j];
    }
}
