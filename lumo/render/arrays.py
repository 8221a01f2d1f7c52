"""Dr.Jit arrays as lumo's passes need them: aligned copies of NumPy data, a scope per
calling thread, and calls of frozen functions that free nothing while they record."""

from __future__ import annotations

import gc

import drjit as dr
import mitsuba as mi
import numpy as np


def aligned(values: np.ndarray, kind=None):
    """A copy of `values` as a Dr.Jit array (`kind`, by default `mi.Float64`; or a
    tensor type) whose memory is aligned to 128 bytes. An array made from NumPy's maps
    its memory, aligned or not by chance, and a kernel reading it is compiled for that
    alignment: a copy aligned alike every time compiles once."""
    values = np.asarray(values)
    buffer = np.empty(values.size + 128 // values.itemsize, dtype=values.dtype)
    start = (-buffer.ctypes.data % 128) // values.itemsize
    copy = buffer[start:start + values.size].reshape(values.shape)
    copy[...] = values
    return (mi.Float64 if kind is None else kind)(copy)


def new_scope() -> None:
    """A new Dr.Jit scope: solvers call the renderer from threads of their own (JAX's
    callbacks), and a thread must open one before it uses arrays another thread made
    (Dr.Jit refuses to compile the kernel otherwise)."""
    dr.detail.new_scope(dr.backend_v(mi.Float))


def frozen_call(function, *args, keep=()):
    """`function(*args)`, a frozen function, with `keep` (the values it replaces)
    referenced and the garbage collector paused: while a frozen function records,
    nothing made before it may be freed (Dr.Jit cannot record the release of that
    memory and aborts the process)."""
    collecting = gc.isenabled()
    gc.disable()
    try:
        return function(*args)
    finally:
        if collecting:
            gc.enable()
        del keep


def _says(exc: BaseException | None, text: str) -> bool:
    """Whether `exc`, or an exception that caused it, says `text`."""
    while exc is not None:
        if text in str(exc):
            return True
        exc = exc.__cause__ or exc.__context__
    return False


def unrecordable(exc: BaseException) -> bool:
    """Whether `exc` (or what caused it) is a frozen function's refusal to record a
    read of an evaluated variable on the host."""
    return _says(exc, "while recording a frozen function is not supported")


def detached(exc: BaseException) -> bool:
    """Whether `exc` (or what caused it) is `prb`'s refusal of a forward pass whose
    radiance does not depend on the parameters: none of its paths meets one (a
    material no camera sample of that draw reaches, a lobe of weight 0)."""
    return _says(exc, "is not attached to the AD graph")


def isolated(exc: BaseException) -> bool:
    """Whether `exc` (or what caused it: a frozen function's recording) is Dr.Jit's
    refusal to propagate derivatives into an isolated scope (`dr.isolate_grad`)."""
    return _says(exc, "isolate_grad")
