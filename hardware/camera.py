"""Frame sources: a real camera, a recorded video, a synthetic camera and a TCP stream.

Every source implements :class:`FrameSource`: ``read(timeout_s)`` returns the next
:class:`Frame` (or ``None`` when no new frame arrived within the timeout) and ``close()``
releases it; sources are context managers.

* :class:`OpenCVCamera` -- a V4L2 device or a network stream through ``cv2.VideoCapture``.
  A grabber thread keeps only the newest frame, so buffered (stale) images never add latency.
* :class:`VideoFileSource` -- the frames of a recorded video, timed ``index / fps``.
* :class:`SyntheticCamera` -- renders the simulated pool with sensor noise, optical blur, a
  lighting gradient and optionally dropped frames, so the real tracker runs on frames.
* :class:`TcpFrameSource` / :class:`TcpFrameServer` -- frames sent by an emulator process.

:func:`open_source` turns a ``--camera`` command-line spec into one of these.

TCP framing (all little-endian): a 24-byte header ``<dIIII`` = ``t_s`` (float64, s),
``index``, ``H``, ``W``, ``C`` (uint32), followed by ``H*W*C`` bytes of uint8 image data in
row-major order (``C == 1`` is a grey image of shape ``(H, W)``).
"""

from __future__ import annotations

import math
import os
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Protocol, Self, runtime_checkable

import cv2
import numpy as np

from sandbox.errors import ConfigError, HardwareError, ParameterError, check_range

__all__ = [
    "Frame",
    "FrameSource",
    "OpenCVCamera",
    "VideoFileSource",
    "SyntheticCamera",
    "TcpFrameServer",
    "TcpFrameSource",
    "open_source",
    "TCP_HEADER",
]

#: Header of one frame on the TCP stream: t_s, index, H, W, C.
TCP_HEADER = struct.Struct("<dIIII")
_MAX_FRAME_BYTES = 64 * 1024 * 1024
_VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov")


@dataclass(frozen=True, slots=True)
class Frame:
    """One camera image with its time stamp.

    Attributes
    ----------
    t_s : float
        Time the frame was captured, in s, on the clock of the source (simulated time for a
        synthetic camera or a video file, the injected clock for a live camera).
    image : numpy.ndarray
        ``(H, W, 3)`` uint8 BGR or ``(H, W)`` uint8 grey image.
    index : int
        Frame sequence number of the source (gaps mean dropped or skipped frames).
    """

    t_s: float
    image: np.ndarray
    index: int


@runtime_checkable
class FrameSource(Protocol):
    """What every camera-like source provides."""

    def read(self, timeout_s: float) -> Frame | None:
        """Return the next new frame, or ``None`` if none arrived within ``timeout_s`` s."""
        ...

    def close(self) -> None:
        """Release the device, file or connection (idempotent)."""
        ...

    def __enter__(self) -> FrameSource: ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...


