"""The environment on the rig: ``gymnasium.make(id, plant="rig", port=..., camera=..., calib=...)``.

The same pre-flight as ``sandbox hw run`` (calibration file, port, boot banner, protocol,
camera and its first frame) happens in the constructor, before the coils are ever enabled.
Each episode is a fresh :class:`hardware.rig.RigPlant` on the same port and camera: time zero
phase-locked to the camera at ``reset``, ENABLE right before the episode's first command.
The coils are zeroed (ZERO, DISABLE, ZERO) at the end of every episode, on ``reset`` of a
running one, on ``close`` and on any exception in ``reset`` or ``step`` -- an invalid action
among them: it is rejected before a command is made from it, so it never reaches the coils.

Real time: ``step`` waits for the tick's deadline (``RigPlant.advance_to``); call it at least
every firmware watchdog period (250 ms) during an episode, or the firmware zeroes the coils on
its own. There is no true state on the rig: ``info`` has the rig's counters instead, the
reward uses the measured positions, and the energy is the coil's ``R I^2`` only. The pixel
observation is the camera frame warped through the calibration onto the simulator's view.

``rig_options``: ``baud`` (115200), ``banner_timeout_s`` (3), ``camera_timeout_s`` (3),
``light_marbles`` (default: as ``hw run``), ``trace`` (a file for every serial line).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from sandbox.control.plant import Measurement
from sandbox.control.policy import CameraFrames, KeepLast
from sandbox.errors import ConfigError, HardwareError

OPTIONS = ("baud", "banner_timeout_s", "camera_timeout_s", "light_marbles", "trace")


class RigBackend:
    """Opens the rig once; a :class:`~hardware.rig.RigPlant` per episode (see the module)."""

    stop_on_bad_action = True

    def __init__(self, module: Any, params: Any, scenario: Any, *, port: str | None,
                 camera: str | None, calib: str | None,
                 options: Mapping[str, Any] | None = None):
        from hardware.camera import open_source
        from hardware.driver import RigDriver
        from hardware.session import (
            DEFAULT_CALIBRATION,
            LIGHT_MARBLES,
            check_calibration,
            make_trackers,
        )
        from hardware.tracker import CameraCalibration

        opts = dict(options or {})
        unknown = sorted(set(opts) - set(OPTIONS))
        if unknown:
            raise ConfigError(f"rig_options {unknown}: allowed {', '.join(OPTIONS)}")
        if not port or not camera:
            raise ConfigError("plant='rig' needs port=... and camera=... (as `sandbox hw run`)")
        self.params = params
        self.resistance_ohm = float(params.coil.resistance_ohm)
        n_light = opts.get("light_marbles", LIGHT_MARBLES.get(module.NAME, 0))
        if not 0 <= int(n_light) < scenario.n_marbles:
            raise ConfigError(f"light_marbles {n_light}: allowed 0..{scenario.n_marbles - 1}")
        self.n_light = int(n_light)
        self.calib_path = Path(calib or DEFAULT_CALIBRATION)
        self.calibration = CameraCalibration.load(self.calib_path)
        self._trace = None
        self.driver: Any = None
        self.camera: Any = None
        try:
            if opts.get("trace"):
                try:
                    self._trace = open(opts["trace"], "w")  # noqa: SIM115 - closed in close()
                except OSError as exc:
                    raise ConfigError(f"trace {opts['trace']}: {exc.strerror}") from None
            self.driver = RigDriver.open(
                port, int(opts.get("baud", 115200)),
                banner_timeout_s=float(opts.get("banner_timeout_s", 3.0)),
                reply_timeout_s=0.05, retries=2, trace=self._trace,
                current_limit_a=params.coil.max_current_a,
            )
            self.driver.wait_banner()
            self.info_fw = self.driver.hello()
            self.camera = KeepLast(open_source(camera))
            frame = self.camera.read(float(opts.get("camera_timeout_s", 3.0)))
            if frame is None:
                raise HardwareError(f"camera {camera}: no frame within "
                                    f"{float(opts.get('camera_timeout_s', 3.0)):g} s")
            self._shape = frame.image.shape
            # the pixel size and orientation the calibration implies, as `hw run` checks
            check_calibration(self.calibration, self._shape, params, scenario, self.n_light,
                              str(self.calib_path))
            self._make_trackers = lambda: make_trackers(
                params, self.calibration, self._shape, scenario.n_marbles - self.n_light,
                self.n_light)
        except BaseException:
            self._release()
            raise
        from sandbox.world.render import default_view_m

        self.view_m = default_view_m(module.make_world(params))  # the simulator's view
        self.rig: Any = None
        self._enable_pending = False
        self._energy = 0.0
        self._t_energy = 0.0

    # ------------------------------------------------------------------ Backend
    def new_plant(self, module: Any, params: Any, scenario: Any) -> Any:
        from hardware.rig import RigPlant, scenario_n_angles
        from hardware.session import initial_positions

        if self.driver is None:
            raise HardwareError("the rig environment is closed")
        if self.rig is not None:
            self.rig.zero_now("reset")
        rig = RigPlant(self.driver, self.camera, self._make_trackers(), self.calibration,
                       n_marbles=scenario.n_marbles, n_angles=scenario_n_angles(scenario),
                       frame_timeout_s=1.5 / params.camera.fps,
                       initial_x_m=initial_positions(scenario).tolist())
        self.rig = rig
        try:
            rig.start()  # time zero just after a frame
        except BaseException:
            rig.zero_now("error during reset")
            raise
        # ENABLE goes out right before the episode's first command (apply), so the time the
        # caller takes between reset() and its first step() never meets the firmware watchdog
        self._enable_pending = True
        self._energy, self._t_energy = 0.0, rig.t_s
        return rig

    def apply(self, plant: Any, command: Any) -> None:
        if self._enable_pending:
            self._enable_pending = False
            self.driver.enable()
        plant.apply(command)

    def true_x_m(self, plant: Any, meas: Measurement) -> np.ndarray:
        return np.asarray(meas.x_m, float)

    def pop_events(self, plant: Any) -> list[Any]:
        return []

    def info(self, plant: Any) -> dict[str, Any]:
        return {"rig": plant.counters()} if plant is not None else {}

    def energy_j(self, plant: Any) -> float:
        t = plant.t_s
        i = float(plant.actuator_state().get("coil_current_a", 0.0))
        self._energy += self.resistance_ohm * i * i * max(0.0, t - self._t_energy)
        self._t_energy = t
        return self._energy

    def frame_rgb(self, plant: Any, overlays: Mapping[str, Any], size: tuple[int, int]
                  ) -> np.ndarray:
        """The last camera frame, RGB, at ``size`` (W, H): :class:`CameraFrames` (the whole
        frame for ``render()``, the frame warped onto the simulator's view for the pixel
        observation, as ``sandbox hw run --policy-obs pixels`` shows it to a policy)."""
        if self.camera is None:
            return np.zeros((int(size[1]), int(size[0]), 3), np.uint8)
        return CameraFrames(self.camera, self.calibration, self.view_m,
                            self.params.channel.width_m)(overlays, size)

    def end_episode(self, plant: Any, reason: str) -> None:
        if plant is not None:
            plant.zero_now(reason)

    def close(self, plant: Any, reason: str) -> None:
        rig = plant if plant is not None else self.rig
        try:
            if rig is not None:
                rig.close(reason)  # zero (if not yet), then the camera and the port
            elif self.driver is not None:
                try:
                    self.driver.zero()
                except Exception:  # noqa: S110 - never enabled; closing anyway
                    pass
        finally:
            self._release()

    def _release(self) -> None:
        for obj in (self.camera, self.driver, self._trace):
            if obj is not None:
                try:
                    obj.close()
                except Exception:  # noqa: S110 - best effort after the safe stop
                    pass
        self.camera = self.driver = self._trace = None
