"""Build of the compiled kernels (planemesh.native._kernels): the only part of the project setup.py handles.

Everything else is declared in pyproject.toml.  The extension is one CPython module made of the Cython
wrapper ``planemesh/native/_kernels.pyx`` and the plain C kernels beside it, compiled against their shared
prototypes (``kernels.h``) with incompatible pointer types and implicit declarations as errors, so a wrapper
that drifts from a kernel's signature does not build.  ``-ffp-contract=off`` keeps the kernels' arithmetic
operation for operation as numpy's (no fused multiply-adds), whatever ``CFLAGS`` the builder sets.

Where no C compiler is found (or the compiler is MSVC, which has no POSIX threads) the extension is skipped with
a warning and planemesh runs its numpy path; ``PLANEMESH_REQUIRE_KERNELS=1`` makes that an error instead
(wheel builds and CI set it).
"""

import os
import sys

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

NATIVE = os.path.join("planemesh", "native")
KERNELS = ["collapse.c", "components.c", "grading.c", "intersect.c", "topology.c"]
REQUIRED = os.environ.get("PLANEMESH_REQUIRE_KERNELS", "0").strip().lower() in ("1", "yes", "on", "true")
UNIX_FLAGS = [
    "-O2",
    "-pthread",
    "-ffp-contract=off",
    "-Werror=incompatible-pointer-types",
    "-Werror=implicit-function-declaration",
    "-Werror=int-conversion",
]


class BuildKernels(build_ext):
    """build_ext that sets the kernels' flags for the compiler at hand and skips (or, when required, fails)
    the extension where it cannot be built."""

    def build_extension(self, ext):
        kind = self.compiler.compiler_type
        if kind == "msvc":
            return self._skip(ext, "MSVC has no POSIX threads")
        ext.extra_compile_args = list(UNIX_FLAGS)
        ext.extra_link_args = ["-pthread"]
        try:
            super().build_extension(ext)
        except Exception as exc:  # noqa: BLE001 - any compiler failure: numpy path, unless the kernels are required
            self._skip(ext, f"{type(exc).__name__}: {exc}")

    def _skip(self, ext, why):
        if REQUIRED:
            raise RuntimeError(f"{ext.name} could not be built ({why}) and PLANEMESH_REQUIRE_KERNELS is set")
        print(f"WARNING: {ext.name} not built ({why}); planemesh will run its numpy path", file=sys.stderr)


def extensions():
    try:
        from Cython.Build import cythonize
    except ImportError:
        if REQUIRED:
            raise
        print("WARNING: Cython not found; planemesh.native._kernels not built", file=sys.stderr)
        return []
    ext = Extension(
        "planemesh.native._kernels",
        sources=[os.path.join(NATIVE, "_kernels.pyx")] + [os.path.join(NATIVE, name) for name in KERNELS],
        include_dirs=[NATIVE],
        depends=[os.path.join(NATIVE, "kernels.h")],
    )
    return cythonize([ext], compiler_directives={"language_level": 3}, quiet=True)


setup(ext_modules=extensions(), cmdclass={"build_ext": BuildKernels})
