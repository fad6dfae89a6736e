"""Where map elements come from: Argoverse 2, nuScenes map expansion, the synthetic world."""
from .elements import MapElement, MapFrame

__all__ = ["MapElement", "MapFrame"]
