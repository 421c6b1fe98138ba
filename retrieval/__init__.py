"""kartvo.retrieval — VLAD place recognition and absolute scale for monocular VO (not built yet)."""

from vo.errors import KartvoError


class RetrievalError(KartvoError):
    """Bad input to, or failure of, the retrieval layer."""


__all__ = ["RetrievalError"]
