/* Issue 15/25: the plant's part of an ensemble's lean loop (sandbox/ensemble.py, _Lockstep),
 * #included at the end of kernel.c (so it sees fm_world and fm_run) and hashed with it by
 * kernel.py.
 *
 * Only the plant is here: each member's physics steps to the tick (fm_run; a capture is
 * recorded and the steps go on, as the Python side reports it and goes on) and its state read
 * into the tick's columns; the members' actuator set-points written back. The tick itself
 * (camera frame, controller, actuation map, saturation feedback) is the array-first Python
 * objects a single run uses (issue 25: no hand-written twin of them here).
 *
 * Arrays of shape (T, n) are tick-major: [k * n + i]. Columns that are NULL are not written.
 */

/* cdef: begin */
typedef struct {
    int n;
    int n_mag;                 /* magnets per world (act_ang's last axis) */
    fm_world **ws;
    double dt;
    const int *steps;          /* (T,) physics steps before tick k */
    /* columns (T, n); act_ang (T, n, n_mag) */
    double *x_true, *y_true, *act_cur, *act_ang;
    /* per member (n,) */
    int *status;       /* 0 running, 1 at a magnet (ended), 2 no finite measurement (ended) */
    int *end_tick;     /* the tick a member ended at */
    int *cap_tick;     /* the tick whose steps captured its marble, -1 */
    int *cap_step;     /* steps of that tick up to and including the capturing one */
} fm_lockstep;
/* cdef: end */

#define FM_LS_MAGNET 1

/* Tick kk's plant part for every running member: plant.advance_to, then the marble's x, y,
 * the coil current and the magnets' angles into the columns. */
void fm_lockstep_plant(fm_lockstep *e, int kk)
{
    const int n = e->n;
    for (int i = 0; i < n; i++) {
        if (e->status[i] != 0)
            continue;
        fm_world *w = e->ws[i];
        int left = e->steps[kk];
        int ended = 0;
        while (left > 0) {
            int r = fm_run(w, e->dt, left);
            left -= r >> 8;
            if (r & FM_AT_MAGNET) {
                e->status[i] = FM_LS_MAGNET;
                e->end_tick[i] = kk;
                ended = 1;
                break;
            }
            if (r & FM_CAPTURED) {
                /* StepperMixin._kernel_flags: captured once, reported, the steps go on */
                fm_marble *mb = w->marbles[0];
                if (mb->captured == FM_CAPTURED_NEW)
                    mb->captured = 1;
                e->cap_tick[i] = kk;
                e->cap_step[i] = e->steps[kk] - left;
            }
        }
        if (ended)
            continue;
        const long at = (long)kk * n + i;
        e->x_true[at] = w->marbles[0]->x;
        if (e->y_true)
            e->y_true[at] = w->marbles[0]->y;
        if (e->act_cur)
            e->act_cur[at] = w->act->current;
        if (e->act_ang)
            for (int j = 0; j < e->n_mag; j++)
                e->act_ang[at * e->n_mag + j] = j < w->act->n_mag ? w->act->angles[j] : 0.0;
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
