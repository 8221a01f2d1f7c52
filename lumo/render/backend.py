"""Choosing the Mitsuba variant, and making sure its backend works before it renders.

The variant comes from the `variant` argument, else `LUMO_VARIANT`, else
`llvm_ad_rgb`. The CPU variants JIT-compile through a shared libLLVM that Dr.Jit
loads itself; with LLVM 15 and 16 the first kernel that uses `dr.maximum` aborts the
whole process inside LLVM (`Cannot select: fmaximum`). So lumo checks the loaded
version first, and tries a tiny kernel in a child process (which survives the abort)
for versions nobody has measured, and stops with a `BackendError` that says how to
install a newer LLVM rather than let the process die.
"""

from __future__ import annotations

import os
import subprocess
import sys

import drjit as dr
import mitsuba as mi

from lumo.errors import BackendError, did_you_mean

DEFAULT_VARIANT = "llvm_ad_rgb"
SUPPORTED_VARIANTS = ("llvm_ad_rgb", "cuda_ad_rgb")

# Versions measured on Dr.Jit 1.5: 15 and 16 abort on `llvm.maximum`; 19 and 22 work.
_LLVM_BROKEN = (15, 16)
_LLVM_KNOWN_GOOD = 19

_INSTALL_HINT = (
    "install LLVM 19 or newer (Debian/Ubuntu: `apt-get install -y libllvm19`; "
    "./setup.sh does this), or point DRJIT_LIBLLVM_PATH at a libLLVM.so of version >= 19"
)

_PROBE = (
    "import drjit as dr\n"
    "from drjit.llvm import Float\n"
    "x = dr.maximum(Float(1, 2, 3), dr.opaque(Float, 2))\n"
    "dr.eval(dr.minimum(x, 2.5))\n"
)

_llvm_checked = False


def _probe_llvm_in_child() -> bool:
    """Run a kernel using `llvm.maximum` in a child process; True if it survived."""
    result = subprocess.run(
        [sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=120
    )
    return result.returncode == 0


def check_llvm() -> tuple[int, int, int]:
    """Make sure Dr.Jit's LLVM backend can compile lumo's kernels.

    Returns:
        The loaded LLVM version `(major, minor, patch)`.

    Raises:
        BackendError: no libLLVM was found, or the one found aborts on Dr.Jit 1.5's
            kernels; the message says how to install one that works.
    """
    global _llvm_checked
    path = os.environ.get("DRJIT_LIBLLVM_PATH")
    source = f"DRJIT_LIBLLVM_PATH={path}" if path else "the libLLVM that Dr.Jit found"
    if not dr.has_backend(dr.JitBackend.LLVM):
        raise BackendError(
            f"Dr.Jit found no usable LLVM ({source}; Dr.Jit needs 15 or newer, lumo 19 or "
            f"newer): {_INSTALL_HINT}"
        )
    version = tuple(dr.detail.llvm_version())
    if _llvm_checked:
        return version
    major = version[0]
    if major in _LLVM_BROKEN:
        raise BackendError(
            f"LLVM {'.'.join(map(str, version))} ({source}) aborts the process on Dr.Jit "
            f"1.5's first kernel (`Cannot select: fmaximum`): {_INSTALL_HINT}"
        )
    if major < _LLVM_KNOWN_GOOD and not _probe_llvm_in_child():
        raise BackendError(
            f"LLVM {'.'.join(map(str, version))} ({source}) failed a test kernel in a child "
            f"process: {_INSTALL_HINT}"
        )
    _llvm_checked = True
    return version


def resolve_variant(variant: str | None = None) -> str:
    """The variant to use: `variant`, else `$LUMO_VARIANT`, else `llvm_ad_rgb`."""
    name = variant or os.environ.get("LUMO_VARIANT") or DEFAULT_VARIANT
    if name not in SUPPORTED_VARIANTS:
        origin = "variant" if variant else "LUMO_VARIANT"
        raise BackendError(
            f"{origin}: unknown variant {name!r}{did_you_mean(name, SUPPORTED_VARIANTS)}; "
            f"lumo supports {', '.join(SUPPORTED_VARIANTS)}"
        )
    if name not in mi.variants():
        raise BackendError(f"variant {name!r} is not part of this Mitsuba build")
    return name


def set_variant(variant: str | None = None) -> str:
    """Check the backend, activate the Mitsuba variant and register lumo's plugins.

    Arguments:
        variant: `llvm_ad_rgb` or `cuda_ad_rgb`; None reads `LUMO_VARIANT`.

    Returns:
        The name of the active variant.

    Raises:
        BackendError: the variant is unknown, or its backend (LLVM, CUDA) cannot run.
    """
    name = resolve_variant(variant)
    if name.startswith("llvm_"):
        check_llvm()
    elif name.startswith("cuda_") and not dr.has_backend(dr.JitBackend.CUDA):
        raise BackendError(
            f"variant {name!r} needs a CUDA GPU and driver, and Dr.Jit found none; "
            f"use llvm_ad_rgb (LUMO_VARIANT=llvm_ad_rgb) on this machine"
        )
    if mi.variant() != name:
        mi.set_variant(name)
    _register_plugins()
    return name


def _register_plugins(*_args) -> None:
    from lumo import plugins

    plugins.register()


def ensure_variant() -> str:
    """The active variant, setting the default one first if none is active."""
    current = mi.variant()
    if current in SUPPORTED_VARIANTS:
        _register_plugins()
        return current
    return set_variant()


# Register the plugins for any variant a user activates with `mi.set_variant`.
mi.detail.add_variant_callback(lambda old, new: _register_plugins() if new else None)
