"""Packages for setuptools; everything else is in pyproject.toml.

The shipped experts are data folders under goaljax/experts/ (a manifest and an orbax
checkpoint each). They are listed as namespace packages, found at build time, so that
setuptools does not warn about every one of them and a new expert needs no edit here.
"""
from setuptools import find_namespace_packages, setup

EXPERTS = ["goaljax." + p for p in find_namespace_packages("goaljax", include=["experts", "experts.*"])]

setup(packages=["goaljax", "goaljax.envs", "goaljax.envs.physics", *EXPERTS])
