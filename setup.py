"""Build of lapctl's one compiled module; everything else is in pyproject.toml.

``lapctl.policies.dqn._native`` holds AVX2/FMA kernels for the DQN network
(``DQNPolicy(runtime="native")``). It is optional: where no C compiler is found
the build goes on without it, and that runtime then says it is missing.
"""

import sys

from setuptools import Extension, setup

args = [] if sys.platform == "win32" else ["-O3", "-std=c11", "-Wall"]
setup(
    ext_modules=[
        Extension(
            "lapctl.policies.dqn._native",
            sources=["lapctl/policies/dqn/_native.c"],
            extra_compile_args=args,
            optional=True,
        )
    ]
)
