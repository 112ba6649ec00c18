"""Actuator arrays (issue 29): layouts as data, force allocation for N marbles, where an
array can steer N marbles (``sandbox array map``). See ``docs/arrays.md``."""

from sandbox.arrays.layout import (
    ArrayFieldModel,
    Coil,
    Helmholtz,
    Layout,
    Magnet,
    check_layout,
    dump_layout,
    layout_from_setup,
    load_layout,
)

__all__ = [
    "ArrayFieldModel",
    "Coil",
    "Helmholtz",
    "Layout",
    "Magnet",
    "check_layout",
    "dump_layout",
    "layout_from_setup",
    "load_layout",
]
