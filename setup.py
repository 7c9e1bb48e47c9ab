"""The one compiled part: the MuJoCo car's tyre substep (mjx_vehicle/plants/_tyre_kernel.c); the
rest of the build is pyproject.toml's. Floating-point contraction is off, so that the kernel keeps
the numpy form's roundings (tests/test_tyre_kernel.py)."""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "mjx_vehicle.plants._tyre_kernel",
            ["mjx_vehicle/plants/_tyre_kernel.c"],
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math", "-std=c11"],
        )
    ]
)
