"""Frame sources: synthetic camera, video file, TCP stream, OpenCV camera (faked), specs."""

from __future__ import annotations

import itertools
import socket
import sys
import threading

import cv2
import numpy as np
import pytest

import hardware.camera as camera
from hardware.camera import (
    Frame,
    FrameSource,
    OpenCVCamera,
    SyntheticCamera,
    TcpFrameServer,
    TcpFrameSource,
    VideoFileSource,
    open_source,
)
from sandbox.errors import ConfigError, HardwareError, ParameterError

try:  # tests/hardware may become a package
    from ._frames import scene
except ImportError:
    from _frames import scene

TIMEOUT_S = 2.0  # upper bound for anything that waits on a thread or socket


def render_disc(t_s: float) -> np.ndarray:
    return scene((60, 80), [[20.0 + 100.0 * t_s, 30.0]], radius_px=5.0)


class FakeClock:
    """Simulated time: ``sleep`` advances it."""

    def __init__(self, t_s: float = 10.0) -> None:
        self.t_s = t_s
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.t_s

    def sleep(self, dt_s: float) -> None:
        self.sleeps.append(dt_s)
        self.t_s += dt_s


# --------------------------------------------------------------------------- synthetic


def test_synthetic_camera_is_deterministic_for_a_seed():
    def frames(seed):
        cam = SyntheticCamera(render_disc, rng=np.random.default_rng(seed), drop_prob=0.3)
        return [cam.read(0.0) for _ in range(10)]

    a, b, c = frames(1), frames(1), frames(2)
    assert [f is None for f in a] == [f is None for f in b]
    for fa, fb in zip(a, b, strict=True):
        if fa is not None:
            assert fa.index == fb.index and fa.t_s == fb.t_s
            np.testing.assert_array_equal(fa.image, fb.image)
    assert any(
        fa is None or fc is None or not np.array_equal(fa.image, fc.image)
        for fa, fc in zip(a, c, strict=True)
    )


def test_synthetic_camera_simulated_time_and_drops():
    cam = SyntheticCamera(render_disc, fps=50.0, rng=np.random.default_rng(3), drop_prob=0.4)
    assert isinstance(cam, FrameSource)
    got = [cam.read(0.0) for _ in range(40)]
    delivered = [f for f in got if f is not None]
    assert 10 < len(delivered) < 35  # about 60 % delivered
    for f in delivered:
        assert f.t_s == pytest.approx(f.index / 50.0)
        assert f.image.dtype == np.uint8 and f.image.shape == (60, 80)
    # indices of delivered frames are the positions in the call sequence: drops leave gaps
    assert [f.index for f in delivered] == [k for k, f in enumerate(got) if f is not None]


def test_synthetic_camera_defects():
    flat = lambda t: np.full((40, 100, 3), 100.0)  # noqa: E731
    noisy = (
        SyntheticCamera(
            flat, rng=np.random.default_rng(4), noise_std=5.0, blur_px=0.0, lighting_gradient=0.0
        )
        .read()
        .image
    )
    assert noisy.shape == (40, 100, 3)
    assert noisy.std() == pytest.approx(5.0, rel=0.1) and noisy.mean() == pytest.approx(
        100, abs=0.5
    )
    lit = (
        SyntheticCamera(
            flat, rng=np.random.default_rng(4), noise_std=0.0, blur_px=0.0, lighting_gradient=0.2
        )
        .read()
        .image
    )
    assert lit[:, 0].mean() == pytest.approx(90, abs=0.6)  # gain 0.9 on the left
    assert lit[:, -1].mean() == pytest.approx(110, abs=0.6)  # gain 1.1 on the right
    edge = lambda t: np.where(np.arange(20)[None, :] < 10, 0.0, 200.0).repeat(5, 0)  # noqa: E731
    sharp = SyntheticCamera(edge, rng=np.random.default_rng(5), noise_std=0, blur_px=0.0)
    blurred = SyntheticCamera(edge, rng=np.random.default_rng(5), noise_std=0, blur_px=1.5)
    assert sharp.read().image[2, 9] == 0 and blurred.read().image[2, 9] > 30


def test_synthetic_camera_with_clock_returns_newest_due_frame():
    clock = FakeClock(10.0)
    cam = SyntheticCamera(
        render_disc, fps=10.0, rng=np.random.default_rng(6), clock=clock, sleep=clock.sleep
    )
    f0 = cam.read(0.0)
    assert f0 is not None and f0.index == 0 and f0.t_s == pytest.approx(10.0)
    # next frame due at 10.1 s: not within a 50 ms timeout...
    assert cam.read(0.05) is None
    # ...but within 200 ms: the camera waits (on the fake clock) and returns it
    f1 = cam.read(0.2)
    assert f1 is not None and f1.index == 1 and f1.t_s == pytest.approx(10.1)
    assert clock.t_s == pytest.approx(10.1)
    clock.t_s = 10.55  # frames 2..5 became due; only the newest is returned
    f5 = cam.read(0.0)
    assert f5 is not None and f5.index == 5 and f5.t_s == pytest.approx(10.5)
    cam.close()
    with pytest.raises(HardwareError):
        cam.read(0.0)


