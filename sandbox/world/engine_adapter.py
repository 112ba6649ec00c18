"""Every touch of another library's internals, in one place, version-checked.

The world reaches below two libraries' public APIs, for speed only:

* pymunk: the C handles of bodies and spaces (``Body._body``, ``Space._space``) and the
  Chipmunk functions in ``pymunk._chipmunk_cffi.lib`` (``cpBodySetPosition`` ..., exactly what
  the public ``Body.position`` / ``velocity`` properties call, and ``cpSpaceStep`` for the
  compiled kernel);
* scipy: the compiled ``k1`` of ``scipy.special.cython_special`` through its
  ``__pyx_capi__`` capsule (the same function as ``scipy.special.k1``), for the kernel's
  capillary force.

Each access has a fallback: the public pymunk properties (slower, same bits), the Python path
instead of the compiled kernel, the capillary force in Python. :func:`status` says which
fallbacks are active and why; ``sandbox kernel`` prints it.

Tested range: pymunk ``PYMUNK_TESTED`` (``>=7,<8`` in ``pyproject.toml``; CI checks the lower
bound). pymunk 6 lacks ``Space.on_collision`` (the world's contact callbacks), so it is
refused with a message that says what to install; a pymunk newer than the tested range runs
on the public API only.
"""

from __future__ import annotations

import ctypes
import os
from collections.abc import Callable
from typing import Any

import pymunk

from sandbox.errors import ConfigError

PYMUNK_TESTED = ((7, 0), (8, 0))  # [lower, upper) of the versions the internals are tested on
K1_SIGNATURE = b"double (double, int __pyx_skip_dispatch)"


def _version(s: str) -> tuple[int, int]:
    parts = (s.split(".") + ["0", "0"])[:2]
    try:
        return int(parts[0]), int("".join(c for c in parts[1] if c.isdigit()) or 0)
    except ValueError:  # pragma: no cover - an unparsable version string
        return (0, 0)


def _installed_pymunk() -> str:
    # the distribution's version: pymunk 7.0.0's own ``pymunk.version`` says "2.0.0". Read
    # from the one pymunk-*.dist-info beside the imported package when there is one (what
    # importlib.metadata finds there; its import is about 30 ms of a run's start), else by it.
    site = os.path.dirname(os.path.dirname(os.path.abspath(pymunk.__file__ or "")))
    try:
        infos = [n for n in os.listdir(site)
                 if n.lower().startswith("pymunk-") and n.lower().endswith(".dist-info")]
        if len(infos) == 1:
            with open(os.path.join(site, infos[0], "METADATA"), encoding="utf-8") as f:
                for line in f:
                    if line.startswith("Version:"):
                        return line[len("Version:"):].strip()
                    if not line.strip():  # the end of the headers
                        break
    except OSError:
        pass
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("pymunk")
    except PackageNotFoundError:  # pragma: no cover - pymunk not installed as a distribution
        return str(pymunk.version)


PYMUNK = _installed_pymunk()
PYMUNK_VERSION = _version(PYMUNK)
_reasons: dict[str, str] = {}


def check_pymunk(version: tuple[int, int] = PYMUNK_VERSION) -> None:
    """Raise ConfigError when pymunk is older than the world can run on (below 7.0).

    Parameters
    ----------
    version : (major, minor)
        The pymunk version to check (default: the installed one).
    """
    lo, _ = PYMUNK_TESTED
    if version < lo:
        have = ".".join(map(str, version))
        raise ConfigError(
            f"pymunk {have} is installed; fm-sandbox needs pymunk>=7,<8 "
            f"(Space.on_collision): pip install 'pymunk>=7,<8'"
        )


def internals_supported(version: tuple[int, int] = PYMUNK_VERSION) -> bool:
    """True when this pymunk is in the range whose internals are tested."""
    lo, hi = PYMUNK_TESTED
    return lo <= version < hi


