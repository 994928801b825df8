"""Errors the service raises, and the HTTP status each one maps to.

Core errors (`DemoDiffusionError` and its subclasses: bad values, bad files) map to
422. Every REST error body is `{"error": "<type>", "detail": "<what was wrong, what
was expected>"}` (see `server.api`).
"""
from __future__ import annotations


class ServiceError(Exception):
    """Base class of the service's own errors; `status` is the HTTP status code."""

    status: int = 500


class NotFoundError(ServiceError):
    """An id that names nothing stored (demo, rollout, job, rig)."""

    status = 404


class ConflictError(ServiceError):
    """The request contradicts the current state (e.g. cancelling a finished job)."""

    status = 409


class PayloadTooLargeError(ServiceError):
    """An upload over the configured size limit."""

    status = 413


class UnauthorizedError(ServiceError):
    """A missing or wrong API token."""

    status = 401


class Cancelled(Exception):
    """Raised inside a running job when its cancellation was requested (cooperative)."""
