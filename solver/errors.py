"""The error of an unusable mesh (no imports: every layer may raise it)."""

__all__ = ["MeshError"]


class MeshError(ValueError):
    """A mesh that cannot be used; the message is one line naming the file or group."""
