"""Exceptions raised by the core library.

Every error names what was wrong and what was expected, so that the CLI, the REST API
and the studio can show the message to a person as it is.
"""
from __future__ import annotations


class DemoDiffusionError(ValueError):
    """Base class of every error the core raises on bad input."""


class ValidationError(DemoDiffusionError):
    """A data type was built with a field of the wrong shape, dtype or value."""


class DemoFormatError(DemoDiffusionError):
    """A demonstration file could not be read as the format it claims to be."""


class RetargetError(DemoDiffusionError):
    """A hand trajectory could not be turned into gripper poses."""


class UnreachableError(DemoDiffusionError):
    """A pose the robot was asked to reach lies outside what its joints allow."""
