/* Issue 25: skip pymunk's cpSpaceStep on the steps where it provably does nothing but
 * integrate, leaving the space in the same bytes as the call would.
 *
 * #included by kernel.c before its own structs (fm_world points to an fm_skip) and hashed
 * with it. The struct block between the "cdef" markers is handed to cffi as is
 * (kernel.py); sandbox.world.engine_adapter.skip_pointers checks it field by field against
 * pymunk's public getters before a world uses it, and only on the pymunk builds whose
 * Chipmunk sources it was transcribed from (engine_adapter.SKIP_CHIPMUNK).
 *
 * The layouts below are Chipmunk's private structs as pymunk 7.4.0 builds them (Munk2D
 * 47e05168, x86-64, doubles): include/chipmunk/chipmunk_structs.h (cpArray, cpBody,
 * cpShape, cpHashSet's head, cpSpace), src/cpBBTree.c (cpBBTree, Node, Pair, Thread),
 * src/cpSpaceStep.c (cpContactBufferHeader). Only what the skip reads or writes is
 * named; the rest keeps its place and size.
 *
 * What cpSpaceStep(space, dt) does on a step with no contact (src/cpSpaceStep.c), and
 * what fm_skip_step does instead, in the same order of effects:
 *   space->stamp++; space->curr_dt = dt                     -> the same two writes
 *   reset the last step's arbiters (none: arbiters->num 0)  -> required
 *   body->position_func(body, dt) for each dynamic body     -> cpBodyUpdatePosition's
 *       arithmetic in its order (fm_cp_update_position; the body must have Chipmunk's
 *       default integrators, and a turning one goes to Chipmunk's function)
 *   cpSpacePushFreshContactBuffer: rotate the ring           -> the same three writes
 *       (only when the tail is free; a ring that must grow -> the real step)
 *   cpShapeCacheBB on every leaf of the dynamic BB tree      -> the same, same order (a
 *       circle's cpCircleShapeCacheData written out, any other shape through Chipmunk)
 *   cpBBTreeReindexQuery: LeafUpdate changes nothing while each shape's new box lies in
 *       its leaf's fat box (required); MarkLeaf then tests each leaf's owned pairs, and
 *       cpSpaceCollideShapes returns at once (pair id unchanged) when the two boxes do not
 *       intersect (required for every pair); then the tree's stamp++ -> the same write
 *   cpSpaceProcessComponents: nothing with sleeping off (required) and no arbiters
 *   cpHashSetFilter on the cached arbiters: none (required)
 *   no arbiters, no constraints (required): no prestep, no impulses, no callbacks;
 *       the contact solver's step leaves its (unread) flags as the last step left them
 *   body->velocity_func(body, gravity, pow(damping, dt), dt) -> cpBodyUpdateVelocity's
 *       arithmetic in its order with damping 1 (required; pow(1, dt) is exactly 1)
 *   post-step callbacks: none pending (required); the space is not locked (required).
 * Chipmunk is built without FMA contraction (baseline x86-64) and this file with
 * -ffp-contract=off: the same operations give the same bits. A step that fails any
 * requirement goes to cpSpaceStep; the body fields the trial integration wrote are put back
 * byte for byte first (the shapes' boxes are recomputed by that step from the
 * same transforms before anything reads them).
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

/* cdef: begin */
typedef struct { double x, y; } fm_cp_vect;
typedef struct { double l, b, r, t; } fm_cp_bb;
typedef struct { int num, max; void **arr; } fm_cp_array;
typedef struct fm_cp_body fm_cp_body;
typedef struct fm_cp_shape fm_cp_shape;
typedef void (*fm_cp_velocity_fn)(fm_cp_body *body, fm_cp_vect gravity, double damping,
                                  double dt);
typedef void (*fm_cp_position_fn)(fm_cp_body *body, double dt);
typedef fm_cp_bb (*fm_cp_cache_bb_fn)(fm_cp_shape *shape);

struct fm_cp_body {              /* cpBody */
    fm_cp_velocity_fn velocity_func;
    fm_cp_position_fn position_func;
    double m, m_inv, i, i_inv;
    fm_cp_vect cog, p, v, f;
    double a, w, t;
    double ta, tb, tc, td, ttx, tty; /* transform */
    void *userData;
    fm_cp_vect v_bias;
    double w_bias;
    void *space;
    void *shapeList, *arbiterList, *constraintList;
    void *sleeping_root, *sleeping_next;
    double sleeping_idleTime;
};

