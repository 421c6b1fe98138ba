"""kartvo.mapping — geo-tagged maps, GTSAM pose graphs, 3-D export (not built yet)."""

from vo.errors import KartvoError


class MapError(KartvoError):
    """Bad input to, or failure of, the mapping layer."""


__all__ = ["MapError"]