def test_synthetic_camera_checks_parameters():
    with pytest.raises(ParameterError, match="rng"):
        SyntheticCamera(render_disc, rng=np.random.RandomState(0))  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="drop_prob"):
        SyntheticCamera(render_disc, rng=np.random.default_rng(0), drop_prob=1.0)
    with pytest.raises(ParameterError, match="fps"):
        SyntheticCamera(render_disc, rng=np.random.default_rng(0), fps=0.0)


# --------------------------------------------------------------------------- video file


@pytest.fixture
def video_path(tmp_path):
    path = tmp_path / "run.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (80, 60))
    if not writer.isOpened():
        pytest.skip("this OpenCV build cannot write MJPG/AVI")
    for k in range(5):
        img = np.full((60, 80, 3), 40 * k, np.uint8)
        writer.write(img)
    writer.release()
    return path


def test_video_file_frames_and_times(video_path):
    with open_source(str(video_path)) as src:
        assert isinstance(src, VideoFileSource) and src.fps == pytest.approx(25.0)
        frames = []
        while (f := src.read(0.0)) is not None:
            frames.append(f)
        assert src.exhausted and src.read(0.0) is None
    assert [f.index for f in frames] == [0, 1, 2, 3, 4]
    assert [f.t_s for f in frames] == pytest.approx([0.0, 0.04, 0.08, 0.12, 0.16])
    assert frames[3].image.shape == (60, 80, 3)
    assert frames[3].image.mean() == pytest.approx(120, abs=3)


def test_video_file_fps_override_and_file_prefix(video_path):
    with open_source(f"file:{video_path}", fps=100.0) as src:
        src.read(0.0)
        assert src.read(0.0).t_s == pytest.approx(0.01)


@pytest.mark.parametrize("spec", ["nonexistent.mp4", "file:/no/such/dir/run.avi"])
def test_missing_video_raises_one_line_error(spec):
    with pytest.raises((ConfigError, HardwareError)) as err:
        open_source(spec)
    assert "\n" not in str(err.value) and "not found" in str(err.value)


def test_undecodable_video_raises_config_error(tmp_path):
    bad = tmp_path / "junk.mp4"
    bad.write_bytes(b"not a video at all" * 10)
    with pytest.raises(ConfigError) as err:
        VideoFileSource(bad)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("spec", ["camera-zero", "tcp://localhost", "tcp://:80", "ftp://x/y"])
def test_unknown_spec_raises_one_line_config_error(spec):
    with pytest.raises(ConfigError) as err:
        open_source(spec)
    assert "\n" not in str(err.value) and repr(spec) in str(err.value)


# --------------------------------------------------------------------------- TCP stream


def test_tcp_round_trip_bgr_and_gray():
    with TcpFrameServer("127.0.0.1", 0) as server:
        assert server.port > 0
        with open_source(f"tcp://127.0.0.1:{server.port}") as src:
            assert isinstance(src, TcpFrameSource)
            assert server.wait_for_client(TIMEOUT_S)
            rng = np.random.default_rng(9)
            bgr = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
            gray = rng.integers(0, 256, (30, 20), dtype=np.uint8)
            assert server.send(Frame(1.25, bgr, 7)) == 1
            got = src.read(TIMEOUT_S)
            assert got is not None and got.t_s == 1.25 and got.index == 7
            np.testing.assert_array_equal(got.image, bgr)
            server.send(Frame(1.5, gray, 8))
            got = src.read(TIMEOUT_S)
            assert got is not None and got.index == 8 and got.image.shape == (30, 20)
            np.testing.assert_array_equal(got.image, gray)
            # each frame is returned once
            assert src.read(0.05) is None


def test_tcp_source_keeps_newest_frame_and_reports_closed_stream():
    server = TcpFrameServer("127.0.0.1", 0)
    src = TcpFrameSource("127.0.0.1", server.port)
    try:
        assert server.wait_for_client(TIMEOUT_S)
        img = np.zeros((8, 8), np.uint8)
        for k in range(20):
            server.send(Frame(k / 30, img, k))
        server.close()  # the stream ends after frame 19
        indices = []
        with pytest.raises(HardwareError, match="closed"):
            for _ in range(25):
                f = src.read(TIMEOUT_S)
                assert f is not None
                indices.append(f.index)
        assert indices and indices[-1] == 19
        assert indices == sorted(set(indices))  # strictly increasing: no frame twice
    finally:
        src.close()
        server.close()


def test_tcp_connect_refused_raises_hardware_error():
    with socket.socket() as s:  # a port that nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(HardwareError) as err:
        open_source(f"tcp://127.0.0.1:{port}", connect_timeout_s=1.0)
    assert f"tcp://127.0.0.1:{port}" in str(err.value) and "\n" not in str(err.value)


def test_tcp_bad_header_is_reported():
    with socket.create_server(("127.0.0.1", 0)) as listener:
        src = TcpFrameSource("127.0.0.1", listener.getsockname()[1])
        try:
            listener.settimeout(TIMEOUT_S)
            conn, _ = listener.accept()
            with conn:
                conn.sendall(camera.TCP_HEADER.pack(0.0, 0, 10, 10, 2))  # C = 2 is invalid
                with pytest.raises(HardwareError, match="bad frame header"):
                    src.read(TIMEOUT_S)
        finally:
            src.close()