struct fm_cp_shape {             /* cpShape */
    const void *klass;
    void *space;
    fm_cp_body *body;
    double mass_m, mass_i;
    fm_cp_vect mass_cog;
    double mass_area;
    fm_cp_bb bb;
    unsigned char sensor;
    double e, u;
    fm_cp_vect surfaceV;
    void *userData;
    uintptr_t type;
    uintptr_t filter_group;
    unsigned int filter_categories, filter_mask;
    fm_cp_shape *next, *prev;
    uintptr_t hashid;
};

typedef struct {                 /* cpCircleShape */
    fm_cp_shape shape;
    fm_cp_vect c, tc;
    double r;
} fm_cp_circle;

typedef struct {                 /* cpHashSet (its head) */
    unsigned int entries, size;
} fm_cp_hashset;

typedef struct fm_cp_bufhead {   /* cpContactBufferHeader */
    unsigned int stamp;
    struct fm_cp_bufhead *next;
    unsigned int numContacts;
} fm_cp_bufhead;

typedef struct {                 /* cpCollisionHandler */
    uintptr_t typeA, typeB;
    void *begin, *pre_solve, *post_solve, *separate;
    void *userData;
} fm_cp_handler;

typedef struct {                 /* cpSpace */
    int iterations;
    fm_cp_vect gravity;
    double damping;
    double idleSpeedThreshold, sleepTimeThreshold;
    double collisionSlop, collisionBias;
    unsigned int collisionPersistence;
    void *userData;
    unsigned int stamp;
    double curr_dt;
    fm_cp_array *dynamicBodies, *staticBodies, *rousedBodies, *sleepingComponents;
    uintptr_t shapeIDCounter;
    void *staticShapes, *dynamicShapes;
    fm_cp_array *constraints;
    fm_cp_array *arbiters;
    fm_cp_bufhead *contactBuffersHead;
    fm_cp_hashset *cachedArbiters;
    fm_cp_array *pooledArbiters;
    fm_cp_array *allocatedBuffers;
    int locked;
    void *collisionHandlers;
    fm_cp_handler globalHandler;
    unsigned char skipPostStep;
    fm_cp_array *postStepCallbacks;
    fm_cp_body *staticBody;
    fm_cp_body _staticBody;
} fm_cp_space;

typedef struct fm_cp_node fm_cp_node;
typedef struct fm_cp_pair fm_cp_pair;
typedef struct { fm_cp_pair *prev; fm_cp_node *leaf; fm_cp_pair *next; } fm_cp_thread;
struct fm_cp_pair { fm_cp_thread a, b; uint32_t id; };   /* Pair */
struct fm_cp_node {                                      /* Node, as a leaf */
    void *obj;
    fm_cp_bb bb;
    fm_cp_node *parent;
    unsigned int stamp;
    int arrayIndex;
    fm_cp_pair *pairs, *ownedPairs;
};

typedef struct {                 /* cpBBTree */
    void *klass, *bbfunc, *staticIndex, *dynamicIndex; /* cpSpatialIndex */
    void *velocityFunc;
    fm_cp_hashset *leaves;
    fm_cp_array *leafArray;
    fm_cp_node *root;
    void *pooledNodes, *pooledPairs;
    fm_cp_array *allocatedBuffers;
    unsigned int stamp;
    void *ownerKey, *queryKey;
    unsigned char cacheOwnerQueries, ownersActive;
} fm_cp_tree;

typedef struct fm_skip {
    int on;                      /* 0: every step goes to cpSpaceStep (the switch) */
    int boxes;                   /* 1; 0 drops the box tests (a loosened rule that moves bits
                                    near contacts: for tests/world/test_engine_bypass.py) */
    void *tree_klass;            /* the BB tree's class (a space hash is not handled) */
    fm_cp_position_fn update_position; /* Chipmunk's cpBodyUpdatePosition */
    fm_cp_velocity_fn update_velocity; /* cpBodyUpdateVelocity */
    fm_cp_cache_bb_fn cache_bb;        /* cpShapeCacheBB */
    const void *circle_klass;          /* a cpCircleShape's class */
    long long skipped, stepped;  /* steps skipped, steps given to cpSpaceStep (when on) */
} fm_skip;
/* cdef: end */

#define FM_SKIP_MAX_BODIES 32