def _load_cp() -> tuple[Any, Any] | None:
    if not internals_supported():
        _reasons["pymunk"] = (
            f"pymunk {PYMUNK} is outside the tested range >=7,<8: "
            "public API only (Python path, body properties)"
        )
        return None
    try:
        from pymunk._chipmunk_cffi import ffi as pffi
        from pymunk._chipmunk_cffi import lib as plib

        body = pymunk.Body(1.0, 1.0)
        space = pymunk.Space()
        pffi.cast("uintptr_t", body._body)
        pffi.cast("uintptr_t", space._space)
        return pffi, plib
    except (ImportError, AttributeError, TypeError) as e:  # pragma: no cover - another layout
        _reasons["pymunk"] = f"pymunk {PYMUNK}: internals not as expected ({e})"
        return None


_CP = _load_cp()
FAST_BODY_IO = _CP is not None  # the world may use the C accessors below

BodyIO = Callable[..., Any]


def body_io() -> tuple[BodyIO, BodyIO, BodyIO, BodyIO] | None:
    """Chipmunk's ``(set_pos, set_vel, get_pos, get_vel)`` on a :func:`body_handle`, or None."""
    if _CP is None:
        return None
    lib = _CP[1]
    return (lib.cpBodySetPosition, lib.cpBodySetVelocity, lib.cpBodyGetPosition,
            lib.cpBodyGetVelocity)


def body_handle(body: pymunk.Body) -> Any:
    """The body's Chipmunk handle for :func:`body_io`, or None without the fast path."""
    return body._body if _CP is not None else None


def c_address(obj: pymunk.Body | pymunk.Space | pymunk.Shape | pymunk.Constraint) -> int:
    """Address of a pymunk body's, space's, shape's or joint's C struct (for the compiled
    kernel)."""
    if _CP is None:
        raise ConfigError(f"kernel = 'c': {_reasons.get('pymunk', 'pymunk internals missing')}")
    if isinstance(obj, pymunk.Constraint):
        raw = obj._constraint
    elif isinstance(obj, pymunk.Shape):
        raw = obj._shape
    else:
        raw = obj._body if isinstance(obj, pymunk.Body) else obj._space
    return int(_CP[0].cast("uintptr_t", raw))


def chipmunk_functions(*names: str) -> tuple[int, ...] | None:
    """Addresses of Chipmunk functions in pymunk's library (``names``: ``cpBodySetMass``...,
    what pymunk's own setters call), or None without the internals."""
    if _CP is None:
        return None
    pffi, plib = _CP
    try:
        return tuple(int(pffi.cast("uintptr_t", pffi.addressof(plib, n))) for n in names)
    except (AttributeError, TypeError):  # pragma: no cover - another pymunk
        return None


def pymunk_pointers() -> dict[str, int] | None:
    """pymunk's C functions the kernel calls, as addresses, or None (see :func:`status`)."""
    if _CP is None:
        return None
    pffi, plib = _CP
    names = {
        "space_step": "cpSpaceStep",
        "set_pos": "cpBodySetPosition",
        "set_vel": "cpBodySetVelocity",
        "get_pos": "cpBodyGetPosition",
        "get_vel": "cpBodyGetVelocity",
        "get_impulse": "cpConstraintGetImpulse",  # SlideJoint.impulse (the bonds' filter)
    }
    try:
        return {k: int(pffi.cast("uintptr_t", pffi.addressof(plib, n))) for k, n in names.items()}
    except (AttributeError, TypeError) as e:  # pragma: no cover - another pymunk
        _reasons["pymunk"] = f"pymunk {PYMUNK}: Chipmunk functions not found ({e})"
        return None


def scipy_k1_pointer() -> int | None:
    """Address of ``scipy.special.cython_special.k1`` (``double (double, int)``), or None.

    It is the same compiled function as ``scipy.special.k1`` (the tests check that bit for
    bit), so the kernel's capillary force equals the Python path's. None when this scipy does
    not export it with that signature: the capillary force then stays on the Python path.
    """
    try:
        from scipy.special import cython_special

        cap = cython_special.__pyx_capi__["k1"]
        api = ctypes.pythonapi
        api.PyCapsule_GetName.restype = ctypes.c_char_p
        api.PyCapsule_GetName.argtypes = [ctypes.py_object]
        name = api.PyCapsule_GetName(cap)
        if name != K1_SIGNATURE:
            _reasons["scipy"] = f"scipy k1 capsule is {name!r}: capillary force in Python"
            return None
        api.PyCapsule_GetPointer.restype = ctypes.c_void_p
        api.PyCapsule_GetPointer.argtypes = [ctypes.py_object, ctypes.c_char_p]
        ptr: int | None = api.PyCapsule_GetPointer(cap, name) or None
        return ptr
    except (ImportError, AttributeError, KeyError, TypeError, ValueError) as e:
        _reasons["scipy"] = f"scipy k1 not reachable ({type(e).__name__}): capillary in Python"
        return None


