"""The camera model: what the controller sees of the simulated pool.

Frames are exposed at ``t_k = k / fps`` (``camera.fps``). The world hands each exposure the
true marble positions at ``t_k``: exact when a frame period is a whole number of physics steps
(the default, 10 steps of 1/300 s); otherwise the state at the end of the step that contains
``t_k``. The frame the controller receives at ``t_k`` is the one exposed
``latency_frames`` frames earlier; its positions carry Gaussian noise (``noise_std_m``, drawn
from the run's one generator when the frame is exposed) and are quantised to
``pixel_size_m`` (when > 0): ``x_meas = round((x + noise) / p) * p``.

Before ``t = 0`` the pool is taken as still: the first exposure is repeated back in time
(``t = -k / fps``) so a measurement exists from the first tick (set ``prefill=False`` to
report ``valid=False`` for the first ``latency_frames`` frames instead).

The true positions of each exposure are kept (``Frame.x_true_m``), separate from what is
reported.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np

from sandbox.jit import Kernel, entries
from sandbox.magnetics.plant_io import Measurement


def measured_m(true_m, noise, noise_std_m, pixel_size_m) -> np.ndarray:
    """What the camera measures of true position(s) ``true_m`` (m, shape (n,)): ``true_m +
    noise * noise_std_m`` (no noise when ``noise`` is None or the std is 0), rounded to whole
    pixels where ``pixel_size_m > 0``.

    A frame's marbles (one std and pixel size) or an ensemble's members (``(N,)``, each its
    own) alike: the kernel :func:`_measured` entry by entry, the same bits for any N.
    """
    xt = np.asarray(true_m, float)
    n = xt.shape[0]
    out = np.empty(n)
    if noise is None:
        noise, noise_std_m = _ZEROS, 0.0
    _MEASURED(n, xt, entries(noise, n), entries(noise_std_m, n), entries(pixel_size_m, n), out)
    return out


def _measured(xt, e, std, pix, out):
    """:func:`measured_m` for every entry (the one definition; see :mod:`sandbox.jit`)."""
    for i in range(xt.shape[0]):
        v = xt[i]
        if std[i] > 0.0:
            v = v + e[i] * std[i]
        p = pix[i]
        if p > 0.0:
            v = np.rint(v / p) * p  # round half to even, as np.round and C's rint
        out[i] = v


_MEASURED = Kernel(_measured)
_ZEROS = np.zeros(1)


class Frame:
    """One exposure: its index, time, marble ids and true and measured positions (m).

    ``x_true_m``, ``y_true_m``, ``x_m`` and ``y_m`` are (n,) arrays in the order of ``ids``,
    read-only. The noise is drawn when the frame is exposed; the arrays are made when first
    read (a frame costs a few us at exposure, whether or not anyone looks at it). With
    ``measured`` (the rendered camera's tracker positions, m) they are those instead.

    What the arrays are made from is public, read-only by convention (the ensemble's lean
    loop reads it without making the arrays): ``x_true_list_m``, ``y_true_list_m`` (the true
    positions as given, m), ``noise`` (the standard normal draws, x's then y's, or None),
    ``sigma_m`` (the noise's standard deviation, m) and ``pixel_m`` (the pixel size, m).
    """

    __slots__ = ("index", "t_s", "ids", "x_true_list_m", "y_true_list_m", "noise", "sigma_m",
                 "pixel_m", "_arrays")

    def __init__(
        self,
        index: int,
        t_s: float,
        ids: tuple[int, ...],
        x_true: Sequence[float],
        y_true: Sequence[float],
        noise: np.ndarray | None,
        noise_std_m: float,
        pixel_size_m: float,
        *,
        measured: tuple[np.ndarray, np.ndarray] | None = None,
    ):
        self.index, self.t_s, self.ids = index, t_s, ids
        self.x_true_list_m, self.y_true_list_m = x_true, y_true
        self.noise, self.sigma_m, self.pixel_m = noise, noise_std_m, pixel_size_m
        self._arrays: tuple[np.ndarray, ...] | None = None
        if measured is not None:  # a tracker's positions (the rendered camera), m
            arrays = tuple(np.array(a, float) for a in (x_true, y_true, *measured))
            for a in arrays:
                a.flags.writeable = False
            self._arrays = arrays

    def _make(self) -> tuple[np.ndarray, ...]:
        if self._arrays is None:
            xt = np.array(self.x_true_list_m, float)
            yt = np.array(self.y_true_list_m, float)
            n = xt.size
            e = self.noise
            x = measured_m(xt, None if e is None else e[:n], self.sigma_m, self.pixel_m)
            y = measured_m(yt, None if e is None else e[n:], self.sigma_m, self.pixel_m)
            for a in (xt, yt, x, y):
                a.flags.writeable = False
            self._arrays = (xt, yt, x, y)
        return self._arrays

    @property
    def x_true_m(self) -> np.ndarray:
        return self._make()[0]

    @property
    def y_true_m(self) -> np.ndarray:
        return self._make()[1]

    @property
    def x_m(self) -> np.ndarray:
        return self._make()[2]

    @property
    def y_m(self) -> np.ndarray:
        return self._make()[3]

    def __repr__(self) -> str:
        return f"Frame(index={self.index}, t_s={self.t_s!r}, ids={self.ids})"


class Exposures:
    """Frames of several plain cameras exposed together, one a camera (row ``j``), each row
    what its camera's :meth:`CameraModel.expose` makes a :class:`Frame` of: the frame's
    index, marble ids, true positions as given and its noise, drawn from that camera's own
    generator at exposure into row ``j`` of ``draws`` (:func:`draw_rows`). A row becomes
    its camera's :class:`Frame` only when that camera's frames are read
    (:attr:`CameraModel.frames`: the same Frame, bit for bit); the ensemble's batched
    measurement reads the rows as they are (``sandbox.ensemble._frames_xy``), without a
    Frame a camera a tick.

    Public, read-only by convention: ``n`` (marbles a row), ``draws`` (``(rows, 2 n)``:
    each row's standard normal draws, x's then y's, where its ``sigma > 0``; zeros
    elsewhere), and lists over the rows: ``index``, ``ids``, ``xt``, ``yt`` (the true x
    and y, m, ``n`` a row, row after row), ``sigma`` and ``pixel`` (each row's noise std
    and pixel size, m; a row has noise draws exactly where its std is > 0, as
    :meth:`CameraModel.expose` draws them).
    """

    __slots__ = ("n", "draws", "index", "ids", "xt", "yt", "sigma", "pixel")

    def __init__(self, n: int, rows: int):
        self.n = n
        self.draws = np.zeros((rows, 2 * n))
        self.index: list[int] = []
        self.ids: list[tuple[int, ...]] = []
        self.xt: list[float] = []
        self.yt: list[float] = []
        self.sigma: list[float] = []
        self.pixel: list[float] = []

    def noise(self, j: int) -> np.ndarray | None:
        """Row ``j``'s draws (a view of its row of ``draws``), or None (no noise)."""
        return self.draws[j] if self.sigma[j] > 0.0 else None

    def frame(self, j: int, fps: float) -> Frame:
        """Row ``j`` as the :class:`Frame` its camera's :meth:`CameraModel.expose` makes."""
        n, k = self.n, self.index[j]
        return Frame(k, k / fps, self.ids[j], self.xt[j * n:(j + 1) * n],
                     self.yt[j * n:(j + 1) * n], self.noise(j), self.sigma[j], self.pixel[j])


def draw_rows(ex: Exposures, cams: Sequence[CameraModel], rows: Sequence[int],
              lib: Any = None) -> None:
    """The noise of row ``rows[k]`` of ``ex``, camera ``cams[k]``'s, in order: what its
    :meth:`CameraModel.expose` draws (``2 n`` standard normals from its generator), in
    place in ``ex.draws``. A numpy Generator's through numpy's own
    ``random_standard_normal_fill`` on its bit generator (the C function
    ``Generator.standard_normal`` calls: the same numbers and generator state, without
    its Python call; numpy's documented cffi route), every row in one call of the compiled
    kernel ``lib`` (``fm_normal_rows``); without the kernel, or a camera whose generator
    is not a numpy Generator (the ensemble's block of draws), by its ``standard_normal``."""
    if not cams:
        return
    n2 = 2 * ex.n
    d = ex.draws
    fill = _normal_fill()
    gen = np.random.Generator
    addrs: list[int] = []
    at: list[int] = []
    for cam, j in zip(cams, rows, strict=True):
        rng = cam.rng
        if lib is None or fill is None or type(rng) is not gen:
            d[j] = rng.standard_normal(n2)
            continue
        addrs.append(cam.bitgen_address())
        at.append(j)
    if addrs:  # numpy's buffers as the pointers (``ndarray.ctypes`` costs about 5 us a call)
        from sandbox.world.kernel import ffi as kffi

        lib.fm_normal_rows(kffi.cast("fm_normal_fill_fn", fill[2]),
                           kffi.from_buffer("uintptr_t[]", np.array(addrs, np.uintp)),
                           kffi.from_buffer("int[]", np.array(at, np.intc)), len(addrs), n2,
                           kffi.from_buffer("double[]", d))


#: (ffi, numpy's random_standard_normal_fill, its address); None: not there; False: not read
_FILL: Any = False


def _normal_fill() -> Any:
    global _FILL
    if _FILL is False:
        _FILL = None
        try:
            import importlib

            import cffi

            ffi = cffi.FFI()
            ffi.cdef("void random_standard_normal_fill(void *bitgen, intptr_t cnt, double *out);")
            # (numpy's Generator extension exports it: numpy.random's cffi example's route)
            lib = ffi.dlopen(importlib.import_module("numpy.random._generator").__file__)
            f = lib.random_standard_normal_fill
            _FILL = (ffi, f, int(ffi.cast("uintptr_t", f)))
        except (ImportError, OSError, AttributeError):  # then each Generator's own call
            pass
    return _FILL


class CameraModel:
    """Frame timing, latency, noise and quantisation of the synthetic camera.

    Parameters
    ----------
    camera : sandbox.params.Camera
        The ``camera`` parameter block.
    rng : numpy.random.Generator
        The run's generator (noise).
    prefill : bool
        Repeat the first exposure back in time so the first ticks have a measurement.
    """

    def __init__(self, camera: Any, rng: np.random.Generator, prefill: bool = True):
        self.fps = float(camera.fps)
        self.period_s = 1.0 / self.fps
        self.latency_frames = int(camera.latency_frames)
        self.pixel_size_m = float(camera.pixel_size_m)
        self.noise_std_m = float(camera.noise_std_m)
        self.rng = rng
        self.prefill = prefill
        self.next_index = 0
        self._frames: deque[Frame] = deque(maxlen=self.latency_frames + 1)
        # exposed, not yet made Frames: (Exposures, row), oldest first, at
        # most the deque's length (older ones would have left it); public, read-only by
        # convention (the ensemble's batched measurement reads the delivered one's row)
        self.due_rows: deque[tuple[Exposures, int]] = deque(maxlen=self.latency_frames + 1)
        self._bitgen: tuple[Any, Any] | None = None  # (rng, its bitgen_t *): draw_rows'

    @property
    def frames(self) -> deque[Frame]:
        """The last ``latency_frames + 1`` exposures, oldest first (the deque the camera
        keeps; rows exposed by :meth:`expose_row` made Frames first)."""
        if self.due_rows:
            fr, fps = self._frames, self.fps
            for ex, j in self.due_rows:
                fr.append(ex.frame(j, fps))
            self.due_rows.clear()
        return self._frames

    def bitgen_address(self) -> int:
        """The address of the generator's bit generator state (numpy's ``bitgen_t``, what
        :func:`draw_rows` gives numpy's ``random_standard_normal_fill``); kept while
        ``rng`` is the same object. Only for a numpy Generator."""
        bg = self._bitgen
        rng = self.rng
        if bg is None or bg[0] is not rng:
            bg = self._bitgen = (rng, int(_normal_fill()[0].cast(
                "uintptr_t", rng.bit_generator.cffi.bit_generator)))
        return bg[1]

    @property
    def next_frame_time_s(self) -> float:
        """Exposure time of the next frame, in s."""
        return self.next_index / self.fps

    def expose(self, index: int, ids: tuple[int, ...], xt: list, yt: list) -> Frame:
        """Exposure ``index`` of the marbles ``ids`` at true ``xt``, ``yt`` (m); its noise is
        drawn now, from the run's generator. Does not queue it (:meth:`capture` does)."""
        return Frame(index, index / self.fps, ids, xt, yt, self._noise(len(xt)),
                     self.noise_std_m, self.pixel_size_m)

    def _noise(self, n: int) -> np.ndarray | None:
        """A frame of ``n`` marbles' noise draws (x's, then y's), from the run's generator
        (:func:`draw_rows` draws an :class:`Exposures` row so, in place)."""
        return self.rng.standard_normal(2 * n) if self.noise_std_m > 0.0 and n else None

    def capture(self, ids: Sequence[int], x_m: Sequence[float], y_m: Sequence[float]) -> Frame:
        """Expose the next frame with the true positions at its exposure time."""
        xt = [float(v) for v in x_m]
        yt = [float(v) for v in y_m]
        ids = tuple(ids)
        if self.next_index == 0 and self.prefill:
            for k in range(-self.latency_frames, 0):
                self.frames.append(self.expose(k, ids, xt, yt))
        f = self.expose(self.next_index, ids, xt, yt)
        self.frames.append(f)
        self.next_index += 1
        return f

    def delivered_parts(self) -> tuple[tuple[int, ...], Sequence[float], Sequence[float],
                                       np.ndarray | None, float, float] | None:
        """What :attr:`delivered` is made of, without making a Frame of a row: its marble
        ids, true x and y (m) as given, noise draws (x's, then y's, or None), noise std and
        pixel size (m) (:class:`Frame`'s public fields); None when none is delivered yet."""
        due, back = self.due_rows, self.latency_frames + 1
        if len(due) >= back:
            ex, j = due[-back]
            n = ex.n
            return (ex.ids[j], ex.xt[j * n:(j + 1) * n], ex.yt[j * n:(j + 1) * n], ex.noise(j),
                    ex.sigma[j], ex.pixel[j])
        fr = self._frames
        i = len(fr) + len(due) - back  # the deque's entry once the rows are appended
        if i < 0:
            return None
        f = fr[i]
        return f.ids, f.x_true_list_m, f.y_true_list_m, f.noise, f.sigma_m, f.pixel_m

    @property
    def newest(self) -> Frame | None:
        """The newest exposure (not yet delivered when ``latency_frames > 0``)."""
        return self.frames[-1] if self.frames else None

    @property
    def delivered(self) -> Frame | None:
        """The frame the controller sees now (exposed ``latency_frames`` frames ago)."""
        if len(self.frames) < self.latency_frames + 1:
            return None
        return self.frames[0]

    def measurement(self, ids: Sequence[int]) -> Measurement:
        """The delivered frame as a :class:`~sandbox.control.plant.Measurement`.

        ``x_m``/``y_m`` are in the order of ``ids`` (NaN for a marble not in that frame).
        ``valid`` is False only when no frame has been delivered yet.
        """
        f = self.delivered
        n = len(ids)
        if f is None:
            nan = np.full(n, np.nan)
            return Measurement(t_s=math.nan, x_m=nan, valid=False, y_m=nan.copy())
        if tuple(ids) == f.ids:
            return Measurement(t_s=f.t_s, x_m=f.x_m.copy(), valid=True, y_m=f.y_m.copy())
        pos = {i: k for k, i in enumerate(f.ids)}
        x = np.full(n, np.nan)
        y = np.full(n, np.nan)
        for j, i in enumerate(ids):
            k = pos.get(i)
            if k is not None:
                x[j], y[j] = f.x_m[k], f.y_m[k]
        return Measurement(t_s=f.t_s, x_m=x, valid=True, y_m=y)

    def snapshot(self) -> dict[str, Any]:
        """State as plain values (frames are immutable, so a shallow copy suffices)."""
        return dict(next_index=self.next_index, frames=list(self.frames))

    def restore(self, s: dict[str, Any]) -> None:
        """Return to a :meth:`snapshot`."""
        self.next_index = s["next_index"]
        self.due_rows.clear()
        self._frames = deque(s["frames"], maxlen=self.latency_frames + 1)


# -- parameter block camera.* (see sandbox.blocks) ------------------------------------------------

from dataclasses import dataclass  # noqa: E402

from sandbox.params import Block, p, register_block  # noqa: E402


@register_block("camera")
@dataclass(frozen=True)
class Camera(Block):
    """The camera model: what the controller sees."""

    fps: float = p(30.0, "1/s", "frame rate (the control rate)", "issue 3 default", 1.0, 10000.0)
    latency_frames: int = p(
        1,
        "1",
        "frames between exposure and the controller seeing it",
        "physics notes reference model",
        0,
        100,
    )
    pixel_size_m: float = p(
        1.0e-4,
        "m",
        "pixel size on the water (positions are quantised)",
        "chosen: 640 px over 64 mm",
        0.0,
        1e-2,
    )
    noise_std_m: float = p(
        0.2e-3, "m", "Gaussian position noise (1 sigma)", "physics notes reference model", 0.0, 1e-2
    )
    # rendered camera (issue 17): the world renders each frame and hardware/'s tracker
    # measures it (noise_std_m and pixel_size_m are then not used)
    model: str = p(
        "ideal",
        "",
        "ideal: truth + Gaussian noise + quantisation; rendered: an image per frame, "
        "measured by the rig's tracker",
        "ideal is the physics notes' reference model",
        choices=("ideal", "rendered"),
    )
    image_width_px: int = p(
        1024, "px", "rendered image width (the whole channel)", "the emulator's 1024 x 128", 16,
        8192,
    )
    image_height_px: int = p(128, "px", "rendered image height", "the emulator's", 16, 8192)
    image_noise_std: float = p(
        3.0, "grey levels", "sensor noise of the rendered image", "the emulator's default",
        0.0, 100.0,
    )
    optics_blur_px: float = p(
        0.8, "px", "optical blur (Gaussian sigma)", "the emulator's default", 0.0, 20.0
    )
    exposure_s: float = p(
        0.0,
        "s",
        "exposure time: a moving marble is smeared over v t_exp (0 = instantaneous)",
        "rig preset 10 ms: a webcam's auto exposure indoors (1/100 s)",
        0.0,
        1.0,
    )
    jitter_std_s: float = p(
        0.0,
        "s",
        "frame-time jitter: each exposure happens at t_k + N(0, jitter) (1 sigma)",
        "rig preset 2 ms: USB webcam frame timing, order of magnitude",
        0.0,
        0.1,
    )
    drop_prob: float = p(
        0.0,
        "1",
        "probability that a frame is dropped (the loop holds its command)",
        "rig preset 1 %: estimate",
        0.0,
        1.0,
        hi_open=True,
    )
