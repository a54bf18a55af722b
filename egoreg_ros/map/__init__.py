"""The localization map: building it from daytime photos (``build``) and its on-disk format
(``format``): a folder with a versioned manifest."""
from .format import MAP_FORMAT_VERSION, LocalizationMap, MapError  # noqa: F401
