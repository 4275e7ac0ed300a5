"""C helpers of dea-fenicsx, compiled once per machine with cffi and cached.

The loops that numpy cannot vectorise well (over cells calling an FFCx kernel, over the
lambda3 dofs of the condensation) and the CHOLMOD subdomain factorisation are C: the files
of ``dea_fenicsx/linalg/csrc`` (``dea_clib.h`` declares what Python may call;
``csrc/README.md`` lists the invariants and the tests that guard them).
``linalg.assembly``, ``linalg.condensation`` and ``linalg.schur`` call them through
:func:`library` with :func:`pointer`s to their numpy arrays. The library is built like
FFCx builds its kernels, on first use, into ``$XDG_CACHE_HOME/dea-fenicsx`` (default
``~/.cache/dea-fenicsx``; a folder in the temporary directory if that cannot be written),
named by the hash of its sources, and loaded from there afterwards.

The fast path is optional (``solver.backend``, ``dea_fenicsx.linalg.backend``): when the build
fails, or ``DEA_FENICSX_NO_C=1`` disables it, :func:`library` raises :class:`CBuildError`.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import os
import shutil
import subprocess
import tempfile
from importlib import resources
from pathlib import Path

import cffi
import numpy as np

__all__ = ["CBuildError", "DISABLE_ENV", "cholmod_include", "ffi", "library", "pointer"]

#: Environment variable that disables the C helpers when set to anything but "" or "0".
DISABLE_ENV = "DEA_FENICSX_NO_C"
_HEADER = "dea_clib.h"
# the folders searched for CHOLMOD's header after pkg-config (Debian/Ubuntu, a local or
# Homebrew SuiteSparse, a conda environment, PETSc's own --download-suitesparse)
_CHOLMOD_DIRS = (
    "/usr/include/suitesparse",
    "/usr/local/include/suitesparse",
    "/opt/homebrew/include/suitesparse",
    "/usr/include",
    "/usr/local/include",
)


class CBuildError(RuntimeError):
    """The C helpers cannot be built or loaded here (or ``DEA_FENICSX_NO_C`` disables them)."""


def _sources() -> tuple[Path, list[Path]]:
    """The folder of the C sources and its ``.c`` files, sorted."""
    folder = Path(str(resources.files("dea_fenicsx.linalg").joinpath("csrc")))
    files = sorted(folder.glob("*.c"))
    if not (folder / _HEADER).is_file() or not files:
        raise CBuildError(f"the C sources are missing from {folder} (a broken installation)")
    return folder, files


ffi = cffi.FFI()
_CDEF = (_sources()[0] / _HEADER).read_text()
ffi.cdef(_CDEF)
_lib = None
_failure: str | None = None  # why the build failed, once it did (not retried)


def disabled() -> bool:
    """Whether ``DEA_FENICSX_NO_C`` disables the C helpers."""
    return os.environ.get(DISABLE_ENV, "") not in ("", "0")


def cholmod_include() -> str:
    """The folder holding ``cholmod.h``: pkg-config's, else the first usual one that has it.

    Raises:
        CBuildError: naming the folders searched.
    """
    searched = []
    if shutil.which("pkg-config"):
        done = subprocess.run(
            ["pkg-config", "--cflags-only-I", "cholmod"], capture_output=True, text=True
        )
        if done.returncode == 0:
            flags = [f[2:] for f in done.stdout.split() if f.startswith("-I")]
            searched += flags
    conda = os.environ.get("CONDA_PREFIX")
    if conda:
        searched += [f"{conda}/include/suitesparse", f"{conda}/include"]
    try:
        import petsc4py

        petsc = petsc4py.get_config()
        searched.append(os.path.join(petsc["PETSC_DIR"], petsc.get("PETSC_ARCH", ""), "include"))
    except (ImportError, KeyError):
        pass
    searched += _CHOLMOD_DIRS
    for folder in searched:
        if os.path.isfile(os.path.join(folder, "cholmod.h")):
            return folder
    raise CBuildError(
        "CHOLMOD's header cholmod.h is not in pkg-config's cholmod flags nor in "
        f"{', '.join(searched)}: install SuiteSparse's headers (Debian: libsuitesparse-dev)"
    )


def _cache_dir() -> Path:
    """``$XDG_CACHE_HOME/dea-fenicsx``, or a folder in the temporary directory where that
    cannot be written (a read-only home)."""
    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    cache = Path(root) / "dea-fenicsx"
    try:
        cache.mkdir(parents=True, exist_ok=True)
        if os.access(cache, os.W_OK):
            return cache
    except OSError:
        pass
    cache = Path(tempfile.gettempdir()) / f"dea-fenicsx-{os.getuid()}"
    cache.mkdir(exist_ok=True)
    return cache


def _build():
    """Compile (on a cache miss) and load the library; its ``lib``."""
    folder, files = _sources()
    digest = hashlib.sha1(_CDEF.encode())
    for f in files:
        digest.update(f.name.encode() + f.read_bytes())
    digest.update(cffi.__version__.encode())
    name = f"_dea_clib_{digest.hexdigest()[:16]}"
    cache = _cache_dir()
    path = cache / (name + importlib.machinery.EXTENSION_SUFFIXES[0])
    if not path.exists():
        from dea_fenicsx.base import logs

        logs.announce_compilation()
        builder = cffi.FFI()
        builder.cdef(_CDEF)
        builder.set_source(
            name,
            f'#include "{_HEADER}"\n',
            sources=[str(f) for f in files],
            extra_compile_args=["-O2", "-g0"],
            include_dirs=[str(folder), cholmod_include()],
            libraries=["cholmod"],
        )
        # built in a private folder and moved in place: concurrent first uses (tests in
        # parallel, several ranks) never see a half-written library
        with tempfile.TemporaryDirectory(dir=cache) as tmp:
            built = builder.compile(tmpdir=tmp)
            os.replace(built, path)
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.lib


def library():
    """The compiled functions: built on first use, then loaded from the cache.

    Raises:
        CBuildError: ``DEA_FENICSX_NO_C`` is set, or the build or the load failed (then
            every later call raises it too, without building again).
    """
    global _lib, _failure
    if disabled():
        raise CBuildError(f"disabled by {DISABLE_ENV}={os.environ[DISABLE_ENV]}")
    if _lib is not None:
        return _lib
    if _failure is not None:
        raise CBuildError(_failure)
    try:
        _lib = _build()
    except CBuildError as err:
        _failure = str(err)
        raise
    except (cffi.VerificationError, OSError, ImportError) as err:  # compiler, linker, loader
        _failure = f"the build failed: {type(err).__name__}: {err}"
        raise CBuildError(_failure) from err
    return _lib


_DTYPES = {
    "double*": np.float64,
    "int8_t*": np.int8,
    "int32_t*": np.int32,
    "uintptr_t*": np.uintp,
}


def pointer(array: np.ndarray, ctype: str):
    """A C pointer of type ``ctype`` to the data of ``array`` (C-contiguous, of that type)."""
    if not array.flags.c_contiguous or array.dtype != _DTYPES[ctype]:
        raise ValueError(f"a C-contiguous {_DTYPES[ctype].__name__} array is needed for {ctype}")
    return ffi.cast(ctype, array.ctypes.data)
