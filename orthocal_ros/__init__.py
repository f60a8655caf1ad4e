"""orthocal: online kinematic calibration of parallel mechanisms with optimal pose selection."""
__version__ = "0.1.0"
