"""The package version, in one place (the package, the trajectory attributes and the service read it)."""

__version__ = "0.1.0"
