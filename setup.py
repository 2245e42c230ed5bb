"""Builds the knowledge base's optional C kernel; everything else is in pyproject.toml.

``optional=True``: without a C compiler the install still succeeds and the knowledge
base uses its numpy path (same results, slower).
"""

from setuptools import Extension, setup

setup(ext_modules=[Extension("kb._kernel", ["kb/_kernel.c"], optional=True, libraries=["m"], extra_compile_args=["-O2"])])