def status() -> dict[str, str]:
    """Versions and the active fallbacks, each with its reason (empty reason: none)."""
    import scipy

    return {
        "pymunk": PYMUNK,
        "scipy": scipy.__version__,
        "fast_body_io": "yes" if FAST_BODY_IO else "no",
        "fallbacks": "; ".join(_reasons.values()),
    }


# ---- issue 25: skipping cpSpaceStep on steps where it would only integrate (engine_skip.c)

# The Chipmunk builds whose private structs engine_skip.c transcribes (pymunk's
# ``chipmunk_version`` ends in the Munk2D commit): pymunk 7.4.0's. Any other: no skip.
SKIP_CHIPMUNK = ("47e051689dcd747ad0cc329669d0768767279101",)
_skip_probe: dict[str, Any] = {}


def _chipmunk_commit() -> str:
    return str(getattr(pymunk, "chipmunk_version", "")).rpartition("-")[2]


def _probe_layout(kffi: Any) -> dict[str, int]:
    """Read a scratch space through engine_skip.c's layout and compare every field the skip
    touches with pymunk's public getters; raise AssertionError at the first difference.
    Returns the addresses the skip needs (the BB tree's class, Chipmunk's integrators)."""
    assert _CP is not None
    pffi, plib = _CP

    def addr(name: str) -> int:
        return int(pffi.cast("uintptr_t", pffi.addressof(plib, name)))

    def ptr(cdata: Any) -> int:
        return int(kffi.cast("uintptr_t", cdata))

    s = pymunk.Space()
    s.iterations, s.gravity, s.damping = 7, (1.5, -2.5), 0.75
    s.idle_speed_threshold, s.sleep_time_threshold = 0.125, 3.25
    s.collision_slop, s.collision_bias, s.collision_persistence = 0.0625, 0.375, 5
    wall = pymunk.Segment(s.static_body, (-10.0, 0.0), (10.0, 0.0), 0.0)
    b = pymunk.Body(2.5, 3.5)
    b.position, b.velocity, b.angle = (1.25, 4.0), (0.25, -0.5), 0.375
    b.angular_velocity, b.center_of_gravity = 0.0625, (0.03125, -0.015625)
    c = pymunk.Circle(b, 0.5)
    c.friction, c.elasticity, c.collision_type = 0.25, 0.125, 3
    s.add(wall, b, c)
    s.step(0.01)  # no contact yet
    sp = kffi.cast("fm_cp_space *", c_address(s))
    assert (sp.iterations, sp.gravity.x, sp.gravity.y) == (7, 1.5, -2.5)
    assert (sp.damping, sp.idleSpeedThreshold, sp.sleepTimeThreshold) == (0.75, 0.125, 3.25)
    assert (sp.collisionSlop, sp.collisionBias, sp.collisionPersistence) == (0.0625, 0.375, 5)
    assert sp.curr_dt == s.current_time_step == 0.01 and sp.stamp == 1 and sp.locked == 0
    own = int(pffi.cast("uintptr_t", plib.cpSpaceGetStaticBody(s._space)))
    assert ptr(sp.staticBody) == own == ptr(kffi.addressof(sp, "_staticBody"))
    assert sp.dynamicBodies.num == 1 and ptr(sp.dynamicBodies.arr[0]) == c_address(b)
    assert sp.arbiters.num == 0 and sp.cachedArbiters.entries == 0 and sp.constraints.num == 0
    assert sp.postStepCallbacks.num == 0 and sp.rousedBodies.num == 0
    head = sp.contactBuffersHead
    assert head != kffi.NULL and head.stamp == 1 and head.numContacts == 0
    cb = kffi.cast("fm_cp_body *", c_address(b))
    # a new body's integrators are Chipmunk's defaults (cffi's addressof gives its wrapper
    # of cpBodyUpdatePosition, not the function): they must do what the public ones do
    fresh = [pymunk.Body(2.5, 3.5) for _ in range(2)]
    for f in fresh:
        f.position, f.velocity, f.angle, f.angular_velocity = (0.5, -0.25), (3.0, -1.5), 0.25, 2.0
        f.force = (0.75, -0.375)
    ca, cc = (kffi.cast("fm_cp_body *", c_address(f)) for f in fresh)
    pos_fn, vel_fn = ca.position_func, ca.velocity_func
    assert ptr(cb.position_func) == ptr(pos_fn) and ptr(cb.velocity_func) == ptr(vel_fn)
    pos_fn(ca, 0.01)
    plib.cpBodyUpdatePosition(fresh[1]._body, 0.01)
    vel_fn(ca, (0.5, -2.0), 0.875, 0.01)
    plib.cpBodyUpdateVelocity(fresh[1]._body, (0.5, -2.0), 0.875, 0.01)
    def state(x: Any) -> bytes:  # p .. transform (the fields the integrators write)
        off = kffi.offsetof("fm_cp_body", "p")
        end = kffi.offsetof("fm_cp_body", "userData")
        return bytes(kffi.buffer(kffi.cast("char *", x) + off, end - off))

    assert state(ca) == state(cc) and (ca.v_bias.x, ca.w_bias) == (cc.v_bias.x, cc.w_bias)
    assert (ca.p.x, ca.p.y, ca.v.x, ca.v.y) == (*fresh[0].position, *fresh[0].velocity)
    assert (cb.m, cb.m_inv, cb.i, cb.i_inv) == (2.5, 1.0 / 2.5, 3.5, 1.0 / 3.5)
    assert (cb.cog.x, cb.cog.y) == tuple(b.center_of_gravity)
    assert (cb.v.x, cb.v.y) == tuple(b.velocity) and (cb.f.x, cb.f.y) == tuple(b.force)
    assert (cb.a, cb.w, cb.t) == (b.angle, b.angular_velocity, b.torque)
    assert (cb.ttx, cb.tty) == tuple(b.local_to_world((0.0, 0.0)))
    assert ptr(cb.space) == c_address(s) and ptr(cb.shapeList) == int(
        pffi.cast("uintptr_t", c._shape)
    )
    assert (cb.v_bias.x, cb.v_bias.y, cb.w_bias) == (0.0, 0.0, 0.0)
    cs = kffi.cast("fm_cp_shape *", cb.shapeList)
    cc_ = kffi.cast("fm_cp_circle *", cs)
    assert cc_.r == c.radius and (cc_.c.x, cc_.c.y) == tuple(c.offset)
    assert (cc_.tc.x, cc_.tc.y) == tuple(b.local_to_world(c.offset))
    assert ptr(cs.body) == c_address(b) and ptr(cs.space) == c_address(s)
    bb = c.bb
    assert (cs.bb.l, cs.bb.b, cs.bb.r, cs.bb.t) == (bb.left, bb.bottom, bb.right, bb.top)
    assert (cs.e, cs.u, cs.type, cs.sensor) == (0.125, 0.25, 3, 0)
    tree = kffi.cast("fm_cp_tree *", sp.dynamicShapes)
    stat = kffi.cast("fm_cp_tree *", sp.staticShapes)
    assert tree.klass == stat.klass and tree.dynamicIndex == kffi.NULL
    assert tree.staticIndex == sp.staticShapes and stat.dynamicIndex == sp.dynamicShapes
    assert tree.bbfunc == stat.bbfunc and tree.velocityFunc != kffi.NULL
    assert tree.leafArray.num == tree.leaves.entries == 1 and tree.root != kffi.NULL
    leaf = kffi.cast("fm_cp_node *", tree.leafArray.arr[0])
    assert leaf.obj == kffi.cast("void *", cb.shapeList) and tree.root == leaf
    assert leaf.bb.l <= cs.bb.l and leaf.bb.r >= cs.bb.r and leaf.stamp < tree.stamp
    # the circle's fat box reaches the wall's: one pair, owned by the circle's leaf
    b.position = (1.25, 0.55)
    s.reindex_shapes_for_body(b)
    pair = leaf.ownedPairs
    assert pair != kffi.NULL and pair.b.leaf == leaf and pair.b.next == kffi.NULL
    assert int(kffi.cast("uintptr_t", pair.a.leaf.obj)) == int(pffi.cast("uintptr_t", wall._shape))
    # a contact: one arbiter, cached, its contacts in the buffer ring's head
    b.position, b.velocity = (1.25, 0.45), (0.0, 0.0)
    s.step(0.01)
    assert sp.arbiters.num == 1 and sp.cachedArbiters.entries == 1 and sp.stamp == 2
    assert sp.contactBuffersHead.stamp == 2 and sp.contactBuffersHead.numContacts >= 1
    assert len(s.shapes) == 2 and sp.locked == 0
    return {
        "tree_klass": ptr(tree.klass),
        "update_position": ptr(pos_fn),
        "update_velocity": ptr(vel_fn),
        "cache_bb": addr("cpShapeCacheBB"),
        "circle_klass": ptr(cs.klass),
    }


