"""The one compiled part of npgmv-robotics: the structured NPGMV step (npgmv_robotics/_armstep.c).

It is optional: where no C compiler is found the install goes on without it, and the controller
runs the same step in NumPy (npgmv_robotics/law/compiled.py says which). Everything else about
the package is in pyproject.toml.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "npgmv_robotics._armstep",
            sources=["npgmv_robotics/_armstep.c"],
            extra_compile_args=["-O3", "-std=c11"],  # -O3: the back-substitution vectorises
            optional=True,
        )
    ]
)
