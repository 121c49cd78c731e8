"""Typed errors of the synthesize package."""


class SynthesizeError(ValueError):
    """Input that synthesis, encoding or imitation cannot work with, and why."""