def skip_pointers(kffi: Any) -> dict[str, int] | None:
    """What ``engine_skip.c`` needs (addresses), or None when this pymunk's layout is not
    the one it was written for (then every step goes to ``cpSpaceStep``; :func:`status`
    says why). Checked once a process against a scratch space (:func:`_probe_layout`)."""
    if "result" in _skip_probe:
        return _skip_probe["result"]
    result = None
    if not __debug__:  # python -O strips the probe's asserts: no layout would be checked
        _reasons["skip"] = "engine step skip off: python -O leaves its layout unchecked"
    elif _CP is None:
        _reasons.setdefault("skip", "engine step skip off: pymunk internals unavailable")
    elif _chipmunk_commit() not in SKIP_CHIPMUNK:
        _reasons["skip"] = (
            f"engine step skip off: Chipmunk {pymunk.chipmunk_version} is not a layout "
            "engine_skip.c was written for"
        )
    else:
        try:
            result = _probe_layout(kffi)
        except (AssertionError, AttributeError, TypeError) as e:  # pragma: no cover
            _reasons["skip"] = f"engine step skip off: Chipmunk layout differs ({e!r})"
    _skip_probe["result"] = result
    return result


def skip_applies(kffi: Any, space: pymunk.Space, klass: int) -> bool:
    """The space indexes its shapes in Chipmunk's BB trees (not a spatial hash), the
    skip's requirement."""
    sp = kffi.cast("fm_cp_space *", c_address(space))
    tree = kffi.cast("fm_cp_tree *", sp.dynamicShapes)
    return int(kffi.cast("uintptr_t", tree.klass)) == klass