static int fm_bb_intersects(fm_cp_bb a, fm_cp_bb b) /* cpBBIntersects */
{
    return a.l <= b.r && b.l <= a.r && a.b <= b.t && b.b <= a.t;
}

static int fm_bb_contains(fm_cp_bb bb, fm_cp_bb o) /* cpBBContainsBB */
{
    return bb.l <= o.l && bb.r >= o.r && bb.b <= o.b && bb.t >= o.t;
}

static int fm_cp_same(double a, double b) /* the same bits */
{
    uint64_t ua, ub;
    memcpy(&ua, &a, sizeof ua);
    memcpy(&ub, &b, sizeof ub);
    return ua == ub;
}

/* cpBodyUpdatePosition (src/cpBody.c), its arithmetic in its order. Its rotation
 * cpvforangle(a) is the transform's (a, b) when the angle keeps its bits: SetTransform is
 * the only writer of the transform, always from the body's angle (cpBodySetPosition,
 * cpBodySetAngle, cpBodyUpdatePosition). A turning body goes to Chipmunk's own function. */
static void fm_cp_update_position(fm_cp_body *b, double dt)
{
    double a = b->a + (b->w + b->w_bias) * dt;
    if (!fm_cp_same(a, b->a)) {
        b->position_func(b, dt);
        return;
    }
    double px = b->p.x + (b->v.x + b->v_bias.x) * dt;
    double py = b->p.y + (b->v.y + b->v_bias.y) * dt;
    double rx = b->ta, ry = b->tb; /* cos a, sin a */
    fm_cp_vect c = b->cog;
    b->p.x = px;
    b->p.y = py;
    b->a = a;
    b->ta = rx;
    b->tb = ry;
    b->tc = -ry;
    b->td = rx;
    b->ttx = px - (c.x * rx - c.y * ry);
    b->tty = py - (c.x * ry + c.y * rx);
    b->v_bias.x = 0.0;
    b->v_bias.y = 0.0;
    b->w_bias = 0.0;
}

/* cpBodyUpdateVelocity (src/cpBody.c), its arithmetic in its order */
static void fm_cp_update_velocity(fm_cp_body *b, fm_cp_vect g, double damping, double dt)
{
    if (b->sleeping_idleTime != INFINITY && b->m == INFINITY)
        return; /* cpBodyGetType: kinematic */
    b->v.x = b->v.x * damping + (g.x + b->f.x * b->m_inv) * dt;
    b->v.y = b->v.y * damping + (g.y + b->f.y * b->m_inv) * dt;
    b->w = b->w * damping + b->t * b->i_inv * dt;
    b->f.x = 0.0;
    b->f.y = 0.0;
    b->t = 0.0;
}

/* cpShapeCacheBB: a circle's cpCircleShapeCacheData (cpTransformPoint, cpBBNewForCircle)
 * here, any other shape through Chipmunk */
static fm_cp_bb fm_cp_cache_bb(const fm_skip *k, fm_cp_shape *s)
{
    if (s->klass != k->circle_klass)
        return k->cache_bb(s);
    fm_cp_circle *c = (fm_cp_circle *)s;
    const fm_cp_body *b = s->body;
    double x = b->ta * c->c.x + b->tc * c->c.y + b->ttx;
    double y = b->tb * c->c.x + b->td * c->c.y + b->tty;
    c->tc.x = x;
    c->tc.y = y;
    fm_cp_bb bb = {x - c->r, y - c->r, x + c->r, y + c->r};
    s->bb = bb;
    return bb;
}

/* The body fields cpBodyUpdatePosition writes (put back when the step goes to Chipmunk) */
typedef struct { fm_cp_vect p; double a, t[6]; fm_cp_vect v_bias; double w_bias; } fm_cp_pos;

/* One engine step of dt: 1 when done here (cpSpaceStep not needed), 0 when the caller must
 * call cpSpaceStep (nothing changed). */
