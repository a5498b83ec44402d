"""mvss-geo core: RGB-D data types, dataset readers, camera geometry, association and metrics.

This package never imports torch: the learned parts live in `adapt`.
"""
from mvss_geo.errors import MvssError, DataError
from mvss_geo.frame import RGBDFrame, RGBDSequence

__all__ = ["MvssError", "DataError", "RGBDFrame", "RGBDSequence"]
__version__ = "0.1.0"
