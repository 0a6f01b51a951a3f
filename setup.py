"""What pyproject.toml cannot yet say stably: the memory's per-cell loops, compiled
(mapper_service/_memory_kernel.c; docs/mapper.md, "Costs").

Optional: where no C compiler is at hand the build goes on without it, and the memory runs its
NumPy path, the same rule cell for cell (`localmap status` says which: ``memory_kernel``).
``-ffp-contract=off``: no fused multiply-add, so coordinates round exactly as NumPy's do.
"""

import sys

from setuptools import Extension, setup

FLAGS = [] if sys.platform == "win32" else ["-O3", "-ffp-contract=off"]

setup(
    ext_modules=[
        Extension(
            "mapper_service._memory_kernel",
            ["mapper_service/_memory_kernel.c"],
            extra_compile_args=FLAGS,
            optional=True,
        )
    ]
)