static int fm_skip_step(fm_skip *k, void *space, double dt)
{
    fm_cp_space *sp = (fm_cp_space *)space;
    if (!(dt > 0.0) || sp->locked || sp->arbiters->num || sp->constraints->num
        || sp->cachedArbiters->entries || sp->postStepCallbacks->num || sp->rousedBodies->num
        || sp->sleepTimeThreshold != INFINITY || sp->damping != 1.0)
        return 0;
    unsigned int stamp = sp->stamp + 1u;
    fm_cp_bufhead *head = sp->contactBuffersHead;
    if (!head || !(stamp - head->next->stamp > sp->collisionPersistence))
        return 0; /* cpSpacePushFreshContactBuffer would allocate */
    fm_cp_tree *tree = (fm_cp_tree *)sp->dynamicShapes;
    if (tree->klass != k->tree_klass || tree->dynamicIndex)
        return 0;
    fm_cp_array *bodies = sp->dynamicBodies;
    int nb = bodies->num;
    if (nb > FM_SKIP_MAX_BODIES)
        return 0;
    for (int i = 0; i < nb; i++) {
        fm_cp_body *b = (fm_cp_body *)bodies->arr[i];
        if (b->position_func != k->update_position || b->velocity_func != k->update_velocity)
            return 0;
    }
    fm_cp_pos saved[FM_SKIP_MAX_BODIES];
    for (int i = 0; i < nb; i++) {
        fm_cp_body *b = (fm_cp_body *)bodies->arr[i];
        fm_cp_pos *q = saved + i;
        q->p = b->p;
        q->a = b->a;
        memcpy(q->t, &b->ta, sizeof q->t);
        q->v_bias = b->v_bias;
        q->w_bias = b->w_bias;
        fm_cp_update_position(b, dt);
    }
    fm_cp_array *leaves = tree->leafArray;
    for (int i = 0; i < leaves->num; i++)
        fm_cp_cache_bb(k, (fm_cp_shape *)((fm_cp_node *)leaves->arr[i])->obj);
    int ok = 1;
    if (tree->root && k->boxes) {
        for (int i = 0; ok && i < leaves->num; i++) {
            fm_cp_node *leaf = (fm_cp_node *)leaves->arr[i];
            fm_cp_bb bb = ((fm_cp_shape *)leaf->obj)->bb;
            /* LeafUpdate would refit and reinsert it; a leaf stamped now would be re-queried */
            if (leaf->stamp == tree->stamp || !fm_bb_contains(leaf->bb, bb)) {
                ok = 0;
                break;
            }
            for (fm_cp_pair *pr = leaf->ownedPairs; pr; pr = pr->b.next)
                if (fm_bb_intersects(((fm_cp_shape *)pr->a.leaf->obj)->bb, bb)) {
                    ok = 0; /* the narrow phase would run (and may touch the pair's id) */
                    break;
                }
        }
    }
    if (!ok) {
        for (int i = 0; i < nb; i++) {
            fm_cp_body *b = (fm_cp_body *)bodies->arr[i];
            const fm_cp_pos *q = saved + i;
            b->p = q->p;
            b->a = q->a;
            memcpy(&b->ta, q->t, sizeof q->t);
            b->v_bias = q->v_bias;
            b->w_bias = q->w_bias;
        }
        return 0;
    }
    sp->stamp = stamp;
    sp->curr_dt = dt;
    fm_cp_bufhead *tail = head->next; /* cpContactBufferHeaderInit(tail, stamp, tail) */
    tail->stamp = stamp;
    tail->numContacts = 0;
    sp->contactBuffersHead = tail;
    if (tree->root)
        tree->stamp++; /* IncrementStamp */
    fm_cp_vect g = sp->gravity;
    for (int i = 0; i < nb; i++) {
        fm_cp_body *b = (fm_cp_body *)bodies->arr[i];
        fm_cp_update_velocity(b, g, 1.0, dt);
    }
    return 1;
}

/* The engine's step of fm_step: skipped when fm_skip_step may, else pymunk's cpSpaceStep. */
static void fm_engine_step(fm_skip *k, void *space, void (*space_step)(void *, double),
                           double dt)
{
    if (k && k->on) {
        if (fm_skip_step(k, space, dt)) {
            k->skipped++;
            return;
        }
        k->stepped++;
    }
    space_step(space, dt);
}

/* For tests/world/test_engine_bypass.py: a skipped step's integration of one body and its
 * circle's box (against Chipmunk's own functions on any values, not only the pool's). */
void fm_skip_integrate(const fm_skip *k, void *body, void *circle, fm_cp_vect g, double damping,
                       double dt)
{
    fm_cp_update_position((fm_cp_body *)body, dt);
    fm_cp_cache_bb(k, (fm_cp_shape *)circle);
    fm_cp_update_velocity((fm_cp_body *)body, g, damping, dt);
}