class _SourceBase:
    """Context-manager plumbing shared by the sources."""

    def close(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _check_timeout(timeout_s: float) -> float:
    return check_range("timeout_s", timeout_s, "s", lo=0.0)


class _LatestFrame:
    """A one-slot mailbox: a producer thread overwrites, ``get`` returns each frame once."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._frame: Frame | None = None
        self._fresh = False
        self._error: str | None = None
        self.n_put = 0

    def put(self, frame: Frame) -> None:
        with self._cond:
            self._frame = frame
            self._fresh = True
            self.n_put += 1
            self._cond.notify_all()

    def fail(self, message: str) -> None:
        with self._cond:
            if self._error is None:
                self._error = message
            self._cond.notify_all()

    def get(self, timeout_s: float) -> Frame | None:
        with self._cond:
            if not self._fresh and self._error is None:
                self._cond.wait_for(lambda: self._fresh or self._error is not None, timeout_s)
            if self._fresh:
                self._fresh = False
                return self._frame
            if self._error is not None:
                raise HardwareError(self._error)
            return None


# --------------------------------------------------------------------------- OpenCV camera


def _open_capture(device: int | str, api: int) -> cv2.VideoCapture:
    """Open a ``cv2.VideoCapture`` (a seam for tests, which replace it with a fake).

    OpenCV's own warnings ("can't open camera by index") are silenced while it opens: a
    failure is reported once, as one line, by the caller.
    """
    log = getattr(getattr(cv2, "utils", None), "logging", None)
    old = None
    if log is not None:
        old = log.getLogLevel()
        log.setLogLevel(log.LOG_LEVEL_ERROR)
    try:
        return cv2.VideoCapture(device, api)
    finally:
        if log is not None and old is not None:
            log.setLogLevel(old)


class OpenCVCamera(_SourceBase):
    """A live camera (V4L2 device number or stream URL) read by a grabber thread.

    The thread calls ``grab()`` as fast as the device delivers, stamps each frame with
    ``clock()`` right after ``grab()`` returns and keeps only the newest one, so ``read``
    never returns a stale buffered image; every frame is returned at most once.

    Parameters
    ----------
    device : int or str
        Device number (``0`` is ``/dev/video0``; ``CAP_V4L2`` is forced on Linux) or a URL /
        device path understood by OpenCV.
    width, height : int, optional
        Requested frame size in pixels.
    fps : float, optional
        Requested frame rate in frames/s.
    exposure : float, optional
        Manual exposure in the driver's units (V4L2: 100 us steps); auto exposure is turned
        off when given. A short fixed exposure avoids motion blur and frame-rate drops.
    clock : callable, optional
        Returns the time in s used to stamp frames (default ``time.monotonic``).
    max_failures : int, optional
        Consecutive failed grabs after which the camera counts as lost (default 50).

    Raises
    ------
    HardwareError
        If the device cannot be opened or refuses a requested setting.
    """

    def __init__(
        self,
        device: int | str,
        *,
        width: int | None = None,
        height: int | None = None,
        fps: float | None = None,
        exposure: float | None = None,
        clock: Callable[[], float] = time.monotonic,
        max_failures: int = 50,
    ) -> None:
        self.device = device
        self._clock = clock
        self._max_failures = int(max_failures)
        if isinstance(device, int) and sys.platform.startswith("linux"):
            api = cv2.CAP_V4L2
        else:
            api = cv2.CAP_ANY
        self._cap = _open_capture(device, api)
        if self._cap is None or not self._cap.isOpened():
            self._release()
            where = (f" (/dev/video{device}: no such device)"
                     if isinstance(device, int) and sys.platform.startswith("linux")
                     and not os.path.exists(f"/dev/video{device}") else "")
            raise HardwareError(f"camera {device!r} cannot be opened{where}")
        settings: list[tuple[str, int, float]] = []
        if width is not None:
            settings.append(("width", cv2.CAP_PROP_FRAME_WIDTH, int(width)))
        if height is not None:
            settings.append(("height", cv2.CAP_PROP_FRAME_HEIGHT, int(height)))
        if fps is not None:
            settings.append(("fps", cv2.CAP_PROP_FPS, float(fps)))
        if exposure is not None:
            # V4L2: 1 = manual exposure, 3 = aperture priority (auto)
            settings.append(("auto_exposure", cv2.CAP_PROP_AUTO_EXPOSURE, 1))
            settings.append(("exposure", cv2.CAP_PROP_EXPOSURE, float(exposure)))
        for name, prop, value in settings:
            if not self._cap.set(prop, value):
                self._release()
                raise HardwareError(f"camera {device!r} refused {name} = {value!r}")
        # best effort: a one-frame driver buffer (not every backend supports it)
        self._cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        self._slot = _LatestFrame()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._grab_loop, name="camera-grabber", daemon=True)
        self._thread.start()

    def _grab_loop(self) -> None:
        index = 0
        failures = 0
        while not self._stop.is_set():
            try:
                ok = self._cap.grab()
                t_s = float(self._clock())
                image = self._cap.retrieve()[1] if ok else None
            except cv2.error as exc:  # pragma: no cover - driver dependent
                self._slot.fail(f"camera {self.device!r} failed: {str(exc).splitlines()[0]}")
                return
            if not ok or image is None:
                failures += 1
                if failures >= self._max_failures:
                    self._slot.fail(f"camera {self.device!r} lost: {failures} failed grabs")
                    return
                self._stop.wait(0.002)
                continue
            failures = 0
            self._slot.put(Frame(t_s, image, index))
            index += 1

    @property
    def frames_grabbed(self) -> int:
        """Number of frames the grabber thread has received so far."""
        return self._slot.n_put

    def read(self, timeout_s: float) -> Frame | None:
        """Return the newest frame not returned before, waiting up to ``timeout_s`` s.

        Raises
        ------
        HardwareError
            If the camera was lost (too many failed grabs) and no new frame is pending.
        """
        return self._slot.get(_check_timeout(timeout_s))

    def _release(self) -> None:
        if self._cap is not None:
            self._cap.release()

    def close(self) -> None:
        """Stop the grabber thread and release the device (idempotent)."""
        stop = getattr(self, "_stop", None)
        if stop is not None and not stop.is_set():
            stop.set()
            self._thread.join(timeout=2.0)
            self._release()


# --------------------------------------------------------------------------- video file


class VideoFileSource(_SourceBase):
    """The frames of a recorded video, timed ``t_s = index / fps``.

    ``read`` returns the next frame immediately (the timeout is not used) and ``None`` once
    the file is exhausted (see :attr:`exhausted`).

    Parameters
    ----------
    path : str or os.PathLike
        Video file.
    fps : float, optional
        Frame rate in frames/s; default the rate stored in the file.

    Raises
    ------
    ConfigError
        If the file does not exist, cannot be decoded or has no usable frame rate.
    """

    def __init__(self, path: str | os.PathLike[str], *, fps: float | None = None) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise ConfigError(f"video file {str(self.path)!r} not found")
        self._cap = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            self._cap.release()
            raise ConfigError(f"video file {str(self.path)!r} cannot be decoded")
        if fps is None:
            fps = float(self._cap.get(cv2.CAP_PROP_FPS))
            if not math.isfinite(fps) or fps <= 0:
                self._cap.release()
                raise ConfigError(f"video file {str(self.path)!r} has no frame rate: pass fps")
        self.fps = check_range("fps", fps, "1/s", lo=0.0, lo_open=True)
        self._index = 0
        self.exhausted = False

    def read(self, timeout_s: float = 0.0) -> Frame | None:
        """Return the next frame of the file, or ``None`` at the end."""
        _check_timeout(timeout_s)
        if self.exhausted:
            return None
        ok, image = self._cap.read()
        if not ok or image is None:
            self.exhausted = True
            return None
        frame = Frame(self._index / self.fps, image, self._index)
        self._index += 1
        return frame

    def close(self) -> None:
        """Release the file (idempotent)."""
        self._cap.release()
        self.exhausted = True


# --------------------------------------------------------------------------- synthetic camera


class SyntheticCamera(_SourceBase):
    """A simulated camera: renders the pool and adds the defects of a real one.

    Each frame is ``render(t_s)`` (the scene, ``(H, W)`` or ``(H, W, 3)``, uint8 or float
    grey levels in [0, 255]), then Gaussian blur of ``blur_px`` (optics), a linear lighting
    gain along u from ``1 - lighting_gradient/2`` (left) to ``1 + lighting_gradient/2``
    (right), and Gaussian sensor noise of ``noise_std`` grey levels; the result is clipped
    and cast to uint8.

    Timing: without a clock, frame ``k`` has ``t_s = k / fps`` and each ``read`` returns the
    next one (simulated time). With a clock, frames are exposed at ``t0 + k / fps`` (``t0`` is
    the clock at construction); ``read`` returns the newest due frame not returned yet, and
    waits for the next one with ``sleep`` if it is due within the timeout.

    A dropped frame (probability ``drop_prob``) is never delivered: without a clock that
    ``read`` returns ``None``; the frame indices of delivered frames show the gap.

    Parameters
    ----------
    render : callable
        ``render(t_s) -> image``.
    fps : float
        Frame rate in frames/s.
    rng : numpy.random.Generator
        Source of noise and drops (the camera is deterministic for a seed).
    noise_std : float
        Standard deviation of the sensor noise in grey levels.
    blur_px : float
        Standard deviation of the Gaussian blur in pixels (0 for none).
    lighting_gradient : float
        Relative change of brightness across the image width (0 for uniform lighting).
    drop_prob : float
        Probability in [0, 1) that a frame is dropped.
    clock : callable, optional
        Returns the time in s; ``None`` for simulated time.
    sleep : callable, optional
        ``sleep(dt_s)`` used to wait for the next frame with a clock (default
        ``time.sleep``; pass the advance function of a fake clock in simulation).
    """

    def __init__(
        self,
        render: Callable[[float], np.ndarray],
        *,
        fps: float = 30.0,
        rng: np.random.Generator,
        noise_std: float = 3.0,
        blur_px: float = 0.8,
        lighting_gradient: float = 0.1,
        drop_prob: float = 0.0,
        clock: Callable[[], float] | None = None,
        sleep: Callable[[float], None] | None = None,
    ) -> None:
        if not isinstance(rng, np.random.Generator):
            raise ParameterError("rng", type(rng).__name__, "", "a numpy.random.Generator")
        self._render = render
        self.fps = check_range("fps", fps, "1/s", lo=0.0, lo_open=True)
        self._rng = rng
        self.noise_std = check_range("noise_std", noise_std, "grey levels", lo=0.0)
        self.blur_px = check_range("blur_px", blur_px, "px", lo=0.0)
        self.lighting_gradient = check_range("lighting_gradient", lighting_gradient, "1", -2, 2)
        self.drop_prob = check_range("drop_prob", drop_prob, "1", lo=0.0, hi=1.0, hi_open=True)
        self._clock = clock
        self._sleep = sleep if sleep is not None else time.sleep
        self._t0 = float(clock()) if clock is not None else 0.0
        self._next_index = 0
        self._gain: np.ndarray | None = None
        self._closed = False

    def _gain_map(self, shape: tuple[int, ...]) -> np.ndarray:
        if self._gain is None or self._gain.shape[:2] != shape[:2]:
            w = shape[1]
            u = np.arange(w, dtype=np.float32) / max(w - 1, 1)
            g = (1.0 - 0.5 * self.lighting_gradient + self.lighting_gradient * u).astype(np.float32)
            self._gain = g[None, :, None] if len(shape) == 3 else g[None, :]
        return self._gain

    def make_image(self, t_s: float) -> np.ndarray:
        """Render the scene at ``t_s`` s and apply blur, lighting and noise (uint8)."""
        img = np.asarray(self._render(float(t_s)), dtype=np.float32)
        if img.ndim not in (2, 3):
            raise ParameterError("render(t_s).shape", img.shape, "", "(H, W) or (H, W, C)")
        if self.blur_px > 0:
            img = np.asarray(cv2.GaussianBlur(img, (0, 0), self.blur_px), dtype=np.float32)
        if self.lighting_gradient != 0:
            img *= self._gain_map(img.shape)
        if self.noise_std > 0:
            img += self.noise_std * self._rng.standard_normal(img.shape, dtype=np.float32)
        np.clip(img, 0.0, 255.0, out=img)
        return np.rint(img, out=img).astype(np.uint8)

    def _dropped(self) -> bool:
        return self.drop_prob > 0 and bool(self._rng.random() < self.drop_prob)

    def read(self, timeout_s: float = 0.0) -> Frame | None:
        """Return the next frame (see the class docstring for timing and drops)."""
        timeout_s = _check_timeout(timeout_s)
        if self._closed:
            raise HardwareError("synthetic camera is closed")
        if self._clock is None:
            k = self._next_index
            self._next_index += 1
            if self._dropped():
                return None
            t_s = k / self.fps
            return Frame(t_s, self.make_image(t_s), k)
        deadline = float(self._clock()) + timeout_s
        while True:
            now = float(self._clock())
            due = math.floor((now - self._t0) * self.fps + 1e-9)
            if due >= self._next_index:
                # skip to the newest due frame; older ones were overwritten in the camera
                k = due
                self._next_index = due + 1
                if not self._dropped():
                    t_s = self._t0 + k / self.fps
                    return Frame(t_s, self.make_image(t_s), k)
                continue
            t_next = self._t0 + self._next_index / self.fps
            if t_next > deadline:
                return None
            self._sleep(max(t_next - now, 0.0))

    def close(self) -> None:
        """Mark the camera closed (further reads raise :class:`HardwareError`)."""
        self._closed = True


# --------------------------------------------------------------------------- TCP stream


def _pack_frame(frame: Frame) -> bytes:
    img = np.ascontiguousarray(frame.image, dtype=np.uint8)
    if img.ndim == 2:
        h, w, c = img.shape[0], img.shape[1], 1
    elif img.ndim == 3:
        h, w, c = img.shape
    else:
        raise ParameterError("frame.image.ndim", img.ndim, "", "2 or 3")
    return TCP_HEADER.pack(float(frame.t_s), int(frame.index), h, w, c) + img.tobytes()


class TcpFrameServer(_SourceBase):
    """Sends frames to the clients of a TCP socket (the emulator's side of the stream).

    Parameters
    ----------
    host : str
        Address to bind, e.g. ``"127.0.0.1"``.
    port : int
        Port to bind; 0 picks a free one (read it back from :attr:`port`).
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self.host = host
        try:
            self._sock = socket.create_server((host, int(port)))
        except OSError as exc:
            raise HardwareError(f"cannot listen on tcp://{host}:{port}: {exc.strerror}") from None
        self.port: int = self._sock.getsockname()[1]
        self._sock.settimeout(0.1)
        self._clients: list[socket.socket] = []
        self._lock = threading.Lock()
        self._new_client = threading.Condition(self._lock)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._accept_loop, name="frame-server", daemon=True)
        self._thread.start()

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._clients.append(conn)
                self._new_client.notify_all()

    def wait_for_client(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` s until at least one client is connected."""
        with self._lock:
            return self._new_client.wait_for(lambda: bool(self._clients), timeout_s)

    def send(self, frame: Frame) -> int:
        """Send ``frame`` to every connected client; return how many received it.

        Clients whose connection fails are dropped.
        """
        data = _pack_frame(frame)
        with self._lock:
            clients = list(self._clients)
        sent = 0
        for conn in clients:
            try:
                conn.sendall(data)
                sent += 1
            except OSError:
                with self._lock:
                    if conn in self._clients:
                        self._clients.remove(conn)
                conn.close()
        return sent

    def close(self) -> None:
        """Stop accepting, disconnect every client and close the socket (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._sock.close()
        self._thread.join(timeout=2.0)
        with self._lock:
            for conn in self._clients:
                conn.close()
            self._clients.clear()


class TcpFrameSource(_SourceBase):
    """Client of a :class:`TcpFrameServer`; a reader thread keeps only the newest frame.

    Parameters
    ----------
    host : str
        Server address.
    port : int
        Server port.
    connect_timeout_s : float
        Time allowed for the connection, in s.

    Raises
    ------
    HardwareError
        If the connection fails; ``read`` raises it when the stream is closed or corrupt.
    """

    def __init__(self, host: str, port: int, *, connect_timeout_s: float = 2.0) -> None:
        self.address = f"tcp://{host}:{port}"
        try:
            self._sock = socket.create_connection((host, int(port)), timeout=connect_timeout_s)
        except OSError as exc:
            reason = exc.strerror or type(exc).__name__
            raise HardwareError(f"camera stream {self.address} cannot connect: {reason}") from None
        self._sock.settimeout(None)
        self._slot = _LatestFrame()
        self._closing = False
        self._thread = threading.Thread(target=self._read_loop, name="frame-client", daemon=True)
        self._thread.start()

    def _recv_exact(self, n: int) -> bytearray | None:
        out = bytearray(n)
        view = memoryview(out)
        got = 0
        while got < n:
            k = self._sock.recv_into(view[got:], n - got)
            if k == 0:
                return None
            got += k
        return out

    def _read_loop(self) -> None:
        try:
            while True:
                head = self._recv_exact(TCP_HEADER.size)
                if head is None:
                    break
                t_s, index, h, w, c = TCP_HEADER.unpack(head)
                size = h * w * c
                if c not in (1, 3, 4) or size == 0 or size > _MAX_FRAME_BYTES:
                    self._slot.fail(f"camera stream {self.address}: bad frame header")
                    return
                payload = self._recv_exact(size)
                if payload is None:
                    break
                img = np.frombuffer(payload, dtype=np.uint8)
                img = img.reshape((h, w) if c == 1 else (h, w, c))
                self._slot.put(Frame(t_s, img, index))
        except OSError:
            pass
        if not self._closing:
            self._slot.fail(f"camera stream {self.address} closed")

    def read(self, timeout_s: float) -> Frame | None:
        """Return the newest frame not returned before, waiting up to ``timeout_s`` s.

        Raises
        ------
        HardwareError
            If the stream was closed by the server or corrupt and no new frame is pending.
        """
        return self._slot.get(_check_timeout(timeout_s))

    def close(self) -> None:
        """Close the connection and stop the reader thread (idempotent)."""
        if self._closing:
            return
        self._closing = True
        try:
            self._sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._sock.close()
        self._thread.join(timeout=2.0)


# --------------------------------------------------------------------------- spec parsing


def open_source(
    spec: str,
    *,
    width: int | None = None,
    height: int | None = None,
    fps: float | None = None,
    exposure: float | None = None,
    clock: Callable[[], float] = time.monotonic,
    connect_timeout_s: float = 2.0,
) -> FrameSource:
    """Open the frame source named by a ``--camera`` spec.

    Parameters
    ----------
    spec : str
        * ``"0"``, ``"1"``... or ``"/dev/videoN"`` -- a V4L2 camera (:class:`OpenCVCamera`);
        * ``"file:PATH"`` or a path ending in .mp4/.avi/.mkv/.mov -- :class:`VideoFileSource`;
        * ``"http://..."``, ``"https://..."``, ``"rtsp://..."`` -- a network camera;
        * ``"tcp://HOST:PORT"`` -- frames from an emulator (:class:`TcpFrameSource`).
    width, height, fps, exposure, clock
        Passed to :class:`OpenCVCamera` (``fps`` also to :class:`VideoFileSource`).
    connect_timeout_s : float
        Connection timeout for ``tcp://`` in s.

    Raises
    ------
    ConfigError
        If the spec is not understood or a video file is missing.
    HardwareError
        If the camera or stream cannot be opened.
    """
    s = str(spec).strip()
    cam_kw: dict[str, Any] = dict(
        width=width, height=height, fps=fps, exposure=exposure, clock=clock
    )
    if s.isdigit():
        return OpenCVCamera(int(s), **cam_kw)
    low = s.lower()
    if low.startswith("file:"):
        path = s[5:]
        if path.startswith("//"):
            path = path[2:]
        if not path:
            raise ConfigError(f"camera spec {spec!r}: empty file path")
        return VideoFileSource(path, fps=fps)
    if low.endswith(_VIDEO_SUFFIXES) and "://" not in low:
        return VideoFileSource(s, fps=fps)
    if low.startswith(("http://", "https://", "rtsp://")):
        return OpenCVCamera(s, **cam_kw)
    if low.startswith("/dev/video"):
        return OpenCVCamera(s, **cam_kw)
    if low.startswith("tcp://"):
        host, sep, port = s[6:].rstrip("/").rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ConfigError(f"camera spec {spec!r}: expected tcp://HOST:PORT")
        return TcpFrameSource(host.strip("[]"), int(port), connect_timeout_s=connect_timeout_s)
    raise ConfigError(
        f"camera spec {spec!r} not understood: use a device number, file:PATH, *.mp4/*.avi, "
        "http(s)://, rtsp:// or tcp://HOST:PORT"
    )
