"""ccmma: kinematic calibration of articulated-arm coordinate measuring machines."""

__version__ = "0.1.0"
