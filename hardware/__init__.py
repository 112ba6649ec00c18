"""Hardware mode: the same controllers drive the real rig.

The command table (``hardware.commands``), protocol and driver for the microcontroller on
USB serial, camera frame sources and the marble tracker, calibration, the rig as a plant,
the rig emulator and the firmware.
See ``hardware/PROTOCOL.md``.
"""
