"""The C API's option and info structs (nglo_rt.h) for the ctypes tests: one layout to keep in
step with the header."""

from __future__ import annotations

import ctypes


class EstimateOptions(ctypes.Structure):
    """nglo_estimate_options; fill it with nglo_estimate_options_init_sized(ptr, sizeof)."""
    _fields_ = [("struct_size", ctypes.c_size_t), ("seed", ctypes.c_uint64),
                ("orient", ctypes.c_int), ("direction", ctypes.c_double * 3),
                ("viewpoints", ctypes.c_void_p), ("viewpoint_count", ctypes.c_size_t),
                ("cancel", ctypes.POINTER(ctypes.c_int)), ("tile_points", ctypes.c_size_t)]


class EstimateInfo(ctypes.Structure):
    """nglo_estimate_info."""
    _fields_ = [("side", ctypes.c_char_p), ("closed", ctypes.c_int),
                ("rays_decided", ctypes.c_double), ("turned", ctypes.c_double)]