# --------------------------------------------------------------------------- OpenCV camera


class FakeCapture:
    """Stands in for cv2.VideoCapture; ``grab`` blocks until the test allows a frame."""

    def __init__(self, device, api, *, opened=True, refuse=(), fail=False):
        self.device, self.api = device, api
        self.opened, self.refuse, self.fail = opened, set(refuse), fail
        self.props: dict[int, float] = {}
        self.allowed = threading.Semaphore(0)
        self.waiting = threading.Event()  # grab() is blocked: all allowed frames are out
        self.n = 0
        self.released = False

    def isOpened(self):  # noqa: N802 - OpenCV's name
        return self.opened

    def set(self, prop, value):
        self.props[prop] = value
        return prop not in self.refuse

    def grab(self):
        if self.fail:
            return False
        ok = self.allowed.acquire(blocking=False)
        if not ok:  # every allowed frame is out: say so, then wait for the next
            self.waiting.set()
            ok = self.allowed.acquire(timeout=TIMEOUT_S)
            self.waiting.clear()
        if ok:
            self.n += 1
        return ok

    def retrieve(self):
        return True, np.full((4, 6, 3), self.n, np.uint8)

    def release(self):
        self.released = True
        self.allowed.release(100)


def install_fake(monkeypatch, **kw):
    made: list[FakeCapture] = []

    def factory(device, api):
        made.append(FakeCapture(device, api, **kw))
        return made[-1]

    monkeypatch.setattr(camera, "_open_capture", factory)
    return made


def test_opencv_camera_returns_only_the_newest_frame(monkeypatch):
    made = install_fake(monkeypatch)
    ticks = itertools.count(100.0, 0.5)
    cam = OpenCVCamera(0, width=640, height=480, fps=60, exposure=50, clock=lambda: next(ticks))
    try:
        fake = made[0]
        if sys.platform.startswith("linux"):
            assert fake.api == cv2.CAP_V4L2
        assert fake.props[cv2.CAP_PROP_FRAME_WIDTH] == 640
        assert fake.props[cv2.CAP_PROP_EXPOSURE] == 50
        assert cam.read(0.0) is None
        assert fake.waiting.wait(TIMEOUT_S)  # the grabber waits for the first frame
        fake.waiting.clear()
        fake.allowed.release(3)  # three frames arrive before the reader looks
        assert fake.waiting.wait(TIMEOUT_S) and cam.frames_grabbed == 3
        f = cam.read(TIMEOUT_S)
        assert f is not None and f.index == 2 and int(f.image[0, 0, 0]) == 3
        assert f.t_s == pytest.approx(101.0)  # stamped by the injected clock at the 3rd grab
        assert cam.read(0.0) is None  # not returned twice
        fake.allowed.release(1)
        f = cam.read(TIMEOUT_S)
        assert f is not None and f.index == 3
    finally:
        made[0].allowed.release(1000)  # let the grabber see the stop request at once
        cam.close()
    assert fake.released


def test_opencv_camera_not_opened_names_the_device(monkeypatch):
    install_fake(monkeypatch, opened=False)
    with pytest.raises(HardwareError) as err:
        open_source("3")
    assert "camera 3 cannot be opened" in str(err.value)


def test_real_opencv_backend_missing_device_is_hardware_error():
    with pytest.raises(HardwareError, match="camera 99 cannot be opened"):
        open_source("99")


def test_opencv_camera_refused_setting_is_an_error(monkeypatch):
    made = install_fake(monkeypatch, refuse={cv2.CAP_PROP_FPS})
    with pytest.raises(HardwareError, match="refused fps"):
        OpenCVCamera("rtsp://cam.local/stream", fps=90)
    assert made[0].released and made[0].api == cv2.CAP_ANY


def test_opencv_camera_lost_after_failed_grabs(monkeypatch):
    install_fake(monkeypatch, fail=True)
    cam = OpenCVCamera(0, max_failures=3)
    try:
        with pytest.raises(HardwareError, match="lost"):
            cam.read(TIMEOUT_S)
    finally:
        cam.close()


def test_frame_is_immutable():
    f = Frame(0.0, np.zeros((2, 2), np.uint8), 0)
    with pytest.raises(AttributeError):
        f.t_s = 1.0  # type: ignore[misc]


def test_missing_camera_number_is_one_line_without_opencv_warnings(capfd):
    """``--camera 99`` used to print OpenCV's own warnings as extra lines before the error."""
    import os

    from hardware.camera import OpenCVCamera
    from sandbox.errors import HardwareError

    if os.path.exists("/dev/video99"):
        pytest.skip("this machine has a /dev/video99")
    with pytest.raises(HardwareError, match=r"camera 99 cannot be opened") as info:
        OpenCVCamera(99)
    assert "\n" not in str(info.value)
    captured = capfd.readouterr()
    assert "WARN" not in captured.err and captured.err.strip() == "", captured.err