# ---- a bond's warm start: the SlideJoint's accumulated impulse (World.snapshot / restore)

# cpSlideJoint as pymunk 7.4.0 builds it (include/chipmunk/chipmunk_structs.h: cpConstraint,
# then the joint's own fields), in cffi's ABI mode: no compiler. pymunk's ``impulse`` is
# |jnAcc| and read-only; the solver's next step starts from jnAcc (applyCachedImpulse), so a
# snapshot that is to go on bit for bit keeps it and a restored joint is given it back.
_SLIDE_CDEF = """
typedef struct { double x, y; } fm_sj_vect;
typedef struct {
    const void *klass;
    void *space, *a, *b, *next_a, *next_b;
    double maxForce, errorBias, maxBias;
    unsigned char collideBodies;
    void *preSolve, *postSolve, *userData;
    fm_sj_vect anchorA, anchorB;
    double min, max;
    fm_sj_vect r1, r2, n;
    double nMass, jnAcc, bias;
} fm_cp_slide;
"""
_slide: dict[str, Any] = {}


def _probe_slide(sffi: Any) -> None:
    """A scratch SlideJoint read through ``_SLIDE_CDEF``: every field pymunk has a getter
    for, distinct values, and jnAcc against ``impulse`` once the joint pulled; raise
    AssertionError at the first difference."""
    s = pymunk.Space()
    a, b = pymunk.Body(2.0, 3.0), pymunk.Body(1.5, 2.5)
    a.position, b.position = (0.0, 0.0), (4.0, 0.5)
    b.velocity = (1.25, 0.0)
    j = pymunk.SlideJoint(a, b, (0.125, -0.25), (-0.375, 0.5), 0.75, 1.5)
    j.max_force, j.error_bias, j.max_bias, j.collide_bodies = 1e6, 0.0625, 1e5, False
    s.add(a, b, j)
    sj = sffi.cast("fm_cp_slide *", c_address(j))
    assert (sj.anchorA.x, sj.anchorA.y, sj.anchorB.x, sj.anchorB.y) == (0.125, -0.25, -0.375, 0.5)
    assert (sj.min, sj.max, sj.maxForce, sj.errorBias, sj.maxBias) == (0.75, 1.5, 1e6, 0.0625,
                                                                      1e5)
    assert sj.collideBodies == 0 and sj.jnAcc == 0.0
    assert int(sffi.cast("uintptr_t", sj.a)) == c_address(a)
    assert int(sffi.cast("uintptr_t", sj.b)) == c_address(b)
    assert int(sffi.cast("uintptr_t", sj.space)) == c_address(s)
    s.step(0.01)  # stretched past max and moving apart: it pulls
    assert sj.jnAcc < 0.0 and -sj.jnAcc == j.impulse
    r1 = a.rotation_vector.cpvrotate(j.anchor_a - a.center_of_gravity)
    assert (sj.r1.x, sj.r1.y) == tuple(r1)


