"""selenofix: register orbital images of the Moon to a crater catalogue and fix the camera."""

__version__ = "0.1.0"
