"""The built-in stages, by domain; importing this package registers them all.

Each stage is one registered function (see :mod:`pdbv.workflows.registry`): decode its
inputs, make one library call, encode its outputs. Algorithms live in the library packages.
"""

from . import capture, derive, imitate, ingest, synthesize  # noqa: F401  (each registers its stages)
