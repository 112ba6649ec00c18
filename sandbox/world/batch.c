/* Issue 25: reads and writes of many worlds' kernel structs in one call, for the batched
 * Gymnasium vector env (sandbox/gym/vector.py, through sandbox.ensemble.WorldBatch): the
 * same fields the Python side reads or writes one world at a time through cffi (the same
 * doubles, no arithmetic), so that a vector step is not a Python pass over the worlds' structs.
 * #included at the end of kernel.c (it sees fm_world) and hashed with it by kernel.py.
 */

/* Each world's marbles' x, y, vx, vy (m, m/s) and radius (m), 5 a marble, world after world
 * and each world's marbles in its order (fm_world.marbles: Bodies.marbles'), into out
 * (m * nm * 5). Returns 0; -1, having written nothing more, when a world has not nm marbles. */
int fm_batch_marbles(fm_world *const *ws, int m, int nm, double *out)
{
    for (int i = 0; i < m; i++)
        if (ws[i]->n != nm)
            return -1;
    for (int i = 0; i < m; i++) {
        fm_marble *const *ms = ws[i]->marbles;
        for (int j = 0; j < nm; j++) {
            const fm_marble *s = ms[j];
            double *o = out + 5 * (i * nm + j);
            o[0] = s->x;
            o[1] = s->y;
            o[2] = s->vx;
            o[3] = s->vy;
            o[4] = s->radius;
        }
    }
    return 0;
}

/* Each world's actuators' energies so far (J): the coil's, then its n_mag magnets' (fm_act's
 * e_coil, e_mag), 1 + n_mag a world, into out. Returns 0; -1, having written nothing more,
 * when a world has not n_mag magnets. */
int fm_batch_energies(fm_world *const *ws, int m, int n_mag, double *out)
{
    for (int i = 0; i < m; i++)
        if (ws[i]->act->n_mag != n_mag)
            return -1;
    for (int i = 0; i < m; i++) {
        const fm_act *a = ws[i]->act;
        double *o = out + (1 + n_mag) * i;
        o[0] = a->e_coil;
        for (int k = 0; k < n_mag; k++)
            o[1 + k] = a->e_mag[k];
    }
    return 0;
}

/* Each world's commanded coil current (A): fm_act.commanded = current_a[i]. */
void fm_batch_command(fm_world *const *ws, int m, const double *current_a)
{
    for (int i = 0; i < m; i++)
        ws[i]->act->commanded = current_a[i];
}