def _slide_ffi() -> Any:
    """The cffi instance of ``_SLIDE_CDEF``, or None where this pymunk's layout is not
    checked to be it (the reason in :func:`status`)."""
    if "ffi" in _slide:
        return _slide["ffi"]
    sffi = None
    if not __debug__:  # python -O strips the probe's asserts
        _reasons["bond_state"] = "bond warm start not kept: python -O leaves its layout unchecked"
    elif _CP is None:
        _reasons["bond_state"] = "bond warm start not kept: pymunk internals unavailable"
    elif _chipmunk_commit() not in SKIP_CHIPMUNK:
        _reasons["bond_state"] = (f"bond warm start not kept: Chipmunk "
                                  f"{pymunk.chipmunk_version} is not a checked layout")
    else:
        import cffi

        sffi = cffi.FFI()
        sffi.cdef(_SLIDE_CDEF)
        try:
            _probe_slide(sffi)
        except (AssertionError, AttributeError, TypeError) as e:  # pragma: no cover
            _reasons["bond_state"] = f"bond warm start not kept: layout differs ({e!r})"
            sffi = None
    _slide["ffi"] = sffi
    return sffi


def slide_joint_acc(joint: pymunk.SlideJoint) -> float | None:
    """The joint's accumulated impulse (Chipmunk's ``jnAcc``, engine units; <= 0), or None
    where it cannot be read (:func:`_slide_ffi`)."""
    sffi = _slide_ffi()
    if sffi is None:
        return None
    return float(sffi.cast("fm_cp_slide *", c_address(joint)).jnAcc)


def set_slide_joint_acc(joint: pymunk.SlideJoint, jn_acc: float) -> bool:
    """Give the joint the accumulated impulse ``jn_acc`` (a :func:`slide_joint_acc`); False,
    having done nothing, where it cannot be set."""
    sffi = _slide_ffi()
    if sffi is None:
        return False
    sffi.cast("fm_cp_slide *", c_address(joint)).jnAcc = jn_acc
    return True


def space_dt(space: pymunk.Space, dt: float) -> None:
    """Set the space's last step (Chipmunk's ``curr_dt``): the next step scales the warm
    start by ``dt / curr_dt`` (0 for a space never stepped: none). Without the internals,
    nothing."""
    if _CP is not None:
        _CP[1].cpSpaceSetCurrentTimeStep(space._space, dt)


def constraint_order(space: pymunk.Space) -> list[int] | None:
    """The addresses (:func:`c_address`) of the space's constraints in the order its solver
    takes them (Chipmunk's array: a removal moves the last one into the gap), or None
    without the internals."""
    if _CP is None:
        return None
    pffi, plib = _CP
    got: list[Any] = []
    plib.cpSpaceEachConstraint(space._space, plib.ext_cpSpaceConstraintIteratorFunc,
                               pffi.new_handle(got))
    return [int(pffi.cast("uintptr_t", c)) for c in got]
